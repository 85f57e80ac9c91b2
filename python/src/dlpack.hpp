// python/src/dlpack.hpp — the DLPack ABI (v0.x, as torch 1.13 and numpy produce it; dmlc/dlpack's dlpack.h): a capsule
// named "dltensor" holds a DLManagedTensor. The torch bridge (torch_bridge.hpp) describes a tensor with the same
// DLTensor, so one check (array.cpp) reads both.
#pragma once

#include <cstdint>

namespace afg::python::dlpack {

struct DLDevice {
  std::int32_t device_type;  // kCPU, kCUDA, kCUDAHost, ... (other values: other devices)
  std::int32_t device_id;
};
struct DLDataType {
  std::uint8_t code;  // kInt, kUInt, kFloat, kBfloat
  std::uint8_t bits;
  std::uint16_t lanes;
};
struct DLTensor {
  void* data;
  DLDevice device;
  std::int32_t ndim;
  DLDataType dtype;
  std::int64_t* shape;
  std::int64_t* strides;  // in elements; null: compact row-major
  std::uint64_t byte_offset;
};
struct DLManagedTensor {
  DLTensor dl_tensor;
  void* manager_ctx;
  void (*deleter)(DLManagedTensor*);
};

constexpr std::int32_t kCPU = 1, kCUDA = 2, kCUDAHost = 3;
constexpr std::uint8_t kInt = 0, kUInt = 1, kFloat = 2, kBfloat = 4;

}  // namespace afg::python::dlpack

// python/src/array.hpp — a borrowed, C-contiguous float32/float64 host buffer of any Python object, without a copy:
// numpy arrays (their fields, read directly), the buffer protocol (memoryview, array.array), torch tensors (read by the companion module
// `_afg_torch` where it is built for the running torch, else through DLPack) or any `__dlpack__` producer.
//
//   Borrowed b(obj, "S", Access::write);   b.matrix<float>() -> MatrixView<float> over the caller's memory
//
// Refused with a clear message (TypeError or ValueError; afg.ShapeError for a wrong rank): a dtype other than
// float32/float64, a non-native byte order, a non-contiguous layout, a read-only buffer where the call writes, and a
// DLPack tensor outside host memory. The object's memory (its buffer, DLPack capsule or torch storage) stays
// referenced while the Borrowed lives.
#pragma once

#include <Python.h>
#include <pybind11/pybind11.h>

#include <afg/afg.hpp>
#include <array>
#include <string>

#include "dlpack.hpp"
#include "torch_bridge.hpp"

namespace afg::python {

namespace py = pybind11;

enum class Access { read, write };
/// Where the caller's memory may be: host only (every signal), or also a CUDA device (S and Ŝ of Rule.update in a
/// build with CUDA: cuda_update.hpp).
enum class Memory { host, host_or_cuda };
enum class DType { f32, f64 };

inline const char* dtype_name(DType t) { return t == DType::f32 ? "float32" : "float64"; }
template <class T>
constexpr DType dtype_of() {
  return std::is_same_v<T, float> ? DType::f32 : DType::f64;
}

class Borrowed {
 public:
  Borrowed(py::handle obj, const char* name, Access access, Memory memory = Memory::host);
  ~Borrowed() {
    if (has_view_) PyBuffer_Release(&view_);
    if (torch_storage_ != nullptr) bridge_->release(torch_storage_);
  }
  Borrowed(const Borrowed&) = delete;
  Borrowed& operator=(const Borrowed&) = delete;

  DType dtype() const { return dtype_; }
  int ndim() const { return ndim_; }
  Index extent(int i) const { return shape_[static_cast<std::size_t>(i)]; }
  void* data() const { return data_; }
  bool on_cuda() const { return cuda_device_ >= 0; }
  int cuda_device() const { return cuda_device_; }  // −1: host memory
  const char* name() const { return name_; }

  /// The buffer as an N x d matrix (rank 2; rank 1 of length n is refused: say which you mean).
  template <class T>
  MatrixView<T> matrix() {
    require<T>(2);
    return MatrixView<T>(static_cast<T*>(data_), shape_[0], shape_[1]);
  }
  /// The buffer as a vector (rank 1).
  template <class T>
  VectorView<const T> vector() {
    require<T>(1);
    return VectorView<const T>(static_cast<const T*>(data_), shape_[0]);
  }
  /// Throws unless the dtype is T and the rank is `rank`.
  template <class T>
  void require(int rank) const {
    if (dtype_ != dtype_of<T>())
      throw py::type_error(std::string("afg: ") + name_ + ": expected " + dtype_name(dtype_of<T>()) +
                           " (the rule's dtype), got " + dtype_name(dtype_));
    if (ndim_ != rank) require_rank_failed(rank);
  }

 private:
  void from_ndarray(py::handle obj, Access access);  // a numpy array (array_ keeps it)
  void from_buffer(py::handle obj, Access access);   // any other buffer-protocol object
  void adopt_host(int ndim, const Py_ssize_t* shape, const Py_ssize_t* strides, bool c_contiguous, bool readonly,
                  void* data, Access access);       // one check of rank and layout for both
  [[noreturn]] void refuse_dtype(const std::string& got) const;
  void from_dlpack();                           // capsule_ holds the producer's DLPack capsule
  void from_torch(py::handle obj, const TorchBridge& bridge);
  void from_dltensor(const dlpack::DLTensor& t);  // one check of dtype, device, rank and layout for both
  [[noreturn]] void require_rank_failed(int rank) const;
  [[noreturn]] void refuse_requires_grad() const;
  [[noreturn]] void refuse_lazy_view(bool negation) const;

  const char* name_;
  Memory memory_;
  int cuda_device_ = -1;
  Py_buffer view_{};
  bool has_view_ = false;
  py::object array_;    // numpy: keeps the array alive
  py::object capsule_;  // DLPack: keeps the producer's tensor alive
  const TorchBridge* bridge_ = nullptr;
  void* torch_storage_ = nullptr;  // the torch bridge's reference on the tensor's storage
  void* data_ = nullptr;
  DType dtype_ = DType::f32;
  int ndim_ = 0;
  std::array<Index, 4> shape_{};
};

/// How torch tensors are read in this process: "bridge" (_afg_torch), "dlpack", or "torch not imported".
std::string torch_tensor_path();
/// Benchmark and test knob: false sends torch tensors through DLPack even where the bridge is loaded; returns the
/// previous setting.
bool set_torch_bridge_enabled(bool enabled);

}  // namespace afg::python

// python/src/torch_bridge.hpp — the C interface between the extension `afg` and its optional companion `_afg_torch`,
// which reads a torch.Tensor's data pointer, dtype, device, sizes and strides straight from the tensor (torch's C++
// API) where `torch.utils.dlpack.to_dlpack` would allocate and free a capsule per call (~2-3 us per tensor:
// bench/python measures both paths).
//
// `_afg_torch` links the libtorch_python the build found; `afg` imports it only when that very library is already
// loaded in the process (the torch the user imported is the one it was built against), else tensors go through
// DLPack. The companion publishes one TorchBridge in the capsule `_afg_torch._api`.
#pragma once

#include <Python.h>

#include "dlpack.hpp"

namespace afg::python {

// Bits of TorchTensorView::flags: properties a DLTensor cannot say.
enum TorchTensorFlag : unsigned {
  kRequiresGrad = 1u << 0,  // the tensor takes part in autograd
  kNegativeBit = 1u << 1,   // a lazy negation view (torch._neg_view): the memory holds −x
  kConjugateBit = 1u << 2,  // a lazy conjugate view
  kNotStrided = 1u << 3,    // sparse, mkldnn or another layout without dense strided memory
};

struct TorchTensorView {
  dlpack::DLTensor tensor;  // shape and strides point into the tensor's own metadata: copy them before it can change
  unsigned flags;
  void* storage;            // a reference on the tensor's storage, given back by TorchBridge::release (null: none)
};

struct TorchBridge {
  int abi;  // kTorchBridgeAbi
  /// obj must be a torch.Tensor (the caller checks the type). 0: `out` filled; −1: a Python exception is set.
  int (*view)(PyObject* obj, TorchTensorView* out);
  /// Drops the storage reference `view` took.
  void (*release)(void* storage);
};

constexpr int kTorchBridgeAbi = 1;
constexpr const char* kTorchBridgeCapsule = "_afg_torch._api";

}  // namespace afg::python

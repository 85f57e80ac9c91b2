// python/src/torch_bridge.cpp — the companion module `_afg_torch` (torch_bridge.hpp): a torch.Tensor described from
// torch's own C++ objects, no capsule and no Python call per tensor. Built where libtorch's headers and
// libtorch_python are found (Debian libtorch-dev); loaded by `afg` only into a process running that same torch.
#include <torch/csrc/autograd/python_variable.h>

#include <cstdio>
#include <exception>

#include "torch_bridge.hpp"

namespace {

using afg::python::TorchTensorView;
namespace dl = afg::python::dlpack;

dl::DLDataType dl_dtype(c10::ScalarType t) {
  switch (t) {
    case c10::ScalarType::Float: return {dl::kFloat, 32, 1};
    case c10::ScalarType::Double: return {dl::kFloat, 64, 1};
    case c10::ScalarType::Half: return {dl::kFloat, 16, 1};
    case c10::ScalarType::BFloat16: return {dl::kBfloat, 16, 1};
    case c10::ScalarType::Byte: return {dl::kUInt, 8, 1};
    case c10::ScalarType::Bool: return {dl::kUInt, 8, 1};
    default: return {dl::kInt, static_cast<std::uint8_t>(8 * c10::elementSize(t)), 1};
  }
}

int view(PyObject* obj, TorchTensorView* out) {
  try {
    // THPVariableClass is torch.Tensor; a subtype check, not THPVariable_Check's isinstance (metaclass hooks)
    if (!PyType_IsSubtype(Py_TYPE(obj), reinterpret_cast<PyTypeObject*>(THPVariableClass))) {
      PyErr_SetString(PyExc_TypeError, "_afg_torch: expected a torch.Tensor");
      return -1;
    }
    const at::Tensor& t = THPVariable_Unpack(obj);
    *out = TorchTensorView{};
    if (t.requires_grad()) out->flags |= afg::python::kRequiresGrad;
    if (t.layout() != c10::kStrided || !t.has_storage()) {
      out->flags |= afg::python::kNotStrided;
      return 0;
    }
    if (t.is_neg()) out->flags |= afg::python::kNegativeBit;
    if (t.is_conj()) out->flags |= afg::python::kConjugateBit;
    const c10::Device device = t.device();
    out->tensor.device.device_type = device.is_cpu() ? dl::kCPU : device.is_cuda() ? dl::kCUDA : 0;
    out->tensor.device.device_id = device.has_index() ? device.index() : 0;
    out->tensor.dtype = dl_dtype(t.scalar_type());
    out->tensor.ndim = static_cast<std::int32_t>(t.dim());
    out->tensor.shape = const_cast<std::int64_t*>(t.sizes().data());
    out->tensor.strides = const_cast<std::int64_t*>(t.strides().data());
    out->tensor.data = t.data_ptr();
    c10::StorageImpl* storage = t.storage().unsafeGetStorageImpl();
    c10::raw::intrusive_ptr::incref(storage);
    out->storage = storage;
    return 0;
  } catch (const std::exception& e) {
    PyErr_Format(PyExc_ValueError, "afg: reading a torch.Tensor failed: %s", e.what());
    return -1;
  }
}

void release(void* storage) {
  if (storage != nullptr) c10::raw::intrusive_ptr::decref(static_cast<c10::StorageImpl*>(storage));
}

const afg::python::TorchBridge kBridge{afg::python::kTorchBridgeAbi, &view, &release};

PyModuleDef kModule = {PyModuleDef_HEAD_INIT, "_afg_torch",
                       "afg's reader of torch.Tensor metadata (python/src/torch_bridge.hpp); not a public API.", -1,
                       nullptr, nullptr, nullptr, nullptr, nullptr};

}  // namespace

PyMODINIT_FUNC PyInit__afg_torch() {
  // The torch running here must be the library this module linked: its torch.Tensor is the class that library
  // registered (THPVariableClass, set when torch is imported).
  PyObject* torch = PyImport_ImportModule("torch");
  if (torch == nullptr) return nullptr;
  PyObject* tensor = PyObject_GetAttrString(torch, "Tensor");
  Py_DECREF(torch);
  if (tensor == nullptr) return nullptr;
  const bool same = THPVariableClass != nullptr && tensor == THPVariableClass;
  Py_DECREF(tensor);
  if (!same) {
    PyErr_SetString(PyExc_ImportError, "_afg_torch: the running torch is not the libtorch_python this module linked");
    return nullptr;
  }
  PyObject* m = PyModule_Create(&kModule);
  if (m == nullptr) return nullptr;
  PyObject* api = PyCapsule_New(const_cast<afg::python::TorchBridge*>(&kBridge), afg::python::kTorchBridgeCapsule, nullptr);
  if (api == nullptr || PyModule_AddObject(m, "_api", api) != 0) {
    Py_XDECREF(api);
    Py_DECREF(m);
    return nullptr;
  }
  return m;
}

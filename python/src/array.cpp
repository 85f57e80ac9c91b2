// python/src/array.cpp — Borrowed: the buffer protocol and DLPack paths (array.hpp).
#include "array.hpp"

#include <pybind11/numpy.h>

#include <dlfcn.h>

#include <cstdint>
#include <cstring>
#include <sstream>
#include <utility>

namespace afg::python {

namespace {

namespace dl = dlpack;
#if AFG_PYTHON_HAS_CUDA
constexpr bool kHasCuda = true;
#else
constexpr bool kHasCuda = false;
#endif
constexpr int kMaxRank = 4;

std::string shape_text(const Index* shape, int ndim) {
  std::ostringstream os;
  os << '(';
  for (int i = 0; i < ndim; ++i) os << (i ? ", " : "") << shape[i];
  os << (ndim == 1 ? ",)" : ")");
  return os.str();
}

}  // namespace

/// torch.Tensor, and how its tensors are read: the companion `_afg_torch` (torch_bridge.hpp) where the build made it
/// and the torch running here is the one it linked, else torch.utils.dlpack.to_dlpack (a C function, where
/// Tensor.__dlpack__ is Python code that costs a few microseconds more). Looked up once torch is imported; null
/// handles before that.
struct Torch {
  py::handle tensor, to_dlpack;
  py::handle is_neg, is_conj, requires_grad;  // torch.Tensor's own methods and the attribute's name: no per-call lookup
  const TorchBridge* bridge = nullptr;
  static const Torch& get() {
    static Torch t;
    if (!t.tensor) {
      PyObject* mod = PyImport_GetModule(py::str("torch.utils.dlpack").ptr());  // only if imported already
      if (mod == nullptr) {
        PyErr_Clear();
        return t;
      }
      py::object m = py::reinterpret_steal<py::object>(mod);
      t.to_dlpack = py::object(m.attr("to_dlpack")).release();  // kept for the life of the process
      t.tensor = py::object(py::module_::import("torch").attr("Tensor")).release();
      t.is_neg = py::object(t.tensor.attr("is_neg")).release();
      t.is_conj = py::object(t.tensor.attr("is_conj")).release();
      t.requires_grad = py::str("requires_grad").release();
      t.bridge = load_bridge();
    }
    return t;
  }

 private:
  static const TorchBridge* load_bridge() {
#ifdef AFG_TORCH_PYTHON_LIBRARY
    // RTLD_NOLOAD: a handle only if the process has that library loaded already (by the torch it imported); a
    // torch from elsewhere keeps the DLPack path rather than getting a second libtorch.
    void* lib = dlopen(AFG_TORCH_PYTHON_LIBRARY, RTLD_LAZY | RTLD_NOLOAD);
    if (lib == nullptr) return nullptr;
    dlclose(lib);
    PyObject* mod = PyImport_ImportModule("_afg_torch");
    const TorchBridge* bridge = nullptr;
    if (mod != nullptr) {
      PyObject* api = PyObject_GetAttrString(mod, "_api");
      if (api != nullptr) bridge = static_cast<const TorchBridge*>(PyCapsule_GetPointer(api, kTorchBridgeCapsule));
      Py_XDECREF(api);
      Py_DECREF(mod);
    }
    if (bridge == nullptr || bridge->abi != kTorchBridgeAbi) {
      PyErr_Clear();
      return nullptr;
    }
    return bridge;
#else
    return nullptr;
#endif
  }
};

bool g_torch_bridge_enabled = true;

bool set_torch_bridge_enabled(bool enabled) { return std::exchange(g_torch_bridge_enabled, enabled); }

std::string torch_tensor_path() {
  const Torch& torch = Torch::get();
  if (!torch.tensor) return "torch not imported";
  return torch.bridge && g_torch_bridge_enabled ? "bridge" : "dlpack";
}

Borrowed::Borrowed(py::handle obj, const char* name, Access access, Memory memory) : name_(name), memory_(memory) {
  if (py::isinstance<py::array>(obj)) {  // numpy's own fields: no buffer export per call
    from_ndarray(obj, access);
    return;
  }
  if (PyObject_CheckBuffer(obj.ptr())) {
    from_buffer(obj, access);
    return;
  }
  const Torch& torch = Torch::get();
  // the type check itself, not isinstance (torch.Tensor's metaclass hooks isinstance in Python)
  if (torch.tensor && PyType_IsSubtype(Py_TYPE(obj.ptr()), reinterpret_cast<PyTypeObject*>(torch.tensor.ptr()))) {
    if (torch.bridge != nullptr && g_torch_bridge_enabled) {
      from_torch(obj, *torch.bridge);
      return;
    }
    const auto flag = [&](py::handle method) {
      const py::object r = py::reinterpret_steal<py::object>(PyObject_CallOneArg(method.ptr(), obj.ptr()));
      if (!r) throw py::error_already_set();
      return r.ptr() == Py_True;
    };
    const py::object grad = py::reinterpret_steal<py::object>(PyObject_GetAttr(obj.ptr(), torch.requires_grad.ptr()));
    if (!grad) throw py::error_already_set();
    if (grad.ptr() == Py_True) refuse_requires_grad();
    // torch 1.13's to_dlpack exports a lazy negation view's memory as it is (the values' negatives): refused here
    if (flag(torch.is_neg)) refuse_lazy_view(true);
    if (flag(torch.is_conj)) refuse_lazy_view(false);
    capsule_ = torch.to_dlpack(obj);
    from_dlpack();
  } else if (PyObject_HasAttrString(obj.ptr(), "__dlpack__")) {
    capsule_ = obj.attr("__dlpack__")();
    from_dlpack();
  } else {
    throw py::type_error(std::string("afg: ") + name_ + ": expected a float32/float64 array (numpy, torch, or any "
                         "object with the buffer protocol or __dlpack__), got " + std::string(py::str(obj.get_type())));
  }
}

void Borrowed::refuse_requires_grad() const {
  throw py::value_error(std::string("afg: ") + name_ + ": expected a tensor that does not require grad, got one that "
                        "does; pass tensor.detach() (inside torch.no_grad() for a state updated in place)");
}

void Borrowed::refuse_lazy_view(bool negation) const {
  throw py::value_error(std::string("afg: ") + name_ + ": expected a tensor whose memory holds its values, got a lazy " +
                        (negation ? "negation view (is_neg()); pass x.resolve_neg()"
                                  : "conjugation view (is_conj()); pass x.resolve_conj()"));
}

void Borrowed::from_torch(py::handle obj, const TorchBridge& bridge) {
  TorchTensorView v;
  if (bridge.view(obj.ptr(), &v) != 0) throw py::error_already_set();
  bridge_ = &bridge;
  torch_storage_ = v.storage;
  if (v.flags & kRequiresGrad) refuse_requires_grad();
  if (v.flags & kNotStrided)
    throw py::value_error(std::string("afg: ") + name_ + ": expected a dense (strided) tensor, got layout " +
                          std::string(py::str(obj.attr("layout"))) + "; pass x.to_dense()");
  if (v.flags & (kNegativeBit | kConjugateBit)) refuse_lazy_view(v.flags & kNegativeBit);
  from_dltensor(v.tensor);
}

void Borrowed::from_buffer(py::handle obj, Access access) {
  if (PyObject_GetBuffer(obj.ptr(), &view_, PyBUF_RECORDS_RO) != 0) throw py::error_already_set();
  has_view_ = true;
  const char* f = view_.format ? view_.format : "B";
  if (*f == '@' || *f == '=' || *f == '<') ++f;
  if (std::strcmp(f, "f") == 0 && view_.itemsize == 4) {
    dtype_ = DType::f32;
  } else if (std::strcmp(f, "d") == 0 && view_.itemsize == 8) {
    dtype_ = DType::f64;
  } else {
    refuse_dtype(std::string("buffer format '") + (view_.format ? view_.format : "B") + "'");
  }
  adopt_host(view_.ndim, view_.shape, view_.strides, PyBuffer_IsContiguous(&view_, 'C') == 1, view_.readonly != 0,
             view_.buf, access);
}

void Borrowed::from_ndarray(py::handle obj, Access access) {
  const auto a = py::reinterpret_borrow<py::array>(obj);
  array_ = a;
  const py::dtype dt = a.dtype();
  // native byte order: '=' (or '<' on a little-endian machine); '|' is for one-byte types, refused below anyway
  const bool native = dt.byteorder() == '=' || (dt.byteorder() == '<' && PY_LITTLE_ENDIAN);
  if (native && dt.kind() == 'f' && dt.itemsize() == 4) {
    dtype_ = DType::f32;
  } else if (native && dt.kind() == 'f' && dt.itemsize() == 8) {
    dtype_ = DType::f64;
  } else {
    refuse_dtype("dtype " + std::string(py::str(static_cast<const py::handle&>(dt))) +
                 (native ? "" : " (non-native byte order)"));
  }
  const bool c_contiguous = (a.flags() & py::detail::npy_api::NPY_ARRAY_C_CONTIGUOUS_) != 0;
  adopt_host(int(a.ndim()), a.shape(), a.strides(), c_contiguous, !a.writeable(), const_cast<void*>(a.data()), access);
}

void Borrowed::refuse_dtype(const std::string& got) const {
  throw py::type_error(std::string("afg: ") + name_ + ": expected float32 or float64 elements in native byte order, got " +
                       got);
}

void Borrowed::adopt_host(int ndim, const Py_ssize_t* shape, const Py_ssize_t* strides, bool c_contiguous, bool readonly,
                          void* data, Access access) {
  if (ndim > kMaxRank)
    throw ShapeError(std::string(name_), "at most " + std::to_string(kMaxRank) + " dimensions", std::to_string(ndim));
  ndim_ = ndim;
  for (int i = 0; i < ndim_; ++i) shape_[static_cast<std::size_t>(i)] = static_cast<Index>(shape[i]);
  if (!c_contiguous) {
    std::ostringstream os;
    os << "afg: " << name_ << ": expected a C-contiguous array, got strides (";
    for (int i = 0; i < ndim_; ++i) os << (i ? ", " : "") << strides[i];
    os << ") bytes for shape " << shape_text(shape_.data(), ndim_)
       << (access == Access::write ? "; it is written in place, so pass a contiguous array (no copy is made)"
                                   : "; pass np.ascontiguousarray(x) or x.contiguous()");
    throw py::value_error(os.str());
  }
  if (access == Access::write && readonly)
    throw py::value_error(std::string("afg: ") + name_ + ": expected a writable array (it is updated in place), got "
                          "a read-only buffer");
  data_ = data;
}

void Borrowed::from_dlpack() {
  auto* m = static_cast<dl::DLManagedTensor*>(PyCapsule_GetPointer(capsule_.ptr(), "dltensor"));
  if (m == nullptr) throw py::error_already_set();
  from_dltensor(m->dl_tensor);
}

void Borrowed::from_dltensor(const dl::DLTensor& t) {
  if (t.device.device_type == dl::kCUDA && memory_ == Memory::host_or_cuda && kHasCuda) {
    cuda_device_ = t.device.device_id;
  } else if (t.device.device_type == dl::kCUDA) {
    throw py::value_error(std::string("afg: ") + name_ + ": expected a tensor in host memory, got one on CUDA device " +
                          std::to_string(t.device.device_id) +
                          (kHasCuda ? " (signals are read on the host: pass x.cpu())"
                                    : " (this build has no CUDA executor: pass x.cpu() and copy back)"));
  } else if (t.device.device_type != dl::kCPU && t.device.device_type != dl::kCUDAHost) {
    throw py::value_error(std::string("afg: ") + name_ + ": expected a tensor in host memory, got DLPack device type " +
                          std::to_string(t.device.device_type));
  }
  if (t.dtype.code == dl::kFloat && t.dtype.lanes == 1 && t.dtype.bits == 32) {
    dtype_ = DType::f32;
  } else if (t.dtype.code == dl::kFloat && t.dtype.lanes == 1 && t.dtype.bits == 64) {
    dtype_ = DType::f64;
  } else {
    throw py::type_error(std::string("afg: ") + name_ + ": expected float32 or float64 elements, got DLPack dtype (code " +
                         std::to_string(t.dtype.code) + ", bits " + std::to_string(t.dtype.bits) + ", lanes " +
                         std::to_string(t.dtype.lanes) + ")");
  }
  if (t.ndim > kMaxRank)
    throw ShapeError(std::string(name_), "at most " + std::to_string(kMaxRank) + " dimensions", std::to_string(t.ndim));
  ndim_ = t.ndim;
  for (int i = 0; i < ndim_; ++i) shape_[static_cast<std::size_t>(i)] = static_cast<Index>(t.shape[i]);
  if (t.strides != nullptr) {
    std::int64_t expect = 1;
    for (int i = ndim_ - 1; i >= 0; --i) {
      if (t.shape[i] != 1 && t.strides[i] != expect) {
        std::ostringstream os;
        os << "afg: " << name_ << ": expected a C-contiguous tensor, got strides (";
        for (int j = 0; j < ndim_; ++j) os << (j ? ", " : "") << t.strides[j];
        os << ") elements for shape " << shape_text(shape_.data(), ndim_)
           << "; pass x.contiguous() (a tensor written in place must itself be contiguous)";
        throw py::value_error(os.str());
      }
      expect *= t.shape[i];
    }
  }
  data_ = static_cast<char*>(t.data) + t.byte_offset;
}

void Borrowed::require_rank_failed(int rank) const {
  throw ShapeError(std::string(name_), std::to_string(rank) + (rank == 1 ? " dimension" : " dimensions"),
                   "shape " + shape_text(shape_.data(), ndim_));
}

}  // namespace afg::python

// python/src/array.cpp — Borrowed: the buffer protocol and DLPack paths (array.hpp).
#include "array.hpp"

#include <cstdint>
#include <cstring>
#include <sstream>

namespace afg::python {

namespace {

// The DLPack ABI (v0.x, as torch 1.13 produces it): a capsule named "dltensor" holding a DLManagedTensor.
struct DLDevice {
  std::int32_t device_type;  // 1: CPU, 2: CUDA, 3: CUDA host, ...
  std::int32_t device_id;
};
struct DLDataType {
  std::uint8_t code;  // 0 int, 1 uint, 2 float, 4 bfloat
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
constexpr std::int32_t kDLCPU = 1, kDLCUDA = 2, kDLCUDAHost = 3;
constexpr int kMaxRank = 4;

std::string shape_text(const Index* shape, int ndim) {
  std::ostringstream os;
  os << '(';
  for (int i = 0; i < ndim; ++i) os << (i ? ", " : "") << shape[i];
  os << (ndim == 1 ? ",)" : ")");
  return os.str();
}

}  // namespace

/// torch.Tensor and torch.utils.dlpack.to_dlpack (a C function, where Tensor.__dlpack__ is Python code that costs a
/// few microseconds a call), looked up once torch is imported; null handles before that.
struct Torch {
  py::handle tensor, to_dlpack;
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
    }
    return t;
  }
};

Borrowed::Borrowed(py::handle obj, const char* name, Access access) : name_(name) {
  if (PyObject_CheckBuffer(obj.ptr())) {
    from_buffer(obj, access);
    return;
  }
  const Torch& torch = Torch::get();
  // the type check itself, not isinstance (torch.Tensor's metaclass hooks isinstance in Python)
  if (torch.tensor && PyType_IsSubtype(Py_TYPE(obj.ptr()), reinterpret_cast<PyTypeObject*>(torch.tensor.ptr()))) {
    if (py::cast<bool>(obj.attr("requires_grad")))
      throw py::value_error(std::string("afg: ") + name_ + ": expected a tensor that does not require grad, got one "
                            "that does; pass tensor.detach() (inside torch.no_grad() for a state updated in place)");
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
    throw py::type_error(std::string("afg: ") + name_ + ": expected float32 or float64 elements in native byte "
                         "order, got buffer format '" + (view_.format ? view_.format : "B") + "'");
  }
  if (view_.ndim > kMaxRank)
    throw ShapeError(std::string(name_), "at most " + std::to_string(kMaxRank) + " dimensions",
                     std::to_string(view_.ndim));
  ndim_ = view_.ndim;
  for (int i = 0; i < ndim_; ++i) shape_[static_cast<std::size_t>(i)] = static_cast<Index>(view_.shape[i]);
  if (!PyBuffer_IsContiguous(&view_, 'C')) {
    std::ostringstream os;
    os << "afg: " << name_ << ": expected a C-contiguous array, got strides (";
    for (int i = 0; i < ndim_; ++i) os << (i ? ", " : "") << view_.strides[i];
    os << ") bytes for shape " << shape_text(shape_.data(), ndim_)
       << (access == Access::write ? "; it is written in place, so pass a contiguous array (no copy is made)"
                                   : "; pass np.ascontiguousarray(x) or x.contiguous()");
    throw py::value_error(os.str());
  }
  if (access == Access::write && view_.readonly)
    throw py::value_error(std::string("afg: ") + name_ + ": expected a writable array (it is updated in place), got "
                          "a read-only buffer");
  data_ = view_.buf;
}

void Borrowed::from_dlpack() {
  auto* m = static_cast<DLManagedTensor*>(PyCapsule_GetPointer(capsule_.ptr(), "dltensor"));
  if (m == nullptr) throw py::error_already_set();
  const DLTensor& t = m->dl_tensor;
  if (t.device.device_type != kDLCPU && t.device.device_type != kDLCUDAHost) {
    throw py::value_error(std::string("afg: ") + name_ + ": expected a tensor in host memory, got DLPack device type " +
                          std::to_string(t.device.device_type) +
                          (t.device.device_type == kDLCUDA
                               ? " (CUDA): this module has no CUDA executor; pass tensor.cpu() and copy back"
                               : ""));
  }
  if (t.dtype.code == 2 && t.dtype.lanes == 1 && t.dtype.bits == 32) {
    dtype_ = DType::f32;
  } else if (t.dtype.code == 2 && t.dtype.lanes == 1 && t.dtype.bits == 64) {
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

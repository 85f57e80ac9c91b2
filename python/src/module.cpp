// python/src/module.cpp — the extension module `afg`: exceptions, then the gate API (gates.cpp), then the
// reference model (model.cpp). docs/python.md is the user's guide.
//
//   afg.Error(ValueError)   base of the gate library's errors      afg::Error
//     afg.SpecError         a spec that does not parse (.spec, .position; the message points at the fault)
//     afg.ShapeError        a view's extent or a shape field does not match
//     afg.NumericError      NaN/Inf in an input, or a parameter out of its domain
//   afg.ModelError(RuntimeError)  the reference model: files, formats, configs   afg::ref::ModelError
#include "bindings.hpp"
#include "model/error.hpp"

namespace afg::python {

void bind_errors(py::module_& m) {
  static py::handle error = PyErr_NewException("afg.Error", PyExc_ValueError, nullptr);
  static py::handle spec_error = PyErr_NewException("afg.SpecError", error.ptr(), nullptr);
  static py::handle shape_error = PyErr_NewException("afg.ShapeError", error.ptr(), nullptr);
  static py::handle numeric_error = PyErr_NewException("afg.NumericError", error.ptr(), nullptr);
  static py::handle model_error = PyErr_NewException("afg.ModelError", PyExc_RuntimeError, nullptr);
  m.attr("Error") = error;
  m.attr("SpecError") = spec_error;
  m.attr("ShapeError") = shape_error;
  m.attr("NumericError") = numeric_error;
  m.attr("ModelError") = model_error;
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const SpecError& e) {
      py::object exc = py::reinterpret_steal<py::object>(PyObject_CallFunction(spec_error.ptr(), "s", e.what()));
      if (!exc) return;  // the call set its own error
      exc.attr("spec") = e.spec();
      exc.attr("position") = e.position();
      PyErr_SetObject(spec_error.ptr(), exc.ptr());
    } catch (const ShapeError& e) {
      PyErr_SetString(shape_error.ptr(), e.what());
    } catch (const NumericError& e) {
      PyErr_SetString(numeric_error.ptr(), e.what());
    } catch (const afg::Error& e) {
      PyErr_SetString(error.ptr(), e.what());
    } catch (const ref::ModelError& e) {
      PyErr_SetString(model_error.ptr(), e.what());
    }
  });
}

}  // namespace afg::python

PYBIND11_MODULE(afg, m) {
  m.doc() = "Adaptive Frame Gating: S_t = S_{t-1} + alpha_t * beta_t (.) (S_hat_t - S_{t-1}) on numpy arrays and torch "
            "tensors in place, and the reference CUT3R port (docs/python.md).";
  m.attr("__version__") = AFG_VERSION;  // the CMake project's version (python/CMakeLists.txt)
#if defined(__clang__)
  m.attr("_compiler") = "clang " __clang_version__;
#elif defined(__GNUC__)
  m.attr("_compiler") = "gcc " __VERSION__;
#endif
  afg::python::bind_errors(m);
  afg::python::bind_gates(m);
  afg::python::bind_model(m);
}

// python/src/bindings.hpp — the parts of the extension module, one function each (module.cpp calls them in order).
#pragma once

#include <pybind11/pybind11.h>

#include <afg/afg.hpp>
#include <memory>
#include <string>
#include <variant>

namespace afg::python {

namespace py = pybind11;

/// afg.Rule: one spec's rule in one scalar type (float32 or float64).
struct Rule {
  std::variant<AnyRule<float>, AnyRule<double>> rule;
  std::string spec() const {
    return std::visit([](const auto& r) { return r.spec(); }, rule);
  }
};

/// afg.GateState: the per-stream state a Rule made (same scalar type).
struct State {
  std::variant<GateState<float>, GateState<double>> state;
};

/// afg.Rule from a spec or an existing Rule object (Session accepts both); float32 only where `f32` is set.
AnyRule<float> rule_f32(py::handle rule_or_spec);

void bind_errors(py::module_& m);
void bind_gates(py::module_& m);
void bind_model(py::module_& m);

}  // namespace afg::python

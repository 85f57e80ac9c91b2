// python/src/gates.cpp — afg.GateShape, afg.Rule, afg.GateState, afg.FrameReport, afg.parse_spec, afg._bench_update:
// the C++ gate API (afg/gate/any_rule.hpp) on the caller's buffers. update() writes S in place,
//   S ← S + G ⊙ (Ŝ − S),   G = α · β      (afg/gate/rule.hpp; nothing is written when it raises),
// with the GIL released while the C++ runs.
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <chrono>
#include <cstdint>
#include <cstring>
#include <mutex>
#include <optional>
#include <utility>

#include "array.hpp"
#include "bindings.hpp"
#if AFG_PYTHON_HAS_CUDA
#include "cuda_update.hpp"
#endif

namespace afg::python {

namespace {

/// The scalar type named by a dtype-like object ("float32", np.float64, torch.float32, np.dtype('f4')).
DType parse_dtype(py::handle dtype) {
  const std::string s = py::str(dtype);
  if (s == "f4" || s == "single" || s.find("float32") != std::string::npos) return DType::f32;
  if (s == "f8" || s == "double" || s.find("float64") != std::string::npos) return DType::f64;
  throw py::type_error("afg: dtype: expected float32 or float64, got " + s);
}

/// The state's GateState<T>, or a clear error when the state and the rule disagree on the scalar type.
template <class T>
GateState<T>& state_of(State& s) {
  if (auto* p = std::get_if<GateState<T>>(&s.state)) return *p;
  throw py::type_error(std::string("afg: gate state: expected a state made by a ") + dtype_name(dtype_of<T>()) +
                       " rule, got one of the other dtype");
}

/// One rule call on its own state with the GIL released.
template <class F>
auto visit_rule(Rule& r, State& s, F&& f) {
  return std::visit(
      [&](auto& rule) {
        using T = typename std::decay_t<decltype(rule)>::scalar;
        return f(rule, state_of<T>(s));
      },
      r.rule);
}

template <class T>
py::array_t<T> copy_vector(VectorView<const T> v) {
  py::array_t<T> a(v.size());
  for (Index i = 0; i < v.size(); ++i) a.mutable_data()[i] = v[i];
  return a;
}

/// The frame signals of update(): each optional buffer borrowed for the call.
template <class T>
struct Signals {
  std::optional<Borrowed> g, p, f, x;
  FrameSignals<T> sig;
  Signals(const py::object& image_feature, const py::object& pose_feature, const py::object& patch_features,
          const py::object& routing_query, bool update) {
    if (!image_feature.is_none()) sig.image_feature = g.emplace(image_feature, "image_feature", Access::read).template vector<T>();
    if (!pose_feature.is_none()) sig.pose_feature = p.emplace(pose_feature, "pose_feature", Access::read).template vector<T>();
    if (!patch_features.is_none())
      sig.patch_features = MatrixView<const T>(f.emplace(patch_features, "patch_features", Access::read).template matrix<T>());
    if (!routing_query.is_none()) sig.routing_query = x.emplace(routing_query, "routing_query", Access::read).template vector<T>();
    sig.update = update;
  }
};

/// Updates of fewer elements than this run without releasing the GIL (the release and re-acquisition cost more
/// than such an update; bench/python measures both). afg._set_gil_release_elements changes it.
Index g_gil_release_elements = Index(1) << 14;  // 128 x 128: releasing costs ~3 us, about such an update

/// update()'s keyword-only arguments, read in one pass over the call's keywords. (Declared to pybind11 as six
/// keyword-only py::arg, each call looked every name up in the keyword dict, building a str per lookup: about 2 us a
/// call, as much as a whole 16 x 48 update; bench/python measures the call.)
struct UpdateKeywords {
  py::object image_feature = py::none(), pose_feature = py::none(), patch_features = py::none(),
             routing_query = py::none();
  bool update = true, check_finite = true;

  explicit UpdateKeywords(const py::kwargs& kw) {
    // Keyword names at a call site are interned strings: the pointer comparison is the common case.
    static PyObject* const names[] = {PyUnicode_InternFromString("image_feature"),
                                      PyUnicode_InternFromString("pose_feature"),
                                      PyUnicode_InternFromString("patch_features"),
                                      PyUnicode_InternFromString("routing_query"), PyUnicode_InternFromString("update"),
                                      PyUnicode_InternFromString("check_finite")};
    PyObject *key = nullptr, *value = nullptr;
    Py_ssize_t pos = 0;
    while (PyDict_Next(kw.ptr(), &pos, &key, &value)) {
      int which = -1;
      for (int i = 0; i < 6 && which < 0; ++i)
        if (key == names[i]) which = i;
      for (int i = 0; i < 6 && which < 0; ++i)
        if (PyUnicode_Check(key) && PyUnicode_Compare(key, names[i]) == 0) which = i;
      const py::handle v(value);
      switch (which) {
        case 0: image_feature = py::reinterpret_borrow<py::object>(v); break;
        case 1: pose_feature = py::reinterpret_borrow<py::object>(v); break;
        case 2: patch_features = py::reinterpret_borrow<py::object>(v); break;
        case 3: routing_query = py::reinterpret_borrow<py::object>(v); break;
        case 4: update = flag(v, "update"); break;
        case 5: check_finite = flag(v, "check_finite"); break;
        default:
          throw py::type_error("afg: Rule.update() got an unexpected keyword argument '" + std::string(py::str(key)) +
                               "' (expected image_feature, pose_feature, patch_features, routing_query, update, "
                               "check_finite)");
      }
    }
  }

  static bool flag(py::handle v, const char* name) {
    if (v.ptr() == Py_True) return true;
    if (v.ptr() == Py_False) return false;
    if (std::strcmp(Py_TYPE(v.ptr())->tp_name, "numpy.bool_") == 0) return PyObject_IsTrue(v.ptr()) == 1;
    // not None, 0 or "no": a flag that decides whether S is written is given as a bool or not at all
    throw py::type_error(std::string("afg: Rule.update(): ") + name + ": expected a bool, got " +
                         std::string(py::str(py::type::handle_of(v))));
  }
};

#if AFG_PYTHON_HAS_CUDA
/// The stream CUDA work on `S` is queued on: torch's current stream of its device for a torch tensor (ordered after
/// the work that produced it), else the legacy default stream (null).
void* cuda_stream_of(py::handle S_obj, int device) {
  PyObject* torch_cuda = PyImport_GetModule(py::str("torch.cuda").ptr());
  if (torch_cuda == nullptr) {
    PyErr_Clear();
    return nullptr;
  }
  py::object cuda = py::reinterpret_steal<py::object>(torch_cuda);
  if (!py::hasattr(S_obj, "is_cuda")) return nullptr;
  const auto handle = cuda.attr("current_stream")(device).attr("cuda_stream").cast<std::uintptr_t>();
  return reinterpret_cast<void*>(handle);
}
#endif

/// Rule.update with S and Ŝ on a CUDA device: α, β and G formed on the host (update_elsewhere), the update and its
/// norms by the library's CUDA executor where S lives (cuda_update.hpp); nothing written when it raises.
template <class R, class T>
FrameReport update_on_cuda(const R& rule, GateState<T>& st, py::handle S_obj, Borrowed& S, Borrowed& S_hat,
                           const FrameSignals<T>& sig, bool check_finite) {
  if (!S.on_cuda() || !S_hat.on_cuda() || S.cuda_device() != S_hat.cuda_device())
    throw py::value_error("afg: S and S_hat: expected both on the same CUDA device (or both on the host), got S on " +
                          (S.on_cuda() ? "CUDA device " + std::to_string(S.cuda_device()) : std::string("the host")) +
                          " and S_hat on " +
                          (S_hat.on_cuda() ? "CUDA device " + std::to_string(S_hat.cuda_device()) : std::string("the host")));
  if (rule.needs().candidate)
    throw py::value_error("afg: rule '" + rule.spec() + "' reads the candidate state Ŝ on the host (TTSA3R, MeMix): "
                          "expected host tensors for it, got CUDA ones; pass S.cpu() and S_hat.cpu() and copy S back");
  S.require<T>(2);
  S_hat.require<T>(2);
  const Index N = S.extent(0), d = S.extent(1);
  if (S_hat.extent(0) != N || S_hat.extent(1) != d)
    throw ShapeError("S_hat", std::to_string(N) + " x " + std::to_string(d) + " (the shape of S)",
                     std::to_string(S_hat.extent(0)) + " x " + std::to_string(S_hat.extent(1)));
  if (N != st.shape.tokens || d != st.shape.channels)
    throw ShapeError("S", std::to_string(st.shape.tokens) + " x " + std::to_string(st.shape.channels) +
                              " (the state's GateShape tokens x channels)",
                     std::to_string(N) + " x " + std::to_string(d));
#if AFG_PYTHON_HAS_CUDA
  T* s = static_cast<T*>(S.data());
  const T* s_hat = static_cast<const T*>(S_hat.data());
  const int device = S.cuda_device();
  void* stream = cuda_stream_of(S_obj, device);
  py::gil_scoped_release nogil;
  if (check_finite && !cuda::all_finite(static_cast<const T*>(s), s_hat, N, d, device, stream))
    throw NumericError("afg: state S or candidate state Ŝ (CUDA memory): expected finite values, got NaN or Inf");
  return rule.update_elsewhere(st, sig, [&](const T* G) { return cuda::apply(s, s_hat, G, N, d, device, stream); });
#else
  (void)S_obj, (void)sig, (void)check_finite;
  throw py::value_error("afg: S: this build has no CUDA executor");  // Borrowed refuses CUDA memory before this
#endif
}

FrameReport update(Rule& r, State& s, py::handle S_obj, py::handle S_hat_obj, const py::kwargs& kw) {
  const UpdateKeywords k(kw);
  return visit_rule(r, s, [&](const auto& rule, auto& st) {
    using T = typename std::decay_t<decltype(rule)>::scalar;
    Borrowed S(S_obj, "S", Access::write, Memory::host_or_cuda), S_hat(S_hat_obj, "S_hat", Access::read, Memory::host_or_cuda);
    if (S.on_cuda() || S_hat.on_cuda()) {
      Signals<T> sig(k.image_feature, k.pose_feature, k.patch_features, k.routing_query, k.update);
      return update_on_cuda(rule, st, S_obj, S, S_hat, sig.sig, k.check_finite);
    }
    const MatrixView<T> s_view = S.matrix<T>();
    const MatrixView<const T> s_hat_view = S_hat.matrix<T>();
    Signals<T> sig(k.image_feature, k.pose_feature, k.patch_features, k.routing_query, k.update);
    UpdateOptions opts;
    opts.check_finite = k.check_finite;
    std::optional<py::gil_scoped_release> nogil;
    if (s_view.size() >= g_gil_release_elements) nogil.emplace();
    return rule.update(st, s_view, s_hat_view, sig.sig, opts);
  });
}

/// _bench_update: `repeats` calls of update in C++ on the same buffers (each a frame without observations, as a
/// Python loop of rule.update calls); seconds per call.
double bench_update(Rule& r, State& s, py::handle S_obj, py::handle S_hat_obj, int repeats,
                    const py::object& image_feature, const py::object& pose_feature) {
  if (repeats < 1) throw py::value_error("afg: _bench_update: expected repeats >= 1, got " + std::to_string(repeats));
  return visit_rule(r, s, [&](const auto& rule, auto& st) {
    using T = typename std::decay_t<decltype(rule)>::scalar;
    Borrowed S(S_obj, "S", Access::write), S_hat(S_hat_obj, "S_hat", Access::read);
    const MatrixView<T> s_view = S.matrix<T>();
    const MatrixView<const T> s_hat_view = S_hat.matrix<T>();
    Signals<T> sig(image_feature, pose_feature, py::none(), py::none(), true);
    py::gil_scoped_release nogil;
    double sink = 0;
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < repeats; ++i) sink += rule.update(st, s_view, s_hat_view, sig.sig).alpha;
    const auto t1 = std::chrono::steady_clock::now();
    if (sink < 0) throw py::value_error("afg: _bench_update: negative alpha");  // keeps the loop observable
    return std::chrono::duration<double>(t1 - t0).count() / repeats;
  });
}

std::string shape_repr(const GateShape& s) {
  return "GateShape(tokens=" + std::to_string(s.tokens) + ", channels=" + std::to_string(s.channels) +
         ", image_feature_dim=" + std::to_string(s.image_feature_dim) + ", pose_feature_dim=" +
         std::to_string(s.pose_feature_dim) + ", patches=" + std::to_string(s.patches) + ", layers=" +
         std::to_string(s.layers) + ", heads=" + std::to_string(s.heads) + ", head_dim=" + std::to_string(s.head_dim) +
         ")";
}

}  // namespace

AnyRule<float> rule_f32(py::handle rule_or_spec) {
  if (py::isinstance<py::str>(rule_or_spec)) return make_rule<float>(rule_or_spec.cast<std::string>());
  const Rule& r = rule_or_spec.cast<const Rule&>();
  if (const auto* f = std::get_if<AnyRule<float>>(&r.rule)) return *f;
  throw py::type_error("afg: rule: expected a float32 rule (the reference model runs in float32), got a float64 one");
}

void bind_gates(py::module_& m) {
  py::class_<GateShape>(m, "GateShape", "Sizes of one stream (afg/gate/signals.hpp); fields a rule does not need may stay 0.")
      .def(py::init([](Index tokens, Index channels, Index image_feature_dim, Index pose_feature_dim, Index patches,
                       Index layers, Index heads, Index head_dim) {
             return GateShape{tokens, channels, image_feature_dim, pose_feature_dim, patches, layers, heads, head_dim};
           }),
           py::kw_only(), py::arg("tokens") = 0, py::arg("channels") = 0, py::arg("image_feature_dim") = 0,
           py::arg("pose_feature_dim") = 0, py::arg("patches") = 0, py::arg("layers") = 0, py::arg("heads") = 0,
           py::arg("head_dim") = 0)
      .def_readwrite("tokens", &GateShape::tokens)
      .def_readwrite("channels", &GateShape::channels)
      .def_readwrite("image_feature_dim", &GateShape::image_feature_dim)
      .def_readwrite("pose_feature_dim", &GateShape::pose_feature_dim)
      .def_readwrite("patches", &GateShape::patches)
      .def_readwrite("layers", &GateShape::layers)
      .def_readwrite("heads", &GateShape::heads)
      .def_readwrite("head_dim", &GateShape::head_dim)
      .def("__repr__", &shape_repr);

  py::class_<RuleNeeds>(m, "RuleNeeds", "Which signals a rule reads.")
      .def_readonly("image_feature", &RuleNeeds::image_feature)
      .def_readonly("pose_feature", &RuleNeeds::pose_feature)
      .def_readonly("attention", &RuleNeeds::attention)
      .def_readonly("attention_logits", &RuleNeeds::attention_logits)
      .def_readonly("patch_features", &RuleNeeds::patch_features)
      .def_readonly("routing_query", &RuleNeeds::routing_query)
      .def_readonly("previous_candidate", &RuleNeeds::previous_candidate)
      .def_readonly("candidate", &RuleNeeds::candidate);

  py::class_<FrameReport>(m, "FrameReport", "What one update did (afg/gate/signals.hpp).")
      .def_readonly("frame", &FrameReport::frame)
      .def_readonly("bypass", &FrameReport::bypass)
      .def_readonly("update", &FrameReport::update)
      .def_readonly("alpha", &FrameReport::alpha)
      .def_readonly("has_beta", &FrameReport::has_beta)
      .def_readonly("beta_mean", &FrameReport::beta_mean)
      .def_readonly("beta_std", &FrameReport::beta_std)
      .def_readonly("gate_mean", &FrameReport::gate_mean)
      .def_readonly("update_norm", &FrameReport::update_norm)
      .def_readonly("update_norm_per_token", &FrameReport::update_norm_per_token)
      .def("__repr__", [](const FrameReport& r) {
        return "FrameReport(frame=" + std::to_string(r.frame) + ", bypass=" + (r.bypass ? "True" : "False") +
               ", alpha=" + std::to_string(r.alpha) + ", beta_mean=" + std::to_string(r.beta_mean) +
               ", update_norm=" + std::to_string(r.update_norm) + ")";
      });

  py::class_<State>(m, "GateState", "Per-stream gate state, made by Rule.make_state (one thread at a time).")
      .def_property_readonly("frame", [](const State& s) { return std::visit([](const auto& st) { return st.frame; }, s.state); })
      .def_property_readonly("dtype", [](const State& s) { return s.state.index() == 0 ? "float32" : "float64"; })
      .def_property_readonly("shape", [](const State& s) { return std::visit([](const auto& st) { return st.shape; }, s.state); })
      .def_property_readonly("alpha", [](const State& s) { return std::visit([](const auto& st) { return double(st.alpha()); }, s.state); },
                             "α of the last frame")
      .def_property_readonly("beta", [](const State& s) -> py::object {
        return std::visit([](const auto& st) -> py::object {
          if (st.beta().size() == 0) return py::none();
          return copy_vector(st.beta());
        }, s.state);
      }, "β [N] of the last frame that observed attention (a copy), or None")
      .def_property_readonly("gate", [](const State& s) {
        return std::visit([](const auto& st) -> py::object { return copy_vector(st.gate()); }, s.state);
      }, "G [N] of the last frame as applied (a copy)");

  py::class_<Rule>(m, "Rule", "A gate rule of docs/gate-rules.md, e.g. Rule('afg-pose:tau=1.25', dtype='float32').")
      .def(py::init([](const std::string& spec, py::handle dtype) {
             Rule r;
             if (parse_dtype(dtype) == DType::f32) r.rule = make_rule<float>(spec);
             else r.rule = make_rule<double>(spec);
             return r;
           }),
           py::arg("spec"), py::arg("dtype") = "float32")
      .def_property_readonly("spec", &Rule::spec)
      .def_property_readonly("dtype", [](const Rule& r) { return r.rule.index() == 0 ? "float32" : "float64"; })
      .def_property_readonly("needs", [](const Rule& r) { return std::visit([](const auto& x) { return x.needs(); }, r.rule); })
      .def("make_state", [](const Rule& r, const GateShape& shape) {
             return std::visit([&](const auto& x) { return State{x.make_state(shape)}; }, r.rule);
           }, py::arg("shape"))
      .def("begin_frame", [](Rule& r, State& s) {
             visit_rule(r, s, [](const auto& rule, auto& st) { rule.begin_frame(st); });
           }, py::arg("state"))
      .def("observe_attention", [](Rule& r, State& s, Index layer, Index head, py::handle q, py::handle k) {
             visit_rule(r, s, [&](const auto& rule, auto& st) {
               using T = typename std::decay_t<decltype(rule)>::scalar;
               Borrowed bq(q, "q", Access::read), bk(k, "k", Access::read);
               const MatrixView<const T> qv = bq.matrix<T>(), kv = bk.matrix<T>();
               py::gil_scoped_release nogil;
               rule.observe_attention(st, layer, head, qv, kv);
             });
           }, py::arg("state"), py::arg("layer"), py::arg("head"), py::arg("q"), py::arg("k"),
           "One (layer, head): q [N x dh] after RoPE, k [K x dh], K = 1 + P, pose key first.")
      .def("observe_attention_layer", [](Rule& r, State& s, Index layer, py::handle q, py::handle k) {
             visit_rule(r, s, [&](const auto& rule, auto& st) {
               using T = typename std::decay_t<decltype(rule)>::scalar;
               Borrowed bq(q, "q", Access::read), bk(k, "k", Access::read);
               const MatrixView<const T> qv = bq.matrix<T>(), kv = bk.matrix<T>();
               py::gil_scoped_release nogil;
               rule.observe_attention_layer(st, layer, qv, kv);
             });
           }, py::arg("state"), py::arg("layer"), py::arg("q"), py::arg("k"),
           "All heads of one layer: q [N x H*dh], k [K x H*dh] (head h = columns h*dh .. (h+1)*dh).")
      .def("observe_logits", [](Rule& r, State& s, Index layer, Index head, py::handle logits) {
             visit_rule(r, s, [&](const auto& rule, auto& st) {
               using T = typename std::decay_t<decltype(rule)>::scalar;
               Borrowed bl(logits, "logits", Access::read);
               const MatrixView<const T> lv = bl.matrix<T>();
               py::gil_scoped_release nogil;
               rule.observe_logits(st, layer, head, lv);
             });
           }, py::arg("state"), py::arg("layer"), py::arg("head"), py::arg("logits"),
           "One (layer, head) of pre-softmax logits [N x K], pose key first.")
      .def("update", &update, py::arg("state"), py::arg("S"), py::arg("S_hat"),
           "update(state, S, S_hat, *, image_feature=None, pose_feature=None, patch_features=None, "
           "routing_query=None, update=True, check_finite=True)\n"
           "S ← S + α·β ⊙ (Ŝ − S) in place (S: writable C-contiguous [N x d]); returns the FrameReport.")
      .def("reset", [](Rule& r, State& s) { visit_rule(r, s, [](const auto& rule, auto& st) { rule.reset(st); }); },
           py::arg("state"), "The next frame starts a new chunk (bypass).")
      .def("__repr__", [](const Rule& r) {
        return "afg.Rule('" + r.spec() + "', dtype='" + (r.rule.index() == 0 ? "float32" : "float64") + "')";
      });

  m.def("parse_spec", [](const std::string& text) { return make_rule<double>(text).spec(); }, py::arg("text"),
        "The canonical form of a spec (raises SpecError pointing at the fault).");
  m.def("_set_gil_release_elements", [](Index n) { return std::exchange(g_gil_release_elements, n); }, py::arg("n"),
        "Benchmark knob: update() releases the GIL for S of at least n elements; returns the previous n.");
#if AFG_PYTHON_HAS_CUDA
  m.attr("_has_cuda") = true;  // S and S_hat may be CUDA tensors (cuda_update.hpp)
#else
  m.attr("_has_cuda") = false;
#endif
  m.def("_torch_tensor_path", &torch_tensor_path,
        "How torch tensors are read here: 'bridge' (the companion _afg_torch), 'dlpack', or 'torch not imported'.");
  m.def("_set_torch_bridge", &set_torch_bridge_enabled, py::arg("enabled"),
        "Benchmark and test knob: False reads torch tensors through DLPack even where _afg_torch is loaded; returns "
        "the previous setting.");
  m.def("_bench_update", &bench_update, py::arg("rule"), py::arg("state"), py::arg("S"), py::arg("S_hat"),
        py::arg("repeats"), py::kw_only(), py::arg("image_feature") = py::none(), py::arg("pose_feature") = py::none(),
        "Benchmark helper: seconds per update, looped in C++ on the same buffers (bench/python).");
}

}  // namespace afg::python

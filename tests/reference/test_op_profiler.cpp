// model/op_profiler.hpp through model/op_hook.hpp: a profiler installed on a thread times every op and changes
// nothing — a golden trace under it is byte-identical to one without; calls and flops are counted per op
// (hand-computed for one linear and one conv2d); an op another op runs is not counted; the hook leaves with its scope
// and other threads never see it; the CSV and the table carry every op that ran; reset clears. A session step is the
// forward's stages in order, with every op inside one, and the stage timer sums them.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "golden.hpp"
#include "cpu_memory.hpp"
#include "model/op_profiler.hpp"
#include "model/session.hpp"
#include "model/trace.hpp"

using namespace afg::ref;

namespace {
const OpProfile* find(const std::vector<OpProfile>& p, const std::string& op) {
  for (const auto& e : p)
    if (e.op == op) return &e;
  return nullptr;
}
}  // namespace

TEST_CASE("op profiler: one linear and one conv2d, counted and charged, results unchanged") {
  OpProfiler prof(cpu_backend());
  CHECK(prof.profile().empty());
  std::optional<ScopedOpHook> hook(prof);
  // linear: x [3, 4] -> y [3, 5]
  std::vector<float> W(20), b(5, 0.5f), x(12), y1(15), y2(15);
  for (std::size_t i = 0; i < W.size(); ++i) W[i] = 0.1f * float(i) - 1;
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = 0.25f * float(i);
  LinearW w{W.data(), b.data(), 5, 4};
  const BackendMatrix<const float> X(cpu_mem(x.data()), 3, 4);
  cpu_backend().linear(X, w, BackendMatrix<float>(cpu_mem(y1.data()), 3, 5));
  // conv2d: x [2, 5, 6], 3x3, 4 outputs, stride 1, pad 1 -> [4, 5, 6]
  std::vector<float> cw(4 * 2 * 9), cx(2 * 30), cy1(4 * 30), cy2(4 * 30);
  for (std::size_t i = 0; i < cw.size(); ++i) cw[i] = 0.01f * float(i % 13) - 0.05f;
  for (std::size_t i = 0; i < cx.size(); ++i) cx[i] = float(i % 7) - 3;
  ConvW c{cw.data(), nullptr, 4, 2, 3, 3};
  const BackendMaps<const float> CX(cpu_mem(cx.data()), 2, 5, 6);
  const BackendMaps<float> CY1(cpu_mem(cy1.data()), 4, 5, 6), CY2(cpu_mem(cy2.data()), 4, 5, 6);
  cpu_backend().conv2d(CX, c, 1, 1, CY1);
  cpu_backend().conv2d(CX, c, 1, 1, CY1);
  hook.reset();  // not counted from here on
  cpu_backend().linear(X, w, BackendMatrix<float>(cpu_mem(y2.data()), 3, 5));
  cpu_backend().conv2d(CX, c, 1, 1, CY2);
  CHECK(y1 == y2);
  CHECK(cy1 == cy2);

  const auto p = prof.profile();
  REQUIRE(p.size() == 2);
  CHECK(p[0].seconds >= p[1].seconds);  // the most time first
  const OpProfile* lin = find(p, "linear");
  const OpProfile* conv = find(p, "conv2d");
  REQUIRE(lin != nullptr);
  REQUIRE(conv != nullptr);
  CHECK(lin->calls == 1);
  CHECK(lin->flops == 2.0 * 3 * 4 * 5);
  CHECK(conv->calls == 2);
  CHECK(conv->flops == 2 * (2.0 * 4 * 2 * 9 * 5 * 6));

  const std::string csv = profile_csv(p, 2);
  CHECK(csv.rfind("op,calls,seconds,seconds_per_frame,share,gflops_per_s\n", 0) == 0);
  // every row's derived columns from the profile's own seconds: s/frame = seconds / 2 frames, share = seconds / Σ
  const double total = lin->seconds + conv->seconds;
  std::istringstream rows(csv);
  std::string row;
  std::getline(rows, row);
  int checked = 0;
  while (std::getline(rows, row)) {
    char op[32] = {};
    long long calls = 0;
    double sec = 0, per_frame = 0, share = 0, gflops = 0;
    REQUIRE(std::sscanf(row.c_str(), "%31[^,],%lld,%lf,%lf,%lf,%lf", op, &calls, &sec, &per_frame, &share, &gflops) == 6);
    const OpProfile* e = find(p, op);
    REQUIRE(e != nullptr);
    CHECK(calls == e->calls);
    CHECK(std::fabs(sec - e->seconds) <= 5e-7);
    CHECK(std::fabs(per_frame - e->seconds / 2) <= 5e-7);
    CHECK(std::fabs(share - (total > 0 ? e->seconds / total : 0.0)) <= 5e-5);
    ++checked;
  }
  CHECK(checked == 2);
  CHECK(csv.find("\nconv2d,2,") != std::string::npos);
  CHECK(csv.find("\nlinear,1,") != std::string::npos);
  const std::string table = profile_table(p, 2);
  CHECK(table.find("linear") != std::string::npos);
  CHECK(table.find("all ops") != std::string::npos);

  prof.reset();
  CHECK(prof.profile().empty());
}

TEST_CASE("op profiler: a golden trace under it is byte-identical and every op of the network is charged") {
  for (const char* set : {"golden_linear", "golden_dpt"}) {
    INFO(std::string(set));
    const std::string dir = afg::test::golden_dir(set);
    const auto model = Model::load(dir, cpu_backend());
    const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
    TraceOptions opt;
    opt.rule = "ttt3r";
    OpProfiler prof(cpu_backend());
    std::vector<std::uint8_t> a;
    {
      const ScopedOpHook hook(prof);
      a = run_trace(model, inputs, opt).to_bytes();
    }
    const auto b = run_trace(model, inputs, opt).to_bytes();
    CHECK(a == b);
    const auto p = prof.profile();
    for (const char* op : {"linear", "layernorm", "attention", "rope2d", "gelu", "allocate", "column_mean"}) {
      INFO(std::string(op));
      const OpProfile* e = find(p, op);
      REQUIRE(e != nullptr);
      CHECK(e->calls > 0);
    }
    const bool dpt = std::string(set) == "golden_dpt";
    CHECK((find(p, "conv2d") != nullptr) == dpt);  // only the DPT heads convolve
    const OpProfile* lin = find(p, "linear");
    CHECK(lin->flops > 0);
  }
}

namespace {
// Records the hook calls: every end closes the op that began last, and no op begins inside another.
struct RecordingHook final : OpHook {
  std::vector<std::string> ops;
  int open = 0, nested = 0, mismatched = 0;
  std::string current;
  void op_begin(const char* op) override {
    nested += open > 0;
    ++open;
    current = op;
  }
  void op_end(const char* op, double) override {
    mismatched += current != op;
    --open;
    ops.push_back(op);
  }
};
// A backend whose linear is two public ops of the CPU backend (a copy, then the CPU's linear): one op to a hook. Its
// add throws.
struct ComposedBackend final : Backend {
  const char* name() const override { return "composed"; }
  bool host_memory() const override { return true; }

 protected:
#define AFG_FORWARD(ret, op, params, args) \
  ret do_##op params const override { return cpu_backend().op args; }
  AFG_FORWARD(BackendPtr<float>, allocate, (std::size_t n), (n))
  AFG_FORWARD(void, release, (BackendPtr<float> p), (p))
  AFG_FORWARD(void, upload, (BackendPtr<float> d, const float* h, std::size_t n), (d, h, n))
  AFG_FORWARD(void, download, (float* h, BackendPtr<const float> s, std::size_t n), (h, s, n))
  AFG_FORWARD(void, copy, (BackendPtr<float> d, BackendPtr<const float> s, std::size_t n), (d, s, n))
  void do_linear(BackendMatrix<const float> x, const LinearW& w, BackendMatrix<float> y, bool acc) const override {
    std::vector<float> staged(static_cast<std::size_t>(x.rows()) * x.cols());
    cpu_backend().copy(cpu_mem(staged.data()), x.data(), staged.size());
    cpu_backend().linear(BackendMatrix<const float>(cpu_mem(staged.data()), x.rows(), x.cols()), w, y, acc);
  }
  AFG_FORWARD(void, layernorm, (BackendMatrix<const float> x, const NormW& w, float e, BackendMatrix<float> y), (x, w, e, y))
  AFG_FORWARD(void, gelu, (BackendPtr<float> x, std::size_t n), (x, n))
  AFG_FORWARD(void, rope2d, (BackendMatrix<float> x, int h, const std::int64_t* p, float b, bool f), (x, h, p, b, f))
  AFG_FORWARD(void, attention,
              (BackendMatrix<const float> q, BackendMatrix<const float> k, BackendMatrix<const float> v, int h,
               BackendMatrix<float> o),
              (q, k, v, h, o))
  AFG_FORWARD(void, conv2d, (BackendMaps<const float> x, const ConvW& c, int s, int p, BackendMaps<float> y), (x, c, s, p, y))
  AFG_FORWARD(void, conv_transpose2d, (BackendMaps<const float> x, const ConvW& c, BackendMaps<float> y), (x, c, y))
  AFG_FORWARD(void, upsample2x, (BackendMaps<const float> x, BackendMaps<float> y), (x, y))
  void do_add(BackendPtr<float>, BackendPtr<const float>, std::size_t) const override {
    throw std::runtime_error("composed: add fails");
  }
  AFG_FORWARD(void, add_row, (BackendMatrix<float> x, BackendPtr<const float> v), (x, v))
  AFG_FORWARD(void, column_mean, (BackendMatrix<const float> x, BackendPtr<float> m), (x, m))
  AFG_FORWARD(void, silu, (BackendPtr<const float> x, BackendPtr<float> y, std::size_t n), (x, y, n))
  AFG_FORWARD(void, modulate, (BackendMatrix<float> x, BackendPtr<const float> s, BackendPtr<const float> c), (x, s, c))
  AFG_FORWARD(void, relu, (BackendPtr<const float> x, BackendPtr<float> y, std::size_t n), (x, y, n))
  AFG_FORWARD(void, transpose, (BackendMatrix<const float> x, BackendMatrix<float> y), (x, y))
  AFG_FORWARD(void, crop, (BackendMaps<const float> x, BackendMaps<float> y), (x, y))
  AFG_FORWARD(void, unpatchify, (BackendMatrix<const float> x, int p, BackendMaps<float> y), (x, p, y))
  AFG_FORWARD(void, attention_mean,
              (BackendMatrix<const float> q, BackendMatrix<const float> k, int h, BackendPtr<double> x, bool a),
              (q, k, h, x, a))
  AFG_FORWARD(bool, all_finite, (BackendMatrix<const float> a, BackendMatrix<const float> b), (a, b))
  AFG_FORWARD(afg::UpdateNorms, gated_update, (BackendMatrix<float> S, BackendMatrix<const float> H, const float* G),
              (S, H, G))
#undef AFG_FORWARD
};
}  // namespace

TEST_CASE("op hook: the outermost op only, balanced, gone with its scope, not seen by other threads") {
  std::vector<float> W(20, 0.5f), b(5, 0.0f), x(12, 1.0f), y(15), y_other(15);
  const LinearW w{W.data(), b.data(), 5, 4};
  const BackendMatrix<const float> X(cpu_mem(x.data()), 3, 4);
  const ComposedBackend composed;
  RecordingHook rec;
  {
    const ScopedOpHook hook(rec);
    composed.linear(X, w, BackendMatrix<float>(cpu_mem(y.data()), 3, 5));  // a copy and a linear inside: one op
    CHECK(y[0] == 2.0f);  // 4 · 0.5 · 1, through the composed backend
    std::thread other([&] { cpu_backend().linear(X, w, BackendMatrix<float>(cpu_mem(y_other.data()), 3, 5)); });
    other.join();
    RecordingHook inner;
    {
      const ScopedOpHook nested(inner);  // replaces rec on this thread while it lives
      cpu_backend().gelu(cpu_mem(y.data()), y.size());
    }
    CHECK(inner.ops == std::vector<std::string>{"gelu"});
    cpu_backend().relu(cpu_mem(y.data()), cpu_mem(y.data()), y.size());  // rec again
  }
  cpu_backend().relu(cpu_mem(y.data()), cpu_mem(y.data()), y.size());  // no hook
  CHECK(rec.ops == std::vector<std::string>{"linear", "relu"});
  CHECK(rec.nested == 0);
  CHECK(rec.mismatched == 0);
  CHECK(rec.open == 0);
  // an op refused by its contract never reaches the hook; one whose backend throws begins and never ends, and the
  // next op is reported again
  {
    const ScopedOpHook hook(rec);
    CHECK_THROWS_AS(cpu_backend().linear(X, w, BackendMatrix<float>(cpu_mem(y.data()), 2, 5)), ModelError);
    CHECK(rec.open == 0);
    CHECK_THROWS_AS(composed.add(cpu_mem(y.data()), cpu_mem(x.data()), 4), std::runtime_error);
    CHECK(rec.open == 1);  // begun, never ended
    rec.open = 0;
    cpu_backend().gelu(cpu_mem(y.data()), y.size());
  }
  CHECK(rec.ops.back() == "gelu");
  CHECK(rec.nested == 0);
}

namespace {
// Records the stages and whether every op ran inside one.
struct StageRecorder final : OpHook {
  std::vector<std::string> events;  // "+stage" / "-stage"
  int open = 0, ops_outside = 0, ops = 0;
  void op_begin(const char*) override { ops_outside += open == 0, ++ops; }
  void op_end(const char*, double) override {}
  void stage_begin(const char* stage) override { events.push_back(std::string("+") + stage), ++open; }
  void stage_end(const char* stage) override { events.push_back(std::string("-") + stage), --open; }
};
}  // namespace

TEST_CASE("stages: a session step is the forward's stages in order, every op inside one; the stage timer sums them") {
  const auto model = Model::random("tiny", 7, cpu_backend());
  Session session(model, "ttt3r");
  const int H = 48, W = 64;
  std::vector<float> img(3 * H * W);
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = std::sin(0.1f * float(i));
  session.step({img.data(), H, W, true});  // sizes the buffers: the next steps allocate nothing
  StageRecorder rec;
  {
    const ScopedOpHook hook(rec);
    session.step({img.data(), H, W, true});
  }
  const std::vector<std::string> want = {"+encoder", "-encoder", "+pose_retriever", "-pose_retriever", "+decoder",
                                         "-decoder", "+heads", "-heads", "+pose_retriever", "-pose_retriever",
                                         "+gate", "-gate"};
  CHECK(rec.events == want);
  CHECK(rec.ops > 0);
  CHECK(rec.ops_outside == 0);
  StageTimer timer(cpu_backend());
  {
    const ScopedOpHook hook(timer);
    for (int t = 0; t < 3; ++t) session.step({img.data(), H, W, true});
  }
  CHECK(timer.stages() == std::vector<std::string>{"encoder", "pose_retriever", "decoder", "heads", "gate"});
  for (const std::string& stage : timer.stages()) CHECK(timer.seconds(stage) > 0);
  CHECK(timer.seconds("no such stage") == 0);
  timer.reset();
  CHECK(timer.stages().empty());
}

TEST_CASE("stages: a stage left by an exception begins and never ends; with no hook a stage is nothing") {
  StageRecorder rec;
  {
    const ScopedOpHook hook(rec);
    try {
      const Stage stage("encoder");
      throw std::runtime_error("fails inside the stage");
    } catch (const std::runtime_error&) {
    }
    { const Stage stage("heads"); }
  }
  { const Stage stage("gate"); }  // no hook: nothing to tell
  CHECK(rec.events == std::vector<std::string>{"+encoder", "+heads", "-heads"});
}

// model/profiling_backend.hpp: the wrapper times every op and changes nothing — a golden trace through it is
// byte-identical to the CPU's; calls and flops are counted per op (hand-computed for one linear and one conv2d); the
// CSV and the table carry every op that ran; reset clears.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "golden.hpp"
#include "cpu_memory.hpp"
#include "model/profiling_backend.hpp"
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

TEST_CASE("profiling backend: one linear and one conv2d, counted and charged, results the inner backend's") {
  const auto prof_owner = make_profiling_backend(cpu_backend());
  ProfilingBackend& prof = *prof_owner;
  CHECK(std::string(prof.name()) == "cpu");
  CHECK(prof.host_memory());
  CHECK(prof.profile().empty());
  // linear: x [3, 4] -> y [3, 5]
  std::vector<float> W(20), b(5, 0.5f), x(12), y1(15), y2(15);
  for (std::size_t i = 0; i < W.size(); ++i) W[i] = 0.1f * float(i) - 1;
  for (std::size_t i = 0; i < x.size(); ++i) x[i] = 0.25f * float(i);
  LinearW w{W.data(), b.data(), 5, 4};
  const BackendMatrix<const float> X(cpu_mem(x.data()), 3, 4);
  prof.linear(X, w, BackendMatrix<float>(cpu_mem(y1.data()), 3, 5));
  cpu_backend().linear(X, w, BackendMatrix<float>(cpu_mem(y2.data()), 3, 5));
  CHECK(y1 == y2);
  // conv2d: x [2, 5, 6], 3x3, 4 outputs, stride 1, pad 1 -> [4, 5, 6]
  std::vector<float> cw(4 * 2 * 9), cx(2 * 30), cy1(4 * 30), cy2(4 * 30);
  for (std::size_t i = 0; i < cw.size(); ++i) cw[i] = 0.01f * float(i % 13) - 0.05f;
  for (std::size_t i = 0; i < cx.size(); ++i) cx[i] = float(i % 7) - 3;
  ConvW c{cw.data(), nullptr, 4, 2, 3, 3};
  const BackendMaps<const float> CX(cpu_mem(cx.data()), 2, 5, 6);
  const BackendMaps<float> CY1(cpu_mem(cy1.data()), 4, 5, 6), CY2(cpu_mem(cy2.data()), 4, 5, 6);
  prof.conv2d(CX, c, 1, 1, CY1);
  prof.conv2d(CX, c, 1, 1, CY1);
  cpu_backend().conv2d(CX, c, 1, 1, CY2);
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

TEST_CASE("profiling backend: a golden trace through it is byte-identical and every op of the network is charged") {
  for (const char* set : {"golden_linear", "golden_dpt"}) {
    INFO(std::string(set));
    const std::string dir = afg::test::golden_dir(set);
    const auto prof_owner = make_profiling_backend(cpu_backend());
    ProfilingBackend& prof = *prof_owner;
    const auto on_cpu = Model::load(dir, cpu_backend());
    const auto profiled = Model::load(dir, prof);
    const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
    TraceOptions opt;
    opt.rule = "ttt3r";
    prof.reset();
    const auto a = run_trace(profiled, inputs, opt).to_bytes();
    const auto b = run_trace(on_cpu, inputs, opt).to_bytes();
    CHECK(a == b);
    const auto p = prof.profile();
    for (const char* op : {"linear", "layernorm", "attention", "rope2d", "gelu"}) {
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

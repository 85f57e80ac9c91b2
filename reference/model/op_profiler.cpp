#include "model/op_profiler.hpp"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <string>

namespace afg::ref {

namespace {
double d(long long v) { return static_cast<double>(v); }

struct Row {
  double seconds_per_frame, share, gflops;
};
/// Per-op figures: time per frame (frames > 0), share of the summed time, GFLOP/s (0 for the ops that count none).
std::vector<Row> rows_of(const std::vector<OpProfile>& profile, long long frames, double& total) {
  total = 0;
  for (const auto& p : profile) total += p.seconds;
  std::vector<Row> rows;
  for (const auto& p : profile)
    rows.push_back({p.seconds / (frames > 0 ? d(frames) : 1.0), total > 0 ? p.seconds / total : 0.0,
                    p.flops > 0 && p.seconds > 0 ? p.flops / p.seconds * 1e-9 : 0.0});
  return rows;
}
}  // namespace

std::string profile_csv(const std::vector<OpProfile>& profile, long long frames) {
  double total = 0;
  const auto rows = rows_of(profile, frames, total);
  std::string out = "op,calls,seconds,seconds_per_frame,share,gflops_per_s\n";
  char line[192];
  for (std::size_t i = 0; i < rows.size(); ++i) {
    std::snprintf(line, sizeof line, "%s,%lld,%.6f,%.6f,%.4f,%.2f\n", profile[i].op.c_str(), profile[i].calls,
                  profile[i].seconds, rows[i].seconds_per_frame, rows[i].share, rows[i].gflops);
    out += line;
  }
  return out;
}

std::string profile_table(const std::vector<OpProfile>& profile, long long frames) {
  double total = 0;
  const auto rows = rows_of(profile, frames, total);
  char line[192];
  std::snprintf(line, sizeof line, "%-18s %9s %10s %10s %7s %9s\n", "op", "calls", "seconds", "s/frame", "share",
                "GFLOP/s");
  std::string out = line;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    std::snprintf(line, sizeof line, "%-18s %9lld %10.4f %10.4f %6.1f%% %9.1f\n", profile[i].op.c_str(),
                  profile[i].calls, profile[i].seconds, rows[i].seconds_per_frame, 100 * rows[i].share, rows[i].gflops);
    out += line;
  }
  std::snprintf(line, sizeof line, "%-18s %9s %10.4f %10.4f\n", "all ops", "", total,
                total / (frames > 0 ? d(frames) : 1.0));
  return out + line;
}

namespace {
/// The wall time since start, once the backend has finished what was queued (a no-op on a host-memory backend).
double finished_since(const BackendMemory& backend, std::chrono::steady_clock::time_point start) {
  backend.synchronize();
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}
/// The entry named `name`, appended (zeroed) when there is none yet.
OpProfile& entry(std::vector<OpProfile>& entries, const char* name) {
  auto it = std::find_if(entries.begin(), entries.end(), [&](const OpProfile& e) { return e.op == name; });
  return it != entries.end() ? *it : entries.emplace_back(OpProfile{name, 0, 0, 0});
}
}  // namespace

void OpProfiler::op_begin(const char*) {
  backend_.synchronize();  // what was queued before is not this op's
  start_ = std::chrono::steady_clock::now();
}

void OpProfiler::op_end(const char* op, double flops) {
  const double seconds = finished_since(backend_, start_);
  OpProfile& e = entry(stats_, op);
  e.calls += 1;
  e.seconds += seconds;
  e.flops += flops;
}

std::vector<OpProfile> OpProfiler::profile() const {
  std::vector<OpProfile> out = stats_;
  std::stable_sort(out.begin(), out.end(),
                   [](const OpProfile& a, const OpProfile& b) { return a.seconds > b.seconds; });
  return out;
}

void StageTimer::stage_begin(const char*) {
  backend_.synchronize();  // what was queued before is not this stage's
  start_ = std::chrono::steady_clock::now();
}

void StageTimer::stage_end(const char* stage) {
  const double seconds = finished_since(backend_, start_);
  OpProfile& e = entry(totals_, stage);
  e.calls += 1;
  e.seconds += seconds;
}

double StageTimer::seconds(const std::string& stage) const {
  for (const auto& t : totals_)
    if (t.op == stage) return t.seconds;
  return 0;
}

std::vector<std::string> StageTimer::stages() const {
  std::vector<std::string> out;
  for (const auto& t : totals_) out.push_back(t.op);
  return out;
}

}  // namespace afg::ref

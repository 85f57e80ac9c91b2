// Where a frame's time goes, two OpHooks (model/op_hook.hpp) for the thread they are installed on.
//
// OpProfiler (`afg run --profile`): per op, the calls, the wall time and the arithmetic:
//
//   seconds(op) = Σ over calls of the wall time from op_begin to op_end, each end after backend.synchronize() on a
//                 device backend, so that a kernel is charged to the op that queued it
//   flops(op)   = Σ over calls of the op's flops (model/op_hook.hpp)
//
// Profiling changes no result: the ops run as they would. Synchronising after every op removes the overlap a device
// backend would otherwise have, so its profile is a little slower than an unprofiled run.
//
//   OpProfiler profiler(backend);
//   { ScopedOpHook hook(profiler); session.step(...); ... }
//   std::cout << profile_table(profiler.profile(), frames);
//
// StageTimer (the model benchmark): per stage of the forward (Session::forward: encoder, pose_retriever, decoder,
// heads, gate), the wall time from stage_begin to stage_end, summed over its runs; each end after
// backend.synchronize() (a device backend's ops are waited for once per stage, not per op, so a timed run keeps its
// overlap within a stage).
#pragma once

#include <chrono>
#include <string>
#include <vector>

#include "model/backend.hpp"
#include "model/op_hook.hpp"

namespace afg::ref {

struct OpProfile {
  std::string op;
  long long calls = 0;
  double seconds = 0;
  double flops = 0;  ///< 0 for the ops that count none (memory and element ops)
};

/// The profile as CSV (op,calls,seconds,seconds_per_frame,share,gflops_per_s) and as an aligned table for a terminal;
/// frames > 0 divides the time per frame; share is of the time summed over all ops.
std::string profile_csv(const std::vector<OpProfile>& profile, long long frames);
std::string profile_table(const std::vector<OpProfile>& profile, long long frames);

class OpProfiler final : public OpHook {
 public:
  /// backend: the one whose queue each op's end waits for (a host-memory backend's synchronize is a no-op).
  explicit OpProfiler(const BackendMemory& backend) : backend_(backend) {}
  /// Every op seen at least once since construction or reset(), the most time first.
  std::vector<OpProfile> profile() const;
  void reset() { stats_.clear(); }

  void op_begin(const char* op) override;
  void op_end(const char* op, double flops) override;

 private:
  const BackendMemory& backend_;
  std::vector<OpProfile> stats_;  // in the order first seen
  std::chrono::steady_clock::time_point start_;
};

class StageTimer final : public OpHook {
 public:
  /// backend: the one whose queue each stage's end waits for.
  explicit StageTimer(const BackendMemory& backend) : backend_(backend) {}
  /// Seconds summed over the runs of `stage` since construction or reset() (0 for a stage never run).
  double seconds(const std::string& stage) const;
  /// The stages seen, in the order first seen.
  std::vector<std::string> stages() const;
  void reset() { totals_.clear(); }

  void op_begin(const char*) override {}
  void op_end(const char*, double) override {}
  void stage_begin(const char* stage) override;
  void stage_end(const char* stage) override;

 private:
  const BackendMemory& backend_;
  std::vector<OpProfile> totals_;  // per stage (op: its name), in the order first seen
  std::chrono::steady_clock::time_point start_;
};

}  // namespace afg::ref

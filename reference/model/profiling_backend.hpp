// A Backend that forwards every op to another backend and accumulates, per op, the calls, the wall time and the
// arithmetic done, so a run can say where a frame's time goes (`afg run --profile`, the model benchmark):
//
//   seconds(op) = Σ over calls of the wall time of inner.op(...)   (+ inner.synchronize() on a device backend, so a
//                                                                     kernel is charged to the op that queued it)
//   flops:  linear 2·n·in·out · conv2d 2·out·in·kh·kw·ho·wo · conv_transpose2d 2·in·out·kh·kw·h·w
//           attention 4·nq·nk·hd·heads · attention_mean (2n + m)·cols; the other ops count none
//
// The results are the inner backend's, bit for bit (the wrapper only times). Synchronising after every op removes the
// overlap a device backend would otherwise have, so its profile is a little slower than an unprofiled run. Counters
// are not atomic: profile one session at a time (the network calls ops from one thread).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "model/backend.hpp"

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

/// The profiling wrapper of `inner` (make_profiling_backend): a Backend whose ops are inner's, each one timed.
class ProfilingBackend : public Backend {
 public:
  /// Every op called at least once since construction or reset(), the most time first.
  virtual std::vector<OpProfile> profile() const = 0;
  virtual void reset() = 0;
  virtual const Backend& inner() const = 0;
};

/// A ProfilingBackend over inner (which must outlive it).
std::unique_ptr<ProfilingBackend> make_profiling_backend(const Backend& inner);

}  // namespace afg::ref

// Where a session's tensors live and when they are copied between the host and the backend: above the backend layer,
// the one place that asks whether the backend's memory is the host's (BackendMemory::host_memory; the network goes
// through host_view / host_staging, model/backend.hpp, and never asks).
//
//   host-memory backend (CPU): the forward's tensors f, g, pose_in and Ŝ are FrameResult's (QueryResult's) own vectors;
//       nothing is copied and every field of FrameResult is filled.
//   device backend: they live in backend buffers held here; FrameResult gets host copies of all of them
//       (SessionOptions::full_result) or, with full_result = false, only of what the rule reads: g, pose_in and
//       pose_out always, f for a rule that reads patch features, Ŝ when S is updated on the host; f, Ŝ, S after and
//       memory after are then left empty, never stale.
//   S is updated where it lives: on the backend (update_on_backend: a device backend and a rule that does not read Ŝ
//       on the host: the rule forms G, the backend applies it), else on the host (uploaded before the next decode;
//       S and the memory are MirroredTensors, model/backend.hpp).
//   the decoder's cross-attention: reduced to the mean-key sums on the backend (attention_on_backend: a device
//       backend and a rule that does not read q and k itself), else handed to the rule on the host.
#pragma once

#include <afg/afg.hpp>
#include <vector>

#include "model/session.hpp"

namespace afg::ref {

class Residency {
 public:
  Residency(const BackendMemory& backend, const afg::RuleNeeds& needs, bool full_result);

  bool update_on_backend() const { return update_on_backend_; }
  bool attention_on_backend() const { return attention_on_backend_; }

  // Points s.feat, s.g, s.pose_in, s.state_new at the memory of a K-patch forward whose host side is r (FrameResult
  // or QueryResult: each has its own memory). Sizes r.pos and r.pose_out.
  void place(RunState& s, FrameResult& r, int patches, const ModelConfig& c);
  void place(RunState& s, QueryResult& r, int patches, const ModelConfig& c);

  // After the forward, before the state update: FrameResult's host copies of the frame's tensors (the rules above),
  // pose_out included, and the rule's signals, which view them.
  afg::FrameSignals<float> download_frame(const RunState& s, FrameResult& r, bool update);
  // After the update: r.state_after = S, r.mem_after = the memory (when FrameResult holds every tensor; else left
  // empty).
  void download_after(const MirroredTensor& state, const MirroredTensor& memory, FrameResult& r) const;
  // Every tensor of a query.
  void download_query(const RunState& s, QueryResult& r) const;

 private:
  struct Storage {  // device backends: the forward's tensors
    BackendBuffer feat, g, pose_in, state_new;
  };
  template <class Result>
  void place(RunState& s, Result& r, Storage& storage, int patches, const ModelConfig& c);
  // Backend memory for n floats the host keeps in `host`: `host` itself (resized to n) on a host-memory backend, else
  // `b` (grown to n; `host` is sized when something is downloaded into it).
  BackendPtr<float> memory_for(BackendBuffer& b, std::vector<float>& host, std::size_t n) const;
  // host = p[0, n) (nothing to copy when p is host's memory).
  void to_host(std::vector<float>& host, BackendPtr<const float> p, std::size_t n) const;

  const BackendMemory& be_;
  const afg::RuleNeeds needs_;
  const bool host_memory_;
  const bool copy_all_;  // FrameResult holds every tensor (a host-memory backend, or full_result)
  const bool update_on_backend_, attention_on_backend_;
  Storage frame_, query_;
  std::vector<float> routing_;  // host copy of the routing query (device backends, a rule that reads it)
};

}  // namespace afg::ref

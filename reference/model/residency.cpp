#include "model/residency.hpp"

namespace afg::ref {

Residency::Residency(const BackendMemory& backend, const afg::RuleNeeds& needs, bool full_result)
    : be_(backend),
      needs_(needs),
      host_memory_(backend.host_memory()),
      copy_all_(host_memory_ || full_result),
      update_on_backend_(!host_memory_ && !needs.candidate),
      attention_on_backend_(!host_memory_ && !needs.attention_logits) {}

BackendPtr<float> Residency::memory_for(BackendBuffer& b, std::vector<float>& host, std::size_t n) const {
  if (host_memory_) {
    host.resize(n);
    return host_as_backend(be_, host.data());
  }
  return b.ensure(be_, n);
}

void Residency::to_host(std::vector<float>& host, BackendPtr<const float> p, std::size_t n) const {
  if (host_memory_ && backend_as_host(be_, p) == host.data()) return;
  host.resize(n);
  be_.download(host.data(), p, n);
}

template <class Result>
void Residency::place(RunState& s, Result& r, Storage& storage, int patches, const ModelConfig& c) {
  const int K = patches, E = c.enc_embed_dim, D = c.dec_embed_dim, N = c.state_size;
  r.pos.resize(2 * static_cast<std::size_t>(K));
  r.pose_out.resize(D);
  s.feat = BackendMatrix<float>(memory_for(storage.feat, r.feat, static_cast<std::size_t>(K) * E), K, E);
  s.g = memory_for(storage.g, r.g, E);
  s.pose_in = memory_for(storage.pose_in, r.pose_in, D);
  s.state_new = BackendMatrix<float>(memory_for(storage.state_new, r.state_new, static_cast<std::size_t>(N) * D), N, D);
}

void Residency::place(RunState& s, FrameResult& r, int patches, const ModelConfig& c) {
  place(s, r, frame_, patches, c);
}

void Residency::place(RunState& s, QueryResult& r, int patches, const ModelConfig& c) {
  place(s, r, query_, patches, c);
}

afg::FrameSignals<float> Residency::download_frame(const RunState& s, FrameResult& r, bool update) {
  const int K = s.feat.rows(), E = s.feat.cols(), D = s.state_new.cols();
  if (copy_all_ || needs_.patch_features) to_host(r.feat, s.feat.data(), s.feat.size());
  else r.feat.clear();
  to_host(r.g, s.g, E);
  to_host(r.pose_in, s.pose_in, D);
  if (copy_all_ || !update_on_backend_) to_host(r.state_new, s.state_new.data(), s.state_new.size());
  else r.state_new.clear();
  be_.download(r.pose_out.data(), s.dec.pose_out.data(), D);
  afg::FrameSignals<float> sig;
  sig.image_feature = afg::VectorView<const float>(r.g.data(), E);
  sig.pose_feature = afg::VectorView<const float>(r.pose_out.data(), D);
  if (!r.feat.empty()) sig.patch_features = afg::MatrixView<const float>(r.feat.data(), K, E);
  if (host_memory_ || needs_.routing_query)
    sig.routing_query =
        afg::VectorView<const float>(host_view(be_, s.dec.routing.data(), s.dec.routing.size(), routing_), D);
  sig.update = update;
  return sig;
}

void Residency::download_after(const MirroredTensor& state, const MirroredTensor& memory, FrameResult& r) const {
  if (!copy_all_) {
    r.state_after.clear();
    r.mem_after.clear();
    return;
  }
  r.state_after.resize(state.size());
  state.copy_current(r.state_after.data());
  r.mem_after.resize(memory.size());
  memory.copy_current(r.mem_after.data());
}

void Residency::download_query(const RunState& s, QueryResult& r) const {
  be_.download(r.pose_out.data(), s.dec.pose_out.data(), s.state_new.cols());
  to_host(r.feat, s.feat.data(), s.feat.size());
  to_host(r.g, s.g, s.feat.cols());
  to_host(r.pose_in, s.pose_in, s.state_new.cols());
  to_host(r.state_new, s.state_new.data(), s.state_new.size());
}

}  // namespace afg::ref

// 01_raw_buffer.cpp — the smallest use: gate a raw float* state, S ← S + α·(Ŝ − S), α from the novelty of g.
#include <afg/afg.hpp>
#include <cstdio>
#include <vector>

int main() {
  const int N = 4, d = 3, E = 2;
  std::vector<float> S(N * d, 0.0f), S_hat(N * d), g{1.0f, 2.0f};
  const auto rule = afg::make_rule<float>("alpha-only:img");   // α = σ(‖g_t − g_{t−1}‖ − 1), β = 1
  auto st = rule.make_state(afg::GateShape{N, d, E});
  for (int t = 0; t < 4; ++t) {
    for (auto& v : S_hat) v = float(t + 1);                      // the model's candidate state
    afg::FrameSignals<float> sig;
    sig.image_feature = afg::host_vector<const float>(g.data(), E);  // the same g every frame: α falls
    const auto r = rule.update(st, afg::host_matrix(S.data(), N, d), afg::host_matrix<const float>(S_hat.data(), N, d), sig);
    std::printf("frame %d  alpha %.4f  S[0] %.4f\n", t, r.alpha, S[0]);
  }
}

// 02_eigen_recurrent.cpp — a small recurrent model of our own (not CUT3R) adopting AFG through the Eigen adapter.
//
// Model: a memory of N tokens x d channels reads a stream of frames, each P patches x E features.
//   g_t    = mean_p x_{t,p}                                         (global frame feature, the AFG signal)
//   q      = S_{t-1} W_q,  k = [g_t; x_t] W_k                       (one cross-attention head, "pose" key first)
//   Ŝ_t    = tanh(S_{t-1} W_s + softmax(q kᵀ/√d) [g_t; x_t] W_v)   (candidate state)
//   S_t    = S_{t-1} + α_t β_t ⊙ (Ŝ_t − S_{t-1})                    (afg-img: α from ‖g_t − g_{t−1}‖, β TTT3R-style)
// The stream moves through a scene for 8 frames, then repeats one frame 8 times (a camera at rest), then moves on.
// The table shows α falling to σ(−τ) on the repeated frames, and how much less the state is overwritten there
// than under ttt3r (β only). Runs with no arguments.
#include <afg/afg.hpp>
#include <afg/tensor/eigen.hpp>

#include <cmath>
#include <cstdio>
#include <string>

namespace {

using Mat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using Vec = Eigen::VectorXf;

constexpr int kN = 32, kD = 24, kP = 20, kE = 16, kFrames = 28;

struct Model {
  Mat W_q, W_k, W_v, W_s;  // [d x d], [E x d], [E x d], [d x d]
  Mat S0;                  // [N x d] initial state (distinct tokens)
  Model() {
    std::srand(7);
    W_q = Mat::Random(kD, kD) * 0.5f;
    W_k = Mat::Random(kE, kD) * 0.5f;
    W_v = Mat::Random(kE, kD) * 0.5f;
    W_s = Mat::Random(kD, kD) * 0.4f;
    S0 = Mat::Random(kN, kD);
  }
};

/// Frame t of the stream: smooth features that drift with the camera; frames 8..15 repeat frame 7.
Mat frame_features(int t) {
  const int shown = (t >= 8 && t < 16) ? 7 : t;
  Mat x(kP, kE);
  for (int p = 0; p < kP; ++p)
    for (int e = 0; e < kE; ++e)
      x(p, e) = std::sin(0.8f * float(shown) + 1.3f * float(e)) + 0.4f * std::sin(0.5f * float(shown) + 0.9f * float(p * e));
  return x;
}

struct Stream {
  afg::AnyRule<float> rule;
  afg::GateState<float> st;
  Mat S;
  afg::RunStatistics stats;
  Stream(const std::string& spec, const afg::GateShape& shape, const Mat& S0)
      : rule(afg::make_rule<float>(spec)), st(rule.make_state(shape)), S(S0) {}

  afg::FrameReport step(const Model& m, const Mat& x) {
    const Vec g = x.colwise().mean().transpose();
    Mat y(1 + kP, kE);  // the keys' tokens: g first (our "pose" key), then the patches
    y.row(0) = g.transpose();
    y.bottomRows(kP) = x;
    const Mat q = S * m.W_q, k = y * m.W_k;
    rule.begin_frame(st);
    rule.observe_attention(st, 0, 0, afg::as_matrix(std::as_const(q)), afg::as_matrix(std::as_const(k)));
    Mat a = (q * k.transpose()) / std::sqrt(float(kD));
    a = (a.colwise() - a.rowwise().maxCoeff()).array().exp();
    a.array().colwise() /= a.rowwise().sum().array();
    const Mat S_hat = (S * m.W_s + a * (y * m.W_v)).array().tanh();
    afg::FrameSignals<float> sig;
    sig.image_feature = afg::as_vector(std::as_const(g));
    const auto r = rule.update(st, afg::as_matrix(S), afg::as_matrix(S_hat), sig);
    stats.add(r, st.beta());
    return r;
  }
};

}  // namespace

int main() {
  const Model model;
  afg::GateShape shape;
  shape.tokens = kN;
  shape.channels = kD;
  shape.image_feature_dim = kE;
  shape.layers = 1;
  shape.heads = 1;
  shape.head_dim = kD;
  shape.patches = kP;
  Stream afg_img("afg-img", shape, model.S0), ttt3r("ttt3r", shape, model.S0);

  std::printf("AFG on a small recurrent memory (N=%d tokens, d=%d): rule afg-img vs ttt3r\n\n", kN, kD);
  std::printf("%5s  %-8s  %8s  %8s  %8s  %12s  %12s\n", "frame", "input", "alpha", "beta", "G mean", "|dS| afg-img",
              "|dS| ttt3r");
  for (int t = 0; t < kFrames; ++t) {
    const Mat x = frame_features(t);
    const auto a = afg_img.step(model, x);
    const auto b = ttt3r.step(model, x);
    const char* what = t == 0 ? "first" : (t >= 8 && t < 16) ? "repeated" : "moving";
    std::printf("%5d  %-8s  %8.4f  %8.4f  %8.4f  %12.4f  %12.4f\n", t, what, a.alpha, a.beta_mean, a.gate_mean,
                a.update_norm, b.update_norm);
  }
  const auto s = afg_img.stats.summary(), u = ttt3r.stats.summary();
  std::printf("\nsigma(-tau) at tau = 1: %.4f (alpha on repeated frames)\n", 1.0 / (1.0 + std::exp(1.0)));
  std::printf("beta: median %.4f  p99 %.4f  max %.4f  within-frame std %.4f  std of frame means %.4f\n",
              s.beta_median, s.beta_p99, s.beta_max, s.within_frame_std, s.per_frame_mean_std);
  std::printf("memory horizon: ttt3r 1/beta = %.2f frames; afg-img 1/(alpha_min*beta) = %.2f frames\n",
              u.horizon_beta, s.horizon_afg);
  return 0;
}

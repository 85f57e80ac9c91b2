// A tiny program against the afg package: a ttt3r-free rule on raw buffers (and Eigen when available).
#include <afg/afg.hpp>
#if AFG_CONSUMER_EIGEN
#include <afg/tensor/eigen.hpp>
#endif
#include <cstdio>
#include <vector>

int main() {
  const auto rule = afg::make_rule<float>("alpha-only:pose:tau=0.5");
  afg::GateShape shape;
  shape.tokens = 2;
  shape.channels = 2;
  shape.pose_feature_dim = 2;
  auto st = rule.make_state(shape);
  std::vector<float> S{0, 0, 0, 0}, S_hat{1, 1, 1, 1}, p{1, 1};
  afg::FrameSignals<float> sig;
  sig.pose_feature = afg::host_vector<const float>(p.data(), 2);
  rule.update(st, afg::host_matrix(S.data(), 2, 2), afg::host_matrix<const float>(S_hat.data(), 2, 2), sig);
  std::vector<float> S_hat2{3, 3, 3, 3};
  const auto r = rule.update(st, afg::host_matrix(S.data(), 2, 2), afg::host_matrix<const float>(S_hat2.data(), 2, 2), sig);
  const bool ok = rule.spec() == "alpha-only:pose:tau=0.5" && r.alpha > 0.37 && r.alpha < 0.38 && S[0] > 1.7f && S[0] < 1.8f;
#if AFG_CONSUMER_EIGEN
  Eigen::Matrix<float, 2, 2, Eigen::RowMajor> m = Eigen::Matrix<float, 2, 2, Eigen::RowMajor>::Zero();
  const bool eigen_ok = afg::as_matrix(m).data() == m.data();
#else
  const bool eigen_ok = true;
#endif
  std::printf("consumer: %s (alpha %.4f)\n", ok && eigen_ok ? "ok" : "FAILED", r.alpha);
  return ok && eigen_ok ? 0 : 1;
}

// The C++ side of tests/python/test_gates.py: the same frames through afg::make_rule / AnyRule in a plain C++
// program, so that the Python module's update can be compared with the library's bit for bit.
//
//   afg_py_update_reference SPEC f32|f64 N d E D L H dh P FRAMES IN OUT
//   IN  (scalars of the dtype): S_0 [N x d], then per frame: Ŝ [N x d], g [E], p [D], per layer: q [N x H·dh],
//       k [(1+P) x H·dh]
//   OUT per frame: S after the update [N x d] (dtype), then alpha, beta_mean, gate_mean, update_norm (float64)
// Per frame: begin_frame, observe_attention_layer for each layer, update with g (E > 0) and p (D > 0).
#include <afg/afg.hpp>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

namespace {

template <class T>
std::vector<T> read(std::ifstream& in, std::size_t n) {
  std::vector<T> v(n);
  in.read(reinterpret_cast<char*>(v.data()), static_cast<std::streamsize>(n * sizeof(T)));
  if (!in) throw std::runtime_error("input file too short");
  return v;
}

template <class T>
int run(char** a) {
  const std::string spec = a[1];
  const afg::Index N = std::atol(a[3]), d = std::atol(a[4]), E = std::atol(a[5]), D = std::atol(a[6]),
                   L = std::atol(a[7]), H = std::atol(a[8]), dh = std::atol(a[9]), P = std::atol(a[10]);
  const int frames = std::atoi(a[11]);
  std::ifstream in(a[12], std::ios::binary);
  std::ofstream out(a[13], std::ios::binary);
  const afg::AnyRule<T> rule = afg::make_rule<T>(spec);
  afg::GateState<T> st = rule.make_state(afg::GateShape{N, d, E, D, P, L, H, dh});
  std::vector<T> S = read<T>(in, std::size_t(N * d));
  for (int t = 0; t < frames; ++t) {
    const std::vector<T> S_hat = read<T>(in, std::size_t(N * d)), g = read<T>(in, std::size_t(E)),
                         p = read<T>(in, std::size_t(D));
    rule.begin_frame(st);
    for (afg::Index l = 0; l < L; ++l) {
      const std::vector<T> q = read<T>(in, std::size_t(N * H * dh)), k = read<T>(in, std::size_t((1 + P) * H * dh));
      rule.observe_attention_layer(st, l, afg::MatrixView<const T>(q.data(), N, H * dh),
                                   afg::MatrixView<const T>(k.data(), 1 + P, H * dh));
    }
    afg::FrameSignals<T> sig;
    if (E > 0) sig.image_feature = afg::VectorView<const T>(g.data(), E);
    if (D > 0) sig.pose_feature = afg::VectorView<const T>(p.data(), D);
    const afg::FrameReport r =
        rule.update(st, afg::MatrixView<T>(S.data(), N, d), afg::MatrixView<const T>(S_hat.data(), N, d), sig);
    out.write(reinterpret_cast<const char*>(S.data()), static_cast<std::streamsize>(S.size() * sizeof(T)));
    const double rep[4] = {r.alpha, r.beta_mean, r.gate_mean, r.update_norm};
    out.write(reinterpret_cast<const char*>(rep), sizeof rep);
  }
  return out ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 14) {
    std::cerr << "usage: afg_py_update_reference SPEC f32|f64 N d E D L H dh P FRAMES IN OUT\n";
    return 2;
  }
  try {
    return std::string(argv[2]) == "f64" ? run<double>(argv) : run<float>(argv);
  } catch (const std::exception& e) {
    std::cerr << e.what() << "\n";
    return 1;
  }
}

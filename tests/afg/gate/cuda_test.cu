// Test of afg/gate/cuda.cuh: every device gate reduction against the CPU gate code on the same inputs.
//   α: novelty n for norm=raw/relative/l2 (contiguous and strided f) against NoveltyGate::novelty, and the device α
//      against NoveltyGate::alpha_of;
//   β: the fused-heads layer form and the per-head form against GateRule::observe_attention_layer /
//      observe_attention (x = Σ mean logits; fp32: to T rounding, the CPU multiplies in T) and detail::finalize_beta
//      (β), incl. strided q/k;
//   the non-finite flag, and bad shapes reported as Status.
// Each comparison prints max |error| and NMSE = Σ(got − want)² / Σ want²; fp32 NMSE <= 1e-7 (fp64 <= 1e-20).
// Exits 77 (ctest: skipped) when no CUDA device is present.
#include <afg/afg.hpp>
#include <afg/gate/cuda.cuh>

#include "../common.hpp"

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <string>
#include <vector>

namespace {
int failures = 0;
void check(bool ok, const std::string& what) {
  if (!ok) {
    std::printf("FAILED: %s\n", what.c_str());
    ++failures;
  }
}

/// Device copy of a host vector (freed at scope exit).
template <class T>
struct DeviceBuffer {
  T* ptr = nullptr;
  std::size_t n = 0;
  explicit DeviceBuffer(std::size_t count) : n(count) {
    if (cudaMalloc(&ptr, sizeof(T) * (n ? n : 1)) != cudaSuccess) ptr = nullptr;
    check(ptr != nullptr, "cudaMalloc");
  }
  explicit DeviceBuffer(const std::vector<T>& h) : DeviceBuffer(h.size()) {
    if (ptr) check(cudaMemcpy(ptr, h.data(), sizeof(T) * n, cudaMemcpyHostToDevice) == cudaSuccess, "upload");
  }
  DeviceBuffer(const DeviceBuffer&) = delete;
  DeviceBuffer& operator=(const DeviceBuffer&) = delete;
  ~DeviceBuffer() {
    if (ptr) cudaFree(ptr);
  }
  std::vector<T> download() const {
    std::vector<T> h(n);
    if (ptr) check(cudaMemcpy(h.data(), ptr, sizeof(T) * n, cudaMemcpyDeviceToHost) == cudaSuccess, "download");
    return h;
  }
};

using afg::Index;

/// Max |got − want| and NMSE, accumulated over several comparisons of one kind.
struct Errors {
  double max_abs = 0, sq_err = 0, sq_ref = 0;
  Index count = 0;
  template <class A, class B>
  void add(const std::vector<A>& got, const std::vector<B>& want) {
    check(got.size() == want.size(), "same sizes");
    for (std::size_t i = 0; i < got.size() && i < want.size(); ++i) add(double(got[i]), double(want[i]));
  }
  void add(double got, double want) {
    const double e = got - want;
    max_abs = std::max(max_abs, std::abs(e));
    sq_err += e * e;
    sq_ref += want * want;
    ++count;
  }
  double nmse() const { return sq_ref > 0 ? sq_err / sq_ref : sq_err; }
  /// Prints one line and checks NMSE <= limit and max |error| <= max_abs_limit.
  void report(const char* what, double nmse_limit, double abs_limit) const {
    std::printf("  %-44s n=%-8lld max_abs=%.3e nmse=%.3e (limit %.0e)\n", what, (long long)count, max_abs, nmse(),
                nmse_limit);
    check(count > 0, std::string(what) + ": something compared");
    check(nmse() <= nmse_limit, std::string(what) + ": NMSE within limit");
    check(max_abs <= abs_limit, std::string(what) + ": max abs error within limit");
  }
};

template <class T>
constexpr double nmse_limit() {
  return sizeof(T) == 4 ? 1e-7 : 1e-20;
}
template <class T>
constexpr double eps() {
  return double(std::numeric_limits<T>::epsilon());
}

// ---- α ----------------------------------------------------------------------------------------------------------
template <class T>
void test_novelty() {
  const char* names[] = {"raw", "l2", "relative"};
  const afg::NoveltyNorm norms[] = {afg::NoveltyNorm::raw, afg::NoveltyNorm::l2, afg::NoveltyNorm::relative};
  DeviceBuffer<T> n_dev(1), alpha_dev(1);
  for (int m = 0; m < 3; ++m) {
    Errors n_err, a_err;
    for (Index E : {Index(768), Index(333), Index(5)})
      for (Index stride : {Index(1), Index(3)})
        for (std::uint64_t seed = 1; seed <= 4; ++seed) {
          const auto f = afg_test::noise_as<T>(std::size_t(E * stride), seed, 0.2);
          const auto p = afg_test::noise_as<T>(std::size_t(E), seed + 100, 0.2);
          afg::NoveltyParams par;
          par.norm = norms[m];
          par.tau = 0.5;
          par.temperature = 0.3;
          par.floor = 0.05;
          const afg::NoveltyGate<T> gate(afg::FeatureSource::image, par);
          const afg::FeatureMemory<T> st{p, true};  // the gate's State: f_{t-1}
          std::vector<T> fc(static_cast<std::size_t>(E));
          for (Index i = 0; i < E; ++i) fc[std::size_t(i)] = f[std::size_t(i * stride)];
          afg::FrameSignals<T> sig;
          sig.image_feature = afg::host_vector<const T>(fc.data(), E);
          const T want_n = gate.novelty(st, sig), want_a = gate.alpha_of(want_n);

          DeviceBuffer<T> fd(f), pd(p);
          T got_n = T(-1), got_a = T(-1);
          const auto fv = afg::device_vector<const T>(fd.ptr, E, stride);
          const auto pv = afg::device_vector<const T>(pd.ptr, E);
          check(afg::novelty_to_host(fv, pv, norms[m], n_dev.ptr, got_n) == afg::Status::ok, "novelty_to_host ok");
          check(afg::novelty_alpha<T>(n_dev.ptr, par, alpha_dev.ptr) == afg::Status::ok, "novelty_alpha launch");
          check(cudaMemcpy(&got_a, alpha_dev.ptr, sizeof(T), cudaMemcpyDeviceToHost) == cudaSuccess, "α download");
          n_err.add(double(got_n), double(want_n));
          a_err.add(double(got_a), double(want_a));
        }
    const std::string tn = std::string(sizeof(T) == 4 ? "fp32" : "fp64") + " novelty n, norm=" + names[m];
    const std::string ta = std::string(sizeof(T) == 4 ? "fp32" : "fp64") + " novelty alpha, norm=" + names[m];
    n_err.report(tn.c_str(), nmse_limit<T>(), 4 * eps<T>() * 20);  // n <= ~20 here: a few ulps of n
    a_err.report(ta.c_str(), nmse_limit<T>(), 16 * eps<T>());
  }
  // statuses and the non-finite report
  DeviceBuffer<T> a(std::vector<T>{T(1), T(2), T(3)}), z(std::vector<T>{T(0), T(0), T(0)});
  T n = 0;
  const auto av = afg::device_vector<const T>(a.ptr, 3), zv = afg::device_vector<const T>(z.ptr, 3);
  check(afg::novelty_distance(av, afg::device_vector<const T>(z.ptr, 2), afg::NoveltyNorm::raw, n_dev.ptr) ==
            afg::Status::shape_mismatch,
        "novelty: size mismatch reported");
  check(afg::novelty_distance(av, afg::VectorView<const T, afg::Device>(), afg::NoveltyNorm::raw, n_dev.ptr) ==
            afg::Status::empty_view,
        "novelty: empty view reported");
  check(afg::novelty_to_host(av, zv, afg::NoveltyNorm::relative, n_dev.ptr, n) == afg::Status::non_finite,
        "novelty: relative to a zero previous feature reported non-finite");
  check(afg::novelty_to_host(av, zv, afg::NoveltyNorm::raw, n_dev.ptr, n) == afg::Status::ok &&
            std::abs(double(n) - std::sqrt(14.0)) <= 4 * eps<T>() * 4,
        "novelty: raw ‖(1,2,3)‖ = sqrt(14)");
  afg::NoveltyParams bad;
  bad.temperature = 0;
  check(afg::novelty_alpha<T>(n_dev.ptr, bad, alpha_dev.ptr) == afg::Status::invalid_argument,
        "novelty_alpha: T = 0 reported");
}

// ---- β ----------------------------------------------------------------------------------------------------------
struct BetaCase {
  Index N, K, L, H, dh, pad;  // pad: extra columns of row stride (0: contiguous)
};

template <class T>
void test_beta(const BetaCase& c, bool per_head) {
  const Index C = c.H * c.dh, ldq = C + c.pad, ldk = C + c.pad;
  afg::GateShape shape;
  shape.tokens = c.N;
  shape.channels = 4;
  shape.patches = c.K - 1;
  shape.layers = c.L;
  shape.heads = c.H;
  shape.head_dim = c.dh;
  const afg::Ttt3rRule<T> rule;
  auto st = rule.make_state(shape);
  rule.begin_frame(st);

  afg::DeviceBetaAccumulator<T> acc;
  check(acc.allocate(c.N, C) == afg::Status::ok, "β allocate");
  check(acc.begin_frame() == afg::Status::ok, "β begin_frame");
  for (Index l = 0; l < c.L; ++l) {
    // q and k with a common offset per column so that k̄ is not ~0 and β spreads over (0, 1)
    auto q = afg_test::noise_as<T>(std::size_t(c.N * ldq), 7 + 2 * std::uint64_t(l), 2.0);
    auto k = afg_test::noise_as<T>(std::size_t(c.K * ldk), 8 + 2 * std::uint64_t(l), 2.0);
    for (Index r = 0; r < c.K; ++r)
      for (Index col = 0; col < C; ++col) k[std::size_t(r * ldk + col)] += T(0.5 * std::sin(0.1 * double(col + l)));
    const auto qh = afg::host_matrix<const T>(q.data(), c.N, C, ldq);
    const auto kh = afg::host_matrix<const T>(k.data(), c.K, C, ldk);
    DeviceBuffer<T> qd(q), kd(k);
    const auto qv = afg::device_matrix<const T>(qd.ptr, c.N, C, ldq);
    const auto kv = afg::device_matrix<const T>(kd.ptr, c.K, C, ldk);
    if (per_head) {
      for (Index h = 0; h < c.H; ++h) {
        rule.observe_attention(st, l, h, qh.middle_cols(h * c.dh, c.dh), kh.middle_cols(h * c.dh, c.dh));
        check(acc.observe_head(qv.middle_cols(h * c.dh, c.dh), kv.middle_cols(h * c.dh, c.dh)) == afg::Status::ok,
              "β observe_head");
      }
    } else {
      rule.observe_attention_layer(st, l, qh, kh);
      check(acc.observe_layer(qv, kv, c.dh) == afg::Status::ok, "β observe_layer");
    }
    check(cudaDeviceSynchronize() == cudaSuccess, "β kernels ran");  // q, k are freed at the end of this scope
  }
  check(acc.observed() == afg::member_state<afg::AttentionAccumulator<T>>(st).observed, "β: same observation count as the CPU");
  DeviceBuffer<T> beta_d(static_cast<std::size_t>(c.N));
  check(acc.finalize(afg::device_vector<T>(beta_d.ptr, c.N)) == afg::Status::ok, "β finalize");
  bool bad = true;
  check(acc.non_finite_to_host(bad) == afg::Status::ok && !bad, "β: finite inputs raise no flag");
  std::vector<double> x(std::size_t(c.N));
  check(cudaMemcpy(x.data(), acc.logit_mean_sum(), sizeof(double) * x.size(), cudaMemcpyDeviceToHost) == cudaSuccess,
        "x download");
  afg::detail::finalize_beta(st);

  char what[160];
  const char* tn = sizeof(T) == 4 ? "fp32" : "fp64";
  Errors xe, be;
  xe.add(x, afg::member_state<afg::AttentionAccumulator<T>>(st).logit_mean_sum);
  be.add(beta_d.download(), st.beta_values);
  double xmax = 0;
  for (double v : afg::member_state<afg::AttentionAccumulator<T>>(st).logit_mean_sum) xmax = std::max(xmax, std::abs(v));
  std::snprintf(what, sizeof what, "%s beta x %s N=%lld K=%lld L=%lld H=%lld dh=%lld%s", tn,
                per_head ? "per-head" : "layer", (long long)c.N, (long long)c.K, (long long)c.L, (long long)c.H,
                (long long)c.dh, c.pad ? " strided" : "");
  // fp64: double sums in another order. fp32: the CPU sums k in blocks of eight in T and its layer form multiplies
  // q by k̄ in T lanes (the device does all of it in double): T rounding, ~1e-7 relative
  if (sizeof(T) == 4)
    xe.report(what, 1e-11, 1e-6 * (1 + xmax));  // host check of these cases: NMSE <= 1.2e-13, max 1.0e-6
  else
    xe.report(what, 1e-20, 1e-12 * (1 + xmax));
  std::snprintf(what, sizeof what, "%s beta   %s N=%lld K=%lld L=%lld H=%lld dh=%lld%s", tn,
                per_head ? "per-head" : "layer", (long long)c.N, (long long)c.K, (long long)c.L, (long long)c.H,
                (long long)c.dh, c.pad ? " strided" : "");
  be.report(what, nmse_limit<T>(), 4 * eps<T>());
}

template <class T>
void test_beta_flags_and_statuses() {
  const Index N = 9, K = 5, C = 8;
  afg::DeviceBetaAccumulator<T> acc;
  check(acc.allocate(N, C) == afg::Status::ok, "allocate");
  auto q = afg_test::noise_as<T>(std::size_t(N * C), 3), k = afg_test::noise_as<T>(std::size_t(K * C), 4);
  k[std::size_t(2 * C + 5)] = std::numeric_limits<T>::quiet_NaN();
  DeviceBuffer<T> qd(q), kd(k), beta(static_cast<std::size_t>(N));
  const auto qv = afg::device_matrix<const T>(qd.ptr, N, C), kv = afg::device_matrix<const T>(kd.ptr, K, C);
  check(acc.finalize(afg::device_vector<T>(beta.ptr, N)) == afg::Status::invalid_argument,
        "β: finalize without observations reported");
  check(acc.begin_frame() == afg::Status::ok, "begin_frame");
  check(acc.observe_layer(qv, kv, 4) == afg::Status::ok, "observe_layer with a NaN key launches");
  bool bad = false;
  check(acc.non_finite_to_host(bad) == afg::Status::ok && bad, "β: a NaN key raises the non-finite flag");
  check(acc.begin_frame() == afg::Status::ok && acc.non_finite_to_host(bad) == afg::Status::ok && !bad,
        "β: begin_frame clears the flag");
  check(acc.observe_layer(afg::device_matrix<const T>(qd.ptr, N - 1, C), kv, 4) == afg::Status::shape_mismatch,
        "β: wrong N reported");
  check(acc.observe_layer(qv, afg::device_matrix<const T>(kd.ptr, K, C - 1), 4) == afg::Status::shape_mismatch,
        "β: q/k column mismatch reported");
  check(acc.observe_layer(qv, kv, 3) == afg::Status::invalid_argument, "β: H·dh not a multiple of dh reported");
  check(acc.finalize(afg::device_vector<T>(beta.ptr, N - 1)) == afg::Status::shape_mismatch, "β: wrong β size");
  afg::DeviceBetaAccumulator<T> none;
  check(none.observe_layer(qv, kv, 4) == afg::Status::empty_view, "β: unallocated accumulator reported");
}

template <class T>
void run() {
  test_novelty<T>();
  const BetaCase cases[] = {{37, 11, 2, 3, 5, 0}, {37, 11, 2, 3, 5, 3}, {768, 577, 2, 16, 48, 0}, {1, 1, 1, 1, 1, 0},
                            {5, 3, 1, 1, 7000, 0}};  // the last: k̄ too wide for shared memory
  for (const auto& c : cases) {
    test_beta<T>(c, false);
    test_beta<T>(c, true);
  }
  test_beta_flags_and_statuses<T>();
}
}  // namespace

int main() {
  int devices = 0;
  const cudaError_t e = cudaGetDeviceCount(&devices);
  if (e != cudaSuccess || devices == 0) {
    std::printf("no CUDA device (%s): skipped\n", e != cudaSuccess ? cudaGetErrorString(e) : "0 devices");
    return 77;
  }
  cudaDeviceProp prop{};
  cudaGetDeviceProperties(&prop, 0);
  std::printf("device: %s (sm_%d%d)\n", prop.name, prop.major, prop.minor);
  run<float>();
  run<double>();
  std::printf("%s\n", failures ? "cuda gate kernels: FAILED" : "cuda gate kernels: ok");
  return failures ? 1 : 0;
}

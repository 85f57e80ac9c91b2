// Benchmarks of the gate library (Google Benchmark). Every ratio is measured inside one benchmark run, against a
// baseline on the same working set, because single-thread speed drifts by up to ~30% from minute to minute here.
//
// Every array is 64-byte aligned (Floats), as Eigen and the model's CPU backend allocate them; BM_Update's offset
// argument shifts S and Ŝ by that many floats (4: the 16-byte alignment of a large std::vector<float>), where every
// 512-bit access of both the update and the stream spans two cache lines.
//   BM_Update/<rule>/N/d/threads/offset   S ← S + G ⊙ (Ŝ − S) through CpuExecutor with the G pattern of each rule kind;
//                                  counter vs_stream = t(stream) / t(update) for the in-place stream
//                                  a += s·(b − a) over the same arrays (>= 0.95 is the target at N = d = 768)
//                                  and vs_stream_norm = t(stream_norm) / t(update): the stream that also sums
//                                  (b − a)² in the update's 16 lanes, i.e. the update's arithmetic in one flat loop
//   BM_Stream, BM_Triad            the baselines alone (bytes: stream 3 per element, triad 3 arrays)
//   BM_StreamPrefetched            the stream written as the update's row loop (vector types, prefetches), one thread,
//                                  alternated with the plain stream: counter vs_stream = t(plain) / t(prefetching)
//   BM_RowPrefetch/<rule>/N/d      the executor's row loop over S (one thread, the G pattern of each rule kind) with
//                                  and without its prefetches, alternated: counter prefetch_speedup = t(without) /
//                                  t(with), what CpuExecutor::kPrefetchBlendRows decides on for this build's target
//   BM_RuleUpdate/<spec>           a whole rule.update() at 768 x 768 (checks included / check_finite off)
//   BM_Beta/<streamed|cached>_<head|layer>_<n>T  β for L=12, H=16, N=768, K=577, dh=48: the mean-key form (timed;
//                                  per head through observe_attention, or per layer through observe_attention_layer
//                                  on n threads) against the logits form (Eigen GEMM q·kᵀ on n threads, then
//                                  observe_logits), counter speedup
//   BM_Alpha/<spec>                the α gate on g [1024] and p [768]
#include <afg/afg.hpp>
#include <afg/tensor/eigen.hpp>
#include <benchmark/benchmark.h>

#include <chrono>
#include <cstring>
#include <string>
#include <vector>

#if AFG_HAS_OPENMP
#include <omp.h>
#endif

namespace {

using Clock = std::chrono::steady_clock;
using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

template <class T>
struct Aligned64 {
  using value_type = T;
  Aligned64() = default;
  template <class U>
  Aligned64(const Aligned64<U>&) {}
  T* allocate(std::size_t n) { return static_cast<T*>(::operator new(n * sizeof(T), std::align_val_t(64))); }
  void deallocate(T* p, std::size_t) { ::operator delete(p, std::align_val_t(64)); }
  bool operator==(const Aligned64&) const { return true; }
  bool operator!=(const Aligned64&) const { return false; }
};
using Floats = std::vector<float, Aligned64<float>>;

Floats filled(std::size_t n, float lo, float hi, unsigned seed) {
  Floats v(n);
  unsigned x = seed * 2654435761u + 1;
  for (auto& e : v) {
    x = x * 1664525u + 1013904223u;
    e = lo + (hi - lo) * float(x >> 8) / float(1u << 24);
  }
  return v;
}

/// The in-place stream a += s·(b − a): the honest ceiling of an in-place update (read a, read b, write a).
void stream(float* __restrict a, const float* __restrict b, float s, afg::Index n, int threads) {
#if AFG_HAS_OPENMP
  if (threads != 1 && n >= afg::CpuExecutor::kDefaultParallelThreshold) {
    const int nt = threads > 0 ? threads : omp_get_max_threads();
#pragma omp parallel for num_threads(nt) schedule(static)
    for (afg::Index i = 0; i < n; ++i) a[i] += s * (b[i] - a[i]);
    return;
  }
#endif
  (void)threads;
  for (afg::Index i = 0; i < n; ++i) a[i] += s * (b[i] - a[i]);
}

#if AFG_CPU_VECTOR_TYPES
/// The same stream one thread, written as the update's row loop is (register-wide vector types, both arrays
/// prefetched CpuExecutor::kPrefetchBytes ahead once per 64 bytes): how much of the update's lead over the plain
/// stream is the prefetch.
void stream_prefetched(float* __restrict a, const float* __restrict b, float s, afg::Index n) {
  typedef float Lanes __attribute__((vector_size(AFG_CPU_VECTOR_BYTES)));
  constexpr afg::Index R = AFG_CPU_VECTOR_BYTES / sizeof(float);
  afg::Index i = 0;
  for (; i + 16 <= n; i += 16) {
    __builtin_prefetch(afg::CpuExecutor::prefetch_address(a + i), 1, 3);
    __builtin_prefetch(afg::CpuExecutor::prefetch_address(b + i), 0, 3);
    for (afg::Index k = i; k < i + 16; k += R) {
      Lanes x, y;
      __builtin_memcpy(&x, a + k, sizeof x);
      __builtin_memcpy(&y, b + k, sizeof y);
      x += s * (y - x);
      __builtin_memcpy(a + k, &x, sizeof x);
    }
  }
  for (; i < n; ++i) a[i] += s * (b[i] - a[i]);
}
#endif

/// The stream plus the update's norm: a += s·(b − a) and Σ (b − a)² in 16 float lanes, one pass: the update's
/// arithmetic per element without its rows, G or prefetches. Where the loop is bound by arithmetic rather than memory
/// (S and Ŝ in cache, no FMA), this, not the stream, is what the update can reach. Written on register-wide vector
/// types where the compiler has them (Clang does not vectorise the plain form's lane sums), else as a plain loop.
float stream_norm_range(float* __restrict a, const float* __restrict b, float s, afg::Index from, afg::Index to) {
  constexpr afg::Index W = 16;
  float lane[W] = {};
  afg::Index i = from;
#if AFG_CPU_VECTOR_TYPES
  typedef float Lanes __attribute__((vector_size(AFG_CPU_VECTOR_BYTES)));
  constexpr afg::Index R = AFG_CPU_VECTOR_BYTES / sizeof(float), K = W / R;
  Lanes acc[K] = {};
  for (; i + W <= to; i += W)
    for (afg::Index k = 0; k < K; ++k) {
      Lanes x, y;
      __builtin_memcpy(&x, a + i + k * R, sizeof x);
      __builtin_memcpy(&y, b + i + k * R, sizeof y);
      const Lanes e = y - x;
      acc[k] += e * e;
      x += s * e;
      __builtin_memcpy(a + i + k * R, &x, sizeof x);
    }
  __builtin_memcpy(lane, acc, sizeof lane);
#else
  for (; i + W <= to; i += W)
    for (afg::Index w = 0; w < W; ++w) {
      const float e = b[i + w] - a[i + w];
      lane[w] += e * e;
      a[i + w] += s * e;
    }
#endif
  float r = 0;
  for (afg::Index w = 0; w < W; ++w) r += lane[w];
  for (; i < to; ++i) {
    const float e = b[i] - a[i];
    r += e * e;
    a[i] += s * e;
  }
  return r;
}

float stream_norm(float* __restrict a, const float* __restrict b, float s, afg::Index n, int threads) {
#if AFG_HAS_OPENMP
  if (threads != 1 && n >= afg::CpuExecutor::kDefaultParallelThreshold) {
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    float total = 0;
#pragma omp parallel num_threads(nt) reduction(+ : total)
    {
      const afg::Index t = omp_get_thread_num(), k = omp_get_num_threads();
      total += stream_norm_range(a, b, s, n * t / k, n * (t + 1) / k);
    }
    return total;
  }
#endif
  (void)threads;
  return stream_norm_range(a, b, s, 0, n);
}

/// Triad a = b + s·c (its byte count leaves out the write-allocate of a).
void triad(float* __restrict a, const float* __restrict b, const float* __restrict c, float s, afg::Index n,
           int threads) {
#if AFG_HAS_OPENMP
  if (threads != 1 && n >= afg::CpuExecutor::kDefaultParallelThreshold) {
    const int nt = threads > 0 ? threads : omp_get_max_threads();
#pragma omp parallel for num_threads(nt) schedule(static)
    for (afg::Index i = 0; i < n; ++i) a[i] = b[i] + s * c[i];
    return;
  }
#endif
  (void)threads;
  for (afg::Index i = 0; i < n; ++i) a[i] = b[i] + s * c[i];
}

enum class GatePattern { cut3r, ttt3r, afg, memix };

Floats gate_pattern(GatePattern p, afg::Index N) {
  Floats G(std::size_t(N), 1.0f);
  if (p == GatePattern::ttt3r) G = filled(std::size_t(N), 0.2f, 0.55f, 3);
  if (p == GatePattern::afg) {
    G = filled(std::size_t(N), 0.2f, 0.55f, 3);
    for (auto& g : G) g *= 0.27f;
  }
  if (p == GatePattern::memix)  // bottom-708 of 768 chunks: 60 of every 768 rows keep S
    for (afg::Index j = 0; j < N; ++j) G[std::size_t(j)] = (j * 768 / N) % 13 == 5 ? 0.0f : 1.0f;
  return G;
}

void BM_Update(benchmark::State& state, GatePattern pattern) {
  const afg::Index N = state.range(0), d = state.range(1);
  const int threads = int(state.range(2));
  const std::size_t offset = std::size_t(state.range(3));
  Floats S_buf = filled(std::size_t(N * d) + offset, -1, 1, 1), S_hat_buf = filled(std::size_t(N * d) + offset, -1, 1, 2);
  float* const S = S_buf.data() + offset;
  const float* const S_hat = S_hat_buf.data() + offset;
  const Floats G = gate_pattern(pattern, N);
  afg::CpuExecutor exec;
  exec.threads = threads;
  const auto Sv = afg::host_matrix(S, N, d);
  const auto Hv = afg::host_matrix<const float>(S_hat, N, d);
  double t_update = 0, t_stream = 0, t_stream_norm = 0;
  std::int64_t n = 0;
  for (auto _ : state) {
    const auto t0 = Clock::now();
    benchmark::DoNotOptimize(exec(Sv, Hv, G.data()));
    const auto t1 = Clock::now();
    stream(S, S_hat, 0.3f, N * d, threads);
    benchmark::ClobberMemory();
    const auto t2 = Clock::now();
    benchmark::DoNotOptimize(stream_norm(S, S_hat, 0.3f, N * d, threads));
    benchmark::ClobberMemory();
    const auto t3 = Clock::now();
    t_update += std::chrono::duration<double>(t1 - t0).count();
    t_stream += std::chrono::duration<double>(t2 - t1).count();
    t_stream_norm += std::chrono::duration<double>(t3 - t2).count();
    state.SetIterationTime(std::chrono::duration<double>(t1 - t0).count());
    ++n;
  }
  state.SetBytesProcessed(n * N * d * 3 * std::int64_t(sizeof(float)));
  state.counters["vs_stream"] = t_stream / t_update;
  state.counters["vs_stream_norm"] = t_stream_norm / t_update;
  state.counters["stream_us"] = 1e6 * t_stream / double(n);
}

void BM_Stream(benchmark::State& state) {
  const afg::Index n = state.range(0) * state.range(1);
  const int threads = int(state.range(2));
  Floats a = filled(std::size_t(n), -1, 1, 1), b = filled(std::size_t(n), -1, 1, 2);
  for (auto _ : state) {
    stream(a.data(), b.data(), 0.3f, n, threads);
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(std::int64_t(state.iterations()) * n * 3 * std::int64_t(sizeof(float)));
}

#if AFG_CPU_VECTOR_TYPES
/// The prefetching stream and the plain one alternated on the same arrays; counter vs_stream = t(plain) / t(prefetching).
void BM_StreamPrefetched(benchmark::State& state) {
  const afg::Index n = state.range(0) * state.range(1);
  Floats a = filled(std::size_t(n), -1, 1, 1), b = filled(std::size_t(n), -1, 1, 2);
  double t_fetched = 0, t_plain = 0;
  for (auto _ : state) {
    const auto t0 = Clock::now();
    stream_prefetched(a.data(), b.data(), 0.3f, n);
    benchmark::ClobberMemory();
    const auto t1 = Clock::now();
    stream(a.data(), b.data(), 0.3f, n, 1);
    benchmark::ClobberMemory();
    const auto t2 = Clock::now();
    t_fetched += std::chrono::duration<double>(t1 - t0).count();
    t_plain += std::chrono::duration<double>(t2 - t1).count();
    state.SetIterationTime(std::chrono::duration<double>(t1 - t0).count());
  }
  state.SetBytesProcessed(std::int64_t(state.iterations()) * n * 3 * std::int64_t(sizeof(float)));
  state.counters["vs_stream"] = t_plain / t_fetched;
}
#endif

void BM_Triad(benchmark::State& state) {
  const afg::Index n = state.range(0) * state.range(1);
  const int threads = int(state.range(2));
  Floats a(static_cast<std::size_t>(n)), b = filled(std::size_t(n), -1, 1, 1), c = filled(std::size_t(n), -1, 1, 2);
  for (auto _ : state) {
    triad(a.data(), b.data(), c.data(), 0.3f, n, threads);
    benchmark::ClobberMemory();
  }
  state.SetBytesProcessed(std::int64_t(state.iterations()) * n * 3 * std::int64_t(sizeof(float)));
}

#if AFG_CPU_VECTOR_TYPES
/// The row loop of CpuExecutor over every row of S, with (kPrefetch) or without its prefetches; returns Σ ‖ŝ − s‖².
template <bool kPrefetch>
double rows(float* S, const float* S_hat, const float* G, afg::Index N, afg::Index d) {
  double r = 0;
  for (afg::Index j = 0; j < N; ++j) {
    float* s = S + j * d;
    const float* sh = S_hat + j * d;
    r += G[j] == 1.0f ? afg::CpuExecutor::row_vector<true, kPrefetch>(s, sh, d, G[j])
                      : afg::CpuExecutor::row_vector<false, kPrefetch>(s, sh, d, G[j]);
  }
  return r;
}

/// The row loop with and without prefetches alternated on the same arrays: counter prefetch_speedup.
void BM_RowPrefetch(benchmark::State& state, GatePattern pattern) {
  const afg::Index N = state.range(0), d = state.range(1);
  Floats S = filled(std::size_t(N * d), -1, 1, 1), S_hat = filled(std::size_t(N * d), -1, 1, 2);
  const Floats G = gate_pattern(pattern, N);
  double t_with = 0, t_without = 0;
  for (auto _ : state) {
    const auto t0 = Clock::now();
    benchmark::DoNotOptimize(rows<true>(S.data(), S_hat.data(), G.data(), N, d));
    const auto t1 = Clock::now();
    benchmark::DoNotOptimize(rows<false>(S.data(), S_hat.data(), G.data(), N, d));
    const auto t2 = Clock::now();
    t_with += std::chrono::duration<double>(t1 - t0).count();
    t_without += std::chrono::duration<double>(t2 - t1).count();
    state.SetIterationTime(std::chrono::duration<double>(t1 - t0).count());
  }
  state.counters["prefetch_speedup"] = t_without / t_with;
}
#endif

void update_args(benchmark::internal::Benchmark* b) {
  for (const auto& [N, d] : std::vector<std::pair<int, int>>{{16, 48}, {64, 128}, {256, 256}, {768, 768},
                                                             {1024, 1024}, {4096, 1024}})
    for (int threads : {1, 0}) b->Args({N, d, threads, 0});
  b->Args({768, 768, 1, 4});  // the same arrays 16 bytes off a cache line
  b->ArgNames({"N", "d", "threads", "offset"});
  b->UseManualTime();
}

/// A whole rule.update() at 768 x 768: the gate computation plus the update (β fed through one logit per token).
void BM_RuleUpdate(benchmark::State& state, const char* spec, bool check_finite) {
  const afg::Index N = 768, d = 768, E = 1024, D = 768;
  const auto rule = afg::make_rule<float>(spec);
  afg::GateShape shape;
  shape.tokens = N;
  shape.channels = d;
  shape.image_feature_dim = E;
  shape.pose_feature_dim = D;
  shape.layers = 1;
  shape.heads = 1;
  shape.head_dim = 1;
  auto st = rule.make_state(shape);
  Floats S = filled(std::size_t(N * d), -1, 1, 1), S_hat = filled(std::size_t(N * d), -1, 1, 2);
  const Floats g = filled(std::size_t(E), -1, 1, 3), p = filled(std::size_t(D), -1, 1, 4),
                           x = filled(std::size_t(d), -1, 1, 5), logit = filled(std::size_t(N), -1, 1, 6);
  afg::FrameSignals<float> sig;
  sig.image_feature = afg::host_vector(g.data(), E);
  sig.pose_feature = afg::host_vector(p.data(), D);
  sig.routing_query = afg::host_vector(x.data(), d);
  afg::UpdateOptions opts;
  opts.check_finite = check_finite;
  for (auto _ : state) {
    rule.begin_frame(st);
    rule.observe_logits(st, 0, 0, afg::host_matrix(logit.data(), N, 1));
    benchmark::DoNotOptimize(rule.update(st, afg::host_matrix(S.data(), N, d), afg::host_matrix<const float>(S_hat.data(), N, d),
                                         sig, opts));
  }
  state.SetBytesProcessed(std::int64_t(state.iterations()) * N * d * 3 * std::int64_t(sizeof(float)));
}

/// β of one frame, L=12 H=16 N=768 K=577 dh=48. streamed: every (l, h) has its own q, k (49 MB, from memory);
/// cached: every layer reuses one layer's q, k (4.1 MB, in cache, as inside a model right after the projections).
void BM_Beta(benchmark::State& state, bool cached, bool layer_form, int threads) {
  const afg::Index L = 12, H = 16, N = 768, K = 577, dh = 48;
  const afg::Index layers_stored = cached ? 1 : L;
  std::vector<Floats> q, k;  // per layer, fused heads [N x H*dh], [K x H*dh]
  for (afg::Index l = 0; l < layers_stored; ++l) {
    q.push_back(filled(std::size_t(N * H * dh), -1, 1, unsigned(10 + l)));
    k.push_back(filled(std::size_t(K * H * dh), -1, 1, unsigned(100 + l)));
  }
  const afg::Ttt3rRule<float> rule;
  afg::GateShape shape;
  shape.tokens = N;
  shape.channels = 1;
  shape.layers = L;
  shape.heads = H;
  shape.head_dim = dh;
  shape.patches = K - 1;
  auto a = rule.make_state(shape), b = rule.make_state(shape);
  RowMat logits(N, K);
  afg::CpuExecutor exec;
  exec.threads = threads;
  double t_mean = 0, t_logits = 0;
  std::int64_t n = 0;
  for (auto _ : state) {
    const auto t0 = Clock::now();
    rule.begin_frame(a);
    for (afg::Index l = 0; l < L; ++l) {
      const auto& ql = q[std::size_t(cached ? 0 : l)];
      const auto& kl = k[std::size_t(cached ? 0 : l)];
      const auto qv = afg::host_matrix(ql.data(), N, H * dh), kv = afg::host_matrix(kl.data(), K, H * dh);
      if (layer_form) {
        rule.observe_attention_layer(a, l, qv, kv, exec);
      } else {
        for (afg::Index h = 0; h < H; ++h)
          rule.observe_attention(a, l, h, qv.middle_cols(h * dh, dh), kv.middle_cols(h * dh, dh));
      }
    }
    afg::detail::finalize_beta(a);
    const auto t1 = Clock::now();
    // the logits form: materialise every N x K logit (Eigen GEMM, same thread count), then average
#if AFG_HAS_OPENMP
    Eigen::setNbThreads(threads);
#endif
    rule.begin_frame(b);
    for (afg::Index l = 0; l < L; ++l) {
      const auto& ql = q[std::size_t(cached ? 0 : l)];
      const auto& kl = k[std::size_t(cached ? 0 : l)];
      for (afg::Index h = 0; h < H; ++h) {
        Eigen::Map<const RowMat, 0, Eigen::OuterStride<>> qh(ql.data() + h * dh, N, dh, Eigen::OuterStride<>(H * dh));
        Eigen::Map<const RowMat, 0, Eigen::OuterStride<>> kh(kl.data() + h * dh, K, dh, Eigen::OuterStride<>(H * dh));
        logits.noalias() = (qh * kh.transpose()) * (1.0f / std::sqrt(float(dh)));
        rule.observe_logits(b, l, h, afg::as_matrix(std::as_const(logits)));
      }
    }
    afg::detail::finalize_beta(b);
    const auto t2 = Clock::now();
    t_mean += std::chrono::duration<double>(t1 - t0).count();
    t_logits += std::chrono::duration<double>(t2 - t1).count();
    state.SetIterationTime(std::chrono::duration<double>(t1 - t0).count());
    ++n;
  }
  double max_rel = 0;
  for (afg::Index j = 0; j < N; ++j)
    max_rel = std::max(max_rel, std::abs(double(a.beta_values[std::size_t(j)]) - double(b.beta_values[std::size_t(j)])) /
                                    double(b.beta_values[std::size_t(j)]));
  state.counters["speedup"] = t_logits / t_mean;
  state.counters["logits_ms"] = 1e3 * t_logits / double(n);
  state.counters["max_rel_diff"] = max_rel;
}

void BM_Alpha(benchmark::State& state, const char* spec) {
  const auto rule = afg::make_rule<float>(spec);
  afg::GateShape shape;
  shape.tokens = 1;
  shape.channels = 1;
  shape.image_feature_dim = 1024;
  shape.pose_feature_dim = 768;
  auto st = rule.make_state(shape);
  const Floats g0 = filled(1024, -1, 1, 1), g1 = filled(1024, -1, 1, 2), p0 = filled(768, -1, 1, 3),
                           p1 = filled(768, -1, 1, 4);
  std::vector<float> S{0}, S_hat{1};
  afg::FrameSignals<float> sig[2];
  sig[0].image_feature = afg::host_vector(g0.data(), 1024);
  sig[0].pose_feature = afg::host_vector(p0.data(), 768);
  sig[1].image_feature = afg::host_vector(g1.data(), 1024);
  sig[1].pose_feature = afg::host_vector(p1.data(), 768);
  int t = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(rule.update(st, afg::host_matrix(S.data(), 1, 1), afg::host_matrix<const float>(S_hat.data(), 1, 1),
                                         sig[t ^= 1]));
  }
}

}  // namespace

BENCHMARK_CAPTURE(BM_Update, cut3r, GatePattern::cut3r)->Apply(update_args);
BENCHMARK_CAPTURE(BM_Update, ttt3r, GatePattern::ttt3r)->Apply(update_args);
BENCHMARK_CAPTURE(BM_Update, afg, GatePattern::afg)->Apply(update_args);
BENCHMARK_CAPTURE(BM_Update, memix, GatePattern::memix)->Apply(update_args);
BENCHMARK(BM_Stream)->Args({768, 768, 1})->Args({768, 768, 0})->ArgNames({"N", "d", "threads"});
BENCHMARK(BM_Triad)->Args({768, 768, 1})->Args({768, 768, 0})->ArgNames({"N", "d", "threads"});
#if AFG_CPU_VECTOR_TYPES
BENCHMARK(BM_StreamPrefetched)->Args({768, 768})->ArgNames({"N", "d"})->UseManualTime();
BENCHMARK_CAPTURE(BM_RowPrefetch, cut3r, GatePattern::cut3r)->Args({768, 768})->ArgNames({"N", "d"})->UseManualTime();
BENCHMARK_CAPTURE(BM_RowPrefetch, ttt3r, GatePattern::ttt3r)->Args({768, 768})->ArgNames({"N", "d"})->UseManualTime();
BENCHMARK_CAPTURE(BM_RowPrefetch, afg, GatePattern::afg)->Args({768, 768})->ArgNames({"N", "d"})->UseManualTime();
#endif
BENCHMARK_CAPTURE(BM_RuleUpdate, ttt3r, "ttt3r", true);
BENCHMARK_CAPTURE(BM_RuleUpdate, ttt3r_nocheck, "ttt3r", false);
BENCHMARK_CAPTURE(BM_RuleUpdate, afg_pose, "afg-pose", true);
BENCHMARK_CAPTURE(BM_RuleUpdate, and_img_pose, "and(img,pose)", true);
BENCHMARK_CAPTURE(BM_RuleUpdate, memix, "memix", true);
BENCHMARK_CAPTURE(BM_RuleUpdate, ttt3r_memix, "ttt3r+memix", true);
BENCHMARK_CAPTURE(BM_Beta, streamed_head_1T, false, false, 1)->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(3);
BENCHMARK_CAPTURE(BM_Beta, cached_head_1T, true, false, 1)->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(3);
BENCHMARK_CAPTURE(BM_Beta, streamed_layer_1T, false, true, 1)->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(3);
BENCHMARK_CAPTURE(BM_Beta, cached_layer_1T, true, true, 1)->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(3);
BENCHMARK_CAPTURE(BM_Beta, streamed_layer_2T, false, true, 2)->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(3);
BENCHMARK_CAPTURE(BM_Beta, cached_layer_2T, true, true, 2)->UseManualTime()->Unit(benchmark::kMillisecond)->Iterations(3);
BENCHMARK_CAPTURE(BM_Alpha, afg_img, "alpha-only:img");
BENCHMARK_CAPTURE(BM_Alpha, afg_pose, "alpha-only:pose");
BENCHMARK_CAPTURE(BM_Alpha, and_img_pose, "alpha-only:and(img,pose)");
BENCHMARK_CAPTURE(BM_Alpha, afg_img_l2, "alpha-only:img:norm=l2");

BENCHMARK_MAIN();

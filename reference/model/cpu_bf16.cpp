#include "model/cpu_bf16.hpp"

#include "model/plan_cache.hpp"

#include <omp.h>

#include <algorithm>
#include <array>
#include <memory>
#include <stdexcept>
#include <unordered_map>
#include <vector>

#ifndef AFG_BF16_HAS_ONEDNN
#define AFG_BF16_HAS_ONEDNN 0
#endif
#if AFG_BF16_HAS_ONEDNN
#include <oneapi/dnnl/dnnl.hpp>
#endif

namespace afg::ref {

#if AFG_BF16_HAS_ONEDNN

namespace {

using dnnl::memory;
using Dims = memory::dims;
constexpr memory::data_type kBf16 = memory::data_type::bf16, kF32 = memory::data_type::f32;

const dnnl::engine& cpu_engine() {
  static const dnnl::engine engine(dnnl::engine::kind::cpu, 0);
  return engine;
}

const char* isa_name(dnnl_cpu_isa_t isa) {
  switch (isa) {
    case dnnl_cpu_isa_sse41: return "sse41";
    case dnnl_cpu_isa_avx: return "avx";
    case dnnl_cpu_isa_avx2: return "avx2";
    case dnnl_cpu_isa_avx2_vnni: return "avx2_vnni";
    case dnnl_cpu_isa_avx512_core: return "avx512_core";
    case dnnl_cpu_isa_avx512_core_vnni: return "avx512_core_vnni";
    case dnnl_cpu_isa_avx512_core_bf16: return "avx512_core_bf16";
    case dnnl_cpu_isa_avx512_core_amx: return "avx512_core_amx";
    default: return "another";
  }
}

// One product shape: the primitive and its operand layouts (strides give the transposes and leading dimensions).
struct MatmulPlan {
  memory::desc a, b, c, bias;
  dnnl::matmul::primitive_desc pd;
  dnnl::matmul prim;
};

// B = Wᵀ [in, out] in the blocked layout (cpu_bf16.hpp)
memory::desc blocked_weights(int out, int in) {
  return memory::desc({in, out}, kBf16, memory::format_tag::BA16a64b2a);
}

// m, n, k, lda, at, ldb, bt (2: B blocked), ldc, bias, accumulate, threads
using PlanKey = std::array<std::int64_t, 11>;

std::shared_ptr<const MatmulPlan> make_plan(const PlanKey& key) {
  const auto [m, n, k, lda, at, ldb, bt, ldc, bias, acc, threads] = key;
  (void)threads;  // part of the key: a primitive's work split is fixed for the thread count it is made (and run) with
  auto p = std::make_shared<MatmulPlan>();
  p->a = memory::desc({m, k}, kBf16, at ? Dims{1, lda} : Dims{lda, 1});
  p->b = bt == 2 ? blocked_weights(static_cast<int>(n), static_cast<int>(k))
                 : memory::desc({k, n}, kBf16, bt ? Dims{1, ldb} : Dims{ldb, 1});
  p->c = memory::desc({m, n}, kF32, Dims{ldc, 1});
  if (bias) p->bias = memory::desc({1, n}, kF32, Dims{n, 1});
  dnnl::primitive_attr attr;
  attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
  if (acc) {
    dnnl::post_ops po;
    po.append_sum(1.0f);
    attr.set_post_ops(po);
  }
  p->pd = dnnl::matmul::primitive_desc(dnnl::matmul::desc(p->a, p->b, p->bias, p->c), attr, cpu_engine());
  p->prim = dnnl::matmul(p->pd);
  return p;
}

// The plans by key, made once (a model at one input size has a few hundred: attention blocks and conv tiles too).
std::shared_ptr<const MatmulPlan> plan_for(const PlanKey& key) {
  static PlanCache<PlanKey, MatmulPlan> plans(1024);
  return plans.get(key, [&] { return make_plan(key); });
}

// Threads of a product: one inside a parallel region or below ~2M multiply-adds (an OpenMP region costs more there,
// as the fp32 GEMMs of cpu_backend.cpp), else OpenMP's.
int threads_for(GemmShape s) {
  constexpr double kParallelMacs = double(1 << 21);
  return omp_in_parallel() || double(s.m) * s.n * s.k < kParallelMacs ? 1 : omp_get_max_threads();
}

PlanKey key_of(GemmShape s, std::ptrdiff_t lda, bool at, std::ptrdiff_t ldb, int bt, bool bias, std::ptrdiff_t ldc,
               bool accumulate) {
  return {s.m, s.n, s.k, lda, at, ldb, bt, ldc, bias, accumulate, threads_for(s)};
}

// A product with a blocked W, as gemm_bf16_blocked runs it: A and C dense
PlanKey blocked_key(int m, int out, int in, bool bias, bool accumulate) {
  return key_of({m, out, in}, in, false, in, 2, bias, out, accumulate);
}

void run_plan(const PlanKey& key, const std::uint16_t* A, const std::uint16_t* B, const float* bias, float* C) {
  const ScopedOmpThreads threads(static_cast<int>(key.back()));
  const std::shared_ptr<const MatmulPlan> plan = plan_for(key);
  const dnnl::engine& engine = cpu_engine();
  thread_local dnnl::stream stream(cpu_engine());
  thread_local std::vector<std::uint8_t> scratch;
  const std::size_t bytes = plan->pd.scratchpad_desc().get_size();
  if (scratch.size() < bytes) scratch.resize(bytes);
  std::unordered_map<int, memory> args{
      {DNNL_ARG_SRC, memory(plan->a, engine, const_cast<std::uint16_t*>(A))},
      {DNNL_ARG_WEIGHTS, memory(plan->b, engine, const_cast<std::uint16_t*>(B))},
      {DNNL_ARG_DST, memory(plan->c, engine, C)},
      {DNNL_ARG_SCRATCHPAD, memory(plan->pd.scratchpad_desc(), engine, scratch.data())}};
  if (bias != nullptr) args.emplace(DNNL_ARG_BIAS, memory(plan->bias, engine, const_cast<float*>(bias)));
  plan->prim.execute(stream, args);
  stream.wait();
}

// One reorder between W [out, in] row-major (B = Wᵀ with strides {1, in}) and the blocked layout
void reorder_weights(const std::uint16_t* from, bool from_blocked, int out, int in, std::uint16_t* to) {
  if (!bf16_blockable(out, in))
    throw std::invalid_argument("bf16 blocked weights: need out % " + std::to_string(kBf16BlockOut) + " == 0 and in % " +
                                std::to_string(kBf16BlockIn) + " == 0, got out " + std::to_string(out) + ", in " +
                                std::to_string(in));
  const memory::desc plain({in, out}, kBf16, Dims{1, in}), blocked = blocked_weights(out, in);
  const dnnl::engine& engine = cpu_engine();
  memory src(from_blocked ? blocked : plain, engine, const_cast<std::uint16_t*>(from));
  memory dst(from_blocked ? plain : blocked, engine, to);
  dnnl::stream stream(engine);
  dnnl::reorder(src, dst).execute(stream, src, dst);
  stream.wait();
}

}  // namespace

std::string cpu_bf16_missing() {
  const dnnl_cpu_isa_t isa = dnnl_get_effective_cpu_isa();
  if ((isa & dnnl_cpu_isa_avx512_core_bf16) == dnnl_cpu_isa_avx512_core_bf16) return "";
  return std::string("this CPU lacks AVX512_BF16 (bf16 dot products; oneDNN finds ") + isa_name(isa) +
         ", capped by ONEDNN_MAX_CPU_ISA where set)";
}

void gemm_bf16(GemmShape s, const std::uint16_t* A, std::ptrdiff_t lda, bool at, const std::uint16_t* B,
               std::ptrdiff_t ldb, bool bt, const float* bias, float* C, std::ptrdiff_t ldc, bool accumulate) {
  if (s.m <= 0 || s.n <= 0) return;
  if (s.k <= 0) {  // C = 0 (+ bias), or C += bias
    for (int i = 0; i < s.m; ++i)
      for (int j = 0; j < s.n; ++j) {
        float& c = C[static_cast<std::ptrdiff_t>(i) * ldc + j];
        c = (accumulate ? c : 0.0f) + (bias != nullptr ? bias[j] : 0.0f);
      }
    return;
  }
  run_plan(key_of(s, lda, at, ldb, bt ? 1 : 0, bias != nullptr, ldc, accumulate), A, B, bias, C);
}

bool bf16_blockable(int out, int in) {
  return out > 0 && in > 0 && out % kBf16BlockOut == 0 && in % kBf16BlockIn == 0;
}

void bf16_block_weights(const std::uint16_t* w, int out, int in, std::uint16_t* blocked) {
  reorder_weights(w, false, out, in, blocked);
}

void bf16_unblock_weights(const std::uint16_t* blocked, int out, int in, std::uint16_t* w) {
  reorder_weights(blocked, true, out, in, w);
}

void gemm_bf16_blocked(int m, const std::uint16_t* A, std::ptrdiff_t lda, const std::uint16_t* W_blocked, int out,
                       int in, const float* bias, float* C, std::ptrdiff_t ldc, bool accumulate) {
  if (m <= 0) return;
  // oneDNN 2.6's brgemm takes a blocked B only with dense A and C (lda = in, ldc = out; else its reference kernel,
  // ~100x slower): a strided operand goes through a dense copy of this thread
  thread_local std::vector<std::uint16_t> dense_a;
  thread_local std::vector<float> dense_c;
  const std::size_t rows = static_cast<std::size_t>(m);
  if (lda != in) {
    dense_a.resize(rows * in);
    for (std::size_t i = 0; i < rows; ++i) std::copy(A + i * lda, A + i * lda + in, dense_a.data() + i * in);
  }
  float* c = C;
  if (ldc != out) {
    dense_c.resize(rows * out);
    c = dense_c.data();
    if (accumulate)
      for (std::size_t i = 0; i < rows; ++i) std::copy(C + i * ldc, C + i * ldc + out, c + i * out);
  }
  run_plan(blocked_key(m, out, in, bias != nullptr, accumulate), lda != in ? dense_a.data() : A, W_blocked, bias, c);
  if (c != C)
    for (std::size_t i = 0; i < rows; ++i) std::copy(c + i * out, c + (i + 1) * out, C + i * ldc);
}

std::string gemm_bf16_blocked_kernel(int m, int out, int in) {
  const PlanKey key = blocked_key(m, out, in, true, false);
  const ScopedOmpThreads threads(static_cast<int>(key.back()));
  return plan_for(key)->pd.impl_info_str();
}

std::string gemm_bf16_kernel(GemmShape s) {
  const PlanKey key = key_of(s, s.k, false, s.k, true, true, s.n, false);
  const ScopedOmpThreads threads(static_cast<int>(key.back()));
  return plan_for(key)->pd.impl_info_str();
}

#else

std::string cpu_bf16_missing() { return "this build has no oneDNN (bf16 GEMMs need it: Debian's libdnnl-dev)"; }

void gemm_bf16(GemmShape, const std::uint16_t*, std::ptrdiff_t, bool, const std::uint16_t*, std::ptrdiff_t, bool,
               const float*, float*, std::ptrdiff_t, bool) {
  throw std::logic_error("gemm_bf16: this build has no oneDNN");
}

std::string gemm_bf16_kernel(GemmShape) { return ""; }

bool bf16_blockable(int, int) { return false; }

void bf16_block_weights(const std::uint16_t*, int, int, std::uint16_t*) {
  throw std::logic_error("bf16_block_weights: this build has no oneDNN");
}

void bf16_unblock_weights(const std::uint16_t*, int, int, std::uint16_t*) {
  throw std::logic_error("bf16_unblock_weights: this build has no oneDNN");
}

void gemm_bf16_blocked(int, const std::uint16_t*, std::ptrdiff_t, const std::uint16_t*, int, int, const float*, float*,
                       std::ptrdiff_t, bool) {
  throw std::logic_error("gemm_bf16_blocked: this build has no oneDNN");
}

std::string gemm_bf16_blocked_kernel(int, int, int) { return ""; }

#endif

}  // namespace afg::ref

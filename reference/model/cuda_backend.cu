// The CUDA backend (see cuda_backend.hpp for the contract and its limitations): activations are device memory the
// backend allocates, weights cached on the device, every op enqueued on one stream without waiting (upload / download
// synchronise), GEMMs through Impl::gemm (row-major, batched, cuBLAS or the built-in kernel).
// This file holds the backend's state (weight and RoPE caches, named scratch buffers) and its methods; the kernels
// are in cuda/: launch.cuh (checks, launch geometry), gemm.cuh (GEMM kernel, 16-bit rounding, cuBLAS loader),
// kernels.cuh (network and gate element kernels). One translation unit: the kernels stay in its anonymous namespace.
#include "model/cuda_backend.hpp"

#include <cuda_runtime.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "afg/gate/cuda.cuh"
#include "afg/update/cuda.cuh"
#include "model/cuda/gemm.cuh"
#include "model/cuda/kernels.cuh"
#include "model/cuda/launch.cuh"
#include "model/error.hpp"

namespace afg::ref {

namespace {

constexpr std::size_t kAttentionScoreFloats = std::size_t(1) << 24;  // S <= 64 MiB
constexpr std::size_t kConvColumnFloats = std::size_t(1) << 24;      // im2col tile <= 64 MiB

}  // namespace

// ---- the backend state ------------------------------------------------------------------------------------------
struct CudaBackend::Impl {
  int device = 0;
  cudaStream_t stream = nullptr;
  std::unique_ptr<afg::CudaExecutor> executor;  // all_finite and gated_update: the library's executor on `stream`
  CudaPrecision precision = CudaPrecision::fp32;
  bool sixteen_bit() const { return precision == CudaPrecision::fp16 || precision == CudaPrecision::bf16; }
#if AFG_CUDA_CUBLAS
  cublasHandle_t blas = nullptr;
#endif
  std::mutex mutex;
  struct Cached {
    float* ptr = nullptr;
    std::size_t count = 0;
    float probe[8] = {};  // host values at 8 fixed offsets: a reused address with other weights re-uploads
  };
  static void take_probe(const float* host, std::size_t count, float* probe) {
    for (int i = 0; i < 8; ++i) probe[i] = host[(count - 1) * std::size_t(i) / 7];
  }
  static bool same_probe(const float* host, std::size_t count, const float* probe) {
    float now[8];
    take_probe(host, count, now);
    return std::memcmp(now, probe, sizeof now) == 0;
  }
  std::unordered_map<const float*, Cached> weights;
  std::unordered_map<const float*, Cached> weights16;  // GEMM weights in 16 bits (fp16 / bf16): ptr holds 16-bit values
  std::size_t weight_bytes = 0;
  // Grow-only device scratch, one buffer per use.
  enum Scratch : int {
    kConvColumns,      // conv2d: the im2col tile; conv_transpose2d: T = Wᵀ · X
    kAttentionScores,  // attention: one block of queries' scores
    kMeanKeys,         // attention_mean: k̄ in double
    kWeightStaging,    // a GEMM weight in fp32 on its way to its 16-bit copy
    kOperandA16,       // the 16-bit copies of the GEMM operands A / B that are not cached weights
    kOperandB16,
    kScratchCount
  };
  struct ScratchBuffer {
    float* ptr = nullptr;
    std::size_t count = 0;
  };
  ScratchBuffer scratch[kScratchCount];

  /// The device copy of `count` host weights in `cache` (`bytes` per value): the cached one while its size and probe
  /// still match, else a new allocation (a stale entry freed first) that the caller fills; `fresh` says which.
  float* cache_entry(std::unordered_map<const float*, Cached>& cache, const float* host, std::size_t count,
                     std::size_t bytes, bool& fresh) {
    fresh = false;
    auto it = cache.find(host);
    if (it != cache.end() && it->second.count == count && same_probe(host, count, it->second.probe))
      return it->second.ptr;
    if (it != cache.end()) {
      weight_bytes -= it->second.count * bytes;
      cudaFree(it->second.ptr);
      cache.erase(it);
    }
    Cached c;
    check_cuda(cudaMalloc(&c.ptr, count * bytes), "cudaMalloc (weights)");
    c.count = count;
    take_probe(host, count, c.probe);
    cache[host] = c;
    weight_bytes += count * bytes;
    fresh = true;
    return c.ptr;
  }
  /// The device copy of `count` floats of host weights (uploaded on first use).
  const float* weight(const float* host, std::size_t count) {
    if (host == nullptr || count == 0) return nullptr;
    bool fresh = false;
    float* p = cache_entry(weights, host, count, sizeof(float), fresh);
    if (fresh)
      check_cuda(cudaMemcpyAsync(p, host, count * sizeof(float), cudaMemcpyHostToDevice, stream), "weight upload");
    return p;
  }
  /// The 16-bit device copy of `count` floats of host GEMM weights (fp16 / bf16; uploaded through a staging buffer and
  /// rounded on the device on first use; no fp32 copy is kept).
  const void* weight16(const float* host, std::size_t count) {
    if (host == nullptr || count == 0) return nullptr;
    bool fresh = false;
    float* p = cache_entry(weights16, host, count, 2, fresh);
    if (fresh) {
      float* staging = buffer(kWeightStaging, count);
      check_cuda(cudaMemcpyAsync(staging, host, count * sizeof(float), cudaMemcpyHostToDevice, stream), "weight upload");
      round_to_16bit(staging, count, p);
    }
    return p;
  }
  /// y[0, n) = x[0, n) rounded to this backend's 16-bit type (device memory, on the stream).
  void round_to_16bit(const float* x, std::size_t n, void* y) {
    if (precision == CudaPrecision::fp16)
      to_16bit_kernel<<<blocks_for(n, kThreads), kThreads, 0, stream>>>(x, n, static_cast<__half*>(y));
    else
      to_16bit_kernel<<<blocks_for(n, kThreads), kThreads, 0, stream>>>(x, n, static_cast<__nv_bfloat16*>(y));
    check_launch("round to 16 bits");
  }
  /// A GEMM weight for the operand slot of GemmArgs: fp32 (`*w32`) or, for fp16 / bf16, 16 bits (`*w16`).
  void gemm_weight(const float* host, std::size_t count, const float** w32, const void** w16) {
    if (sixteen_bit()) *w16 = weight16(host, count);
    else *w32 = weight(host, count);
  }

  /// RoPE tables on the device, keyed by content: the frequencies 1 / base^(j/q) and one host position array. A
  /// sequence uses a few position arrays (the encoder's patches, the decoder's tokens), the same every frame: each is
  /// uploaded once, and a rope2d call costs a host compare of its positions instead of two host-to-device copies.
  struct RopeTable {
    std::vector<std::int64_t> pos;
    float base = 0;
    int q = 0;
    float* inv = nullptr;
    long long* P = nullptr;
  };
  static constexpr std::size_t kRopeTables = 8;
  std::vector<RopeTable> rope_tables;  // at most kRopeTables, the most recently used last
  const RopeTable& rope_table(const std::int64_t* pos, int n, float base, int q) {
    const std::size_t count = std::size_t(n) * 2;
    for (std::size_t i = 0; i < rope_tables.size(); ++i) {
      const RopeTable& t = rope_tables[i];
      if (t.base == base && t.q == q && t.pos.size() == count &&
          std::memcmp(t.pos.data(), pos, count * sizeof(std::int64_t)) == 0) {
        std::rotate(rope_tables.begin() + std::ptrdiff_t(i), rope_tables.begin() + std::ptrdiff_t(i) + 1, rope_tables.end());
        return rope_tables.back();
      }
    }
    if (rope_tables.size() == kRopeTables) {  // evict the least recently used; queued kernels may still read it
      check_cuda(cudaStreamSynchronize(stream), "synchronise before a RoPE table is replaced");
      free_rope_table(rope_tables.front());
      rope_tables.erase(rope_tables.begin());
    }
    RopeTable t;
    t.pos.assign(pos, pos + count);
    t.base = base;
    t.q = q;
    std::vector<float> inv(std::size_t(std::max(q, 1)));
    for (int j = 0; j < q; ++j) inv[j] = 1.0f / std::pow(base, static_cast<float>(j) / static_cast<float>(q));
    static_assert(sizeof(long long) == sizeof(std::int64_t), "int64 positions");
    check_cuda(cudaMalloc(&t.inv, inv.size() * sizeof(float)), "cudaMalloc (RoPE frequencies)");
    check_cuda(cudaMalloc(&t.P, std::max<std::size_t>(count, 1) * sizeof(long long)), "cudaMalloc (RoPE positions)");
    rope_tables.push_back(t);  // owned from here: freed by release() whatever fails next
    weight_bytes += inv.size() * sizeof(float) + count * sizeof(long long);
    // synchronous copies: the host arrays are gone when this returns (once per table, not per call)
    check_cuda(cudaMemcpy(t.inv, inv.data(), inv.size() * sizeof(float), cudaMemcpyHostToDevice), "upload (RoPE)");
    check_cuda(cudaMemcpy(t.P, pos, count * sizeof(long long), cudaMemcpyHostToDevice), "upload (RoPE)");
    return rope_tables.back();
  }
  void free_rope_table(RopeTable& t) {
    weight_bytes -= std::max(t.q, 1) * sizeof(float) + t.pos.size() * sizeof(long long);
    if (t.inv) cudaFree(t.inv);
    if (t.P) cudaFree(t.P);
    t.inv = nullptr;
    t.P = nullptr;
  }

  /// Grow-only device scratch slot of at least `count` floats.
  float* buffer(Scratch slot, std::size_t count) {
    ScratchBuffer& s = scratch[slot];
    if (s.count < count) {
      // the stream may still read the old buffer
      check_cuda(cudaStreamSynchronize(stream), "synchronise before a scratch reallocation");
      if (s.ptr) cudaFree(s.ptr);
      s.ptr = nullptr;
      s.count = 0;
      check_cuda(cudaMalloc(&s.ptr, std::max<std::size_t>(count, 1) * sizeof(float)), "cudaMalloc (scratch)");
      s.count = count;
    }
    return s.ptr;
  }
  /// Device memory handed out by allocate() (activations), by pointer.
  std::unordered_map<const float*, std::size_t> allocations;
  std::size_t allocated_bytes = 0;
  /// Every call runs on this backend's device (the ops do not wait for the GPU: an enqueued kernel's error surfaces
  /// at the next synchronising call).
  void lock_device() { check_cuda(cudaSetDevice(device), "cudaSetDevice"); }
  /// The backend's mutex held and its device current: every op's first step.
  std::unique_lock<std::mutex> enter() {
    std::unique_lock<std::mutex> held(mutex);
    lock_device();
    return held;
  }
  void transfer(void* dst, const void* src, std::size_t n, cudaMemcpyKind kind, const char* what);
  /// Launches `kernel` over `total` elements on the stream, under the mutex (nothing when total is 0).
  template <class Kernel, class... Args>
  void launch(const char* what, std::size_t total, Kernel kernel, Args... args) {
    if (total == 0) return;
    const auto held = enter();
    kernel<<<blocks_for(total, kThreads), kThreads, 0, stream>>>(args...);
    check_launch(what);
  }

  void gemm(const GemmArgs& g) {
    if (g.m == 0 || g.n == 0 || g.batch == 0) return;
#if AFG_CUDA_CUBLAS
    if (blas != nullptr && sixteen_bit()) {
      gemm16(g);
      return;
    }
    if (blas != nullptr) {
      // row-major C = op(A) op(B)  <=>  column-major Cᵀ = op(B)ᵀ op(A)ᵀ: swap the operands, keep the flags
      const float one = 1.0f, beta = g.accumulate ? 1.0f : 0.0f;
      const cublasStatus_t s = cublas().sgemm_strided_batched(
          blas, g.tb ? CUBLAS_OP_T : CUBLAS_OP_N, g.ta ? CUBLAS_OP_T : CUBLAS_OP_N, g.n, g.m, g.k, &one, g.b,
          int(g.ldb), g.sb, g.a, int(g.lda), g.sa, &beta, g.c, int(g.ldc), g.sc, g.batch);
      if (s != CUBLAS_STATUS_SUCCESS)
        throw ModelError("cuda backend: cublasSgemmStridedBatched failed (status " + std::to_string(int(s)) + ")");
      return;
    }
#endif
    const dim3 grid(unsigned((g.n + kTile - 1) / kTile), unsigned((g.m + kTile - 1) / kTile), unsigned(g.batch));
    if (g.ta && g.tb) gemm_kernel<true, true><<<grid, 256, 0, stream>>>(g);
    else if (g.ta) gemm_kernel<true, false><<<grid, 256, 0, stream>>>(g);
    else if (g.tb) gemm_kernel<false, true><<<grid, 256, 0, stream>>>(g);
    else gemm_kernel<false, false><<<grid, 256, 0, stream>>>(g);
    check_launch("gemm kernel");
  }

#if AFG_CUDA_CUBLAS
  /// Elements an operand spans: rows x cols at row stride ld, `batch` times at element stride `stride`.
  static std::size_t span(int rows, int cols, long long ld, long long stride, int batch) {
    return std::size_t(batch - 1) * std::size_t(stride) + std::size_t(rows - 1) * std::size_t(ld) + std::size_t(cols);
  }
  /// A GEMM operand in 16 bits: `cached` (a weight) as is, else x rounded into scratch `slot` over the span it occupies
  /// (strides kept).
  const void* operand16(const void* cached, const float* x, int rows, int cols, long long ld, long long stride,
                        int batch, Scratch slot) {
    if (cached != nullptr) return cached;
    const std::size_t n = span(rows, cols, ld, stride, batch);
    void* y = buffer(slot, (n + 1) / 2);
    round_to_16bit(x, n, y);
    return y;
  }
  /// The fp16 / bf16 GEMM: operands rounded to 16 bits (a cached weight as is, an activation into kOperandA16 / B16 over the
  /// span it occupies, strides kept), fp32 accumulation and output.
  void gemm16(const GemmArgs& g) {
    if (cublas().gemm_strided_batched_ex == nullptr)
      throw ModelError("cuda backend: this libcublas has no cublasGemmStridedBatchedEx (needed by fp16 / bf16)");
    // op(A) [m x k] is stored [k x m] when ta, op(B) [k x n] stored [n x k] when tb
    const void* A = operand16(g.a16, g.a, g.ta ? g.k : g.m, g.ta ? g.m : g.k, g.lda, g.sa, g.batch, kOperandA16);
    const void* B = operand16(g.b16, g.b, g.tb ? g.n : g.k, g.tb ? g.k : g.n, g.ldb, g.sb, g.batch, kOperandB16);
    const cudaDataType t = precision == CudaPrecision::fp16 ? CUDA_R_16F : CUDA_R_16BF;
    const float one = 1.0f, beta = g.accumulate ? 1.0f : 0.0f;
    // row-major C = op(A) op(B)  <=>  column-major Cᵀ = op(B)ᵀ op(A)ᵀ (as the fp32 path)
    const cublasStatus_t s = cublas().gemm_strided_batched_ex(
        blas, g.tb ? CUBLAS_OP_T : CUBLAS_OP_N, g.ta ? CUBLAS_OP_T : CUBLAS_OP_N, g.n, g.m, g.k, &one, B, t, int(g.ldb),
        g.sb, A, t, int(g.lda), g.sa, &beta, g.c, CUDA_R_32F, int(g.ldc), g.sc, g.batch, CUBLAS_COMPUTE_32F,
        CUBLAS_GEMM_DEFAULT);
    if (s != CUBLAS_STATUS_SUCCESS)
      throw ModelError("cuda backend: cublasGemmStridedBatchedEx (" + std::string(to_string(precision)) +
                       ") failed (status " + std::to_string(int(s)) + ")");
  }
#endif

  void release() {
    for (auto& kv : weights) cudaFree(kv.second.ptr);
    for (auto& kv : weights16) cudaFree(kv.second.ptr);
    for (auto& t : rope_tables) free_rope_table(t);
    weights.clear();
    weights16.clear();
    rope_tables.clear();
    weight_bytes = 0;
  }
};

const char* to_string(CudaPrecision p) noexcept {
  switch (p) {
    case CudaPrecision::fp32: return "fp32";
    case CudaPrecision::tf32: return "tf32";
    case CudaPrecision::fp16: return "fp16";
    case CudaPrecision::bf16: return "bf16";
  }
  return "?";
}

CudaBackend::CudaBackend(int device, CudaGemm gemm, CudaPrecision precision) : impl_(std::make_unique<Impl>()) {
  int count = 0;
  const cudaError_t e = cudaGetDeviceCount(&count);
  if (e != cudaSuccess || count <= device || device < 0)
    throw ModelError("cuda backend: expected CUDA device " + std::to_string(device) + ", got " +
                     (e != cudaSuccess ? std::string(cudaGetErrorString(e)) : std::to_string(count) + " device(s)"));
  impl_->device = device;
  impl_->precision = precision;
  check_cuda(cudaSetDevice(device), "cudaSetDevice");
  check_cuda(cudaStreamCreateWithFlags(&impl_->stream, cudaStreamNonBlocking), "cudaStreamCreate");
  impl_->executor = std::make_unique<afg::CudaExecutor>(impl_->stream);
#if AFG_CUDA_CUBLAS
  if (gemm == CudaGemm::automatic && cublas().ok()) {  // else the built-in GEMM
    if (cublas().create(&impl_->blas) != CUBLAS_STATUS_SUCCESS) throw ModelError("cuda backend: cublasCreate failed");
    cublas().set_stream(impl_->blas, impl_->stream);
    // full fp32 unless TF32 was asked for (fp16 / bf16 name their compute type per call: CUBLAS_COMPUTE_32F)
    cublas().set_math_mode(impl_->blas,
                           precision == CudaPrecision::tf32 ? CUBLAS_TF32_TENSOR_OP_MATH : CUBLAS_DEFAULT_MATH);
  }
#else
  (void)gemm;
#endif
  if (precision != CudaPrecision::fp32 && std::string(gemm_name()) != "cublas") {
    const std::string why = std::string("cuda backend: precision ") + to_string(precision) +
                            " needs cuBLAS, this backend runs the built-in fp32 GEMM";
    cudaStreamDestroy(impl_->stream);
    impl_->stream = nullptr;
    throw ModelError(why);
  }
}

CudaPrecision CudaBackend::precision() const { return impl_->precision; }

const char* CudaBackend::gemm_name() const {
#if AFG_CUDA_CUBLAS
  if (impl_->blas != nullptr) return "cublas";
#endif
  return "builtin";
}

CudaBackend::~CudaBackend() {
  if (!impl_) return;
  cudaStreamSynchronize(impl_->stream);
  impl_->release();
  for (auto& s : impl_->scratch)
    if (s.ptr) cudaFree(s.ptr);
  for (auto& a : impl_->allocations) cudaFree(const_cast<float*>(a.first));  // buffers outliving the backend
  impl_->executor.reset();
#if AFG_CUDA_CUBLAS
  if (impl_->blas) cublas().destroy(impl_->blas);
#endif
  if (impl_->stream) cudaStreamDestroy(impl_->stream);
}

void CudaBackend::clear_weight_cache() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  check_cuda(cudaStreamSynchronize(impl_->stream), "synchronise");
  impl_->release();
}

std::size_t CudaBackend::device_bytes() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  std::size_t b = impl_->weight_bytes + impl_->allocated_bytes;
  for (const auto& s : impl_->scratch) b += s.count * sizeof(float);
  return b;
}

// ---- memory -----------------------------------------------------------------------------------------------------
BackendPtr<float> CudaBackend::allocate(std::size_t count) const {
  Impl& d = *impl_;
  const auto held = d.enter();
  float* p = nullptr;
  check_cuda(cudaMalloc(&p, std::max<std::size_t>(count, 1) * sizeof(float)),
             ("cudaMalloc of " + std::to_string(count) + " floats (activations)").c_str());
  check_cuda(cudaMemsetAsync(p, 0, std::max<std::size_t>(count, 1) * sizeof(float), d.stream), "cudaMemset (allocate)");
  d.allocations[p] = count;
  d.allocated_bytes += count * sizeof(float);
  return BackendPtr<float>::adopt(p);
}

void CudaBackend::release(BackendPtr<float> p_mem) const {
  float* p = p_mem.get();
  if (p == nullptr) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  const auto it = d.allocations.find(p);
  if (it == d.allocations.end()) throw ModelError("cuda backend: release of a pointer this backend did not allocate");
  d.allocated_bytes -= it->second * sizeof(float);
  d.allocations.erase(it);
  check_cuda(cudaStreamSynchronize(d.stream), "synchronise before a release");  // queued ops may still use it
  check_cuda(cudaFree(p), "cudaFree");
}

// A host <-> device copy that returns when it is complete (download: the host data is ready; upload: the host array
// may change after return).
void CudaBackend::Impl::transfer(void* dst, const void* src, std::size_t n, cudaMemcpyKind kind, const char* what) {
  if (n == 0) return;
  const auto held = enter();
  check_cuda(cudaMemcpyAsync(dst, src, n * sizeof(float), kind, stream), what);
  check_cuda(cudaStreamSynchronize(stream), what);
}

void CudaBackend::upload(BackendPtr<float> dst_mem, const float* host, std::size_t n) const {
  float* dst = dst_mem.get();
  impl_->transfer(dst, host, n, cudaMemcpyHostToDevice, "upload");
}

void CudaBackend::download(float* host, BackendPtr<const float> src_mem, std::size_t n) const {
  const float* src = src_mem.get();
  impl_->transfer(host, src, n, cudaMemcpyDeviceToHost, "download");
}

void CudaBackend::copy(BackendPtr<float> dst_mem, BackendPtr<const float> src_mem, std::size_t n) const {
  float* dst = dst_mem.get();
  const float* src = src_mem.get();
  if (n == 0 || dst == src) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  check_cuda(cudaMemcpyAsync(dst, src, n * sizeof(float), cudaMemcpyDeviceToDevice, d.stream), "copy");
}

// ---- the network's ops (device pointers in and out; nothing waits) -------------------------------------------------
void CudaBackend::do_linear(BackendMatrix<const float> x_mat, const LinearW& w, BackendMatrix<float> y_mat,
                            bool accumulate) const {
  const float* x = x_mat.data().get();
  float* y = y_mat.data().get();
  const int n = x_mat.rows(), ldx = x_mat.ld(), ldy = y_mat.ld();
  if (n == 0) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  const float* b = d.weight(w.b, std::size_t(w.out));
  GemmArgs g;  // Y [n x out] = X [n x in] · Wᵀ (W [out x in])
  g.tb = true;
  g.m = n, g.n = w.out, g.k = w.in;
  g.a = x, g.lda = ldx;
  d.gemm_weight(w.w, std::size_t(w.out) * w.in, &g.b, &g.b16);
  g.ldb = w.in;
  g.c = y, g.ldc = ldy;
  g.accumulate = accumulate;
  d.gemm(g);
  if (b) {
    add_row_bias<<<blocks_for(std::size_t(n) * w.out, kThreads), kThreads, 0, d.stream>>>(y, n, w.out, ldy, b);
    check_launch("linear bias");
  }
}

void CudaBackend::do_layernorm(BackendMatrix<const float> x, const NormW& w, float eps, BackendMatrix<float> y) const {
  const int n = x.rows();
  if (n == 0) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  const float* W = d.weight(w.w, std::size_t(w.dim));
  const float* B = d.weight(w.b, std::size_t(w.dim));
  layernorm_kernel<<<unsigned(n), kNormThreads, 0, d.stream>>>(x.data().get(), x.ld(), w.dim, W, B, eps,
                                                                y.data().get(), y.ld());
  check_launch("layernorm");
}

void CudaBackend::do_gelu(BackendPtr<float> x_mem, std::size_t count) const {
  float* x = x_mem.get();
  if (count == 0) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  gelu_kernel<<<blocks_for(count, kThreads), kThreads, 0, d.stream>>>(x, count);
  check_launch("gelu");
}

void CudaBackend::do_rope2d(BackendMatrix<float> x_mat, int heads, const std::int64_t* pos, float base, bool fp16) const {
  float* x = x_mat.data().get();
  const int n = x_mat.rows(), ld = x_mat.ld(), hd = x_mat.cols() / heads;
  if (n == 0) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  const int q = hd / 4;
  const Impl::RopeTable& t = d.rope_table(pos, n, base, q);  // the frequencies and positions, uploaded once
  rope2d_kernel<<<blocks_for(std::size_t(n) * 2 * q * heads, kThreads), kThreads, 0, d.stream>>>(x, n, ld, heads, hd, t.P,
                                                                                                 t.inv, fp16);
  check_launch("rope2d");
}

void CudaBackend::do_attention(BackendMatrix<const float> q_mat, BackendMatrix<const float> k_mat,
                               BackendMatrix<const float> v_mat, int heads, BackendMatrix<float> out_mat) const {
  const float* q = q_mat.data().get();
  const float* k = k_mat.data().get();
  const float* v = v_mat.data().get();
  float* out = out_mat.data().get();
  const int ldq = q_mat.ld(), ldk = k_mat.ld(), ldv = v_mat.ld(), ldo = out_mat.ld();
  const int nq = q_mat.rows(), nk = k_mat.rows(), hd = q_mat.cols() / heads;
  if (nq == 0) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
  const std::size_t per_query = std::size_t(heads) * std::max(nk, 1);
  const int block = static_cast<int>(std::max<std::size_t>(1, std::min<std::size_t>(nq, kAttentionScoreFloats / per_query)));
  float* S = d.buffer(Impl::kAttentionScores, std::size_t(block) * per_query);
  for (int q0 = 0; q0 < nq; q0 += block) {
    const int bn = std::min(block, nq - q0);
    GemmArgs s;  // S_h [bn x nk] = Q_h [bn x hd] · K_hᵀ, heads batched (column offset h·hd)
    s.tb = true;
    s.m = bn, s.n = nk, s.k = hd;
    s.a = q + std::size_t(q0) * ldq, s.lda = ldq, s.sa = hd;
    s.b = k, s.ldb = ldk, s.sb = hd;
    s.c = S, s.ldc = nk, s.sc = (long long)bn * nk;
    s.batch = heads;
    d.gemm(s);
    softmax_rows<<<unsigned(bn) * unsigned(heads), 256, 0, d.stream>>>(S, nk, scale);
    check_launch("softmax");
    GemmArgs o;  // O_h [bn x hd] = P_h [bn x nk] · V_h [nk x hd]
    o.m = bn, o.n = hd, o.k = nk;
    o.a = S, o.lda = nk, o.sa = (long long)bn * nk;
    o.b = v, o.ldb = ldv, o.sb = hd;
    o.c = out + std::size_t(q0) * ldo, o.ldc = ldo, o.sc = hd;
    o.batch = heads;
    d.gemm(o);
  }
}

void CudaBackend::do_conv2d(BackendMaps<const float> x_maps, const ConvW& c, int stride, int pad,
                            BackendMaps<float> y_maps) const {
  const float* x = x_maps.data().get();
  float* y = y_maps.data().get();
  const int h = x_maps.height(), w = x_maps.width();
  Impl& d = *impl_;
  const auto held = d.enter();
  const int k = c.kh;
  const int ho = (h + 2 * pad - k) / stride + 1, wo = (w + 2 * pad - k) / stride + 1;
  const int kk = c.in * k * k;
  const std::size_t hw_out = std::size_t(ho) * wo;
  const float* B = d.weight(c.b, std::size_t(c.out));
  GemmArgs g;  // Y [out x cols] = W [out x kk] · Col [kk x cols]
  g.m = c.out, g.k = kk;
  d.gemm_weight(c.w, std::size_t(c.out) * kk, &g.a, &g.a16);
  g.lda = kk;
  g.ldc = (long long)hw_out;
  if (k == 1 && stride == 1 && pad == 0) {
    g.n = int(hw_out), g.b = x, g.ldb = (long long)hw_out, g.c = y;
    d.gemm(g);
  } else {
    const int rows_per_tile = std::max<int>(1, static_cast<int>(kConvColumnFloats / (std::size_t(kk) * wo)));
    for (int r0 = 0; r0 < ho; r0 += rows_per_tile) {
      const int nr = std::min(rows_per_tile, ho - r0);
      const std::size_t cols = std::size_t(nr) * wo;
      float* col = d.buffer(Impl::kConvColumns, std::size_t(kk) * cols);
      im2col_kernel<<<blocks_for(std::size_t(kk) * cols, kThreads), kThreads, 0, d.stream>>>(x, h, w, k, stride, pad, wo,
                                                                                            r0, nr, kk, col);
      check_launch("im2col");
      g.n = int(cols), g.b = col, g.ldb = (long long)cols, g.c = y + std::size_t(r0) * wo;
      d.gemm(g);
    }
  }
  if (B) {
    add_channel_bias<<<blocks_for(std::size_t(c.out) * hw_out, kThreads), kThreads, 0, d.stream>>>(y, c.out, hw_out, B);
    check_launch("conv2d bias");
  }
}

void CudaBackend::do_conv_transpose2d(BackendMaps<const float> x_maps, const ConvW& c, BackendMaps<float> y_maps) const {
  const float* x = x_maps.data().get();
  float* y = y_maps.data().get();
  const int h = x_maps.height(), w = x_maps.width();
  Impl& d = *impl_;
  const auto held = d.enter();
  const int k = c.kh, kk = k * k;
  const std::size_t hw = std::size_t(h) * w;
  const float* B = d.weight(c.b, std::size_t(c.out));
  float* T = d.buffer(Impl::kConvColumns, std::size_t(c.out) * kk * hw);
  GemmArgs g;  // T [out·kk x hw] = Wᵀ (W [in x out·kk]) · X [in x hw]
  g.ta = true;
  g.m = c.out * kk, g.n = int(hw), g.k = c.in;
  d.gemm_weight(c.w, std::size_t(c.in) * c.out * kk, &g.a, &g.a16);
  g.lda = (long long)c.out * kk;
  g.b = x, g.ldb = (long long)hw;
  g.c = T, g.ldc = (long long)hw;
  d.gemm(g);
  convt_scatter<<<blocks_for(std::size_t(c.out) * kk * hw, kThreads), kThreads, 0, d.stream>>>(T, c.out, h, w, k, B, y);
  check_launch("conv_transpose2d scatter");
}

void CudaBackend::do_upsample2x(BackendMaps<const float> x_maps, BackendMaps<float> y_maps) const {
  const float* x = x_maps.data().get();
  float* y = y_maps.data().get();
  const int c = x_maps.channels(), h = x_maps.height(), w = x_maps.width();
  Impl& d = *impl_;
  const auto held = d.enter();
  const int ho = 2 * h, wo = 2 * w;
  const float sh = ho > 1 ? static_cast<float>(h - 1) / static_cast<float>(ho - 1) : 0.0f;
  const float sw = wo > 1 ? static_cast<float>(w - 1) / static_cast<float>(wo - 1) : 0.0f;
  const std::size_t total = std::size_t(c) * ho * wo;
  upsample2x_kernel<<<blocks_for(total, kThreads), kThreads, 0, d.stream>>>(x, c, h, w, sh, sw, y);
  check_launch("upsample2x");
}

// ---- element ops ------------------------------------------------------------------------------------------------
void CudaBackend::do_add(BackendPtr<float> x_mem, BackendPtr<const float> y_mem, std::size_t n) const {
  float* x = x_mem.get();
  const float* y = y_mem.get();
  impl_->launch("add", n, add_kernel, x, y, n);
}
void CudaBackend::do_add_row(BackendMatrix<float> x_mat, BackendPtr<const float> v_mem) const {
  float* x = x_mat.data().get();
  const float* v = v_mem.get();
  const int rows = x_mat.rows(), ld = x_mat.ld(), n = x_mat.cols();
  impl_->launch("add_row", std::size_t(rows) * n, add_row_kernel, x, rows, (long long)ld, v, n);
}
void CudaBackend::do_column_mean(BackendMatrix<const float> x_mat, BackendPtr<float> mean_mem) const {
  const float* x = x_mat.data().get();
  float* mean = mean_mem.get();
  const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld();
  impl_->launch("column_mean", std::size_t(cols), column_mean_kernel, x, rows, cols, (long long)ld, mean);
}
void CudaBackend::do_silu(BackendPtr<const float> x_mem, BackendPtr<float> y_mem, std::size_t n) const {
  const float* x = x_mem.get();
  float* y = y_mem.get();
  impl_->launch("silu", n, silu_kernel, x, y, n);
}
void CudaBackend::do_modulate(BackendMatrix<float> x_mat, BackendPtr<const float> shift_mem,
                              BackendPtr<const float> scale_mem) const {
  float* x = x_mat.data().get();
  const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld();
  const float* shift = shift_mem.get();
  const float* scale = scale_mem.get();
  impl_->launch("modulate", std::size_t(rows) * cols, modulate_kernel, x, rows, cols, (long long)ld, shift,
                  scale);
}
void CudaBackend::do_relu(BackendPtr<const float> x_mem, BackendPtr<float> y_mem, std::size_t n) const {
  const float* x = x_mem.get();
  float* y = y_mem.get();
  impl_->launch("relu", n, relu_kernel, x, y, n);
}
void CudaBackend::do_transpose(BackendMatrix<const float> x_mat, BackendMatrix<float> y_mat) const {
  const float* x = x_mat.data().get();
  float* y = y_mat.data().get();  // contiguous [cols, rows] (checked)
  const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld();
  impl_->launch("transpose", std::size_t(rows) * cols, transpose_kernel, x, rows, cols, (long long)ld, y);
}
void CudaBackend::do_crop(BackendMaps<const float> x_maps, BackendMaps<float> y_maps) const {
  const float* x = x_maps.data().get();
  float* y = y_maps.data().get();
  const int c = x_maps.channels(), h = x_maps.height(), w = x_maps.width(), ho = y_maps.height(), wo = y_maps.width();
  impl_->launch("crop", std::size_t(c) * ho * wo, crop_kernel, x, c, h, w, ho, wo, y);
}
void CudaBackend::do_unpatchify(BackendMatrix<const float> x_mat, int p, BackendMaps<float> y_maps) const {
  const float* x = x_mat.data().get();  // contiguous [gh·gw, c·p²] (checked)
  float* y = y_maps.data().get();
  const int c = y_maps.channels(), gh = y_maps.height() / p, gw = y_maps.width() / p;
  impl_->launch("unpatchify", std::size_t(c) * gh * p * gw * p, unpatchify_kernel, x, gh, gw, c, p, y);
}

void CudaBackend::do_attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int head_dim,
                                    BackendPtr<double> x_mem, bool accumulate) const {
  double* x = x_mem.get();
  const int cols = q.cols();
  Impl& d = *impl_;
  const auto held = d.enter();
  double* kbar = reinterpret_cast<double*>(d.buffer(Impl::kMeanKeys, 2 * std::size_t(cols)));  // cols doubles
  // no flag: a non-finite value stays in x, and the rule's observe_attention_sums rejects it on the host
  const afg::Status s = afg::attention_mean_layer(library_view<afg::Device>(q), library_view<afg::Device>(k), head_dim,
                                                  kbar, x, accumulate, nullptr, d.stream);
  if (s != afg::Status::ok)
    throw ModelError(std::string("CUDA attention_mean: ") + afg::to_string(s) + " (q " + q.shape() + ", k " + k.shape() +
                     ", head_dim " + std::to_string(head_dim) + ")");
}

bool CudaBackend::do_all_finite(BackendMatrix<const float> a, BackendMatrix<const float> b) const {
  Impl& d = *impl_;
  const auto held = d.enter();
  return d.executor->all_finite(library_view<afg::Device>(a), library_view<afg::Device>(b));
}

afg::UpdateNorms CudaBackend::do_gated_update(BackendMatrix<float> S, BackendMatrix<const float> S_hat,
                                              const float* G) const {
  Impl& d = *impl_;
  const auto held = d.enter();
  return (*d.executor)(library_view<afg::Device>(S), library_view<afg::Device>(S_hat), G);
}

void CudaBackend::synchronize() const {
  Impl& d = *impl_;
  const auto held = d.enter();
  check_cuda(cudaStreamSynchronize(d.stream), "synchronise");
}

bool cuda_device_available() noexcept {
  int n = 0;
  return cudaGetDeviceCount(&n) == cudaSuccess && n > 0;
}

const Backend& cuda_backend(CudaPrecision precision) {
  static std::mutex m;
  static std::unique_ptr<const CudaBackend> backends[4];
  std::lock_guard<std::mutex> lock(m);
  auto& b = backends[static_cast<int>(precision)];
  if (!b) b = std::make_unique<const CudaBackend>(0, CudaGemm::automatic, precision);
  return *b;
}

}  // namespace afg::ref

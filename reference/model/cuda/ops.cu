// The CUDA backend's ops (backend.hpp's list; cuda_backend.hpp for how each runs): device pointers in and out, every
// kernel enqueued on the backend's stream without waiting. The kernels are in kernels.cuh (this file's translation unit
// only), the GEMMs go through CudaGemmEngine (gemm.hpp), the weights through the weight cache (weight_cache.hpp).
#include <cuda_runtime.h>

#include <algorithm>
#include <cmath>
#include <string>

#include "afg/gate/cuda.cuh"
#include "afg/update/cuda.cuh"
#include "model/cuda/backend_state.hpp"
#include "model/cuda/kernels.cuh"
#include "model/cuda/launch.cuh"
#include "model/cuda_backend.hpp"

namespace afg::ref {

namespace {

constexpr std::size_t kAttentionScoreFloats = std::size_t(1) << 24;  // S <= 64 MiB
constexpr std::size_t kConvColumnFloats = std::size_t(1) << 24;      // im2col tile <= 64 MiB

/// Launches `kernel` over `total` elements on the stream, under the backend's mutex (nothing when total is 0).
template <class Kernel, class... Args>
void launch(CudaBackend::Impl& d, const char* what, std::size_t total, Kernel kernel, Args... args) {
  if (total == 0) return;
  const auto held = d.enter();
  kernel<<<blocks_for(total, kThreads), kThreads, 0, d.stream.get()>>>(args...);
  check_launch(what);
}

}  // namespace

std::shared_ptr<afg::CudaExecutor> make_gate_executor(cudaStream_t stream) {
  return std::make_shared<afg::CudaExecutor>(stream);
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
  const float* b = d.weights.fp32(*w.prepared, w.b, std::size_t(w.out));
  GemmArgs g;  // Y [n x out] = X [n x in] · Wᵀ (W [out x in])
  g.tb = true;
  g.m = n, g.n = w.out, g.k = w.in;
  g.a = x, g.lda = ldx;
  d.weights.gemm_operand(*w.prepared, w.w, std::size_t(w.out) * w.in, d.scratch, &g.b, &g.b16);
  g.ldb = w.in;
  g.c = y, g.ldc = ldy;
  g.accumulate = accumulate;
  d.gemm.run(g, d.scratch);
  if (b) {
    add_row_bias<<<blocks_for(std::size_t(n) * w.out, kThreads), kThreads, 0, d.stream.get()>>>(y, n, w.out, ldy, b);
    check_launch("linear bias");
  }
}

void CudaBackend::do_layernorm(BackendMatrix<const float> x, const NormW& w, float eps, BackendMatrix<float> y) const {
  const int n = x.rows();
  if (n == 0) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  const float* W = d.weights.fp32(*w.prepared, w.w, std::size_t(w.dim));
  const float* B = d.weights.fp32(*w.prepared, w.b, std::size_t(w.dim));
  layernorm_kernel<<<unsigned(n), kNormThreads, 0, d.stream.get()>>>(x.data().get(), x.ld(), w.dim, W, B, eps,
                                                                      y.data().get(), y.ld());
  check_launch("layernorm");
}

void CudaBackend::do_gelu(BackendPtr<float> x_mem, std::size_t count) const {
  float* x = x_mem.get();
  if (count == 0) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  gelu_kernel<<<blocks_for(count, kThreads), kThreads, 0, d.stream.get()>>>(x, count);
  check_launch("gelu");
}

void CudaBackend::do_rope2d(BackendMatrix<float> x_mat, int heads, const std::int64_t* pos, float base, bool fp16) const {
  float* x = x_mat.data().get();
  const int n = x_mat.rows(), ld = x_mat.ld(), hd = x_mat.cols() / heads;
  if (n == 0) return;
  Impl& d = *impl_;
  const auto held = d.enter();
  const int q = hd / 4;
  const CudaRopeTables::Table& t = d.rope.get(pos, n, base, q);  // the frequencies and positions, uploaded once
  rope2d_kernel<<<blocks_for(std::size_t(n) * 2 * q * heads, kThreads), kThreads, 0, d.stream.get()>>>(
      x, n, ld, heads, hd, t.P, t.inv, fp16);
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
  float* S = d.scratch.get(CudaScratch::kAttentionScores, std::size_t(block) * per_query);
  for (int q0 = 0; q0 < nq; q0 += block) {
    const int bn = std::min(block, nq - q0);
    GemmArgs s;  // S_h [bn x nk] = Q_h [bn x hd] · K_hᵀ, heads batched (column offset h·hd)
    s.tb = true;
    s.m = bn, s.n = nk, s.k = hd;
    s.a = q + std::size_t(q0) * ldq, s.lda = ldq, s.sa = hd;
    s.b = k, s.ldb = ldk, s.sb = hd;
    s.c = S, s.ldc = nk, s.sc = (long long)bn * nk;
    s.batch = heads;
    d.gemm.run(s, d.scratch);
    softmax_rows<<<unsigned(bn) * unsigned(heads), 256, 0, d.stream.get()>>>(S, nk, scale);
    check_launch("softmax");
    GemmArgs o;  // O_h [bn x hd] = P_h [bn x nk] · V_h [nk x hd]
    o.m = bn, o.n = hd, o.k = nk;
    o.a = S, o.lda = nk, o.sa = (long long)bn * nk;
    o.b = v, o.ldb = ldv, o.sb = hd;
    o.c = out + std::size_t(q0) * ldo, o.ldc = ldo, o.sc = hd;
    o.batch = heads;
    d.gemm.run(o, d.scratch);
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
  const float* B = d.weights.fp32(*c.prepared, c.b, std::size_t(c.out));
  GemmArgs g;  // Y [out x cols] = W [out x kk] · Col [kk x cols]
  g.m = c.out, g.k = kk;
  d.weights.gemm_operand(*c.prepared, c.w, std::size_t(c.out) * kk, d.scratch, &g.a, &g.a16);
  g.lda = kk;
  g.ldc = (long long)hw_out;
  if (k == 1 && stride == 1 && pad == 0) {
    g.n = int(hw_out), g.b = x, g.ldb = (long long)hw_out, g.c = y;
    d.gemm.run(g, d.scratch);
  } else {
    const int rows_per_tile = std::max<int>(1, static_cast<int>(kConvColumnFloats / (std::size_t(kk) * wo)));
    for (int r0 = 0; r0 < ho; r0 += rows_per_tile) {
      const int nr = std::min(rows_per_tile, ho - r0);
      const std::size_t cols = std::size_t(nr) * wo;
      float* col = d.scratch.get(CudaScratch::kConvColumns, std::size_t(kk) * cols);
      im2col_kernel<<<blocks_for(std::size_t(kk) * cols, kThreads), kThreads, 0, d.stream.get()>>>(
          x, h, w, k, stride, pad, wo, r0, nr, kk, col);
      check_launch("im2col");
      g.n = int(cols), g.b = col, g.ldb = (long long)cols, g.c = y + std::size_t(r0) * wo;
      d.gemm.run(g, d.scratch);
    }
  }
  if (B) {
    add_channel_bias<<<blocks_for(std::size_t(c.out) * hw_out, kThreads), kThreads, 0, d.stream.get()>>>(y, c.out, hw_out, B);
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
  const float* B = d.weights.fp32(*c.prepared, c.b, std::size_t(c.out));
  float* T = d.scratch.get(CudaScratch::kConvColumns, std::size_t(c.out) * kk * hw);
  GemmArgs g;  // T [out·kk x hw] = Wᵀ (W [in x out·kk]) · X [in x hw]
  g.ta = true;
  g.m = c.out * kk, g.n = int(hw), g.k = c.in;
  d.weights.gemm_operand(*c.prepared, c.w, std::size_t(c.in) * c.out * kk, d.scratch, &g.a, &g.a16);
  g.lda = (long long)c.out * kk;
  g.b = x, g.ldb = (long long)hw;
  g.c = T, g.ldc = (long long)hw;
  d.gemm.run(g, d.scratch);
  convt_scatter<<<blocks_for(std::size_t(c.out) * kk * hw, kThreads), kThreads, 0, d.stream.get()>>>(T, c.out, h, w, k, B, y);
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
  upsample2x_kernel<<<blocks_for(total, kThreads), kThreads, 0, d.stream.get()>>>(x, c, h, w, sh, sw, y);
  check_launch("upsample2x");
}

// ---- element ops ------------------------------------------------------------------------------------------------
void CudaBackend::do_add(BackendPtr<float> x_mem, BackendPtr<const float> y_mem, std::size_t n) const {
  float* x = x_mem.get();
  const float* y = y_mem.get();
  launch(*impl_, "add", n, add_kernel, x, y, n);
}
void CudaBackend::do_add_row(BackendMatrix<float> x_mat, BackendPtr<const float> v_mem) const {
  float* x = x_mat.data().get();
  const float* v = v_mem.get();
  const int rows = x_mat.rows(), ld = x_mat.ld(), n = x_mat.cols();
  launch(*impl_, "add_row", std::size_t(rows) * n, add_row_kernel, x, rows, (long long)ld, v, n);
}
void CudaBackend::do_column_mean(BackendMatrix<const float> x_mat, BackendPtr<float> mean_mem) const {
  const float* x = x_mat.data().get();
  float* mean = mean_mem.get();
  const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld();
  launch(*impl_, "column_mean", std::size_t(cols), column_mean_kernel, x, rows, cols, (long long)ld, mean);
}
void CudaBackend::do_silu(BackendPtr<const float> x_mem, BackendPtr<float> y_mem, std::size_t n) const {
  const float* x = x_mem.get();
  float* y = y_mem.get();
  launch(*impl_, "silu", n, silu_kernel, x, y, n);
}
void CudaBackend::do_modulate(BackendMatrix<float> x_mat, BackendPtr<const float> shift_mem,
                              BackendPtr<const float> scale_mem) const {
  float* x = x_mat.data().get();
  const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld();
  const float* shift = shift_mem.get();
  const float* scale = scale_mem.get();
  launch(*impl_, "modulate", std::size_t(rows) * cols, modulate_kernel, x, rows, cols, (long long)ld, shift,
                  scale);
}
void CudaBackend::do_relu(BackendPtr<const float> x_mem, BackendPtr<float> y_mem, std::size_t n) const {
  const float* x = x_mem.get();
  float* y = y_mem.get();
  launch(*impl_, "relu", n, relu_kernel, x, y, n);
}
void CudaBackend::do_transpose(BackendMatrix<const float> x_mat, BackendMatrix<float> y_mat) const {
  const float* x = x_mat.data().get();
  float* y = y_mat.data().get();  // contiguous [cols, rows] (checked)
  const int rows = x_mat.rows(), cols = x_mat.cols(), ld = x_mat.ld();
  launch(*impl_, "transpose", std::size_t(rows) * cols, transpose_kernel, x, rows, cols, (long long)ld, y);
}
void CudaBackend::do_crop(BackendMaps<const float> x_maps, BackendMaps<float> y_maps) const {
  const float* x = x_maps.data().get();
  float* y = y_maps.data().get();
  const int c = x_maps.channels(), h = x_maps.height(), w = x_maps.width(), ho = y_maps.height(), wo = y_maps.width();
  launch(*impl_, "crop", std::size_t(c) * ho * wo, crop_kernel, x, c, h, w, ho, wo, y);
}
void CudaBackend::do_unpatchify(BackendMatrix<const float> x_mat, int p, BackendMaps<float> y_maps) const {
  const float* x = x_mat.data().get();  // contiguous [gh·gw, c·p²] (checked)
  float* y = y_maps.data().get();
  const int c = y_maps.channels(), gh = y_maps.height() / p, gw = y_maps.width() / p;
  launch(*impl_, "unpatchify", std::size_t(c) * gh * p * gw * p, unpatchify_kernel, x, gh, gw, c, p, y);
}

void CudaBackend::do_attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int head_dim,
                                    BackendPtr<double> x_mem, bool accumulate) const {
  double* x = x_mem.get();
  const int cols = q.cols();
  Impl& d = *impl_;
  const auto held = d.enter();
  double* kbar = reinterpret_cast<double*>(d.scratch.get(CudaScratch::kMeanKeys, 2 * std::size_t(cols)));  // cols doubles
  // no flag: a non-finite value stays in x, and the rule's observe_attention_sums rejects it on the host
  const afg::Status s = afg::attention_mean_layer(library_view<afg::Device>(q), library_view<afg::Device>(k), head_dim,
                                                  kbar, x, accumulate, nullptr, d.stream.get());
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

}  // namespace afg::ref

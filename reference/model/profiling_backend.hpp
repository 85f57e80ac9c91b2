// A Backend that forwards every op to another backend and accumulates, per op, the calls, the wall time and the
// arithmetic done, so a run can say where a frame's time goes (`afg run --profile`, the model benchmark):
//
//   seconds(op) = Σ over calls of the wall time of inner.op(...)   (+ inner.synchronize() on a device backend, so a
//                                                                     kernel is charged to the op that queued it)
//   flops:  linear 2·n·in·out · conv2d 2·out·in·kh·kw·ho·wo · conv_transpose2d 2·in·out·kh·kw·h·w
//           attention 4·nq·nk·hd·heads · attention_mean (2n + m)·cols; the other ops count none
//
// The results are the inner backend's, bit for bit (the wrapper only times). Synchronising after every op removes the
// overlap a device backend would otherwise have, so its profile is a little slower than an unprofiled run. Counters
// are not atomic: profile one session at a time (the network calls ops from one thread).
#pragma once

#include <chrono>
#include <string>
#include <type_traits>
#include <vector>

#include "model/backend.hpp"

namespace afg::ref {

struct OpProfile {
  std::string op;
  long long calls = 0;
  double seconds = 0;
  double flops = 0;  ///< 0 for the ops that count none (memory and element ops)
};

/// The profile as CSV (op,calls,seconds,seconds_per_frame,share,gflops_per_s) and as an aligned table for a terminal;
/// frames > 0 divides the time per frame; share is of the time summed over all ops.
std::string profile_csv(const std::vector<OpProfile>& profile, long long frames);
std::string profile_table(const std::vector<OpProfile>& profile, long long frames);

class ProfilingBackend final : public Backend {
 public:
  explicit ProfilingBackend(const Backend& inner) : inner_(inner) {}

  /// Every op called at least once since construction or reset(), the most time first.
  std::vector<OpProfile> profile() const;
  void reset();
  const Backend& inner() const { return inner_; }

  const char* name() const override { return inner_.name(); }
  void linear(BackendPtr<const float> x, int n, int ldx, const LinearW& w, BackendPtr<float> y, int ldy,
              bool accumulate = false) const override;
  void layernorm(BackendPtr<const float> x, int n, int ldx, const NormW& w, float eps, BackendPtr<float> y,
                 int ldy) const override;
  void gelu(BackendPtr<float> x, std::size_t count) const override;
  void rope2d(BackendPtr<float> x, int n, int ld, int heads, int head_dim, const std::int64_t* pos, float base,
              bool fp16) const override;
  void attention(BackendPtr<const float> q, int ldq, BackendPtr<const float> k, int ldk,
                 BackendPtr<const float> v, int ldv, int nq, int nk, int heads, int head_dim,
                 BackendPtr<float> out, int ldo) const override;
  void conv2d(BackendPtr<const float> x, int h, int w, const ConvW& c, int stride, int pad,
              BackendPtr<float> y) const override;
  void conv_transpose2d(BackendPtr<const float> x, int h, int w, const ConvW& c, BackendPtr<float> y) const override;
  void upsample2x(BackendPtr<const float> x, int c, int h, int w, BackendPtr<float> y) const override;

  // memory
  bool host_memory() const override { return inner_.host_memory(); }
  BackendPtr<float> allocate(std::size_t count) const override;
  void release(BackendPtr<float> p) const override;
  void upload(BackendPtr<float> dst, const float* host, std::size_t n) const override;
  void download(float* host, BackendPtr<const float> src, std::size_t n) const override;
  void copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const override;

  // element ops
  void add(BackendPtr<float> x, BackendPtr<const float> y, std::size_t n) const override;
  void add_row(BackendPtr<float> x, int rows, int ld, BackendPtr<const float> v, int n) const override;
  void column_mean(BackendPtr<const float> x, int rows, int cols, int ld, BackendPtr<float> mean) const override;
  void silu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const override;
  void modulate(BackendPtr<float> x, int rows, int cols, int ld, BackendPtr<const float> shift,
                BackendPtr<const float> scale) const override;
  void relu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const override;
  void transpose(BackendPtr<const float> x, int rows, int cols, int ld, BackendPtr<float> y) const override;
  void crop(BackendPtr<const float> x, int c, int h, int w, int ho, int wo, BackendPtr<float> y) const override;
  void unpatchify(BackendPtr<const float> x, int gh, int gw, int c, int p, BackendPtr<float> y) const override;

  // the gate's reduction
  void attention_mean(BackendPtr<const float> q, int ldq, int n, BackendPtr<const float> k, int ldk, int m,
                      int cols, int head_dim, BackendPtr<double> x, bool accumulate) const override;
  bool all_finite(BackendPtr<const float> a, BackendPtr<const float> b, int rows, int cols) const override;
  afg::UpdateNorms gated_update(BackendPtr<float> S, BackendPtr<const float> S_hat, const float* G, int rows,
                                int cols) const override;
  void synchronize() const override { inner_.synchronize(); }

 private:
  enum Op : int {
    kLinear, kLayernorm, kGelu, kRope2d, kAttention, kConv2d, kConvTranspose2d, kUpsample2x,
    kAllocate, kRelease, kUpload, kDownload, kCopy,
    kAdd, kAddRow, kColumnMean, kSilu, kModulate, kRelu, kTranspose, kCrop, kUnpatchify,
    kAttentionMean, kAllFinite, kGatedUpdate, kOpCount
  };
  /// Runs f() (the forwarded call), synchronises a device backend, and charges the time and flops to op (an op that
  /// throws is not charged: the exception goes on as it came).
  template <class F>
  decltype(auto) timed(Op op, double flops, F&& f) const {
    const auto t0 = std::chrono::steady_clock::now();
    if constexpr (std::is_void_v<decltype(f())>) {
      f();
      charge(op, flops, t0);
    } else {
      auto r = f();
      charge(op, flops, t0);
      return r;
    }
  }
  void charge(Op op, double flops, std::chrono::steady_clock::time_point t0) const;

  const Backend& inner_;
  mutable OpProfile stats_[kOpCount];
};

}  // namespace afg::ref

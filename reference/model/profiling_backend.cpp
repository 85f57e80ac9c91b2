#include "model/profiling_backend.hpp"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <type_traits>

namespace afg::ref {

namespace {
constexpr const char* kOpNames[] = {
    "linear", "layernorm", "gelu", "rope2d", "attention", "conv2d", "conv_transpose2d", "upsample2x",
    "allocate", "release", "upload", "download", "copy",
    "add", "add_row", "column_mean", "silu", "modulate", "relu", "transpose", "crop", "unpatchify",
    "attention_mean", "all_finite", "gated_update"};
double d(long long v) { return static_cast<double>(v); }

struct Row {
  double seconds_per_frame, share, gflops;
};
/// Per-op figures: time per frame (frames > 0), share of the summed time, GFLOP/s (0 for the ops that count none).
std::vector<Row> rows_of(const std::vector<OpProfile>& profile, long long frames, double& total) {
  total = 0;
  for (const auto& p : profile) total += p.seconds;
  std::vector<Row> rows;
  for (const auto& p : profile)
    rows.push_back({p.seconds / (frames > 0 ? d(frames) : 1.0), total > 0 ? p.seconds / total : 0.0,
                    p.flops > 0 && p.seconds > 0 ? p.flops / p.seconds * 1e-9 : 0.0});
  return rows;
}
}  // namespace

std::string profile_csv(const std::vector<OpProfile>& profile, long long frames) {
  double total = 0;
  const auto rows = rows_of(profile, frames, total);
  std::string out = "op,calls,seconds,seconds_per_frame,share,gflops_per_s\n";
  char line[192];
  for (std::size_t i = 0; i < rows.size(); ++i) {
    std::snprintf(line, sizeof line, "%s,%lld,%.6f,%.6f,%.4f,%.2f\n", profile[i].op.c_str(), profile[i].calls,
                  profile[i].seconds, rows[i].seconds_per_frame, rows[i].share, rows[i].gflops);
    out += line;
  }
  return out;
}

std::string profile_table(const std::vector<OpProfile>& profile, long long frames) {
  double total = 0;
  const auto rows = rows_of(profile, frames, total);
  char line[192];
  std::snprintf(line, sizeof line, "%-18s %9s %10s %10s %7s %9s\n", "op", "calls", "seconds", "s/frame", "share",
                "GFLOP/s");
  std::string out = line;
  for (std::size_t i = 0; i < rows.size(); ++i) {
    std::snprintf(line, sizeof line, "%-18s %9lld %10.4f %10.4f %6.1f%% %9.1f\n", profile[i].op.c_str(),
                  profile[i].calls, profile[i].seconds, rows[i].seconds_per_frame, 100 * rows[i].share, rows[i].gflops);
    out += line;
  }
  std::snprintf(line, sizeof line, "%-18s %9s %10.4f %10.4f\n", "all ops", "", total,
                total / (frames > 0 ? d(frames) : 1.0));
  return out + line;
}

namespace {

class Profiler final : public ProfilingBackend {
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

  void charge(Op op, double flops, std::chrono::steady_clock::time_point t0) const {
    if (!inner_.host_memory()) inner_.synchronize();
    OpProfile& s = stats_[op];
    s.calls += 1;
    s.seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    s.flops += flops;
  }

 public:
  explicit Profiler(const Backend& inner) : inner_(inner) {}
  const char* name() const override { return inner_.name(); }
  bool host_memory() const override { return inner_.host_memory(); }
  WeightFormat weight_format() const override { return inner_.weight_format(); }
  void synchronize() const override { inner_.synchronize(); }
  const Backend& inner() const override { return inner_; }
  std::vector<OpProfile> profile() const override {
    static_assert(sizeof(kOpNames) / sizeof(kOpNames[0]) == kOpCount, "one name per op");
    std::vector<OpProfile> out;
    for (int op = 0; op < kOpCount; ++op)
      if (stats_[op].calls > 0) {
        out.push_back(stats_[op]);
        out.back().op = kOpNames[op];
      }
    std::stable_sort(out.begin(), out.end(),
                     [](const OpProfile& a, const OpProfile& b) { return a.seconds > b.seconds; });
    return out;
  }
  void reset() override {
    for (auto& s : stats_) s = OpProfile{};
  }

  BackendPtr<float> allocate(std::size_t count) const override {
    return timed(kAllocate, 0, [&] { return inner_.allocate(count); });
  }
  void release(BackendPtr<float> p) const override {
    timed(kRelease, 0, [&] { inner_.release(p); });
  }
  void upload(BackendPtr<float> dst, const float* host, std::size_t n) const override {
    timed(kUpload, 0, [&] { inner_.upload(dst, host, n); });
  }
  void download(float* host, BackendPtr<const float> src, std::size_t n) const override {
    timed(kDownload, 0, [&] { inner_.download(host, src, n); });
  }
  void copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const override {
    timed(kCopy, 0, [&] { inner_.copy(dst, src, n); });
  }

 protected:
  void do_linear(BackendMatrix<const float> x, const LinearW& w, BackendMatrix<float> y, bool accumulate) const override {
    timed(kLinear, 2 * d(x.rows()) * w.in * w.out, [&] { inner_.linear(x, w, y, accumulate); });
  }
  void do_layernorm(BackendMatrix<const float> x, const NormW& w, float eps, BackendMatrix<float> y) const override {
    timed(kLayernorm, 0, [&] { inner_.layernorm(x, w, eps, y); });
  }
  void do_gelu(BackendPtr<float> x, std::size_t count) const override {
    timed(kGelu, 0, [&] { inner_.gelu(x, count); });
  }
  void do_rope2d(BackendMatrix<float> x, int heads, const std::int64_t* pos, float base, bool fp16) const override {
    timed(kRope2d, 0, [&] { inner_.rope2d(x, heads, pos, base, fp16); });
  }
  void do_attention(BackendMatrix<const float> q, BackendMatrix<const float> k, BackendMatrix<const float> v, int heads,
                    BackendMatrix<float> out) const override {
    timed(kAttention, 4 * d(q.rows()) * k.rows() * q.cols(), [&] { inner_.attention(q, k, v, heads, out); });
  }
  void do_conv2d(BackendMaps<const float> x, const ConvW& c, int stride, int pad, BackendMaps<float> y) const override {
    timed(kConv2d, 2 * d(c.out) * c.in * c.kh * c.kw * y.height() * y.width(),
          [&] { inner_.conv2d(x, c, stride, pad, y); });
  }
  void do_conv_transpose2d(BackendMaps<const float> x, const ConvW& c, BackendMaps<float> y) const override {
    timed(kConvTranspose2d, 2 * d(c.in) * c.out * c.kh * c.kw * x.height() * x.width(),
          [&] { inner_.conv_transpose2d(x, c, y); });
  }
  void do_upsample2x(BackendMaps<const float> x, BackendMaps<float> y) const override {
    timed(kUpsample2x, 0, [&] { inner_.upsample2x(x, y); });
  }
  void do_add(BackendPtr<float> x, BackendPtr<const float> y, std::size_t n) const override {
    timed(kAdd, 0, [&] { inner_.add(x, y, n); });
  }
  void do_add_row(BackendMatrix<float> x, BackendPtr<const float> v) const override {
    timed(kAddRow, 0, [&] { inner_.add_row(x, v); });
  }
  void do_column_mean(BackendMatrix<const float> x, BackendPtr<float> mean) const override {
    timed(kColumnMean, 0, [&] { inner_.column_mean(x, mean); });
  }
  void do_silu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const override {
    timed(kSilu, 0, [&] { inner_.silu(x, y, n); });
  }
  void do_modulate(BackendMatrix<float> x, BackendPtr<const float> shift, BackendPtr<const float> scale) const override {
    timed(kModulate, 0, [&] { inner_.modulate(x, shift, scale); });
  }
  void do_relu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const override {
    timed(kRelu, 0, [&] { inner_.relu(x, y, n); });
  }
  void do_transpose(BackendMatrix<const float> x, BackendMatrix<float> y) const override {
    timed(kTranspose, 0, [&] { inner_.transpose(x, y); });
  }
  void do_crop(BackendMaps<const float> x, BackendMaps<float> y) const override {
    timed(kCrop, 0, [&] { inner_.crop(x, y); });
  }
  void do_unpatchify(BackendMatrix<const float> x, int patch, BackendMaps<float> y) const override {
    timed(kUnpatchify, 0, [&] { inner_.unpatchify(x, patch, y); });
  }
  void do_attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int head_dim, BackendPtr<double> x,
                         bool accumulate) const override {
    timed(kAttentionMean, (2 * d(q.rows()) + d(k.rows())) * q.cols(),
          [&] { inner_.attention_mean(q, k, head_dim, x, accumulate); });
  }
  bool do_all_finite(BackendMatrix<const float> a, BackendMatrix<const float> b) const override {
    return timed(kAllFinite, 0, [&] { return inner_.all_finite(a, b); });
  }
  afg::UpdateNorms do_gated_update(BackendMatrix<float> S, BackendMatrix<const float> S_hat,
                                   const float* G) const override {
    return timed(kGatedUpdate, 0, [&] { return inner_.gated_update(S, S_hat, G); });
  }

 private:
  const Backend& inner_;
  mutable OpProfile stats_[kOpCount];
};

}  // namespace

std::unique_ptr<ProfilingBackend> make_profiling_backend(const Backend& inner) {
  return std::make_unique<Profiler>(inner);
}

}  // namespace afg::ref

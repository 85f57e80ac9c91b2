#include "model/backend.hpp"

#include <cstring>

#include "model/cpu_bf16.hpp"
#include "model/error.hpp"
#include "model/op_hook.hpp"

#if AFG_REFERENCE_HAS_CUDA
#include "model/cuda_backend.hpp"
#endif

namespace afg::ref {

BackendBuffer& BackendBuffer::operator=(BackendBuffer&& o) noexcept {
  if (this != &o) {
    reset();
    be_ = o.be_, p_ = o.p_, n_ = o.n_;
    o.be_ = nullptr, o.p_ = nullptr, o.n_ = 0;
  }
  return *this;
}

void BackendBuffer::reset() noexcept {
  if (be_ != nullptr && p_) {
    try {
      be_->release(p_);
    } catch (...) {  // a destructor must not throw; the memory is the backend's to reclaim
    }
  }
  be_ = nullptr;
  p_ = nullptr;
  n_ = 0;
}

BackendPtr<float> BackendBuffer::ensure(const BackendMemory& be, std::size_t n) {
  if (be_ != &be) reset();
  if (p_ && n_ >= n) return p_;
  BackendPtr<float> q = be.allocate(n);
  if (p_ && n_ > 0) {
    try {
      be.copy(q, p_, n_);
    } catch (...) {
      be.release(q);
      throw;
    }
  }
  reset();
  be_ = &be;
  p_ = q;
  n_ = n;
  return p_;
}

// The extents are checked before anything is allocated (a negative one would wrap the count); the tensors'
// constructors check the rest.
BackendMatrix<float> BackendBuffer::matrix(const BackendMemory& be, int rows, int cols) {
  if (rows < 0 || cols < 0) detail::matrix_error(rows, cols, cols);
  return BackendMatrix<float>(ensure(be, static_cast<std::size_t>(rows) * static_cast<std::size_t>(cols)), rows, cols);
}

BackendMaps<float> BackendBuffer::maps(const BackendMemory& be, int channels, int height, int width) {
  if (channels < 0 || height < 0 || width < 0) detail::maps_error(channels, height, width);
  const std::size_t n = static_cast<std::size_t>(channels) * static_cast<std::size_t>(height) * static_cast<std::size_t>(width);
  return BackendMaps<float>(ensure(be, n), channels, height, width);
}

BackendPtr<float> MirroredTensor::on_backend() {
  if (shared()) return host_as_backend(*be_, host_.data());
  BackendPtr<float> d = device_.ensure(*be_, host_.size());
  if (!backend_current_) {
    be_->upload(d, host_.data(), host_.size());
    backend_current_ = true;
  }
  return d;
}

std::vector<float>& MirroredTensor::on_host() {
  if (!host_current_) {
    be_->download(host_.data(), device_.data(), host_.size());
    host_current_ = true;
  }
  return host_;
}

void MirroredTensor::copy_current(float* host) const {
  if (host_current_) std::memcpy(host, host_.data(), sizeof(float) * host_.size());
  else be_->download(host, device_.data(), host_.size());
}

void MirroredTensor::assign(const std::vector<float>& values) {
  host_ = values;
  host_current_ = true;
  backend_current_ = shared();
}

void MirroredTensor::wrote_backend() {
  backend_current_ = true;
  host_current_ = shared();
}

void MirroredTensor::wrote_host() {
  host_current_ = true;
  backend_current_ = shared();
}

BackendPtr<double> backend_doubles(BackendBuffer& b, const BackendMemory& be, std::size_t n) {
  static_assert(sizeof(double) == 2 * sizeof(float), "backend_doubles: a double is two floats");
  return BackendPtr<double>::adopt(reinterpret_cast<double*>(b.ensure(be, 2 * n).get()));
}

void download_doubles(const BackendMemory& be, double* host, BackendPtr<const double> src, std::size_t n) {
  be.download(reinterpret_cast<float*>(host), BackendPtr<const float>::adopt(reinterpret_cast<const float*>(src.get())),
              2 * n);
}

const float* host_view(const BackendMemory& be, BackendPtr<const float> p, std::size_t n, std::vector<float>& scratch) {
  if (be.host_memory()) return backend_as_host(be, p);
  if (scratch.size() < n) scratch.resize(n);
  be.download(scratch.data(), p, n);
  return scratch.data();
}

float* host_staging(const BackendMemory& be, BackendPtr<float> p, std::size_t n, std::vector<float>& scratch) {
  if (be.host_memory()) return backend_as_host(be, p);
  if (scratch.size() < n) scratch.resize(n);
  return scratch.data();
}

void commit_staging(const BackendMemory& be, BackendPtr<float> p, const float* staged, std::size_t n) {
  if (be.host_memory() && backend_as_host(be, p) == staged) return;
  be.upload(p, staged, n);
}

void require_host_memory(const BackendMemory& be) {
  if (!be.host_memory())
    throw ModelError(std::string("host memory passed as backend memory of the ") + be.name() +
                     " backend, whose memory is the device's (upload it instead)");
}

// ---- the ops' shape contracts (model/backend.hpp: each public op checks, then runs the backend's do_<op>) ----

namespace {

// Throws ModelError "<op>: expected <what>, got <got()>" unless ok. The message is formed only then, out of line, so
// that an op that fits pays a compare and a branch (these run a few hundred times a frame).
template <class Got>
[[noreturn, gnu::cold, gnu::noinline]] void misfit(const char* op, const char* what, const Got& got) {
  throw ModelError(std::string(op) + ": expected " + what + ", got " + got());
}
template <class Got>
inline void require(bool ok, const char* op, const char* what, const Got& got) {
  if (__builtin_expect(!ok, 0)) misfit(op, what, got);
}

std::string str(int v) { return std::to_string(v); }

template <class T>
inline void require_memory(const char* op, const char* name, BackendPtr<T> p, std::size_t n) {
  require(p || n == 0, op, "memory for every tensor", [&] { return std::string("a null ") + name; });
}

inline void require_host_array(const char* op, const char* what, const float* host, std::size_t n) {
  require(host != nullptr || n == 0, op, what, [] { return std::string("a null host array"); });
}

// A weight view carries its PreparedForms (model/weights.hpp), where a backend keeps what it makes of the weight.
template <class View>
inline void require_forms(const char* op, const View& w) {
  require(w.prepared != nullptr, op, "a weight view with its prepared forms (the view's PreparedForms)",
          [] { return std::string("a view whose prepared is null (moved from, or reset)"); });
}

}  // namespace

// ---- the memory ops: memory for what they move, then do_<op> ----

BackendPtr<float> BackendMemory::allocate(std::size_t count) const {
  return detail::observed_op("allocate", 0, [&] { return do_allocate(count); });
}

void BackendMemory::release(BackendPtr<float> p) const {
  detail::observed_op("release", 0, [&] { do_release(p); });
}

void BackendMemory::upload(BackendPtr<float> dst, const float* host, std::size_t n) const {
  require_memory("upload", "dst", dst, n);
  require_host_array("upload", "host memory to read", host, n);
  detail::observed_op("upload", 0, [&] { do_upload(dst, host, n); });
}

void BackendMemory::download(float* host, BackendPtr<const float> src, std::size_t n) const {
  require_memory("download", "src", src, n);
  require_host_array("download", "host memory to write", host, n);
  detail::observed_op("download", 0, [&] { do_download(host, src, n); });
}

void BackendMemory::copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const {
  require_memory("copy", "dst", dst, n);
  require_memory("copy", "src", src, n);
  detail::observed_op("copy", 0, [&] { do_copy(dst, src, n); });
}

void NetworkOps::linear(BackendMatrix<const float> x, const LinearW& w, BackendMatrix<float> y, bool accumulate) const {
  require(x.cols() == w.in && y.cols() == w.out && y.rows() == x.rows(), "linear", "x [n, in] and y [n, out]",
          [&] { return "x " + x.shape() + ", y " + y.shape() + " for a weight of in " + str(w.in) + ", out " + str(w.out); });
  require_forms("linear", w);
  detail::observed_op("linear", 2.0 * x.rows() * w.in * w.out, [&] { do_linear(x, w, y, accumulate); });
}

void NetworkOps::layernorm(BackendMatrix<const float> x, const NormW& w, float eps, BackendMatrix<float> y) const {
  require(x.cols() == w.dim && y.cols() == w.dim && y.rows() == x.rows(), "layernorm", "x and y [n, dim]",
          [&] { return "x " + x.shape() + ", y " + y.shape() + " for dim " + str(w.dim); });
  require_forms("layernorm", w);
  detail::observed_op("layernorm", 0, [&] { do_layernorm(x, w, eps, y); });
}

void NetworkOps::gelu(BackendPtr<float> x, std::size_t count) const {
  require_memory("gelu", "x", x, count);
  detail::observed_op("gelu", 0, [&] { do_gelu(x, count); });
}

void NetworkOps::rope2d(BackendMatrix<float> x, int heads, const std::int64_t* pos, float base, bool fp16) const {
  require(heads > 0 && x.cols() % heads == 0 && (x.cols() / heads) % 4 == 0, "rope2d",
          "x [n, heads·hd] with hd a multiple of 4", [&] { return "x " + x.shape() + " for " + str(heads) + " heads"; });
  require(pos != nullptr || x.rows() == 0, "rope2d", "positions [n, 2]", [] { return std::string("none"); });
  detail::observed_op("rope2d", 0, [&] { do_rope2d(x, heads, pos, base, fp16); });
}

void NetworkOps::attention(BackendMatrix<const float> q, BackendMatrix<const float> k, BackendMatrix<const float> v,
                           int heads, BackendMatrix<float> out) const {
  require(k.cols() == q.cols() && v.cols() == q.cols() && v.rows() == k.rows() && out.rows() == q.rows() &&
              out.cols() == q.cols() && heads > 0 && q.cols() % heads == 0,
          "attention", "q, out [nq, heads·hd] and k, v [nk, heads·hd]", [&] {
            return "q " + q.shape() + ", k " + k.shape() + ", v " + v.shape() + ", out " + out.shape() + " for " +
                   str(heads) + " heads";
          });
  detail::observed_op("attention", 4.0 * q.rows() * k.rows() * q.cols(), [&] { do_attention(q, k, v, heads, out); });
}

void NetworkOps::conv2d(BackendMaps<const float> x, const ConvW& c, int stride, int pad, BackendMaps<float> y) const {
  require(stride > 0 && pad >= 0 && c.kh == c.kw && x.height() + 2 * pad >= c.kh && x.width() + 2 * pad >= c.kw,
          "conv2d", "a square kernel inside the padded input, stride > 0",
          [&] { return "a " + str(c.kh) + "x" + str(c.kw) + " kernel, stride " + str(stride) + ", pad " + str(pad) +
                       " on " + x.shape(); });
  const int ho = (x.height() + 2 * pad - c.kh) / stride + 1, wo = (x.width() + 2 * pad - c.kw) / stride + 1;
  require(x.channels() == c.in && y.channels() == c.out && y.height() == ho && y.width() == wo, "conv2d",
          "x [in, h, w] and y [out, ho, wo]", [&] {
            return "x " + x.shape() + ", y " + y.shape() + " for in " + str(c.in) + ", out " + str(c.out) + " (ho " +
                   str(ho) + ", wo " + str(wo) + ")";
          });
  require_forms("conv2d", c);
  detail::observed_op("conv2d", 2.0 * c.out * c.in * c.kh * c.kw * ho * wo, [&] { do_conv2d(x, c, stride, pad, y); });
}

void NetworkOps::conv_transpose2d(BackendMaps<const float> x, const ConvW& c, BackendMaps<float> y) const {
  require(c.kh == c.kw && x.channels() == c.in && y.channels() == c.out && y.height() == x.height() * c.kh &&
              y.width() == x.width() * c.kw,
          "conv_transpose2d", "x [in, h, w] and y [out, h·k, w·k]", [&] {
            return "x " + x.shape() + ", y " + y.shape() + " for in " + str(c.in) + ", out " + str(c.out) + ", k " +
                   str(c.kh) + "x" + str(c.kw);
          });
  require_forms("conv_transpose2d", c);
  detail::observed_op("conv_transpose2d", 2.0 * c.in * c.out * c.kh * c.kw * x.height() * x.width(),
                      [&] { do_conv_transpose2d(x, c, y); });
}

void NetworkOps::upsample2x(BackendMaps<const float> x, BackendMaps<float> y) const {
  require(y.channels() == x.channels() && y.height() == 2 * x.height() && y.width() == 2 * x.width(), "upsample2x",
          "y [c, 2h, 2w] for x [c, h, w]", [&] { return "x " + x.shape() + ", y " + y.shape(); });
  detail::observed_op("upsample2x", 0, [&] { do_upsample2x(x, y); });
}

void NetworkOps::add(BackendPtr<float> x, BackendPtr<const float> y, std::size_t n) const {
  require_memory("add", "x", x, n);
  require_memory("add", "y", y, n);
  detail::observed_op("add", 0, [&] { do_add(x, y, n); });
}

void NetworkOps::add_row(BackendMatrix<float> x, BackendPtr<const float> v) const {
  require_memory("add_row", "v", v, static_cast<std::size_t>(x.cols()));
  detail::observed_op("add_row", 0, [&] { do_add_row(x, v); });
}

void NetworkOps::column_mean(BackendMatrix<const float> x, BackendPtr<float> mean) const {
  require(x.rows() > 0 || x.cols() == 0, "column_mean", "at least one row", [&] { return "x " + x.shape(); });
  require_memory("column_mean", "mean", mean, static_cast<std::size_t>(x.cols()));
  detail::observed_op("column_mean", 0, [&] { do_column_mean(x, mean); });
}

void NetworkOps::silu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const {
  require_memory("silu", "x", x, n);
  require_memory("silu", "y", y, n);
  detail::observed_op("silu", 0, [&] { do_silu(x, y, n); });
}

void NetworkOps::modulate(BackendMatrix<float> x, BackendPtr<const float> shift, BackendPtr<const float> scale) const {
  require_memory("modulate", "shift", shift, static_cast<std::size_t>(x.cols()));
  require_memory("modulate", "scale", scale, static_cast<std::size_t>(x.cols()));
  detail::observed_op("modulate", 0, [&] { do_modulate(x, shift, scale); });
}

void NetworkOps::relu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const {
  require_memory("relu", "x", x, n);
  require_memory("relu", "y", y, n);
  detail::observed_op("relu", 0, [&] { do_relu(x, y, n); });
}

void NetworkOps::transpose(BackendMatrix<const float> x, BackendMatrix<float> y) const {
  require(y.rows() == x.cols() && y.cols() == x.rows() && y.contiguous(), "transpose",
          "a contiguous y [cols, rows] for x [rows, cols]",
          [&] { return "x " + x.shape() + ", y " + y.shape(); });
  detail::observed_op("transpose", 0, [&] { do_transpose(x, y); });
}

void NetworkOps::crop(BackendMaps<const float> x, BackendMaps<float> y) const {
  require(y.channels() == x.channels() && y.height() <= x.height() && y.width() <= x.width(), "crop",
          "y [c, ho, wo] inside x [c, h, w]", [&] { return "x " + x.shape() + ", y " + y.shape(); });
  detail::observed_op("crop", 0, [&] { do_crop(x, y); });
}

void NetworkOps::unpatchify(BackendMatrix<const float> x, int patch, BackendMaps<float> y) const {
  require(patch > 0 && x.contiguous() && y.height() % patch == 0 && y.width() % patch == 0 &&
              x.rows() == (y.height() / patch) * (y.width() / patch) && x.cols() == y.channels() * patch * patch,
          "unpatchify", "a contiguous x [gh·gw, c·p²] for y [c, gh·p, gw·p]",
          [&] { return "x " + x.shape() + ", y " + y.shape() + " for patch " + str(patch); });
  detail::observed_op("unpatchify", 0, [&] { do_unpatchify(x, patch, y); });
}

void GateOps::attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int head_dim,
                             BackendPtr<double> x, bool accumulate) const {
  require(k.cols() == q.cols() && k.rows() > 0 && head_dim > 0 && q.cols() % head_dim == 0, "attention_mean",
          "q [n, C] and k [m >= 1, C], C a multiple of head_dim",
          [&] { return "q " + q.shape() + ", k " + k.shape() + " for head_dim " + str(head_dim); });
  require_memory("attention_mean", "x", x, static_cast<std::size_t>(q.rows()));
  detail::observed_op("attention_mean", (2.0 * q.rows() + k.rows()) * q.cols(),
                      [&] { do_attention_mean(q, k, head_dim, x, accumulate); });
}

bool GateOps::all_finite(BackendMatrix<const float> a, BackendMatrix<const float> b) const {
  require(a.rows() == b.rows() && a.cols() == b.cols(), "all_finite", "a and b of one shape",
          [&] { return "a " + a.shape() + ", b " + b.shape(); });
  return detail::observed_op("all_finite", 0, [&] { return do_all_finite(a, b); });
}

afg::UpdateNorms GateOps::gated_update(BackendMatrix<float> S, BackendMatrix<const float> S_hat, const float* G) const {
  require(S_hat.rows() == S.rows() && S_hat.cols() == S.cols(), "gated_update", "S and S_hat of one shape",
          [&] { return "S " + S.shape() + ", S_hat " + S_hat.shape(); });
  require(G != nullptr || S.rows() == 0, "gated_update", "the row factors G [rows]", [] { return std::string("none"); });
  return detail::observed_op("gated_update", 0, [&] { return do_gated_update(S, S_hat, G); });
}

// "cpu", "cpu-bf16", "cuda" (fp32) or "cuda-tf32" / "cuda-fp16" / "cuda-bf16": the GEMM precision of the CUDA backend
// (model/cuda_backend.hpp).
const Backend& backend_named(const std::string& name) {
  if (name == "cpu") return cpu_backend();
  if (name == "cpu-bf16") {
    const std::string missing = cpu_bf16_missing();
    if (!missing.empty()) throw ModelError("--device cpu-bf16: " + missing);
    return cpu_bf16_backend();
  }
  static const char* const kCuda[] = {"cuda", "cuda-tf32", "cuda-fp16", "cuda-bf16"};
  for (int p = 0; p < 4; ++p)
    if (name == kCuda[p]) {
#if AFG_REFERENCE_HAS_CUDA
      if (!cuda_device_available()) throw ModelError("--device " + name + ": no usable CUDA device on this machine");
      return cuda_backend(static_cast<CudaPrecision>(p));
#else
      throw ModelError("--device " + name +
                       ": this build has no CUDA backend (configure with -DAFG_ENABLE_CUDA=ON where nvcc is)");
#endif
    }
  throw ModelError("unknown device '" + name + "' (expected cpu, cpu-bf16, cuda, cuda-tf32, cuda-fp16 or cuda-bf16)");
}

}  // namespace afg::ref

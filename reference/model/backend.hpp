// The small set of operations the network is written against; the CPU backend (Eigen + OpenMP) and the CUDA backend
// (model/cuda_backend.hpp) implement it. All tensors are float32, row-major, with their shapes in their types
// (model/backend_tensor.hpp): token matrices [n, C] with a row stride ld (BackendMatrix), channel maps [c, h, w]
// (BackendMaps); every op checks that what it was given fits before the backend runs it (NetworkOps below).
//
// Memory: every tensor an op takes is BACKEND memory, typed BackendPtr (model/backend_ptr.hpp; from allocate /
// BackendBuffer): host memory on the CPU backend (host_memory() == true), device memory on the CUDA one. Host data
// enters only through upload and leaves only through download (or host_view); host_as_backend / backend_as_host name
// the places where the two are the same memory (a host-memory backend). Host arrays stay plain pointers: weights
// (LinearW / NormW / ConvW; what a backend makes of one, e.g. a device copy, it keeps in the view's PreparedForms,
// model/backend_forms.hpp), positions (int64 pos arrays; copied per call) and the gate's row factors G of gated_update.
//   allocate    count floats of backend memory, zero-filled;  release frees them (null: nothing)
//   upload      dst[0, n) = host[0, n)  (backend <- host);  download: host[0, n) = src[0, n)  (host <- backend)
//   copy        dst[0, n) = src[0, n)   (both backend memory, not overlapping)
//
//   linear      Y = X Wᵀ + b                       (accumulate: Y += X Wᵀ + b)
//   layernorm   Y = (X − mean) / sqrt(var + eps) · w + b per row (biased variance)
//   gelu        x · ½ (1 + erf(x / √2)) in place (exact GELU)
//   rope2d      per head of width hd, Q = hd/4, inv_freq_i = 1 / base^(i/Q): dims [0, hd/2) rotate by pos_y·inv_freq,
//               [hd/2, hd) by pos_x·inv_freq, pairs (j, j+Q): u' = u cos − v sin, v' = v cos + u sin; any integer pos.
//               fp16: the input is rounded to binary16 first and the result rounded to binary16 (CUT3R's encoder cast).
//   attention   O_h = softmax(Q_h K_hᵀ · hd^-½) V_h per head h (columns h·hd .. h·hd+hd), memory bounded by query blocks
//   conv2d      NCHW cross-correlation, square kernel, stride, zero padding; optional bias
//   conv_transpose2d with stride == kernel (non-overlapping), w [in, out, k, k]
//   upsample2x  bilinear ×2, align_corners = True
// Element ops (in the order of the network's former host loops; the CPU backend keeps their exact arithmetic):
//   add          x[i] += y[i], i < n
//   add_row      x[r·ld + j] += v[j], r < rows, j < n              (one vector added to every row)
//   column_mean  m[j] = float((Σ_r x[r·ld + j], in double, r = 0..rows−1) / rows), j < cols
//   silu         y[i] = x[i] · 1 / (1 + exp(−x[i]))
//   modulate     x[r·ld + j] = x[r·ld + j] · (1 + scale[j]) + shift[j], r < rows, j < cols   (adaLN modulation)
//   relu         y[i] = x[i] > 0 ? x[i] : 0 (y == x allowed)
//   transpose    y[c·rows + r] = x[r·ld + c], r < rows, c < cols  (tokens [rows, cols] -> channel maps [cols, rows])
//   crop         y[ch, i, j] = x[ch, i, j] for i < ho, j < wo;  x [c, h, w], y [c, ho, wo], ho <= h, wo <= w
//   unpatchify   y[ch, gy·p + dy, gx·p + dx] = x[gy·gw + gx, ch·p² + dy·p + dx]; x [gh·gw, c·p²], y [c, gh·p, gw·p]
// The gate's device side (so that a device backend keeps q, k and S where they are):
//   attention_mean  x[j] (+)= Σ_c q[j·ldq + c] · k̄[c] / sqrt(hd),  k̄[c] = (1/m) Σ_r k[r·ldk + c],  j < n, c < cols:
//                   one layer's β contribution, all heads fused (afg/gate/attention_mean.hpp); x is n doubles of
//                   backend memory (backend_doubles); accumulate = false writes x. CPU: the library's layer form
//                   (layer_contribution_nothrow, bitwise the host rule's); CUDA: afg::attention_mean_layer (double).
//   all_finite      no NaN/Inf in a and b, both [rows, cols] (the answer reaches the host: a device synchronises)
//   gated_update    S ← S + G ⊙ (Ŝ − S), S, Ŝ [rows, cols] backend memory, G [rows] HOST memory (what the
//                   rule formed: update_elsewhere's apply); returns the applied update's norms (afg::UpdateNorms, S
//                   before the update). The library's executors, one call shape: CPU afg::CpuExecutor (bitwise the host
//                   rule's), CUDA afg::CudaExecutor.
// synchronize waits for the queued ops (a no-op on the CPU).
// Every public op, the memory ops included, checks its arguments and then runs the backend's do_<op> (NVI), reported to
// the calling thread's OpHook when one is installed (model/op_hook.hpp; the profiler, model/op_profiler.hpp, is one).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "afg/update/element.hpp"
#include "model/backend_ptr.hpp"
#include "model/backend_tensor.hpp"
#include "model/weights.hpp"

namespace afg::ref {

// The interface in three parts, each what one kind of caller needs: BackendMemory (buffers, mirrored tensors, host
// views: model/backend.hpp below), NetworkOps (the network and the DPT head) and GateOps (the session's gate and its
// attention observer). A backend implements all three: Backend.

// Memory of a backend and its queue. Each public op checks that it has memory for n floats and runs do_<op>.
class BackendMemory {
 public:
  virtual ~BackendMemory() = default;
  virtual const char* name() const = 0;  // the backend's name, for messages
  virtual bool host_memory() const = 0;
  BackendPtr<float> allocate(std::size_t count) const;
  void release(BackendPtr<float> p) const;
  void upload(BackendPtr<float> dst, const float* host, std::size_t n) const;
  void download(float* host, BackendPtr<const float> src, std::size_t n) const;
  void copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const;
  /// Waits until every op queued so far has finished (a device backend queues them; the CPU's ops return done).
  virtual void synchronize() const {}

 protected:
  virtual BackendPtr<float> do_allocate(std::size_t count) const = 0;
  virtual void do_release(BackendPtr<float> p) const = 0;
  virtual void do_upload(BackendPtr<float> dst, const float* host, std::size_t n) const = 0;
  virtual void do_download(float* host, BackendPtr<const float> src, std::size_t n) const = 0;
  virtual void do_copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const = 0;
};

// The network's ops: tensor ops, then the element ops. Each public op checks that its tensors fit one another (ModelError
// naming the op, what it expected and what came) and then runs the backend's do_<op> on them, so the shapes are
// checked once for every backend and a backend implements the arithmetic only (NVI). Token matrices [n, C] are
// BackendMatrix, channel maps [c, h, w] BackendMaps (model/backend_tensor.hpp); n floats are a BackendPtr and n.
class NetworkOps {
 public:
  virtual ~NetworkOps() = default;
  /// The weights this backend computes with: a Model binds its weights in this format (model/weights.hpp).
  virtual WeightFormat weight_format() const { return WeightFormat::fp32; }
  /// x [n, w.in] -> y [n, w.out]
  void linear(BackendMatrix<const float> x, const LinearW& w, BackendMatrix<float> y, bool accumulate = false) const;
  /// x, y [n, w.dim]
  void layernorm(BackendMatrix<const float> x, const NormW& w, float eps, BackendMatrix<float> y) const;
  void gelu(BackendPtr<float> x, std::size_t count) const;
  /// x [n, heads·hd] in place, hd a multiple of 4; pos [n, 2] host (y, x)
  void rope2d(BackendMatrix<float> x, int heads, const std::int64_t* pos, float base, bool fp16) const;
  /// q [nq, C], k, v [nk, C] -> out [nq, C], C = heads·hd
  void attention(BackendMatrix<const float> q, BackendMatrix<const float> k, BackendMatrix<const float> v, int heads,
                 BackendMatrix<float> out) const;
  /// x [c.in, h, w] -> y [c.out, ho, wo], ho = (h + 2 pad − k) / stride + 1
  void conv2d(BackendMaps<const float> x, const ConvW& c, int stride, int pad, BackendMaps<float> y) const;
  /// x [c.in, h, w] -> y [c.out, h·k, w·k]
  void conv_transpose2d(BackendMaps<const float> x, const ConvW& c, BackendMaps<float> y) const;
  /// x [c, h, w] -> y [c, 2h, 2w]
  void upsample2x(BackendMaps<const float> x, BackendMaps<float> y) const;

  void add(BackendPtr<float> x, BackendPtr<const float> y, std::size_t n) const;
  /// x [rows, n] += v [n] on every row
  void add_row(BackendMatrix<float> x, BackendPtr<const float> v) const;
  /// x [rows, cols] -> mean [cols]
  void column_mean(BackendMatrix<const float> x, BackendPtr<float> mean) const;
  void silu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const;
  /// x [rows, cols] in place; shift, scale [cols]
  void modulate(BackendMatrix<float> x, BackendPtr<const float> shift, BackendPtr<const float> scale) const;
  void relu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const;
  /// x [rows, cols] -> y [cols, rows]
  void transpose(BackendMatrix<const float> x, BackendMatrix<float> y) const;
  /// x [c, h, w] -> y [c, ho, wo], its top-left ho <= h, wo <= w
  void crop(BackendMaps<const float> x, BackendMaps<float> y) const;
  /// x [gh·gw, c·p²] -> y [c, gh·p, gw·p]
  void unpatchify(BackendMatrix<const float> x, int patch, BackendMaps<float> y) const;

 protected:
  virtual void do_linear(BackendMatrix<const float> x, const LinearW& w, BackendMatrix<float> y,
                         bool accumulate) const = 0;
  virtual void do_layernorm(BackendMatrix<const float> x, const NormW& w, float eps, BackendMatrix<float> y) const = 0;
  virtual void do_gelu(BackendPtr<float> x, std::size_t count) const = 0;
  virtual void do_rope2d(BackendMatrix<float> x, int heads, const std::int64_t* pos, float base, bool fp16) const = 0;
  virtual void do_attention(BackendMatrix<const float> q, BackendMatrix<const float> k, BackendMatrix<const float> v,
                            int heads, BackendMatrix<float> out) const = 0;
  virtual void do_conv2d(BackendMaps<const float> x, const ConvW& c, int stride, int pad,
                         BackendMaps<float> y) const = 0;
  virtual void do_conv_transpose2d(BackendMaps<const float> x, const ConvW& c, BackendMaps<float> y) const = 0;
  virtual void do_upsample2x(BackendMaps<const float> x, BackendMaps<float> y) const = 0;
  virtual void do_add(BackendPtr<float> x, BackendPtr<const float> y, std::size_t n) const = 0;
  virtual void do_add_row(BackendMatrix<float> x, BackendPtr<const float> v) const = 0;
  virtual void do_column_mean(BackendMatrix<const float> x, BackendPtr<float> mean) const = 0;
  virtual void do_silu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const = 0;
  virtual void do_modulate(BackendMatrix<float> x, BackendPtr<const float> shift,
                           BackendPtr<const float> scale) const = 0;
  virtual void do_relu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const = 0;
  virtual void do_transpose(BackendMatrix<const float> x, BackendMatrix<float> y) const = 0;
  virtual void do_crop(BackendMaps<const float> x, BackendMaps<float> y) const = 0;
  virtual void do_unpatchify(BackendMatrix<const float> x, int patch, BackendMaps<float> y) const = 0;
};

// The gate's device side: its reduction, the finite check and the update, through the library's public API (checked
// as NetworkOps' ops are).
class GateOps {
 public:
  virtual ~GateOps() = default;
  /// q [n, C], k [m, C], C a multiple of head_dim -> x [n] doubles (= or +=)
  void attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int head_dim, BackendPtr<double> x,
                      bool accumulate) const;
  /// a, b of one shape
  bool all_finite(BackendMatrix<const float> a, BackendMatrix<const float> b) const;
  /// S, S_hat [rows, cols]; G [rows] host
  afg::UpdateNorms gated_update(BackendMatrix<float> S, BackendMatrix<const float> S_hat, const float* G) const;

 protected:
  virtual void do_attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int head_dim,
                                 BackendPtr<double> x, bool accumulate) const = 0;
  virtual bool do_all_finite(BackendMatrix<const float> a, BackendMatrix<const float> b) const = 0;
  virtual afg::UpdateNorms do_gated_update(BackendMatrix<float> S, BackendMatrix<const float> S_hat,
                                           const float* G) const = 0;
};

class Backend : public BackendMemory, public NetworkOps, public GateOps {};

// Grow-only backend memory (RunBuffers, sessions): ensure(be, n) returns at least n floats of be's memory, keeping the
// contents and zero-filling the rest when it grows (std::vector::resize semantics), so a buffer sized by the first frame
// never allocates again. Bound to the backend of its first allocation; a different backend starts a new buffer.
class BackendBuffer {
 public:
  BackendBuffer() = default;
  ~BackendBuffer() { reset(); }
  BackendBuffer(const BackendBuffer&) = delete;
  BackendBuffer& operator=(const BackendBuffer&) = delete;
  BackendBuffer(BackendBuffer&& o) noexcept : be_(o.be_), p_(o.p_), n_(o.n_) { o.be_ = nullptr, o.p_ = nullptr, o.n_ = 0; }
  BackendBuffer& operator=(BackendBuffer&& o) noexcept;

  BackendPtr<float> ensure(const BackendMemory& be, std::size_t n);
  /// ensure()d as a contiguous [rows, cols] matrix, or as [c, h, w] maps.
  BackendMatrix<float> matrix(const BackendMemory& be, int rows, int cols);
  BackendMaps<float> maps(const BackendMemory& be, int channels, int height, int width);
  BackendPtr<float> data() const { return p_; }
  std::size_t size() const { return n_; }
  void reset() noexcept;

 private:
  const BackendMemory* be_ = nullptr;
  BackendPtr<float> p_;
  std::size_t n_ = 0;
};

// A tensor kept on both sides of a backend (the session's S and pose memory): a host vector and, on a backend whose
// memory is not the host's, a BackendBuffer of the same size; it knows which side holds the current values and
// moves them only when the other side is asked for. On a host-memory backend the vector is the backend memory, both
// sides always current, nothing ever copied.
//   on_backend()  backend memory holding the current values (uploaded first when only the host's are current)
//   on_host()     the host vector holding the current values (downloaded first when only the backend's are)
//   copy_current(p)  the current values into other host memory, nothing marked
//   assign(v)     host values (e.g. the initial state): the host's are current
//   wrote_backend() / wrote_host() / wrote_both()   after writing that side (wrote_host: through on_host())
class MirroredTensor {
 public:
  MirroredTensor(const BackendMemory& be, std::vector<float> values) : be_(&be), host_(std::move(values)) {
    backend_current_ = shared();
  }
  std::size_t size() const { return host_.size(); }
  BackendPtr<float> on_backend();
  std::vector<float>& on_host();
  void copy_current(float* host) const;  // host[0, size) = the current values, from whichever side holds them
  void assign(const std::vector<float>& values);
  void wrote_backend();
  void wrote_host();
  void wrote_both() { host_current_ = backend_current_ = true; }

 private:
  bool shared() const { return be_->host_memory(); }
  const BackendMemory* be_;
  std::vector<float> host_;
  BackendBuffer device_;  // unused on a host-memory backend
  bool host_current_ = true, backend_current_ = false;
};

// n doubles in a BackendBuffer (2n floats; allocate()d memory is aligned for double on every backend).
BackendPtr<double> backend_doubles(BackendBuffer& b, const BackendMemory& be, std::size_t n);
// host[0, n) = src[0, n), n doubles of backend memory (downloaded as 2n floats).
void download_doubles(const BackendMemory& be, double* host, BackendPtr<const double> src, std::size_t n);

// Host access to n floats of backend memory: `p` itself on a host-memory backend, else a download into `scratch`.
const float* host_view(const BackendMemory& be, BackendPtr<const float> p, std::size_t n, std::vector<float>& scratch);
// Its writing counterpart, for n floats the host fills: host_staging gives the host memory to write (`p` itself on a
// host-memory backend, else `scratch`, grown to n), commit_staging moves what was written into p (an upload; nothing to
// move when the staging memory is p itself).
float* host_staging(const BackendMemory& be, BackendPtr<float> p, std::size_t n, std::vector<float>& scratch);
void commit_staging(const BackendMemory& be, BackendPtr<float> p, const float* staged, std::size_t n);

// The two doors between host and backend memory on a host-memory backend, where they are the same memory
// (ModelError on a device backend: upload / download instead): host memory used as be's, and be's memory written
// or read in place on the host.
void require_host_memory(const BackendMemory& be);
template <class T>
BackendPtr<T> host_as_backend(const BackendMemory& be, T* host) {
  require_host_memory(be);
  return BackendPtr<T>::adopt(host);
}
template <class T>
T* backend_as_host(const BackendMemory& be, BackendPtr<T> p) {
  require_host_memory(be);
  return p.get();
}

// The process-wide CPU backend (stateless apart from per-thread scratch; safe to share between threads), its
// convolutions by the default method (oneDNN's primitive where the build has it). The CPU backend with a chosen
// convolution method or precision: model/cpu_backend.hpp.
const Backend& cpu_backend();
// --device cpu-bf16: the CPU backend in bf16 (model/cpu_backend.hpp), ModelError where it cannot run here.
const Backend& cpu_bf16_backend();

// The backend a user names: "cpu", "cpu-bf16" (cpu_bf16_backend), or "cuda" / "cuda-tf32" / "cuda-fp16" / "cuda-bf16"
// (model/cuda_backend.hpp, builds with AFG_ENABLE_CUDA only). Throws ModelError for an unknown name, a CPU without
// bf16 arithmetic, a build without CUDA, or a machine without a usable CUDA device.
const Backend& backend_named(const std::string& name);

}  // namespace afg::ref

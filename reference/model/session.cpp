#include "model/session.hpp"

#include <chrono>
#include <cmath>
#include <cstring>

#include "model/error.hpp"

namespace afg::ref {

namespace {

std::array<float, 16> identity4() {
  std::array<float, 16> m{};
  m[0] = m[5] = m[10] = m[15] = 1.0f;
  return m;
}

std::array<float, 16> matmul4(const std::array<float, 16>& a, const std::array<float, 16>& b) {
  std::array<float, 16> c{};
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      float s = 0.0f;
      for (int k = 0; k < 4; ++k) s += a[i * 4 + k] * b[k * 4 + j];
      c[i * 4 + j] = s;
    }
  return c;
}

// Throws unless the frame is one the network takes: an image, H and W positive multiples of the patch size (ConfigError
// from the network), every value finite (afg::NumericError naming the first bad one). Nothing has changed yet then.
void check_frame(const Network& net, const FrameInput& frame) {
  if (frame.image == nullptr) throw ModelError("Session::step: expected an image, got null");
  int gh, gw;
  net.grid(frame.height, frame.width, gh, gw);
  const auto image = afg::host_matrix<const float>(frame.image, 3 * Index(frame.height), frame.width);
  const Index at = afg::detail::first_non_finite(image);
  if (at >= 0) {
    const Index c = at / (Index(frame.height) * frame.width), y = at / frame.width % frame.height, x = at % frame.width;
    throw afg::NumericError("Session::step: image [3, H, W]", "finite values",
                            afg::detail::cat(frame.image[at], " at channel ", c, ", row ", y, ", column ", x));
  }
}

}  // namespace

std::array<float, 16> pose_to_matrix(const float* p) {
  // quaternion (w, x, y, z) -> rotation, as pytorch3d quaternion_to_matrix (two_s = 2 / |q|^2)
  const float w = p[3], x = p[4], y = p[5], z = p[6];
  const float s = 2.0f / (w * w + x * x + y * y + z * z);
  std::array<float, 16> m{};
  m[0] = 1 - s * (y * y + z * z);
  m[1] = s * (x * y - z * w);
  m[2] = s * (x * z + y * w);
  m[4] = s * (x * y + z * w);
  m[5] = 1 - s * (x * x + z * z);
  m[6] = s * (y * z - x * w);
  m[8] = s * (x * z - y * w);
  m[9] = s * (y * z + x * w);
  m[10] = 1 - s * (x * x + y * y);
  m[3] = p[0];
  m[7] = p[1];
  m[11] = p[2];
  m[15] = 1.0f;
  return m;
}

Model::Model(Weights weights, const Backend& backend) : weights_(std::move(weights)), network_(weights_, backend) {
  if (weights_.format != backend.weight_format())
    throw ModelError(std::string("Model: the ") + backend.name() + " backend computes with " +
                     to_string(backend.weight_format()) + " weights, got " + to_string(weights_.format) + " weights");
  const ModelConfig& c = weights_.config;
  init_state_.resize(static_cast<std::size_t>(c.state_size) * c.dec_embed_dim);
  state_pos_.resize(2 * static_cast<std::size_t>(c.state_size));
  init_mem_.resize(static_cast<std::size_t>(c.local_mem_size) * c.pose_retriever.dim);
  network_.initial_state(init_state_.data(), state_pos_.data(), init_mem_.data());
}

std::shared_ptr<const Model> Model::load(const std::string& dir, const Backend& backend) {
  const ModelConfig cfg = ModelConfig::from_json_file(dir + "/config.json");
  return std::make_shared<const Model>(Weights::load(cfg, dir + "/weights.safetensors", backend.weight_format()), backend);
}

std::shared_ptr<const Model> Model::random(const std::string& preset, std::uint64_t seed, const Backend& backend) {
  return std::make_shared<const Model>(Weights::random(ModelConfig::preset(preset), seed, backend.weight_format()),
                                       backend);
}

// Forwards the state stream's cross-attention to the rule (afg computes β from the mean key; no N x K logits here).
// On a host-memory backend, or for a rule that reads q and k itself (TTSA3R), the rule observes each layer's q and k
// on the host (downloaded first on a device backend). Otherwise q and k stay in the backend's memory: the backend adds
// each layer's mean-key contribution to x [N] (doubles in backend memory), and finish() hands the rule the sums of
// all observed layers, one download of N doubles per frame instead of (N + K)·C floats per layer.
class Session::Observer : public AttentionObserver {
 public:
  Observer(const Backend& be, const afg::AnyRule<float>& rule, afg::GateState<float>& st)
      : be_(be), rule_(rule), st_(st), on_backend_(!be.host_memory() && !rule.needs().attention_logits) {}
  void begin_frame() { layers_ = 0; }
  void observe_layer(int layer, BackendMatrix<const float> q, BackendMatrix<const float> k, int heads) override {
    if (!on_backend_) {
      const float* hq = host_view(be_, q.data(), q.span(), host_q_);
      const float* hk = host_view(be_, k.data(), k.span(), host_k_);
      rule_.observe_attention_layer(st_, layer, afg::MatrixView<const float>(hq, q.rows(), q.cols(), q.ld()),
                                    afg::MatrixView<const float>(hk, k.rows(), k.cols(), k.ld()));
      return;
    }
    if (layer != layers_)
      throw ModelError("Session: expected decoder layer " + std::to_string(layers_) + " next, got layer " +
                       std::to_string(layer));
    be_.attention_mean(q, k, q.cols() / heads, backend_doubles(x_, be_, static_cast<std::size_t>(q.rows())), layers_ > 0);
    tokens_ = q.rows();
    keys_ = k.rows();
    ++layers_;
  }
  /// After the decoder: the backend's sums to the rule (nothing to do on the host path).
  void finish() {
    if (!on_backend_ || layers_ == 0) return;
    host_x_.resize(static_cast<std::size_t>(tokens_));
    download_doubles(be_, host_x_.data(), backend_doubles(x_, be_, host_x_.size()), host_x_.size());
    rule_.observe_attention_sums(st_, 0, layers_, afg::VectorView<const double>(host_x_.data(), tokens_), keys_);
  }

 private:
  const Backend& be_;
  const afg::AnyRule<float>& rule_;
  afg::GateState<float>& st_;
  const bool on_backend_;
  BackendBuffer x_;                    // x [N] doubles, backend memory
  std::vector<double> host_x_;
  std::vector<float> host_q_, host_k_;  // host copies of q, k (host path on a device backend)
  int layers_ = 0, tokens_ = 0, keys_ = 0;
};

Session::Session(std::shared_ptr<const Model> model, const std::string& rule_spec, SessionOptions options)
    : Session(std::move(model), afg::make_rule<float>(rule_spec), options) {}

namespace {
const Model& checked(const std::shared_ptr<const Model>& model) {
  if (!model) throw ModelError("Session: expected a model, got null");
  return *model;
}
}  // namespace

Session::Session(std::shared_ptr<const Model> model, afg::AnyRule<float> rule, SessionOptions options)
    : model_(std::move(model)),
      rule_(std::move(rule)),
      needs_(rule_.needs()),
      options_(options),
      state_(checked(model_).network().backend(), model_->initial_state()),
      mem_(model_->network().backend(), model_->initial_memory()) {
  if (options_.reset_interval < 0)
    throw ModelError("Session: reset_interval must be >= 0, got " + std::to_string(options_.reset_interval));
  base_ = identity4();
  update_on_backend_ = !model_->network().backend().host_memory() && !needs_.candidate;
}

Session::~Session() = default;

void Session::restart_chunk() {
  state_.assign(model_->initial_state());
  mem_.assign(model_->initial_memory());
  if (gate_tokens_ >= 0) rule_.reset(gate_);
  first_of_chunk_ = true;
  chunk_frames_ = 0;
  ++chunk_;
}

void Session::reset() {
  // poses of the next chunk chain onto the last frame's pose
  if (frames_ > 0) base_ = result_.camera_to_world;
  pending_overlap_ = false;
  restart_chunk();
}

const FrameResult& Session::step(const FrameInput& frame) {
  check_frame(model_->network(), frame);
  if (pending_overlap_) {
    pending_overlap_ = false;
    FrameInput ov{overlap_image_.data(), overlap_h_, overlap_w_, true};
    run(ov, true);
  }
  run(frame, false);
  ++frames_;
  ++chunk_frames_;
  if (options_.reset_interval > 0 && chunk_frames_ % options_.reset_interval == 0) {
    base_ = result_.camera_to_world;
    restart_chunk();
    if (options_.reset_overlap) {
      const std::size_t n = static_cast<std::size_t>(3) * frame.height * frame.width;
      if (overlap_image_.size() < n) overlap_image_.resize(n);
      std::memcpy(overlap_image_.data(), frame.image, sizeof(float) * n);
      overlap_h_ = frame.height;
      overlap_w_ = frame.width;
      pending_overlap_ = true;
    }
  }
  return result_;
}

// Backend memory of n floats for one of FrameResult's vectors: the vector itself (resized to n) on a host-memory
// backend, else `b` (grown to n; the vector is sized when something is downloaded into it).
BackendPtr<float> Session::output(BackendBuffer& b, std::vector<float>& host, std::size_t n) {
  const Backend& be = model_->network().backend();
  if (be.host_memory()) {
    host.resize(n);
    return host_as_backend(be, host.data());
  }
  return b.ensure(be, n);
}

// host = d[0, n) (nothing to copy when d is the host vector itself).
void Session::to_host(std::vector<float>& host, BackendPtr<const float> d, std::size_t n) {
  const Backend& be = model_->network().backend();
  if (be.host_memory() && backend_as_host(be, d) == host.data()) return;
  host.resize(n);
  be.download(host.data(), d, n);
}

void Session::run(const FrameInput& frame, bool overlap) {
  const Network& net = model_->network();
  const Backend& be = net.backend();
  const ModelConfig& c = model_->config();
  int gh, gw;
  net.grid(frame.height, frame.width, gh, gw);
  const int K = gh * gw, E = c.enc_embed_dim, D = c.dec_embed_dim, N = c.state_size;
  FrameResult& r = result_;
  r.height = frame.height;
  r.width = frame.width;
  r.tokens = K;
  r.pos.resize(2 * static_cast<std::size_t>(K));
  r.pose_out.resize(D);
  r.beta.resize(N);
  r.gate.resize(N);
  if (gate_tokens_ != K) {  // (re)size the gate state for this patch count
    afg::GateShape shape;
    shape.tokens = N;
    shape.channels = D;
    shape.image_feature_dim = E;
    shape.pose_feature_dim = D;
    shape.patches = K;
    shape.layers = c.dec_depth;
    shape.heads = c.state_dec_num_heads;
    shape.head_dim = c.state_head_dim();
    gate_ = rule_.make_state(shape);
    observer_ = std::make_unique<Observer>(model_->network().backend(), rule_, gate_);
    gate_tokens_ = K;  // a new image size mid-chunk: the rule's history does not carry over (its next frame bypasses)
  }
  Probe* probe = overlap ? nullptr : probe_;
  using Clock = std::chrono::steady_clock;
  auto seconds = [](Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); };
  StepTimings& tm = r.timings;
  const auto t0 = Clock::now();
  // Activations in the backend's memory (on the CPU backend the host vectors themselves); host copies of FrameResult's
  // tensors downloaded at the edges (on a device backend with full_result = false only those the rule reads). S: the
  // host rule updates the host S (uploaded before the next decode), or update_elsewhere has the backend update it in
  // place (device backends, rules that do not read Ŝ on the host: S then stays on the device).
  const bool device = !be.host_memory(), lean = device && !options_.full_result;
  const std::size_t KE = static_cast<std::size_t>(K) * E, ND = static_cast<std::size_t>(N) * D;
  const std::size_t MD = mem_.size();
  BackendPtr<float> feat = output(dev_.feat, r.feat, KE);
  BackendPtr<float> g = output(dev_.g, r.g, E);
  BackendPtr<float> pose_in = output(dev_.pose_in, r.pose_in, D);
  BackendPtr<float> state_new = output(dev_.state_new, r.state_new, ND);
  BackendPtr<float> mem_after = output(dev_.mem_after, r.mem_after, MD);
  BackendPtr<float> mem = mem_.on_backend();
  // encoder and global feature
  net.encode(frame.image, frame.height, frame.width, rb_, feat, r.pos.data(), probe);
  be.column_mean(BackendMatrix<const float>(feat, K, E), g);
  if (!lean || needs_.patch_features) to_host(r.feat, feat, KE);
  to_host(r.g, g, E);
  const auto t1 = Clock::now();
  // pose token
  r.bypass = first_of_chunk_;
  if (first_of_chunk_) be.upload(pose_in, model_->weights().pose_token, D);
  else net.inquire(g, mem, rb_, pose_in, probe);
  to_host(r.pose_in, pose_in, D);
  const auto t2 = Clock::now();
  // decoder (the rule observes the state stream's cross-attention)
  rule_.begin_frame(gate_);
  observer_->begin_frame();
  BackendPtr<float> state = state_.on_backend();
  const Decoded dec =
      net.decode(state, model_->state_pos().data(), feat, r.pos.data(), K, pose_in, rb_, state_new, observer_.get(), probe);
  observer_->finish();
  if (!lean || !update_on_backend_) to_host(r.state_new, state_new, ND);
  be.download(r.pose_out.data(), dec.pose_out.data(), D);
  const auto t3 = Clock::now();
  // heads (before the state update)
  net.heads(feat, r.pos.data(), frame.height, frame.width, dec, rb_, r.out, probe);
  const auto t4 = Clock::now();
  // memory; the backend's copy is the current one
  net.update_memory(mem, g, dec.pose_out.data(), rb_, mem_after, probe);
  if (!lean) to_host(r.mem_after, mem_after, MD);
  const auto t5 = Clock::now();
  if (frame.update) {  // mem ← mem_after on the backend, and on the host where FrameResult has it
    if (device) be.copy(mem, mem_after, MD);
    if (!lean) {
      std::memcpy(mem_.on_host().data(), r.mem_after.data(), sizeof(float) * MD);
      mem_.wrote_both();
    } else {
      mem_.wrote_backend();
    }
  } else if (!lean) {
    std::memcpy(r.mem_after.data(), mem_.on_host().data(), sizeof(float) * MD);
  }
  // state update through the rule
  const float* routing =
      device && !needs_.routing_query ? nullptr : host_view(be, dec.routing.data(), dec.routing.size(), routing_);
  afg::FrameSignals<float> sig;
  sig.image_feature = afg::VectorView<const float>(r.g.data(), E);
  sig.pose_feature = afg::VectorView<const float>(r.pose_out.data(), D);
  if (!r.feat.empty()) sig.patch_features = afg::MatrixView<const float>(r.feat.data(), K, E);
  if (routing != nullptr) sig.routing_query = afg::VectorView<const float>(routing, D);
  sig.update = frame.update;
  if (update_on_backend_) {
    const BackendMatrix<float> S(state, N, D), S_hat(state_new, N, D);
    if (!be.all_finite(S, S_hat))
      throw afg::NumericError(std::string("afg: state S or candidate state Ŝ (") + be.name() +
                              " memory): expected finite values, got NaN or Inf");
    r.report = rule_.update_elsewhere(gate_, sig, [&](const float* G) { return be.gated_update(S, S_hat, G); });
    state_.wrote_backend();
  } else {
    r.report = rule_.update(gate_, afg::MatrixView<float>(state_.on_host().data(), N, D),
                            afg::MatrixView<const float>(r.state_new.data(), N, D), sig);
    state_.wrote_host();
  }
  const auto t6 = Clock::now();
  tm.encoder = seconds(t0, t1);
  tm.pose_retriever = seconds(t1, t2) + seconds(t4, t5);
  tm.decoder = seconds(t2, t3);
  tm.heads = seconds(t3, t4);
  tm.gate = seconds(t5, t6);
  tm.total = seconds(t0, t6);
  if (!lean) {
    r.state_after.resize(ND);
    state_.copy_current(r.state_after.data());
  }
  if (lean) {  // left empty rather than stale
    if (!needs_.patch_features) r.feat.clear();
    if (update_on_backend_) r.state_new.clear();
    r.state_after.clear();
    r.mem_after.clear();
  }
  const auto beta = gate_.beta();
  for (int j = 0; j < N; ++j) r.beta[j] = beta.size() == N ? beta[j] : 1.0f;
  const auto gate = gate_.gate();
  for (int j = 0; j < N; ++j) r.gate[j] = gate.size() == N ? gate[j] : 1.0f;
  r.alpha = gate_.alpha();
  first_of_chunk_ = false;
  // poses chained over chunks
  r.camera_to_world = matmul4(base_, pose_to_matrix(r.out.camera_pose.data()));
  r.frame = frames_;
  r.chunk = chunk_;
}

QueryResult Session::query(const QueryCamera& camera) {
  check_camera(camera);
  int gh, gw;
  model_->network().grid(camera.height, camera.width, gh, gw);
  // the camera in the current chunk's coordinates: inv(B) · camera_to_world, B = [R | t] rigid
  QueryCamera local = camera;
  for (int r = 0; r < 3; ++r)
    for (int col = 0; col < 4; ++col) {
      float v = 0.0f;
      for (int k = 0; k < 3; ++k)  // (Rᵀ)[r][k] = R[k][r]
        v += base_[k * 4 + r] * (camera.camera_to_world[k * 4 + col] - (col == 3 ? base_[k * 4 + 3] : 0.0f));
      local.camera_to_world[r * 4 + col] = v;
    }
  query_rays_.resize(static_cast<std::size_t>(6) * camera.height * camera.width);
  ray_map(local, query_rays_.data());
  return query_ray_map(query_rays_.data(), camera.height, camera.width);
}

QueryResult Session::query_ray_map(const float* rays, int height, int width) {
  const Network& net = model_->network();
  const Backend& be = net.backend();
  const ModelConfig& c = model_->config();
  if (rays == nullptr) throw ModelError("Session::query: expected a ray map, got null");
  int gh, gw;
  net.grid(height, width, gh, gw);
  const Index at =
      afg::detail::first_non_finite(afg::host_matrix<const float>(rays, 6 * Index(height), width));
  if (at >= 0)
    throw afg::NumericError("Session::query: ray map [6, H, W]", "finite values",
                            afg::detail::cat(rays[at], " at channel ", at / (Index(height) * width)));
  const int K = gh * gw, E = c.enc_embed_dim, D = c.dec_embed_dim, N = c.state_size;
  const std::size_t KE = static_cast<std::size_t>(K) * E, ND = static_cast<std::size_t>(N) * D;
  QueryResult q;
  q.height = height;
  q.width = width;
  q.tokens = K;
  q.pos.resize(2 * static_cast<std::size_t>(K));
  q.pose_out.resize(D);
  BackendPtr<float> feat = output(query_dev_.feat, q.feat, KE);
  BackendPtr<float> g = output(query_dev_.g, q.g, E);
  BackendPtr<float> pose_in = output(query_dev_.pose_in, q.pose_in, D);
  BackendPtr<float> state_new = output(query_dev_.state_new, q.state_new, ND);
  net.encode_ray_map(rays, height, width, rb_, feat, q.pos.data(), nullptr);
  be.column_mean(BackendMatrix<const float>(feat, K, E), g);
  net.inquire(g, mem_.on_backend(), rb_, pose_in, nullptr);
  // no observer: the rule sees nothing of a query
  const Decoded dec = net.decode(state_.on_backend(), model_->state_pos().data(), feat, q.pos.data(), K, pose_in, rb_,
                                 state_new, nullptr, nullptr);
  be.download(q.pose_out.data(), dec.pose_out.data(), D);
  net.heads(feat, q.pos.data(), height, width, dec, rb_, q.out, nullptr);
  to_host(q.feat, feat, KE);
  to_host(q.g, g, E);
  to_host(q.pose_in, pose_in, D);
  to_host(q.state_new, state_new, ND);
  q.camera_to_world = matmul4(base_, pose_to_matrix(q.out.camera_pose.data()));
  return q;
}

}  // namespace afg::ref

#include "model/session.hpp"

#include <cmath>
#include <cstring>

#include "model/error.hpp"
#include "model/op_hook.hpp"
#include "model/residency.hpp"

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
// Unless on_backend (Residency::attention_on_backend), the rule observes each layer's q and k on the host (downloaded
// first on a device backend). Otherwise q and k stay in the backend's memory: the backend adds
// each layer's mean-key contribution to x [N] (doubles in backend memory), and finish() hands the rule the sums of
// all observed layers, one download of N doubles per frame instead of (N + K)·C floats per layer.
class Session::Observer : public AttentionObserver {
 public:
  Observer(const Backend& be, const afg::AnyRule<float>& rule, afg::GateState<float>& st, bool on_backend)
      : be_(be), rule_(rule), st_(st), on_backend_(on_backend) {}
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
      options_(options),
      io_(std::make_unique<Residency>(checked(model_).network().backend(), rule_.needs(), options_.full_result)),
      state_(model_->network().backend(), model_->initial_state()),
      mem_(model_->network().backend(), model_->initial_memory()) {
  if (options_.reset_interval < 0)
    throw ModelError("Session: reset_interval must be >= 0, got " + std::to_string(options_.reset_interval));
  chunk_.to_world = identity4();
}

Session::~Session() = default;

void Session::restart_chunk() {
  state_.assign(model_->initial_state());
  mem_.assign(model_->initial_memory());
  if (gate_patches_ >= 0) rule_.reset(gate_);
  chunk_.opening = true;
  chunk_.frames_in_chunk = 0;
  ++chunk_.index;
}

void Session::reset() {
  // poses of the next chunk chain onto the last frame's pose
  if (chunk_.frames > 0) chunk_.to_world = result_.camera_to_world;
  chunk_.overlap_pending = false;
  restart_chunk();
}

const FrameResult& Session::step(const FrameInput& frame) {
  check_frame(model_->network(), frame);
  if (chunk_.overlap_pending) {
    chunk_.overlap_pending = false;
    run({chunk_.overlap_image.data(), chunk_.overlap_height, chunk_.overlap_width, true}, true);
  }
  run(frame, false);
  ++chunk_.frames;
  ++chunk_.frames_in_chunk;
  if (options_.reset_interval > 0 && chunk_.frames_in_chunk % options_.reset_interval == 0) {
    chunk_.to_world = result_.camera_to_world;
    restart_chunk();
    if (options_.reset_overlap) {
      const std::size_t n = static_cast<std::size_t>(3) * frame.height * frame.width;
      if (chunk_.overlap_image.size() < n) chunk_.overlap_image.resize(n);
      std::memcpy(chunk_.overlap_image.data(), frame.image, sizeof(float) * n);
      chunk_.overlap_height = frame.height;
      chunk_.overlap_width = frame.width;
      chunk_.overlap_pending = true;
    }
  }
  return result_;
}

void Session::size_gate_state(int patches) {
  if (gate_patches_ == patches) return;
  const ModelConfig& c = model_->config();
  afg::GateShape shape;
  shape.tokens = c.state_size;  // N: the gate acts on the state's tokens
  shape.channels = c.dec_embed_dim;
  shape.image_feature_dim = c.enc_embed_dim;
  shape.pose_feature_dim = c.dec_embed_dim;
  shape.patches = patches;
  shape.layers = c.dec_depth;
  shape.heads = c.state_dec_num_heads;
  shape.head_dim = c.state_head_dim();
  gate_ = rule_.make_state(shape);
  observer_ = std::make_unique<Observer>(model_->network().backend(), rule_, gate_, io_->attention_on_backend());
  gate_patches_ = patches;  // a new image size mid-chunk: the rule's history does not carry over (its next frame bypasses)
}

void Session::run(const FrameInput& frame, bool overlap) {
  int gh, gw;
  model_->network().grid(frame.height, frame.width, gh, gw);
  size_gate_state(gh * gw);
  FrameResult& r = result_;
  r.height = frame.height;
  r.width = frame.width;
  r.tokens = gh * gw;
  r.bypass = chunk_.opening;
  forward(frame, overlap ? nullptr : probe_);  // an overlap re-run shows the probe nothing
  chunk_.opening = false;
  r.camera_to_world = matmul4(chunk_.to_world, pose_to_matrix(r.out.camera_pose.data()));  // chained over chunks
  r.frame = chunk_.frames;
  r.chunk = chunk_.index;
}

// One frame, the model's equations (session.hpp) top to bottom, on run_'s tensors (placed by io_).
void Session::forward(const FrameInput& frame, Probe* probe) {
  const Network& net = model_->network();
  const Backend& be = net.backend();
  const ModelConfig& c = model_->config();
  RunState& s = run_;
  FrameResult& r = result_;
  io_->place(s, r, r.tokens, c);
  const BackendPtr<float> mem_new = s.mem_new.ensure(be, mem_.size());
  {  // f, pos = encode(img);  g = mean_k f
    const Stage stage("encoder");
    net.encode(frame.image, frame.height, frame.width, s.net, s.feat.data(), r.pos.data(), probe);
    be.column_mean(s.feat, s.g);
  }
  {  // pose_in = pose_token (the first frame of a chunk) | inquire(g, mem)
    const Stage stage("pose_retriever");
    if (chunk_.opening) be.upload(s.pose_in, model_->weights().pose_token, c.dec_embed_dim);
    else net.inquire(s.g, mem_.on_backend(), s.net, s.pose_in, probe);
  }
  {  // Ŝ, dec = decode(S, f, pose_in); the rule observes the state stream's cross-attention
    const Stage stage("decoder");
    rule_.begin_frame(gate_);
    observer_->begin_frame();
    s.dec = net.decode(state_.on_backend(), model_->state_pos().data(), s.feat.data(), r.pos.data(), r.tokens,
                       s.pose_in, s.net, s.state_new.data(), observer_.get(), probe);
    observer_->finish();
  }
  {  // outputs = heads(dec), before the update of frame t
    const Stage stage("heads");
    net.heads(s.feat.data(), r.pos.data(), frame.height, frame.width, s.dec, s.net, r.out, probe);
  }
  {  // mem' = update_mem(mem, g, pose_out)
    const Stage stage("pose_retriever");
    net.update_memory(mem_.on_backend(), s.g, s.dec.pose_out.data(), s.net, mem_new, probe);
  }
  {  // S += G ⊙ (Ŝ − S), G from the rule (u = frame.update);  mem = mem' iff u
    const Stage stage("gate");
    update_state(io_->download_frame(s, r, frame.update));
    if (frame.update) {
      be.copy(mem_.on_backend(), mem_new, mem_.size());
      mem_.wrote_backend();
    }
  }
  io_->download_after(state_, mem_, r);
}

// S += G ⊙ (Ŝ − S) where S lives (Residency): the rule updates the host S, or forms G for the backend to apply.
void Session::update_state(const afg::FrameSignals<float>& signals) {
  const Backend& be = model_->network().backend();
  const int N = run_.state_new.rows(), D = run_.state_new.cols();
  FrameResult& r = result_;
  if (io_->update_on_backend()) {
    const BackendMatrix<float> S(state_.on_backend(), N, D);
    const BackendMatrix<const float> S_hat = run_.state_new;
    if (!be.all_finite(S, S_hat))
      throw afg::NumericError(std::string("afg: state S or candidate state Ŝ (") + be.name() +
                              " memory): expected finite values, got NaN or Inf");
    r.report = rule_.update_elsewhere(gate_, signals, [&](const float* G) { return be.gated_update(S, S_hat, G); });
    state_.wrote_backend();
  } else {
    r.report = rule_.update(gate_, afg::MatrixView<float>(state_.on_host().data(), N, D),
                            afg::MatrixView<const float>(r.state_new.data(), N, D), signals);
    state_.wrote_host();
  }
  r.beta.resize(N);
  r.gate.resize(N);
  const auto beta = gate_.beta();
  for (int j = 0; j < N; ++j) r.beta[j] = beta.size() == N ? beta[j] : 1.0f;
  const auto gate = gate_.gate();
  for (int j = 0; j < N; ++j) r.gate[j] = gate.size() == N ? gate[j] : 1.0f;
  r.alpha = gate_.alpha();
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
        v += chunk_.to_world[k * 4 + r] * (camera.camera_to_world[k * 4 + col] - (col == 3 ? chunk_.to_world[k * 4 + 3] : 0.0f));
      local.camera_to_world[r * 4 + col] = v;
    }
  query_rays_.resize(static_cast<std::size_t>(6) * camera.height * camera.width);
  ray_map(local, query_rays_.data());
  return query_ray_map(query_rays_.data(), camera.height, camera.width);
}

QueryResult Session::query_ray_map(const float* rays, int height, int width) {
  const Network& net = model_->network();
  const Backend& be = net.backend();
  if (rays == nullptr) throw ModelError("Session::query: expected a ray map, got null");
  int gh, gw;
  net.grid(height, width, gh, gw);
  const Index at =
      afg::detail::first_non_finite(afg::host_matrix<const float>(rays, 6 * Index(height), width));
  if (at >= 0)
    throw afg::NumericError("Session::query: ray map [6, H, W]", "finite values",
                            afg::detail::cat(rays[at], " at channel ", at / (Index(height) * width)));
  QueryResult q;
  q.height = height;
  q.width = width;
  q.tokens = gh * gw;
  RunState& s = run_;
  io_->place(s, q, q.tokens, model_->config());
  // f = ray-map encoder(rays);  g = mean_k f;  pose_in = inquire(g, mem)
  net.encode_ray_map(rays, height, width, s.net, s.feat.data(), q.pos.data(), nullptr);
  be.column_mean(s.feat, s.g);
  net.inquire(s.g, mem_.on_backend(), s.net, s.pose_in, nullptr);
  // Ŝ, dec = decode(S, f, pose_in), no observer: the rule sees nothing of a query;  outputs = heads(dec)
  s.dec = net.decode(state_.on_backend(), model_->state_pos().data(), s.feat.data(), q.pos.data(), q.tokens, s.pose_in,
                     s.net, s.state_new.data(), nullptr, nullptr);
  net.heads(s.feat.data(), q.pos.data(), height, width, s.dec, s.net, q.out, nullptr);
  io_->download_query(s, q);
  q.camera_to_world = matmul4(chunk_.to_world, pose_to_matrix(q.out.camera_pose.data()));
  return q;
}

}  // namespace afg::ref

// A loaded model shared read-only by any number of streaming sessions, and the per-stream Session.
//
// Session::step(frame), per frame t of a chunk (docs/gate-rules.md; golden README "Algorithm as executed"):
//   feat, pos = encode(img);  g = mean_k feat
//   pose_in   = pose_token (first frame of a chunk) | inquire(g, mem)
//   Ŝ, dec    = decode(S, feat, pose_in)      -- the rule observes the state stream's cross-attention q, k per layer
//                                              (on a device backend: the backend's mean-key sums, once per frame)
//   outputs   = heads(dec)                     -- computed before the state/memory update of frame t
//   S        += G ⊙ (Ŝ − S)                    -- G from the afg rule (u = frame.update); mem = update_mem(...) iff u
//   reset every R frames (R = reset_interval > 0): after the R-th frame of a chunk S, mem and the rule return to their
//   initial values; the next chunk starts with the closing frame again (TTT3R demo's overlap view, outputs dropped) and
//   its camera poses are left-multiplied by the closing frame's pose (camera_to_world chains over chunks).
// Memory: every buffer is sized by the first frame of a given image size and reused: constant memory over any length.
// Activations live in the backend's memory (model/network.hpp); S and the memory are MirroredTensors
// (model/backend.hpp: a host vector and a backend copy that know which one is current; state(), memory(), FrameResult). On a device backend, for rules that do not read Ŝ on the host (all but TTSA3R and MeMix), S stays on
// the device: the rule forms G on the host (update_elsewhere) and the backend applies the update in place; state() and
// memory() download the device's copy when it is the newer one. Otherwise the rule updates the host S, uploaded before
// the next decode.
// Session::query(camera): the state's view of a camera (upstream ARCroco3DStereo.inference_step):
//   rays      = ray_map(inv(B) · camera_to_world, K)   -- B: the current chunk's pose in the session's world (identity
//                                                         without resets); model/camera.hpp
//   feat      = ray-map encoder(rays);  g = mean_k feat;  pose_in = inquire(g, mem)
//   Ŝ, dec    = decode(S, feat, pose_in);  outputs = heads(dec)
// and nothing is written: S, the pose memory, the rule's gate state, last() and the frame counters stay bitwise as
// they were (the next step is the same with or without queries between).
// Thread safety: a Model is immutable; each Session is used by one thread at a time; sessions share one Model.
#pragma once

#include <afg/afg.hpp>
#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "model/camera.hpp"
#include "model/network.hpp"
#include "model/weights.hpp"

namespace afg::ref {

class Model {
 public:
  Model(Weights weights, const Backend& backend = cpu_backend());
  // A model folder: config.json + weights.safetensors.
  static std::shared_ptr<const Model> load(const std::string& dir, const Backend& backend = cpu_backend());
  // A preset (tiny, tiny-dpt, cut3r-224, cut3r-512) with seeded random weights.
  static std::shared_ptr<const Model> random(const std::string& preset, std::uint64_t seed,
                                             const Backend& backend = cpu_backend());

  const ModelConfig& config() const { return weights_.config; }
  const Weights& weights() const { return weights_; }
  const Network& network() const { return network_; }
  const std::vector<float>& initial_state() const { return init_state_; }   // [N, D]
  const std::vector<std::int64_t>& state_pos() const { return state_pos_; }  // [N, 2]
  const std::vector<float>& initial_memory() const { return init_mem_; }    // [M, 2D]

 private:
  Weights weights_;
  Network network_;
  std::vector<float> init_state_, init_mem_;
  std::vector<std::int64_t> state_pos_;
};

struct FrameInput {
  const float* image = nullptr;  // [3, H, W], ImgNorm'ed: (u8 / 255 - 0.5) / 0.5
  int height = 0;
  int width = 0;
  bool update = true;  // false: the frame is read, the state and the memory are not written
};

struct SessionOptions {
  int reset_interval = 0;    // R > 0: reset after every R-th frame of a chunk; 0: never
  bool reset_overlap = true; // re-run the closing frame as the first frame of the new chunk (TTT3R demo)
  // FrameResult holds feat, state_new, state_after and mem_after every frame (trace needs them). false: on a device
  // backend they are not downloaded (left empty, unless the rule reads them), which saves ~4 N·D + K·E floats of
  // transfers per frame; the CPU backend fills them either way (they are its activations).
  bool full_result = true;
};

// Wall time of one step's parts, seconds.
struct StepTimings {
  double encoder = 0;         // patch embedding, ViT blocks, enc_norm, g
  double pose_retriever = 0;  // inquire + update_mem
  double decoder = 0;         // both streams (incl. the rule's attention observations)
  double heads = 0;           // pose head, final_transform, pixel head, postprocess
  double gate = 0;            // the rule's update of S
  double total = 0;
};

// Everything one frame produced; owned by the session and overwritten by the next step.
struct FrameResult {
  std::int64_t frame = 0;        // index since the session started (overlap re-runs not counted)
  std::int64_t chunk = 0;        // reset chunk index
  bool bypass = false;           // first frame of a chunk (full write)
  std::vector<float> feat;       // [K, E]
  std::vector<std::int64_t> pos; // [K, 2]
  std::vector<float> g;          // [E]
  std::vector<float> pose_in;    // [D]
  std::vector<float> pose_out;   // [D]
  std::vector<float> state_new;  // [N, D] Ŝ
  std::vector<float> beta;       // [N]
  std::vector<float> gate;       // [N] G as applied
  float alpha = 1.0f;            // α as applied
  std::vector<float> state_after;  // [N, D]
  std::vector<float> mem_after;    // [M, 2D]
  HeadOutputs out;                  // per-pixel maps, pose_raw, camera_pose (within the chunk)
  std::array<float, 16> camera_to_world{};  // row-major 4x4, chained over resets
  afg::FrameReport report;
  StepTimings timings;
  int height = 0, width = 0, tokens = 0;
};

// What a query produced (its own object: the session's last() is not touched).
struct QueryResult {
  std::vector<float> feat;        // [K, E] ray tokens
  std::vector<std::int64_t> pos;  // [K, 2]
  std::vector<float> g;           // [E]
  std::vector<float> pose_in;     // [D] inquire(g, mem)
  std::vector<float> pose_out;    // [D]
  std::vector<float> state_new;   // [N, D] the decoder's candidate Ŝ (discarded: S is not written)
  HeadOutputs out;                // pts3d_self: the view's depth map in its own camera; pts3d_other: in the chunk's
                                  // first frame's camera coordinates; camera_pose: the pose head's estimate (chunk)
  std::array<float, 16> camera_to_world{};  // the pose head's estimate, chained over resets
  int height = 0, width = 0, tokens = 0;
};

class Session {
 public:
  Session(std::shared_ptr<const Model> model, const std::string& rule_spec, SessionOptions options = {});
  Session(std::shared_ptr<const Model> model, afg::AnyRule<float> rule, SessionOptions options = {});
  ~Session();
  Session(const Session&) = delete;  // the attention observer refers to this object's rule and gate state
  Session& operator=(const Session&) = delete;

  const FrameResult& step(const FrameInput& frame);
  // The next frame starts a new chunk (state, memory and rule back to their initial values; poses chain on).
  void reset();
  // Reads the state through a camera (above); writes nothing. Throws ModelError for a bad camera (check_camera),
  // ConfigError for a size that is not a positive multiple of the patch or a model whose ray encoder cannot run.
  QueryResult query(const QueryCamera& camera);
  // The same from a given ray map [6, H, W] (host; every value finite), in the current chunk's coordinates.
  QueryResult query_ray_map(const float* rays, int height, int width);

  const Model& model() const { return *model_; }
  const afg::AnyRule<float>& rule() const { return rule_; }
  const std::vector<float>& state() const { return state_.on_host(); }   // S [N, D] (downloaded when the device's is newer)
  const std::vector<float>& memory() const { return mem_.on_host(); }    // [M, 2D] (likewise)
  const FrameResult& last() const { return result_; }
  // Optional taps (debugging); not owned.
  void set_probe(Probe* probe) { probe_ = probe; }

 private:
  class Observer;
  void run(const FrameInput& frame, bool overlap);
  void restart_chunk();
  BackendPtr<float> output(BackendBuffer& b, std::vector<float>& host, std::size_t n);
  void to_host(std::vector<float>& host, BackendPtr<const float> d, std::size_t n);

  // Backend memory of FrameResult's per-frame tensors (used only when the backend's memory is not host memory).
  struct BackendOutputs {
    BackendBuffer feat, g, pose_in, state_new, mem_after;
  };

  std::shared_ptr<const Model> model_;
  afg::AnyRule<float> rule_;
  afg::RuleNeeds needs_;
  SessionOptions options_;
  afg::GateState<float> gate_;
  std::unique_ptr<Observer> observer_;
  mutable MirroredTensor state_;  // S [N, D], on the host and the backend (model/backend.hpp)
  mutable MirroredTensor mem_;    // the pose memory [M, 2D], likewise
  std::vector<float> routing_;
  RunBuffers rb_;
  BackendOutputs dev_;
  BackendOutputs query_dev_;  // a query's backend memory (device backends)
  std::vector<float> query_rays_;
  bool update_on_backend_ = false;  // device backend and a rule that does not read Ŝ on the host: S stays there
  FrameResult result_;
  std::vector<float> overlap_image_;
  bool pending_overlap_ = false;
  int overlap_h_ = 0, overlap_w_ = 0;
  bool first_of_chunk_ = true;
  std::int64_t frames_ = 0, chunk_ = 0, chunk_frames_ = 0;
  std::array<float, 16> base_{};  // world <- chunk
  Probe* probe_ = nullptr;
  int gate_tokens_ = -1;  // patches the gate state was sized for
};

// [tx, ty, tz, qw, qx, qy, qz] -> row-major 4x4 camera-to-world.
std::array<float, 16> pose_to_matrix(const float* pose7);

}  // namespace afg::ref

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
// Session::forward is the frame above, line by line, on a RunState (below: one tensor per role, the network's
// activations); where those tensors live and what FrameResult gets copied is Residency's job (model/residency.hpp:
// above the backend layer, the only code that asks whether the backend's memory is the host's). S and the memory are
// MirroredTensors (model/backend.hpp: a host vector and a backend copy that know which one is current; state(),
// memory() download the backend's copy when it is the newer one); S is updated where it lives.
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

class Residency;

// A forward pass's tensors, one per role. Backend memory; Residency::place points feat, g, pose_in and state_new at
// the memory of the pass's result (on a host-memory backend FrameResult's or QueryResult's own vectors: nothing
// copied) at the start of each pass, and they are read during it only. Sizes: K patches, E / D encoder / decoder
// width, N state tokens, M memory slots.
struct RunState {
  BackendMatrix<float> feat;       // f [K, E]: the encoder's patch features
  BackendPtr<float> g;             // [E] mean_k f
  BackendPtr<float> pose_in;       // [D] the decoder's pose token
  BackendMatrix<float> state_new;  // Ŝ [N, D]: the decoder's candidate state
  Decoded dec;                     // the rest of the decoder's output (dec_L, pose_out, routing, hooks), in net's buffers
  BackendBuffer mem_new;           // mem' [M, 2D] = update_mem(mem, g, pose_out)
  RunBuffers net;                  // the network's activations (model/network.hpp)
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
  // The rule's state, sized for K patches (a new patch count restarts the rule's history).
  void size_gate_state(int patches);
  void run(const FrameInput& frame, bool overlap);
  void forward(const FrameInput& frame, Probe* probe);
  void update_state(const afg::FrameSignals<float>& signals);
  void restart_chunk();

  // Chunks and resets (SessionOptions::reset_interval).
  struct Chunks {
    bool opening = true;             // the next frame opens a chunk: pose token, full write (FrameResult::bypass)
    std::int64_t frames = 0;         // frames stepped since the session started (overlap re-runs not counted)
    std::int64_t index = 0;          // the current chunk
    std::int64_t frames_in_chunk = 0;
    std::array<float, 16> to_world{};  // B: the current chunk's pose in the session's world (row-major 4x4)
    std::vector<float> overlap_image;  // the closing frame [3, H, W], re-run first in the next chunk
    int overlap_height = 0, overlap_width = 0;
    bool overlap_pending = false;
  };

  std::shared_ptr<const Model> model_;
  afg::AnyRule<float> rule_;
  SessionOptions options_;
  std::unique_ptr<Residency> io_;  // where the tensors live and what is copied (model/residency.hpp)
  afg::GateState<float> gate_;
  int gate_patches_ = -1;          // K the gate state was sized for (-1: not yet)
  std::unique_ptr<Observer> observer_;
  mutable MirroredTensor state_;   // S [N, D], on the host and the backend (model/backend.hpp)
  mutable MirroredTensor mem_;     // the pose memory [M, 2D], likewise
  RunState run_;                   // a forward pass's tensors (frames and queries)
  FrameResult result_;
  Chunks chunk_;
  std::vector<float> query_rays_;
  Probe* probe_ = nullptr;
};

// [tx, ty, tz, qw, qx, qy, qz] -> row-major 4x4 camera-to-world.
std::array<float, 16> pose_to_matrix(const float* pose7);

}  // namespace afg::ref

// The CUT3R network, written once against the Backend interface. One frame t (README of the golden sets):
//   encoder        feat = enc_norm(ViT(patch_embed(img)))            [K, E], pos (y, x) row-major over the patch grid
//   (a query)      feat = enc_norm_ray_map(ViT_ray(patch_embed_ray_map(rays [6, H, W])))   (float32 RoPE), then as a
//                  frame from the pose token on: inquire(g, mem), decode against S, heads; nothing is written
//                  g = mean_k feat                                     [E]
//   pose token     pose_in = pose_token (first frame of a chunk) | inquire(g, mem)                              [D]
//   decoder        img_0 = [pose_in; decoder_embed(feat)] at [(-1,-1); pos], state_0 = S;  for l = 1..L (parallel):
//                  state_l = Blk_s(state_{l-1}, img_{l-1}),  img_l = Blk_i(img_{l-1}, state_{l-1})
//                  Ŝ = dec_norm_state(state_L), dec_L = dec_norm(img_L), pose_out = dec_L[0]
//   memory         mem' = write_blocks(mem, [proj_q(g), pose_out])     (single-key cross-attention = proj(v))
//                  inquire(g, mem) = read_blocks([proj_q(g), masked_token], mem)[D:2D]  (single-token self-attn = proj(v))
//   heads          pose_raw = Mlp(pose_out), camera_pose = postprocess_pose(pose_raw);
//                  cross = final_transform(dec_L[1:], pose_out); linear or DPT head; postprocess (exp depth, exp conf, rgb)
// RunBuffers only grow: after the first frame of a given size no allocation happens (constant memory).
// Memory: activations live in the backend's memory (model/backend.hpp: host on the CPU backend, device on the CUDA one).
// Backend memory is typed BackendPtr (model/backend_ptr.hpp); plain pointers are host memory. Host edges: the image
// (patchified on the host into host_staging, then committed), positions (int64, host), the weights used as activations
// (register_tokens, memory, masked_token: uploaded per use), HeadOutputs (maps read through host_view, postprocessed
// on the host) and probes. The network never asks where the backend's memory is: host_view / host_staging
// (model/backend.hpp) are the two doors. The attention observer is handed backend memory: it reduces q and k on the
// backend or downloads them itself (model/session.cpp).
#pragma once

#include <cstdint>
#include <initializer_list>
#include <string>
#include <string_view>
#include <vector>

#include "model/backend.hpp"
#include "model/weights.hpp"

namespace afg::ref {

// Observation-only taps named like the golden debug_layers tensors (e.g. "enc.0.q_rope" [H, n, hd]).
class Probe {
 public:
  virtual ~Probe() = default;
  virtual void record(const std::string& name, const float* data, const std::vector<std::int64_t>& shape) = 0;
};

// Receives the state stream's cross-attention q and k of each decoder layer, after RoPE, all heads fused, in the
// backend's memory (valid for the call only).
class AttentionObserver {
 public:
  virtual ~AttentionObserver() = default;
  /// All heads of one decoder layer: q [nq, heads·hd], k [nk, heads·hd] (the pose key first); head h is columns
  /// h·hd .. (h+1)·hd.
  virtual void observe_layer(int layer, BackendMatrix<const float> q, BackendMatrix<const float> k, int heads) = 0;
};

// Per-pixel outputs, channel-last as the golden traces store them.
struct HeadOutputs {
  std::vector<float> pts3d_self;   // [H, W, 3]
  std::vector<float> conf_self;    // [H, W]
  std::vector<float> rgb;          // [H, W, 3]
  std::vector<float> pts3d_other;  // [H, W, 3]
  std::vector<float> conf;         // [H, W]
  std::vector<float> pose_raw;     // [7]
  std::vector<float> camera_pose;  // [7] tx ty tz qw qx qy qz (camera to world, within the chunk)
};

// The network's activations for one stream, one buffer per role (K patches, E / D encoder / decoder width, N state
// tokens, M memory slots, P = 2D the pose retriever's width, n x C a block's tokens: K x E, (1+K) x D, N x D, M x P).
// The roles of a transformer block (t, qkv, q/k/v, a, o, mlp_hidden, y) recur in every stage, one stage after the
// other: each of those buffers keeps the size of its largest use. Every other buffer has one use.
struct RunBuffers {
  // a transformer block (encoder, decoder, pose retriever, final_transform)
  BackendBuffer t;           // the block's normalised input [n, C]
  BackendBuffer qkv;         // self-attention q | k | v [n, 3C]
  BackendBuffer q, k, v;     // cross-attention projections [n, C], [m, C], [m, C]
  BackendBuffer a, o;        // attention output [n, C]; a branch's output (projection or MLP) [n, C]
  BackendBuffer mlp_hidden;  // the MLP's hidden layer [n, hidden]
  BackendBuffer y;           // the other stream normalised, a cross-attention's keys and values [m, C]
  // encoder
  BackendBuffer patches;     // the patchified image (or ray map) [K, C·p²]
  BackendBuffer x;           // the encoder stream [K, E]
  // decoder
  BackendBuffer img, img_next;  // the image stream [pose; patches] and its next layer [1 + K, D]
  BackendBuffer st, st_next;    // the state stream and its next layer [N, D]
  BackendBuffer dec_last;       // Decoded::tokens [1 + K, D]
  BackendBuffer routing;        // Decoded::routing [D]
  std::vector<BackendBuffer> hooks;  // Decoded::hooks [K, D] each
  std::vector<std::int64_t> ipos;    // the image stream's positions [(-1,-1); pos] (host)
  // pose retriever
  BackendBuffer pose_query;  // inquire's one token [proj_q(g), masked_token] [1, P]
  BackendBuffer mem_key;     // update_memory's one key [proj_q(g), pose_out] [1, P]
  BackendBuffer mem_write;   // the write blocks' cross-attention branch proj(v) [1, P], added to every slot
  // heads
  BackendBuffer cross;       // final_transform's output [K, D]
  BackendBuffer silu, mod, pose_raw;    // final_transform modulation [D], [2D]; pose head [7]
  BackendBuffer map, map2, map3, map4;  // linear head: raw maps [ch, H, W] and the tokens before unpatchify; DPT: its
                                        // output and work maps (dpt_head.cpp names each use)
  std::vector<BackendBuffer> dpt_layers;  // DPT per-level maps
  std::vector<float> host_patches, host_map;  // host staging (device backends): the patchified image, a head map
};

// What Network::decode computed besides Ŝ: backend memory inside the RunBuffers it was given, valid until the next
// decode on them.
struct Decoded {
  BackendMatrix<const float> tokens;    // dec_L [1 + K, D] after dec_norm; row 0 is the pose output
  BackendMatrix<const float> pose_out;  // [1, D]: row 0 of tokens
  BackendMatrix<const float> patches;   // [K, D]: rows 1.. of tokens
  BackendMatrix<const float> routing;   // [1, D] mean over patches of decoder_embed(feat): MeMix's routing query x̄
  BackendMatrix<const float> hooks[2];  // DPT: the image stream's patches after layers dpt.hooks[1], [2]: [K, D]
};

class Network {
 public:
  Network(const Weights& weights, const Backend& backend) : w_(weights), be_(backend) {}
  const ModelConfig& config() const { return w_.config; }
  const Weights& weights() const { return w_; }
  const Backend& backend() const { return be_; }

  // Patch grid of an image (throws ConfigError unless H and W are positive multiples of the patch size).
  void grid(int height, int width, int& gh, int& gw) const;
  // img [3, H, W] (host) -> feat [K, E] (backend), pos [K, 2] (host)
  void encode(const float* img, int height, int width, RunBuffers& rb, BackendPtr<float> feat, std::int64_t* pos,
              Probe* probe) const;
  // rays [6, H, W] (host; model/camera.hpp ray_map) -> feat [K, E] (backend), pos [K, 2] (host): the ray-map encoder
  // (upstream ARCroco3DStereo._encode_ray_map). Throws ModelError without its weights, ConfigError for a head count
  // RoPE2D cannot rotate (ModelConfig::ray_encoder_problem) or a size that is not a multiple of the patch.
  void encode_ray_map(const float* rays, int height, int width, RunBuffers& rb, BackendPtr<float> feat,
                      std::int64_t* pos, Probe* probe) const;
  // S_0 = decoder_embed_state(register_tokens) [N, D], positions [N, 2], mem_0 [M, 2D]; all three host arrays
  void initial_state(float* state, std::int64_t* state_pos, float* mem) const;
  // pose [D] = inquire(g [E], mem [M, 2D]); backend memory
  void inquire(BackendPtr<const float> g, BackendPtr<const float> mem, RunBuffers& rb, BackendPtr<float> pose,
               Probe* probe) const;
  // Both decoder streams: Ŝ into state_new [N, D], and the rest of what they computed (Decoded, in rb's buffers).
  // state, feat, pose_in, state_new: backend memory; state_pos, pos: host.
  Decoded decode(BackendPtr<const float> state, const std::int64_t* state_pos, BackendPtr<const float> feat,
                 const std::int64_t* pos, int tokens, BackendPtr<const float> pose_in, RunBuffers& rb,
                 BackendPtr<float> state_new, AttentionObserver* observer, Probe* probe) const;
  // mem_new [M, 2D] = update_mem(mem, g, pose_out); backend memory
  void update_memory(BackendPtr<const float> mem, BackendPtr<const float> g, BackendPtr<const float> pose_out,
                     RunBuffers& rb, BackendPtr<float> mem_new, Probe* probe) const;
  // Pose head, final_transform and the pixel head, from what decode returned for this frame.
  // feat: backend memory; pos and out: host.
  void heads(BackendPtr<const float> feat, const std::int64_t* pos, int height, int width, const Decoded& decoded,
             RunBuffers& rb, HeadOutputs& out, Probe* probe) const;

  // Shared pieces (also unit-tested on their own); x, y: backend memory, positions host.
  // x [n, C] in place, attending to y [m, C]; xpos [n, 2], ypos [m, 2] host (null: no RoPE).
  void decoder_block(const DecBlockW& b, BackendMatrix<float> x, BackendMatrix<const float> y,
                     const std::int64_t* xpos, const std::int64_t* ypos, RunBuffers& rb, int layer,
                     AttentionObserver* observer, Probe* probe, const std::string& prefix) const;
  // x [n, in] -> y [n, out]
  void mlp(const MlpW& m, BackendMatrix<const float> x, RunBuffers& rb, BackendMatrix<float> y) const;

 private:
  // The probe names of a self-attention's taps, appended to a prefix (null: not recorded; no name is made without a
  // probe).
  struct SelfAttentionTaps {
    const char *qkv = nullptr, *q_rope = nullptr, *k_rope = nullptr, *out = nullptr;
  };
  // o [n, C] = proj(softmax(q kᵀ / √hd) v) of t [n, C], q | k | v = t Wqkvᵀ, q and k rotated by pos (null: no RoPE).
  void self_attention(const AttnW& w, BackendMatrix<const float> t, const std::int64_t* pos, bool fp16, RunBuffers& rb,
                      BackendMatrix<float> o, Probe* probe, const std::string& prefix,
                      const SelfAttentionTaps& taps) const;
  // The probe names of an encoder: its patch embedding, the prefix of its blocks, its final norm.
  struct EncoderTaps {
    const char *embed, *blocks, *norm;
  };
  // input [C, H, W] -> feat [K, E]: patch embedding (a Linear over (c, dy, dx) patches), ViT blocks, norm.
  void encode_patches(const float* input, int channels, int height, int width, const ConvW& embed,
                      const std::vector<EncBlockW>& blocks, const NormW& norm, bool fp16, const EncoderTaps& taps,
                      RunBuffers& rb, BackendPtr<float> feat, std::int64_t* pos, Probe* probe) const;
  void dpt_head(const DptW& d, const BackendPtr<const float> layers[4], int gh, int gw, RunBuffers& rb,
                BackendPtr<float> out, Probe* probe, const std::string& prefix) const;
  // Probe taps of backend memory (downloaded for the probe on a device backend): a matrix as [rows, cols], maps as
  // [c, h, w], a head-interleaved matrix [n, heads·hd] as [heads, n, hd].
  // Names are views: no string is made unless a probe is attached.
  void rec(Probe* p, std::string_view name, BackendPtr<const float> d, std::initializer_list<std::int64_t> shape) const;
  void rec(Probe* p, std::string_view name, BackendMatrix<const float> m) const;
  void rec(Probe* p, std::string_view name, BackendMaps<const float> m) const;
  void rec_heads(Probe* p, std::string_view name, BackendMatrix<const float> m, int heads) const;
  std::vector<float> host_heads(BackendMatrix<const float> m, int heads) const;  // [heads, n, hd] on the host
  const Weights& w_;
  const Backend& be_;
};

// Postprocess (golden README "Heads"), exposed for unit tests.
//   depth exp: pts = xyz / max(|xyz|, 1e-8) * expm1(|xyz|), with pos_z first flipping xyz by sign(z) (sign(0) = 0)
//   conf exp:  conf = vmin + min(exp(x), vmax - vmin)
//   rgb:       (sigmoid(x) (1 - 2e-6) + 1e-6 - 0.5) * 2
//   pose:      t' = t * expm1(|t|) / max(|t|, 1e-8);  q' = q / max(|q|, 1e-12), negated if q'_w < 0
void postprocess_pts_conf(const float* map, int height, int width, bool pos_z, float conf_vmin, float conf_vmax,
                          float* pts, float* conf);  // map [4, H, W] -> pts [H, W, 3], conf [H, W]
void postprocess_rgb(const float* map, int height, int width, float* rgb);  // map [3, H, W] -> rgb [H, W, 3]
void postprocess_pose(const float* raw, float* pose);                       // [7] -> [7]

}  // namespace afg::ref

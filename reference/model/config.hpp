// The model description: every size of a CUT3R / TTT3R network, read from config.json's "model" section
// (the golden sets' layout) or built from a preset (tiny, cut3r-224, cut3r-512).
//
//   encoder   ViT: patch p, width E, depth Le, heads He (head dim E/He), RoPE2D(base) with fp16 q/k rounding
//   decoder   two streams of depth L: image stream (width D, heads Hd), state stream (width D, heads Hs), N state tokens
//   memory    pose retriever LocalMemory: M slots of width 2D, heads Hm, write/read depth
//   heads     linear (LinearPts3dPose) or dpt (DPTPts3dPose) + pose head + final_transform (ConditionModulationBlock x F)
// Invariants (checked by validate()): every width divisible by its head count, head dims divisible by 4 (RoPE2D),
// state_size >= 1, dpt hooks inside [0, L].
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace afg::ref {

enum class HeadType { Linear, Dpt };

struct PoseRetrieverConfig {
  int dim = 0;        // 2D
  int num_heads = 0;
  int write_blocks = 2;
  int read_blocks = 2;
  int mlp_ratio = 4;
};

struct DptConfig {
  int feature_dim = 256;
  int last_dim = 128;
  std::array<int, 4> layer_dims{96, 192, 384, 768};
  std::array<int, 4> hooks{0, 6, 9, 12};
  int channels_self = 4;
  int channels_cross = 4;
  int channels_rgb = 3;
};

struct ModelConfig {
  std::string name = "model";
  int enc_embed_dim = 0;
  int enc_depth = 0;
  int enc_num_heads = 0;
  int dec_embed_dim = 0;
  int dec_depth = 0;
  int dec_num_heads = 0;
  int state_dec_num_heads = 0;
  int state_size = 0;
  bool state_pe_2d = true;  // "2d": (i / w, i % w) with w = int(sqrt(N)) (+1 if odd); "1d": (i, i)
  int local_mem_size = 0;
  int patch_size = 16;
  float rope_base = 100.0f;
  bool encoder_qk_fp16 = true;
  int mlp_ratio = 4;
  float layernorm_eps = 1e-6f;
  // The ray-map encoder (queries): upstream hard-codes 16 heads; a model whose E / 16 RoPE2D cannot rotate records its
  // own count. Checked when a ray map is encoded (ray_encoder_problem), not at load: frames never run it.
  int ray_enc_depth = 2;
  int ray_enc_num_heads = 16;
  PoseRetrieverConfig pose_retriever;
  HeadType head_type = HeadType::Linear;
  std::string depth_mode = "exp";
  std::string conf_mode = "exp";
  float conf_vmin = 1.0f;
  float conf_vmax = 1.0f / 0.0f;
  bool rgb_head = true;
  bool pose_head = true;
  int final_transform_blocks = 2;
  int final_transform_heads = 0;
  int final_transform_mlp_ratio = 4;
  int pose_head_hidden = 0;     // pose head Mlp D -> hidden -> 7
  int linear_head_hidden = 0;   // linear head Mlps D -> hidden -> C*p*p
  // The input long side the model was built for: the larger of config.json's model.img_size_ctor (the checkpoint
  // constructor's img_size; 512 for CUT3R-512, 224 for CUT3R-224). 0 when the config does not say (presets).
  int input_long_side = 0;
  DptConfig dpt;

  // The input long side to run at when none is asked for: input_long_side, else 512 (CUT3R-512's).
  int preferred_long_side() const { return input_long_side > 0 ? input_long_side : 512; }
  int enc_head_dim() const { return enc_embed_dim / enc_num_heads; }
  int dec_head_dim() const { return dec_embed_dim / dec_num_heads; }
  int state_head_dim() const { return dec_embed_dim / state_dec_num_heads; }
  int state_pos_width() const;  // width of the 2D state grid
  // Empty when the ray-map encoder's head count gives a head dim RoPE2D rotates, else what is wrong.
  std::string ray_encoder_problem() const;

  void validate() const;  // throws ConfigError

  // config.json (the whole file; its "model" section is read) or the "model" object itself.
  static ModelConfig from_json_file(const std::string& path);
  static ModelConfig from_json_text(const std::string& text, const std::string& label = "<config>");
  // Presets: "tiny" (golden_linear sizes), "tiny-dpt" (golden_dpt sizes), "cut3r-224" (linear head),
  // "cut3r-512" (DPT head 256/128/[96,192,384,768]).
  static ModelConfig preset(const std::string& name);
};

}  // namespace afg::ref

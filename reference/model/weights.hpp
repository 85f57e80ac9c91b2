// Typed views of every tensor a CUT3R network of a given ModelConfig reads, named as the PyTorch state_dict.
// Shapes use E = enc_embed_dim, D = dec_embed_dim, N = state_size, M = local_mem_size, p = patch_size, h = hidden width.
// Views point into a memory-mapped safetensors file (F32: no copy; F16/BF16: widened once) or into seeded random storage;
// the Weights object keeps that storage alive and is read-only, so any number of sessions/threads may share one.
// Weight format (WeightFormat, what the backend asks for): fp32 keeps every tensor as float. bf16 rounds the GEMM
// weights (every Linear's and Conv's w) to bfloat16 once while binding, round to nearest even, into w_bf16, and releases
// their float copy (a mapped file's pages, the random storage): w is null then. A Linear's w_bf16 takes oneDNN's
// blocked layout where it fits (LinearW::w_bf16_blocked, model/cpu_bf16.hpp). Biases, norms and parameters stay fp32.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include "model/config.hpp"

namespace afg::ref {

class SafeTensors;

enum class WeightFormat { fp32, bf16 };
/// "fp32", "bf16".
const char* to_string(WeightFormat f);

// A backend's prepared forms of one weight (the CPU backend's oneDNN layout of a convolution's w, the CUDA backend's
// device copies), each made on first use under its key and shared by every copy of the weight's view: the Weights
// binding makes one per tensor's view (a default-constructed view makes its own), and views of a part of it
// (LinearW::rows, ConvW::as_linear) share it. The forms live exactly as long as the views, so a freed and reused address
// never meets a stale form: a new view is a new PreparedForms. A weight's values must not change while its views live.
// A backend keeps its forms under keys that name the backend instance (model/backend_forms.hpp). Safe to call from
// several threads.
class PreparedForms {
 public:
  template <class Make>  // Make: () -> std::shared_ptr<const void>
  std::shared_ptr<const void> get(const std::string& key, const Make& make) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& [k, form] : forms_)
      if (k == key) return form;
    forms_.emplace_back(key, make());
    return forms_.back().second;
  }
  /// Forms held (for tests).
  std::size_t size() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return forms_.size();
  }

 private:
  mutable std::mutex mutex_;
  std::vector<std::pair<std::string, std::shared_ptr<const void>>> forms_;
};

struct LinearW {  // y = x Wᵀ + b
  const float* w = nullptr;  // [out, in] (fp32 weights)
  const float* b = nullptr;  // [out] (never null here: every CUT3R Linear has a bias)
  int out = 0;
  int in = 0;
  const std::uint16_t* w_bf16 = nullptr;  // [out, in] bfloat16 bits (bf16 weights; w null then)
  std::shared_ptr<PreparedForms> prepared = std::make_shared<PreparedForms>();  // see PreparedForms
  bool w_bf16_blocked = false;  // w_bf16 in oneDNN's blocked layout (model/cpu_bf16.hpp), not row-major

  /// Rows [first, first + count) of W and b: a Linear to count outputs (e.g. the v third of a fused qkv), sharing
  /// this weight's prepared forms. Blocked weights: first a multiple of 64, count too unless the rows run to the end
  /// (the layout's blocks of outputs; else std::invalid_argument).
  LinearW rows(int first, int count) const;
};

struct NormW {  // LayerNorm(dim), affine
  const float* w = nullptr;  // [dim]
  const float* b = nullptr;  // [dim]
  int dim = 0;
  std::shared_ptr<PreparedForms> prepared = std::make_shared<PreparedForms>();  // see PreparedForms
};

struct ConvW {  // Conv2d: w [out, in, kh, kw]; ConvTranspose2d: w [in, out, kh, kw]
  const float* w = nullptr;  // fp32 weights
  const float* b = nullptr;  // [out] or null (layer_rn has no bias)
  int out = 0;
  int in = 0;
  int kh = 0;
  int kw = 0;
  std::shared_ptr<PreparedForms> prepared = std::make_shared<PreparedForms>();  // see PreparedForms
  const std::uint16_t* w_bf16 = nullptr;  // w's layout in bfloat16 bits (bf16 weights; w null then)

  /// A Conv2d with stride == kernel and no padding as the Linear on its patches: [out, in·kh·kw], sharing this
  /// weight's prepared forms.
  LinearW as_linear() const { return LinearW{w, b, out, in * kh * kw, w_bf16, prepared}; }
};

struct MlpW {
  LinearW fc1;  // [h, in]
  LinearW fc2;  // [out, h]
};

struct AttnW {  // self-attention: qkv columns laid out (3, heads, head_dim)
  LinearW qkv;  // [3C, C]
  LinearW proj;  // [C, C]
  int heads = 0;
};

struct CrossAttnW {
  LinearW projq, projk, projv, proj;  // each [C, C]
  int heads = 0;
};

struct EncBlockW {  // x += Attn(LN1 x); x += Mlp(LN2 x)
  NormW norm1;
  AttnW attn;
  NormW norm2;
  MlpW mlp;
};

struct DecBlockW {  // x += Attn(LN1 x); y' = LN_y y; x += Cross(LN2 x, y'); x += Mlp(LN3 x)
  NormW norm1;
  AttnW attn;
  CrossAttnW cross;
  NormW norm2, norm3, norm_y;
  MlpW mlp;
};

struct ModNormW {  // LN(x) (1 + scale) + shift, [shift, scale] = Linear(SiLU(mod))
  NormW norm;
  LinearW mod;  // [2D, D]
};

struct ModBlockW {  // ConditionModulationBlock
  ModNormW norm1;
  AttnW attn;
  ModNormW norm2;
  MlpW mlp;
};

struct FusionW {  // FeatureFusionBlock: RCU1 (absent for refinenet4's use), RCU2, out_conv 1x1
  ConvW rcu1_conv1, rcu1_conv2, rcu2_conv1, rcu2_conv2, out_conv;
};

struct DptW {  // DPTOutputAdapter_fix
  ConvW act_1x1[4];     // act_postprocess.i.0: [layer_dims[i], dim_tokens[i], 1, 1]
  ConvW act0_up;        // act_postprocess.0.1: ConvTranspose [l0, l0, 4, 4], stride 4
  ConvW act1_up;        // act_postprocess.1.1: ConvTranspose [l1, l1, 2, 2], stride 2
  ConvW act3_down;      // act_postprocess.3.1: Conv [l3, l3, 3, 3], stride 2, pad 1
  ConvW layer_rn[4];    // scratch.layer_rn.i: [F, layer_dims[i], 3, 3], no bias
  FusionW refinenet[4];  // scratch.refinenet{1..4} at index 0..3
  ConvW head0;          // [F/2, F, 3, 3]
  ConvW head2;          // [last_dim, F/2, 3, 3]
  ConvW head4;          // [channels, last_dim, 1, 1]
  int channels = 0;
};

// Where the tensors come from: a file (checked) or a seeded generator.
class WeightSource {
 public:
  enum class Kind { LinearWeight, Bias, NormWeight, NormBias, ConvWeight, Parameter };
  virtual ~WeightSource() = default;
  virtual const float* get(const std::string& name, const std::vector<std::int64_t>& shape, Kind kind) = 0;
  // Whether the source holds a tensor of that name (the optional ray-map encoder is bound only where it does).
  virtual bool has(const std::string& /*name*/) const { return true; }
  /// The n floats at p, which get returned, are no longer needed (bf16 weights hold their own copy): the source may
  /// give their memory back. The default keeps them.
  virtual void release(const float* p, std::size_t n) { (void)p, (void)n; }
};

struct Weights {
  ModelConfig config;
  WeightFormat format = WeightFormat::fp32;
  std::shared_ptr<const void> keepalive;  // the mapping / the random storage
  std::shared_ptr<const void> bf16_storage;  // the bfloat16 copies (bf16 weights)

  const float* pose_token = nullptr;       // [D]
  ConvW patch_embed;                       // [E, 3, p, p]
  std::vector<EncBlockW> enc_blocks;       // Le
  NormW enc_norm;                          // [E]
  LinearW decoder_embed;                   // [D, E]
  std::vector<DecBlockW> dec_blocks;       // L, image stream, heads Hd
  NormW dec_norm;                          // [D]
  const float* register_tokens = nullptr;  // [N, E]
  LinearW decoder_embed_state;             // [D, E]
  std::vector<DecBlockW> dec_blocks_state; // L, state stream, heads Hs
  NormW dec_norm_state;                    // [D]
  const float* masked_token = nullptr;     // [D]     pose_retriever.masked_token
  const float* memory = nullptr;           // [M, 2D] pose_retriever.mem
  LinearW proj_q;                          // [D, E]  pose_retriever.proj_q
  std::vector<DecBlockW> write_blocks;     // 2D wide, heads Hm
  std::vector<DecBlockW> read_blocks;
  MlpW pose_head;                          // D -> h -> 7
  std::vector<ModBlockW> final_transform;  // D wide
  MlpW lin_proj, lin_rgb, lin_cross;       // linear head: D -> h -> 4p² / 3p² / 4p²
  DptW dpt_self, dpt_cross, dpt_rgb;       // dpt head
  // The ray-map encoder (Session::query), bound where the source has it (every CUT3R checkpoint does)
  ConvW patch_embed_ray_map;                // [E, 6, p, p]; w null: the weights hold no ray-map encoder
  std::vector<EncBlockW> enc_blocks_ray_map;  // ray_enc_depth, heads ray_enc_num_heads
  NormW enc_norm_ray_map;                   // [E]
  bool has_ray_encoder() const { return patch_embed_ray_map.w != nullptr; }

  // Binds every tensor the config needs from `src` (which checks or generates it), in the given format.
  static Weights bind(const ModelConfig& config, WeightSource& src, std::shared_ptr<const void> keepalive,
                      WeightFormat format = WeightFormat::fp32);
  // Checks every needed tensor of an open file: present, F32/F16/BF16, exact shape (FormatError names file, tensor, offset).
  static Weights from_safetensors(const ModelConfig& config, const SafeTensors& file);
  static Weights load(const ModelConfig& config, const std::string& path, WeightFormat format = WeightFormat::fp32);
  // Seeded random weights (see random_weights.cpp for the distribution).
  static Weights random(const ModelConfig& config, std::uint64_t seed, WeightFormat format = WeightFormat::fp32);

  std::size_t parameter_count() const { return parameters; }
  std::size_t parameters = 0;  // floats bound
};

}  // namespace afg::ref

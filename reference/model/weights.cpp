#include "model/weights.hpp"

#include <sys/mman.h>
#include <unistd.h>

#include <deque>

#include "model/cpu_bf16.hpp"
#include "model/error.hpp"
#include "model/fp16.hpp"
#include "model/safetensors.hpp"

namespace afg::ref {

LinearW LinearW::rows(int first, int count) const {
  if (w_bf16_blocked && (first % kBf16BlockOut != 0 || (count % kBf16BlockOut != 0 && first + count != out)))
    throw std::invalid_argument("LinearW::rows: blocked bf16 weights split at multiples of " +
                                std::to_string(kBf16BlockOut) + " outputs, got rows " + std::to_string(first) + " .. " +
                                std::to_string(first + count) + " of " + std::to_string(out));
  // row-major, and blocked without padding (model/cpu_bf16.hpp): output row r starts at element r · in
  const std::size_t at = static_cast<std::size_t>(first) * static_cast<std::size_t>(in);
  return LinearW{w != nullptr ? w + at : nullptr, b + first, count, in, w_bf16 != nullptr ? w_bf16 + at : nullptr,
                 prepared, w_bf16_blocked};
}

namespace {

using Kind = WeightSource::Kind;
using Shape = std::vector<std::int64_t>;

using Bf16Storage = std::deque<std::vector<std::uint16_t>>;

// Binds names under one prefix; counts the floats bound. bf16: a GEMM weight is rounded into `bf16` as soon as the
// source has it, and the source releases its floats, so that at most one weight exists in both forms at a time.
struct Binder {
  WeightSource& src;
  WeightFormat format = WeightFormat::fp32;
  Bf16Storage* bf16 = nullptr;
  std::size_t count = 0;

  const float* get(const std::string& name, const Shape& shape, Kind kind) {
    std::int64_t n = 1;
    for (auto d : shape) n *= d;
    count += static_cast<std::size_t>(n);
    return src.get(name, shape, kind);
  }
  // A GEMM weight: w (fp32) or w_bf16 (bf16), the other null.
  void gemm_weight(const std::string& name, const Shape& shape, Kind kind, const float*& w, const std::uint16_t*& w16) {
    const float* f = get(name, shape, kind);
    if (format == WeightFormat::fp32) {
      w = f;
      return;
    }
    std::size_t n = 1;
    for (auto d : shape) n *= static_cast<std::size_t>(d);
    auto& v = bf16->emplace_back(n);
    floats_to_bf16(f, n, v.data());
    src.release(f, n);
    w = nullptr;
    w16 = v.data();
  }
  LinearW linear(const std::string& p, int out, int in) {
    LinearW l;
    l.out = out;
    l.in = in;
    gemm_weight(p + ".weight", {out, in}, Kind::LinearWeight, l.w, l.w_bf16);
    if (l.w_bf16 != nullptr && bf16_blockable(out, in)) {  // the matmul's own layout, once (model/cpu_bf16.hpp)
      std::vector<std::uint16_t>& v = bf16->back();
      std::vector<std::uint16_t> blocked(v.size());
      bf16_block_weights(v.data(), out, in, blocked.data());
      v.swap(blocked);
      l.w_bf16 = v.data();
      l.w_bf16_blocked = true;
    }
    l.b = get(p + ".bias", {out}, Kind::Bias);
    return l;
  }
  NormW norm(const std::string& p, int dim) {
    NormW n;
    n.dim = dim;
    n.w = get(p + ".weight", {dim}, Kind::NormWeight);
    n.b = get(p + ".bias", {dim}, Kind::NormBias);
    return n;
  }
  ConvW conv(const std::string& p, int out, int in, int k, bool bias = true) {
    ConvW c;
    c.out = out;
    c.in = in;
    c.kh = c.kw = k;
    gemm_weight(p + ".weight", {out, in, k, k}, Kind::ConvWeight, c.w, c.w_bf16);
    c.b = bias ? get(p + ".bias", {out}, Kind::Bias) : nullptr;
    return c;
  }
  ConvW conv_transpose(const std::string& p, int in, int out, int k) {
    ConvW c;
    c.out = out;
    c.in = in;
    c.kh = c.kw = k;
    gemm_weight(p + ".weight", {in, out, k, k}, Kind::ConvWeight, c.w, c.w_bf16);
    c.b = get(p + ".bias", {out}, Kind::Bias);
    return c;
  }
  MlpW mlp(const std::string& p, int in, int hidden, int out) {
    return MlpW{linear(p + ".fc1", hidden, in), linear(p + ".fc2", out, hidden)};
  }
  AttnW attn(const std::string& p, int dim, int heads) {
    return AttnW{linear(p + ".qkv", 3 * dim, dim), linear(p + ".proj", dim, dim), heads};
  }
  EncBlockW enc_block(const std::string& p, int dim, int heads, int mlp_ratio) {
    return EncBlockW{norm(p + ".norm1", dim), attn(p + ".attn", dim, heads), norm(p + ".norm2", dim),
                     mlp(p + ".mlp", dim, dim * mlp_ratio, dim)};
  }
  DecBlockW dec_block(const std::string& p, int dim, int heads, int mlp_ratio) {
    DecBlockW b;
    b.norm1 = norm(p + ".norm1", dim);
    b.attn = attn(p + ".attn", dim, heads);
    b.cross.projq = linear(p + ".cross_attn.projq", dim, dim);
    b.cross.projk = linear(p + ".cross_attn.projk", dim, dim);
    b.cross.projv = linear(p + ".cross_attn.projv", dim, dim);
    b.cross.proj = linear(p + ".cross_attn.proj", dim, dim);
    b.cross.heads = heads;
    b.norm2 = norm(p + ".norm2", dim);
    b.norm3 = norm(p + ".norm3", dim);
    b.mlp = mlp(p + ".mlp", dim, dim * mlp_ratio, dim);
    b.norm_y = norm(p + ".norm_y", dim);
    return b;
  }
  FusionW fusion(const std::string& p, int f) {
    FusionW r;
    r.rcu1_conv1 = conv(p + ".resConfUnit1.conv1", f, f, 3);
    r.rcu1_conv2 = conv(p + ".resConfUnit1.conv2", f, f, 3);
    r.rcu2_conv1 = conv(p + ".resConfUnit2.conv1", f, f, 3);
    r.rcu2_conv2 = conv(p + ".resConfUnit2.conv2", f, f, 3);
    r.out_conv = conv(p + ".out_conv", f, f, 1);
    return r;
  }
  DptW dpt(const std::string& p, const ModelConfig& c, int channels) {
    DptW d;
    d.channels = channels;
    const auto& ld = c.dpt.layer_dims;
    const int dims[4] = {c.enc_embed_dim, c.dec_embed_dim, c.dec_embed_dim, c.dec_embed_dim};
    for (int i = 0; i < 4; ++i)
      d.act_1x1[i] = conv(p + ".act_postprocess." + std::to_string(i) + ".0", ld[i], dims[i], 1);
    d.act0_up = conv_transpose(p + ".act_postprocess.0.1", ld[0], ld[0], 4);
    d.act1_up = conv_transpose(p + ".act_postprocess.1.1", ld[1], ld[1], 2);
    d.act3_down = conv(p + ".act_postprocess.3.1", ld[3], ld[3], 3);
    const int f = c.dpt.feature_dim;
    for (int i = 0; i < 4; ++i) d.layer_rn[i] = conv(p + ".scratch.layer_rn." + std::to_string(i), f, ld[i], 3, false);
    for (int i = 0; i < 4; ++i) d.refinenet[i] = fusion(p + ".scratch.refinenet" + std::to_string(i + 1), f);
    d.head0 = conv(p + ".head.0", f / 2, f, 3);
    d.head2 = conv(p + ".head.2", c.dpt.last_dim, f / 2, 3);
    d.head4 = conv(p + ".head.4", channels, c.dpt.last_dim, 1);
    return d;
  }
};

// A file source: each tensor must exist with exactly the expected shape and a float dtype.
class FileSource : public WeightSource {
 public:
  explicit FileSource(const SafeTensors& f) : file_(f) {}
  bool has(const std::string& name) const override { return file_.contains(name); }
  const float* get(const std::string& name, const Shape& shape, Kind) override {
    if (!file_.contains(name))
      throw FormatError(file_.path() + ": tensor '" + name + "' " + shape_string(shape) + " required by the model config is missing");
    const TensorInfo& t = file_.info(name);
    Shape got = t.shape;
    // Parameters stored with leading singleton dims ([1, 1, D], [1, M, 2D]) match the squeezed expectation.
    Shape a = got, b = shape;
    while (a.size() > b.size() && a.front() == 1) a.erase(a.begin());
    if (a != b)
      throw FormatError(file_.path() + ": tensor '" + name + "' (byte offset " + std::to_string(t.begin) + ") has shape " +
                        shape_string(got) + ", the model config expects " + shape_string(shape));
    if (t.dtype != DType::F32 && t.dtype != DType::F16 && t.dtype != DType::BF16)
      throw FormatError(file_.path() + ": tensor '" + name + "' (byte offset " + std::to_string(t.begin) + ") has dtype " +
                        dtype_name(t.dtype) + ", expected F32 (F16/BF16 accepted)");
    return file_.f32(name).data;
  }
  // F32 data are the file's mapped pages: the whole pages inside [p, p + n) leave this process's memory (read again
  // from the file if touched; nothing here touches them). Widened F16 / BF16 copies are kept.
  void release(const float* p, std::size_t n) override {
    const auto page = static_cast<std::uintptr_t>(sysconf(_SC_PAGESIZE));
    const auto a = reinterpret_cast<std::uintptr_t>(p), e = a + n * sizeof(float);
    const std::uintptr_t lo = (a + page - 1) / page * page, hi = e / page * page;
    if (hi > lo && file_.maps(p)) (void)madvise(reinterpret_cast<void*>(lo), hi - lo, MADV_DONTNEED);
  }

 private:
  const SafeTensors& file_;
};

}  // namespace

const char* to_string(WeightFormat f) { return f == WeightFormat::bf16 ? "bf16" : "fp32"; }

Weights Weights::bind(const ModelConfig& c, WeightSource& src, std::shared_ptr<const void> keepalive,
                      WeightFormat format) {
  c.validate();
  auto bf16 = std::make_shared<Bf16Storage>();
  Binder b{src, format, bf16.get()};
  Weights w;
  w.config = c;
  w.format = format;
  w.keepalive = std::move(keepalive);
  if (format == WeightFormat::bf16) w.bf16_storage = bf16;
  const int E = c.enc_embed_dim, D = c.dec_embed_dim, N = c.state_size, M = c.local_mem_size, p = c.patch_size;
  w.pose_token = b.get("pose_token", {D}, Kind::Parameter);
  w.patch_embed = b.conv("patch_embed.proj", E, 3, p);
  for (int i = 0; i < c.enc_depth; ++i)
    w.enc_blocks.push_back(b.enc_block("enc_blocks." + std::to_string(i), E, c.enc_num_heads, c.mlp_ratio));
  w.enc_norm = b.norm("enc_norm", E);
  w.decoder_embed = b.linear("decoder_embed", D, E);
  for (int i = 0; i < c.dec_depth; ++i)
    w.dec_blocks.push_back(b.dec_block("dec_blocks." + std::to_string(i), D, c.dec_num_heads, c.mlp_ratio));
  w.dec_norm = b.norm("dec_norm", D);
  w.register_tokens = b.get("register_tokens.weight", {N, E}, Kind::Parameter);
  w.decoder_embed_state = b.linear("decoder_embed_state", D, E);
  for (int i = 0; i < c.dec_depth; ++i)
    w.dec_blocks_state.push_back(b.dec_block("dec_blocks_state." + std::to_string(i), D, c.state_dec_num_heads, c.mlp_ratio));
  w.dec_norm_state = b.norm("dec_norm_state", D);
  const int P = c.pose_retriever.dim;
  w.masked_token = b.get("pose_retriever.masked_token", {D}, Kind::Parameter);
  w.memory = b.get("pose_retriever.mem", {M, P}, Kind::Parameter);
  w.proj_q = b.linear("pose_retriever.proj_q", D, E);
  for (int i = 0; i < c.pose_retriever.write_blocks; ++i)
    w.write_blocks.push_back(b.dec_block("pose_retriever.write_blocks." + std::to_string(i), P, c.pose_retriever.num_heads,
                                         c.pose_retriever.mlp_ratio));
  for (int i = 0; i < c.pose_retriever.read_blocks; ++i)
    w.read_blocks.push_back(b.dec_block("pose_retriever.read_blocks." + std::to_string(i), P, c.pose_retriever.num_heads,
                                        c.pose_retriever.mlp_ratio));
  w.pose_head = b.mlp("downstream_head.pose_head.mlp", D, c.pose_head_hidden, 7);
  for (int i = 0; i < c.final_transform_blocks; ++i) {
    const std::string q = "downstream_head.final_transform." + std::to_string(i);
    ModBlockW m;
    m.norm1 = ModNormW{b.norm(q + ".norm1.norm", D), b.linear(q + ".norm1.mlp.1", 2 * D, D)};
    m.attn = b.attn(q + ".attn", D, c.final_transform_heads);
    m.norm2 = ModNormW{b.norm(q + ".norm2.norm", D), b.linear(q + ".norm2.mlp.1", 2 * D, D)};
    m.mlp = b.mlp(q + ".mlp", D, D * c.final_transform_mlp_ratio, D);
    w.final_transform.push_back(m);
  }
  if (c.head_type == HeadType::Linear) {
    const int h = c.linear_head_hidden;
    w.lin_proj = b.mlp("downstream_head.proj", D, h, 4 * p * p);
    if (c.rgb_head) w.lin_rgb = b.mlp("downstream_head.rgb_proj", D, h, 3 * p * p);
    w.lin_cross = b.mlp("downstream_head.cross_proj", D, h, 4 * p * p);
  } else {
    w.dpt_self = b.dpt("downstream_head.dpt_self", c, c.dpt.channels_self);
    w.dpt_cross = b.dpt("downstream_head.dpt_cross", c, c.dpt.channels_cross);
    if (c.rgb_head) w.dpt_rgb = b.dpt("downstream_head.dpt_rgb", c, c.dpt.channels_rgb);
  }
  if (src.has("patch_embed_ray_map.proj.weight")) {  // upstream's ray encoder: mlp ratio 4 hard-coded
    w.patch_embed_ray_map = b.conv("patch_embed_ray_map.proj", E, 6, p);
    for (int i = 0; i < c.ray_enc_depth; ++i)
      w.enc_blocks_ray_map.push_back(b.enc_block("enc_blocks_ray_map." + std::to_string(i), E, c.ray_enc_num_heads, 4));
    w.enc_norm_ray_map = b.norm("enc_norm_ray_map", E);
  }
  w.parameters = b.count;
  return w;
}

Weights Weights::from_safetensors(const ModelConfig& config, const SafeTensors& file) {
  FileSource src(file);
  return bind(config, src, std::make_shared<SafeTensors>(file));
}

Weights Weights::load(const ModelConfig& config, const std::string& path, WeightFormat format) {
  auto file = std::make_shared<SafeTensors>(SafeTensors::open(path));
  FileSource src(*file);
  return bind(config, src, file, format);
}

}  // namespace afg::ref

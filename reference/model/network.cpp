#include "model/network.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "model/error.hpp"

namespace afg::ref {

namespace {

using Shape = std::vector<std::int64_t>;

// The v third of a fused qkv Linear [3C, C] (single-token attention only needs proj(v)).
LinearW v_part(const LinearW& qkv) { return qkv.rows(2 * qkv.in, qkv.in); }

// The q, k and v column ranges of a fused self-attention projection [n, 3C].
struct Qkv {
  BackendMatrix<float> q, k, v;
};
Qkv split_qkv(BackendMatrix<float> qkv) {
  const int C = qkv.cols() / 3;
  return {qkv.middle_cols(0, C), qkv.middle_cols(C, C), qkv.middle_cols(2 * C, C)};
}

}  // namespace

// Taps allocate nothing when no probe is attached (names are views; shapes are initializer lists).
// The data is handed to the probe on the host (downloaded into a scratch vector on a device backend).
void Network::rec(Probe* p, std::string_view name, BackendPtr<const float> d,
                  std::initializer_list<std::int64_t> s) const {
  if (p == nullptr) return;
  std::size_t n = 1;
  for (auto v : s) n *= static_cast<std::size_t>(v);
  std::vector<float> scratch;
  p->record(std::string(name), host_view(be_, d, n, scratch), Shape(s));
}

void Network::rec(Probe* p, std::string_view name, BackendMatrix<const float> m) const {
  if (p == nullptr) return;
  if (m.contiguous()) return rec(p, name, m.data(), {m.rows(), m.cols()});
  p->record(std::string(name), host_heads(m, 1).data(), {m.rows(), m.cols()});
}

void Network::rec(Probe* p, std::string_view name, BackendMaps<const float> m) const {
  rec(p, name, m.data(), {m.channels(), m.height(), m.width()});
}

void Network::rec_heads(Probe* p, std::string_view name, BackendMatrix<const float> m, int heads) const {
  if (p != nullptr) p->record(std::string(name), host_heads(m, heads).data(), {heads, m.rows(), m.cols() / heads});
}

// A [n, heads·hd] head-interleaved matrix of backend memory as a host [heads, n, hd] (heads = 1: its rows packed).
std::vector<float> Network::host_heads(BackendMatrix<const float> m, int heads) const {
  std::vector<float> scratch;
  const float* hst = host_view(be_, m.data(), m.span(), scratch);
  const int n = m.rows(), hd = m.cols() / heads;
  std::vector<float> t(static_cast<std::size_t>(heads) * n * hd);
  for (int h = 0; h < heads; ++h)
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < hd; ++j)
        t[(static_cast<std::size_t>(h) * n + i) * hd + j] = hst[static_cast<std::size_t>(i) * m.ld() + h * hd + j];
  return t;
}

void Network::grid(int height, int width, int& gh, int& gw) const {
  const int p = config().patch_size;
  if (height <= 0 || width <= 0 || height % p != 0 || width % p != 0)
    throw ConfigError("image of " + std::to_string(width) + "x" + std::to_string(height) +
                      " (WxH): expected positive multiples of the patch size " + std::to_string(p));
  gh = height / p;
  gw = width / p;
}

void Network::self_attention(const AttnW& w, BackendMatrix<const float> t, const std::int64_t* pos, bool fp16,
                             RunBuffers& rb, BackendMatrix<float> o, Probe* probe, const std::string& prefix,
                             const SelfAttentionTaps& taps) const {
  auto tap = [&](const char* suffix) { return probe != nullptr && suffix != nullptr; };
  const BackendMatrix<float> qkv = rb.qkv.matrix(be_, t.rows(), 3 * t.cols());
  const auto [q, k, v] = split_qkv(qkv);
  const BackendMatrix<float> a = rb.a.matrix(be_, t.rows(), t.cols());
  be_.linear(t, w.qkv, qkv);
  if (tap(taps.qkv)) rec(probe, prefix + taps.qkv, qkv);
  if (pos != nullptr) {
    be_.rope2d(q, w.heads, pos, config().rope_base, fp16);
    be_.rope2d(k, w.heads, pos, config().rope_base, fp16);
  }
  if (tap(taps.q_rope)) rec_heads(probe, prefix + taps.q_rope, q, w.heads);
  if (tap(taps.k_rope)) rec_heads(probe, prefix + taps.k_rope, k, w.heads);
  be_.attention(q, k, v, w.heads, a);
  be_.linear(a, w.proj, o);
  if (tap(taps.out)) rec(probe, prefix + taps.out, o);
}

void Network::mlp(const MlpW& m, BackendMatrix<const float> x, RunBuffers& rb, BackendMatrix<float> y) const {
  BackendMatrix<float> h = rb.mlp_hidden.matrix(be_, x.rows(), m.fc1.out);
  be_.linear(x, m.fc1, h);
  be_.gelu(h.data(), h.size());
  be_.linear(h, m.fc2, y);
}

void Network::encode(const float* img, int height, int width, RunBuffers& rb, BackendPtr<float> feat_mem,
                     std::int64_t* pos, Probe* probe) const {
  encode_patches(img, 3, height, width, w_.patch_embed, w_.enc_blocks, w_.enc_norm, config().encoder_qk_fp16,
                 {"patch_embed.out", "enc", "enc_norm.out"}, rb, feat_mem, pos, probe);
}

void Network::encode_ray_map(const float* rays, int height, int width, RunBuffers& rb, BackendPtr<float> feat_mem,
                             std::int64_t* pos, Probe* probe) const {
  if (!w_.has_ray_encoder())
    throw ModelError("ray map: the weights hold no ray-map encoder (patch_embed_ray_map, enc_blocks_ray_map, "
                     "enc_norm_ray_map)");
  if (const std::string why = config().ray_encoder_problem(); !why.empty()) throw ConfigError("ray map: " + why);
  // upstream's ray encoder blocks (src/dust3r/blocks.py Block) rotate q and k in float32: no fp16 rounding
  encode_patches(rays, 6, height, width, w_.patch_embed_ray_map, w_.enc_blocks_ray_map, w_.enc_norm_ray_map, false,
                 {"ray_patch_embed", "ray_enc", "ray_feat"}, rb, feat_mem, pos, probe);
}

void Network::encode_patches(const float* input, int channels, int height, int width, const ConvW& embed,
                             const std::vector<EncBlockW>& blocks, const NormW& norm, bool fp16,
                             const EncoderTaps& taps, RunBuffers& rb, BackendPtr<float> feat_mem, std::int64_t* pos,
                             Probe* probe) const {
  const ModelConfig& c = config();
  int gh, gw;
  grid(height, width, gh, gw);
  const int K = gh * gw, E = c.enc_embed_dim, p = c.patch_size, pp = p * p, C = channels;
  // patch embedding = Linear over flattened (c, dy, dx) patches, gathered on the host (host_staging) into `patches`
  const BackendMatrix<float> patches = rb.patches.matrix(be_, K, C * pp);
  float* gather = host_staging(be_, patches.data(), patches.size(), rb.host_patches);
  for (int gy = 0; gy < gh; ++gy)
    for (int gx = 0; gx < gw; ++gx) {
      const int k = gy * gw + gx;
      pos[2 * k] = gy;
      pos[2 * k + 1] = gx;
      float* dst = gather + static_cast<std::size_t>(k) * C * pp;
      for (int ch = 0; ch < C; ++ch)
        for (int dy = 0; dy < p; ++dy)
          std::memcpy(dst + ch * pp + dy * p,
                      input + (static_cast<std::size_t>(ch) * height + gy * p + dy) * width + gx * p, sizeof(float) * p);
    }
  commit_staging(be_, patches.data(), gather, patches.size());
  const LinearW pe = embed.as_linear();
  const BackendMatrix<float> x = rb.x.matrix(be_, K, E);
  be_.linear(patches, pe, x);
  rec(probe, taps.embed, x);
  const BackendMatrix<float> t = rb.t.matrix(be_, K, E);
  const BackendMatrix<float> o = rb.o.matrix(be_, K, E);
  for (std::size_t i = 0; i < blocks.size(); ++i) {
    const EncBlockW& b = blocks[i];
    const std::string pre = probe != nullptr ? std::string(taps.blocks) + "." + std::to_string(i) : std::string();
    be_.layernorm(x, b.norm1, c.layernorm_eps, t);
    rec(probe, pre + ".norm1", t);
    self_attention(b.attn, t, pos, fp16, rb, o, probe, pre, {".qkv", ".q_rope", ".k_rope", ".attn_out"});
    be_.add(x.data(), o.data(), x.size());
    be_.layernorm(x, b.norm2, c.layernorm_eps, t);
    mlp(b.mlp, t, rb, o);
    rec(probe, pre + ".mlp_out", o);
    be_.add(x.data(), o.data(), x.size());
    rec(probe, pre + ".out", x);
  }
  const BackendMatrix<float> feat(feat_mem, K, E);
  be_.layernorm(x, norm, c.layernorm_eps, feat);
  rec(probe, taps.norm, feat);
}

void Network::initial_state(float* state, std::int64_t* state_pos, float* mem) const {
  const ModelConfig& c = config();
  const std::size_t nd = static_cast<std::size_t>(c.state_size) * c.dec_embed_dim;
  BackendBuffer tokens, out;  // once per model: uploaded, embedded, downloaded
  const BackendMatrix<float> t = tokens.matrix(be_, c.state_size, c.enc_embed_dim);
  be_.upload(t.data(), w_.register_tokens, t.size());
  const BackendMatrix<float> s = out.matrix(be_, c.state_size, c.dec_embed_dim);
  be_.linear(t, w_.decoder_embed_state, s);
  be_.download(state, s.data(), nd);
  const int width = c.state_pos_width();
  for (int i = 0; i < c.state_size; ++i) {
    state_pos[2 * i] = c.state_pe_2d ? i / width : i;
    state_pos[2 * i + 1] = c.state_pe_2d ? i % width : i;
  }
  std::memcpy(mem, w_.memory, sizeof(float) * static_cast<std::size_t>(c.local_mem_size) * c.pose_retriever.dim);
}

void Network::decoder_block(const DecBlockW& b, BackendMatrix<float> x, BackendMatrix<const float> y,
                            const std::int64_t* xpos, const std::int64_t* ypos, RunBuffers& rb, int layer,
                            AttentionObserver* observer, Probe* probe, const std::string& pre) const {
  const int n = x.rows(), m = y.rows(), C = b.norm1.dim, H = b.cross.heads;
  const float eps = config().layernorm_eps, base = config().rope_base;
  const BackendMatrix<float> t = rb.t.matrix(be_, n, C);
  const BackendMatrix<float> a = rb.a.matrix(be_, n, C);
  const BackendMatrix<float> o = rb.o.matrix(be_, n, C);
  // self-attention
  be_.layernorm(x, b.norm1, eps, t);
  self_attention(b.attn, t, xpos, false, rb, o, probe, pre, {nullptr, ".self_q_rope", ".self_k_rope", ".self_out"});
  be_.add(x.data(), o.data(), x.size());
  // cross-attention to the other stream
  const BackendMatrix<float> yn = rb.y.matrix(be_, m, C);
  be_.layernorm(y, b.norm_y, eps, yn);
  rec(probe, pre + ".norm_y", yn);
  be_.layernorm(x, b.norm2, eps, t);
  const BackendMatrix<float> q = rb.q.matrix(be_, n, C);
  const BackendMatrix<float> k = rb.k.matrix(be_, m, C);
  const BackendMatrix<float> v = rb.v.matrix(be_, m, C);
  be_.linear(t, b.cross.projq, q);
  be_.linear(yn, b.cross.projk, k);
  be_.linear(yn, b.cross.projv, v);
  if (xpos != nullptr) be_.rope2d(q, H, xpos, base, false);
  if (ypos != nullptr) be_.rope2d(k, H, ypos, base, false);
  rec_heads(probe, pre + ".cross_q_rope", q, H);
  rec_heads(probe, pre + ".cross_k_rope", k, H);
  if (observer != nullptr) observer->observe_layer(layer, q, k, H);
  be_.attention(q, k, v, H, a);
  be_.linear(a, b.cross.proj, o);
  rec(probe, pre + ".cross_out", o);
  be_.add(x.data(), o.data(), x.size());
  // MLP
  be_.layernorm(x, b.norm3, eps, t);
  mlp(b.mlp, t, rb, o);
  rec(probe, pre + ".mlp_out", o);
  be_.add(x.data(), o.data(), x.size());
  rec(probe, pre + ".out", x);
}

void Network::inquire(BackendPtr<const float> g_mem, BackendPtr<const float> mem_mem, RunBuffers& rb,
                      BackendPtr<float> pose, Probe* probe) const {
  const ModelConfig& c = config();
  const int D = c.dec_embed_dim, P = c.pose_retriever.dim, M = c.local_mem_size, Hm = c.pose_retriever.num_heads;
  const float eps = c.layernorm_eps;
  const BackendMatrix<const float> g(g_mem, 1, c.enc_embed_dim), mem(mem_mem, M, P);
  const BackendMatrix<float> x = rb.pose_query.matrix(be_, 1, P);  // one token, 2D wide: [proj_q(g), masked_token]
  be_.linear(g, w_.proj_q, x.middle_cols(0, D));
  be_.upload(x.data() + D, w_.masked_token, D);
  rec(probe, "pose_ret.inquire.in", x);
  const BackendMatrix<float> t = rb.t.matrix(be_, 1, P);
  const BackendMatrix<float> a = rb.a.matrix(be_, 1, P);
  const BackendMatrix<float> o = rb.o.matrix(be_, 1, P);
  const BackendMatrix<float> yn = rb.y.matrix(be_, M, P);
  const BackendMatrix<float> q = rb.q.matrix(be_, 1, P);
  const BackendMatrix<float> k = rb.k.matrix(be_, M, P);
  const BackendMatrix<float> v = rb.v.matrix(be_, M, P);
  for (std::size_t i = 0; i < w_.read_blocks.size(); ++i) {
    const DecBlockW& b = w_.read_blocks[i];
    // self-attention over one token: softmax = 1, the branch is proj(v)
    be_.layernorm(x, b.norm1, eps, t);
    be_.linear(t, v_part(b.attn.qkv), a);
    be_.linear(a, b.attn.proj, o);
    be_.add(x.data(), o.data(), P);
    // cross-attention to the memory (no RoPE)
    be_.layernorm(mem, b.norm_y, eps, yn);
    be_.layernorm(x, b.norm2, eps, t);
    be_.linear(t, b.cross.projq, q);
    be_.linear(yn, b.cross.projk, k);
    be_.linear(yn, b.cross.projv, v);
    be_.attention(q, k, v, Hm, a);
    be_.linear(a, b.cross.proj, o);
    be_.add(x.data(), o.data(), P);
    be_.layernorm(x, b.norm3, eps, t);
    mlp(b.mlp, t, rb, o);
    be_.add(x.data(), o.data(), P);
    if (probe != nullptr) rec(probe, "pose_ret.read." + std::to_string(i) + ".out", x);
  }
  be_.copy(pose, x.data() + D, D);
}

void Network::update_memory(BackendPtr<const float> mem, BackendPtr<const float> g_mem,
                            BackendPtr<const float> pose_out, RunBuffers& rb, BackendPtr<float> mem_new,
                            Probe* probe) const {
  const ModelConfig& c = config();
  const int D = c.dec_embed_dim, P = c.pose_retriever.dim, M = c.local_mem_size;
  const float eps = c.layernorm_eps;
  const std::size_t mp = static_cast<std::size_t>(M) * P;
  const BackendMatrix<float> key = rb.mem_key.matrix(be_, 1, P);  // [proj_q(g), pose_out]
  be_.linear(BackendMatrix<const float>(g_mem, 1, c.enc_embed_dim), w_.proj_q, key.middle_cols(0, D));
  be_.copy(key.data() + D, pose_out, D);
  rec(probe, "pose_ret.update.feat", key);
  const BackendMatrix<float> x(mem_new, M, P);
  be_.copy(x.data(), mem, mp);
  const BackendMatrix<float> t = rb.t.matrix(be_, M, P);
  const BackendMatrix<float> o = rb.o.matrix(be_, M, P);
  const BackendMatrix<float> yn = rb.y.matrix(be_, 1, P);
  const BackendMatrix<float> v = rb.v.matrix(be_, 1, P);
  const BackendMatrix<float> cv = rb.mem_write.matrix(be_, 1, P);
  for (std::size_t i = 0; i < w_.write_blocks.size(); ++i) {
    const DecBlockW& b = w_.write_blocks[i];
    be_.layernorm(x, b.norm1, eps, t);
    self_attention(b.attn, t, nullptr, false, rb, o, probe, {}, {});
    be_.add(x.data(), o.data(), mp);
    // cross-attention to one key: softmax = 1, every slot receives proj(v)
    be_.layernorm(key, b.norm_y, eps, yn);
    be_.linear(yn, b.cross.projv, v);
    be_.linear(v, b.cross.proj, cv);
    be_.add_row(x, cv.data());
    be_.layernorm(x, b.norm3, eps, t);
    mlp(b.mlp, t, rb, o);
    be_.add(x.data(), o.data(), mp);
    if (probe != nullptr) rec(probe, "pose_ret.write." + std::to_string(i) + ".out", x);
  }
}

Decoded Network::decode(BackendPtr<const float> state, const std::int64_t* state_pos, BackendPtr<const float> feat,
                        const std::int64_t* pos, int K, BackendPtr<const float> pose_in, RunBuffers& rb,
                        BackendPtr<float> state_new, AttentionObserver* observer, Probe* probe) const {
  const ModelConfig& c = config();
  const int D = c.dec_embed_dim, N = c.state_size, n = 1 + K;
  BackendMatrix<float> img = rb.img.matrix(be_, n, D);    // [pose; patches]
  BackendMatrix<float> img2 = rb.img_next.matrix(be_, n, D);
  BackendMatrix<float> st = rb.st.matrix(be_, N, D);
  BackendMatrix<float> st2 = rb.st_next.matrix(be_, N, D);
  if (rb.ipos.size() < static_cast<std::size_t>(2 * n)) rb.ipos.resize(2 * n);
  rb.ipos[0] = rb.ipos[1] = -1;
  std::memcpy(rb.ipos.data() + 2, pos, sizeof(std::int64_t) * 2 * K);
  be_.copy(img.data(), pose_in, D);
  be_.linear(BackendMatrix<const float>(feat, K, c.enc_embed_dim), w_.decoder_embed, img.middle_rows(1, K));
  rec(probe, "decoder_embed.out", img.middle_rows(1, K));
  be_.column_mean(img.middle_rows(1, K), rb.routing.ensure(be_, D));
  be_.copy(st.data(), state, st.size());
  const bool dpt = c.head_type == HeadType::Dpt;
  if (dpt && rb.hooks.size() < 2) rb.hooks.resize(2);
  for (int l = 0; l < c.dec_depth; ++l) {
    const std::string ls = probe != nullptr ? std::to_string(l) : std::string();
    be_.copy(st2.data(), st.data(), st.size());
    decoder_block(w_.dec_blocks_state[l], st2, img, state_pos, rb.ipos.data(), rb, l, observer, probe,
                  probe != nullptr ? "dec_state." + ls : std::string());
    be_.copy(img2.data(), img.data(), img.size());
    decoder_block(w_.dec_blocks[l], img2, st, rb.ipos.data(), state_pos, rb, l, nullptr, probe,
                  probe != nullptr ? "dec_img." + ls : std::string());
    std::swap(st, st2);
    std::swap(img, img2);
    if (dpt)
      for (int hk = 1; hk <= 2; ++hk)
        if (c.dpt.hooks[hk] == l + 1) {
          BackendPtr<float> dst = rb.hooks[hk - 1].ensure(be_, static_cast<std::size_t>(K) * D);
          be_.copy(dst, img.row(1), static_cast<std::size_t>(K) * D);
        }
  }
  be_.layernorm(st, w_.dec_norm_state, c.layernorm_eps, BackendMatrix<float>(state_new, N, D));
  const BackendMatrix<float> last = rb.dec_last.matrix(be_, n, D);
  be_.layernorm(img, w_.dec_norm, c.layernorm_eps, last);
  Decoded out;
  out.tokens = last;
  out.pose_out = last.middle_rows(0, 1);
  out.patches = last.middle_rows(1, K);
  out.routing = BackendMatrix<const float>(rb.routing.data(), 1, D);
  if (dpt)
    for (int i = 0; i < 2; ++i) out.hooks[i] = BackendMatrix<const float>(rb.hooks[i].data(), K, D);
  return out;
}

void Network::heads(BackendPtr<const float> feat, const std::int64_t* pos, int height, int width,
                    const Decoded& decoded, RunBuffers& rb, HeadOutputs& out, Probe* probe) const {
  const ModelConfig& c = config();
  int gh, gw;
  grid(height, width, gh, gw);
  const int K = gh * gw, D = c.dec_embed_dim, HW = height * width;
  const float eps = c.layernorm_eps;
  const BackendMatrix<const float> pose_out = decoded.pose_out, tokens = decoded.patches;
  if (tokens.rows() != K || tokens.cols() != D)
    throw ModelError("Network::heads: expected the decoded patches of a " + std::to_string(width) + "x" +
                     std::to_string(height) + " image, [" + std::to_string(K) + ", " + std::to_string(D) + "], got " +
                     tokens.shape());
  out.pose_raw.resize(7);
  out.camera_pose.resize(7);
  out.pts3d_self.resize(static_cast<std::size_t>(HW) * 3);
  out.conf_self.resize(HW);
  out.pts3d_other.resize(static_cast<std::size_t>(HW) * 3);
  out.conf.resize(HW);
  out.rgb.resize(c.rgb_head ? static_cast<std::size_t>(HW) * 3 : 0);
  // pose head
  const BackendMatrix<float> pose_raw = rb.pose_raw.matrix(be_, 1, 7);
  mlp(w_.pose_head, pose_out, rb, pose_raw);
  be_.download(out.pose_raw.data(), pose_raw.data(), 7);
  if (probe != nullptr) probe->record("pose_head.raw", out.pose_raw.data(), {7});
  postprocess_pose(out.pose_raw.data(), out.camera_pose.data());
  // final_transform: pose-modulated image tokens
  const BackendMatrix<float> x = rb.cross.matrix(be_, K, D);
  be_.copy(x.data(), tokens.data(), x.size());
  const BackendMatrix<float> silu = rb.silu.matrix(be_, 1, D);
  const BackendMatrix<float> mod = rb.mod.matrix(be_, 1, 2 * D);  // [shift, scale]
  be_.silu(pose_out.data(), silu.data(), D);
  const BackendMatrix<float> t = rb.t.matrix(be_, K, D);
  const BackendMatrix<float> o = rb.o.matrix(be_, K, D);
  auto modln = [&](const ModNormW& mn, const std::string& pre) {
    be_.linear(silu, mn.mod, mod);
    rec(probe, pre + ".shift", mod.data(), {D});
    rec(probe, pre + ".scale", mod.data() + D, {D});
    be_.layernorm(x, mn.norm, eps, t);
    be_.modulate(t, mod.data(), mod.data() + D);
    rec(probe, pre + ".out", t);
  };
  for (std::size_t bi = 0; bi < w_.final_transform.size(); ++bi) {
    const ModBlockW& b = w_.final_transform[bi];
    const std::string pre = probe != nullptr ? "final_transform." + std::to_string(bi) : std::string();
    modln(b.norm1, pre + ".norm1");
    self_attention(b.attn, t, pos, false, rb, o, probe, {}, {});
    be_.add(x.data(), o.data(), x.size());
    modln(b.norm2, pre + ".norm2");
    mlp(b.mlp, t, rb, o);
    be_.add(x.data(), o.data(), x.size());
    rec(probe, pre + ".out", x);
  }
  rec(probe, "final_transform.out", x);
  const BackendMatrix<const float> cross = x;
  // a [ch, H, W] head map on the host, for postprocess
  auto on_host = [&](BackendMaps<const float> map) { return host_view(be_, map.data(), map.size(), rb.host_map); };

  if (c.head_type == HeadType::Linear) {
    const int p = c.patch_size, pp = p * p;
    auto shuffle = [&](const MlpW& m, BackendMatrix<const float> in, int ch, const char* name, BackendBuffer& mapbuf) {
      const BackendMatrix<float> tok = rb.map4.matrix(be_, K, ch * pp);
      mlp(m, in, rb, tok);
      if (probe != nullptr) rec(probe, "head." + std::string(name) + ".out", tok);
      const BackendMaps<float> map = mapbuf.maps(be_, ch, height, width);
      be_.unpatchify(tok, p, map);
      return map;
    };
    const BackendMaps<float> raw_self = shuffle(w_.lin_proj, tokens, 4, "proj", rb.map);
    rec(probe, "head.raw_self", raw_self);
    postprocess_pts_conf(on_host(raw_self), height, width, true, c.conf_vmin, c.conf_vmax, out.pts3d_self.data(),
                         out.conf_self.data());
    if (c.rgb_head) {
      const BackendMaps<float> raw_rgb = shuffle(w_.lin_rgb, tokens, 3, "rgb_proj", rb.map2);
      rec(probe, "head.raw_rgb", raw_rgb);
      postprocess_rgb(on_host(raw_rgb), height, width, out.rgb.data());
    }
    const BackendMaps<float> raw_cross = shuffle(w_.lin_cross, cross, 4, "cross_proj", rb.map3);
    rec(probe, "head.raw_cross", raw_cross);
    postprocess_pts_conf(on_host(raw_cross), height, width, false, c.conf_vmin, c.conf_vmax, out.pts3d_other.data(),
                         out.conf.data());
  } else {
    const BackendPtr<const float> layers[4] = {feat, decoded.hooks[0].data(), decoded.hooks[1].data(), tokens.data()};
    const BackendMaps<float> m = rb.map.maps(be_, std::max(4, c.dpt.channels_self), height, width);
    auto first = [&](int ch) { return BackendMaps<const float>(m.data(), ch, height, width); };
    dpt_head(w_.dpt_self, layers, gh, gw, rb, m.data(), probe, "dpt_self");
    postprocess_pts_conf(on_host(first(4)), height, width, false, c.conf_vmin, c.conf_vmax, out.pts3d_self.data(),
                         out.conf_self.data());
    if (c.rgb_head) {
      dpt_head(w_.dpt_rgb, layers, gh, gw, rb, m.data(), probe, "dpt_rgb");
      postprocess_rgb(on_host(first(3)), height, width, out.rgb.data());
    }
    const BackendPtr<const float> layers_cross[4] = {feat, decoded.hooks[0].data(), decoded.hooks[1].data(),
                                                     cross.data()};
    dpt_head(w_.dpt_cross, layers_cross, gh, gw, rb, m.data(), probe, "dpt_cross");
    postprocess_pts_conf(on_host(first(4)), height, width, false, c.conf_vmin, c.conf_vmax, out.pts3d_other.data(),
                         out.conf.data());
  }
}

void postprocess_pts_conf(const float* map, int height, int width, bool pos_z, float conf_vmin, float conf_vmax,
                          float* pts, float* conf) {
  const std::size_t hw = static_cast<std::size_t>(height) * width;
  const float cap = conf_vmax - conf_vmin;
  for (std::size_t i = 0; i < hw; ++i) {
    float x = map[i], y = map[hw + i], z = map[2 * hw + i];
    if (pos_z) {
      const float s = z > 0.0f ? 1.0f : (z < 0.0f ? -1.0f : 0.0f);
      x *= s;
      y *= s;
      z *= s;
    }
    const float d = std::sqrt(x * x + y * y + z * z);
    const float dc = std::max(d, 1e-8f);
    const float e = std::expm1(d);
    pts[3 * i] = x / dc * e;
    pts[3 * i + 1] = y / dc * e;
    pts[3 * i + 2] = z / dc * e;
    conf[i] = conf_vmin + std::min(std::exp(map[3 * hw + i]), cap);
  }
}

void postprocess_rgb(const float* map, int height, int width, float* rgb) {
  const std::size_t hw = static_cast<std::size_t>(height) * width;
  constexpr float kEps = 1e-6f;
  for (std::size_t i = 0; i < hw; ++i)
    for (int ch = 0; ch < 3; ++ch) {
      const float s = 1.0f / (1.0f + std::exp(-map[ch * hw + i]));
      rgb[3 * i + ch] = ((s * (1.0f - 2.0f * kEps) + kEps) - 0.5f) * 2.0f;
    }
}

void postprocess_pose(const float* raw, float* pose) {
  const float d = std::sqrt(raw[0] * raw[0] + raw[1] * raw[1] + raw[2] * raw[2]);
  const float scale = std::expm1(d) / std::max(d, 1e-8f);
  for (int i = 0; i < 3; ++i) pose[i] = raw[i] * scale;
  const float qn = std::max(std::sqrt(raw[3] * raw[3] + raw[4] * raw[4] + raw[5] * raw[5] + raw[6] * raw[6]), 1e-12f);
  float q[4];
  for (int i = 0; i < 4; ++i) q[i] = raw[3 + i] / qn;
  const float s = q[0] < 0.0f ? -1.0f : 1.0f;
  for (int i = 0; i < 4; ++i) pose[3 + i] = s * q[i];
}

}  // namespace afg::ref

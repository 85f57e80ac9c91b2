#include "model/network.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "model/error.hpp"

namespace afg::ref {

namespace {

using Shape = std::vector<std::int64_t>;

// Floats spanned by n rows of `cols` at row stride ld (the last row need not be padded to ld).
std::size_t span(int n, int ld, int cols) {
  return n > 0 ? static_cast<std::size_t>(n - 1) * ld + static_cast<std::size_t>(cols) : 0;
}

// The v third of a fused qkv Linear [3C, C] (single-token attention only needs proj(v)).
LinearW v_part(const LinearW& qkv) {
  const int c = qkv.in;
  return LinearW{qkv.w + static_cast<std::size_t>(2) * c * c, qkv.b + 2 * c, c, c};
}

}  // namespace

// Taps allocate nothing when no probe is attached (names stay in SSO buffers or literals; shapes are initializer lists).
// The data is handed to the probe on the host (downloaded into a scratch vector on a device backend).
void Network::rec(Probe* p, const std::string& name, BackendPtr<const float> d,
                  std::initializer_list<std::int64_t> s) const {
  if (p == nullptr) return;
  std::size_t n = 1;
  for (auto v : s) n *= static_cast<std::size_t>(v);
  std::vector<float> scratch;
  p->record(name, host_view(be_, d, n, scratch), Shape(s));
}

// Records a [n, heads*hd] head-interleaved matrix (row stride ld) as [heads, n, hd].
void Network::rec_heads(Probe* p, const std::string& name, BackendPtr<const float> d, int n, int ld, int heads,
                        int hd) const {
  if (p == nullptr) return;
  std::vector<float> scratch;
  const float* hst = host_view(be_, d, span(n, ld, heads * hd), scratch);
  std::vector<float> t(static_cast<std::size_t>(heads) * n * hd);
  for (int h = 0; h < heads; ++h)
    for (int i = 0; i < n; ++i)
      for (int j = 0; j < hd; ++j) t[(static_cast<std::size_t>(h) * n + i) * hd + j] = hst[static_cast<std::size_t>(i) * ld + h * hd + j];
  p->record(name, t.data(), {heads, n, hd});
}

void Network::rec(Probe* p, const char* name, BackendPtr<const float> d, std::initializer_list<std::int64_t> s) const {
  if (p != nullptr) rec(p, std::string(name), d, s);
}

void Network::grid(int height, int width, int& gh, int& gw) const {
  const int p = config().patch_size;
  if (height <= 0 || width <= 0 || height % p != 0 || width % p != 0)
    throw ConfigError("image of " + std::to_string(width) + "x" + std::to_string(height) +
                      " (WxH): expected positive multiples of the patch size " + std::to_string(p));
  gh = height / p;
  gw = width / p;
}

void Network::mlp(const MlpW& m, BackendPtr<const float> x, int n, int ld, RunBuffers& rb, BackendPtr<float> y) const {
  BackendPtr<float> h = rb.h.ensure(be_, static_cast<std::size_t>(n) * m.fc1.out);
  be_.linear(x, n, ld, m.fc1, h, m.fc1.out);
  be_.gelu(h, static_cast<std::size_t>(n) * m.fc1.out);
  be_.linear(h, n, m.fc1.out, m.fc2, y, m.fc2.out);
}

void Network::encode(const float* img, int height, int width, RunBuffers& rb, BackendPtr<float> feat,
                     std::int64_t* pos, Probe* probe) const {
  const ModelConfig& c = config();
  int gh, gw;
  grid(height, width, gh, gw);
  const int K = gh * gw, E = c.enc_embed_dim, p = c.patch_size, pp = p * p, H = c.enc_num_heads, hd = c.enc_head_dim();
  // patch embedding = Linear over flattened (c, dy, dx) patches, gathered on the host: in place on a host-memory
  // backend, else into a host buffer, then uploaded
  const std::size_t patch_floats = static_cast<std::size_t>(K) * 3 * pp;
  BackendPtr<float> patches = rb.h.ensure(be_, patch_floats);
  if (!be_.host_memory() && rb.host_patches.size() < patch_floats) rb.host_patches.resize(patch_floats);
  float* gather = be_.host_memory() ? backend_as_host(be_, patches) : rb.host_patches.data();
  for (int gy = 0; gy < gh; ++gy)
    for (int gx = 0; gx < gw; ++gx) {
      const int k = gy * gw + gx;
      pos[2 * k] = gy;
      pos[2 * k + 1] = gx;
      float* dst = gather + static_cast<std::size_t>(k) * 3 * pp;
      for (int ch = 0; ch < 3; ++ch)
        for (int dy = 0; dy < p; ++dy)
          std::memcpy(dst + ch * pp + dy * p, img + (static_cast<std::size_t>(ch) * height + gy * p + dy) * width + gx * p,
                      sizeof(float) * p);
    }
  if (!be_.host_memory()) be_.upload(patches, gather, patch_floats);
  const LinearW pe{w_.patch_embed.w, w_.patch_embed.b, E, 3 * pp};
  BackendPtr<float> x = rb.x.ensure(be_, static_cast<std::size_t>(K) * E);
  be_.linear(patches, K, 3 * pp, pe, x, E);
  rec(probe, "patch_embed.out", x, {K, E});
  BackendPtr<float> t = rb.t.ensure(be_, static_cast<std::size_t>(K) * E);
  BackendPtr<float> qkv = rb.qkv.ensure(be_, static_cast<std::size_t>(K) * 3 * E);
  BackendPtr<float> a = rb.a.ensure(be_, static_cast<std::size_t>(K) * E);
  BackendPtr<float> o = rb.o.ensure(be_, static_cast<std::size_t>(K) * E);
  for (std::size_t i = 0; i < w_.enc_blocks.size(); ++i) {
    const EncBlockW& b = w_.enc_blocks[i];
    const std::string pre = probe != nullptr ? "enc." + std::to_string(i) : std::string();
    be_.layernorm(x, K, E, b.norm1, c.layernorm_eps, t, E);
    rec(probe, pre + ".norm1", t, {K, E});
    be_.linear(t, K, E, b.attn.qkv, qkv, 3 * E);
    rec(probe, pre + ".qkv", qkv, {K, 3 * E});
    be_.rope2d(qkv, K, 3 * E, H, hd, pos, c.rope_base, c.encoder_qk_fp16);
    be_.rope2d(qkv + E, K, 3 * E, H, hd, pos, c.rope_base, c.encoder_qk_fp16);
    rec_heads(probe, pre + ".q_rope", qkv, K, 3 * E, H, hd);
    rec_heads(probe, pre + ".k_rope", qkv + E, K, 3 * E, H, hd);
    be_.attention(qkv, 3 * E, qkv + E, 3 * E, qkv + 2 * E, 3 * E, K, K, H, hd, a, E);
    be_.linear(a, K, E, b.attn.proj, o, E);
    rec(probe, pre + ".attn_out", o, {K, E});
    be_.add(x, o, static_cast<std::size_t>(K) * E);
    be_.layernorm(x, K, E, b.norm2, c.layernorm_eps, t, E);
    mlp(b.mlp, t, K, E, rb, o);
    rec(probe, pre + ".mlp_out", o, {K, E});
    be_.add(x, o, static_cast<std::size_t>(K) * E);
    rec(probe, pre + ".out", x, {K, E});
  }
  be_.layernorm(x, K, E, w_.enc_norm, c.layernorm_eps, feat, E);
  rec(probe, "enc_norm.out", feat, {K, E});
}

void Network::initial_state(float* state, std::int64_t* state_pos, float* mem) const {
  const ModelConfig& c = config();
  const std::size_t nd = static_cast<std::size_t>(c.state_size) * c.dec_embed_dim;
  if (be_.host_memory()) {  // the weights and the host arrays are the backend's memory
    be_.linear(host_as_backend(be_, w_.register_tokens), c.state_size, c.enc_embed_dim, w_.decoder_embed_state,
               host_as_backend(be_, state), c.dec_embed_dim);
  } else {
    BackendBuffer tokens, out;
    BackendPtr<float> t = tokens.ensure(be_, static_cast<std::size_t>(c.state_size) * c.enc_embed_dim);
    be_.upload(t, w_.register_tokens, static_cast<std::size_t>(c.state_size) * c.enc_embed_dim);
    BackendPtr<float> s = out.ensure(be_, nd);
    be_.linear(t, c.state_size, c.enc_embed_dim, w_.decoder_embed_state, s, c.dec_embed_dim);
    be_.download(state, s, nd);
  }
  const int width = c.state_pos_width();
  for (int i = 0; i < c.state_size; ++i) {
    state_pos[2 * i] = c.state_pe_2d ? i / width : i;
    state_pos[2 * i + 1] = c.state_pe_2d ? i % width : i;
  }
  std::memcpy(mem, w_.memory, sizeof(float) * static_cast<std::size_t>(c.local_mem_size) * c.pose_retriever.dim);
}

void Network::decoder_block(const DecBlockW& b, BackendPtr<float> x, int n, BackendPtr<const float> y, int m,
                            const std::int64_t* xpos, const std::int64_t* ypos, RunBuffers& rb, int layer,
                            AttentionObserver* observer, Probe* probe, const std::string& pre) const {
  const int C = b.norm1.dim, H = b.attn.heads, hd = C / H;
  const float eps = config().layernorm_eps;
  const std::size_t nc = static_cast<std::size_t>(n) * C, mc = static_cast<std::size_t>(m) * C;
  BackendPtr<float> t = rb.t.ensure(be_, nc);
  BackendPtr<float> qkv = rb.qkv.ensure(be_, 3 * nc);
  BackendPtr<float> a = rb.a.ensure(be_, nc);
  BackendPtr<float> o = rb.o.ensure(be_, nc);
  // self-attention
  be_.layernorm(x, n, C, b.norm1, eps, t, C);
  be_.linear(t, n, C, b.attn.qkv, qkv, 3 * C);
  if (xpos != nullptr) {
    be_.rope2d(qkv, n, 3 * C, H, hd, xpos, config().rope_base, false);
    be_.rope2d(qkv + C, n, 3 * C, H, hd, xpos, config().rope_base, false);
  }
  rec_heads(probe, pre + ".self_q_rope", qkv, n, 3 * C, H, hd);
  rec_heads(probe, pre + ".self_k_rope", qkv + C, n, 3 * C, H, hd);
  be_.attention(qkv, 3 * C, qkv + C, 3 * C, qkv + 2 * C, 3 * C, n, n, H, hd, a, C);
  be_.linear(a, n, C, b.attn.proj, o, C);
  rec(probe, pre + ".self_out", o, {n, C});
  be_.add(x, o, nc);
  // cross-attention to the other stream
  BackendPtr<float> yn = rb.y.ensure(be_, mc);
  be_.layernorm(y, m, C, b.norm_y, eps, yn, C);
  rec(probe, pre + ".norm_y", yn, {m, C});
  be_.layernorm(x, n, C, b.norm2, eps, t, C);
  BackendPtr<float> q = rb.q.ensure(be_, nc);
  BackendPtr<float> k = rb.k.ensure(be_, mc);
  BackendPtr<float> v = rb.v.ensure(be_, mc);
  be_.linear(t, n, C, b.cross.projq, q, C);
  be_.linear(yn, m, C, b.cross.projk, k, C);
  be_.linear(yn, m, C, b.cross.projv, v, C);
  if (xpos != nullptr) be_.rope2d(q, n, C, H, hd, xpos, config().rope_base, false);
  if (ypos != nullptr) be_.rope2d(k, m, C, H, hd, ypos, config().rope_base, false);
  rec_heads(probe, pre + ".cross_q_rope", q, n, C, H, hd);
  rec_heads(probe, pre + ".cross_k_rope", k, m, C, H, hd);
  if (observer != nullptr) observer->observe_layer(layer, q, C, n, k, C, m, H, hd);
  be_.attention(q, C, k, C, v, C, n, m, H, hd, a, C);
  be_.linear(a, n, C, b.cross.proj, o, C);
  rec(probe, pre + ".cross_out", o, {n, C});
  be_.add(x, o, nc);
  // MLP
  be_.layernorm(x, n, C, b.norm3, eps, t, C);
  mlp(b.mlp, t, n, C, rb, o);
  rec(probe, pre + ".mlp_out", o, {n, C});
  be_.add(x, o, nc);
  rec(probe, pre + ".out", x, {n, C});
}

void Network::inquire(BackendPtr<const float> g, BackendPtr<const float> mem, RunBuffers& rb, BackendPtr<float> pose,
                      Probe* probe) const {
  const ModelConfig& c = config();
  const int D = c.dec_embed_dim, P = c.pose_retriever.dim, M = c.local_mem_size, Hm = c.pose_retriever.num_heads;
  const float eps = c.layernorm_eps;
  BackendPtr<float> x = rb.img2.ensure(be_, P);  // one token, 2D wide
  be_.linear(g, 1, c.enc_embed_dim, w_.proj_q, x, D);
  be_.upload(x + D, w_.masked_token, D);
  rec(probe, "pose_ret.inquire.in", x, {1, P});
  BackendPtr<float> t = rb.t.ensure(be_, static_cast<std::size_t>(M) * P);
  BackendPtr<float> a = rb.a.ensure(be_, P);
  BackendPtr<float> o = rb.o.ensure(be_, P);
  BackendPtr<float> yn = rb.y.ensure(be_, static_cast<std::size_t>(M) * P);
  BackendPtr<float> q = rb.q.ensure(be_, P);
  BackendPtr<float> k = rb.k.ensure(be_, static_cast<std::size_t>(M) * P);
  BackendPtr<float> v = rb.v.ensure(be_, static_cast<std::size_t>(M) * P);
  for (std::size_t i = 0; i < w_.read_blocks.size(); ++i) {
    const DecBlockW& b = w_.read_blocks[i];
    // self-attention over one token: softmax = 1, the branch is proj(v)
    be_.layernorm(x, 1, P, b.norm1, eps, t, P);
    be_.linear(t, 1, P, v_part(b.attn.qkv), a, P);
    be_.linear(a, 1, P, b.attn.proj, o, P);
    be_.add(x, o, P);
    // cross-attention to the memory (no RoPE)
    be_.layernorm(mem, M, P, b.norm_y, eps, yn, P);
    be_.layernorm(x, 1, P, b.norm2, eps, t, P);
    be_.linear(t, 1, P, b.cross.projq, q, P);
    be_.linear(yn, M, P, b.cross.projk, k, P);
    be_.linear(yn, M, P, b.cross.projv, v, P);
    be_.attention(q, P, k, P, v, P, 1, M, Hm, P / Hm, a, P);
    be_.linear(a, 1, P, b.cross.proj, o, P);
    be_.add(x, o, P);
    be_.layernorm(x, 1, P, b.norm3, eps, t, P);
    mlp(b.mlp, t, 1, P, rb, o);
    be_.add(x, o, P);
    if (probe != nullptr) rec(probe, "pose_ret.read." + std::to_string(i) + ".out", x, {1, P});
  }
  be_.copy(pose, x + D, D);
}

void Network::update_memory(BackendPtr<const float> mem, BackendPtr<const float> g, BackendPtr<const float> pose_out,
                            RunBuffers& rb, BackendPtr<float> mem_new, Probe* probe) const {
  const ModelConfig& c = config();
  const int D = c.dec_embed_dim, P = c.pose_retriever.dim, M = c.local_mem_size, Hm = c.pose_retriever.num_heads;
  const float eps = c.layernorm_eps;
  const std::size_t mp = static_cast<std::size_t>(M) * P;
  BackendPtr<float> feat = rb.img2.ensure(be_, P);
  be_.linear(g, 1, c.enc_embed_dim, w_.proj_q, feat, D);
  be_.copy(feat + D, pose_out, D);
  rec(probe, "pose_ret.update.feat", feat, {1, P});
  BackendPtr<float> x = mem_new;
  be_.copy(x, mem, mp);
  BackendPtr<float> t = rb.t.ensure(be_, mp);
  BackendPtr<float> qkv = rb.qkv.ensure(be_, 3 * mp);
  BackendPtr<float> a = rb.a.ensure(be_, mp);
  BackendPtr<float> o = rb.o.ensure(be_, mp);
  BackendPtr<float> yn = rb.y.ensure(be_, P);
  BackendPtr<float> v = rb.v.ensure(be_, P);
  BackendPtr<float> cv = rb.q.ensure(be_, P);
  for (std::size_t i = 0; i < w_.write_blocks.size(); ++i) {
    const DecBlockW& b = w_.write_blocks[i];
    be_.layernorm(x, M, P, b.norm1, eps, t, P);
    be_.linear(t, M, P, b.attn.qkv, qkv, 3 * P);
    be_.attention(qkv, 3 * P, qkv + P, 3 * P, qkv + 2 * P, 3 * P, M, M, Hm, P / Hm, a, P);
    be_.linear(a, M, P, b.attn.proj, o, P);
    be_.add(x, o, mp);
    // cross-attention to one key: softmax = 1, every slot receives proj(v)
    be_.layernorm(feat, 1, P, b.norm_y, eps, yn, P);
    be_.linear(yn, 1, P, b.cross.projv, v, P);
    be_.linear(v, 1, P, b.cross.proj, cv, P);
    be_.add_row(x, M, P, cv, P);
    be_.layernorm(x, M, P, b.norm3, eps, t, P);
    mlp(b.mlp, t, M, P, rb, o);
    be_.add(x, o, mp);
    if (probe != nullptr) rec(probe, "pose_ret.write." + std::to_string(i) + ".out", x, {M, P});
  }
}

Decoded Network::decode(BackendPtr<const float> state, const std::int64_t* state_pos, BackendPtr<const float> feat,
                        const std::int64_t* pos, int K, BackendPtr<const float> pose_in, RunBuffers& rb,
                        BackendPtr<float> state_new, AttentionObserver* observer, Probe* probe) const {
  const ModelConfig& c = config();
  const int D = c.dec_embed_dim, N = c.state_size, n = 1 + K;
  const std::size_t nd = static_cast<std::size_t>(n) * D, sd = static_cast<std::size_t>(N) * D;
  BackendPtr<float> img = rb.img.ensure(be_, nd);
  BackendPtr<float> img2 = rb.img2.ensure(be_, nd);
  BackendPtr<float> st = rb.st.ensure(be_, sd);
  BackendPtr<float> st2 = rb.st2.ensure(be_, sd);
  if (rb.ipos.size() < static_cast<std::size_t>(2 * n)) rb.ipos.resize(2 * n);
  rb.ipos[0] = rb.ipos[1] = -1;
  std::memcpy(rb.ipos.data() + 2, pos, sizeof(std::int64_t) * 2 * K);
  be_.copy(img, pose_in, D);
  be_.linear(feat, K, c.enc_embed_dim, w_.decoder_embed, img + D, D);
  rec(probe, "decoder_embed.out", img + D, {K, D});
  be_.column_mean(img + D, K, D, D, rb.routing.ensure(be_, D));
  be_.copy(st, state, sd);
  const bool dpt = c.head_type == HeadType::Dpt;
  if (dpt && rb.hooks.size() < 2) rb.hooks.resize(2);
  for (int l = 0; l < c.dec_depth; ++l) {
    const std::string ls = probe != nullptr ? std::to_string(l) : std::string();
    be_.copy(st2, st, sd);
    decoder_block(w_.dec_blocks_state[l], st2, N, img, n, state_pos, rb.ipos.data(), rb, l, observer, probe,
                  probe != nullptr ? "dec_state." + ls : std::string());
    be_.copy(img2, img, nd);
    decoder_block(w_.dec_blocks[l], img2, n, st, N, rb.ipos.data(), state_pos, rb, l, nullptr, probe,
                  probe != nullptr ? "dec_img." + ls : std::string());
    std::swap(st, st2);
    std::swap(img, img2);
    if (dpt)
      for (int hk = 1; hk <= 2; ++hk)
        if (c.dpt.hooks[hk] == l + 1) {
          BackendPtr<float> dst = rb.hooks[hk - 1].ensure(be_, static_cast<std::size_t>(K) * D);
          be_.copy(dst, img + D, static_cast<std::size_t>(K) * D);
        }
  }
  be_.layernorm(st, N, D, w_.dec_norm_state, c.layernorm_eps, state_new, D);
  BackendPtr<float> last = rb.dec_last.ensure(be_, nd);
  be_.layernorm(img, n, D, w_.dec_norm, c.layernorm_eps, last, D);
  Decoded out;
  out.tokens = last;
  out.pose_out = last;
  out.routing = rb.routing.data();
  if (dpt) out.hooks[0] = rb.hooks[0].data(), out.hooks[1] = rb.hooks[1].data();
  return out;
}

void Network::heads(BackendPtr<const float> feat, const std::int64_t* pos, int height, int width,
                    const Decoded& decoded, RunBuffers& rb, HeadOutputs& out, Probe* probe) const {
  const ModelConfig& c = config();
  int gh, gw;
  grid(height, width, gh, gw);
  const int K = gh * gw, D = c.dec_embed_dim, HW = height * width;
  const float eps = c.layernorm_eps;
  BackendPtr<const float> pose_out = decoded.pose_out;
  BackendPtr<const float> tokens = decoded.tokens + D;
  out.pose_raw.resize(7);
  out.camera_pose.resize(7);
  out.pts3d_self.resize(static_cast<std::size_t>(HW) * 3);
  out.conf_self.resize(HW);
  out.pts3d_other.resize(static_cast<std::size_t>(HW) * 3);
  out.conf.resize(HW);
  out.rgb.resize(c.rgb_head ? static_cast<std::size_t>(HW) * 3 : 0);
  // pose head
  BackendPtr<float> pose_raw = rb.pose_raw.ensure(be_, 7);
  mlp(w_.pose_head, pose_out, 1, D, rb, pose_raw);
  be_.download(out.pose_raw.data(), pose_raw, 7);
  if (probe != nullptr) probe->record("pose_head.raw", out.pose_raw.data(), {7});
  postprocess_pose(out.pose_raw.data(), out.camera_pose.data());
  // final_transform: pose-modulated image tokens
  const std::size_t kd = static_cast<std::size_t>(K) * D;
  BackendPtr<float> x = rb.cross.ensure(be_, kd);
  be_.copy(x, tokens, kd);
  BackendPtr<float> silu = rb.silu.ensure(be_, D);
  BackendPtr<float> mod = rb.mod.ensure(be_, 2 * static_cast<std::size_t>(D));
  be_.silu(pose_out, silu, D);
  BackendPtr<float> t = rb.t.ensure(be_, kd);
  BackendPtr<float> qkv = rb.qkv.ensure(be_, 3 * kd);
  BackendPtr<float> a = rb.a.ensure(be_, kd);
  BackendPtr<float> o = rb.o.ensure(be_, kd);
  auto modln = [&](const ModNormW& mn, const std::string& pre) {
    be_.linear(silu, 1, D, mn.mod, mod, 2 * D);
    rec(probe, pre + ".shift", mod, {D});
    rec(probe, pre + ".scale", mod + D, {D});
    be_.layernorm(x, K, D, mn.norm, eps, t, D);
    be_.modulate(t, K, D, D, mod, mod + D);
    rec(probe, pre + ".out", t, {K, D});
  };
  for (std::size_t bi = 0; bi < w_.final_transform.size(); ++bi) {
    const ModBlockW& b = w_.final_transform[bi];
    const std::string pre = probe != nullptr ? "final_transform." + std::to_string(bi) : std::string();
    const int H = b.attn.heads, hd = D / H;
    modln(b.norm1, pre + ".norm1");
    be_.linear(t, K, D, b.attn.qkv, qkv, 3 * D);
    be_.rope2d(qkv, K, 3 * D, H, hd, pos, c.rope_base, false);
    be_.rope2d(qkv + D, K, 3 * D, H, hd, pos, c.rope_base, false);
    be_.attention(qkv, 3 * D, qkv + D, 3 * D, qkv + 2 * D, 3 * D, K, K, H, hd, a, D);
    be_.linear(a, K, D, b.attn.proj, o, D);
    be_.add(x, o, kd);
    modln(b.norm2, pre + ".norm2");
    mlp(b.mlp, t, K, D, rb, o);
    be_.add(x, o, kd);
    rec(probe, pre + ".out", x, {K, D});
  }
  rec(probe, "final_transform.out", x, {K, D});
  BackendPtr<const float> cross = x;
  // a [ch, H, W] head map on the host, for postprocess
  auto on_host = [&](BackendPtr<const float> map, int ch) {
    return host_view(be_, map, static_cast<std::size_t>(ch) * HW, rb.host_map);
  };

  if (c.head_type == HeadType::Linear) {
    const int p = c.patch_size, pp = p * p;
    auto shuffle = [&](const MlpW& m, BackendPtr<const float> in, int ch, const char* name, BackendBuffer& mapbuf) {
      BackendPtr<float> tok = rb.map4.ensure(be_, static_cast<std::size_t>(K) * ch * pp);
      mlp(m, in, K, D, rb, tok);
      if (probe != nullptr) rec(probe, "head." + std::string(name) + ".out", tok, {K, ch * pp});
      BackendPtr<float> map = mapbuf.ensure(be_, static_cast<std::size_t>(ch) * HW);
      be_.unpatchify(tok, gh, gw, ch, p, map);
      return map;
    };
    BackendPtr<float> raw_self = shuffle(w_.lin_proj, tokens, 4, "proj", rb.map);
    rec(probe, "head.raw_self", raw_self, {4, height, width});
    postprocess_pts_conf(on_host(raw_self, 4), height, width, true, c.conf_vmin, c.conf_vmax, out.pts3d_self.data(),
                         out.conf_self.data());
    if (c.rgb_head) {
      BackendPtr<float> raw_rgb = shuffle(w_.lin_rgb, tokens, 3, "rgb_proj", rb.map2);
      rec(probe, "head.raw_rgb", raw_rgb, {3, height, width});
      postprocess_rgb(on_host(raw_rgb, 3), height, width, out.rgb.data());
    }
    BackendPtr<float> raw_cross = shuffle(w_.lin_cross, cross, 4, "cross_proj", rb.map3);
    rec(probe, "head.raw_cross", raw_cross, {4, height, width});
    postprocess_pts_conf(on_host(raw_cross, 4), height, width, false, c.conf_vmin, c.conf_vmax, out.pts3d_other.data(),
                         out.conf.data());
  } else {
    const BackendPtr<const float> layers[4] = {feat, decoded.hooks[0], decoded.hooks[1], tokens};
    BackendPtr<float> m = rb.map.ensure(be_, static_cast<std::size_t>(std::max(4, c.dpt.channels_self)) * HW);
    dpt_head(w_.dpt_self, layers, gh, gw, rb, m, probe, "dpt_self");
    postprocess_pts_conf(on_host(m, 4), height, width, false, c.conf_vmin, c.conf_vmax, out.pts3d_self.data(),
                         out.conf_self.data());
    if (c.rgb_head) {
      dpt_head(w_.dpt_rgb, layers, gh, gw, rb, m, probe, "dpt_rgb");
      postprocess_rgb(on_host(m, 3), height, width, out.rgb.data());
    }
    const BackendPtr<const float> layers_cross[4] = {feat, decoded.hooks[0], decoded.hooks[1], cross};
    dpt_head(w_.dpt_cross, layers_cross, gh, gw, rb, m, probe, "dpt_cross");
    postprocess_pts_conf(on_host(m, 4), height, width, false, c.conf_vmin, c.conf_vmax, out.pts3d_other.data(),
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

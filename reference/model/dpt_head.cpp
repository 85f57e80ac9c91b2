#include "model/dpt_head.hpp"

#include <algorithm>

#include "model/network.hpp"

namespace afg::ref {

void dpt_residual_conv_unit(const Backend& be, const ConvW& conv1, const ConvW& conv2, BackendPtr<const float> x, int f,
                            int h, int w, BackendPtr<float> tmp, BackendPtr<float> y) {
  const std::size_t n = static_cast<std::size_t>(f) * h * w;
  BackendPtr<float> a = tmp;
  BackendPtr<float> b = tmp + n;
  be.relu(x, a, n);
  be.conv2d(a, h, w, conv1, 1, 1, b);
  be.relu(b, a, n);
  be.conv2d(a, h, w, conv2, 1, 1, y);
  be.add(y, x, n);
}

void Network::dpt_head(const DptW& d, const BackendPtr<const float> tokens[4], int gh, int gw, RunBuffers& rb,
                       BackendPtr<float> out, Probe* probe, const std::string& pre) const {
  const ModelConfig& c = config();
  const int F = c.dpt.feature_dim, K = gh * gw;
  const int dims[4] = {c.enc_embed_dim, c.dec_embed_dim, c.dec_embed_dim, c.dec_embed_dim};
  if (rb.dpt_layers.size() < 8) rb.dpt_layers.resize(8);
  auto rec = [&](const char* name, BackendPtr<const float> p, int ch, int h, int w) {
    if (probe != nullptr) this->rec(probe, pre + "." + name, p, {ch, h, w});
  };
  const char* kAct[4] = {"act.0", "act.1", "act.2", "act.3"};
  const char* kRn[4] = {"rn.0", "rn.1", "rn.2", "rn.3"};
  // 1. tokens -> [C, gh, gw] -> act_postprocess -> layer_rn
  int hs[4], ws[4];
  BackendBuffer& tmp = rb.map2;
  BackendBuffer& tmp2 = rb.map3;
  for (int i = 0; i < 4; ++i) {
    const int C = dims[i];
    BackendPtr<float> m = tmp.ensure(be_, static_cast<std::size_t>(C) * K);
    be_.transpose(tokens[i], K, C, C, m);
    const int l = c.dpt.layer_dims[i];
    BackendPtr<float> a = tmp2.ensure(be_, static_cast<std::size_t>(l) * K);
    be_.conv2d(m, gh, gw, d.act_1x1[i], 1, 0, a);
    int h = gh, w = gw;
    BackendPtr<float> act = a;
    if (i == 0 || i == 1) {
      const int s = i == 0 ? 4 : 2;
      act = tmp.ensure(be_, static_cast<std::size_t>(l) * K * s * s);
      be_.conv_transpose2d(a, h, w, i == 0 ? d.act0_up : d.act1_up, act);
      h *= s;
      w *= s;
    } else if (i == 3) {
      const int ho = (h + 2 - 3) / 2 + 1, wo = (w + 2 - 3) / 2 + 1;
      act = tmp.ensure(be_, static_cast<std::size_t>(l) * ho * wo);
      be_.conv2d(a, h, w, d.act3_down, 2, 1, act);
      h = ho;
      w = wo;
    }
    rec(kAct[i], act, l, h, w);
    BackendPtr<float> r = rb.dpt_layers[i].ensure(be_, static_cast<std::size_t>(F) * h * w);
    be_.conv2d(act, h, w, d.layer_rn[i], 1, 1, r);
    rec(kRn[i], r, F, h, w);
    hs[i] = h;
    ws[i] = w;
  }
  // 2. fusion blocks, coarse to fine
  auto fusion = [&](const FusionW& f, BackendPtr<const float> x0, BackendPtr<const float> x1, int h, int w,
                    BackendBuffer& dst) {
    const std::size_t n = static_cast<std::size_t>(F) * h * w;
    BackendPtr<float> scratch = rb.dpt_layers[4].ensure(be_, 2 * n);
    BackendPtr<float> sum = rb.dpt_layers[5].ensure(be_, n);
    if (x1) {
      dpt_residual_conv_unit(be_, f.rcu1_conv1, f.rcu1_conv2, x1, F, h, w, scratch, sum);
      be_.add(sum, x0, n);  // sum = x0 + sum (float addition commutes: the same bits)
    } else {
      be_.copy(sum, x0, n);
    }
    BackendPtr<float> r2 = rb.dpt_layers[6].ensure(be_, n);
    dpt_residual_conv_unit(be_, f.rcu2_conv1, f.rcu2_conv2, sum, F, h, w, scratch, r2);
    BackendPtr<float> up = rb.dpt_layers[4].ensure(be_, 4 * n);
    be_.upsample2x(r2, F, h, w, up);
    BackendPtr<float> o = dst.ensure(be_, 4 * n);
    be_.conv2d(up, 2 * h, 2 * w, f.out_conv, 1, 0, o);
    return o;
  };
  BackendBuffer& pa = rb.dpt_layers[7];
  BackendBuffer& pb = rb.map4;
  BackendPtr<float> p4 = fusion(d.refinenet[3], rb.dpt_layers[3].data(), nullptr, hs[3], ws[3], pb);
  rec("refinenet4.out", p4, F, 2 * hs[3], 2 * ws[3]);
  // crop to r2's size
  {
    const int h4 = 2 * hs[3], w4 = 2 * ws[3], h = std::min(h4, hs[2]), w = std::min(w4, ws[2]);
    BackendPtr<float> cropped = pa.ensure(be_, static_cast<std::size_t>(F) * hs[2] * ws[2]);
    be_.crop(p4, F, h4, w4, h, w, cropped);
    rec("path.4", cropped, F, h, w);
  }
  BackendPtr<float> p3 = fusion(d.refinenet[2], pa.data(), rb.dpt_layers[2].data(), hs[2], ws[2], pb);
  rec("path.3", p3, F, 2 * hs[2], 2 * ws[2]);
  be_.copy(pa.ensure(be_, static_cast<std::size_t>(F) * 4 * hs[2] * ws[2]), p3, static_cast<std::size_t>(F) * 4 * hs[2] * ws[2]);
  BackendPtr<float> p2 = fusion(d.refinenet[1], pa.data(), rb.dpt_layers[1].data(), hs[1], ws[1], pb);
  rec("path.2", p2, F, 2 * hs[1], 2 * ws[1]);
  be_.copy(pa.ensure(be_, static_cast<std::size_t>(F) * 4 * hs[1] * ws[1]), p2, static_cast<std::size_t>(F) * 4 * hs[1] * ws[1]);
  BackendPtr<float> p1 = fusion(d.refinenet[0], pa.data(), rb.dpt_layers[0].data(), hs[0], ws[0], pb);
  const int h1 = 2 * hs[0], w1 = 2 * ws[0];
  rec("path.1", p1, F, h1, w1);
  // 3. head
  const int F2 = F / 2, L = c.dpt.last_dim;
  BackendPtr<float> h0 = pa.ensure(be_, static_cast<std::size_t>(F2) * h1 * w1);
  be_.conv2d(p1, h1, w1, d.head0, 1, 1, h0);
  BackendPtr<float> up = tmp.ensure(be_, static_cast<std::size_t>(F2) * 4 * h1 * w1);
  be_.upsample2x(h0, F2, h1, w1, up);
  BackendPtr<float> h2 = tmp2.ensure(be_, static_cast<std::size_t>(L) * 4 * h1 * w1);
  be_.conv2d(up, 2 * h1, 2 * w1, d.head2, 1, 1, h2);
  be_.relu(h2, h2, static_cast<std::size_t>(L) * 4 * h1 * w1);
  be_.conv2d(h2, 2 * h1, 2 * w1, d.head4, 1, 0, out);
  rec("raw", out, d.channels, 2 * h1, 2 * w1);
}

}  // namespace afg::ref

#include "model/dpt_head.hpp"

#include <algorithm>

#include "model/network.hpp"

namespace afg::ref {

void dpt_residual_conv_unit(const Backend& be, const ConvW& conv1, const ConvW& conv2, BackendMaps<const float> x,
                            BackendPtr<float> tmp, BackendMaps<float> y) {
  const std::size_t n = x.size();
  const BackendMaps<float> a(tmp, x.channels(), x.height(), x.width());
  const BackendMaps<float> b(tmp + n, x.channels(), x.height(), x.width());
  be.relu(x.data(), a.data(), n);
  be.conv2d(a, conv1, 1, 1, b);
  be.relu(b.data(), a.data(), n);
  be.conv2d(a, conv2, 1, 1, y);
  be.add(y.data(), x.data(), n);
}

void Network::dpt_head(const DptW& d, const BackendPtr<const float> tokens[4], int gh, int gw, RunBuffers& rb,
                       BackendPtr<float> out, Probe* probe, const std::string& pre) const {
  const ModelConfig& c = config();
  const int F = c.dpt.feature_dim, K = gh * gw;
  const int dims[4] = {c.enc_embed_dim, c.dec_embed_dim, c.dec_embed_dim, c.dec_embed_dim};
  if (rb.dpt_layers.size() < 8) rb.dpt_layers.resize(8);
  auto rec = [&](const char* name, BackendMaps<const float> m) {
    if (probe != nullptr) this->rec(probe, pre + "." + name, m);
  };
  const char* kAct[4] = {"act.0", "act.1", "act.2", "act.3"};
  const char* kRn[4] = {"rn.0", "rn.1", "rn.2", "rn.3"};
  // 1. tokens -> [C, gh, gw] -> act_postprocess -> layer_rn
  BackendMaps<float> r[4];
  BackendBuffer& tmp = rb.map2;
  BackendBuffer& tmp2 = rb.map3;
  for (int i = 0; i < 4; ++i) {
    const int C = dims[i];
    const BackendMaps<float> m = tmp.maps(be_, C, gh, gw);
    be_.transpose(BackendMatrix<const float>(tokens[i], K, C), m.planes());  // tokens [K, C] -> maps [C, gh, gw]
    const int l = c.dpt.layer_dims[i];
    const BackendMaps<float> a = tmp2.maps(be_, l, gh, gw);
    be_.conv2d(m, d.act_1x1[i], 1, 0, a);
    BackendMaps<float> act = a;
    if (i == 0 || i == 1) {
      const int s = i == 0 ? 4 : 2;
      act = tmp.maps(be_, l, gh * s, gw * s);
      be_.conv_transpose2d(a, i == 0 ? d.act0_up : d.act1_up, act);
    } else if (i == 3) {
      act = tmp.maps(be_, l, (gh + 2 - 3) / 2 + 1, (gw + 2 - 3) / 2 + 1);
      be_.conv2d(a, d.act3_down, 2, 1, act);
    }
    rec(kAct[i], act);
    r[i] = rb.dpt_layers[i].maps(be_, F, act.height(), act.width());
    be_.conv2d(act, d.layer_rn[i], 1, 1, r[i]);
    rec(kRn[i], r[i]);
  }
  // 2. fusion blocks, coarse to fine: [F, h, w] (and the finer level's x1 of that size) -> [F, 2h, 2w] in dst (not
  // x0's buffer: the path alternates between two buffers)
  auto fusion = [&](const FusionW& f, BackendMaps<const float> x0, const BackendMaps<float>* x1, BackendBuffer& dst) {
    const int h = x0.height(), w = x0.width();
    const std::size_t n = x0.size();
    BackendPtr<float> scratch = rb.dpt_layers[4].ensure(be_, 2 * n);
    const BackendMaps<float> sum = rb.dpt_layers[5].maps(be_, F, h, w);
    if (x1 != nullptr) {
      dpt_residual_conv_unit(be_, f.rcu1_conv1, f.rcu1_conv2, *x1, scratch, sum);
      be_.add(sum.data(), x0.data(), n);  // sum = x0 + sum (float addition commutes: the same bits)
    } else {
      be_.copy(sum.data(), x0.data(), n);
    }
    const BackendMaps<float> r2 = rb.dpt_layers[6].maps(be_, F, h, w);
    dpt_residual_conv_unit(be_, f.rcu2_conv1, f.rcu2_conv2, sum, scratch, r2);
    const BackendMaps<float> up = rb.dpt_layers[4].maps(be_, F, 2 * h, 2 * w);
    be_.upsample2x(r2, up);
    const BackendMaps<float> o = dst.maps(be_, F, 2 * h, 2 * w);
    be_.conv2d(up, f.out_conv, 1, 0, o);
    return o;
  };
  BackendBuffer& pa = rb.dpt_layers[7];
  BackendBuffer& pb = rb.map4;
  const BackendMaps<float> p4 = fusion(d.refinenet[3], r[3], nullptr, pb);
  rec("refinenet4.out", p4);
  // crop to r2's size
  const BackendMaps<float> path4 = pa.maps(be_, F, std::min(p4.height(), r[2].height()), std::min(p4.width(), r[2].width()));
  be_.crop(p4, path4);
  rec("path.4", path4);
  const BackendMaps<float> p3 = fusion(d.refinenet[2], path4, &r[2], pb);  // path4 in pa
  rec("path.3", p3);
  const BackendMaps<float> p2 = fusion(d.refinenet[1], p3, &r[1], pa);
  rec("path.2", p2);
  const BackendMaps<float> p1 = fusion(d.refinenet[0], p2, &r[0], pb);
  rec("path.1", p1);
  // 3. head
  const int F2 = F / 2, L = c.dpt.last_dim, h1 = p1.height(), w1 = p1.width();
  const BackendMaps<float> h0 = pa.maps(be_, F2, h1, w1);
  be_.conv2d(p1, d.head0, 1, 1, h0);
  const BackendMaps<float> up = tmp.maps(be_, F2, 2 * h1, 2 * w1);
  be_.upsample2x(h0, up);
  const BackendMaps<float> h2 = tmp2.maps(be_, L, 2 * h1, 2 * w1);
  be_.conv2d(up, d.head2, 1, 1, h2);
  be_.relu(h2.data(), h2.data(), h2.size());
  const BackendMaps<float> raw(out, d.channels, 2 * h1, 2 * w1);
  be_.conv2d(h2, d.head4, 1, 0, raw);
  rec("raw", raw);
}

}  // namespace afg::ref

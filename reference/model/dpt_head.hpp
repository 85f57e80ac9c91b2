// The DPT head (DPTOutputAdapter_fix of CUT3R's DPTPts3dPose), one adapter (dpt_self / dpt_cross / dpt_rgb):
//   inputs    4 token maps [K, C_i] -> [C_i, gh, gw]: encoder feat (C = E), image-stream layers hooks[1], hooks[2]
//             (pose token dropped) and the last, normalised layer (dpt_cross: final_transform's cross tokens instead)
//   act       l0 = ConvT_k4s4(conv1x1(x0)), l1 = ConvT_k2s2(conv1x1(x1)), l2 = conv1x1(x2), l3 = conv3x3_s2p1(conv1x1(x3))
//   rn        r_i = conv3x3_p1(l_i) -> F channels, no bias
//   fusion    path4 = RF4(r3)[:, :h(r2), :w(r2)];  path3 = RF3(path4, r2);  path2 = RF2(path3, r1);  path1 = RF1(path2, r0)
//             RF(a[, b]) = out_conv1x1(up2x(RCU2(a + RCU1(b))));  RCU(x) = x + conv2(relu(conv1(relu(x))))  (3x3, bias)
//   head      conv1x1(relu(conv3x3(up2x(conv3x3(path1))))) -> [channels, 16 gh, 16 gw]
//   up2x      bilinear, scale 2, align_corners = True
// The implementation is Network::dpt_head (dpt_head.cpp); this header names the contract and the helper used by tests.
#pragma once

#include "model/backend.hpp"
#include "model/weights.hpp"

namespace afg::ref {

// RCU on [F, h, w] maps, out-of-place: y = x + conv2(relu(conv1(relu(x)))); tmp holds 2 F h w floats.
void dpt_residual_conv_unit(const Backend& be, const ConvW& conv1, const ConvW& conv2, BackendMaps<const float> x,
                            BackendPtr<float> tmp, BackendMaps<float> y);

}  // namespace afg::ref

// The CPU backend's 2-D convolution through oneDNN's convolution primitive:
//
//   y[o, oy, ox] = Σ_{ci, dy, dx} w[o, ci, dy, dx] · x[ci, oy·s − p + dy, ox·s − p + dx] (+ b[o]),   zero padding,
//   x [in, h, w], y [out, ho, wo] (NCHW, batch 1), ho = (h + 2p − k) / s + 1, wo likewise
//
// oneDNN chooses its kernel for the CPU at run time (brgemm or JIT direct convolution in its blocked layouts, for the
// ISA it finds, capped by ONEDNN_MAX_CPU_ISA); x and y are reordered from and to NCHW around it, a band of output
// rows at a time (kConvBandBytes), w once into the kernel's layout and kept with the weights (ConvW::prepared). The
// other method is the backend's own im2col + GEMM (cpu_backend.cpp), the only one where the build has no oneDNN;
// AFG_CPU_CONV=onednn|gemm picks one at run time.
// tests/reference/test_ops.cpp checks both against a double-precision loop; bench/model BM_Conv measures both.
#pragma once

#include <string>

namespace afg::ref {

struct ConvW;

enum class ConvMethod { onednn, gemm };

/// "onednn", "gemm".
const char* to_string(ConvMethod m);
/// Whether this build has m (gemm always).
bool conv_method_available(ConvMethod m);
/// The method conv2d uses: AFG_CPU_CONV where set (an available method by name; anything else throws
/// std::invalid_argument naming the choices), else oneDNN where the build has it, else gemm.
ConvMethod default_conv_method();

/// Whether the backend, set to oneDNN, gives this convolution to oneDNN: all but a 1x1 with stride 1 and no padding,
/// which is one direct GEMM, as fast or faster (0.3x for oneDNN at the 4-channel output conv). Measured:
/// bench/results/<cpu>/frame.md (BM_Conv).
bool onednn_takes(int k, int stride, int pad);

/// oneDNN convolves in bands of output rows, each band's blocked copies of x and y within kConvBandBytes (fp32
/// bytes): the copies stay a few tens of MB at any image size (a full-resolution head conv of CUT3R-512 whole would
/// need 200 MB; 16 MB to whole bands measured alike, BM_Conv). The rows per band: conv_band_rows (all of ho where the
/// whole image fits).
inline constexpr double kConvBandBytes = 32.0 * 1024 * 1024;
int conv_band_rows(int in, int out, int k, int h, int w, int stride, int pad);

/// oneDNN's convolution on OpenMP's threads: fp32, or with bf16 weights (c.w_bf16) x and w in bfloat16, y and the
/// sums fp32; in bands of band_rows output rows (0: conv_band_rows). Throws std::logic_error where the build has no
/// oneDNN.
void conv2d_onednn(const float* x, int h, int w, const ConvW& c, int stride, int pad, float* y, int band_rows = 0);

/// oneDNN's description of the kernel it runs for this shape on this CPU, e.g. "brgconv:avx512_core" ("" without
/// oneDNN).
std::string conv2d_onednn_kernel(int in, int out, int k, int h, int w, int stride, int pad, bool bias, bool bf16 = false);

}  // namespace afg::ref

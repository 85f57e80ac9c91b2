#include "model/cpu_conv.hpp"

#include <algorithm>
#include <array>
#include <cstdlib>
#include <map>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <unordered_map>
#include <vector>

#include "model/plan_cache.hpp"
#include "model/weights.hpp"

#ifndef AFG_CONV_HAS_ONEDNN
#define AFG_CONV_HAS_ONEDNN 0
#endif
#if AFG_CONV_HAS_ONEDNN
#include <oneapi/dnnl/dnnl.hpp>
#endif

namespace afg::ref {

const char* to_string(ConvMethod m) { return m == ConvMethod::onednn ? "onednn" : "gemm"; }

bool conv_method_available(ConvMethod m) { return m == ConvMethod::gemm || AFG_CONV_HAS_ONEDNN; }

ConvMethod default_conv_method() {
  static const ConvMethod method = [] {
    const char* env = std::getenv("AFG_CPU_CONV");
    if (env == nullptr || *env == '\0') return AFG_CONV_HAS_ONEDNN ? ConvMethod::onednn : ConvMethod::gemm;
    for (ConvMethod m : {ConvMethod::onednn, ConvMethod::gemm})
      if (std::string(env) == to_string(m) && conv_method_available(m)) return m;
    throw std::invalid_argument(std::string("AFG_CPU_CONV=") + env + ": not a convolution method of this build (" +
                                (AFG_CONV_HAS_ONEDNN ? "onednn, gemm" : "gemm") + ")");
  }();
  return method;
}

bool onednn_takes(int k, int stride, int pad) { return !(k == 1 && stride == 1 && pad == 0); }

int conv_band_rows(int in, int out, int k, int h, int w, int stride, int pad) {
  const int ho = (h + 2 * pad - k) / stride + 1, wo = (w + 2 * pad - k) / stride + 1;
  // fp32 bytes of one more output row (its y row and the stride rows of x it reads) and of the band's k - 1 halo rows
  const double per_row = 4.0 * (double(out) * wo + double(in) * w * stride), halo = 4.0 * double(in) * w * (k - 1);
  const int rows = std::max(1, static_cast<int>((kConvBandBytes - halo) / per_row));
  if (rows >= ho) return ho;
  const int bands = (ho + rows - 1) / rows;
  return (ho + bands - 1) / bands;  // bands of equal height, the last one shorter where ho does not divide
}

#if AFG_CONV_HAS_ONEDNN
namespace {

using dnnl::memory;
using Tag = memory::format_tag;
constexpr memory::data_type kF32 = memory::data_type::f32;

const dnnl::engine& cpu_engine() {
  static const dnnl::engine engine(dnnl::engine::kind::cpu, 0);
  return engine;
}

// Every primitive here takes its scratchpad from the caller (a buffer of the calling thread): with oneDNN's default,
// a scratchpad shared by the library's primitives, sessions convolving on several threads at once corrupted each
// other's results (tests/hardening/concurrency_test.cpp).
dnnl::primitive_attr user_scratchpad() {
  dnnl::primitive_attr attr;
  attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
  return attr;
}

// One convolution shape: the primitive (its layouts chosen by oneDNN) and the reorders from and to NCHW.
struct ConvPlan {
  memory::desc src_nchw, dst_nchw, w_oihw, bias;
  dnnl::convolution_forward::primitive_desc pd;
  dnnl::convolution_forward conv;
  bool reorder_src = false, reorder_dst = false, reorder_w = false;
  dnnl::reorder to_src, from_dst;
  memory::desc to_src_scratchpad, from_dst_scratchpad;  // the reorders' scratchpads (zero size when none)
  std::string weights_key;                              // w's prepared form for this kernel (ConvW::prepared)
  std::size_t scratchpad_bytes = 0;                     // the largest of the three
};

// One band of output rows of a convolution over x [in, h, w] into y [out, ho, wo]: it reads rows x_rows of x, with
// pad_top and pad_bottom zero rows above and below them (the image's own padding, where the band reaches an edge), and
// writes y_rows rows of y. x and y keep their full images' strides: a band is a window of NCHW, no copy.
struct Band {
  int x_first, x_rows, pad_top, pad_bottom, y_first, y_rows;
};

Band band_of(int h, int k, int stride, int pad, int y_first, int y_rows) {
  const int lo = y_first * stride - pad, hi = (y_first + y_rows - 1) * stride - pad + k;  // x rows [lo, hi)
  const int first = std::max(lo, 0), last = std::min(hi, h);
  return Band{first, last - first, first - lo, hi - last, y_first, y_rows};
}

// in, out, k, h, w, stride, pad, bias, bf16, and the band's x_rows, pad_top, pad_bottom, y_rows
using PlanKey = std::array<int, 13>;

// A memory descriptor's layout in words (its dims, blocks and strides): the key of a weight's prepared form
std::string describe(const memory::desc& d) {
  const dnnl_memory_desc_t& m = d.data;
  std::string s = std::to_string(static_cast<int>(m.data_type)) + ":";
  for (int i = 0; i < m.ndims; ++i) s += std::to_string(m.padded_dims[i]) + ",";
  const auto& b = m.format_desc.blocking;
  for (int i = 0; i < m.ndims; ++i) s += "s" + std::to_string(b.strides[i]);
  for (int i = 0; i < b.inner_nblks; ++i) s += "b" + std::to_string(b.inner_blks[i]) + "@" + std::to_string(b.inner_idxs[i]);
  return s;
}

// bf16 (bf16 weights): x and w in bfloat16 (x rounded by the reorder into the kernel's layout), y and the sums fp32.
std::shared_ptr<const ConvPlan> make_plan(const PlanKey& key) {
  const auto [in, out, k, h, w, stride, pad, bias, bf16, x_rows, pad_top, pad_bottom, y_rows] = key;
  const memory::data_type operand = bf16 ? memory::data_type::bf16 : kF32;
  const memory::dim ho = (h + 2 * pad - k) / stride + 1, wo = (w + 2 * pad - k) / stride + 1;
  auto p = std::make_shared<ConvPlan>();
  const memory::dim hw = memory::dim(h) * w, howo = ho * wo;
  p->src_nchw = memory::desc({1, in, x_rows, w}, kF32, memory::dims{in * hw, hw, w, 1});
  p->dst_nchw = memory::desc({1, out, y_rows, wo}, kF32, memory::dims{out * howo, howo, wo, 1});
  p->w_oihw = memory::desc({out, in, k, k}, operand, Tag::oihw);
  p->bias = bias ? memory::desc({out}, kF32, Tag::x) : memory::desc();
  const memory::desc src_any({1, in, x_rows, w}, operand, Tag::any), dst_any({1, out, y_rows, wo}, kF32, Tag::any),
      w_any({out, in, k, k}, operand, Tag::any);
  const dnnl::convolution_forward::desc d(dnnl::prop_kind::forward_inference, dnnl::algorithm::convolution_direct,
                                          src_any, w_any, p->bias, dst_any, {stride, stride}, {pad_top, pad},
                                          {pad_bottom, pad});
  p->pd = dnnl::convolution_forward::primitive_desc(d, user_scratchpad(), cpu_engine());
  p->conv = dnnl::convolution_forward(p->pd);
  p->reorder_src = p->pd.src_desc() != p->src_nchw;
  p->reorder_dst = p->pd.dst_desc() != p->dst_nchw;
  p->reorder_w = p->pd.weights_desc() != p->w_oihw;
  p->weights_key = "onednn:" + describe(p->pd.weights_desc()) + ":" + p->pd.impl_info_str();
  p->scratchpad_bytes = p->pd.scratchpad_desc().get_size();
  if (p->reorder_src) {
    const dnnl::reorder::primitive_desc r(cpu_engine(), p->src_nchw, cpu_engine(), p->pd.src_desc(), user_scratchpad());
    p->to_src = dnnl::reorder(r);
    p->to_src_scratchpad = r.scratchpad_desc();
    p->scratchpad_bytes = std::max(p->scratchpad_bytes, p->to_src_scratchpad.get_size());
  }
  if (p->reorder_dst) {
    const dnnl::reorder::primitive_desc r(cpu_engine(), p->pd.dst_desc(), cpu_engine(), p->dst_nchw, user_scratchpad());
    p->from_dst = dnnl::reorder(r);
    p->from_dst_scratchpad = r.scratchpad_desc();
    p->scratchpad_bytes = std::max(p->scratchpad_bytes, p->from_dst_scratchpad.get_size());
  }
  return p;
}

// The plans by shape, made once (a model at one input size has a few dozen).
std::shared_ptr<const ConvPlan> plan_for(const PlanKey& key) {
  static PlanCache<PlanKey, ConvPlan> plans(512);
  return plans.get(key, [&] { return make_plan(key); });
}

// A grow-only buffer of this thread: the blocked copies of x (slot 0) and y (1), the primitives' scratchpad (2).
float* thread_buffer(int slot, std::size_t bytes) {
  thread_local std::vector<float> buffers[3];
  auto& b = buffers[slot];
  if (b.size() * sizeof(float) < bytes) b.resize((bytes + sizeof(float) - 1) / sizeof(float));
  return b.data();
}

// One band of the convolution (x and y: the full images)
void conv2d_band(const float* x, int h, int w, const ConvW& c, int stride, int pad, const Band& band, float* y) {
  const bool bf16 = c.w_bf16 != nullptr;
  void* const user_w = bf16 ? static_cast<void*>(const_cast<std::uint16_t*>(c.w_bf16)) : const_cast<float*>(c.w);
  const std::shared_ptr<const ConvPlan> plan =
      plan_for({c.in, c.out, c.kh, h, w, stride, pad, c.b != nullptr ? 1 : 0, bf16 ? 1 : 0, band.x_rows, band.pad_top,
                band.pad_bottom, band.y_rows});
  const ConvPlan& p = *plan;
  const dnnl::engine& engine = cpu_engine();
  thread_local dnnl::stream stream(cpu_engine());
  // w in the kernel's layout, made once per weight and layout (the layout depends on the shape's kernel)
  std::shared_ptr<const void> w_form;
  const memory::desc w_desc = p.pd.weights_desc();
  if (p.reorder_w) {
    w_form = c.prepared->get(p.weights_key, [&] {
      auto m = std::make_shared<memory>(w_desc, engine);
      memory user(p.w_oihw, engine, user_w);
      dnnl::stream s(engine);
      dnnl::reorder(user, *m).execute(s, user, *m);  // a reorder without attributes: its own scratchpad, if any
      s.wait();
      return std::static_pointer_cast<const void>(std::shared_ptr<const memory>(m));
    });
  }
  const memory weights = p.reorder_w ? *static_cast<const memory*>(w_form.get())
                                     : memory(p.w_oihw, engine, user_w);
  const int wo = (w + 2 * pad - c.kw) / stride + 1;
  float* const x_band = const_cast<float*>(x) + static_cast<std::ptrdiff_t>(band.x_first) * w;
  float* const y_band = y + static_cast<std::ptrdiff_t>(band.y_first) * wo;
  memory src_user(p.src_nchw, engine, x_band), dst_user(p.dst_nchw, engine, y_band);
  memory src = p.reorder_src ? memory(p.pd.src_desc(), engine, thread_buffer(0, p.pd.src_desc().get_size())) : src_user;
  memory dst = p.reorder_dst ? memory(p.pd.dst_desc(), engine, thread_buffer(1, p.pd.dst_desc().get_size())) : dst_user;
  float* const scratch = thread_buffer(2, p.scratchpad_bytes);  // one buffer for the three, used one after another
  auto scratchpad = [&](const memory::desc& d) { return memory(d, engine, scratch); };
  if (p.reorder_src)
    p.to_src.execute(stream, {{DNNL_ARG_FROM, src_user}, {DNNL_ARG_TO, src},
                              {DNNL_ARG_SCRATCHPAD, scratchpad(p.to_src_scratchpad)}});
  std::unordered_map<int, memory> args{{DNNL_ARG_SRC, src}, {DNNL_ARG_WEIGHTS, weights}, {DNNL_ARG_DST, dst},
                                       {DNNL_ARG_SCRATCHPAD, scratchpad(p.pd.scratchpad_desc())}};
  if (c.b != nullptr) args.emplace(DNNL_ARG_BIAS, memory(p.bias, engine, const_cast<float*>(c.b)));
  p.conv.execute(stream, args);
  if (p.reorder_dst)
    p.from_dst.execute(stream, {{DNNL_ARG_FROM, dst}, {DNNL_ARG_TO, dst_user},
                                {DNNL_ARG_SCRATCHPAD, scratchpad(p.from_dst_scratchpad)}});
  stream.wait();
}

}  // namespace

void conv2d_onednn(const float* x, int h, int w, const ConvW& c, int stride, int pad, float* y, int band_rows) {
  const int ho = (h + 2 * pad - c.kh) / stride + 1;
  const int rows = band_rows > 0 ? band_rows : conv_band_rows(c.in, c.out, c.kh, h, w, stride, pad);
  for (int y0 = 0; y0 < ho; y0 += rows)
    conv2d_band(x, h, w, c, stride, pad, band_of(h, c.kh, stride, pad, y0, std::min(rows, ho - y0)), y);
}

std::string conv2d_onednn_kernel(int in, int out, int k, int h, int w, int stride, int pad, bool bias, bool bf16) {
  const int ho = (h + 2 * pad - k) / stride + 1;
  const Band b = band_of(h, k, stride, pad, 0, std::min(ho, conv_band_rows(in, out, k, h, w, stride, pad)));
  return plan_for({in, out, k, h, w, stride, pad, bias ? 1 : 0, bf16 ? 1 : 0, b.x_rows, b.pad_top, b.pad_bottom,
                   b.y_rows})->pd.impl_info_str();
}

#else

void conv2d_onednn(const float*, int, int, const ConvW&, int, int, float*, int) {
  throw std::logic_error("conv2d_onednn: this build has no oneDNN (AFG_CPU_CONV=gemm)");
}

std::string conv2d_onednn_kernel(int, int, int, int, int, int, int, bool, bool) { return ""; }

#endif

}  // namespace afg::ref

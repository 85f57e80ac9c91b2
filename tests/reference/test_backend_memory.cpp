// The network's host edges (model/network.hpp, model/session.hpp) on a backend whose memory is not the host's, without a
// GPU: FenceBackend runs the CPU backend's ops on memory it maps itself and keeps that memory PROT_NONE outside its own
// calls, so any host read or write of an activation (a missed download / upload) faults; every op also checks that
// each activation pointer lies inside its allocations and that upload / download host pointers lie outside them.
//   golden_linear, golden_dpt, rules cut3r, ttt3r, afg-pose, ttt3r+memix (and a reset run), ttsa3r: the trace through
//   FenceBackend == the CPU trace, byte for byte (β from the backend's attention_mean sums, or for ttsa3r from q and k
//   downloaded per layer; S updated on the backend by gated_update except for ttt3r+memix / ttsa3r); probes on two
//   frames: every tensor recorded on host memory and bitwise the CPU's. full_result = false: S stays on the backend,
//   the big tensors are not downloaded, results bitwise the CPU's. A slow case (its own ctest entry) measures the transfers at CUT3R-512.
#include <doctest/doctest.h>
#include <sys/mman.h>
#include <unistd.h>

#include <fstream>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "golden.hpp"
#include "model/error.hpp"
#include "model/session.hpp"
#include "model/trace.hpp"

using namespace afg::ref;

namespace {

class FenceBackend final : public Backend {
 public:
  const char* name() const override { return "fence"; }
  bool host_memory() const override { return false; }

  BackendPtr<float> do_allocate(std::size_t count) const override {
    std::lock_guard<std::mutex> lock(m_);
    const std::size_t bytes = round_up(std::max<std::size_t>(count, 1) * sizeof(float));
    void* p = mmap(nullptr, bytes, PROT_NONE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);  // zero-filled on first access
    if (p == MAP_FAILED) throw std::runtime_error("fence: mmap failed");
    regions_[static_cast<float*>(p)] = Region{count, bytes};
    return BackendPtr<float>::adopt(static_cast<float*>(p));
  }
  void do_release(BackendPtr<float> p) const override {
    if (!p) return;
    std::lock_guard<std::mutex> lock(m_);
    const auto it = regions_.find(p.get());
    if (it == regions_.end()) fail("release of a pointer it did not allocate");
    munmap(p.get(), it->second.bytes);
    regions_.erase(it);
  }
  void do_upload(BackendPtr<float> dst, const float* host, std::size_t n) const override {
    Op op(*this, "upload");
    dev(dst, n, op), hst(host, n, op);
    cpu().upload(dst, host, n);
  }
  void do_download(float* host, BackendPtr<const float> src, std::size_t n) const override {
    Op op(*this, "download");
    dev(src, n, op), hst(host, n, op);
    downloaded_ += n;
    cpu().download(host, src, n);
  }
  void do_copy(BackendPtr<float> dst, BackendPtr<const float> src, std::size_t n) const override {
    Op op(*this, "copy");
    dev(dst, n, op), dev(src, n, op);
    cpu().copy(dst, src, n);
  }

  /// True when [p, p + n) lies in memory this backend handed out.
  bool owns(const float* p, std::size_t n) const {
    std::lock_guard<std::mutex> lock(m_);
    return owns_locked(p, n);
  }
  std::size_t ops() const { return ops_; }
  std::size_t downloaded() const { return downloaded_; }  ///< floats downloaded so far

 protected:
  // Each op: its tensors' memory checked (the extents the public op has checked against one another), then the CPU
  // backend's public op on it.
  void do_linear(BackendMatrix<const float> x, const LinearW& w, BackendMatrix<float> y, bool acc) const override {
    Op op(*this, "linear");
    dev(x.data(), x.span(), op), dev(y.data(), y.span(), op);
    cpu().linear(x, w, y, acc);
  }
  void do_layernorm(BackendMatrix<const float> x, const NormW& w, float eps, BackendMatrix<float> y) const override {
    Op op(*this, "layernorm");
    dev(x.data(), x.span(), op), dev(y.data(), y.span(), op);
    cpu().layernorm(x, w, eps, y);
  }
  void do_gelu(BackendPtr<float> x, std::size_t count) const override {
    Op op(*this, "gelu");
    dev(x, count, op);
    cpu().gelu(x, count);
  }
  void do_rope2d(BackendMatrix<float> x, int heads, const std::int64_t* pos, float base, bool fp16) const override {
    Op op(*this, "rope2d");
    dev(x.data(), x.span(), op);
    cpu().rope2d(x, heads, pos, base, fp16);
  }
  void do_attention(BackendMatrix<const float> q, BackendMatrix<const float> k, BackendMatrix<const float> v, int heads,
                    BackendMatrix<float> out) const override {
    Op op(*this, "attention");
    dev(q.data(), q.span(), op), dev(k.data(), k.span(), op), dev(v.data(), v.span(), op);
    dev(out.data(), out.span(), op);
    cpu().attention(q, k, v, heads, out);
  }
  void do_conv2d(BackendMaps<const float> x, const ConvW& c, int stride, int pad, BackendMaps<float> y) const override {
    Op op(*this, "conv2d");
    dev(x.data(), x.size(), op), dev(y.data(), y.size(), op);  // y [c.out, ho, wo]: checked by conv2d
    cpu().conv2d(x, c, stride, pad, y);
  }
  void do_conv_transpose2d(BackendMaps<const float> x, const ConvW& c, BackendMaps<float> y) const override {
    Op op(*this, "conv_transpose2d");
    dev(x.data(), x.size(), op), dev(y.data(), y.size(), op);
    cpu().conv_transpose2d(x, c, y);
  }
  void do_upsample2x(BackendMaps<const float> x, BackendMaps<float> y) const override {
    Op op(*this, "upsample2x");
    dev(x.data(), x.size(), op), dev(y.data(), y.size(), op);
    cpu().upsample2x(x, y);
  }
  void do_add(BackendPtr<float> x, BackendPtr<const float> y, std::size_t n) const override {
    Op op(*this, "add");
    dev(x, n, op), dev(y, n, op);
    cpu().add(x, y, n);
  }
  void do_add_row(BackendMatrix<float> x, BackendPtr<const float> v) const override {
    Op op(*this, "add_row");
    dev(x.data(), x.span(), op), dev(v, static_cast<std::size_t>(x.cols()), op);
    cpu().add_row(x, v);
  }
  void do_column_mean(BackendMatrix<const float> x, BackendPtr<float> mean) const override {
    Op op(*this, "column_mean");
    dev(x.data(), x.span(), op), dev(mean, static_cast<std::size_t>(x.cols()), op);
    cpu().column_mean(x, mean);
  }
  void do_silu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const override {
    Op op(*this, "silu");
    dev(x, n, op), dev(y, n, op);
    cpu().silu(x, y, n);
  }
  void do_modulate(BackendMatrix<float> x, BackendPtr<const float> shift,
                   BackendPtr<const float> scale) const override {
    Op op(*this, "modulate");
    const auto cols = static_cast<std::size_t>(x.cols());
    dev(x.data(), x.span(), op), dev(shift, cols, op), dev(scale, cols, op);
    cpu().modulate(x, shift, scale);
  }
  void do_relu(BackendPtr<const float> x, BackendPtr<float> y, std::size_t n) const override {
    Op op(*this, "relu");
    dev(x, n, op), dev(y, n, op);
    cpu().relu(x, y, n);
  }
  void do_transpose(BackendMatrix<const float> x, BackendMatrix<float> y) const override {
    Op op(*this, "transpose");
    dev(x.data(), x.span(), op), dev(y.data(), y.size(), op);  // y contiguous [cols, rows]: checked by transpose
    cpu().transpose(x, y);
  }
  void do_crop(BackendMaps<const float> x, BackendMaps<float> y) const override {
    Op op(*this, "crop");
    dev(x.data(), x.size(), op), dev(y.data(), y.size(), op);
    cpu().crop(x, y);
  }
  void do_unpatchify(BackendMatrix<const float> x, int patch, BackendMaps<float> y) const override {
    Op op(*this, "unpatchify");
    dev(x.data(), x.size(), op), dev(y.data(), y.size(), op);  // x contiguous, both gh·gw·c·p²: checked by unpatchify
    cpu().unpatchify(x, patch, y);
  }

  void do_attention_mean(BackendMatrix<const float> q, BackendMatrix<const float> k, int hd, BackendPtr<double> x,
                         bool accumulate) const override {
    Op op(*this, "attention_mean");
    dev(q.data(), q.span(), op), dev(k.data(), k.span(), op);
    dev(BackendPtr<const float>::adopt(reinterpret_cast<const float*>(x.get())), 2 * static_cast<std::size_t>(q.rows()),
        op);
    cpu().attention_mean(q, k, hd, x, accumulate);
  }

  bool do_all_finite(BackendMatrix<const float> a, BackendMatrix<const float> b) const override {
    Op op(*this, "all_finite");
    dev(a.data(), a.span(), op), dev(b.data(), b.span(), op);
    return cpu().all_finite(a, b);
  }
  afg::UpdateNorms do_gated_update(BackendMatrix<float> S, BackendMatrix<const float> S_hat,
                                   const float* G) const override {
    Op op(*this, "gated_update");
    dev(S.data(), S.span(), op), dev(S_hat.data(), S_hat.span(), op);
    hst(G, static_cast<std::size_t>(S.rows()), op);  // G: the rule's host values
    return cpu().gated_update(S, S_hat, G);
  }

 private:
  struct Region {
    std::size_t count, bytes;
  };
  /// One op: the memory is readable and writable for its duration only (no nesting: ops do not call ops).
  class Op {
   public:
    Op(const FenceBackend& b, const char* what) : b_(b), what_(what), lock_(b.m_) { b_.protect(PROT_READ | PROT_WRITE); }
    ~Op() { b_.protect(PROT_NONE); }
    const char* what() const { return what_; }

   private:
    const FenceBackend& b_;
    const char* what_;
    std::lock_guard<std::mutex> lock_;
  };
  static const Backend& cpu() { return cpu_backend(); }
  static std::size_t round_up(std::size_t b) {
    const auto page = static_cast<std::size_t>(sysconf(_SC_PAGESIZE));
    return (b + page - 1) / page * page;
  }
  [[noreturn]] static void fail(const std::string& what) { throw std::logic_error("fence backend: " + what); }
  bool owns_locked(const float* p, std::size_t n) const {
    auto it = regions_.upper_bound(p);
    if (it == regions_.begin()) return false;
    --it;
    return p >= it->first && p + n <= it->first + it->second.count;
  }
  void dev(BackendPtr<const float> p, std::size_t n, const Op& op) const {
    if (n != 0 && !owns_locked(p.get(), n)) fail(std::string(op.what()) + ": expected backend memory, got a host pointer");
    ++ops_;
  }
  void hst(const float* p, std::size_t n, const Op& op) const {
    if (n != 0 && owns_locked(p, 1)) fail(std::string(op.what()) + ": expected a host pointer, got backend memory");
    (void)n;
  }
  void protect(int prot) const {
    for (const auto& r : regions_)
      if (mprotect(r.first, r.second.bytes, prot) != 0) fail("mprotect failed");
  }
  mutable std::mutex m_;
  mutable std::map<float*, Region, std::less<>> regions_;
  mutable std::size_t ops_ = 0;
  mutable std::size_t downloaded_ = 0;
};

const FenceBackend& fence() {
  static const FenceBackend b;
  return b;
}

// Records every tap on the host, and refuses backend memory.
struct HostRecorder : Probe {
  std::map<std::string, std::vector<float>> seen;
  int backend_pointers = 0;
  void record(const std::string& name, const float* d, const std::vector<std::int64_t>& s) override {
    std::size_t n = 1;
    for (auto v : s) n *= static_cast<std::size_t>(v);
    if (fence().owns(d, 1)) ++backend_pointers;
    else seen[name].assign(d, d + n);
  }
};

void check_set(const std::string& set) {
  const std::string dir = afg::test::golden_dir(set);
  const auto on_cpu = Model::load(dir, cpu_backend());
  const auto on_fence = Model::load(dir, fence());
  const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
  std::ifstream f(dir + "/rules.json");
  REQUIRE(f.good());
  const auto rules = nlohmann::json::parse(f);
  const std::size_t ops_before = fence().ops();
  int runs = 0;
  // the host edges do not depend on the rule beyond these: full write, β from the observed attention, the MeMix
  // routing query (Decoded::routing), and a reset run (memory re-uploaded, overlap frame)
  // ttsa3r forms the patch logits itself: its q and k are downloaded per layer (the observer's host path); every other
  // rule hands the backend's mean-key sums over (one download of N doubles per frame)
  const char* kRules[] = {"cut3r", "ttt3r", "afg-pose", "ttt3r+memix", "ttsa3r"};
  std::map<std::string, std::size_t> downloaded;
  for (const char* key : kRules) {
    REQUIRE(rules.contains(key));
    for (int reset : {0, 2}) {
      if (reset != 0 && std::string(key) != "ttt3r+memix") continue;
      TraceOptions opt;
      opt.rule = rules[key].get<std::string>();
      opt.session.reset_interval = reset;
      INFO(set << " rule " << opt.rule << " reset " << reset);
      const std::size_t before = fence().downloaded();
      const auto a = run_trace(on_fence, inputs, opt).to_bytes();
      if (reset == 0) downloaded[key] = fence().downloaded() - before;
      const auto b = run_trace(on_cpu, inputs, opt).to_bytes();
      CHECK(a.size() == b.size());
      CHECK(a == b);
      ++runs;
    }
  }
  // the q and k that stayed on the backend: ttsa3r downloads them, ttt3r does not (same frames, same other edges)
  const ModelConfig& c = on_cpu->config();
  const std::size_t n_frames = input_frames(inputs).size(), C = static_cast<std::size_t>(c.dec_embed_dim);
  const std::size_t qk_per_frame = static_cast<std::size_t>(c.dec_depth) * C * static_cast<std::size_t>(c.state_size);
  CHECK(downloaded["ttsa3r"] >= downloaded["ttt3r"] + n_frames * qk_per_frame);  // at least q of every layer
  MESSAGE(set << ": floats downloaded per trace: ttt3r " << downloaded["ttt3r"] << ", ttsa3r " << downloaded["ttsa3r"]);
  CHECK(runs == 6);
  CHECK(fence().ops() > ops_before);  // the fence ran the network's ops
  // probes: two frames, every tap handed over on host memory, bitwise the CPU's
  HostRecorder rf, rc;
  Session sf(on_fence, "afg-pose"), sc(on_cpu, "afg-pose");
  sf.set_probe(&rf);
  sc.set_probe(&rc);
  const auto frames = input_frames(inputs);
  REQUIRE(frames.size() >= 2);
  for (std::size_t t = 0; t < 2; ++t) {  // frame 1 also runs inquire (frame 0 bypasses it)
    const auto img = inputs.f32(frames[t]);
    const FrameInput in{img.data, static_cast<int>(img.shape[1]), static_cast<int>(img.shape[2]), true};
    sf.step(in);
    sc.step(in);
  }
  CHECK(rf.backend_pointers == 0);
  CHECK(rc.seen.size() > 20);
  CHECK(rf.seen.size() == rc.seen.size());
  int equal = 0;
  for (const auto& tap : rc.seen) {
    const auto& name = tap.first;  // not a structured binding (Clang 14 cannot capture one in INFO's lambda)
    const auto& v = tap.second;
    INFO(set << " tap " << name);
    const auto it = rf.seen.find(name);
    REQUIRE(it != rf.seen.end());
    CHECK(it->second == v);
    equal += it->second == v;
  }
  MESSAGE(set << ": " << runs << " traces byte-identical through the fence backend, " << equal << " probe taps equal");
}

}  // namespace

TEST_CASE("fence backend: a host access to its memory faults, pointers are checked") {
  BackendBuffer b;
  BackendPtr<float> p = b.ensure(fence(), 4);
  const float host[4] = {1, 2, 3, 4};
  fence().upload(p, host, 4);
  float back[4] = {};
  fence().download(back, p, 4);
  CHECK(back[3] == 4.0f);
  CHECK(fence().owns(p.get(), 4));
  CHECK_FALSE(fence().owns(p.get(), 5));
  CHECK_FALSE(fence().owns(host, 1));
  // host memory is backend memory only on a host-memory backend
  CHECK_THROWS_AS(host_as_backend(fence(), back), ModelError);
  CHECK_THROWS_AS(backend_as_host(fence(), p), ModelError);
  CHECK(backend_as_host(cpu_backend(), host_as_backend(cpu_backend(), back)) == back);
  // the types refuse both mix-ups at compile time; minted by hand, the fence still catches them at run time
  CHECK_THROWS_AS(fence().add(BackendPtr<float>::adopt(back), p, 4), std::logic_error);  // host memory as the backend's
  CHECK_THROWS_AS(fence().upload(p, (p + 1).get(), 2), std::logic_error);  // backend memory where a host pointer belongs
  std::vector<float> scratch;
  const float* view = host_view(fence(), p, 4, scratch);
  CHECK(view == scratch.data());  // a download into the scratch
  CHECK(scratch[0] == 1.0f);
}

TEST_CASE("host edges: golden_linear through a backend whose memory is not the host's") { check_set("golden_linear"); }

TEST_CASE("full_result = false on a device backend: S stays there, the big tensors are not downloaded, results equal") {
  const std::string dir = afg::test::golden_dir("golden_linear");
  const auto on_cpu = Model::load(dir, cpu_backend());
  const auto on_fence = Model::load(dir, fence());
  const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
  const auto frames = input_frames(inputs);
  const ModelConfig& c = on_cpu->config();
  const std::size_t ND = static_cast<std::size_t>(c.state_size) * c.dec_embed_dim;
  for (const std::string rule : {"ttt3r", "afg-pose", "ttt3r+memix"}) {  // memix reads Ŝ: its S update stays on the host
    INFO(rule);
    SessionOptions lean_opt;
    lean_opt.full_result = false;
    Session full(on_fence, rule), lean(on_fence, rule, lean_opt), cpu(on_cpu, rule, lean_opt);
    std::size_t full_floats = 0, lean_floats = 0;
    for (const auto& name : frames) {
      const auto img = inputs.f32(name);
      const FrameInput in{img.data, static_cast<int>(img.shape[1]), static_cast<int>(img.shape[2]), true};
      std::size_t before = fence().downloaded();
      const FrameResult& a = full.step(in);
      full_floats += fence().downloaded() - before;
      before = fence().downloaded();
      const FrameResult& b = lean.step(in);
      lean_floats += fence().downloaded() - before;
      const FrameResult& r = cpu.step(in);
      CHECK(a.out.pts3d_self == r.out.pts3d_self);
      CHECK(b.out.pts3d_self == r.out.pts3d_self);
      CHECK(b.camera_to_world == r.camera_to_world);
      CHECK(b.gate == r.gate);
      CHECK(b.report.update_norm == r.report.update_norm);
      CHECK(b.state_after.empty());  // left empty, not stale
      CHECK(b.mem_after.empty());
      CHECK(a.state_after == r.state_after);  // the CPU backend fills them either way
    }
    CHECK(lean.state() == cpu.state());  // downloaded on demand when the device's copy is newer
    CHECK(lean.memory() == cpu.memory());
    CHECK(full.state() == cpu.state());
    // per frame at least Ŝ and S after (and for S on the device, no Ŝ at all) fewer floats
    CHECK(lean_floats + frames.size() * ND <= full_floats);
    MESSAGE("golden_linear " << rule << ": floats downloaded over " << frames.size() << " frames: full_result "
                             << full_floats << ", lean " << lean_floats);
  }
}
TEST_CASE("host edges: golden_dpt through a backend whose memory is not the host's") { check_set("golden_dpt"); }

// The transfer volume at CUT3R-512 size (512x384, random weights; ~6 min on two cores): its own ctest entry,
// reference.test_backend_memory_cut3r512, which runs with AFG_SLOW_TESTS=1 set and is reported skipped otherwise.
TEST_CASE("transfers per frame at CUT3R-512 size") {
  const auto model = Model::random("cut3r-512", 7, fence());
  const int h = 384, w = 512;
  std::vector<float> img(3 * static_cast<std::size_t>(h) * w);
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = static_cast<float>((i * 2654435761u) % 1000) / 500.0f - 1.0f;
  for (const bool full : {true, false})
    for (const char* rule : {"ttt3r", "ttsa3r"}) {
      SessionOptions opt;
      opt.full_result = full;
      Session s(model, rule, opt);
      s.step({img.data(), h, w, true});  // frame 0 (bypass)
      const std::size_t before = fence().downloaded();
      s.step({img.data(), h, w, true});
      const std::size_t floats = fence().downloaded() - before;
      MESSAGE("CUT3R-512 " << std::string(rule) << std::string(full ? " full_result" : " lean") << ": " << floats << " floats ("
                           << floats * 4 / 1e6 << " MB) downloaded in frame 1");
      CHECK(floats > 0);
    }
}

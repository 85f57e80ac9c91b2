// The bf16 CPU mode's accuracy against fp32, per tensor (model/frame_diff.hpp): the two golden models on their
// inputs, and CUT3R-512 with seeded random weights on a few synthetic 512x384 frames; each at the bf16 precision
// (--device cpu-bf16: every Linear and Conv and attention's Q·Kᵀ and P·V in bf16) and at bf16_fp32_attention (those
// two products in fp32). Prints a
// markdown report; bench/model/run-bf16-accuracy writes it to bench/results/<cpu>/bf16_accuracy.md.
//   afg_bf16_accuracy GOLDEN_DATA_DIR [--frames N] [--rule SPEC] [--no-cut3r512]
#include <omp.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "model/cpu_backend.hpp"
#include "model/cpu_bf16.hpp"
#include "model/frame_diff.hpp"
#include "model/trace.hpp"
#include "synthetic_frame.hpp"

using namespace afg::ref;

namespace {

std::string cpu_name() {
  std::ifstream f("/proc/cpuinfo");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
  return "unknown CPU";
}


struct Row {
  std::string set, precision;
  std::vector<TensorDiff> worst;
};

const CpuPrecision kPrecisions[] = {CpuPrecision::bf16, CpuPrecision::bf16_fp32_attention};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: %s GOLDEN_DATA_DIR [--frames N] [--rule SPEC] [--no-cut3r512]\n", argv[0]);
    return 2;
  }
  const std::string data = argv[1];
  int frames = 3;
  std::string rule = "afg-pose";
  bool big = true;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--frames" && i + 1 < argc) frames = std::atoi(argv[++i]);
    else if (a == "--rule" && i + 1 < argc) rule = argv[++i];
    else if (a == "--no-cut3r512") big = false;
    else {
      std::fprintf(stderr, "unknown argument '%s'\n", a.c_str());
      return 2;
    }
  }
  const std::string missing = cpu_bf16_missing();
  if (!missing.empty()) {
    std::fprintf(stderr, "afg_bf16_accuracy: %s\n", missing.c_str());
    return 1;
  }
  const ConvMethod conv = default_conv_method();
  std::vector<Row> rows;
  for (const char* set : {"golden_linear", "golden_dpt"}) {
    const std::string dir = data + "/" + set;
    const SafeTensors inputs = SafeTensors::open(dir + "/inputs.safetensors");
    std::vector<FrameInput> in;
    for (const auto& name : input_frames(inputs)) {
      const auto img = inputs.f32(name);
      in.push_back({img.data, static_cast<int>(img.shape[1]), static_cast<int>(img.shape[2]), true});
    }
    const auto fp32 = Model::load(dir, cpu_backend(conv, CpuPrecision::fp32));
    for (CpuPrecision p : kPrecisions)
      rows.push_back({std::string(set) + " (" + std::to_string(in.size()) + " frames)", to_string(p),
                      stream_diff(Model::load(dir, cpu_backend(conv, p)), fp32, rule, in)});
  }
  if (big) {
    std::vector<std::vector<float>> imgs;
    std::vector<FrameInput> in;
    for (int t = 0; t < frames; ++t) imgs.push_back(afg::bench::synthetic_frame(t, 384, 512));
    for (auto& i : imgs) in.push_back({i.data(), 384, 512, true});
    for (CpuPrecision p : kPrecisions) {
      // one model at a time: CUT3R-512's fp32 and bf16 weights together are 4.8 GB
      std::vector<TensorDiff> worst;
      {
        const auto fp32 = Model::random("cut3r-512", 2024, cpu_backend(conv, CpuPrecision::fp32));
        const auto low = Model::random("cut3r-512", 2024, cpu_backend(conv, p));
        worst = stream_diff(low, fp32, rule, in);
      }
      rows.push_back({"cut3r-512 random (" + std::to_string(frames) + " frames, 512x384)", to_string(p), worst});
    }
  }
  std::printf("# bf16 CPU mode: per-tensor error against fp32\n\n");
  std::printf("Measured by `afg_bf16_accuracy tests/data --frames %d --rule %s%s` on %s, %d OpenMP threads; oneDNN's "
              "bf16 GEMM kernel at 768x3072x1024: %s.\n\n",
              frames, rule.c_str(), big ? "" : " --no-cut3r512", cpu_name().c_str(), omp_get_max_threads(),
              gemm_bf16_kernel({768, 3072, 1024}).c_str());
  std::printf("Each cell: the worst over the stream's frames of max|a − b| / max(1, max|b|) (the golden parity's measure), "
              "and in brackets ‖a − b‖₂ / ‖b‖₂; b the fp32 run of the same model on the same frames. bf16: every Linear, "
              "Conv and ConvTranspose and attention's Q·Kᵀ and P·V in bf16 × bf16 with fp32 sums (`--device cpu-bf16`); "
              "bf16_fp32_attention: attention's two products in fp32 (not a device: measured to choose).\n\n");
  std::printf("| set | precision |");
  for (const auto& d : rows.front().worst) std::printf(" %s |", d.name.c_str());
  std::printf("\n|---|---|");
  for (std::size_t i = 0; i < rows.front().worst.size(); ++i) std::printf("---|");
  std::printf("\n");
  for (const Row& r : rows) {
    std::printf("| %s | %s |", r.set.c_str(), r.precision.c_str());
    for (const auto& d : r.worst) std::printf(" %.2g (%.2g) |", d.rel_max, d.rel_l2);
    std::printf("\n");
  }
  return 0;
}

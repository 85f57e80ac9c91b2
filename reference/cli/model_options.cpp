#include <omp.h>

#include <CLI/CLI.hpp>

#include "cli/commands.hpp"
#include "model/error.hpp"
#include "model/session.hpp"

namespace afg::cli {

void add_model_options(CLI::App& cmd, ModelOptions& opt) {
  auto* dir = cmd.add_option("--model", opt.dir, "model folder with config.json and weights.safetensors");
  auto* rnd = cmd.add_option("--random", opt.random, "random-weight model instead: tiny, tiny-dpt, cut3r-224, cut3r-512")
                  ->check(CLI::IsMember({"tiny", "tiny-dpt", "cut3r-224", "cut3r-512"}));
  dir->excludes(rnd);
  cmd.add_option("--seed", opt.seed, "seed of the random weights (with --random)")->needs(rnd);
  cmd.add_option("--threads", opt.threads, "OpenMP threads (0: default)")->check(CLI::NonNegativeNumber);
  cmd.add_option("--device", opt.device,
                 "backend: cpu (fp32), cpu-bf16 (weights held in bf16, GEMMs, attention products and convolutions bf16 x bf16 with fp32 "
                 "accumulation, the rest fp32; a CPU with AVX512_BF16), or cuda (fp32; cuda-tf32 / cuda-fp16 / "
                 "cuda-bf16: GEMMs in that precision, fp32 accumulation; builds with AFG_ENABLE_CUDA, a machine with a GPU)")
      ->check(CLI::IsMember({"cpu", "cpu-bf16", "cuda", "cuda-tf32", "cuda-fp16", "cuda-bf16"}))
      ->capture_default_str();
}

std::shared_ptr<const afg::ref::Model> load_model(const ModelOptions& opt) {
  if (opt.threads > 0) omp_set_num_threads(opt.threads);
  const afg::ref::Backend& backend = afg::ref::backend_named(opt.device);
  if (!opt.random.empty()) return afg::ref::Model::random(opt.random, opt.seed, backend);
  if (opt.dir.empty()) throw afg::ref::ModelError("expected --model DIR or --random PRESET");
  return afg::ref::Model::load(opt.dir, backend);
}

}  // namespace afg::cli

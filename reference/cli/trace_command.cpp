// `afg trace`: runs a rule over the frames of an inputs.safetensors file and writes the trace (model/trace.hpp).
#include <CLI/CLI.hpp>
#include <iostream>

#include "cli/commands.hpp"
#include "model/trace.hpp"

namespace afg::cli {

void add_trace_command(CLI::App& app) {
  struct Options {
    ModelOptions model;
    std::string inputs, out, rule = "cut3r";
    int reset_interval = 0;
    bool no_pixels = false;
  };
  auto opt = std::make_shared<Options>();
  CLI::App* cmd = app.add_subcommand("trace", "run a gate rule over inputs.safetensors and write a golden-style trace");
  add_model_options(*cmd, opt->model);
  cmd->add_option("--inputs", opt->inputs, "safetensors file with frameTTT.img [3, H, W] tensors")->required();
  cmd->add_option("--rule", opt->rule, "rule spec (docs/gate-rules.md), e.g. cut3r, ttt3r, afg-pose:tau=1.25");
  cmd->add_option("--out", opt->out, "output trace.safetensors")->required();
  cmd->add_option("--reset-interval", opt->reset_interval, "reset state and memory after every R frames (0: never)")
      ->check(CLI::NonNegativeNumber);
  cmd->add_flag("--no-pixels", opt->no_pixels, "omit the per-pixel out.* maps");
  cmd->callback([opt]() {
    try {
      auto model = load_model(opt->model);
      const auto inputs = afg::ref::SafeTensors::open(opt->inputs);
      afg::ref::TraceOptions to;
      to.rule = opt->rule;
      to.session.reset_interval = opt->reset_interval;
      to.per_pixel = !opt->no_pixels;
      const auto trace = afg::ref::run_trace(model, inputs, to);
      trace.write(opt->out);
      std::cout << "wrote " << opt->out << " (" << trace.size() << " tensors)\n";
    } catch (const std::exception& e) {
      throw CLI::RuntimeError(std::string("afg trace: ") + e.what(), 1);
    }
  });
}

}  // namespace afg::cli

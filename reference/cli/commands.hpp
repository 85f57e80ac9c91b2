// Subcommands of the `afg` tool: each lives in its own file and registers itself on the app with one call.
//   afg trace --model DIR | --random tiny|tiny-dpt|cut3r-224|cut3r-512 [--seed S]
//             --inputs inputs.safetensors --rule SPEC --out trace.safetensors [--reset-interval R] [--no-pixels]
// Exit codes: 0 success, 2 usage error, 1 runtime error (one-line message on stderr).
#pragma once

#include <cstdint>
#include <memory>
#include <string>

namespace CLI {
class App;
}

namespace afg::ref {
class Backend;
class Model;
}

namespace afg::cli {

void add_trace_command(CLI::App& app);
void add_info_command(CLI::App& app);  // afg info --model DIR (info_command.cpp)
void add_view_command(CLI::App& app);  // afg view RUN_DIR [--max-points N] (view_command.cpp, run_view.hpp)

// The model options shared by the commands that run the network: --model DIR or --random PRESET --seed S.
struct ModelOptions {
  std::string dir;
  std::string random;
  std::uint64_t seed = 0;
  int threads = 0;  // 0: OpenMP default
  std::string device = "cpu";  // cpu | cuda (model/backend.hpp backend_named)
};
void add_model_options(CLI::App& cmd, ModelOptions& opt);
// The model on `backend` (null: the one --device names); throws afg::ref::ModelError.
std::shared_ptr<const afg::ref::Model> load_model(const ModelOptions& opt);

}  // namespace afg::cli

// `afg view RUN_DIR`: writes RUN_DIR/view.html, the self-contained page of a run (run_view.hpp).
#include <CLI/CLI.hpp>
#include <iostream>
#include <memory>

#include "cli/commands.hpp"
#include "cli/run_view.hpp"

namespace afg::cli {

void add_view_command(CLI::App& app) {
  struct Options {
    std::string dir;
    ViewOptions view;
  };
  auto opt = std::make_shared<Options>();
  CLI::App* cmd = app.add_subcommand("view", "write RUN_DIR/view.html: the point cloud, cameras and α/β curves of a run");
  cmd->add_option("RUN_DIR", opt->dir, "output folder of `afg run`")->required();
  cmd->add_option("--max-points", opt->view.max_points, "the page shows at most N points of points.ply (0: all)")
      ->capture_default_str();
  cmd->add_option("--three-js", opt->view.three_js_dir, "three.js folder (Debian's libjs-three), inlined into the page")
      ->capture_default_str();
  cmd->footer(
      "The page needs no server and loads nothing from the network: open it in a browser.\n"
      "`afg run` writes the same view.html at the end of a run.\n"
      "Example:\n"
      "  afg run --model models/cut3r-small --input synthetic:room,frames=60,size=128x96 --out out/run\n"
      "  afg view out/run --max-points 100000");
  cmd->callback([opt]() {
    try {
      std::cout << "afg view: wrote " << write_run_view(opt->dir, opt->view) << "\n";
    } catch (const std::exception& e) {
      throw CLI::RuntimeError(std::string("afg view: ") + e.what(), 1);
    }
  });
}

}  // namespace afg::cli

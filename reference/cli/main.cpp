// The `afg` command-line tool. Each subcommand registers itself here with one line.
#include <CLI/CLI.hpp>
#include <iostream>

#include "cli/commands.hpp"
#ifdef AFG_CLI_HAS_EVAL
#include "cli/stream_commands.hpp"
#include "cli/eval_command.hpp"
#endif

int main(int argc, char** argv) {
  CLI::App app{"afg: Adaptive Frame Gating for streaming 3D reconstruction (CUT3R / TTT3R reference port)", "afg"};
  app.require_subcommand(1);
  afg::cli::add_trace_command(app);
  afg::cli::add_info_command(app);
#ifdef AFG_CLI_HAS_EVAL
  afg::cli::add_eval_command(app);
  afg::cli::add_run_command(app);
  afg::cli::add_probe_command(app);
  afg::cli::add_view_command(app);
  afg::cli::add_query_command(app);
#endif
  try {
    app.parse(argc, argv);
  } catch (const CLI::RuntimeError& e) {
    std::cerr << e.what() << "\n";
    return e.get_exit_code();
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? 0 : 2;
  } catch (const std::exception& e) {
    std::cerr << "afg: " << e.what() << "\n";
    return 1;
  }
  return 0;
}

// `afg eval traj` and `afg eval depth`: trajectory and depth metrics from files.
//
//   afg eval traj --gt F --est F [--format tum|kitti] [--align sim3|se3|none] [--max-diff 0.02] [--delta 1] [--json]
//     prints one "name: value" line per figure (ate_rmse, ate_mean, ate_median, ate_max, rpe_trans_rmse, ...,
//     rpe_rot_rmse_deg, ...) or, with --json, one flat JSON object with the same keys.
//   afg eval depth --gt DIR --pred DIR [--align metric|median|scale-shift] [--gt-scale 1000] [--pred-scale 1000]
//                  [--max-depth 0] [--json]
//     pairs the .png (16-bit, units per metre = scale) / .npy (float metres) files of both folders in natural order.
// Exit codes: 0 success, 2 usage error (CLI11 parse/validation errors), 1 runtime error (one-line message on
// stderr naming the file and the fault).
#pragma once

#include <iosfwd>
#include <string>
#include <vector>

namespace CLI {
class App;
}

namespace afg::cli {

// Registers `eval` with its `traj` and `depth` subcommands on app. Results go to out; a runtime fault throws
// CLI::RuntimeError(one-line message, 1) out of app.parse (err is unused, kept for symmetry).
void add_eval_command(CLI::App& app);
void add_eval_command(CLI::App& app, std::ostream& out, std::ostream& err);

// Parses args (without the program name) with app and runs the selected callbacks; maps the outcome to the exit
// codes above (help/version → 0 printed to out, parse errors → 2 printed to err, CLI::RuntimeError → its message on err and its code).
int run_cli(CLI::App& app, const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

}  // namespace afg::cli

// `afg run` and `afg probe`: the streaming runner and the paper's redundancy-injection probe.
//   afg run   --model DIR | --random PRESET  --input PATH --rule SPEC [--size 512|224|N] [--reset-interval R]
//             [--stride N] [--max-frames N] --out DIR
//   afg probe --model DIR | --random PRESET  --input PATH [--rule SPEC]... [--copies M] --out DIR
//   afg query --model DIR | --random PRESET  --input PATH [--camera first|frame:N|gt:N|pose:...]... --at T,..|--every K
//             [--focal F] --out DIR
// PATH: an image folder, a TUM RGB-D folder, a KITTI sequence folder or synthetic:room,... (eval/frame_source.hpp).
// Exit codes: 0 success, 2 usage error, 1 runtime error (outputs written so far stay valid), 130 interrupted.
#pragma once

namespace CLI {
class App;
}

namespace afg::cli {

void add_run_command(CLI::App& app);
void add_probe_command(CLI::App& app);
void add_query_command(CLI::App& app);

}  // namespace afg::cli

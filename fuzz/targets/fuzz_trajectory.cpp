// Fuzz target: the TUM trajectory, KITTI poses and TUM list (rgb.txt) readers of reference/eval/trajectory.hpp.
// The first byte picks the reader; the rest is the file.
#include <cmath>
#include <cstdint>

#include "eval/error.hpp"
#include "eval/trajectory.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const int which = data[0] % 3;
  const auto& path = afg::fuzz::scratch_file(data + 1, size - 1, ".txt");
  try {
    if (which == 2) {
      const auto list = afg::eval::read_tum_list(path);
      for (const auto& e : list)
        if (!std::isfinite(e.timestamp) || e.file.empty()) __builtin_trap();
    } else {
      const auto t = which == 0 ? afg::eval::read_tum(path) : afg::eval::read_kitti(path);
      for (const auto& p : t)
        if (!p.rotation.allFinite() || !p.translation.allFinite() || !std::isfinite(p.timestamp)) __builtin_trap();
    }
  } catch (const afg::eval::Error&) {
  }
  return 0;
}

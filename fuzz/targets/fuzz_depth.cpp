// Fuzz target: the depth readers of `afg eval depth` (afg::eval::read_npy, read_depth_png16). The first byte picks
// the reader; the rest is the file.
#include <cmath>
#include <cstdint>

#include "eval/depth_io.hpp"
#include "eval/error.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const bool npy = data[0] % 2 == 0;
  const auto& path = afg::fuzz::scratch_file(data + 1, size - 1, npy ? ".npy" : ".png");
  try {
    const auto d = npy ? afg::eval::read_npy(path) : afg::eval::read_depth_png16(path);
    if (d.width < 0 || d.height < 0) __builtin_trap();
    if (d.data.size() != static_cast<std::size_t>(d.width) * static_cast<std::size_t>(d.height)) __builtin_trap();
  } catch (const afg::eval::Error&) {
  }
  return 0;
}

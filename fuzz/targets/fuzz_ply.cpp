// Fuzz target: the binary PLY reader (afg::eval::read_ply).
#include <cstdint>

#include "eval/error.hpp"
#include "eval/ply.hpp"
#include "fuzz_common.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const auto& path = afg::fuzz::scratch_file(data, size, ".ply");
  try {
    const auto cloud = afg::eval::read_ply(path);
    if (cloud.xyz.size() != cloud.rgb.size()) __builtin_trap();
  } catch (const afg::eval::Error&) {
  }
  return 0;
}

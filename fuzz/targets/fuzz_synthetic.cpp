// Fuzz target: the synthetic-scene spec of `afg run --input synthetic:...` (afg::eval::parse_synthetic_spec).
// Property: an accepted spec's canonical form parses to the same canonical form.
#include <cstdint>
#include <string>

#include "eval/error.hpp"
#include "eval/synthetic.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size > 4096) return 0;
  const std::string spec = "synthetic:" + std::string(reinterpret_cast<const char*>(data), size);
  std::string canonical;
  try {
    canonical = afg::eval::to_string(afg::eval::parse_synthetic_spec(spec));
  } catch (const afg::eval::Error&) {
    return 0;
  }
  if (afg::eval::to_string(afg::eval::parse_synthetic_spec(canonical)) != canonical) __builtin_trap();
  return 0;
}

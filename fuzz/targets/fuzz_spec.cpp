// Fuzz target: the rule-spec parser and factory (afg::parse_spec, afg::make_rule). Properties: a bad spec throws
// afg::Error (never anything else); an accepted spec builds a rule for float and double, and its canonical spec()
// parses again to a rule with the same spec() (round trip).
#include <afg/afg.hpp>
#include <cstdint>
#include <string>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size > 4096) return 0;
  const std::string spec(reinterpret_cast<const char*>(data), size);
  std::string canonical;
  try {
    const auto rule = afg::make_rule<float>(spec);
    canonical = rule.spec();
  } catch (const afg::Error&) {
    return 0;
  }
  // Accepted: the canonical form must round-trip and build for double too.
  const auto again = afg::make_rule<float>(canonical);
  if (again.spec() != canonical) __builtin_trap();
  const auto d = afg::make_rule<double>(spec);
  if (d.spec() != canonical) __builtin_trap();
  return 0;
}

// Fuzz target: config.json (afg::ref::ModelConfig::from_json_text). An accepted config must satisfy validate()
// and give sane derived sizes.
#include <cstdint>
#include <string>

#include "model/config.hpp"
#include "model/error.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const auto c = afg::ref::ModelConfig::from_json_text(text, "fuzz/config.json");
    c.validate();  // an accepted config passes its own checks
    if (c.enc_head_dim() <= 0 || c.dec_head_dim() <= 0 || c.state_head_dim() <= 0) __builtin_trap();
    if (c.state_pos_width() <= 0) __builtin_trap();
  } catch (const afg::ref::ModelError&) {
  }
  return 0;
}

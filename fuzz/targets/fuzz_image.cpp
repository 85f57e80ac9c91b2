// Fuzz target: the image loader (PNG/JPEG/BMP through stb, afg::eval::decode_image) and the CUT3R crop planner
// on whatever size came out. Headers declaring more than 2^22 pixels are skipped: the loader accepts up to
// kMaxImagePixels = 2^27 and decodes them in time proportional to the pixel count whatever the file size (stb
// fills missing entropy data with zeros), so a 519-byte JPEG of 65286x251 takes ~2 s; that is a known, bounded
// cost, not a finding.
#include <cstdint>
#include <string>

#include "eval/error.hpp"
#include "eval/image.hpp"
#include "eval/stb_bridge.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  afg::eval::detail::DecodeInfo info;
  std::string why;
  if (afg::eval::detail::stb_info(data, size, info, why) &&
      static_cast<std::size_t>(info.width) * static_cast<std::size_t>(info.height) > (std::size_t{1} << 22))
    return 0;
  try {
    const auto img = afg::eval::decode_image(data, size, "fuzz.png");
    if (img.width <= 0 || img.height <= 0) __builtin_trap();
    if (img.rgb.size() != static_cast<std::size_t>(img.width) * img.height * 3) __builtin_trap();
    for (int s : {512, 224}) {
      try {
        const auto plan = afg::eval::plan_preprocess(img.width, img.height, {s, false});
        if (plan.width <= 0 || plan.height <= 0 || plan.width % 16 != 0 || plan.height % 16 != 0) __builtin_trap();
      } catch (const afg::eval::Error&) {
      }
    }
  } catch (const afg::eval::Error&) {
  }
  return 0;
}

// Fuzz target: the image loader (PNG/JPEG/BMP through stb, afg::eval::decode_image) and the CUT3R crop planner
// on whatever size came out.
#include <cstdint>

#include "eval/error.hpp"
#include "eval/image.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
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

// A synthetic frame for the model's benchmarks: smooth stripes, different per t, [3, H, W] in [-1, 1]:
//   img[c, y, x] = sin(0.021 x (c + 1) + 0.013 y + 0.4 t) · cos(0.017 y − 0.2 t)
#pragma once

#include <cmath>
#include <cstddef>
#include <vector>

namespace afg::bench {

inline std::vector<float> synthetic_frame(int t, int height, int width) {
  std::vector<float> img(3 * static_cast<std::size_t>(height) * width);
  for (int c = 0; c < 3; ++c)
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x)
        img[(static_cast<std::size_t>(c) * height + y) * width + x] =
            std::sin(0.021f * x * (c + 1) + 0.013f * y + 0.4f * t) * std::cos(0.017f * y - 0.2f * t);
  return img;
}

}  // namespace afg::bench

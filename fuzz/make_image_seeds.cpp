// Writes the image seed corpus (fuzz/corpus/image) with stb_image_write:
//   g++ -O1 -o /tmp/make_image_seeds fuzz/make_image_seeds.cpp && /tmp/make_image_seeds fuzz/corpus/image
#define STB_IMAGE_WRITE_IMPLEMENTATION
#include <stb/stb_image_write.h>

#include <string>
#include <vector>

int main(int argc, char** argv) {
  const std::string dir = argc > 1 ? argv[1] : ".";
  for (int comp : {1, 3, 4}) {
    const int w = 7, h = 5;
    std::vector<unsigned char> px(static_cast<std::size_t>(w) * h * comp);
    for (std::size_t i = 0; i < px.size(); ++i) px[i] = static_cast<unsigned char>(i * 37 + comp * 11);
    const std::string base = dir + "/c" + std::to_string(comp);
    stbi_write_png((base + ".png").c_str(), w, h, comp, px.data(), w * comp);
    stbi_write_bmp((base + ".bmp").c_str(), w, h, comp, px.data());
    if (comp != 4) stbi_write_jpg((base + ".jpg").c_str(), w, h, comp, px.data(), 75);
  }
  return 0;
}

// The streaming Session holds its memory flat: peak and current RSS after 2,000 frames within 1% of their values
// after frame 100 (tiny random model, 8 synthetic images in turn). A process-wide measurement, so it lives with the
// hardening tests, in its own process. Under AddressSanitizer (whose quarantine of freed blocks grows the RSS by
// design) it reports a skip (exit 77), not a pass.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "model/session.hpp"

namespace {

// VmHWM / VmRSS of this process in kB (Linux); -1 if /proc/self/status does not say.
long status_kb(const char* key) {
  std::ifstream f("/proc/self/status");
  std::string line;
  const std::string k = std::string(key) + ":";
  while (std::getline(f, line))
    if (line.rfind(k, 0) == 0) return std::stol(line.substr(k.size()));
  return -1;
}

// Frame t of 8: a smooth pattern over the [3, h, w] floats, shifted with t.
std::vector<float> frame_image(int h, int w, int t) {
  std::vector<float> img(3 * static_cast<std::size_t>(h) * w);
  for (std::size_t i = 0; i < img.size(); ++i)
    img[i] = std::sin(0.37f * float(i % std::size_t(w)) + 0.21f * float(i / std::size_t(w)) + 0.9f * float(t));
  return img;
}

}  // namespace

TEST_CASE("session: constant memory over 2,000 frames (tiny random model)") {
#if defined(__SANITIZE_ADDRESS__)
  std::printf("SKIP: AddressSanitizer's quarantine grows the RSS by design; the memory bound is not measurable here\n");
  std::exit(77);
#endif
  if (status_kb("VmHWM") < 0) {
    std::printf("SKIP: /proc/self/status has no VmHWM (not Linux?)\n");
    std::exit(77);
  }
  auto model = afg::ref::Model::random("tiny", 3);
  afg::ref::Session s(model, "afg-pose");
  const int h = 24, w = 40;
  std::vector<std::vector<float>> images;
  for (int t = 0; t < 8; ++t) images.push_back(frame_image(h, w, t));
  long peak100 = 0, rss100 = 0;
  for (int t = 0; t < 2000; ++t) {
    const afg::ref::FrameResult& r = s.step({images[t % 8].data(), h, w, true});
    REQUIRE(std::isfinite(r.out.pts3d_self[0]));
    if (t + 1 == 100) {
      peak100 = status_kb("VmHWM");
      rss100 = status_kb("VmRSS");
    }
  }
  const long peak2000 = status_kb("VmHWM"), rss2000 = status_kb("VmRSS");
  MESSAGE("peak RSS after frame 100: " << peak100 << " kB, after frame 2000: " << peak2000 << " kB (RSS " << rss100
                                       << " -> " << rss2000 << " kB)");
  CHECK(std::fabs(double(peak2000 - peak100)) <= 0.01 * double(peak100));
  CHECK(std::fabs(double(rss2000 - rss100)) <= 0.01 * double(rss100));
}

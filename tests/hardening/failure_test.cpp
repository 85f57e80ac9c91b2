// Failure behaviour of the streaming session: a frame with NaN/Inf pixels is rejected with an exception that says
// what is wrong, and the session is left as it was (stepping on with good frames gives bitwise what a session that
// never saw the bad frame gives: no poisoned state, memory or gate history). Also: a model folder with truncated
// or missing weights fails to load with the file named.
#include <doctest/doctest.h>

#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

#include "model/error.hpp"
#include "model/session.hpp"

using namespace afg::ref;
namespace fs = std::filesystem;

namespace {

const std::string kSet = std::string(AFG_TEST_DATA_DIR) + "/golden_linear";
constexpr int kH = 24, kW = 40;

std::vector<float> image(int t) {
  std::vector<float> img(3 * kH * kW);
  for (std::size_t i = 0; i < img.size(); ++i)
    img[i] = std::sin(0.37f * static_cast<float>(i % 977) + 0.9f * static_cast<float>(t));
  return img;
}

bool same(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

// Runs good frames 0..4 through `rule`, inserting `bad` (rejected) before frame `at`; checks every frame after it
// against a session that never saw the bad frame.
void check_rejected_and_unpoisoned(const std::shared_ptr<const Model>& model, const std::string& rule,
                                   const std::vector<float>& bad, int at) {
  Session clean(model, rule), hit(model, rule);
  for (int t = 0; t < 5; ++t) {
    const auto img = image(t);
    if (t == at) {
      const auto state_before = hit.state();
      const auto mem_before = hit.memory();
      std::string msg;
      try {
        hit.step({bad.data(), kH, kW, true});
      } catch (const std::exception& e) {
        msg = e.what();
      }
      INFO("message: " << msg);
      CHECK(!msg.empty());  // rejected
      // Today the check that fires is the gate library's on the attention keys ("expected finite values, got nan");
      // an entry check in Session::step naming the pixel would be clearer, and passes this too.
      CHECK((msg.find("finite") != std::string::npos || msg.find("NaN") != std::string::npos));
      CHECK(same(hit.state(), state_before));
      CHECK(same(hit.memory(), mem_before));
    }
    const auto& a = clean.step({img.data(), kH, kW, true});
    const auto& b = hit.step({img.data(), kH, kW, true});
    INFO("rule " << rule << ", frame " << t);
    CHECK(a.frame == b.frame);
    CHECK(a.alpha == b.alpha);
    CHECK(same(a.state_after, b.state_after));
    CHECK(same(a.mem_after, b.mem_after));
    CHECK(same(a.out.pts3d_self, b.out.pts3d_self));
    CHECK(same(a.out.camera_pose, b.out.camera_pose));
  }
}

}  // namespace

TEST_CASE("failure: a frame with NaN or Inf pixels is rejected and leaves the session as it was") {
  const auto model = Model::load(kSet);
  for (const std::string rule : {"ttt3r", "afg-pose", "and(img,pose)", "ttsa3r", "cut3r"}) {
    auto nan_img = image(9);
    nan_img[123] = std::numeric_limits<float>::quiet_NaN();
    auto inf_img = image(9);
    inf_img[7] = -std::numeric_limits<float>::infinity();
    check_rejected_and_unpoisoned(model, rule, nan_img, 0);  // NaN on the first frame of the stream
    check_rejected_and_unpoisoned(model, rule, nan_img, 2);  // NaN mid-stream
    check_rejected_and_unpoisoned(model, rule, inf_img, 3);  // Inf mid-stream
  }
}

TEST_CASE("failure: a model folder with truncated or missing weights names the file") {
  const fs::path dir = fs::temp_directory_path() / ("afg_hardening_model_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  fs::copy_file(kSet + "/config.json", dir / "config.json", fs::copy_options::overwrite_existing);
  auto message = [&] {
    try {
      Model::load(dir.string());
    } catch (const ModelError& e) {
      return std::string(e.what());
    }
    return std::string("<loaded>");
  };
  CHECK(message().find("weights.safetensors") != std::string::npos);  // missing
  const auto size = fs::file_size(kSet + "/weights.safetensors");
  for (const std::uintmax_t keep : {std::uintmax_t{0}, std::uintmax_t{5}, std::uintmax_t{64}, size / 2, size - 1}) {
    std::ifstream in(kSet + "/weights.safetensors", std::ios::binary);
    std::vector<char> bytes(keep);
    in.read(bytes.data(), static_cast<std::streamsize>(keep));
    std::ofstream(dir / "weights.safetensors", std::ios::binary | std::ios::trunc)
        .write(bytes.data(), static_cast<std::streamsize>(keep));
    INFO("truncated to " << keep << " bytes");
    CHECK(message().find("weights.safetensors") != std::string::npos);
  }
  fs::remove_all(dir);
}

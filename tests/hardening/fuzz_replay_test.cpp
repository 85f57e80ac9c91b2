// Replays the fuzz seed corpora (fuzz/corpus/<target>) and every input the fuzzers found (tests/hardening/data/
// <target>) through the same entry points as fuzz/targets/*.cpp, in the normal build (and its sanitizer build):
// each input either parses or throws the parser's own exception type; anything else fails. Named regression cases
// also check the message.
#include <doctest/doctest.h>

#include <unistd.h>

#include <afg/afg.hpp>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <string>
#include <vector>

#if __has_include("model/config.hpp")
#include "model/config.hpp"
#include "model/error.hpp"
#include "model/safetensors.hpp"
#define AFG_HARDENING_HAS_MODEL 1
#endif
#ifdef AFG_HARDENING_HAS_EVAL
#include "eval/depth_io.hpp"
#include "eval/error.hpp"
#include "eval/image.hpp"
#include "eval/ply.hpp"
#include "eval/synthetic.hpp"
#include "eval/trajectory.hpp"
#endif

namespace fs = std::filesystem;

namespace {

std::vector<std::uint8_t> read_bytes(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>()};
}

// Every file of fuzz/corpus/<target> and tests/hardening/data/<target>.
std::vector<fs::path> inputs_of(const std::string& target) {
  std::vector<fs::path> out;
  for (const fs::path& dir : {fs::path(AFG_FUZZ_CORPUS_DIR) / target, fs::path(AFG_HARDENING_DATA_DIR) / target}) {
    if (!fs::is_directory(dir)) continue;
    for (const auto& e : fs::directory_iterator(dir))
      if (e.is_regular_file()) out.push_back(e.path());
  }
  return out;
}

// Runs `parse` on every input of `target`; `Expected` is the only exception type allowed out of it.
template <class Expected>
int replay(const std::string& target, const std::function<void(const std::vector<std::uint8_t>&)>& parse) {
  int n = 0;
  for (const auto& p : inputs_of(target)) {
    INFO("input " << p.string());
    const auto bytes = read_bytes(p);
    try {
      parse(bytes);
    } catch (const Expected&) {
    } catch (const std::exception& e) {
      FAIL_CHECK("unexpected exception type: " << e.what());
    }
    ++n;
  }
  return n;
}

// Per-test scratch file for the readers that take a path.
struct ScratchFile {
  fs::path path;
  explicit ScratchFile(const std::string& suffix)
      : path(fs::temp_directory_path() / ("afg_hardening_" + std::to_string(::getpid()) + suffix)) {}
  ~ScratchFile() {
    std::error_code ec;
    fs::remove(path, ec);
  }
  const fs::path& write(const std::uint8_t* d, std::size_t n) const {
    std::ofstream f(path, std::ios::binary | std::ios::trunc);
    f.write(reinterpret_cast<const char*>(d), static_cast<std::streamsize>(n));
    return path;
  }
};

std::string message_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const std::exception& e) {
    return e.what();
  }
  return "<no exception>";
}

}  // namespace

TEST_CASE("fuzz replay: rule specs throw only afg::Error and round-trip") {
  const int n = replay<afg::Error>("spec", [](const std::vector<std::uint8_t>& b) {
    const std::string spec(b.begin(), b.end());
    const auto rule = afg::make_rule<float>(spec);
    CHECK(afg::make_rule<float>(rule.spec()).spec() == rule.spec());
    CHECK(afg::make_rule<double>(spec).spec() == rule.spec());
  });
  CHECK(n >= 10);
}

#ifdef AFG_HARDENING_HAS_MODEL
TEST_CASE("fuzz replay: safetensors inputs throw only ModelError") {
  const int n = replay<afg::ref::ModelError>("safetensors", [](const std::vector<std::uint8_t>& b) {
    auto st = afg::ref::SafeTensors::from_bytes(b, "replay.safetensors");
    for (const auto& name : st.names()) {
      try {
        (void)st.f32(name);
      } catch (const afg::ref::ModelError&) {
      }
      try {
        (void)st.i64(name);
      } catch (const afg::ref::ModelError&) {
      }
    }
  });
  CHECK(n >= 3);
}

TEST_CASE("fuzz replay: config.json inputs throw only ModelError") {
  const int n = replay<afg::ref::ModelError>("config", [](const std::vector<std::uint8_t>& b) {
    afg::ref::ModelConfig::from_json_text(std::string(b.begin(), b.end()), "replay/config.json").validate();
  });
  CHECK(n >= 2);
}

TEST_CASE("fuzz regression: config.json whose values have the wrong JSON type") {
  using afg::ref::ConfigError;
  using afg::ref::ModelConfig;
  // Found by fuzz_config: a top-level JSON string escaped as nlohmann::json::type_error.
  CHECK(message_of([] { ModelConfig::from_json_text("\"{64\"", "c.json"); }).find("c.json: expected a JSON object") !=
        std::string::npos);
  CHECK_THROWS_AS(ModelConfig::from_json_text("[1, 2]", "c.json"), ConfigError);
  std::ifstream f(std::string(AFG_TEST_DATA_DIR) + "/golden_linear/config.json");
  const std::string good((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  REQUIRE_NOTHROW(ModelConfig::from_json_text(good, "good.json"));
  auto replace = [&](const std::string& from, const std::string& to) {
    std::string s = good;
    const auto at = s.find(from);
    REQUIRE(at != std::string::npos);
    return s.replace(at, from.size(), to);
  };
  // A string where a string is expected but a number came, and a bad RoPE suffix (std::stof).
  const std::string head = replace("\"head_type\": \"linear\"", "\"head_type\": 5");
  CHECK(message_of([&] { ModelConfig::from_json_text(head, "h.json"); }).find("h.json: malformed model config") !=
        std::string::npos);
  CHECK_THROWS_AS(ModelConfig::from_json_text(replace("\"RoPE100\"", "\"RoPEabc\""), "r.json"), ConfigError);
  // Found by fuzz_config (data/config/conf_mode_short_array.json): a two-element conf_mode was read past its end
  // (operator[] on a const json does no bounds check; ASan: heap-buffer-overflow). Now .at(): a clear error.
  auto with_list = [&](const std::string& key, const std::string& items) {
    std::string s = good;
    const auto at = s.find("\"" + key + "\": [");
    REQUIRE(at != std::string::npos);
    return s.replace(at, s.find(']', at) + 1 - at, "\"" + key + "\": [" + items + "]");
  };
  CHECK(message_of([&] { ModelConfig::from_json_text(with_list("conf_mode", "\"exp\", 1"), "m.json"); })
            .find("m.json: malformed model config") != std::string::npos);
  CHECK_THROWS_AS(ModelConfig::from_json_text(with_list("depth_mode", ""), "e.json"), ConfigError);
  CHECK_NOTHROW(ModelConfig::from_json_text(with_list("depth_mode", "\"exp\""), "d.json"));
  // Found by fuzz_config (data/config/int_field_5e106.json): a 107-digit number read as an int (undefined
  // behaviour, UBSan float-cast-overflow). Numbers are range-checked before they are narrowed now.
  CHECK(message_of([&] { ModelConfig::from_json_text(replace("\"mlp_ratio\": 4", "\"mlp_ratio\": 5.6e106"), "f.json"); })
            .find("expected an integer") != std::string::npos);
  CHECK_THROWS_AS(ModelConfig::from_json_text(replace("\"mlp_ratio\": 4", "\"mlp_ratio\": 4294967300"), "g.json"),
                  ConfigError);
  CHECK_THROWS_AS(ModelConfig::from_json_text(replace("\"mlp_ratio\": 4", "\"mlp_ratio\": -1e300"), "h.json"), ConfigError);
  CHECK(message_of([&] { ModelConfig::from_json_text(replace("\"mlp_ratio\": 4", "\"mlp_ratio\": 4.5"), "i.json"); })
            .find("i.json") != std::string::npos);
}
#endif

#ifdef AFG_HARDENING_HAS_EVAL
TEST_CASE("fuzz replay: images throw only afg::eval::Error") {
  const int n = replay<afg::eval::Error>("image", [](const std::vector<std::uint8_t>& b) {
    const auto img = afg::eval::decode_image(b.data(), b.size(), "replay.img");
    CHECK(img.rgb.size() == static_cast<std::size_t>(img.width) * img.height * 3);
  });
  CHECK(n >= 8);
}

TEST_CASE("fuzz regression: JPEG Huffman table with more than 256 codes") {
  // Found by fuzz_image: stb_image 2.27 wrote past its Huffman size table (UBSan: index 257 out of bounds), first
  // with the table right after the frame header, then behind padding bytes that stb skips between segments, then
  // in a file that starts with 0xFF fill bytes before SOI (which stb accepts).
  for (const char* file : {"dht_over_256_codes.jpg", "dht_after_padding.jpg", "dht_after_leading_fill.jpg"}) {
    INFO(file);
    const auto b = read_bytes(fs::path(AFG_HARDENING_DATA_DIR) / "image" / file);
    REQUIRE(!b.empty());
    const std::string msg = message_of([&] { afg::eval::decode_image(b.data(), b.size(), "bad.jpg"); });
    CHECK(msg.find("corrupt image 'bad.jpg'") != std::string::npos);
    CHECK(msg.find("Huffman") != std::string::npos);
  }
}

TEST_CASE("fuzz regression: PNG chunk longer than the file") {
  // Found by fuzz_depth: an 80-byte 16-bit PNG whose IDAT declares 1.1 GB made stb allocate that much before
  // reading (1 s per file under ASan, a libFuzzer timeout); both the image and the depth readers refuse it now.
  const auto raw = read_bytes(fs::path(AFG_HARDENING_DATA_DIR) / "depth" / "png_idat_1gb.bin");
  REQUIRE(raw.size() > 1);
  const std::vector<std::uint8_t> png(raw.begin() + 1, raw.end());  // first byte: the fuzz target's reader choice
  const std::string msg = message_of([&] { afg::eval::decode_image(png.data(), png.size(), "big.png"); });
  CHECK(msg.find("corrupt image 'big.png'") != std::string::npos);
  CHECK(msg.find("chunk 'IDAT'") != std::string::npos);
  ScratchFile scratch(".png");
  const std::string path = scratch.write(png.data(), png.size()).string();
  const std::string dmsg = message_of([&] { afg::eval::read_depth_png16(path); });
  CHECK(dmsg.find(path) != std::string::npos);
  CHECK(dmsg.find("chunk 'IDAT'") != std::string::npos);
}

TEST_CASE("fuzz regression: PNG with an empty IDAT before any image data") {
  // Found by fuzz_depth (UBSan): stb copied the empty chunk into its still-null data buffer, memcpy(NULL, p, 0).
  const auto raw = read_bytes(fs::path(AFG_HARDENING_DATA_DIR) / "depth" / "png_empty_first_idat.bin");
  REQUIRE(raw.size() > 1);
  const std::vector<std::uint8_t> png(raw.begin() + 1, raw.end());
  const std::string msg = message_of([&] { afg::eval::decode_image(png.data(), png.size(), "e.png"); });
  CHECK(msg.find("corrupt image 'e.png'") != std::string::npos);
  CHECK(msg.find("empty IDAT chunk") != std::string::npos);
  ScratchFile scratch(".png");
  const std::string path = scratch.write(png.data(), png.size()).string();
  CHECK(message_of([&] { afg::eval::read_depth_png16(path); }).find("empty IDAT chunk") != std::string::npos);
}

TEST_CASE("fuzz replay: depth readers (.npy, 16-bit PNG) throw only afg::eval::Error") {
  ScratchFile npy(".npy"), png(".png");
  const int n = replay<afg::eval::Error>("depth", [&](const std::vector<std::uint8_t>& b) {
    if (b.empty()) return;
    const bool is_npy = b[0] % 2 == 0;
    const auto& p = (is_npy ? npy : png).write(b.data() + 1, b.size() - 1).string();
    const auto d = is_npy ? afg::eval::read_npy(p) : afg::eval::read_depth_png16(p);
    CHECK(d.data.size() == static_cast<std::size_t>(d.width) * d.height);
  });
  CHECK(n >= 4);
}

TEST_CASE("fuzz replay: synthetic scene specs throw only afg::eval::Error and round-trip") {
  const int n = replay<afg::eval::Error>("synthetic", [](const std::vector<std::uint8_t>& b) {
    const std::string spec = "synthetic:" + std::string(b.begin(), b.end());
    const std::string canonical = afg::eval::to_string(afg::eval::parse_synthetic_spec(spec));
    CHECK(afg::eval::to_string(afg::eval::parse_synthetic_spec(canonical)) == canonical);
  });
  CHECK(n >= 4);
}

TEST_CASE("fuzz replay: TUM / KITTI / rgb.txt readers throw only afg::eval::Error") {
  ScratchFile scratch(".txt");
  const int n = replay<afg::eval::Error>("trajectory", [&](const std::vector<std::uint8_t>& b) {
    if (b.empty()) return;
    const auto& p = scratch.write(b.data() + 1, b.size() - 1).string();
    switch (b[0] % 3) {
      case 0: (void)afg::eval::read_tum(p); break;
      case 1: (void)afg::eval::read_kitti(p); break;
      default: (void)afg::eval::read_tum_list(p); break;
    }
  });
  CHECK(n >= 3);
}

TEST_CASE("fuzz replay: PLY reader throws only afg::eval::Error") {
  ScratchFile scratch(".ply");
  const int n = replay<afg::eval::Error>("ply", [&](const std::vector<std::uint8_t>& b) {
    const auto cloud = afg::eval::read_ply(scratch.write(b.data(), b.size()).string());
    CHECK(cloud.xyz.size() == cloud.rgb.size());
  });
  CHECK(n >= 3);
}
#endif

// The safetensors reader/writer and the weight binding: round trips, zero-copy F32 views, F16/BF16 widening, and a clear
// FormatError (naming the file, the tensor and the byte offset) for every kind of broken file -- never a crash.
#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "golden.hpp"
#include "model/error.hpp"
#include "model/fp16.hpp"
#include "model/safetensors.hpp"
#include "model/weights.hpp"

using namespace afg::ref;

namespace {

std::vector<std::uint8_t> make_file(const std::string& header_json, std::size_t data_bytes) {
  std::vector<std::uint8_t> out(8 + header_json.size() + data_bytes, 0);
  const std::uint64_t n = header_json.size();
  for (int i = 0; i < 8; ++i) out[i] = static_cast<std::uint8_t>(n >> (8 * i));
  std::memcpy(out.data() + 8, header_json.data(), header_json.size());
  return out;
}

std::string error_of(std::vector<std::uint8_t> bytes) {
  try {
    SafeTensors::from_bytes(std::move(bytes), "bad.safetensors");
  } catch (const FormatError& e) {
    return e.what();
  }
  return "";
}

bool contains(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

}  // namespace

TEST_CASE("safetensors: writer/reader round trip keeps order, values, dtypes and metadata") {
  SafeTensorsWriter w;
  const float a[6] = {1, -2, 3.5f, 0, 1e-30f, -7};
  const std::int64_t p[4] = {-1, -1, 3, 4};
  w.add_f32("a", {2, 3}, a);
  w.add_i64("pos", {2, 2}, p);
  w.add_f32("empty", {0, 4}, nullptr);
  w.set_metadata("rule", "ttt3r");
  const auto st = SafeTensors::from_bytes(w.to_bytes());
  REQUIRE(st.names() == std::vector<std::string>{"a", "pos", "empty"});
  const auto ta = st.f32("a");
  CHECK(ta.shape == std::vector<std::int64_t>{2, 3});
  CHECK(std::memcmp(ta.data, a, sizeof a) == 0);
  CHECK(st.i64("pos") == std::vector<std::int64_t>{-1, -1, 3, 4});
  CHECK(st.f32("empty").numel() == 0);
  CHECK(st.metadata().at("rule") == "ttt3r");
  CHECK_THROWS_AS(st.f32("pos"), FormatError);      // integer tensor is not a float view
  CHECK_THROWS_AS(st.info("missing"), FormatError);
  CHECK_THROWS_AS(w.add_f32("a", {1}, a), FormatError);  // duplicate name
}

TEST_CASE("safetensors: F32 tensors of a mapped file are views into the mapping (no copy)") {
  const auto st = SafeTensors::open(afg::test::golden_dir("golden_linear") + "/weights.safetensors");
  const TensorInfo& t = st.info("enc_norm.weight");
  CHECK(reinterpret_cast<const std::uint8_t*>(st.f32("enc_norm.weight").data) == st.bytes(t));
}

TEST_CASE("safetensors: F16 and BF16 are widened to F32") {
  const std::uint16_t h[3] = {float_to_half_bits(1.5f), float_to_half_bits(-0.0009765625f), 0x7c00};
  const std::uint16_t b[2] = {0x3f80, 0xc000};  // 1, -2
  SafeTensorsWriter w;
  w.add_raw("h", DType::F16, {3}, h, sizeof h);
  w.add_raw("b", DType::BF16, {2}, b, sizeof b);
  const auto st = SafeTensors::from_bytes(w.to_bytes());
  const auto th = st.f32("h");
  CHECK(th.data[0] == 1.5f);
  CHECK(th.data[1] == -0.0009765625f);
  CHECK(std::isinf(th.data[2]));
  const auto tb = st.f32("b");
  CHECK(tb.data[0] == 1.0f);
  CHECK(tb.data[1] == -2.0f);
}

TEST_CASE("fp16 rounding: round to nearest even, subnormals, overflow") {
  for (float (*round)(float) : {&round_to_half, &round_to_half_soft}) {
    CHECK(round(1.0f) == 1.0f);
    CHECK(round(1.0f + 1.0f / 4096) == 1.0f);                      // below half an ulp (2^-10)
    CHECK(round(1.0f + 1.0f / 2048) == 1.0f);                      // tie -> even
    CHECK(round(1.0f + 3.0f / 2048) == 1.0f + 2.0f / 1024);        // tie -> even (up)
    CHECK(round(0.1f) == 0.0999755859375f);
    CHECK(round(65504.0f) == 65504.0f);
    CHECK(std::isinf(round(65520.0f)));
    CHECK(round(5.96046448e-08f) == 5.96046448e-08f);              // smallest subnormal 2^-24
    CHECK(round(2.0e-8f) == 0.0f);
    CHECK(round(-3.0e-5f) == -503.0f * 5.9604644775390625e-08f);  // subnormal: 503.3 steps of 2^-24
    CHECK(std::isnan(round(std::numeric_limits<float>::quiet_NaN())));
  }
}

TEST_CASE("fp16 rounding: the F16C instructions and the bit routines agree on 2^24 inputs over every exponent") {
  MESSAGE(std::string(AFG_REF_F16C ? "round_to_half uses F16C" : "no F16C in this build: round_to_half is the bit routine"));
  std::size_t mismatches = 0;
  for (std::uint32_t i = 0; i < (1u << 24); ++i) {
    const std::uint32_t bits = (i << 8) | ((i * 37u) & 0xffu);  // every high 24-bit pattern, varied low bits
    float f;
    std::memcpy(&f, &bits, 4);
    const float a = round_to_half(f), b = round_to_half_soft(f);
    const bool same = std::isnan(a) ? std::isnan(b) : std::memcmp(&a, &b, 4) == 0;  // bitwise (keeps -0)
    mismatches += same ? 0 : 1;
  }
  CHECK(mismatches == 0);
}

TEST_CASE("safetensors: hostile and broken files fail with file, tensor and offset") {
  SUBCASE("too short for the length field") {
    const auto e = error_of({1, 2, 3});
    CHECK(contains(e, "bad.safetensors"));
    CHECK(contains(e, "too short"));
  }
  SUBCASE("header longer than the file") {
    auto f = make_file("{}", 0);
    f[0] = 0xff;
    f[1] = 0xff;
    const auto e = error_of(f);
    CHECK(contains(e, "header longer than the file"));
  }
  SUBCASE("header is not JSON") { CHECK(contains(error_of(make_file("{not json", 0)), "not valid JSON")); }
  SUBCASE("unknown dtype") {
    CHECK(contains(error_of(make_file(R"({"x":{"dtype":"Q4","shape":[1],"data_offsets":[0,4]}})", 4)), "unsupported dtype"));
  }
  SUBCASE("shape does not match the byte size") {
    const auto e = error_of(make_file(R"({"w":{"dtype":"F32","shape":[2,3],"data_offsets":[0,20]}})", 24));
    CHECK(contains(e, "'w'"));
    CHECK(contains(e, "needs 24 bytes"));
    CHECK(contains(e, "byte offset"));
  }
  SUBCASE("offsets past the end of the file (truncated)") {
    const auto e = error_of(make_file(R"({"w":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}})", 8));
    CHECK(contains(e, "past the end of the file"));
    CHECK(contains(e, "'w'"));
  }
  SUBCASE("hostile offsets") {
    CHECK(contains(error_of(make_file(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[18446744073709551612,0]}})", 8)),
                   "reversed"));
    CHECK(contains(error_of(make_file(R"({"w":{"dtype":"F32","shape":[1],"data_offsets":[-4,0]}})", 8)),
                   "non-negative"));
    CHECK(contains(
        error_of(make_file(R"({"w":{"dtype":"F32","shape":[4611686018427387904,8],"data_offsets":[0,4]}})", 8)),
        "overflows"));
    CHECK(contains(error_of(make_file(R"({"w":{"dtype":"F32","shape":[-1],"data_offsets":[0,4]}})", 8)), "negative"));
  }
  SUBCASE("overlapping tensors") {
    const auto e = error_of(make_file(
        R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}})", 12));
    CHECK(contains(e, "overlaps"));
  }
  SUBCASE("entry without offsets") {
    CHECK(contains(error_of(make_file(R"({"a":{"dtype":"F32","shape":[2]}})", 8)), "expected an object"));
  }
}

TEST_CASE("safetensors: truncating a real weight file at any point gives an error, never a crash") {
  std::ifstream f(afg::test::golden_dir("golden_linear") + "/weights.safetensors", std::ios::binary);
  std::vector<std::uint8_t> all((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  REQUIRE(all.size() > 1000);
  for (std::size_t cut : {std::size_t(0), std::size_t(7), std::size_t(100), all.size() / 2, all.size() - 1}) {
    std::vector<std::uint8_t> part(all.begin(), all.begin() + static_cast<std::ptrdiff_t>(cut));
    CHECK_THROWS_AS(SafeTensors::from_bytes(part, "truncated"), FormatError);
  }
  CHECK_NOTHROW(SafeTensors::from_bytes(all, "whole"));
}

TEST_CASE("weights: every tensor the config needs is checked (missing, mis-shaped, wrong dtype)") {
  const std::string dir = afg::test::golden_dir("golden_linear");
  const ModelConfig cfg = ModelConfig::from_json_file(dir + "/config.json");
  const auto good = SafeTensors::open(dir + "/weights.safetensors");
  CHECK(Weights::from_safetensors(cfg, good).parameter_count() > 100000);
  auto rewrite = [&](const std::string& drop, const std::string& reshape, bool as_i64) {
    SafeTensorsWriter w;
    for (const auto& n : good.names()) {
      if (n == drop) continue;
      const TensorInfo& t = good.info(n);
      auto shape = t.shape;
      if (n == reshape) shape = {t.numel()};
      if (n == reshape && as_i64) {
        std::vector<std::int64_t> v(static_cast<std::size_t>(t.numel()), 1);
        w.add_i64(n, shape, v.data());
      } else {
        w.add_f32(n, shape, good.f32(n).data);
      }
    }
    return SafeTensors::from_bytes(w.to_bytes(), "edited.safetensors");
  };
  auto msg = [&](const SafeTensors& st) {
    try {
      Weights::from_safetensors(cfg, st);
    } catch (const FormatError& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  const auto missing = msg(rewrite("dec_blocks.2.norm_y.weight", "", false));
  CHECK(contains(missing, "'dec_blocks.2.norm_y.weight'"));
  CHECK(contains(missing, "missing"));
  const auto shaped = msg(rewrite("", "enc_blocks.1.attn.qkv.weight", false));
  CHECK(contains(shaped, "'enc_blocks.1.attn.qkv.weight'"));
  CHECK(contains(shaped, "[96, 32]"));
  CHECK(contains(shaped, "byte offset"));
  const auto dtype = msg(rewrite("", "enc_norm.bias", true));
  CHECK(contains(dtype, "I64"));
  CHECK(contains(dtype, "'enc_norm.bias'"));
  // a config that needs other sizes than the file holds
  ModelConfig wider = cfg;
  wider.enc_embed_dim = 64;
  wider.pose_retriever.dim = 2 * wider.dec_embed_dim;
  CHECK_THROWS_AS(Weights::from_safetensors(wider, good), FormatError);
}

TEST_CASE("config: golden config.json and presets") {
  const ModelConfig lin = ModelConfig::from_json_file(afg::test::golden_dir("golden_linear") + "/config.json");
  CHECK(lin.head_type == HeadType::Linear);
  CHECK(lin.patch_size == 8);
  CHECK(lin.state_pos_width() == 4);
  CHECK(lin.conf_vmin == 1.0f);
  const ModelConfig dpt = ModelConfig::from_json_file(afg::test::golden_dir("golden_dpt") + "/config.json");
  CHECK(dpt.head_type == HeadType::Dpt);
  CHECK(dpt.dpt.layer_dims == std::array<int, 4>{4, 8, 12, 16});
  CHECK(dpt.dpt.hooks == std::array<int, 4>{0, 2, 3, 4});
  const ModelConfig big = ModelConfig::preset("cut3r-512");
  CHECK(big.enc_embed_dim == 1024);
  CHECK(big.enc_depth == 24);
  CHECK(big.state_head_dim() == 48);
  CHECK(big.pose_retriever.dim == 1536);
  CHECK(big.local_mem_size == 256);
  CHECK(big.dpt.hooks == std::array<int, 4>{0, 6, 9, 12});
  CHECK(big.state_pos_width() == 28);  // int(sqrt(768)) = 27, odd -> 28
  CHECK_THROWS_AS(ModelConfig::preset("huge"), ConfigError);
  CHECK_THROWS_AS(ModelConfig::from_json_text(R"({"model": {"enc_embed_dim": 32}})"), ConfigError);
  ModelConfig bad = lin;
  bad.enc_num_heads = 3;
  CHECK_THROWS_AS(bad.validate(), ConfigError);
}

TEST_CASE("config: the input size a model folder was built for") {
  // golden_linear's constructor: img_size=(24, 40) -> long side 40; presets say nothing -> 512.
  const std::string path = afg::test::golden_dir("golden_linear") + "/config.json";
  const ModelConfig lin = ModelConfig::from_json_file(path);
  CHECK(lin.input_long_side == 40);
  CHECK(lin.preferred_long_side() == 40);
  CHECK(ModelConfig::preset("cut3r-224").input_long_side == 0);
  CHECK(ModelConfig::preset("cut3r-224").preferred_long_side() == 512);
  std::ifstream f(path);
  std::stringstream text;
  text << f.rdbuf();
  nlohmann::json j = nlohmann::json::parse(text.str());
  j["model"]["img_size_ctor"] = {96, 128};
  CHECK(ModelConfig::from_json_text(j.dump()).input_long_side == 128);
  j["model"].erase("img_size_ctor");
  CHECK(ModelConfig::from_json_text(j.dump()).input_long_side == 0);
  for (const char* bad : {R"([96])", R"([96, 0])", R"([96, "128"])", R"(128)"}) {
    j["model"]["img_size_ctor"] = nlohmann::json::parse(bad);
    CAPTURE(bad);
    CHECK_THROWS_AS(ModelConfig::from_json_text(j.dump()), ConfigError);
  }
}

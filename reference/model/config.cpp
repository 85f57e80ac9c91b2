#include "model/config.hpp"

#include <algorithm>
#include <cfloat>
#include <climits>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <vector>

#include "model/error.hpp"

namespace afg::ref {

namespace {

using Json = nlohmann::json;

const Json& need(const Json& j, const char* key, const std::string& where) {
  if (!j.contains(key)) throw ConfigError(where + ": missing \"" + key + "\"");
  return j.at(key);
}

// Numbers are range-checked before they are narrowed: a JSON number outside int's (or float's) range would
// otherwise convert with undefined behaviour (fuzz_config found 5.6e106 read as an int).
int as_int(const Json& v, const std::string& what) {
  const bool in_range = v.is_number_unsigned() ? v.get<std::uint64_t>() <= std::uint64_t(INT_MAX)
                        : v.is_number_integer() ? v.get<std::int64_t>() >= INT_MIN && v.get<std::int64_t>() <= INT_MAX
                                                : false;
  if (!in_range) throw ConfigError(what + ": expected an integer in [" + std::to_string(INT_MIN) + ", " +
                                   std::to_string(INT_MAX) + "], got " + v.dump());
  return static_cast<int>(v.get<std::int64_t>());
}

int need_int(const Json& j, const char* key, const std::string& where) {
  return as_int(need(j, key, where), where + ".\"" + key + "\"");
}

int opt_int(const Json& j, const char* key, int fallback, const std::string& where) {
  return j.contains(key) ? as_int(j.at(key), where + ".\"" + key + "\"") : fallback;
}

std::vector<int> int_list(const Json& v, const std::string& what) {
  if (!v.is_array()) throw ConfigError(what + ": expected a list of integers, got " + v.dump());
  std::vector<int> out;
  for (std::size_t i = 0; i < v.size(); ++i) out.push_back(as_int(v.at(i), what + "[" + std::to_string(i) + "]"));
  return out;
}

float as_float(const Json& v, const std::string& what) {
  if (!v.is_number() || !(std::fabs(v.get<double>()) <= double(FLT_MAX)))
    throw ConfigError(what + ": expected a finite float32 number, got " + v.dump());
  return static_cast<float>(v.get<double>());
}

float to_float(const Json& v, const std::string& what) {
  if (v.is_number()) return as_float(v, what);
  if (v.is_string()) {
    const std::string s = v.get<std::string>();
    if (s == "inf") return INFINITY;
    if (s == "-inf") return -INFINITY;
  }
  throw ConfigError(what + ": expected a number or \"inf\"/\"-inf\", got " + v.dump());
}

}  // namespace

int ModelConfig::state_pos_width() const {
  int w = static_cast<int>(std::sqrt(static_cast<double>(state_size)));
  while ((w + 1) * (w + 1) <= state_size) ++w;  // int(N**0.5), robust to rounding
  return w % 2 == 1 ? w + 1 : w;
}

void ModelConfig::validate() const {
  auto fail = [&](const std::string& m) { throw ConfigError("model config '" + name + "': " + m); };
  auto pos = [&](int v, const char* what) {
    if (v <= 0) fail(std::string(what) + " must be positive, got " + std::to_string(v));
  };
  pos(enc_embed_dim, "enc_embed_dim");
  pos(enc_depth, "enc_depth");
  pos(enc_num_heads, "enc_num_heads");
  pos(dec_embed_dim, "dec_embed_dim");
  pos(dec_depth, "dec_depth");
  pos(dec_num_heads, "dec_num_heads");
  pos(state_dec_num_heads, "state_dec_num_heads");
  pos(state_size, "state_size");
  pos(local_mem_size, "local_mem_size");
  pos(ray_enc_num_heads, "ray_enc_num_heads");
  if (ray_enc_depth < 0) fail("ray_enc_depth must be >= 0, got " + std::to_string(ray_enc_depth));
  pos(patch_size, "patch_size");
  pos(pose_retriever.dim, "pose_retriever.dim");
  pos(pose_retriever.num_heads, "pose_retriever.num_heads");
  pos(final_transform_heads, "final_transform.num_heads");
  pos(pose_head_hidden, "pose_head_mlp.hidden");
  auto div = [&](int dim, int heads, const char* what) {
    if (dim % heads != 0) fail(std::string(what) + ": width " + std::to_string(dim) + " not divisible by " +
                               std::to_string(heads) + " heads");
  };
  div(enc_embed_dim, enc_num_heads, "encoder");
  div(dec_embed_dim, dec_num_heads, "image decoder");
  div(dec_embed_dim, state_dec_num_heads, "state decoder");
  div(pose_retriever.dim, pose_retriever.num_heads, "pose retriever");
  div(dec_embed_dim, final_transform_heads, "final_transform");
  auto rope4 = [&](int hd, const char* what) {
    if (hd % 4 != 0) fail(std::string(what) + ": RoPE2D needs a head dim divisible by 4, got " + std::to_string(hd));
  };
  rope4(enc_head_dim(), "encoder");
  rope4(dec_head_dim(), "image decoder");
  rope4(state_head_dim(), "state decoder");
  rope4(dec_embed_dim / final_transform_heads, "final_transform");
  if (pose_retriever.dim != 2 * dec_embed_dim)
    fail("pose_retriever.dim must be 2 * dec_embed_dim = " + std::to_string(2 * dec_embed_dim) + ", got " +
         std::to_string(pose_retriever.dim));
  if (!pose_head) fail("pose_head=false is not supported (every CUT3R checkpoint has the pose head)");
  if (depth_mode != "exp") fail("depth_mode '" + depth_mode + "' not supported (expected exp)");
  if (conf_mode != "exp") fail("conf_mode '" + conf_mode + "' not supported (expected exp)");
  if (head_type == HeadType::Linear) {
    pos(linear_head_hidden, "linear_head.mlp_hidden");
  } else {
    pos(dpt.feature_dim, "dpt_head.feature_dim");
    pos(dpt.last_dim, "dpt_head.last_dim");
    if (dpt.feature_dim % 2 != 0) fail("dpt_head.feature_dim must be even");
    for (int i = 0; i < 4; ++i) {
      pos(dpt.layer_dims[i], "dpt_head.layer_dims");
      if (dpt.hooks[i] < 0 || dpt.hooks[i] > dec_depth)
        fail("dpt_head.hooks[" + std::to_string(i) + "] = " + std::to_string(dpt.hooks[i]) + " outside [0, " +
             std::to_string(dec_depth) + "]");
    }
    if (dpt.hooks[0] != 0) fail("dpt_head.hooks[0] must be 0 (the encoder output)");
    if (dpt.hooks[3] != dec_depth) fail("dpt_head.hooks[3] must be dec_depth (the normalised last layer)");
  }
}

ModelConfig ModelConfig::from_json_file(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw ConfigError(path + ": cannot open");
  std::stringstream ss;
  ss << f.rdbuf();
  return from_json_text(ss.str(), path);
}

std::string ModelConfig::ray_encoder_problem() const {
  const int h = ray_enc_num_heads, E = enc_embed_dim;
  if (h > 0 && E % h == 0 && (E / h) % 4 == 0) return {};
  return "ray_enc_num_heads " + std::to_string(h) + " with enc_embed_dim " + std::to_string(E) +
         ": expected a head count that divides it into head dims divisible by 4 (RoPE2D), got head dim " +
         (h > 0 && E % h == 0 ? std::to_string(E / h) : "E / " + std::to_string(h)) +
         "; set model.ray_enc_num_heads in config.json";
}

namespace {

// The body of from_json_text; a JSON value of the wrong type surfaces as a nlohmann exception, mapped by the caller.
ModelConfig config_from_json(const Json& root, const std::string& label) {
  if (!root.is_object()) throw ConfigError(label + ": expected a JSON object, got " + std::string(root.type_name()));
  const Json& m = root.contains("model") ? root.at("model") : root;
  const std::string w = label + " (model)";
  ModelConfig c;
  c.name = root.value("name", std::string("model"));
  c.enc_embed_dim = need_int(m, "enc_embed_dim", w);
  c.enc_depth = need_int(m, "enc_depth", w);
  c.enc_num_heads = need_int(m, "enc_num_heads", w);
  c.dec_embed_dim = need_int(m, "dec_embed_dim", w);
  c.dec_depth = need_int(m, "dec_depth", w);
  c.dec_num_heads = need_int(m, "dec_num_heads", w);
  c.state_dec_num_heads = need_int(m, "state_dec_num_heads", w);
  c.state_size = need_int(m, "state_size", w);
  const std::string pe = m.value("state_pe", std::string("2d"));
  if (pe != "2d" && pe != "1d") throw ConfigError(w + ": state_pe '" + pe + "' not supported (expected 2d or 1d)");
  c.state_pe_2d = pe == "2d";
  c.local_mem_size = need_int(m, "local_mem_size", w);
  c.patch_size = need_int(m, "patch_size", w);
  const std::string pos_embed = m.value("pos_embed", std::string("RoPE100"));
  if (pos_embed.rfind("RoPE", 0) != 0) throw ConfigError(w + ": pos_embed '" + pos_embed + "' not supported (RoPE only)");
  c.rope_base = std::stof(pos_embed.substr(4));
  if (m.contains("rope") && m.at("rope").contains("base")) c.rope_base = as_float(m.at("rope").at("base"), w + ".rope.base");
  c.encoder_qk_fp16 = m.value("encoder_qk_fp16_around_rope", true);
  c.mlp_ratio = opt_int(m, "mlp_ratio", 4, w);
  c.ray_enc_depth = opt_int(m, "ray_enc_depth", 2, w);
  c.ray_enc_num_heads = opt_int(m, "ray_enc_num_heads", 16, w);
  c.layernorm_eps = m.contains("layernorm_eps") ? as_float(m.at("layernorm_eps"), w + ".layernorm_eps") : 1e-6f;
  const Json& pr = need(m, "pose_retriever", w);
  c.pose_retriever.dim = need_int(pr, "dim", w + ".pose_retriever");
  c.pose_retriever.num_heads = need_int(pr, "num_heads", w + ".pose_retriever");
  c.pose_retriever.write_blocks = opt_int(pr, "write_blocks", 2, w + ".pose_retriever");
  c.pose_retriever.read_blocks = opt_int(pr, "read_blocks", 2, w + ".pose_retriever");
  c.pose_retriever.mlp_ratio = opt_int(pr, "mlp_ratio", 4, w + ".pose_retriever");
  const std::string head = need(m, "head_type", w).get<std::string>();
  if (head == "linear") c.head_type = HeadType::Linear;
  else if (head == "dpt") c.head_type = HeadType::Dpt;
  else throw ConfigError(w + ": head_type '" + head + "' not supported (expected linear or dpt)");
  if (m.contains("depth_mode")) c.depth_mode = m.at("depth_mode").at(0).get<std::string>();
  if (m.contains("conf_mode")) {
    c.conf_mode = m.at("conf_mode").at(0).get<std::string>();
    c.conf_vmin = to_float(m.at("conf_mode").at(1), w + ".conf_mode[1]");
    c.conf_vmax = to_float(m.at("conf_mode").at(2), w + ".conf_mode[2]");
  }
  if (m.contains("img_size_ctor")) {
    const auto img = int_list(m.at("img_size_ctor"), w + ".img_size_ctor");
    if (img.size() != 2 || img[0] <= 0 || img[1] <= 0)
      throw ConfigError(w + ".img_size_ctor: expected [height, width] of positive integers");
    c.input_long_side = std::max(img[0], img[1]);
  }
  c.rgb_head = m.value("rgb_head", true);
  c.pose_head = m.value("pose_head", true);
  if (m.contains("final_transform")) {
    const Json& ft = m.at("final_transform");
    c.final_transform_blocks = opt_int(ft, "blocks", 2, w + ".final_transform");
    c.final_transform_heads = opt_int(ft, "num_heads", c.dec_num_heads, w + ".final_transform");
    c.final_transform_mlp_ratio = opt_int(ft, "mlp_ratio", 4, w + ".final_transform");
  } else {
    c.final_transform_heads = c.dec_num_heads;
  }
  c.pose_head_hidden = m.contains("pose_head_mlp")
                           ? opt_int(m.at("pose_head_mlp"), "hidden", 4 * c.dec_embed_dim, w + ".pose_head_mlp")
                           : 4 * c.dec_embed_dim;
  if (c.head_type == HeadType::Linear) {
    c.linear_head_hidden = m.contains("linear_head")
                               ? opt_int(m.at("linear_head"), "mlp_hidden", 4 * c.dec_embed_dim, w + ".linear_head")
                               : 4 * c.dec_embed_dim;
  } else {
    const Json& d = need(m, "dpt_head", w);
    c.dpt.feature_dim = need_int(d, "feature_dim", w + ".dpt_head");
    c.dpt.last_dim = need_int(d, "last_dim", w + ".dpt_head");
    const auto ld = int_list(need(d, "layer_dims", w + ".dpt_head"), w + ".dpt_head.layer_dims");
    if (ld.size() != 4) throw ConfigError(w + ".dpt_head.layer_dims: expected 4 values, got " + std::to_string(ld.size()));
    for (int i = 0; i < 4; ++i) c.dpt.layer_dims[i] = ld[i];
    if (d.contains("hooks")) {
      const auto hk = int_list(d.at("hooks"), w + ".dpt_head.hooks");
      if (hk.size() != 4) throw ConfigError(w + ".dpt_head.hooks: expected 4 values");
      for (int i = 0; i < 4; ++i) c.dpt.hooks[i] = hk[i];
    } else {
      c.dpt.hooks = {0, c.dec_depth * 2 / 4, c.dec_depth * 3 / 4, c.dec_depth};
    }
    if (d.contains("num_channels")) {
      const Json& nc = d.at("num_channels");
      c.dpt.channels_self = opt_int(nc, "dpt_self", 4, w + ".dpt_head.num_channels");
      c.dpt.channels_cross = opt_int(nc, "dpt_cross", 4, w + ".dpt_head.num_channels");
      c.dpt.channels_rgb = opt_int(nc, "dpt_rgb", 3, w + ".dpt_head.num_channels");
    }
  }
  c.validate();
  return c;
}

}  // namespace

ModelConfig ModelConfig::from_json_text(const std::string& text, const std::string& label) {
  Json root;
  try {
    root = Json::parse(text);
  } catch (const std::exception& e) {
    throw ConfigError(label + ": not valid JSON: " + e.what());
  }
  try {
    return config_from_json(root, label);
  } catch (const Json::exception& e) {  // a field of the wrong type or shape
    throw ConfigError(label + ": malformed model config: " + e.what());
  } catch (const std::logic_error& e) {  // std::stof on a bad pos_embed suffix
    throw ConfigError(label + ": malformed model config: " + e.what());
  }
}

ModelConfig ModelConfig::preset(const std::string& name) {
  ModelConfig c;
  c.name = name;
  if (name == "tiny" || name == "tiny-dpt") {
    c.enc_embed_dim = 32;
    c.enc_depth = 2;
    c.enc_num_heads = 2;
    c.dec_embed_dim = 16;
    c.dec_depth = 4;
    c.dec_num_heads = 2;
    c.state_dec_num_heads = 2;
    c.state_size = 16;
    c.local_mem_size = 8;
    c.patch_size = name == "tiny" ? 8 : 16;
    c.head_type = name == "tiny" ? HeadType::Linear : HeadType::Dpt;
    c.dpt.feature_dim = 8;
    c.dpt.last_dim = 4;
    c.dpt.layer_dims = {4, 8, 12, 16};
  } else if (name == "cut3r-224" || name == "cut3r-512") {
    c.enc_embed_dim = 1024;
    c.enc_depth = 24;
    c.enc_num_heads = 16;
    c.dec_embed_dim = 768;
    c.dec_depth = 12;
    c.dec_num_heads = 12;
    c.state_dec_num_heads = 16;
    c.state_size = 768;
    c.local_mem_size = 256;
    c.patch_size = 16;
    c.head_type = name == "cut3r-224" ? HeadType::Linear : HeadType::Dpt;
  } else {
    throw ConfigError("unknown model preset '" + name + "' (expected tiny, tiny-dpt, cut3r-224 or cut3r-512)");
  }
  c.pose_retriever.dim = 2 * c.dec_embed_dim;
  c.pose_retriever.num_heads = c.dec_num_heads;
  c.final_transform_heads = c.dec_num_heads;
  c.pose_head_hidden = 4 * c.dec_embed_dim;
  c.linear_head_hidden = 4 * c.dec_embed_dim;
  c.dpt.hooks = {0, c.dec_depth * 2 / 4, c.dec_depth * 3 / 4, c.dec_depth};
  c.validate();
  return c;
}

}  // namespace afg::ref

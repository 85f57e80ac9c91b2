// `afg info --model DIR`: what the loader sees in a model folder, without running the network.
//   1. config.json -> ModelConfig (ModelConfig::from_json_file, which validates it): every size is printed;
//   2. weights.safetensors opened and its header validated (SafeTensors::open): tensors, bytes, dtypes, metadata;
//   3. every tensor the configured network reads bound and checked (Weights::from_safetensors: present, F32/F16/BF16,
//      exact shape): parameters bound vs stored, per module, and the stored tensors the network never reads.
// Any failed check: one-line message naming the file, tensor and fault, exit status 1.
#include <CLI/CLI.hpp>
#include <array>
#include <cstdint>
#include <iostream>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "cli/commands.hpp"
#include "model/config.hpp"
#include "model/safetensors.hpp"
#include "model/weights.hpp"

namespace afg::cli {
namespace {

// Module of a state-dict name, in the order of the paper's breakdown (tools/cut3r_config.py uses the same groups).
const std::vector<std::pair<const char*, std::vector<const char*>>>& module_groups() {
  static const std::vector<std::pair<const char*, std::vector<const char*>>> kGroups = {
      {"encoder", {"patch_embed.", "enc_blocks.", "enc_norm.", "masked_img_token"}},
      {"ray_map_encoder", {"patch_embed_ray_map.", "enc_blocks_ray_map.", "enc_norm_ray_map.", "masked_ray_map_token"}},
      {"decoder_state_stream", {"register_tokens.", "decoder_embed_state.", "dec_blocks_state.", "dec_norm_state."}},
      {"decoder_image_stream", {"decoder_embed.", "dec_blocks.", "dec_norm.", "pose_token"}},
      {"pose_retriever", {"pose_retriever."}},
      {"head_self", {"downstream_head.dpt_self.", "downstream_head.proj."}},
      {"head_cross", {"downstream_head.dpt_cross.", "downstream_head.cross_proj."}},
      {"head_rgb", {"downstream_head.dpt_rgb.", "downstream_head.rgb_proj."}},
      {"final_transform", {"downstream_head.final_transform."}},
      {"pose_head", {"downstream_head.pose_head."}},
  };
  return kGroups;
}

const char* module_of(const std::string& name) {
  for (const auto& [group, prefixes] : module_groups()) {
    for (const char* p : prefixes) {
      if (name.rfind(p, 0) == 0) return group;
    }
  }
  return "other";
}

// A WeightSource over an open file that records what the network binds, then defers the checks to the loader's.
class RecordingSource : public afg::ref::WeightSource {
 public:
  RecordingSource() = default;
  const float* get(const std::string& name, const std::vector<std::int64_t>& shape, Kind) override {
    bound_[name] = shape;
    return nullptr;
  }
  const std::map<std::string, std::vector<std::int64_t>>& bound() const { return bound_; }

 private:
  std::map<std::string, std::vector<std::int64_t>> bound_;
};

std::string join(const std::vector<std::int64_t>& v) {
  std::string s = "[";
  for (std::size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + std::to_string(v[i]);
  return s + "]";
}

template <std::size_t N>
std::string join(const std::array<int, N>& v) {
  return join(std::vector<std::int64_t>(v.begin(), v.end()));
}

std::string grouped(std::int64_t n) {
  std::string s = std::to_string(n);
  for (int i = static_cast<int>(s.size()) - 3; i > 0; i -= 3) s.insert(static_cast<std::size_t>(i), ",");
  return s;
}

void print_info(const std::string& dir) {
  using afg::ref::HeadType;
  const std::string config_path = dir + "/config.json";
  const std::string weights_path = dir + "/weights.safetensors";
  const auto c = afg::ref::ModelConfig::from_json_file(config_path);
  std::cout << "model folder: " << dir << "\n";
  std::cout << "config.json (" << c.name << "): validated\n"
            << "  encoder    width " << c.enc_embed_dim << ", depth " << c.enc_depth << ", heads " << c.enc_num_heads
            << " (head dim " << c.enc_head_dim() << "), patch " << c.patch_size << ", RoPE base " << c.rope_base
            << (c.encoder_qk_fp16 ? ", fp16 q/k around RoPE" : "") << "\n"
            << "  decoder    width " << c.dec_embed_dim << ", depth " << c.dec_depth << ", image-stream heads "
            << c.dec_num_heads << " (head dim " << c.dec_head_dim() << "), state-stream heads " << c.state_dec_num_heads
            << " (head dim " << c.state_head_dim() << ")\n"
            << "  state      " << c.state_size << " tokens, positions "
            << (c.state_pe_2d ? "2d, grid width " + std::to_string(c.state_pos_width()) : std::string("1d")) << "\n"
            << "  memory     " << c.local_mem_size << " x " << c.pose_retriever.dim << ", heads "
            << c.pose_retriever.num_heads << ", write/read blocks " << c.pose_retriever.write_blocks << "/"
            << c.pose_retriever.read_blocks << "\n";
  if (c.head_type == HeadType::Dpt) {
    std::cout << "  head       dpt: feature " << c.dpt.feature_dim << ", last " << c.dpt.last_dim << ", layers "
              << join(c.dpt.layer_dims) << ", hooks " << join(c.dpt.hooks) << ", channels self/cross/rgb "
              << c.dpt.channels_self << "/" << c.dpt.channels_cross << "/" << c.dpt.channels_rgb << "\n";
  } else {
    std::cout << "  head       linear: Mlp hidden " << c.linear_head_hidden << "\n";
  }
  std::cout << "  pose       head Mlp " << c.dec_embed_dim << " -> " << c.pose_head_hidden << " -> 7; final transform "
            << c.final_transform_blocks << " blocks, " << c.final_transform_heads << " heads; rgb head "
            << (c.rgb_head ? "yes" : "no") << "; depth/conf modes " << c.depth_mode << "/" << c.conf_mode << "\n";

  const auto file = afg::ref::SafeTensors::open(weights_path);
  std::map<std::string, int> dtypes;
  std::int64_t stored = 0;
  std::size_t bytes = 0;
  for (const auto& n : file.names()) {
    const auto& t = file.info(n);
    ++dtypes[afg::ref::dtype_name(t.dtype)];
    stored += t.numel();
    bytes += t.end - t.begin;
  }
  std::cout << "weights.safetensors: header validated; " << file.names().size() << " tensors, " << grouped(stored)
            << " values, " << grouped(static_cast<std::int64_t>(bytes)) << " data bytes;";
  for (const auto& [d, n] : dtypes) std::cout << " " << d << " x" << n;
  std::cout << "\n";
  for (const auto& [k, v] : file.metadata()) std::cout << "  metadata " << k << ": " << v << "\n";

  // The loader's own checks (throws on the first failure) ...
  const auto weights = afg::ref::Weights::from_safetensors(c, file);
  // ... and the list of what it binds, for the per-module table.
  RecordingSource rec;
  (void)afg::ref::Weights::bind(c, rec, nullptr);
  std::map<std::string, std::pair<std::int64_t, std::int64_t>> per_module;  // bound, stored
  std::vector<std::string> order;
  for (const auto& g : module_groups()) order.push_back(g.first);
  order.push_back("other");
  std::vector<std::string> unused;
  for (const auto& n : file.names()) {
    auto& e = per_module[module_of(n)];
    e.second += file.info(n).numel();
    if (rec.bound().count(n)) {
      e.first += file.info(n).numel();
    } else {
      unused.push_back(n);
    }
  }
  std::cout << "loader checks passed: " << rec.bound().size() << " tensors the network reads are present with the exact "
            << "shape and dtype F32/F16/BF16; " << grouped(static_cast<std::int64_t>(weights.parameter_count()))
            << " parameters bound\n";
  std::cout << "parameters per module (bound / stored):\n";
  for (const auto& m : order) {
    if (!per_module.count(m)) continue;
    const auto& e = per_module[m];
    std::cout << "  " << m << std::string(m.size() < 22 ? 22 - m.size() : 1, ' ') << grouped(e.first) << " / "
              << grouped(e.second) << "\n";
  }
  if (!unused.empty()) {
    std::cout << "stored but not read by the network: " << unused.size() << " tensors (e.g. " << unused.front()
              << "; the ray-map encoder is never run on images and the DPT layerN_rn entries duplicate layer_rn)\n";
  }
}

}  // namespace

void add_info_command(CLI::App& app) {
  auto dir = std::make_shared<std::string>();
  CLI::App* cmd = app.add_subcommand("info", "print a model folder's config, parameter counts and the loader's checks");
  cmd->add_option("--model", *dir, "model folder with config.json and weights.safetensors")->required();
  cmd->footer("example: afg info --model models/cut3r-512   (a folder written by tools/convert_checkpoint.py)");
  cmd->callback([dir]() {
    try {
      print_info(*dir);
    } catch (const std::exception& e) {
      throw CLI::RuntimeError(std::string("afg info: ") + e.what(), 1);
    }
  });
}

}  // namespace afg::cli

// 03_stream_folder.cpp — stream an image sequence through the reference CUT3R, one frame at a time, with a gate rule:
//   per frame  Ŝ_t = decoder(S_{t−1}, frame_t),   S_t = S_{t−1} + α_t · β_t ⊙ (Ŝ_t − S_{t−1})
//
//   03_stream_folder [INPUT [RULE [MODEL_DIR]]]
//     INPUT      a folder of PNG/JPEG images, a TUM or KITTI sequence, or a synthetic scene spec
//                (default: a 64x48 synthetic room whose camera holds still from frame 12 on)
//     RULE       a rule spec (default: afg-pose)
//     MODEL_DIR  a converted checkpoint (config.json + weights.safetensors); default: the tiny random-weight model
#include <cstdio>
#include <exception>
#include <string>

#include "eval/frame_source.hpp"
#include "eval/image.hpp"
#include "model/session.hpp"

int main(int argc, char** argv) try {
  const std::string input = argc > 1 ? argv[1] : "synthetic:room,frames=20,static=12:20,size=64x48,seed=1";
  const std::string rule = argc > 2 ? argv[2] : "afg-pose";
  const auto model = argc > 3 ? afg::ref::Model::load(argv[3]) : afg::ref::Model::random("tiny", 1);

  const auto source = afg::eval::open_source(input);
  afg::ref::Session session(model, rule);  // one small state per stream; the model is shared read-only
  afg::eval::PreprocessOptions prep;
  prep.size = argc > 3 ? 512 : 64;  // the model's long side (CUT3R-512: 512)

  std::printf("rule %s on %s\n frame  alpha   beta_mean  update_norm      tx       ty       tz\n", rule.c_str(),
              source->describe().c_str());
  while (const auto frame = source->next()) {
    const afg::eval::Preprocessed in = afg::eval::preprocess(frame->image, prep);
    const afg::ref::FrameResult& r = session.step({in.chw.data(), in.plan.height, in.plan.width});
    const auto& T = r.camera_to_world;  // row-major 4x4
    std::printf("%6lld  %.4f  %.4f     %.5f     %+.4f  %+.4f  %+.4f\n", static_cast<long long>(r.frame), r.alpha,
                r.report.beta_mean, r.report.update_norm, T[3], T[7], T[11]);
  }
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "03_stream_folder: %s\n", e.what());
  return 1;
}

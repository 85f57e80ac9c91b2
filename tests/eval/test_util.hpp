// Helpers for the afg::eval tests: a scratch folder removed at scope exit, and file helpers.
#pragma once

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>
#include <unistd.h>

#include <Eigen/Core>

namespace afg::eval::test {

class TempDir {
 public:
  TempDir() {
    static std::atomic<int> counter{0};
    path_ = std::filesystem::temp_directory_path() /
            ("afg_eval_test_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  std::string file(const std::string& name) const { return (path_ / name).string(); }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

/// RMSE of the positions est_i against gt_i (equal length, paired by index) after the best translation alone
/// (centroids matched), worked out here without the library's alignment code. A translation is one of the
/// similarities Sim(3) alignment chooses from, so this bounds any Sim(3)- or SE(3)-aligned ATE RMSE from above.
inline double translation_aligned_rmse(const std::vector<Eigen::Vector3d>& gt, const std::vector<Eigen::Vector3d>& est) {
  Eigen::Vector3d cg = Eigen::Vector3d::Zero(), ce = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < gt.size(); ++i) cg += gt[i], ce += est[i];
  cg /= double(gt.size()), ce /= double(gt.size());
  double sq = 0;
  for (std::size_t i = 0; i < gt.size(); ++i) sq += ((gt[i] - cg) - (est[i] - ce)).squaredNorm();
  return std::sqrt(sq / double(gt.size()));
}

inline void write_text(const std::string& path, const std::string& text) {
  std::ofstream(path, std::ios::binary) << text;
}

inline std::vector<unsigned char> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<unsigned char>((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

inline void write_bytes(const std::string& path, const std::vector<unsigned char>& b) {
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// The message of the exception that expr throws (empty when it does not throw).
template <class Fn>
std::string error_of(Fn fn) {
  try {
    fn();
  } catch (const std::exception& e) {
    return e.what();
  }
  return {};
}

}  // namespace afg::eval::test

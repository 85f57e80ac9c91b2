// Camera trajectories: TUM / KITTI files, timestamp association, Umeyama alignment, ATE and RPE.
//
// A Pose is a camera-to-world rigid transform T = [R t; 0 1] at a timestamp (seconds; frame index for KITTI).
//   TUM line:   timestamp tx ty tz qx qy qz qw      ('#' starts a comment line; fields split on space, tab, comma)
//   KITTI line: r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz   (row-major 3x4, timestamp = 0-based line index)
// Association (TUM benchmark associate.py): every pair (a, b) with |a − (b + offset)| < max_difference is a
// candidate; candidates are taken greedily by increasing difference, each timestamp used at most once; the result
// is sorted by the first timestamp. Default tolerance kDefaultMaxTimeDifference = 0.02 s.
// Alignment (Umeyama 1991): the similarity x ↦ s·R·x + t minimising Σ‖gt_i − (s·R·est_i + t)‖² over associated
// positions; se3 fixes s = 1, none is the identity.
// ATE_i = ‖gt_i − (s·R·est_i + t)‖ (metres); reported as RMSE, mean, median, max.
// RPE (TUM evaluate_rpe.py / evo, fixed delta of `rpe_delta` associated frames, default 1):
//   E_i = (G_i⁻¹ G_{i+δ})⁻¹ (P_i⁻¹ P_{i+δ}),  P = aligned estimate (so a Sim(3) scale also scales the motion),
//   rpe_trans_i = ‖trans(E_i)‖ (m),  rpe_rot_i = angle(rot(E_i)) (degrees); reported as RMSE, mean, median, max.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>
#include <string>
#include <utility>
#include <vector>

namespace afg::eval {

constexpr double kDefaultMaxTimeDifference = 0.02;  // seconds, as the TUM benchmark tools

struct Pose {
  double timestamp = 0.0;
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();   // camera-to-world, orthonormal, det +1
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();    // camera centre in world coordinates

  Eigen::Matrix4d matrix() const;
  static Pose from_matrix(double timestamp, const Eigen::Matrix4d& camera_to_world);
};
using Trajectory = std::vector<Pose>;

enum class TrajectoryFormat { kTum, kKitti };
TrajectoryFormat parse_trajectory_format(const std::string& name);  // "tum" | "kitti"

// Readers throw FormatError "<file>:<line>: <what was expected>, got '<line>'" on a malformed line.
Trajectory read_tum(const std::string& path);
Trajectory read_kitti(const std::string& path);
Trajectory read_trajectory(const std::string& path, TrajectoryFormat format);
// Writers throw IoError when the file cannot be written completely.
// One TUM line without the newline: "timestamp tx ty tz qx qy qz qw" (unit quaternion, w >= 0; %.6f / %.9g).
std::string tum_line(const Pose& pose);
void write_tum(const std::string& path, const Trajectory& trajectory);
void write_kitti(const std::string& path, const Trajectory& trajectory);
void write_trajectory(const std::string& path, const Trajectory& trajectory, TrajectoryFormat format);

// TUM RGB-D list files (rgb.txt, depth.txt): "timestamp filename" per line.
struct ListEntry {
  double timestamp = 0.0;
  std::string file;  // as written in the list, relative to the list's folder
};
std::vector<ListEntry> read_tum_list(const std::string& path);

// Pairs (index into first, index into second), sorted by first timestamp.
std::vector<std::pair<std::size_t, std::size_t>> associate(const std::vector<double>& first,
                                                           const std::vector<double>& second,
                                                           double max_difference = kDefaultMaxTimeDifference,
                                                           double offset = 0.0);

enum class Alignment { kSim3, kSe3, kNone };
Alignment parse_alignment(const std::string& name);  // "sim3" | "se3" | "none"
const char* to_string(Alignment a);

// x ↦ scale · rotation · x + translation.
struct Sim3 {
  double scale = 1.0;
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Eigen::Vector3d apply(const Eigen::Vector3d& x) const { return scale * (rotation * x) + translation; }
  Pose apply(const Pose& p) const;  // rotation ∘ R, scale·rotation·t + translation
};

// Least-squares similarity mapping src onto dst (equal sizes, ≥ 3 points for se3/sim3). Throws EvalError on
// mismatched sizes, too few points or (sim3) an estimate without spread.
Sim3 umeyama(const std::vector<Eigen::Vector3d>& src, const std::vector<Eigen::Vector3d>& dst, bool with_scale);
Sim3 align(const std::vector<Eigen::Vector3d>& src, const std::vector<Eigen::Vector3d>& dst, Alignment alignment);

struct ErrorStats {
  double rmse = 0, mean = 0, median = 0, max = 0, min = 0, std = 0;  // median: mean of the two middle values
  std::size_t count = 0;
};
ErrorStats error_stats(std::vector<double> errors);

struct TrajectoryEvalOptions {
  Alignment alignment = Alignment::kSim3;
  double max_time_difference = kDefaultMaxTimeDifference;
  std::size_t rpe_delta = 1;  // in associated frames
};

struct TrajectoryMetrics {
  std::size_t gt_poses = 0, est_poses = 0, matched = 0;
  Sim3 alignment;
  ErrorStats ate;          // metres
  ErrorStats rpe_trans;    // metres per delta
  ErrorStats rpe_rot_deg;  // degrees per delta
};

// Associates by timestamp, aligns, and computes ATE and RPE. Throws EvalError when fewer than 3 (2 for
// --align none) poses associate.
TrajectoryMetrics evaluate_trajectory(const Trajectory& gt, const Trajectory& est,
                                      const TrajectoryEvalOptions& options = {});

// Per-pose ATE after one alignment of the full (already associated, equal-length) pair.
std::vector<double> ate_errors(const Trajectory& gt, const Trajectory& est, const Sim3& alignment);
// Cumulative ATE RMSE: element k is the ATE RMSE of poses [0, k] with the alignment re-estimated on that prefix
// (k < 2 gives 0 for se3/sim3 prefixes too short to align). For equal-length associated trajectories.
std::vector<double> cumulative_ate_rmse(const Trajectory& gt, const Trajectory& est, Alignment alignment);

// Rotation angle of a rotation matrix in radians, robust near 0 and π.
double rotation_angle(const Eigen::Matrix3d& r);

}  // namespace afg::eval

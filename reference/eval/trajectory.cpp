#include "eval/trajectory.hpp"

#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <numeric>
#include <tuple>

#include "eval/error.hpp"
#include "eval/text_util.hpp"

namespace afg::eval {
namespace {

using detail::parse_double;
using detail::quote_line;

[[noreturn]] void line_error(const std::string& path, std::size_t line_no, const std::string& expected,
                             const std::string& line) {
  throw FormatError(path + ":" + std::to_string(line_no) + ": expected " + expected + ", got " + quote_line(line));
}

// Nearest rotation (Frobenius) to m; false when m is far from a rotation.
bool project_to_rotation(const Eigen::Matrix3d& m, Eigen::Matrix3d& r, double tolerance) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d u = svd.matrixU(), v = svd.matrixV();
  if ((u * v.transpose()).determinant() < 0) u.col(2) *= -1.0;
  r = u * v.transpose();
  const Eigen::Vector3d s = svd.singularValues();
  return m.determinant() > 0 && (s.array() - 1.0).abs().maxCoeff() < tolerance;
}

void check_written(std::ofstream& out, const std::string& path) {
  out.flush();
  if (!out) throw IoError("could not write '" + path + "' completely (disk full or not writable?)");
}

std::ofstream open_out(const std::string& path) {
  std::ofstream out(path, std::ios::trunc);
  if (!out) throw IoError("cannot open '" + path + "' for writing");
  return out;
}

}  // namespace

Eigen::Matrix4d Pose::matrix() const {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() = rotation;
  m.topRightCorner<3, 1>() = translation;
  return m;
}

Pose Pose::from_matrix(double timestamp, const Eigen::Matrix4d& m) {
  Pose p;
  p.timestamp = timestamp;
  p.rotation = m.topLeftCorner<3, 3>();
  p.translation = m.topRightCorner<3, 1>();
  return p;
}

TrajectoryFormat parse_trajectory_format(const std::string& name) {
  if (name == "tum") return TrajectoryFormat::kTum;
  if (name == "kitti") return TrajectoryFormat::kKitti;
  throw FormatError("unknown trajectory format '" + name + "' (expected tum or kitti)");
}

Trajectory read_tum(const std::string& path) {
  Trajectory out;
  detail::for_each_data_line(path, [&](const std::string& line, std::size_t line_no) {
    const auto f = detail::split_fields(line);
    if (f.size() != 8) line_error(path, line_no, "8 fields 'timestamp tx ty tz qx qy qz qw' (" + std::to_string(f.size()) + " found)", line);
    double v[8];
    for (int i = 0; i < 8; ++i)
      if (!parse_double(f[i], v[i])) line_error(path, line_no, "a finite number in field " + std::to_string(i + 1) + " ('" + f[i] + "')", line);
    const Eigen::Quaterniond q(v[7], v[4], v[5], v[6]);
    const double n = q.norm();
    if (!(n > 1e-6)) line_error(path, line_no, "a non-zero quaternion", line);
    Pose p;
    p.timestamp = v[0];
    p.translation = Eigen::Vector3d(v[1], v[2], v[3]);
    p.rotation = q.normalized().toRotationMatrix();
    out.push_back(p);
  });
  return out;
}

Trajectory read_kitti(const std::string& path) {
  Trajectory out;
  detail::for_each_data_line(path, [&](const std::string& line, std::size_t line_no) {
    const auto f = detail::split_fields(line);
    if (f.size() != 12) line_error(path, line_no, "12 numbers (a row-major 3x4 pose; " + std::to_string(f.size()) + " found)", line);
    Eigen::Matrix<double, 3, 4> m;
    for (int i = 0; i < 12; ++i) {
      double v = 0;
      if (!parse_double(f[i], v)) line_error(path, line_no, "a finite number in field " + std::to_string(i + 1) + " ('" + f[i] + "')", line);
      m(i / 4, i % 4) = v;
    }
    Pose p;
    p.timestamp = static_cast<double>(out.size());
    if (!project_to_rotation(m.leftCols<3>(), p.rotation, 1e-2))
      line_error(path, line_no, "a rotation block (orthonormal, det +1)", line);
    p.translation = m.col(3);
    out.push_back(p);
  });
  return out;
}

Trajectory read_trajectory(const std::string& path, TrajectoryFormat format) {
  return format == TrajectoryFormat::kTum ? read_tum(path) : read_kitti(path);
}

std::string tum_line(const Pose& p) {
  Eigen::Quaterniond q(p.rotation);
  q.normalize();
  if (q.w() < 0) q.coeffs() *= -1.0;  // canonical hemisphere
  char buf[256];
  std::snprintf(buf, sizeof buf, "%.6f %.9g %.9g %.9g %.9g %.9g %.9g %.9g", p.timestamp, p.translation.x(),
                p.translation.y(), p.translation.z(), q.x(), q.y(), q.z(), q.w());
  return buf;
}

void write_tum(const std::string& path, const Trajectory& trajectory) {
  auto out = open_out(path);
  out << "# timestamp tx ty tz qx qy qz qw\n";
  for (const Pose& p : trajectory) out << tum_line(p) << '\n';
  check_written(out, path);
}

void write_kitti(const std::string& path, const Trajectory& trajectory) {
  auto out = open_out(path);
  char buf[64];
  for (const Pose& p : trajectory) {
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 4; ++c) {
        const double v = c < 3 ? p.rotation(r, c) : p.translation(r);
        std::snprintf(buf, sizeof buf, "%.9e", v);
        out << buf << (r == 2 && c == 3 ? "\n" : " ");
      }
    }
  }
  check_written(out, path);
}

void write_trajectory(const std::string& path, const Trajectory& trajectory, TrajectoryFormat format) {
  if (format == TrajectoryFormat::kTum)
    write_tum(path, trajectory);
  else
    write_kitti(path, trajectory);
}

std::vector<ListEntry> read_tum_list(const std::string& path) {
  std::vector<ListEntry> out;
  detail::for_each_data_line(path, [&](const std::string& line, std::size_t line_no) {
    // Only space/tab separate here: file names may contain commas.
    std::vector<std::string> f;
    {
      std::string cur;
      for (char ch : line) {
        if (ch == ' ' || ch == '\t' || ch == '\r') {
          if (!cur.empty()) f.push_back(std::move(cur)), cur.clear();
        } else {
          cur.push_back(ch);
        }
      }
      if (!cur.empty()) f.push_back(std::move(cur));
    }
    if (f.size() != 2) line_error(path, line_no, "2 fields 'timestamp filename' (" + std::to_string(f.size()) + " found)", line);
    ListEntry e;
    if (!parse_double(f[0], e.timestamp)) line_error(path, line_no, "a finite timestamp ('" + f[0] + "')", line);
    e.file = f[1];
    out.push_back(std::move(e));
  });
  return out;
}

std::vector<std::pair<std::size_t, std::size_t>> associate(const std::vector<double>& first,
                                                           const std::vector<double>& second, double max_difference,
                                                           double offset) {
  // Candidates within the tolerance, found by binary search in the sorted second list.
  std::vector<std::size_t> order(second.size());
  std::iota(order.begin(), order.end(), std::size_t{0});
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return second[a] < second[b]; });
  std::vector<double> sorted(second.size());
  for (std::size_t i = 0; i < order.size(); ++i) sorted[i] = second[order[i]] + offset;

  std::vector<std::tuple<double, double, double, std::size_t, std::size_t>> cand;  // diff, a, b, ia, ib
  for (std::size_t ia = 0; ia < first.size(); ++ia) {
    const double a = first[ia];
    auto it = std::lower_bound(sorted.begin(), sorted.end(), a - max_difference);
    for (; it != sorted.end() && *it <= a + max_difference; ++it) {
      const double d = std::abs(a - *it);
      if (d < max_difference) {
        const std::size_t ib = order[static_cast<std::size_t>(it - sorted.begin())];
        cand.emplace_back(d, a, second[ib], ia, ib);
      }
    }
  }
  std::sort(cand.begin(), cand.end());
  std::vector<char> used_a(first.size(), 0), used_b(second.size(), 0);
  std::vector<std::pair<std::size_t, std::size_t>> out;
  for (const auto& c : cand) {
    const std::size_t ia = std::get<3>(c), ib = std::get<4>(c);
    if (used_a[ia] || used_b[ib]) continue;
    used_a[ia] = used_b[ib] = 1;
    out.emplace_back(ia, ib);
  }
  std::sort(out.begin(), out.end(), [&](const auto& x, const auto& y) {
    return first[x.first] < first[y.first] || (first[x.first] == first[y.first] && x.first < y.first);
  });
  return out;
}

Alignment parse_alignment(const std::string& name) {
  if (name == "sim3") return Alignment::kSim3;
  if (name == "se3") return Alignment::kSe3;
  if (name == "none") return Alignment::kNone;
  throw FormatError("unknown alignment '" + name + "' (expected sim3, se3 or none)");
}

const char* to_string(Alignment a) {
  switch (a) {
    case Alignment::kSim3: return "sim3";
    case Alignment::kSe3: return "se3";
    default: return "none";
  }
}

Pose Sim3::apply(const Pose& p) const {
  Pose q;
  q.timestamp = p.timestamp;
  q.rotation = rotation * p.rotation;
  q.translation = apply(p.translation);
  return q;
}

Sim3 umeyama(const std::vector<Eigen::Vector3d>& src, const std::vector<Eigen::Vector3d>& dst, bool with_scale) {
  if (src.size() != dst.size())
    throw EvalError("umeyama: " + std::to_string(src.size()) + " source points but " + std::to_string(dst.size()) + " target points");
  if (src.size() < 3) throw EvalError("umeyama: need at least 3 point pairs, got " + std::to_string(src.size()));
  const double n = static_cast<double>(src.size());
  Eigen::Vector3d mu_s = Eigen::Vector3d::Zero(), mu_d = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < src.size(); ++i) mu_s += src[i], mu_d += dst[i];
  mu_s /= n;
  mu_d /= n;
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  double var_s = 0;
  for (std::size_t i = 0; i < src.size(); ++i) {
    const Eigen::Vector3d a = src[i] - mu_s, b = dst[i] - mu_d;
    cov += b * a.transpose();
    var_s += a.squaredNorm();
  }
  cov /= n;
  var_s /= n;
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d s_mat = Eigen::Matrix3d::Identity();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0) s_mat(2, 2) = -1.0;
  Sim3 out;
  out.rotation = svd.matrixU() * s_mat * svd.matrixV().transpose();
  if (with_scale) {
    if (!(var_s > 1e-18))
      throw EvalError("umeyama: the estimated positions have no spread (all equal); a Sim(3) scale is undefined");
    out.scale = (svd.singularValues().asDiagonal() * s_mat).trace() / var_s;
  }
  out.translation = mu_d - out.scale * out.rotation * mu_s;
  return out;
}

Sim3 align(const std::vector<Eigen::Vector3d>& src, const std::vector<Eigen::Vector3d>& dst, Alignment alignment) {
  if (alignment == Alignment::kNone) return Sim3{};
  return umeyama(src, dst, alignment == Alignment::kSim3);
}

ErrorStats error_stats(std::vector<double> e) {
  ErrorStats s;
  s.count = e.size();
  if (e.empty()) return s;
  double sum = 0, sq = 0;
  for (double v : e) sum += v, sq += v * v;
  const double n = static_cast<double>(e.size());
  s.mean = sum / n;
  s.rmse = std::sqrt(sq / n);
  s.std = std::sqrt(std::max(0.0, sq / n - s.mean * s.mean));
  std::sort(e.begin(), e.end());
  s.min = e.front();
  s.max = e.back();
  const std::size_t m = e.size() / 2;
  s.median = e.size() % 2 ? e[m] : 0.5 * (e[m - 1] + e[m]);
  return s;
}

double rotation_angle(const Eigen::Matrix3d& r) {
  const Eigen::Quaterniond q(r);
  return 2.0 * std::atan2(q.vec().norm(), std::abs(q.w()));
}

std::vector<double> ate_errors(const Trajectory& gt, const Trajectory& est, const Sim3& alignment) {
  if (gt.size() != est.size())
    throw EvalError("ATE: " + std::to_string(gt.size()) + " ground-truth poses but " + std::to_string(est.size()) + " estimates");
  std::vector<double> e(gt.size());
  for (std::size_t i = 0; i < gt.size(); ++i) e[i] = (gt[i].translation - alignment.apply(est[i].translation)).norm();
  return e;
}

TrajectoryMetrics evaluate_trajectory(const Trajectory& gt, const Trajectory& est, const TrajectoryEvalOptions& opt) {
  std::vector<double> tg(gt.size()), te(est.size());
  for (std::size_t i = 0; i < gt.size(); ++i) tg[i] = gt[i].timestamp;
  for (std::size_t i = 0; i < est.size(); ++i) te[i] = est[i].timestamp;
  const auto pairs = associate(te, tg, opt.max_time_difference);
  TrajectoryMetrics m;
  m.gt_poses = gt.size();
  m.est_poses = est.size();
  m.matched = pairs.size();
  const std::size_t need = opt.alignment == Alignment::kNone ? 2 : 3;
  if (pairs.size() < need)
    throw EvalError("only " + std::to_string(pairs.size()) + " of " + std::to_string(est.size()) +
                    " estimated poses associate with a ground-truth timestamp within " +
                    std::to_string(opt.max_time_difference) + " s (need at least " + std::to_string(need) + ")");
  Trajectory g, p;
  std::vector<Eigen::Vector3d> pg, pe;
  for (const auto& [ie, ig] : pairs) {
    g.push_back(gt[ig]);
    p.push_back(est[ie]);
    pg.push_back(gt[ig].translation);
    pe.push_back(est[ie].translation);
  }
  m.alignment = align(pe, pg, opt.alignment);
  m.ate = error_stats(ate_errors(g, p, m.alignment));
  const std::size_t d = std::max<std::size_t>(1, opt.rpe_delta);
  std::vector<double> et, er;
  for (std::size_t i = 0; i + d < g.size(); ++i) {
    const Eigen::Matrix4d rel_g = g[i].matrix().inverse() * g[i + d].matrix();
    const Eigen::Matrix4d rel_e = m.alignment.apply(p[i]).matrix().inverse() * m.alignment.apply(p[i + d]).matrix();
    const Eigen::Matrix4d e = rel_g.inverse() * rel_e;
    et.push_back(e.topRightCorner<3, 1>().norm());
    er.push_back(rotation_angle(e.topLeftCorner<3, 3>()) * 180.0 / 3.14159265358979323846);
  }
  m.rpe_trans = error_stats(et);
  m.rpe_rot_deg = error_stats(er);
  return m;
}

std::vector<double> cumulative_ate_rmse(const Trajectory& gt, const Trajectory& est, Alignment alignment) {
  if (gt.size() != est.size())
    throw EvalError("cumulative ATE: " + std::to_string(gt.size()) + " ground-truth poses but " + std::to_string(est.size()) + " estimates");
  std::vector<double> out(gt.size(), 0.0);
  std::vector<Eigen::Vector3d> pg, pe;
  for (std::size_t k = 0; k < gt.size(); ++k) {
    pg.push_back(gt[k].translation);
    pe.push_back(est[k].translation);
    Sim3 s;
    if (alignment != Alignment::kNone) {
      if (k < 2) continue;
      try {
        s = align(pe, pg, alignment);
      } catch (const EvalError&) {
        continue;  // an estimate without spread yet: leave 0
      }
    }
    double sq = 0;
    for (std::size_t i = 0; i <= k; ++i) sq += (pg[i] - s.apply(pe[i])).squaredNorm();
    out[k] = std::sqrt(sq / static_cast<double>(k + 1));
  }
  return out;
}

}  // namespace afg::eval

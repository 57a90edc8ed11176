#include "coprocessor/undistort.hpp"

#include <cstddef>

#include "common/geometry.hpp"

namespace qlio::coprocessor {
namespace {

/// One interval [t0, t1] between consecutive motion samples, precomputed for interpolation:
/// T(t) = (R0 Exp(a phi), p0 + a dp) with a = (t - t0) / (t1 - t0).
struct Segment {
  double t0_s = 0.0, t1_s = 0.0;
  double inv_dt_per_s = 0.0;  ///< 0 for a zero-length interval (holds the head sample)
  Eigen::Matrix3d R0 = Eigen::Matrix3d::Identity();
  Eigen::Vector3d phi_rad = Eigen::Vector3d::Zero();  ///< Log(R0^T R1)
  Eigen::Vector3d p0_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d dp_m = Eigen::Vector3d::Zero();  ///< p1 - p0
};

/// Segments of a motion with at least two samples; a single sample gives one constant segment.
std::vector<Segment> make_segments(const IntraScanMotion& motion) {
  std::vector<Segment> segments;
  if (motion.empty()) return segments;
  if (motion.size() == 1) {
    Segment s;
    s.t0_s = s.t1_s = motion[0].t_rel_end_s;
    s.R0 = motion[0].T_end_body.linear();
    s.p0_m = motion[0].T_end_body.translation();
    segments.push_back(s);
    return segments;
  }
  segments.reserve(motion.size() - 1);
  for (size_t i = 0; i + 1 < motion.size(); ++i) {
    const RelativePoseSample &a = motion[i], &b = motion[i + 1];
    Segment s;
    s.t0_s = a.t_rel_end_s;
    s.t1_s = b.t_rel_end_s;
    const double dt_s = b.t_rel_end_s - a.t_rel_end_s;
    s.inv_dt_per_s = dt_s > 0.0 ? 1.0 / dt_s : 0.0;
    s.R0 = a.T_end_body.linear();
    s.phi_rad = common::so3_log(s.R0.transpose() * b.T_end_body.linear());
    s.p0_m = a.T_end_body.translation();
    s.dp_m = b.T_end_body.translation() - s.p0_m;
    segments.push_back(s);
  }
  return segments;
}

/// The segment used for time t: the first one that ends at or after t, else the last one (so
/// times before the first sample extrapolate the first segment, after the last the last one).
size_t segment_for(const std::vector<Segment>& segments, double t_s, size_t from) {
  size_t i = from;
  while (i + 1 < segments.size() && segments[i].t1_s < t_s) ++i;
  return i;
}

Eigen::Isometry3d evaluate(const Segment& s, double t_s) {
  const double a = (t_s - s.t0_s) * s.inv_dt_per_s;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = s.R0 * common::so3_exp(a * s.phi_rad);
  T.translation() = s.p0_m + a * s.dp_m;
  return T;
}

}  // namespace

Eigen::Isometry3d interpolate_motion(const IntraScanMotion& motion, double t_rel_end_s) {
  const std::vector<Segment> segments = make_segments(motion);
  if (segments.empty()) return Eigen::Isometry3d::Identity();
  return evaluate(segments[segment_for(segments, t_rel_end_s, 0)], t_rel_end_s);
}

void undistort(TimedCloud& cloud, const IntraScanMotion& motion,
               const Eigen::Isometry3d& T_body_lidar) {
  const std::vector<Segment> segments = make_segments(motion);
  if (segments.empty() || cloud.empty()) return;
  const Eigen::Isometry3d T_lidar_body = T_body_lidar.inverse();
  const Eigen::Matrix3d R_lidar_body = T_lidar_body.linear();
  // Per segment, T_LB T_end_body(t) T_BL p = M Exp(a phi) q + c + a d with q = T_BL p,
  // M = R_LB R0, c = R_LB p0 + t_LB and d = R_LB dp.
  struct Frame {
    Eigen::Matrix3d M;
    Eigen::Vector3d c_m, d_m;
  };
  std::vector<Frame> frames(segments.size());
  for (size_t i = 0; i < segments.size(); ++i) {
    frames[i].M = R_lidar_body * segments[i].R0;
    frames[i].c_m = R_lidar_body * segments[i].p0_m + T_lidar_body.translation();
    frames[i].d_m = R_lidar_body * segments[i].dp_m;
  }
  size_t seg = 0;
  // Points of one firing (an Ouster column) share their time: for a run of them the whole
  // transform is composed once and applied in float; a lone point time (a Livox point) applies
  // the factors directly, which is cheaper than composing them.
  double cached_t_s = 0.0;
  bool have_cache = false, composed = false;
  RotationIncrement E;
  Eigen::Vector3d t_m = Eigen::Vector3d::Zero();
  Eigen::Matrix3f R_run = Eigen::Matrix3f::Identity();
  Eigen::Vector3f t_run = Eigen::Vector3f::Zero();
  for (size_t i = 0; i < cloud.size(); ++i) {
    TimedPoint& point = cloud[i];
    const double t_s = point.t_rel_end_s;
    if (!have_cache || t_s != cached_t_s) {
      if (have_cache && t_s < cached_t_s) seg = 0;  // unsorted input: search again from the start
      seg = segment_for(segments, t_s, seg);
      const double a = (t_s - segments[seg].t0_s) * segments[seg].inv_dt_per_s;
      E = RotationIncrement(a * segments[seg].phi_rad);
      t_m = frames[seg].c_m + a * frames[seg].d_m;
      cached_t_s = t_s;
      have_cache = true;
      composed = i + 1 < cloud.size() && cloud[i + 1].t_rel_end_s == point.t_rel_end_s;
      if (composed) {
        Eigen::Matrix3d R;
        for (int c = 0; c < 3; ++c)
          R.col(c) = frames[seg].M * E.apply(T_body_lidar.linear().col(c));
        R_run = R.cast<float>();
        t_run = (frames[seg].M * E.apply(T_body_lidar.translation()) + t_m).cast<float>();
      }
    }
    if (composed) {
      point.p_lidar = R_run * point.p_lidar + t_run;
    } else {
      const Eigen::Vector3d q_m = T_body_lidar * point.p_lidar.cast<double>();
      point.p_lidar = (frames[seg].M * E.apply(q_m) + t_m).cast<float>();
    }
  }
}

}  // namespace qlio::coprocessor

#include "dataset/sim_scene.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "dataset/sim_random.hpp"
#include "dataset/sim_trajectory.hpp"

namespace qlio::dataset {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kMinHit_m = 1e-6;

bool intersect_box(const Primitive& b, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                   RayHit& hit) {
  const double c = b.cos_yaw, s = b.sin_yaw;
  const Eigen::Vector3d rel = o - b.center_m;
  // Ray in the box frame (rotate by -yaw about z).
  const Eigen::Vector3d ol(c * rel.x() + s * rel.y(), -s * rel.x() + c * rel.y(), rel.z());
  const Eigen::Vector3d dl(c * d.x() + s * d.y(), -s * d.x() + c * d.y(), d.z());
  double t_near = -kInf, t_far = kInf;
  int axis = -1;
  for (int k = 0; k < 3; ++k) {
    if (std::abs(dl[k]) < 1e-15) {
      if (std::abs(ol[k]) > b.half_m[k]) return false;
      continue;
    }
    double t0 = (-b.half_m[k] - ol[k]) / dl[k], t1 = (b.half_m[k] - ol[k]) / dl[k];
    if (t0 > t1) std::swap(t0, t1);
    if (t0 > t_near) {
      t_near = t0;
      axis = k;
    }
    t_far = std::min(t_far, t1);
    if (t_near > t_far) return false;
  }
  if (t_near < kMinHit_m || axis < 0) return false;  // behind, or origin inside the box
  Eigen::Vector3d n_local = Eigen::Vector3d::Zero();
  n_local[axis] = dl[axis] > 0.0 ? -1.0 : 1.0;
  hit.range_m = t_near;
  hit.normal = {c * n_local.x() - s * n_local.y(), s * n_local.x() + c * n_local.y(), n_local.z()};
  hit.reflectivity = b.reflectivity;
  return true;
}

bool intersect_cylinder(const Primitive& cyl, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                        RayHit& hit) {
  const double r = cyl.half_m.x(), z_lo = cyl.center_m.z() - cyl.half_m.z();
  const double z_hi = cyl.center_m.z() + cyl.half_m.z();
  const double ox = o.x() - cyl.center_m.x(), oy = o.y() - cyl.center_m.y();
  const double a = d.x() * d.x() + d.y() * d.y();
  double best = kInf;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  if (a > 1e-18) {  // side wall
    const double b = ox * d.x() + oy * d.y(), c = ox * ox + oy * oy - r * r;
    const double disc = b * b - a * c;
    if (disc < 0.0) return false;  // an upright cylinder's caps lie inside its side's shadow
    const double t = (-b - std::sqrt(disc)) / a;
    const double z = o.z() + t * d.z();
    if (t > kMinHit_m && z >= z_lo && z <= z_hi) {
      best = t;
      normal = Eigen::Vector3d(ox + t * d.x(), oy + t * d.y(), 0.0) / r;
    }
  }
  if (d.z() < 0.0 && o.z() > z_hi) {  // top cap, seen from above
    const double t = (z_hi - o.z()) / d.z();
    const double px = ox + t * d.x(), py = oy + t * d.y();
    if (t > kMinHit_m && t < best && px * px + py * py <= r * r) {
      best = t;
      normal = Eigen::Vector3d::UnitZ();
    }
  }
  if (best == kInf) return false;
  hit.range_m = best;
  hit.normal = normal;
  hit.reflectivity = cyl.reflectivity;
  return true;
}

bool intersect_ellipsoid(const Primitive& e, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                         RayHit& hit) {
  const Eigen::Vector3d inv = e.half_m.cwiseInverse();
  const Eigen::Vector3d os = (o - e.center_m).cwiseProduct(inv), ds = d.cwiseProduct(inv);
  const double a = ds.squaredNorm(), b = os.dot(ds), c = os.squaredNorm() - 1.0;
  const double disc = b * b - a * c;
  if (disc < 0.0) return false;
  const double t = (-b - std::sqrt(disc)) / a;
  if (t < kMinHit_m) return false;
  const Eigen::Vector3d p = os + t * ds;
  hit.range_m = t;
  hit.normal = p.cwiseProduct(inv).normalized();
  hit.reflectivity = e.reflectivity;
  return true;
}

// --- scene generation -----------------------------------------------------------------------

// Route samples in a coarse hash grid, for "how far is this from the road" queries.
class RouteIndex {
 public:
  RouteIndex(const SimTrajectory& traj, double cell_m) : cell_m_(cell_m) {
    constexpr int kSamples = 4096;
    for (int i = 0; i < kSamples; ++i) points_.push_back(traj.route_xy(kTwoPi * i / kSamples));
    lo_ = hi_ = points_.front();
    for (const auto& p : points_) {
      lo_ = lo_.cwiseMin(p);
      hi_ = hi_.cwiseMax(p);
    }
    nx_ = static_cast<int>((hi_.x() - lo_.x()) / cell_m_) + 1;
    ny_ = static_cast<int>((hi_.y() - lo_.y()) / cell_m_) + 1;
    cells_.resize(static_cast<size_t>(nx_ * ny_));
    for (uint32_t i = 0; i < points_.size(); ++i) cells_[cell_of(points_[i])].push_back(i);
  }

  /// Distance to the route centreline (exact within `reach`, otherwise >= reach).
  double distance_m(const Eigen::Vector2d& p, double reach_m) const {
    const int r = static_cast<int>(std::ceil(reach_m / cell_m_));
    const int cx = static_cast<int>(std::floor((p.x() - lo_.x()) / cell_m_));
    const int cy = static_cast<int>(std::floor((p.y() - lo_.y()) / cell_m_));
    double best2 = reach_m * reach_m;
    for (int y = std::max(0, cy - r); y <= std::min(ny_ - 1, cy + r); ++y) {
      for (int x = std::max(0, cx - r); x <= std::min(nx_ - 1, cx + r); ++x) {
        for (uint32_t i : cells_[static_cast<size_t>(y * nx_ + x)]) {
          best2 = std::min(best2, (points_[i] - p).squaredNorm());
        }
      }
    }
    return std::sqrt(best2);
  }

  const std::vector<Eigen::Vector2d>& points() const { return points_; }
  Eigen::Vector2d lo() const { return lo_; }
  Eigen::Vector2d hi() const { return hi_; }

 private:
  size_t cell_of(const Eigen::Vector2d& p) const {
    const int x = std::clamp(static_cast<int>((p.x() - lo_.x()) / cell_m_), 0, nx_ - 1);
    const int y = std::clamp(static_cast<int>((p.y() - lo_.y()) / cell_m_), 0, ny_ - 1);
    return static_cast<size_t>(y * nx_ + x);
  }

  double cell_m_;
  std::vector<Eigen::Vector2d> points_;
  Eigen::Vector2d lo_, hi_;
  int nx_ = 0, ny_ = 0;
  std::vector<std::vector<uint32_t>> cells_;
};

// Smooth "how built-up is it here" field in [0, 1]; low values leave open, sparse areas.
class DensityField {
 public:
  explicit DensityField(SimRandom& rng) {
    for (auto& w : waves_) {
      const double dir = rng.uniform(0.0, kTwoPi), wavelength = rng.uniform(120.0, 300.0);
      w = {kTwoPi / wavelength * Eigen::Vector2d(std::cos(dir), std::sin(dir)), 0.0,
           rng.uniform(0.0, kTwoPi)};
    }
  }
  double at(const Eigen::Vector2d& p) const {
    double v = 0.55;
    for (const auto& w : waves_) v += 0.35 * std::sin(w.k_radpm.dot(p) + w.phase_rad);
    return std::clamp(v, 0.0, 1.0);
  }

 private:
  std::array<TerrainWave, 3> waves_;
};

class SceneBuilder {
 public:
  SceneBuilder(const SimTrajectory& traj, uint64_t seed, const SceneConfig& config)
      : traj_(traj),
        config_(config),
        rng_(derive_seed(seed, 2)),
        route_(traj, 10.0),
        density_(rng_) {
    lo_ = route_.lo() - Eigen::Vector2d::Constant(config.margin_m);
    hi_ = route_.hi() + Eigen::Vector2d::Constant(config.margin_m);
  }

  std::vector<Primitive> build() {
    add_roadside();
    const double area_ha = (hi_ - lo_).prod() / 1e4;
    scatter(area_ha * config_.buildings_per_ha, [this](const Eigen::Vector2d& p) { building(p); });
    scatter(area_ha * config_.walls_per_ha, [this](const Eigen::Vector2d& p) { wall(p); });
    scatter(area_ha * config_.trees_per_ha, [this](const Eigen::Vector2d& p) { tree(p); });
    scatter(area_ha * config_.poles_per_ha, [this](const Eigen::Vector2d& p) { pole(p, 0.0); });
    return std::move(prims_);
  }

 private:
  double ground_at(const Eigen::Vector2d& p) const { return traj_.ground().height_m(p); }
  bool clear_of_route(const Eigen::Vector2d& p, double footprint_m, double clearance_m) const {
    return route_.distance_m(p, clearance_m + footprint_m + 1.0) >= clearance_m + footprint_m;
  }

  template <typename Place>
  void scatter(double count, Place place) {
    const auto n = static_cast<int>(count);
    for (int i = 0; i < n; ++i) {
      const Eigen::Vector2d p(rng_.uniform(lo_.x(), hi_.x()), rng_.uniform(lo_.y(), hi_.y()));
      if (rng_.uniform() < density_.at(p)) place(p);
    }
  }

  void add(PrimitiveKind kind, SceneObject object, const Eigen::Vector3d& c,
           const Eigen::Vector3d& half, double yaw, float refl) {
    Primitive p;
    p.kind = kind;
    p.object = object;
    p.center_m = c;
    p.half_m = half;
    p.yaw_rad = yaw;
    p.reflectivity = refl;
    prims_.push_back(p);
  }

  void building(const Eigen::Vector2d& p) {
    const Eigen::Vector3d half(rng_.uniform(5.0, 18.0), rng_.uniform(4.0, 12.0),
                               rng_.uniform(2.5, 11.0));
    if (!clear_of_route(p, half.head<2>().norm(), config_.clearance_m)) return;
    const double base = ground_at(p) - 1.0;  // sunk into the slope
    add(PrimitiveKind::kBox, SceneObject::kBuilding, {p.x(), p.y(), base + half.z()}, half,
        rng_.uniform(0.0, kTwoPi), static_cast<float>(rng_.uniform(0.3, 0.7)));
  }

  void wall(const Eigen::Vector2d& p) {
    const Eigen::Vector3d half(rng_.uniform(4.0, 15.0), 0.15, rng_.uniform(0.8, 1.6));
    if (!clear_of_route(p, half.x(), config_.clearance_m)) return;
    const double base = ground_at(p) - 0.5;
    add(PrimitiveKind::kBox, SceneObject::kWall, {p.x(), p.y(), base + half.z()}, half,
        rng_.uniform(0.0, kTwoPi), 0.4f);
  }

  void tree(const Eigen::Vector2d& p) {
    const double crown_r = rng_.uniform(1.5, 3.5), crown_h = rng_.uniform(1.5, 3.0);
    if (!clear_of_route(p, crown_r, config_.clearance_m - 2.0)) return;
    const double trunk_r = rng_.uniform(0.15, 0.35), trunk_h = rng_.uniform(2.0, 3.5);
    const double base = ground_at(p) - 0.5;
    add(PrimitiveKind::kCylinder, SceneObject::kTrunk, {p.x(), p.y(), base + 0.5 * trunk_h + 0.25},
        {trunk_r, trunk_r, 0.5 * trunk_h + 0.25}, 0.0, 0.3f);
    add(PrimitiveKind::kEllipsoid, SceneObject::kCrown,
        {p.x(), p.y(), base + 0.5 + trunk_h + 0.6 * crown_h}, {crown_r, crown_r, crown_h}, 0.0,
        0.45f);
  }

  void pole(const Eigen::Vector2d& p, double min_clearance_m) {
    const double r = rng_.uniform(0.08, 0.18), h = rng_.uniform(4.0, 8.0);
    if (!clear_of_route(p, r, std::max(min_clearance_m, config_.road_half_width_m + 1.0))) return;
    const double base = ground_at(p) - 0.5;
    add(PrimitiveKind::kCylinder, SceneObject::kPole, {p.x(), p.y(), base + 0.5 * h},
        {r, r, 0.5 * h}, 0.0, 0.55f);
  }

  // Curbs, street poles and parked cars follow the road where the campus is built up.
  void add_roadside() {
    const auto& pts = route_.points();
    double since_curb = 0.0, since_pole = 0.0, since_car = 0.0;
    for (size_t i = 0; i < pts.size(); ++i) {
      const Eigen::Vector2d a = pts[i], b = pts[(i + 1) % pts.size()];
      const double step = (b - a).norm();
      const Eigen::Vector2d t = (b - a) / step, n(-t.y(), t.x());
      since_curb += step;
      since_pole += step;
      since_car += step;
      const bool built_up = density_.at(a) > 0.35;
      if (since_curb >= config_.curb_segment_m) {
        since_curb = 0.0;
        if (built_up) curbs(a, t, n);
      }
      if (since_pole >= config_.roadside_pole_spacing_m) {
        since_pole = rng_.uniform(-5.0, 5.0);
        const double side = rng_.uniform() < 0.5 ? -1.0 : 1.0;
        pole(a + side * (config_.road_half_width_m + 1.5) * n, config_.road_half_width_m + 1.0);
      }
      if (since_car >= config_.parked_car_spacing_m) {
        since_car = rng_.uniform(-8.0, 8.0);
        if (built_up && rng_.uniform() < 0.6) car(a, t, n);
      }
    }
  }

  void curbs(const Eigen::Vector2d& a, const Eigen::Vector2d& t, const Eigen::Vector2d& n) {
    const double yaw = std::atan2(t.y(), t.x());
    for (double side : {-1.0, 1.0}) {
      const Eigen::Vector2d c = a + side * (config_.road_half_width_m + 0.15) * n;
      if (!clear_of_route(c, 0.0, config_.road_half_width_m - 0.05)) continue;  // inner bends
      const Eigen::Vector3d half(0.5 * config_.curb_segment_m, 0.15, 0.2);
      add(PrimitiveKind::kBox, SceneObject::kCurb, {c.x(), c.y(), ground_at(c) - 0.05}, half, yaw,
          0.3f);
    }
  }

  void car(const Eigen::Vector2d& a, const Eigen::Vector2d& t, const Eigen::Vector2d& n) {
    const double side = rng_.uniform() < 0.5 ? -1.0 : 1.0;
    const Eigen::Vector2d c = a + side * (config_.road_half_width_m + 1.8) * n;
    const Eigen::Vector3d half(2.25, 0.9, 0.75);
    if (!clear_of_route(c, 0.9, config_.road_half_width_m + 0.6)) return;
    add(PrimitiveKind::kBox, SceneObject::kCar, {c.x(), c.y(), ground_at(c) + 0.3 + half.z()}, half,
        std::atan2(t.y(), t.x()) + rng_.uniform(-0.1, 0.1), 0.6f);
  }

  const SimTrajectory& traj_;
  SceneConfig config_;
  SimRandom rng_;
  RouteIndex route_;
  DensityField density_;
  Eigen::Vector2d lo_, hi_;
  std::vector<Primitive> prims_;
};

// Horizontal half extents of a primitive's bounding box (around its centre).
Eigen::Vector2d footprint_half(const Primitive& p) {
  if (p.kind != PrimitiveKind::kBox) return p.half_m.head<2>();
  const double c = std::abs(std::cos(p.yaw_rad)), s = std::abs(std::sin(p.yaw_rad));
  return {c * p.half_m.x() + s * p.half_m.y(), s * p.half_m.x() + c * p.half_m.y()};
}

}  // namespace

bool intersect(const Primitive& prim, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
               RayHit& hit) {
  switch (prim.kind) {
    case PrimitiveKind::kBox:
      return intersect_box(prim, origin, dir, hit);
    case PrimitiveKind::kCylinder:
      return intersect_cylinder(prim, origin, dir, hit);
    case PrimitiveKind::kEllipsoid:
      return intersect_ellipsoid(prim, origin, dir, hit);
  }
  return false;
}

Scene::Scene(GroundField ground, std::vector<Primitive> primitives, const SceneConfig& config)
    : ground_(std::move(ground)), primitives_(std::move(primitives)), config_(config) {
  for (auto& p : primitives_) {
    p.cos_yaw = std::cos(p.yaw_rad);
    p.sin_yaw = std::sin(p.yaw_rad);
    p.top_m = p.center_m.z() + p.half_m.z();
    p.bottom_m = p.center_m.z() - p.half_m.z();
  }
  build_grid();
}

size_t Scene::count(SceneObject object) const {
  return static_cast<size_t>(std::count_if(primitives_.begin(), primitives_.end(),
                                           [&](const Primitive& p) { return p.object == object; }));
}

void Scene::build_grid() {
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(kInf), hi = -lo;
  for (const auto& p : primitives_) {
    const Eigen::Vector2d f = footprint_half(p);
    lo = lo.cwiseMin(p.center_m.head<2>() - f);
    hi = hi.cwiseMax(p.center_m.head<2>() + f);
  }
  if (primitives_.empty()) lo = hi = Eigen::Vector2d::Zero();
  lo -= Eigen::Vector2d::Constant(config_.margin_m);
  hi += Eigen::Vector2d::Constant(config_.margin_m);
  grid_.origin_m = lo;
  grid_.cell_m = config_.cell_m;
  grid_.nx = static_cast<int>(std::ceil((hi.x() - lo.x()) / grid_.cell_m));
  grid_.ny = static_cast<int>(std::ceil((hi.y() - lo.y()) / grid_.cell_m));
  const auto cells = static_cast<size_t>(grid_.nx) * static_cast<size_t>(grid_.ny);

  // Bin primitives by their bounding boxes (counting pass, then fill).
  auto cell_range = [&](const Primitive& p, int& x0, int& x1, int& y0, int& y1) {
    const Eigen::Vector2d f = footprint_half(p);
    x0 = std::max(0, static_cast<int>((p.center_m.x() - f.x() - lo.x()) / grid_.cell_m));
    x1 = std::min(grid_.nx - 1, static_cast<int>((p.center_m.x() + f.x() - lo.x()) / grid_.cell_m));
    y0 = std::max(0, static_cast<int>((p.center_m.y() - f.y() - lo.y()) / grid_.cell_m));
    y1 = std::min(grid_.ny - 1, static_cast<int>((p.center_m.y() + f.y() - lo.y()) / grid_.cell_m));
  };
  std::vector<uint32_t> counts(cells + 1, 0);
  grid_.top_m = ground_.max_abs_height_m();
  for (const auto& p : primitives_) {
    int x0, x1, y0, y1;
    cell_range(p, x0, x1, y0, y1);
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x) ++counts[static_cast<size_t>(y * grid_.nx + x) + 1];
    grid_.top_m = std::max(grid_.top_m, p.center_m.z() + p.half_m.z());
  }
  grid_.solids_top_m.assign(cells, -std::numeric_limits<float>::infinity());
  for (const auto& p : primitives_) {
    int x0, x1, y0, y1;
    cell_range(p, x0, x1, y0, y1);
    const auto top = static_cast<float>(p.center_m.z() + p.half_m.z());
    for (int y = y0; y <= y1; ++y) {
      for (int x = x0; x <= x1; ++x) {
        float& t = grid_.solids_top_m[static_cast<size_t>(y * grid_.nx + x)];
        t = std::max(t, top);
      }
    }
  }
  for (size_t c = 0; c < cells; ++c) counts[c + 1] += counts[c];
  grid_.offsets = counts;
  grid_.indices.resize(counts.back());
  for (uint32_t i = 0; i < primitives_.size(); ++i) {
    int x0, x1, y0, y1;
    cell_range(primitives_[i], x0, x1, y0, y1);
    for (int y = y0; y <= y1; ++y)
      for (int x = x0; x <= x1; ++x)
        grid_.indices[counts[static_cast<size_t>(y * grid_.nx + x)]++] = i;
  }

  // Terrain bound per cell. Every point of a cell lies within r of one of 9 samples spaced half
  // a cell apart, so by Taylor h <= h_s + |grad h_s| r + curvature r^2 / 2 there.
  grid_.ground_top_m.resize(cells);
  const double r = grid_.cell_m * 0.25 * std::sqrt(2.0);
  const double slack = 0.5 * ground_.max_curvature() * r * r + 1e-4;
  for (int y = 0; y < grid_.ny; ++y) {
    for (int x = 0; x < grid_.nx; ++x) {
      double top = -kInf;
      for (int j = 0; j <= 2; ++j) {
        for (int i = 0; i <= 2; ++i) {
          Eigen::Vector2d grad;
          const Eigen::Vector2d xy = lo + grid_.cell_m * Eigen::Vector2d(x + 0.5 * i, y + 0.5 * j);
          top = std::max(top, ground_.height_and_gradient(xy, grad) + grad.norm() * r);
        }
      }
      grid_.ground_top_m[static_cast<size_t>(y * grid_.nx + x)] = static_cast<float>(top + slack);
    }
  }
}

Scene generate_scene(const SimTrajectory& trajectory, uint64_t seed, const SceneConfig& config) {
  SceneBuilder builder(trajectory, seed, config);
  return Scene(trajectory.ground(), builder.build(), config);
}

SceneRaycaster::SceneRaycaster(const Scene& scene)
    : scene_(scene), mailbox_(scene.primitives().size(), 0) {}

bool SceneRaycaster::ground_hit(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_enter,
                                double t_exit, double& t_hit) const {
  const GroundField& g = scene_.ground();
  auto f = [&](double t, double* df) {
    const Eigen::Vector2d xy = o.head<2>() + t * d.head<2>();
    if (!df) return o.z() + t * d.z() - g.height_m(xy);
    Eigen::Vector2d grad;
    const double h = g.height_and_gradient(xy, grad);
    *df = d.z() - grad.dot(d.head<2>());
    return o.z() + t * d.z() - h;
  };
  const double f_exit = f(t_exit, nullptr);
  if (f_exit > 0.0) return false;  // still above the terrain when leaving the cell
  double lo = t_enter, hi = t_exit;
  const double f_lo = f(lo, nullptr);
  if (f_lo <= 0.0) {  // entered the cell already below: the crossing is at the entry
    t_hit = lo;
    return true;
  }
  // Safeguarded Newton from the secant guess: the bracket [lo, hi] always holds the crossing.
  double t = lo + (hi - lo) * f_lo / (f_lo - f_exit);
  for (int it = 0; it < 20; ++it) {
    double df = 0.0;
    const double ft = f(t, &df);
    if (std::abs(ft) < 1e-9) break;
    (ft > 0.0 ? lo : hi) = t;
    double next = df != 0.0 ? t - ft / df : 0.5 * (lo + hi);
    if (!(next > lo && next < hi)) next = 0.5 * (lo + hi);
    t = next;
    if (hi - lo < 1e-9) break;
  }
  t_hit = t;
  return true;
}

bool SceneRaycaster::cast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range_m,
                          RayHit& hit) {
  const Scene::Grid& grid = scene_.grid();
  const Eigen::Vector2d rel = (o.head<2>() - grid.origin_m) / grid.cell_m;
  int ix = static_cast<int>(std::floor(rel.x())), iy = static_cast<int>(std::floor(rel.y()));
  if (ix < 0 || iy < 0 || ix >= grid.nx || iy >= grid.ny) {
    return terrain_only(o, d, 0.0, max_range_m, hit);
  }
  if (++ray_id_ == 0) {  // mailbox ids wrapped: start over
    std::fill(mailbox_.begin(), mailbox_.end(), 0);
    ray_id_ = 1;
  }

  // 2-D DDA over the grid cells the ray's ground track crosses.
  const int step_x = d.x() >= 0.0 ? 1 : -1, step_y = d.y() >= 0.0 ? 1 : -1;
  const double inv_x = std::abs(d.x()) > 1e-15 ? 1.0 / d.x() : kInf;
  const double inv_y = std::abs(d.y()) > 1e-15 ? 1.0 / d.y() : kInf;
  const double dt_x = std::abs(grid.cell_m * inv_x), dt_y = std::abs(grid.cell_m * inv_y);
  double t_x = inv_x == kInf ? kInf : ((ix + (step_x > 0)) - rel.x()) * grid.cell_m * inv_x;
  double t_y = inv_y == kInf ? kInf : ((iy + (step_y > 0)) - rel.y()) * grid.cell_m * inv_y;

  double best = max_range_m;
  bool found = false;
  RayHit candidate;
  double t_enter = 0.0;
  const auto& prims = scene_.primitives();
  while (true) {
    const double t_exit = std::min({t_x, t_y, max_range_m});
    const auto cell = static_cast<size_t>(iy * grid.nx + ix);
    const double z_a = o.z() + d.z() * t_enter, z_b = o.z() + d.z() * t_exit;
    const double z_min = std::min(z_a, z_b), z_max = std::max(z_a, z_b);
    const bool over_solids = z_min > grid.solids_top_m[cell];
    for (uint32_t k = over_solids ? grid.offsets[cell + 1] : grid.offsets[cell];
         k < grid.offsets[cell + 1]; ++k) {
      const uint32_t idx = grid.indices[k];
      if (mailbox_[idx] == ray_id_) continue;
      // Cull by height: the ray passes over or under this solid within the cell. Not marked as
      // tested, since the ray may come down to it in a later cell.
      if (z_min > prims[idx].top_m || z_max < prims[idx].bottom_m) continue;
      mailbox_[idx] = ray_id_;
      if (intersect(prims[idx], o, d, candidate) && candidate.range_m < best) {
        best = candidate.range_m;
        hit = candidate;
        found = true;
      }
    }
    const double z_low = o.z() + d.z() * (d.z() < 0.0 ? std::min(t_exit, best) : t_enter);
    double t_ground = 0.0;
    if (z_low <= grid.ground_top_m[cell] &&
        ground_hit(o, d, t_enter, std::min(t_exit, best), t_ground) && t_ground < best) {
      best = t_ground;
      set_ground_hit(o, d, t_ground, hit);
      found = true;
    }
    if (found && best <= t_exit) return true;
    if (t_exit >= max_range_m) return found;
    if (d.z() > 0.0 && o.z() + d.z() * t_exit > grid.top_m) return found;  // above everything
    if (t_x < t_y) {
      ix += step_x;
      t_enter = t_x;
      t_x += dt_x;
    } else {
      iy += step_y;
      t_enter = t_y;
      t_y += dt_y;
    }
    if (ix < 0 || iy < 0 || ix >= grid.nx || iy >= grid.ny) {
      return found || terrain_only(o, d, t_enter, max_range_m, hit);
    }
  }
}

bool SceneRaycaster::terrain_only(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_from,
                                  double t_to, RayHit& hit) const {
  // Beyond the grid there are no solids, only terrain: march cell-sized steps under its bound.
  const GroundField& g = scene_.ground();
  const double top_m = g.max_abs_height_m() + 1e-3;
  const double step =
      std::min(t_to - t_from, scene_.grid().cell_m / std::max(d.head<2>().norm(), 1e-9));
  for (double a = t_from; a < t_to; a += step) {
    const double b = std::min(a + step, t_to);
    double t_ground = 0.0;
    if (o.z() + d.z() * (d.z() < 0.0 ? b : a) <= top_m && ground_hit(o, d, a, b, t_ground)) {
      set_ground_hit(o, d, t_ground, hit);
      return true;
    }
    if (d.z() >= 0.0 && o.z() + d.z() * a > top_m) return false;
  }
  return false;
}

void SceneRaycaster::set_ground_hit(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                                    double t_ground, RayHit& hit) const {
  Eigen::Vector2d grad;
  scene_.ground().height_and_gradient(o.head<2>() + t_ground * d.head<2>(), grad);
  hit.range_m = t_ground;
  hit.normal = Eigen::Vector3d(-grad.x(), -grad.y(), 1.0).normalized();
  hit.reflectivity = scene_.config().ground_reflectivity;
}

}  // namespace qlio::dataset

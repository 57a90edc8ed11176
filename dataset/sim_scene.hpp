#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "dataset/sim_ground.hpp"

namespace qlio::dataset {

class SimTrajectory;

enum class PrimitiveKind : uint8_t { kBox, kCylinder, kEllipsoid };

/// What a primitive stands for in the campus scene (for statistics and reflectivity).
enum class SceneObject : uint8_t { kBuilding, kWall, kPole, kTrunk, kCrown, kCar, kCurb };

/// An analytic solid. Boxes turn about the vertical axis only; cylinders stand upright.
struct Primitive {
  PrimitiveKind kind = PrimitiveKind::kBox;
  SceneObject object = SceneObject::kBuilding;
  Eigen::Vector3d center_m = Eigen::Vector3d::Zero();
  /// Box: half extents in its own frame; cylinder: (radius, radius, half height);
  /// ellipsoid: semi-axes.
  Eigen::Vector3d half_m = Eigen::Vector3d::Ones();
  double yaw_rad = 0.0;  ///< box heading
  float reflectivity = 0.5f;
  // Cached by the Scene for the ray-casting hot path.
  double cos_yaw = 1.0, sin_yaw = 0.0;
  double top_m = 0.0, bottom_m = 0.0;  ///< vertical extent
};

/// A ray-surface intersection.
struct RayHit {
  double range_m = 0.0;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  ///< unit surface normal at the hit
  float reflectivity = 0.f;
};

/// Exact ray-primitive intersections (first hit along the ray, t > 0), false when missed.
bool intersect(const Primitive& prim, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
               RayHit& hit);

/// Scene generation settings (densities per hectare, clearances from the route centreline).
struct SceneConfig {
  double margin_m = 110.0;         ///< scene extends this far beyond the route's bounding box
  double cell_m = 4.0;             ///< ray-casting grid cell
  double road_half_width_m = 3.6;  ///< curbs stand here
  double clearance_m = 8.0;        ///< buildings, walls and trees keep this far from the route
  double buildings_per_ha = 2.0;
  double walls_per_ha = 2.0;
  double trees_per_ha = 10.0;
  double poles_per_ha = 1.0;
  double roadside_pole_spacing_m = 30.0;
  double parked_car_spacing_m = 20.0;
  double curb_segment_m = 2.0;
  float ground_reflectivity = 0.18f;
};

/// The campus-like world of one sequence: terrain plus generated solids, with a uniform 2-D grid
/// for fast ray casting. Deterministic for a given trajectory and seed.
class Scene {
 public:
  Scene(GroundField ground, std::vector<Primitive> primitives, const SceneConfig& config);

  const GroundField& ground() const { return ground_; }
  const std::vector<Primitive>& primitives() const { return primitives_; }
  const SceneConfig& config() const { return config_; }
  size_t count(SceneObject object) const;

  // Grid access for the ray caster.
  struct Grid {
    Eigen::Vector2d origin_m;
    double cell_m = 4.0;
    int nx = 0, ny = 0;
    std::vector<uint32_t>
        offsets;  ///< CSR: primitives of cell c are indices[offsets[c]..offsets[c+1])
    std::vector<uint32_t> indices;
    std::vector<float> ground_top_m;  ///< an upper bound of the terrain height in each cell
    std::vector<float> solids_top_m;  ///< the highest solid in each cell (-inf if none)
    double top_m = 0.0;               ///< nothing in the scene is higher
  };
  const Grid& grid() const { return grid_; }

 private:
  void build_grid();

  GroundField ground_;
  std::vector<Primitive> primitives_;
  SceneConfig config_;
  Grid grid_;
};

/// Generates the scene around the whole route loop of `trajectory`.
Scene generate_scene(const SimTrajectory& trajectory, uint64_t seed, const SceneConfig& config);

/// Casts rays into a scene. Holds per-ray scratch state: one per thread.
class SceneRaycaster {
 public:
  explicit SceneRaycaster(const Scene& scene);

  /// First hit of the ray (unit `dir`) within max_range_m, ground included; false if none.
  bool cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double max_range_m,
            RayHit& hit);

 private:
  bool ground_hit(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_enter,
                  double t_exit, double& t_hit) const;
  bool terrain_only(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_from,
                    double t_to, RayHit& hit) const;
  void set_ground_hit(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_ground,
                      RayHit& hit) const;

  const Scene& scene_;
  std::vector<uint32_t> mailbox_;
  uint32_t ray_id_ = 0;
};

}  // namespace qlio::dataset

// Reference: the trajectory an RL agent tracks — any states along s. Either a plan's raceline
// (per-node position, yaw, speed, sideslip, yaw rate, time) or a track centreline with a speed
// profile, so one environment serves MLT-guided and centreline-guided training.
#ifndef DRIFTLAB_SIM_REFERENCE_H_
#define DRIFTLAB_SIM_REFERENCE_H_

#include <string>
#include <utility>
#include <vector>

#include "base/status.h"
#include "sim/path.h"
#include "sim/track.h"

namespace driftlab {

// One node of a reference trajectory.
struct ReferencePoint {
  double x_m = 0.0;
  double y_m = 0.0;
  double yaw_rad = 0.0;  // Body heading psi (not the course angle psi + beta).
  double speed_mps = 0.0;
  double sideslip_rad = 0.0;  // beta.
  double yaw_rate_radps = 0.0;
  double time_s = 0.0;  // Time since the first node; increasing.
  // The controls that drive it, where the reference knows them (a plan's nodes; 0 otherwise):
  // front wheel angle and rear slip ratio (drive-positive), of the planning model.
  double steer_rad = 0.0;
  double slip_ratio = 0.0;
};

// The reference state at a point of the reference path.
struct ReferenceSample {
  Eigen::Vector2d position_m;
  double yaw_rad, speed_mps, sideslip_rad, yaw_rate_radps, time_s;
  double steer_rad, slip_ratio;  // 0 where the reference has no controls.
};

// Options of the quasi-steady-state speed profile (friction circle, forward and backward passes).
struct SpeedProfileOptions {
  double mu = 0.6;  // Friction coefficient.
  double gravity_mps2 = 9.81;
  double max_speed_mps = 30.0;  // Speed cap (the planner's bound).
  double max_accel_mps2 = 2.9;  // Drive limit: rear-axle grip mu g a / (a + b).
  double max_decel_mps2 = 2.9;  // Braking limit: the car brakes with its rear wheel only.
  double min_speed_mps = 3.0;   // Floor, so that time stays finite.
};

// Quasi-steady-state speed profile along a path with curvature `curvature_1pm` at nodes spaced
// `ds_m`: v <= sqrt(mu g / |kappa|), then forward (accelerating) and backward (braking) passes
// inside the friction circle; periodic when `closed`.
std::vector<double> QuasiSteadySpeedProfile(const std::vector<double>& curvature_1pm, double ds_m,
                                            bool closed, const SpeedProfileOptions& options);

// The surface of a plan's summary (PlanSummaryJson: the vehicle's "surface" and "mu"): "tarmac"
// and 0 when the summary has none (plans from before surfaces were made on tarmac).
struct PlanSurface {
  std::string name = "tarmac";
  double mu = 0.0;
};
PlanSurface PlanSurfaceFromSummary(const std::string& summary_json);

class Reference {
 public:
  Reference() = default;

  // Builds from nodes along the trajectory (at least 4). `closed`: the last node connects to the
  // first, and `lap_time_s` is the time of the closing node (the lap time); for an open reference
  // it may be left 0 and is then the last node's time.
  static StatusOr<Reference> FromPoints(const std::vector<ReferencePoint>& points, bool closed,
                                        double lap_time_s, const std::string& name);
  // The track centreline with a quasi-steady speed profile, zero sideslip, yaw along the tangent.
  static StatusOr<Reference> Centreline(const Track& track, const SpeedProfileOptions& options);
  // Reads a plan CSV as written by `driftlabd plan --out` (columns s_m, x_m, y_m, yaw_rad,
  // speed_mps, sideslip_rad, yaw_rate_radps, offset_m, heading_error_rad, steer_rad,
  // slip_ratio, time_s; a '# driftlab plan: track T, closed|open, lap time X s' header). The
  // surface comes from the '# summary:' line's "surface"; a plan without one (written before
  // surfaces existed) was made on tarmac.
  // Errors name the file and line.
  static StatusOr<Reference> LoadPlanCsv(const std::string& path);

  const std::string& name() const { return name_; }
  // The surface a reference was made for ("gravel") and its friction (0: unknown); an empty name
  // is a reference not tied to a surface. An env refuses a reference made for another surface,
  // or for the same one at another friction (a plan with --mu), than its plant's unless told
  // otherwise (EnvConfig::allow_surface_mismatch).
  const std::string& surface() const { return surface_; }
  double surface_mu() const { return surface_mu_; }
  void set_surface(std::string surface, double mu = 0.0) {
    surface_ = std::move(surface);
    surface_mu_ = mu;
  }
  const Path& path() const { return path_; }
  bool closed() const { return path_.closed(); }
  // Time of one full traversal: the lap time of a closed reference.
  double total_time_s() const { return total_time_s_; }

  // Reference state at arc length `sigma_m` of the reference path (linear between nodes).
  ReferenceSample At(double sigma_m) const;

 private:
  std::string name_;
  std::string surface_;
  double surface_mu_ = 0.0;
  Path path_;
  // Per path node.
  std::vector<double> yaw_, speed_, sideslip_, yaw_rate_, time_, steer_, slip_ratio_;
  double total_time_s_ = 0.0;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_REFERENCE_H_

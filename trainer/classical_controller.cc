#include "trainer/classical_controller.h"

#include <algorithm>
#include <cmath>
#include <sstream>

namespace driftlab {

Status ClassicalControllerConfig::IsValid() const {
  auto bad = [](const char* f, double v) {
    std::ostringstream os;
    os << "ClassicalControllerConfig." << f << " = " << v << " must be positive and finite";
    return Status::InvalidArgument(os.str());
  };
  for (auto [name, v] : {std::pair{"lookahead_min_m", lookahead_min_m},
                         {"lookahead_time_s", lookahead_time_s},
                         {"speed_scale", speed_scale},
                         {"speed_preview_s", speed_preview_s},
                         {"speed_gain", speed_gain},
                         {"slip_limit_rad", slip_limit_rad},
                         {"engine_brake_grip_fraction", engine_brake_grip_fraction}}) {
    if (!(v > 0 && std::isfinite(v))) return bad(name, v);
  }
  if (!(yaw_rate_damping_s >= 0)) return bad("yaw_rate_damping_s", yaw_rate_damping_s);
  if (!(edge_clearance_m >= 0 && std::isfinite(edge_clearance_m))) {
    return bad("edge_clearance_m", edge_clearance_m);
  }
  return Status::Ok();
}

ClassicalControllerConfig ClassicalControllerConfig::ForSurface(const Surface& surface) {
  ClassicalControllerConfig c;
  c.slip_limit_rad *= PeakSlip(surface.tyre) / PeakSlip(Surface().tyre);
  return c;
}

ClassicalController::ClassicalController(const ClassicalControllerConfig& config) : c_(config) {
  DRIFTLAB_CHECK(c_.IsValid().ok());
}

std::string ClassicalController::name() const { return "classical"; }

void ClassicalController::Reset(const DriftEnv& /*env*/) {
  sigma_hint_ = std::numeric_limits<double>::quiet_NaN();
  target_hint_ = std::numeric_limits<double>::quiet_NaN();
}

Status ClassicalController::Act(const DriftEnv& env, const std::vector<double>& /*observation*/,
                                double* action) {
  const PlantState& x = env.plant().state();
  const Reference& ref = env.reference();
  const PlantParams& p = env.config().plant;
  const double v = std::max(x.speed_mps(), 0.5);
  const FrenetPoint f = ref.path().Project({x.x_m, x.y_m}, sigma_hint_);
  sigma_hint_ = f.s_m;

  // Pure pursuit to the reference point one look-ahead ahead, in the vehicle frame.
  const double lookahead = std::max(c_.lookahead_min_m, c_.lookahead_time_s * v);
  Eigen::Vector2d target = ref.path().Position(f.s_m + lookahead);
  // Keep the pursued point clear of the track's edges (the reference may run close to one).
  const Track& track = env.track();
  const FrenetPoint t = track.centreline().Project(target, target_hint_);
  target_hint_ = t.s_m;
  const double half_width = 0.5 * p.vehicle.width_m + c_.edge_clearance_m;
  const double l_max = track.WidthLeft(t.s_m) - half_width;
  const double l_min = half_width - track.WidthRight(t.s_m);
  const double l = l_min <= l_max ? std::clamp(t.l_m, l_min, l_max) : 0.5 * (l_min + l_max);
  if (l != t.l_m) target = track.centreline().FromFrenet(t.s_m, l);
  const double dx = target.x() - x.x_m, dy = target.y() - x.y_m;
  const double c = std::cos(x.yaw_rad), s = std::sin(x.yaw_rad);
  const double ahead = c * dx + s * dy, left = -s * dx + c * dy;
  const double alpha = std::atan2(left, ahead);
  const double dist = std::max(std::hypot(dx, dy), 1.0);
  const double wheelbase = p.vehicle.wheelbase_m();
  double steer = std::atan2(2.0 * wheelbase * std::sin(alpha), dist);
  // Yaw-rate damping towards the path's yaw rate v * kappa.
  const double r_ref = v * ref.path().Curvature(f.s_m);
  steer -= c_.yaw_rate_damping_s * (x.yaw_rate_radps - r_ref);

  // Speed: the slowest reference speed within the preview distance, scaled.
  double v_target = std::numeric_limits<double>::infinity();
  const double preview = c_.speed_preview_s * v + 2.0;
  for (double d = 0.0; d <= preview; d += 1.0) {
    v_target = std::min(v_target, ref.At(f.s_m + d).speed_mps);
  }
  v_target *= c_.speed_scale;
  // Feed-forward from the powertrain's steady speeds (~17 m/s at 0.6, ~30 m/s at 0.8), then P.
  double throttle = 0.35 + 0.015 * v_target + c_.speed_gain * (v_target - v);
  // Traction control: fade the throttle out as the rear axle slides. Its slip angle, not the
  // body's sideslip: at low speed a car cornering on full lock has a kinematic sideslip of
  // atan(b / L tan(delta)), 0.14 rad at 16 deg of steer, with its tyres far from their limit.
  const double b = p.vehicle.cg_to_rear_m;
  const double rear_slip_rad =
      std::atan2(x.vy_mps - b * x.yaw_rate_radps, std::max(std::abs(x.vx_mps), 1.0));
  throttle *= std::clamp(1.0 - std::abs(rear_slip_rad) / c_.slip_limit_rad, 0.0, 1.0);
  // Lift-off limit: the least throttle u whose net braking torque at the wheel speed of v,
  // (1 - u) k w - u^2 T(w) (the plant's pedal map), stays within the grip fraction of the rear
  // axle's friction, F r_e; the positive root of T u^2 + k w u + (F r_e - k w) = 0.
  const double w = v / p.vehicle.wheel_radius_m;
  const double kw = p.engine_brake_nmps * w;
  const double drive = std::min(p.max_drive_torque_nm, p.max_power_w / std::max(w, 1.0));
  const double brake = c_.engine_brake_grip_fraction * p.vehicle.surface.mu *
                       p.vehicle.rear_load_n() * p.vehicle.wheel_radius_m;
  if (kw > brake) {
    const double u_min = (-kw + std::sqrt(kw * kw - 4.0 * drive * (brake - kw))) / (2.0 * drive);
    throttle = std::max(throttle, u_min);
  }

  const BoxSpec& spec = env.action_spec();
  action[0] = std::clamp(steer / p.max_steer_rad, spec.low[0], spec.high[0]);
  action[1] = std::clamp(throttle, spec.low[1], spec.high[1]);
  return Status::Ok();
}

}  // namespace driftlab

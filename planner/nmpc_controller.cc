#include "planner/nmpc_controller.h"

#include <algorithm>
#include <cmath>

namespace driftlab {

StatusOr<std::unique_ptr<NmpcController>> NmpcController::Create(const Plan& plan,
                                                                 const DriftEnv& env,
                                                                 NmpcOptions options) {
  const PlantParams& pp = env.plant().params();
  options.max_steer_rad =
      std::min(plan.options.max_steer_rad, env.config().steer_action_limit * pp.max_steer_rad);
  options.steer_time_constant_s = pp.steer_time_constant_s;
  options.max_steer_rate_radps = pp.max_steer_rate_radps;
  auto track = std::make_shared<const Track>(env.track());
  StatusOr<std::unique_ptr<NmpcTracker>> t = NmpcTracker::Create(plan, track, options);
  if (!t.ok()) return t.status();
  std::unique_ptr<NmpcController> c(new NmpcController());
  c->nmpc_ = std::move(t).value();
  return c;
}

void NmpcController::Reset(const DriftEnv& env) {
  nmpc_->Reset();
  first_ = true;
  solve_times_.clear();
  solve_cpu_times_.clear();
  const PlantState& s = env.plant().state();
  s_hint_ = env.track().ToFrenet({s.x_m, s.y_m}, s.yaw_rad).s_m;
  const PlanNode p = nmpc_->PlanAt(s_hint_);
  applied_ = {p.steer_rad, p.slip_ratio};
}

double NmpcController::ThrottleForTorque(const PlantParams& p, double torque_nm, double omega) {
  omega = std::max(0.0, omega);
  const double available = std::min(p.max_drive_torque_nm, p.max_power_w / std::max(omega, 1.0));
  auto torque = [&](double th) {
    return available * std::pow(th, p.throttle_exponent) - (1.0 - th) * p.engine_brake_nmps * omega;
  };
  if (torque_nm <= torque(0.0)) return 0.0;
  if (torque_nm >= torque(1.0)) return 1.0;
  double lo = 0.0, hi = 1.0;  // torque() increases with the throttle.
  for (int i = 0; i < 40; ++i) {
    const double mid = 0.5 * (lo + hi);
    (torque(mid) < torque_nm ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

Status NmpcController::Act(const DriftEnv& env, const std::vector<double>&, double* action) {
  const PlantState& ps = env.plant().state();
  const PlantParams& pp = env.plant().params();
  const FrenetPose f = env.track().ToFrenet({ps.x_m, ps.y_m}, ps.yaw_rad, s_hint_);
  s_hint_ = f.s_m;
  const NmpcState x{
      f.s_m,       f.l_m, f.heading_error_rad, ps.speed_mps(), ps.sideslip_rad(), ps.yaw_rate_radps,
      ps.steer_rad};
  StatusOr<NmpcSolution> sol = nmpc_->Solve(x, applied_, first_ ? 0.0 : env.config().control_dt_s);
  if (!sol.ok()) return sol.status();
  first_ = false;
  solve_times_.push_back(sol->solve_time_s);
  solve_cpu_times_.push_back(sol->solve_cpu_time_s);
  const PlanningControls u = sol->controls[0];
  applied_ = u;
  const BoxSpec& spec = env.action_spec();
  action[0] = std::clamp(u.steer_rad / pp.max_steer_rad, spec.low[0], spec.high[0]);
  // The rear wheel's speed loop: the commanded slip's force at the present slip angle (with the
  // surface's nominal friction, as its model has it: a randomised plant's draw is not known to
  // it), and the wheel brought to the commanded slip's speed over tau.
  const VehicleParams& v = pp.vehicle;
  const double vx = std::max(pp.min_slip_speed_mps, ps.vx_mps);
  const double alpha_r = std::atan2(ps.vy_mps - v.cg_to_rear_m * ps.yaw_rate_radps, vx);
  const model::TyreForce<double> rear = model::CombinedSlipForce(
      v.surface.tyre, v.surface.mu, v.rear_load_n(), alpha_r, u.slip_ratio);
  const double omega_target = vx * (1.0 + u.slip_ratio) / v.wheel_radius_m;
  constexpr double kTau = 0.05;
  const double torque = v.wheel_radius_m * rear.longitudinal_n +
                        pp.wheel_inertia_kgm2 * (omega_target - ps.wheel_speed_radps) / kTau;
  action[1] =
      std::clamp(ThrottleForTorque(pp, torque, ps.wheel_speed_radps), spec.low[1], spec.high[1]);
  return Status::Ok();
}

}  // namespace driftlab

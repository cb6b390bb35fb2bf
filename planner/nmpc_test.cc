// The NMPC tracker on the planning model itself (no plant gap): its prediction against the
// world-frame model (an independent integration of the same equations), and a closed-loop lap of
// senato on that model following the plan within stated tolerances, with every control inside
// its bounds.
#include "planner/nmpc.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>

#include "base/angles.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

struct Fixture {
  std::shared_ptr<const Track> track;
  Plan plan;
};

// Senato planned as a tracking reference is (2 m grid, 0.5 m corner clearance).
const Fixture& Senato() {
  static const Fixture* f = [] {
    auto* out = new Fixture;
    StatusOr<Track> t = LoadBuiltinTrack("senato");
    EXPECT_TRUE(t.ok());
    out->track = std::make_shared<const Track>(std::move(t).value());
    PlannerOptions o;
    o.ds_m = 2.0;
    o.boundary_margin_m = 0.5;
    StatusOr<Plan> p = PlanMinimumLapTime(*out->track, o);
    EXPECT_TRUE(p.ok()) << p.status().ToString();
    out->plan = std::move(p).value();
    return out;
  }();
  return *f;
}

NmpcState FromWorld(const Track& track, const PlanningState& w, double hint_s, double steer) {
  const FrenetPose f = track.ToFrenet({w.x_m, w.y_m}, w.yaw_rad, hint_s);
  return {f.s_m, f.l_m, f.heading_error_rad, w.speed_mps, w.sideslip_rad, w.yaw_rate_radps, steer};
}

TEST(NmpcTest, ItsPredictionIsTheWorldFrameModel) {
  const Fixture& f = Senato();
  NmpcOptions o;
  o.steer_time_constant_s = 0;  // The planning model as it is.
  auto nmpc = NmpcTracker::Create(f.plan, f.track, o).value();
  for (size_t i : {size_t{10}, f.plan.nodes.size() / 3, f.plan.nodes.size() / 2}) {
    const PlanNode& n = f.plan.nodes[i];
    PlanningState w{n.x_m, n.y_m, n.yaw_rad, n.speed_mps, n.sideslip_rad, n.yaw_rate_radps};
    NmpcState x = FromWorld(*f.track, w, n.s_m, n.steer_rad);
    const PlanningControls u{n.steer_rad, n.slip_ratio};
    for (int k = 0; k < 200; ++k) w = StepPlanningModel(f.plan.options.vehicle, w, u, u, 0.005);
    x = nmpc->Predict(x, u, 1.0);
    const NmpcState ref = FromWorld(*f.track, w, x.s_m, n.steer_rad);
    // The body states agree to the integrators' error; the Frenet ones to that of the
    // centreline's curvature, which the tracker interpolates linearly between the 2 m nodes.
    EXPECT_NEAR(x.s_m, ref.s_m, 5e-3) << "node " << i;
    EXPECT_NEAR(x.l_m, ref.l_m, 1e-2) << "node " << i;
    EXPECT_NEAR(x.dpsi_rad, ref.dpsi_rad, 3e-3) << "node " << i;
    EXPECT_NEAR(x.v_mps, ref.v_mps, 1e-4) << "node " << i;
    EXPECT_NEAR(x.beta_rad, ref.beta_rad, 1e-4) << "node " << i;
    EXPECT_NEAR(x.r_radps, ref.r_radps, 1e-4) << "node " << i;
  }
}

TEST(NmpcTest, OnThePlanningModelItFollowsThePlanAroundSenato) {
  const Fixture& f = Senato();
  NmpcOptions o;
  o.steer_time_constant_s = 0;
  auto nmpc = NmpcTracker::Create(f.plan, f.track, o).value();
  const VehicleParams& p = f.plan.options.vehicle;
  const PlanNode& n0 = f.plan.nodes.front();
  PlanningState w{n0.x_m, n0.y_m, n0.yaw_rad, n0.speed_mps, n0.sideslip_rad, n0.yaw_rate_radps};
  PlanningControls applied{n0.steer_rad, n0.slip_ratio};
  double s_prev = n0.s_m, travelled = 0, t = 0;
  double worst_l = 0, worst_v = 0, worst_beta = 0, worst_solve = 0, sum_solve = 0;
  int steps = 0;
  const double dt = 0.05;
  while (travelled < f.track->length_m() && t < 2 * f.plan.lap_time_s) {
    NmpcState x = FromWorld(*f.track, w, s_prev, applied.steer_rad);
    double ds = x.s_m - s_prev;
    if (ds < -f.track->length_m() / 2) ds += f.track->length_m();
    travelled += ds;
    s_prev = x.s_m;
    const PlanNode ref = nmpc->PlanAt(x.s_m);
    worst_l = std::max(worst_l, std::abs(x.l_m - ref.offset_m));
    worst_v = std::max(worst_v, std::abs(x.v_mps - ref.speed_mps));
    worst_beta = std::max(worst_beta, std::abs(x.beta_rad - ref.sideslip_rad));
    StatusOr<NmpcSolution> sol = nmpc->Solve(x, applied, steps == 0 ? 0.0 : dt);
    ASSERT_TRUE(sol.ok()) << sol.status().ToString();
    for (const PlanningControls& u : sol->controls) {
      ASSERT_LE(std::abs(u.steer_rad), o.max_steer_rad + 1e-12);
      ASSERT_GE(u.slip_ratio, nmpc->min_slip_ratio() - 1e-12);
      ASSERT_LE(u.slip_ratio, nmpc->max_slip_ratio() + 1e-12);
    }
    worst_solve = std::max(worst_solve, sol->solve_time_s);
    sum_solve += sol->solve_time_s;
    applied = sol->controls[0];
    for (int k = 0; k < 10; ++k) w = StepPlanningModel(p, w, applied, applied, dt / 10);
    t += dt;
    ++steps;
  }
  std::printf(
      "lap %.2f s (plan %.2f s), worst |l - l_plan| %.3f m, |v - v_plan| %.3f m/s, "
      "|beta - beta_plan| %.2f deg, solve mean %.1f ms max %.1f ms\n",
      t, f.plan.lap_time_s, worst_l, worst_v, RadToDeg(worst_beta), 1e3 * sum_solve / steps,
      1e3 * worst_solve);
  EXPECT_GE(travelled, f.track->length_m());
  EXPECT_LT(t, 1.03 * f.plan.lap_time_s);
  EXPECT_LT(worst_l, 0.5);
  EXPECT_LT(worst_v, 1.0);
}

}  // namespace
}  // namespace driftlab

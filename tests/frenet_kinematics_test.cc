// Cross-component: the Frenet kinematics of the planning model (sim/vehicle.h) against the track
// geometry (sim/track.h). The same drive is integrated twice — in world coordinates and then
// projected onto the track, and directly in Frenet coordinates with the track's curvature — and
// the two must agree. This is the check that the planner's spatial model is right on real tracks.
#include <gtest/gtest.h>

#include <cmath>

#include "base/angles.h"
#include "sim/builtin_tracks.h"
#include "sim/vehicle.h"

namespace driftlab {
namespace {

struct FrenetState {
  double s, l, dpsi, v, beta, r;
};

FrenetState Derivative(const VehicleParams& p, const Track& track, const FrenetState& x,
                       const PlanningControls& u) {
  const double kappa = track.centreline().Curvature(x.s);
  const auto b = model::SingleTrackDynamics(p, x.v, x.beta, x.r, u.steer_rad, u.slip_ratio);
  const auto f = model::FrenetKinematics(x.v, x.beta, x.r, x.l, x.dpsi, kappa);
  return {f.ds, f.dl, f.ddpsi, b.dv, b.dbeta, b.dr};
}

FrenetState Axpy(const FrenetState& x, double a, const FrenetState& d) {
  return {x.s + a * d.s, x.l + a * d.l,       x.dpsi + a * d.dpsi,
          x.v + a * d.v, x.beta + a * d.beta, x.r + a * d.r};
}

TEST(FrenetKinematicsTest, FrenetIntegrationMatchesWorldIntegrationProjected) {
  for (const char* name : {"senato", "hairpin-4", "willow_springs_big_willow"}) {
    StatusOr<Track> track = LoadBuiltinTrack(name);
    ASSERT_TRUE(track.ok()) << track.status().ToString();
    const VehicleParams p;
    const Path& c = track->centreline();
    // Start 20 m in, 0.5 m left of the centreline, slightly yawed and sliding.
    FrenetState fr{20.0, 0.5, 0.05, 9.0, -0.05, c.Curvature(20.0) * 9.0};
    const Eigen::Vector2d start = c.FromFrenet(fr.s, fr.l);
    PlanningState w;
    w.x_m = start.x();
    w.y_m = start.y();
    w.yaw_rad = c.Heading(fr.s) + fr.dpsi;
    w.speed_mps = fr.v;
    w.sideslip_rad = fr.beta;
    w.yaw_rate_radps = fr.r;
    const double dt = 0.002;
    double hint = fr.s, worst_l = 0, worst_s = 0, worst_psi = 0;
    for (int k = 0; k < 1000; ++k) {  // 2 s of a gentle steering weave.
      const PlanningControls u0{0.02 * std::sin(2.0 * k * dt) + c.Curvature(hint) * 2.8, 0.01};
      const PlanningControls u1{0.02 * std::sin(2.0 * (k + 1) * dt) + c.Curvature(hint) * 2.8,
                                0.01};
      w = StepPlanningModel(p, w, u0, u1, dt);
      // RK4 in Frenet coordinates with the same controls.
      const PlanningControls um{0.5 * (u0.steer_rad + u1.steer_rad), 0.01};
      const FrenetState k1 = Derivative(p, *track, fr, u0);
      const FrenetState k2 = Derivative(p, *track, Axpy(fr, dt / 2, k1), um);
      const FrenetState k3 = Derivative(p, *track, Axpy(fr, dt / 2, k2), um);
      const FrenetState k4 = Derivative(p, *track, Axpy(fr, dt, k3), u1);
      fr = Axpy(Axpy(Axpy(Axpy(fr, dt / 6, k1), dt / 3, k2), dt / 3, k3), dt / 6, k4);
      const FrenetPose proj = track->ToFrenet({w.x_m, w.y_m}, w.yaw_rad, hint);
      hint = proj.s_m;
      worst_s = std::max(worst_s, std::abs(c.DeltaS(proj.s_m, fr.s)));
      worst_l = std::max(worst_l, std::abs(proj.l_m - fr.l));
      worst_psi = std::max(worst_psi, std::abs(WrapAngle(proj.heading_error_rad - fr.dpsi)));
    }
    // The Frenet ODE uses the spline's curvature; the projection uses its positions. They agree
    // to the spline's consistency (|dp/ds| = 1 to 1e-4) over ~18 m of travel.
    EXPECT_LT(worst_s, 5e-3) << name;
    EXPECT_LT(worst_l, 5e-3) << name;
    EXPECT_LT(worst_psi, 1e-3) << name;
  }
}

}  // namespace
}  // namespace driftlab

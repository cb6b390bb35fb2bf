// Cross-component: a plan on a surface drives the plant on that surface. The classical controller
// completes a lap of senato on gravel with the gravel plan as its reference, at a speed scale
// chosen automatically.
#include <gtest/gtest.h>

#include <cmath>

#include "planner/planner.h"
#include "sim/builtin_tracks.h"
#include "trainer/evaluation.h"

namespace driftlab {
namespace {

std::shared_ptr<const Reference> PlanAsReference(const Track& track, const Surface& surface,
                                                 Plan* plan_out) {
  PlannerOptions o;
  o.vehicle.surface = surface;
  o.ds_m = 2.0;
  o.boundary_margin_m = 0.5;  // As server/workflows.cc plans references.
  *plan_out = PlanMinimumLapTime(track, o).value();
  std::vector<ReferencePoint> pts;
  for (const PlanNode& n : plan_out->nodes) {
    pts.push_back(
        {n.x_m, n.y_m, n.yaw_rad, n.speed_mps, n.sideslip_rad, n.yaw_rate_radps, n.time_s});
  }
  Reference ref =
      Reference::FromPoints(pts, plan_out->closed, plan_out->lap_time_s, "plan").value();
  ref.set_surface(surface.name);
  return std::make_shared<Reference>(std::move(ref));
}

TEST(SurfaceLapsTest, ClassicalControllerLapsSenatoOnGravelWithTheGravelPlan) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("senato").value());
  const Surface gravel = SurfaceByName("gravel").value();
  Plan plan;
  auto ref = PlanAsReference(*track, gravel, &plan);
  ASSERT_TRUE(plan.summary.converged) << plan.summary.termination;
  EnvConfig config = EvaluationEnvConfig("", /*classical=*/true).value();
  config.plant.vehicle.surface = gravel;
  auto env = DriftEnv::Create(track, ref, config).value();
  const ClassicalControllerChoice choice = ChooseClassicalController(*env, 1).value();
  EXPECT_TRUE(choice.completed) << choice.note;  // A scale that finishes was found.
  const ClassicalControllerConfig& c = choice.config;
  const std::vector<LapTrace> laps = RunEvaluationLaps(*env, "", 1, 1, nullptr, c).value();
  ASSERT_EQ(laps[0].end_reason, EndReason::kGoal);
  // The plant (drag, load transfer, a driven wheel) is slower than the planning model's optimum,
  // and a tracking floor is slower still; but not absurdly so.
  EXPECT_GT(laps[0].lap_time_s, plan.lap_time_s);
  EXPECT_LT(laps[0].lap_time_s, 2.0 * plan.lap_time_s);
  std::printf("classical on senato gravel: speed scale %.2f, lap %.2f s (plan %.2f s)\n",
              c.speed_scale, laps[0].lap_time_s, plan.lap_time_s);
}

TEST(SurfaceLapsTest, ThePlantGripsWithItsSurface) {
  // The same car, the same full-lock, low-speed manoeuvre: on snow (half of tarmac's friction)
  // the steady lateral acceleration is about half of tarmac's. Re-simulated on the plant.
  auto lateral_accel = [](const char* name) {
    PlantParams p;
    p.vehicle.surface = SurfaceByName(name).value();
    Plant plant(p);
    PlantState start;
    start.vx_mps = 12.0;
    start.wheel_speed_radps = 12.0 / p.vehicle.wheel_radius_m;
    plant.Reset(start, 1);
    double peak = 0.0;
    for (int i = 0; i < 100; ++i) {
      plant.Step({0.25, 0.5}, 0.05);
      peak = std::max(peak, std::abs(plant.state().ay_mps2));
    }
    return peak;
  };
  const double tarmac = lateral_accel("tarmac"), snow = lateral_accel("snow");
  EXPECT_LT(tarmac, 0.6 * 9.81 * 1.05);  // Never above mu g (and a little for load transfer).
  EXPECT_LT(snow, 0.3 * 9.81 * 1.05);
  EXPECT_GT(snow, 0.3 * 9.81 * 0.7);  // It does reach its own limit.
  EXPECT_GT(tarmac, 1.5 * snow) << tarmac << " " << snow;
  std::printf("steady lateral acceleration: tarmac %.2f, snow %.2f m/s^2\n", tarmac, snow);
}

}  // namespace
}  // namespace driftlab

// The NMPC tracker on the plant (the model gap the RL controllers face): laps of the shipped
// tracks against the plan, the solve time per step, and every action inside the env's spec.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>

#include "planner/nmpc_controller.h"
#include "sim/builtin_tracks.h"
#include "sim/env.h"

namespace driftlab {
namespace {

struct LapResult {
  EndReason end = EndReason::kNone;
  double lap_time_s = 0, plan_lap_time_s = 0, progress_m = 0;
  double solve_median_s = 0, solve_p99_s = 0, solve_max_s = 0;
};

LapResult DriveLap(const std::string& track_name, const std::string& surface_name) {
  LapResult out;
  StatusOr<Track> t = LoadBuiltinTrack(track_name);
  EXPECT_TRUE(t.ok()) << t.status().ToString();
  auto track = std::make_shared<const Track>(std::move(t).value());
  StatusOr<Surface> surface = SurfaceByName(surface_name);
  EXPECT_TRUE(surface.ok());
  PlannerOptions po;  // As PlanReference makes a tracking reference.
  po.ds_m = 2.0;
  po.boundary_margin_m = 0.5;
  po.vehicle.surface = *surface;
  StatusOr<Plan> plan = PlanMinimumLapTime(*track, po);
  EXPECT_TRUE(plan.ok()) << plan.status().ToString();
  out.plan_lap_time_s = plan->lap_time_s;
  std::vector<ReferencePoint> pts;  // The plan as the env's reference (ReferenceFromPlan).
  for (const PlanNode& n : plan->nodes) {
    pts.push_back(
        {n.x_m, n.y_m, n.yaw_rad, n.speed_mps, n.sideslip_rad, n.yaw_rate_radps, n.time_s});
  }
  StatusOr<Reference> built = Reference::FromPoints(pts, plan->closed, plan->lap_time_s, "plan");
  EXPECT_TRUE(built.ok());
  built->set_surface(surface->name, surface->mu);
  auto ref = std::make_shared<const Reference>(std::move(built).value());
  EnvConfig config;  // The classical controller's env: full throttle range, no smoothing.
  config.throttle_min = 0.0;
  config.smoothing.enabled = false;
  config.plant.vehicle.surface = *surface;
  StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(track, ref, config);
  EXPECT_TRUE(env.ok()) << env.status().ToString();
  StatusOr<std::unique_ptr<NmpcController>> c = NmpcController::Create(*plan, **env);
  EXPECT_TRUE(c.ok()) << c.status().ToString();
  std::vector<double> obs;
  (*env)->Reset(1, &obs);
  (*c)->Reset(**env);
  StepResult r;
  double action[2];
  const BoxSpec& spec = (*env)->action_spec();
  while (!(*env)->episode_done()) {
    Status s = (*c)->Act(**env, obs, action);
    EXPECT_TRUE(s.ok()) << s.ToString();
    if (!s.ok()) break;
    for (int k = 0; k < 2; ++k) {
      EXPECT_GE(action[k], spec.low[k]);
      EXPECT_LE(action[k], spec.high[k]);
    }
    EXPECT_TRUE((*env)->Step(action, 2, &r).ok());
    obs = r.observation;
    out.progress_m = r.info.progress_m;
  }
  out.end = r.end_reason;
  out.lap_time_s = r.info.lap_time_s;
  // The solving thread's CPU time: a busy test machine inflates the wall clock, not this.
  std::vector<double> times = (*c)->solve_cpu_times_s();
  std::sort(times.begin(), times.end());
  if (!times.empty()) {
    out.solve_median_s = times[times.size() / 2];
    out.solve_p99_s = times[std::min(times.size() - 1, times.size() * 99 / 100)];
    out.solve_max_s = times.back();
  }
  std::printf(
      "%s on %s: %s at %.1f m, lap %.2f s, plan %.2f s (%.3fx); solve median %.1f ms, "
      "p99 %.1f ms, max %.1f ms (CPU)\n",
      track_name.c_str(), surface_name.c_str(), EndReasonName(out.end), out.progress_m,
      out.lap_time_s, out.plan_lap_time_s, out.lap_time_s / out.plan_lap_time_s,
      1e3 * out.solve_median_s, 1e3 * out.solve_p99_s, 1e3 * out.solve_max_s);
  return out;
}

struct Case {
  const char* track;
  const char* surface;
};

class NmpcPlantLaps : public ::testing::TestWithParam<Case> {};

// The aims of issue 16: a lap of senato on tarmac and gravel and of every shipped karting track;
// within 1.10x the plan on tarmac; the solve faster than real time (p99 inside the 50 ms step).
TEST_P(NmpcPlantLaps, ALapWithinItsAims) {
  const LapResult r = DriveLap(GetParam().track, GetParam().surface);
  EXPECT_EQ(r.end, EndReason::kGoal);
  if (std::string(GetParam().surface) == "tarmac") {
    EXPECT_LT(r.lap_time_s, 1.10 * r.plan_lap_time_s);
  }
  EXPECT_LT(r.solve_p99_s, 0.050);
}

INSTANTIATE_TEST_SUITE_P(Tracks, NmpcPlantLaps,
                         ::testing::Values(Case{"senato", "tarmac"}, Case{"senato", "gravel"},
                                           Case{"vendrell", "tarmac"},
                                           Case{"lemans_alainprost_karting", "tarmac"}),
                         [](const ::testing::TestParamInfo<Case>& info) {
                           return std::string(info.param.track) + "_" + info.param.surface;
                         });

}  // namespace
}  // namespace driftlab

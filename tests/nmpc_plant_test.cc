// The NMPC tracker on the plant (the model gap the RL controllers face): laps of the shipped
// tracks against the plan, the solve time per step, and every action inside the env's spec.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>

#include "planner/nmpc_controller.h"
#include "server/workflows.h"
#include "sim/builtin_tracks.h"
#include "sim/env.h"
#include "trainer/evaluation.h"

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
  // As the evaluate job does: the track planned for tracking, that plan as the env's reference,
  // the classical controller's env (full throttle range, no smoothing).
  StatusOr<Plan> plan = PlanForTracking(*track, *surface, nullptr);
  EXPECT_TRUE(plan.ok()) << plan.status().ToString();
  out.plan_lap_time_s = plan->lap_time_s;
  StatusOr<std::shared_ptr<const Reference>> ref = ReferenceFromPlan(*plan);
  EXPECT_TRUE(ref.ok());
  StatusOr<EnvConfig> config = EvaluationEnvConfig("", /*classical=*/true);
  EXPECT_TRUE(config.ok());
  config->plant.vehicle.surface = *surface;
  StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(track, *ref, *config);
  EXPECT_TRUE(env.ok()) << env.status().ToString();
  StatusOr<std::unique_ptr<NmpcController>> c = NmpcController::Create(*plan, **env);
  EXPECT_TRUE(c.ok()) << c.status().ToString();
  // Step refuses an action outside the spec, which fails the lap; every one is checked too.
  StatusOr<std::vector<LapTrace>> laps = RunEvaluationLaps(**env, **c, 1, 1);
  EXPECT_TRUE(laps.ok()) << laps.status().ToString();
  if (!laps.ok()) return out;
  const LapTrace& lap = laps->front();
  const BoxSpec& spec = (*env)->action_spec();
  for (const StepInfo& step : lap.steps) {
    EXPECT_GE(step.steer_action, spec.low[0]);
    EXPECT_LE(step.steer_action, spec.high[0]);
    EXPECT_GE(step.throttle_action, spec.low[1]);
    EXPECT_LE(step.throttle_action, spec.high[1]);
  }
  out.end = lap.end_reason;
  out.lap_time_s = lap.lap_time_s;
  out.progress_m = lap.steps.back().progress_m;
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

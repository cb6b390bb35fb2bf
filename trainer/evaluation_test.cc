#include "trainer/evaluation.h"

#include <gtest/gtest.h>

#include <atomic>
#include <memory>

#include "base/angles.h"
#include "sim/builtin_tracks.h"
#include "trainer/trainer.h"

namespace driftlab {
namespace {

StepInfo Step(double t, double v, double beta_deg, double yaw_deg, double offset) {
  StepInfo s;
  s.time_s = t;
  s.speed_mps = v;
  s.sideslip_rad = DegToRad(beta_deg);
  s.heading_error_rad = DegToRad(yaw_deg);
  s.centreline_offset_m = offset;
  return s;
}

TEST(EvaluationTest, PaperColumnsFromAHandBuiltTrace) {
  // Lap 1 completes in 10.2 s; lap 2 in 9.8 s; lap 3 collides. Steps 1 s apart.
  LapTrace a, b, c;
  a.steps = {Step(0, 10, 0, 0, 0), Step(1, 12, 20, -5, 1.0), Step(2, 14, -10, 3, -0.5)};
  a.end_reason = EndReason::kGoal;
  a.lap_time_s = 10.2;
  b.steps = {Step(0, 10, 0, 0, 0), Step(1, 20, -30, 10, -2.0)};
  b.end_reason = EndReason::kGoal;
  b.lap_time_s = 9.8;
  c.steps = {Step(0, 8, 0, 0, 0), Step(1, 8, 5, 1, 0.5)};
  c.end_reason = EndReason::kCollision;
  const EvaluationSummary s = SummariseLaps({a, b, c});
  EXPECT_EQ(s.laps, 3);
  EXPECT_EQ(s.completed, 2);
  EXPECT_NEAR(s.completion_rate, 2.0 / 3, 1e-12);
  EXPECT_EQ(s.end_reasons.at("goal"), 2);
  EXPECT_EQ(s.end_reasons.at("collision"), 1);
  EXPECT_NEAR(s.lap_time_min_s, 9.8, 1e-12);
  EXPECT_NEAR(s.lap_time_avg_s, 10.0, 1e-12);
  EXPECT_NEAR(s.sideslip_max_deg, 30.0, 1e-9);
  EXPECT_NEAR(s.sideslip_avg_of_lap_max_deg, (20.0 + 30.0 + 5.0) / 3, 1e-9);
  EXPECT_NEAR(s.speed_max_mps, 20.0, 1e-12);
  // Time-weighted over the 4 step intervals (the reset states carry no duration):
  // speeds 12, 14, 20, 8 -> 13.5.
  EXPECT_NEAR(s.speed_avg_mps, 13.5, 1e-12);
  EXPECT_NEAR(s.yaw_error_max_deg, 10.0, 1e-9);
  EXPECT_NEAR(s.yaw_error_avg_deg, (5.0 + 3.0 + 10.0 + 1.0) / 4, 1e-9);
  EXPECT_NEAR(s.offset_max_m, -2.0, 1e-12);  // Signed, where |offset| is largest.
  EXPECT_NEAR(s.offset_avg_m, (1.0 - 0.5 - 2.0 + 0.5) / 4, 1e-12);
}

TEST(EvaluationTest, NoCompletedLapsGiveZeroLapTimes) {
  LapTrace c;
  c.steps = {Step(0, 8, 0, 0, 0), Step(0.5, 9, 1, 1, 0.1)};
  c.end_reason = EndReason::kUTurn;
  const EvaluationSummary s = SummariseLaps({c});
  EXPECT_EQ(s.completed, 0);
  EXPECT_EQ(s.lap_time_min_s, 0.0);
  EXPECT_EQ(s.lap_time_avg_s, 0.0);
  EXPECT_EQ(s.end_reasons.at("u_turn"), 1);
  EXPECT_NEAR(s.speed_avg_mps, 9.0, 1e-12);
}

TEST(EvaluationEnvConfigTest, ClassicalGetsTheFullThrottleRangeAndNoSmoothing) {
  const EnvConfig classical = EvaluationEnvConfig("", /*classical=*/true).value();
  EXPECT_EQ(classical.throttle_min, 0.0);
  EXPECT_FALSE(classical.smoothing.enabled);
  EXPECT_FALSE(classical.random_start);
  const EnvConfig policy = EvaluationEnvConfig("", /*classical=*/false).value();
  EXPECT_EQ(policy.throttle_min, TrainingEnvConfig().throttle_min);
  EXPECT_FALSE(policy.random_start);  // Laps start at the start line.
  EXPECT_TRUE(EvaluationEnvConfig("cl-rl", false).ok());
  EXPECT_EQ(EvaluationEnvConfig("no-such-preset", false).status().code(),
            StatusCode::kInvalidArgument);
}

TEST(RunEvaluationLapsTest, ClassicalLapsAreDeterministicAndCancellable) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("straight:length=100").value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, {}).value());
  const EnvConfig config = EvaluationEnvConfig("", /*classical=*/true).value();
  auto env = DriftEnv::Create(track, ref, config).value();
  const std::vector<LapTrace> a = RunEvaluationLaps(*env, "", 2, 5).value();
  const std::vector<LapTrace> b = RunEvaluationLaps(*env, "", 2, 5).value();
  ASSERT_EQ(a.size(), 2u);
  for (size_t lap = 0; lap < a.size(); ++lap) {
    ASSERT_EQ(a[lap].steps.size(), b[lap].steps.size());
    EXPECT_GT(a[lap].steps.size(), 1u);
    EXPECT_EQ(a[lap].end_reason, b[lap].end_reason);
    EXPECT_EQ(a[lap].steps.back().x_m, b[lap].steps.back().x_m);
  }
  std::atomic<bool> cancel{true};
  EXPECT_EQ(RunEvaluationLaps(*env, "", 1, 5, &cancel).status().code(), StatusCode::kCancelled);
  EXPECT_FALSE(RunEvaluationLaps(*env, "/nonexistent/checkpoint.pt", 1, 5).ok());
}

}  // namespace
}  // namespace driftlab

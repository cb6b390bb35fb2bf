#include "trainer/evaluation.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <functional>
#include <memory>
#include <string>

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

// A policy of mlt-tgrl-no-aas is evaluated in its training env: the net's action reaches the
// plant unchanged, while mlt-tgrl's is smoothed (Eq. action, a_t = L a_{t-1} + (I - L) a_net,
// the expectation worked out here from the plant's speed before each step).
TEST(EvaluationEnvConfigTest, TheNoAasPresetAppliesTheActionUnsmoothed) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("straight").value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, {}).value());
  const double actions[3][2] = {{0.5, 0.9}, {-0.4, 0.5}, {0.8, 1.0}};
  for (const char* preset : {"mlt-tgrl", "mlt-tgrl-no-aas"}) {
    SCOPED_TRACE(preset);
    const bool smoothed = std::string(preset) == "mlt-tgrl";
    const EnvConfig config = EvaluationEnvConfig(preset, /*classical=*/false).value();
    EXPECT_EQ(config.smoothing.enabled, smoothed);
    EXPECT_EQ(config.throttle_min, 0.3);
    auto env = DriftEnv::Create(track, ref, config).value();
    std::vector<double> obs;
    env->Reset(1, &obs);
    double previous[2] = {0.0, 0.3};  // Reset's: straight ahead, throttle_min.
    for (const auto& a : actions) {
      // Steer weight 0.3 at and below 16.67 m/s, 0.7 at and above 20 m/s, linear between.
      const double v = env->plant().state().speed_mps();
      const double f = std::min(1.0, std::max(0.0, (v - 16.67) / (20.0 - 16.67)));
      const double l_steer = 0.3 + 0.4 * f, l_throttle = 0.2;
      const double steer = smoothed ? l_steer * previous[0] + (1 - l_steer) * a[0] : a[0];
      const double throttle = smoothed ? l_throttle * previous[1] + (1 - l_throttle) * a[1] : a[1];
      StepResult r;
      ASSERT_TRUE(env->Step(a, 2, &r).ok());
      EXPECT_NEAR(r.info.steer_action, steer, 1e-12);
      EXPECT_NEAR(r.info.throttle_action, throttle, 1e-12);
      if (!smoothed) {
        EXPECT_EQ(r.info.steer_action, a[0]);
        EXPECT_EQ(r.info.throttle_action, a[1]);
      }
      previous[0] = steer;
      previous[1] = throttle;
    }
  }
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

// A fake trial: completes at and below `limit` (on the 0.01 grid), and records each call.
std::function<StatusOr<bool>(double)> CompletesUpTo(double limit, std::vector<double>* calls) {
  return [limit, calls](double scale) -> StatusOr<bool> {
    calls->push_back(scale);
    return scale <= limit + 1e-9;
  };
}

TEST(SearchSpeedScaleTest, FindsTheLargestCompletingScaleBelowAFailingOne) {
  std::vector<double> calls;
  const SpeedScaleSearchSummary s = SearchSpeedScale(CompletesUpTo(0.63, &calls)).value();
  EXPECT_TRUE(s.completed);
  EXPECT_NEAR(s.speed_scale, 0.63, 1e-12);
  // Tenths down to the first that completes (0.6), then bisection in (0.6, 0.7) to 0.01.
  const std::vector<double> expected = {1.0, 0.9, 0.8, 0.7, 0.6, 0.65, 0.62, 0.63, 0.64};
  ASSERT_EQ(calls.size(), expected.size());
  for (size_t i = 0; i < calls.size(); ++i) EXPECT_NEAR(calls[i], expected[i], 1e-12) << i;
  ASSERT_EQ(s.trials.size(), calls.size());
  EXPECT_FALSE(s.trials[0].completed);
  EXPECT_TRUE(s.trials[4].completed);
}

TEST(SearchSpeedScaleTest, OneTrialWhenTheReferenceSpeedCompletes) {
  std::vector<double> calls;
  const SpeedScaleSearchSummary s = SearchSpeedScale(CompletesUpTo(1.0, &calls)).value();
  EXPECT_TRUE(s.completed);
  EXPECT_EQ(s.speed_scale, 1.0);
  EXPECT_EQ(calls.size(), 1u);
}

TEST(SearchSpeedScaleTest, StopsAtTheMinimumAndReportsNoCompletion) {
  std::vector<double> calls;
  SpeedScaleSearchOptions o;
  o.min_scale = 0.45;  // Off the coarse grid: the last coarse step is shorter.
  const SpeedScaleSearchSummary s = SearchSpeedScale(CompletesUpTo(0.1, &calls), o).value();
  EXPECT_FALSE(s.completed);
  EXPECT_EQ(s.speed_scale, 0.0);
  ASSERT_EQ(calls.size(), 7u);  // 1.0, 0.9, ..., 0.5, 0.45.
  EXPECT_NEAR(calls.back(), 0.45, 1e-12);
  // Completing only at the minimum: bisection from there.
  calls.clear();
  EXPECT_NEAR(SearchSpeedScale(CompletesUpTo(0.47, &calls), o).value().speed_scale, 0.47, 1e-12);
}

TEST(SearchSpeedScaleTest, TrialErrorsAndBadOptionsAreReported) {
  auto fails = [](double) -> StatusOr<bool> { return Status::Cancelled("stop"); };
  EXPECT_EQ(SearchSpeedScale(fails).status().code(), StatusCode::kCancelled);
  SpeedScaleSearchOptions o;
  o.resolution = 0.0;
  EXPECT_NE(o.IsValid().message().find("resolution"), std::string::npos);
  o = {};
  o.min_scale = 1.5;
  EXPECT_NE(o.IsValid().message().find("max_scale"), std::string::npos);
  EXPECT_TRUE(SpeedScaleSearchOptions().IsValid().ok());
}

TEST(ChooseClassicalControllerTest, ChoosesTheLargestScaleThatLapsWhenTheReferenceIsTooFast) {
  // A reference at twice the plant's friction: the controller cannot hold its speed through
  // the hairpin, so the search must come down; the scale 0.01 above the choice fails.
  auto track = std::make_shared<Track>(LoadBuiltinTrack("hairpin-5").value());
  SpeedProfileOptions profile;
  profile.mu = 1.2;
  profile.max_decel_mps2 = 1.0;  // As the conservative profile brakes (server/workflows.cc).
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, profile).value());
  const EnvConfig config = EvaluationEnvConfig("", /*classical=*/true).value();
  auto env = DriftEnv::Create(track, ref, config).value();
  const ClassicalControllerChoice choice = ChooseClassicalController(*env, 1).value();
  ASSERT_TRUE(choice.completed) << choice.note;
  EXPECT_TRUE(choice.note.empty());
  const double scale = choice.config.speed_scale;
  EXPECT_LT(scale, 1.0);
  EXPECT_GE(scale, 0.4);
  EXPECT_FALSE(choice.search.trials.front().completed);  // 1.0 failed.
  ASSERT_EQ(choice.lap.end_reason, EndReason::kGoal);
  // Independent re-runs: the choice laps (the same lap as its trial), 0.01 more does not.
  auto lap_at = [&](double s) {
    ClassicalControllerConfig c = choice.config;
    c.speed_scale = s;
    ClassicalController controller(c);
    return RunEvaluationLaps(*env, controller, 1, 1).value().front();
  };
  const LapTrace again = lap_at(scale);
  EXPECT_EQ(again.end_reason, EndReason::kGoal);
  EXPECT_EQ(again.steps.size(), choice.lap.steps.size());
  EXPECT_EQ(again.lap_time_s, choice.lap.lap_time_s);
  EXPECT_NE(lap_at(scale + 0.01).end_reason, EndReason::kGoal);
  std::printf("hairpin-5 at 2x friction: scale %.2f after %zu trials, lap %.2f s\n", scale,
              choice.search.trials.size(), choice.lap.lap_time_s);
}

// A controller that fails on its third step: the evaluation stops with its status.
class FailingController final : public Controller {
 public:
  std::string name() const override { return "failing"; }
  void Reset(const DriftEnv&) override { steps_ = 0; }
  Status Act(const DriftEnv& env, const std::vector<double>& observation, double* action) override {
    EXPECT_EQ(observation.size(), static_cast<size_t>(env.observation_spec().size()));
    if (++steps_ == 3) return Status::Internal("solver failed");
    action[0] = 0.0;
    action[1] = env.action_spec().low[1];
    return Status::Ok();
  }

 private:
  int steps_ = 0;
};

TEST(RunEvaluationLapsTest, AnyControllerDrivesAndItsFailureEndsTheEvaluation) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("straight:length=100").value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, {}).value());
  auto env = DriftEnv::Create(track, ref, EvaluationEnvConfig("", true).value()).value();
  FailingController failing;
  const StatusOr<std::vector<LapTrace>> laps = RunEvaluationLaps(*env, failing, 1, 5);
  EXPECT_EQ(laps.status().code(), StatusCode::kInternal);
  EXPECT_EQ(laps.status().message(), "solver failed");
  // The classical controller through the interface laps as through the old signature.
  ClassicalController classical(ClassicalControllerConfig::ForSurface(Surface()));
  const LapTrace a = RunEvaluationLaps(*env, classical, 1, 5).value().front();
  const LapTrace b = RunEvaluationLaps(*env, "", 1, 5).value().front();
  EXPECT_EQ(a.end_reason, EndReason::kGoal);
  EXPECT_EQ(a.steps.size(), b.steps.size());
  EXPECT_EQ(a.steps.back().x_m, b.steps.back().x_m);
}

}  // namespace
}  // namespace driftlab

#include "trainer/classical_controller.h"

#include <gtest/gtest.h>

#include <memory>

#include "sim/builtin_tracks.h"
#include "trainer/evaluation.h"

namespace driftlab {
namespace {

// Drives one episode with the controller and returns its trace.
LapTrace Drive(const std::string& track_name, const SpeedProfileOptions& profile,
               const ClassicalControllerConfig& cc) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack(track_name).value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, profile).value());
  EnvConfig cfg;
  cfg.throttle_min = 0.0;  // The baseline may lift fully; the paper's RL range is [0.6, 1].
  cfg.smoothing.enabled = false;
  auto env = DriftEnv::Create(track, ref, cfg).value();
  ClassicalController ctl(cc);
  std::vector<double> obs;
  LapTrace lap;
  StepInfo first;
  env->Reset(0, &obs, &first);
  ctl.Reset(*env);
  lap.steps.push_back(first);
  StepResult r;
  while (!env->episode_done()) {
    double a[2];
    EXPECT_TRUE(ctl.Act(*env, obs, a).ok());
    EXPECT_TRUE(env->Step(a, 2, &r).ok());
    obs = r.observation;
    lap.steps.push_back(r.info);
  }
  lap.end_reason = r.end_reason;
  lap.lap_time_s = r.info.lap_time_s;
  return lap;
}

TEST(ClassicalControllerTest, CompletesLapsOnTheCentrelineReference) {
  // A conservative speed profile (mu 0.4 of the plant's 0.6, 1 m/s^2 braking).
  SpeedProfileOptions profile;
  profile.mu = 0.4;
  profile.max_decel_mps2 = 1.0;
  for (const char* name : {"vendrell", "norisring", "hairpin-5"}) {
    const LapTrace lap = Drive(name, profile, ClassicalControllerConfig());
    EXPECT_EQ(lap.end_reason, EndReason::kGoal) << name << ": " << EndReasonName(lap.end_reason);
    const EvaluationSummary s = SummariseLaps({lap});
    EXPECT_EQ(s.completed, 1) << name;
    EXPECT_LT(s.sideslip_max_deg, 15.0) << name;  // Grip driving, not drifting.
  }
}

TEST(ClassicalControllerTest, ActionsStayInTheSpecAndConfigIsChecked) {
  ClassicalControllerConfig bad;
  bad.speed_gain = -1;
  EXPECT_FALSE(bad.IsValid().ok());
  EXPECT_NE(bad.IsValid().message().find("speed_gain"), std::string::npos);
  auto track = std::make_shared<Track>(LoadBuiltinTrack("senato").value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, {}).value());
  auto env = DriftEnv::Create(track, ref, EnvConfig()).value();  // The paper's action bounds.
  ClassicalController ctl;
  std::vector<double> obs;
  env->Reset(0, &obs);
  ctl.Reset(*env);
  EXPECT_EQ(ctl.name(), "classical");
  StepResult r;
  for (int k = 0; k < 200 && !env->episode_done(); ++k) {
    double a[2];
    ASSERT_TRUE(ctl.Act(*env, obs, a).ok());
    EXPECT_GE(a[1], 0.6);  // Clamped into [0.6, 1].
    ASSERT_TRUE(env->Step(a, 2, &r).ok());
  }
}

}  // namespace
}  // namespace driftlab

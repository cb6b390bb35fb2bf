#include "sim/env.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "base/angles.h"
#include "base/random.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

struct EnvFixture {
  std::shared_ptr<const Track> track;
  std::shared_ptr<const Reference> reference;
  std::unique_ptr<DriftEnv> env;
};

EnvFixture Make(const std::string& track_name, EnvConfig config = {}) {
  EnvFixture s;
  s.track = std::make_shared<Track>(LoadBuiltinTrack(track_name).value());
  s.reference = std::make_shared<Reference>(Reference::Centreline(*s.track, {}).value());
  StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(s.track, s.reference, config);
  EXPECT_TRUE(env.ok()) << env.status().ToString();
  s.env = std::move(env).value();
  return s;
}

// A simple tracking controller on the observation: steer to the third reference point ahead.
void Controller(const std::vector<double>& obs, int n, double* action) {
  const double x = obs[8 + n + 4], y = obs[8 + n + 5];
  action[0] = std::clamp(1.5 * std::atan2(y, x), -0.8, 0.8);
  action[1] = 0.6;
}

TEST(RewardTest, PaperInstantRewardMatchesHandComputedTerms) {
  const RewardConfig c;
  const RewardTerms t = InstantReward(c, 2.0, DegToRad(20), DegToRad(-10), 1.5, 10.0);
  // exp(-4/8), 2 exp(-400/3200) - 1, 2 exp(-100/3200) - 1, exp(-2.25/5).
  EXPECT_NEAR(t.lateral, 0.6065306597126334, 1e-12);
  EXPECT_NEAR(t.heading, 0.7649938051691909, 1e-12);
  EXPECT_NEAR(t.sideslip, 0.9384664689526883, 1e-12);
  EXPECT_NEAR(t.speed, 0.6376281516217733, 1e-12);
  EXPECT_NEAR(t.instant, 87.004820844945, 1e-9);
  // Below the 5 m/s threshold the instant reward is discounted by K = 0.5.
  EXPECT_NEAR(InstantReward(c, 2.0, DegToRad(20), DegToRad(-10), 1.5, 4.0).instant,
              0.5 * 87.004820844945, 1e-9);
  // Angles wrap: 350 deg of heading error is -10 deg.
  EXPECT_NEAR(InstantReward(c, 0, DegToRad(350), 0, 0, 10).heading,
              InstantReward(c, 0, DegToRad(-10), 0, 0, 10).heading, 1e-12);
  // A U-turn's heading error of 180 deg gives the minimum, -1.
  EXPECT_NEAR(InstantReward(c, 0, kPi, 0, 0, 10).heading, 2 * std::exp(-32400.0 / 3200) - 1, 1e-12);
}

TEST(RewardTest, Cai2020Preset) {
  const RewardConfig c = RewardConfig::ForPreset(RewardConfig::Preset::kCai2020);
  const RewardTerms t = InstantReward(c, -2.0, DegToRad(20), DegToRad(10), 3.0, 10.0);
  // 10 (40 exp(-1) + 40 exp(-2) + 20 exp(-1)).
  EXPECT_NEAR(t.instant, 274.86177799751044, 1e-9);
  EXPECT_NEAR(InstantReward(c, -2.0, DegToRad(20), DegToRad(10), 3.0, 5.0).instant,
              0.5 * 274.86177799751044 / 2, 1e-9);  // Speed 5 (half of 10) and halved below 6.
  EXPECT_EQ(EndReward(c, EndReason::kCollision, 3.0, 30.0), 0.0);
}

// The parts served as reward terms (StepSessionResponse.reward_terms) sum to the total, for both
// presets, below and above their speed thresholds; Cai's has no speed part.
TEST(RewardTest, RewardPartsSumToTheTotal) {
  for (const RewardConfig::Preset preset :
       {RewardConfig::Preset::kPaper, RewardConfig::Preset::kCai2020}) {
    const RewardConfig c = RewardConfig::ForPreset(preset);
    for (const double speed : {3.0, 10.0}) {
      RewardTerms t = InstantReward(c, -2.0, DegToRad(20), DegToRad(10), 3.0, speed);
      t.end = EndReward(c, EndReason::kCollision, 4.0, 30.0);
      t.total = t.instant + t.end;
      double parts[kRewardParts];
      RewardParts(c, t, parts);
      EXPECT_NEAR(parts[0] + parts[1] + parts[2] + parts[3] + parts[4], t.total, 1e-9) << speed;
      EXPECT_EQ(parts[4], t.end);
      if (preset == RewardConfig::Preset::kCai2020) {
        EXPECT_EQ(parts[3], 0.0);
        EXPECT_NEAR(parts[0], (speed < 6 ? 0.5 : 1.0) * speed * 40 * std::exp(-1.0), 1e-12);
      } else {
        EXPECT_NEAR(parts[0], (speed < 5 ? 0.5 : 1.0) * 20 * std::exp(-4.0 / 8), 1e-12);
      }
    }
  }
  EXPECT_STREQ(kRewardPartNames[0], "lateral");
  EXPECT_STREQ(kRewardPartNames[4], "end");
}

TEST(RewardTest, EndRewardWorkedExampleAndPenalty) {
  RewardConfig c;
  c.k6 = 500000;  // The paper's worked example: T_total 46 s, lap 50 s.
  EXPECT_NEAR(EndReward(c, EndReason::kGoal, 50.0, 46.0), 224664.48205861077, 1e-6);
  EXPECT_EQ(std::lround(EndReward(c, EndReason::kGoal, 50.0, 46.0)), 224664);
  // Table 3's k6 = 1e5 is the default.
  EXPECT_NEAR(EndReward(RewardConfig(), EndReason::kGoal, 46.0, 46.0), 1e5, 1e-9);
  // The collision penalty -k4 exp(k5 t), k5 = -0.05: shrinks the longer the car survived.
  EXPECT_NEAR(EndReward(c, EndReason::kCollision, 0.0, 46.0), -1e5, 1e-9);
  EXPECT_NEAR(EndReward(c, EndReason::kRollover, 20.0, 46.0), -36787.94411714423, 1e-6);
  EXPECT_NEAR(EndReward(c, EndReason::kUTurn, 20.0, 46.0), -36787.94411714423, 1e-6);
  EXPECT_EQ(EndReward(c, EndReason::kMaxSteps, 20.0, 46.0), 0.0);
  c.end_reward = false;
  EXPECT_EQ(EndReward(c, EndReason::kGoal, 50.0, 46.0), 0.0);
}

TEST(ReferenceTest, SpeedProfileOnACircleIsTheLateralLimit) {
  const std::vector<double> kappa(300, 1.0 / 40);
  SpeedProfileOptions o;
  const std::vector<double> v = QuasiSteadySpeedProfile(kappa, 1.0, true, o);
  for (double x : v) EXPECT_NEAR(x, std::sqrt(0.6 * 9.81 * 40), 1e-9);
}

TEST(ReferenceTest, SpeedProfileRespectsTheFrictionCircleBetweenNodes) {
  StatusOr<Track> t = LoadBuiltinTrack("senato");
  ASSERT_TRUE(t.ok());
  StatusOr<Reference> r = Reference::Centreline(*t, {});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const Path& c = t->centreline();
  const SpeedProfileOptions o;
  for (int i = 0; i < c.num_nodes(); ++i) {
    const double k = c.Curvature(c.node_s(i));
    const double v = r->At(r->path().Project(c.node_position(i)).s_m).speed_mps;
    EXPECT_LE(v * v * std::abs(k), 0.6 * 9.81 * 1.01) << "node " << i;
  }
  // Lap time by the trapezoid rule is consistent with the profile's mean speed.
  EXPECT_GT(r->total_time_s(), t->length_m() / o.max_speed_mps);
  EXPECT_LT(r->total_time_s(), t->length_m() / o.min_speed_mps);
}

TEST(ReferenceTest, InterpolatesStatesAndWrapsTheLap) {
  std::vector<ReferencePoint> pts;
  const double radius = 30;
  const int n = 200;
  for (int i = 0; i < n; ++i) {
    const double a = 2 * kPi * i / n;
    pts.push_back({radius * std::cos(a), radius * std::sin(a), a + kPi / 2 - 0.2, 10.0, 0.2,
                   10.0 / radius, i * 2 * kPi * radius / n / 10.0});
  }
  StatusOr<Reference> r = Reference::FromPoints(pts, true, 2 * kPi * radius / 10.0, "circle");
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_NEAR(r->total_time_s(), 2 * kPi * radius / 10, 1e-9);
  for (double sigma = 0; sigma < r->path().length_m(); sigma += 3.3) {
    const ReferenceSample s = r->At(sigma);
    const double a = std::atan2(s.position_m.y(), s.position_m.x());
    EXPECT_NEAR(WrapAngle(s.yaw_rad - (a + kPi / 2 - 0.2)), 0.0, 1e-3);
    EXPECT_NEAR(s.sideslip_rad, 0.2, 1e-12);
    EXPECT_NEAR(s.time_s, sigma / 10.0, 0.01);
  }
  // Bad input is named.
  pts[5].speed_mps = -1;
  StatusOr<Reference> bad = Reference::FromPoints(pts, true, 20, "circle");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("point 5"), std::string::npos);
}

TEST(EnvTest, SpecsHaveThePaperShapeAndBounds) {
  EnvFixture s = Make("senato");
  const BoxSpec& o = s.env->observation_spec();
  EXPECT_EQ(o.size(), 8 + 3 * 10);
  EXPECT_EQ(o.names[0], "e_y_m");
  EXPECT_EQ(o.names[8], "beta_ref_1_rad");
  EXPECT_EQ(o.names[18], "x_ref_1_m");
  // Typical magnitudes for normalising a learner's inputs: one per value, positive.
  ASSERT_EQ(o.scale.size(), o.names.size());
  for (double sc : o.scale) EXPECT_GT(sc, 0.0);
  EXPECT_EQ(o.scale[0], 2.0);    // e_y, m.
  EXPECT_EQ(o.scale[18], 10.0);  // Look-ahead points: 10 x 3 m / 3.
  const BoxSpec& a = s.env->action_spec();
  ASSERT_EQ(a.size(), 2);
  EXPECT_EQ(a.low[0], -0.8);
  EXPECT_EQ(a.high[0], 0.8);
  EXPECT_EQ(a.low[1], 0.6);
  EXPECT_EQ(a.high[1], 1.0);
}

// docs/env.md's action-space table is the one statement of the bounds: its EnvConfig() row is
// the default env's action_spec.
TEST(EnvTest, TheDocsActionTableStatesTheDefaultBounds) {
  std::ifstream f(std::string(DRIFTLAB_SOURCE_DIR) + "/docs/env.md");
  ASSERT_TRUE(f) << "docs/env.md";
  std::string line, row;
  while (std::getline(f, line)) {
    if (line.rfind("| `EnvConfig()`", 0) == 0) row = line;
  }
  ASSERT_FALSE(row.empty()) << "no `EnvConfig()` row in docs/env.md's action table";
  std::vector<double> bounds;
  for (size_t at = row.find('['); at != std::string::npos; at = row.find('[', at + 1)) {
    double lo = 0, hi = 0;
    ASSERT_EQ(std::sscanf(row.c_str() + at, "[%lf, %lf]", &lo, &hi), 2) << row;
    bounds.push_back(lo);
    bounds.push_back(hi);
  }
  ASSERT_EQ(bounds.size(), 4u) << row;
  EnvFixture s = Make("senato");
  const BoxSpec& a = s.env->action_spec();
  EXPECT_EQ(a.low[0], bounds[0]);
  EXPECT_EQ(a.high[0], bounds[1]);
  EXPECT_EQ(a.low[1], bounds[2]);
  EXPECT_EQ(a.high[1], bounds[3]);
}

TEST(EnvTest, SameSeedSameTrajectory) {
  EnvConfig config;
  config.plant.friction_randomisation = 0.2;
  config.plant.mass_randomisation = 0.1;
  config.plant.action_latency_steps = 1;
  auto rollout = [&](uint64_t seed) {
    EnvFixture s = Make("senato", config);
    std::vector<double> obs, trace;
    s.env->Reset(seed, &obs);
    StepResult r;
    Rng rng(99);  // The same action noise for both runs.
    for (int k = 0; k < 200 && !s.env->episode_done(); ++k) {
      double a[2];
      Controller(obs, 10, a);
      a[0] = std::clamp(a[0] + rng.Uniform(-0.2, 0.2), -0.8, 0.8);
      a[1] = rng.Uniform(0.6, 1.0);
      EXPECT_TRUE(s.env->Step(a, 2, &r).ok());
      obs = r.observation;
      trace.insert(trace.end(), obs.begin(), obs.end());
      trace.push_back(r.reward);
    }
    return trace;
  };
  const std::vector<double> a = rollout(7), b = rollout(7), c = rollout(8);
  ASSERT_EQ(a.size(), b.size());
  EXPECT_EQ(a, b);  // Bit for bit.
  EXPECT_NE(a, c);
}

TEST(EnvTest, ObservationsStayInsideTheirSpec) {
  EnvFixture s = Make("senato");
  const BoxSpec& spec = s.env->observation_spec();
  Rng rng(3);
  StepResult r;
  std::vector<double> obs;
  int steps = 0;
  for (int episode = 0; episode < 20; ++episode) {
    s.env->Reset(episode, &obs);
    while (!s.env->episode_done()) {
      double a[2] = {rng.Uniform(-0.8, 0.8), rng.Uniform(0.6, 1.0)};
      if (episode % 2 == 0) Controller(obs, 10, a);
      ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
      obs = r.observation;
      ++steps;
      for (int i = 0; i < spec.size(); ++i) {
        ASSERT_TRUE(std::isfinite(obs[i]));
        // Inside the bounds, and not merely clipped to them: the bounds are generous.
        ASSERT_GT(obs[i], spec.low[i]) << spec.names[i];
        ASSERT_LT(obs[i], spec.high[i]) << spec.names[i];
      }
    }
  }
  EXPECT_GT(steps, 200);
}

TEST(EnvTest, StepRewardEqualsTheRewardOfItsErrors) {
  EnvFixture s = Make("senato");
  std::vector<double> obs;
  s.env->Reset(1, &obs);
  StepResult r;
  for (int k = 0; k < 30 && !s.env->episode_done(); ++k) {
    double a[2];
    Controller(obs, 10, a);
    ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
    obs = r.observation;
    const StepInfo& i = r.info;
    const RewardTerms t = InstantReward(RewardConfig(), i.lateral_error_m, i.heading_error_rad,
                                        i.sideslip_error_rad, i.speed_error_mps, i.speed_mps);
    EXPECT_DOUBLE_EQ(r.reward, t.instant + i.reward.end);
    EXPECT_EQ(obs[0], i.lateral_error_m);
    EXPECT_EQ(obs[2], i.heading_error_rad);
  }
}

TEST(EnvTest, AdaptiveActionSmoothingBlendsWithThePreviousAction) {
  EnvConfig slow;
  slow.max_start_speed_mps = 3.0;
  EnvFixture s = Make("straight", slow);
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  StepResult r;
  const double a[2] = {0.8, 1.0};
  ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
  // Below v_min the steer weight is steer_lambda_min = 0.3 on the previous action (0, 0.6).
  EXPECT_NEAR(r.info.steer_action, 0.7 * 0.8, 1e-12);
  EXPECT_NEAR(r.info.throttle_action, 0.2 * 0.6 + 0.8 * 1.0, 1e-12);
  // Above v_max the weight is steer_lambda_max = 0.7.
  EnvConfig fast;
  fast.smoothing.v_min_mps = 1.0;
  fast.smoothing.v_max_mps = 2.0;
  EnvFixture f = Make("straight", fast);
  f.env->Reset(0, &obs);
  ASSERT_TRUE(f.env->Step(a, 2, &r).ok());
  EXPECT_NEAR(r.info.steer_action, 0.3 * 0.8, 1e-12);
}

TEST(EnvTest, AasSpeedRangeIsReadInMetresPerSecond) {
  // docs/paper-notes.md: Table 3's "[16.67, 20] km/h" is read as v_min 16.67 m/s (60 km/h) and
  // v_max 20 m/s; halfway between them the steer weight is halfway between 0.3 and 0.7.
  const ActionSmoothingConfig defaults;
  EXPECT_EQ(defaults.v_min_mps, 16.67);
  EXPECT_EQ(defaults.v_max_mps, 20.0);
  EXPECT_EQ(defaults.throttle_lambda, 0.2);
  EnvConfig mid;
  mid.max_start_speed_mps = 0.5 * (16.67 + 20.0);
  EnvFixture s = Make("straight", mid);
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  StepResult r;
  const double a[2] = {0.8, 1.0};
  ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
  EXPECT_NEAR(r.info.steer_action, 0.5 * 0.8, 1e-9);
}

TEST(EnvTest, CollisionTerminatesWithThePenalty) {
  EnvFixture s = Make("straight");
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  StepResult r;
  const double a[2] = {0.8, 1.0};
  int steps = 0;
  while (!s.env->episode_done() && steps < 1000) {
    ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
    ++steps;
  }
  ASSERT_TRUE(r.terminated);
  EXPECT_FALSE(r.truncated);
  EXPECT_EQ(r.end_reason, EndReason::kCollision);
  EXPECT_NEAR(r.info.reward.end, -1e5 * std::exp(-0.05 * r.info.time_s), 1e-6);
  // Stepping a finished episode is a precondition failure, not a crash.
  EXPECT_EQ(s.env->Step(a, 2, &r).code(), StatusCode::kFailedPrecondition);
}

TEST(EnvTest, TruncationIsKeptApartFromTermination) {
  EnvConfig config;
  config.max_steps = 5;
  EnvFixture s = Make("senato", config);
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  StepResult r;
  for (int k = 0; k < 5; ++k) {
    double a[2];
    Controller(obs, 10, a);
    ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
    obs = r.observation;
    EXPECT_EQ(r.truncated, k == 4);
  }
  EXPECT_FALSE(r.terminated);
  EXPECT_EQ(r.end_reason, EndReason::kMaxSteps);
  EXPECT_EQ(r.info.reward.end, 0.0);
}

TEST(EnvTest, GoalOnAStraightWithInterpolatedLapTime) {
  EnvFixture s = Make("straight:length=100");
  std::vector<double> obs;
  StepInfo start;
  s.env->Reset(0, &obs, &start);
  StepResult r;
  double last_time = 0.0;
  while (!s.env->episode_done()) {
    double a[2];
    Controller(obs, 10, a);
    ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
    obs = r.observation;
    if (!s.env->episode_done()) last_time = r.info.time_s;
  }
  ASSERT_EQ(r.end_reason, EndReason::kGoal) << EndReasonName(r.end_reason);
  EXPECT_GT(r.info.lap_time_s, last_time);
  // Interpolated inside the last step, not rounded up to its end.
  EXPECT_LT(r.info.lap_time_s, r.info.time_s - 1e-6);
  EXPECT_NEAR(r.info.progress_m, 100.0, 2.0);
  const double ref_time = s.reference->total_time_s();
  EXPECT_NEAR(r.info.reward.end, 1e5 * std::exp(-0.2 * (r.info.lap_time_s - ref_time)), 1e-6);
}

// A closed circle of radius 100 m, 6 m free width each side.
std::shared_ptr<const Track> BigCircle() {
  std::vector<TrackPoint> pts;
  for (int i = 0; i < 400; ++i) {
    const double a = 2 * kPi * i / 400;
    pts.push_back({100 * std::cos(a), 100 * std::sin(a), 6, 6, 0});
  }
  return std::make_shared<Track>(Track::FromPoints(pts, true, "mem", "circle").value());
}

TEST(EnvTest, ClosedTrackLapCrossesTheStartLineAndInterpolates) {
  EnvConfig config;
  config.throttle_min = 0.0;  // A gentle controller at ~10 m/s.
  config.max_start_speed_mps = 10.0;
  config.max_steps = 4000;
  EnvFixture s;
  s.track = BigCircle();
  s.reference = std::make_shared<Reference>(Reference::Centreline(*s.track, {}).value());
  s.env = DriftEnv::Create(s.track, s.reference, config).value();
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  StepResult r;
  double last_time = 0.0;
  while (!s.env->episode_done()) {
    double a[2];
    Controller(obs, 10, a);
    a[1] = 0.45;
    ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
    obs = r.observation;
    if (!s.env->episode_done()) last_time = r.info.time_s;
  }
  ASSERT_EQ(r.end_reason, EndReason::kGoal) << EndReasonName(r.end_reason);
  EXPECT_GT(r.info.lap_time_s, last_time);
  EXPECT_LE(r.info.lap_time_s, r.info.time_s + 1e-9);
  EXPECT_NEAR(r.info.progress_m, s.track->length_m(), 1.0);  // One lap, across s = 0.
  EXPECT_LT(r.info.track_s_m, 1.0);
}

TEST(EnvTest, OneCornerOutsideIsACollisionWhileTheCentreIsInside) {
  // A reference 4.2 m left of the centreline of a straight with 5 m free width: the CG is
  // inside, the left corners (0.9 m further out) are not.
  auto track = std::make_shared<Track>(LoadBuiltinTrack("straight").value());
  std::vector<ReferencePoint> pts;
  for (int i = 0; i <= 100; ++i) pts.push_back({2.0 * i, 4.2, 0.0, 10.0, 0.0, 0.0, 0.2 * i});
  auto ref = std::make_shared<Reference>(Reference::FromPoints(pts, false, 0, "edge").value());
  auto env = DriftEnv::Create(track, ref, EnvConfig()).value();
  std::vector<double> obs;
  StepInfo start;
  env->Reset(0, &obs, &start);
  EXPECT_TRUE(track->Contains({start.x_m, start.y_m}));
  StepResult r;
  const double a[2] = {0.0, 0.6};
  ASSERT_TRUE(env->Step(a, 2, &r).ok());
  EXPECT_EQ(r.end_reason, EndReason::kCollision);
  EXPECT_NEAR(r.info.centreline_offset_m, 4.2, 0.05);
}

TEST(EnvTest, RolloverProxyEndsTheEpisode) {
  // At mu 0.6 the load-transfer ratio stays below 2 mu h / t = 0.43, far from real wheel lift
  // (1.0, the default); a low threshold exercises the mechanism.
  EnvConfig config;
  config.plant.rollover_load_transfer = 0.2;
  EnvFixture s = Make("straight:width=40", config);
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  StepResult r;
  const double a[2] = {0.5, 0.6};
  while (!s.env->episode_done()) ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
  EXPECT_EQ(r.end_reason, EndReason::kRollover);
  EXPECT_GE(std::abs(s.env->plant().load_transfer_ratio()), 0.2);
  EXPECT_NEAR(r.info.reward.end, -1e5 * std::exp(-0.05 * r.info.time_s), 1e-6);
}

TEST(EnvTest, SpinOutIsAUTurnAtTheDefaultThreshold) {
  EnvFixture s = Make("straight:width=50,length=400");
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  StepResult r;
  const double a[2] = {0.8, 1.0};  // Full lock and full throttle at speed: the car spins.
  while (!s.env->episode_done()) ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
  EXPECT_EQ(r.end_reason, EndReason::kUTurn) << EndReasonName(r.end_reason);
}

TEST(EnvTest, UTurnThresholdEndsTheEpisode) {
  EnvConfig config;
  config.u_turn_heading_error_rad = 0.2;  // A small threshold, to exercise the mechanism.
  EnvFixture s = Make("straight:width=40", config);
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  StepResult r;
  const double a[2] = {0.8, 0.6};
  while (!s.env->episode_done()) ASSERT_TRUE(s.env->Step(a, 2, &r).ok());
  EXPECT_EQ(r.end_reason, EndReason::kUTurn);
  EXPECT_GE(std::abs(r.info.heading_error_rad), 0.2);
}

TEST(EnvTest, BadActionsAreRejectedWithTheirName) {
  EnvFixture s = Make("senato");
  StepResult r;
  const double ok[2] = {0.0, 0.7};
  EXPECT_EQ(s.env->Step(ok, 2, &r).code(), StatusCode::kFailedPrecondition);  // Before reset.
  std::vector<double> obs;
  s.env->Reset(0, &obs);
  const double nan[2] = {std::nan(""), 0.7};
  Status st = s.env->Step(nan, 2, &r);
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("action[0] (steer)"), std::string::npos) << st.message();
  const double low_throttle[2] = {0.0, 0.3};
  st = s.env->Step(low_throttle, 2, &r);
  EXPECT_NE(st.message().find("[0.6, 1]"), std::string::npos) << st.message();
  EXPECT_EQ(s.env->Step(ok, 1, &r).code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(s.env->Step(ok, 2, &r).ok());  // A rejected action does not advance or end.
}

TEST(EnvTest, ReferenceOffTheTrackIsRejected) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("senato").value());
  auto other = std::make_shared<Track>(LoadBuiltinTrack("vendrell").value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*other, {}).value());
  StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(track, ref, EnvConfig());
  ASSERT_FALSE(env.ok());
  EXPECT_NE(env.status().message().find("leaves track"), std::string::npos);
  EnvConfig bad;
  bad.control_dt_s = 0;
  ref = std::make_shared<Reference>(Reference::Centreline(*track, {}).value());
  env = DriftEnv::Create(track, ref, bad);
  ASSERT_FALSE(env.ok());
  EXPECT_NE(env.status().message().find("control_dt_s"), std::string::npos);
}

}  // namespace
}  // namespace driftlab

namespace driftlab {
namespace {

// A reference planned on one surface drives an env on that surface only, unless allowed; a
// plant on gravel grips with gravel's curve.
TEST(EnvSurfaceTest, AReferenceFromAnotherSurfaceIsRefusedUnlessAllowed) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("senato").value());
  Reference planned = Reference::Centreline(*track, {}).value();
  planned.set_surface("tarmac");
  auto ref = std::make_shared<Reference>(planned);
  EnvConfig config;
  config.plant.vehicle.surface = SurfaceByName("gravel").value();
  StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(track, ref, config);
  ASSERT_FALSE(env.ok());
  EXPECT_EQ(env.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(env.status().field(), "surface");
  EXPECT_NE(env.status().message().find("was planned on tarmac"), std::string::npos)
      << env.status().message();
  EXPECT_NE(env.status().message().find("drives on gravel"), std::string::npos);
  config.allow_surface_mismatch = true;
  EXPECT_TRUE(DriftEnv::Create(track, ref, config).ok());
  // Same surface, or a reference not tied to one: accepted.
  config.allow_surface_mismatch = false;
  planned.set_surface("gravel");
  EXPECT_TRUE(DriftEnv::Create(track, std::make_shared<Reference>(planned), config).ok());
  planned.set_surface("");
  EXPECT_TRUE(DriftEnv::Create(track, std::make_shared<Reference>(planned), config).ok());
  // The same surface at another friction (a plan made with --mu) is another surface too.
  planned.set_surface("gravel", 0.9);
  env = DriftEnv::Create(track, std::make_shared<Reference>(planned), config);
  ASSERT_FALSE(env.ok());
  EXPECT_EQ(env.status().field(), "surface");
  EXPECT_NE(env.status().message().find("gravel at mu 0.9"), std::string::npos)
      << env.status().message();
  planned.set_surface("gravel", 0.6);
  EXPECT_TRUE(DriftEnv::Create(track, std::make_shared<Reference>(planned), config).ok());
}

}  // namespace
}  // namespace driftlab

namespace driftlab {
namespace {

// A policy's float32 output at the bound (float32 0.8 = 0.800000012) is the bound; beyond a
// float32 rounding it is refused, and the message shows the value with the digits that differ.
// An EpisodeStart at a track arc length (or lap fraction) puts the car on the centreline
// reference there, heading along it with no progress; a random start differs by seed; a start
// out of range, several starts and a random start on an open track name their field.
TEST(EnvStartTest, AStartPositionLandsWhereAskedAndBadOnesNameTheirField) {
  EnvFixture f = Make("senato");
  const double length = f.track->length_m();
  std::vector<double> obs;
  StepInfo info;
  for (double s : {0.0, 120.0, 0.5 * length, length - 1.0}) {
    EpisodeStart start;
    start.track_s_m = s;
    ASSERT_TRUE(start.IsValid(*f.track, *f.reference).ok());
    f.env->Reset(1, start, &obs, &info);
    const Eigen::Vector2d want = f.track->centreline().Position(s);
    EXPECT_NEAR(info.track_s_m, s, 0.05) << s;
    EXPECT_NEAR(info.x_m, want.x(), 0.05) << s;
    EXPECT_NEAR(info.y_m, want.y(), 0.05) << s;
    EXPECT_NEAR(WrapAngle(info.yaw_rad - f.track->centreline().Heading(s)), 0.0, 1e-3) << s;
    EXPECT_EQ(info.progress_m, 0.0);
    EXPECT_NEAR(obs[0], 0.0, 1e-6);  // On the reference.
  }
  EpisodeStart fraction;
  fraction.lap_fraction = 0.25;
  f.env->Reset(1, fraction, &obs, &info);
  EXPECT_NEAR(info.track_s_m, 0.25 * length, 0.05);
  // A random start for this reset only, on an env whose config starts at the line.
  EpisodeStart random;
  random.random_start = true;
  StepInfo a, b;
  f.env->Reset(1, random, &obs, &a);
  f.env->Reset(2, random, &obs, &b);
  EXPECT_GT(std::abs(a.track_s_m - b.track_s_m), 1.0);
  f.env->Reset(2, &obs, &info);
  EXPECT_NEAR(info.track_s_m, 0.0, 0.05);

  auto error = [&](const EpisodeStart& start, const Track& track, const Reference& ref) {
    Status s = start.IsValid(track, ref);
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
    return s.field() + " | " + s.message();
  };
  EpisodeStart beyond;
  beyond.track_s_m = 5000;
  EXPECT_EQ(error(beyond, *f.track, *f.reference),
            "start_s_m | start_s_m = 5000 is beyond the track's " + FormatNumber(length) +
                " m (senato); give [0, " + FormatNumber(length) + ") m");
  beyond.track_s_m = -1;
  EXPECT_EQ(error(beyond, *f.track, *f.reference).substr(0, 42),
            "start_s_m | start_s_m = -1 is out of range");
  EpisodeStart bad_fraction;
  bad_fraction.lap_fraction = 1.0;
  EXPECT_EQ(error(bad_fraction, *f.track, *f.reference),
            "start_fraction | EpisodeStart.start_fraction = 1 is out of range [0, 1)");
  EpisodeStart two;
  two.track_s_m = 1.0;
  two.random_start = true;
  EXPECT_EQ(error(two, *f.track, *f.reference).substr(0, 30), "random_start | give one start:");
  EnvFixture open = Make("straight");
  EXPECT_NE(error(random, *open.track, *open.reference).find("is open"), std::string::npos);
}

TEST(EnvActionTest, Float32BoundsAreAcceptedAndNearMissesNamedExactly) {
  EnvFixture s = Make("senato");
  std::vector<double> obs;
  s.env->Reset(1, &obs);
  StepResult r;
  const double f32_steer = static_cast<double>(0.8f), f32_throttle = static_cast<double>(0.6f);
  ASSERT_GT(f32_steer, 0.8);
  const double at_bounds[2] = {f32_steer, f32_throttle};
  EXPECT_TRUE(s.env->Step(at_bounds, 2, &r).ok());
  const double over[2] = {0.800002, 0.7};
  const Status st = s.env->Step(over, 2, &r);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.message().find("action[0] (steer) = 0.800002 is outside [-0.8, 0.8]"),
            std::string::npos)
      << st.message();
  const BoxSpec& spec = s.env->action_spec();
  EXPECT_TRUE(spec.Accepts(0, -static_cast<double>(0.8f)));
  EXPECT_FALSE(spec.Accepts(0, -0.80001));
  EXPECT_FALSE(spec.Accepts(1, std::nan("")));
}

// A reference with controls along the straight's centreline: steer 0.05 + 0.001 s rad (a ramp),
// rear slip ratio 0.05, speed 8 + 0.02 s m/s.
std::shared_ptr<const Reference> StraightWithControls(const Track& track) {
  const Path& c = track.centreline();
  std::vector<ReferencePoint> pts;
  double t = 0.0;
  for (int i = 0; i < c.num_nodes(); ++i) {
    const double s = c.node_s(i), v = 8.0 + 0.02 * s;
    if (i > 0) t += c.node_spacing_m() / v;
    const Eigen::Vector2d p = c.node_position(i);
    pts.push_back({p.x(), p.y(), c.node_heading(i), v, 0.0, 0.0, t, 0.05 + 0.001 * s, 0.05});
  }
  return std::make_shared<Reference>(
      Reference::FromPoints(pts, false, 0.0, "straight:controls").value());
}

TEST(EnvExtrasTest, TheObservationCarriesTheCarsStateAndTheReferenceAhead) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("straight").value());
  auto ref = StraightWithControls(*track);
  EnvConfig config;
  config.observe_vehicle_state = true;
  config.observe_reference_ahead = true;
  config.start_in_reference_state = true;
  config.lookahead_spacing_m = 5.0;
  auto env = DriftEnv::Create(track, ref, config).value();
  const int n = config.lookahead_points, at = 8 + 3 * n;
  ASSERT_EQ(env->observation_spec().size(), 8 + 3 * n + 6 + 2 * n);
  EXPECT_EQ(env->observation_spec().names[at], "speed_mps");
  EXPECT_EQ(env->observation_spec().names[at + 5], "prev_throttle_action");
  EXPECT_EQ(env->observation_spec().names[at + 6], "v_ref_1_minus_v_mps");
  EXPECT_EQ(env->observation_spec().names[at + 6 + n], "steer_ref_1_rad");
  std::vector<double> obs;
  StepInfo info;
  env->Reset(3, &obs, &info);
  // The plan's state at s = 0: its steer on the actuator and in the AAS memory, its slip ratio
  // on the wheel, the throttle memory mid-range.
  const PlantParams& pp = config.plant;
  EXPECT_NEAR(env->plant().state().steer_rad, 0.05, 1e-12);
  EXPECT_NEAR(env->plant().rear_slip_ratio(), 0.05, 1e-9);
  EXPECT_NEAR(obs[at + 4], 0.05 / pp.max_steer_rad, 1e-12);
  EXPECT_NEAR(obs[at + 5], 0.8, 1e-12);
  StepResult r;
  for (int k = 0; k < 20; ++k) {
    const double action[2] = {0.1, 0.75};
    ASSERT_TRUE(env->Step(action, 2, &r).ok());
    const PlantState& x = env->plant().state();
    EXPECT_DOUBLE_EQ(r.observation[at], x.speed_mps());
    EXPECT_DOUBLE_EQ(r.observation[at + 1], x.yaw_rate_radps);
    EXPECT_DOUBLE_EQ(r.observation[at + 2], x.steer_rad);
    EXPECT_DOUBLE_EQ(r.observation[at + 3], env->plant().rear_slip_ratio());
    // The AAS memory is the action the plant received this step.
    EXPECT_DOUBLE_EQ(r.observation[at + 4], r.info.steer_action);
    EXPECT_DOUBLE_EQ(r.observation[at + 5], r.info.throttle_action);
    // Ahead: the straight runs along its centreline, so the reference's arc length is the
    // car's projection on it; the formulas above give speed and steer there.
    const double sigma = ref->path().Project({x.x_m, x.y_m}).s_m;
    for (int j = 1; j <= n; ++j) {
      const double s = sigma + 5.0 * j;
      EXPECT_NEAR(r.observation[at + 5 + j], 8.0 + 0.02 * s - x.speed_mps(), 1e-6) << j;
      EXPECT_NEAR(r.observation[at + 5 + n + j], 0.05 + 0.001 * s, 1e-6) << j;
    }
  }
}

TEST(EnvExtrasTest, TheSteerFeedforwardAddsThePlansSteerAhead) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack("straight").value());
  auto ref = StraightWithControls(*track);
  EnvConfig config;
  config.steer_feedforward = true;
  config.smoothing.enabled = false;
  auto env = DriftEnv::Create(track, ref, config).value();
  std::vector<double> obs;
  env->Reset(1, &obs);
  StepResult r;
  for (int k = 0; k < 10; ++k) {
    const PlantState x = env->plant().state();
    const double sigma = ref->path().Project({x.x_m, x.y_m}).s_m + 0.1 * x.speed_mps();
    const double expected = (0.05 + 0.001 * sigma) / config.plant.max_steer_rad;
    const double residual = k % 2 == 0 ? 0.0 : -0.1;
    const double action[2] = {residual, 0.7};
    ASSERT_TRUE(env->Step(action, 2, &r).ok());
    EXPECT_NEAR(r.info.steer_action, expected + residual, 1e-6) << k;
  }
  // The sum stays inside the steer bounds.
  const double full[2] = {0.8, 0.7};
  ASSERT_TRUE(env->Step(full, 2, &r).ok());
  EXPECT_DOUBLE_EQ(r.info.steer_action, 0.8);
  // Off, the action is the steer.
  config.steer_feedforward = false;
  auto plain = DriftEnv::Create(track, ref, config).value();
  plain->Reset(1, &obs);
  const double zero[2] = {0.0, 0.7};
  ASSERT_TRUE(plain->Step(zero, 2, &r).ok());
  EXPECT_EQ(r.info.steer_action, 0.0);
}

}  // namespace
}  // namespace driftlab

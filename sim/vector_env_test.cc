#include "sim/vector_env.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "base/parallel.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

// A config whose episodes differ by seed (random start, randomised plant) and end within a few
// dozen steps (truncation at max_steps), so a short run crosses episode boundaries.
VectorEnvConfig MakeConfig(int num_envs, bool auto_reset, int max_steps = 25) {
  VectorEnvConfig c;
  c.track = std::make_shared<Track>(LoadBuiltinTrack("senato").value());
  c.reference = std::make_shared<Reference>(Reference::Centreline(*c.track, {}).value());
  c.env.random_start = true;
  c.env.plant.friction_randomisation = 0.2;
  c.env.plant.mass_randomisation = 0.1;
  c.env.max_steps = max_steps;
  c.num_envs = num_envs;
  c.seed = 7;
  c.auto_reset = auto_reset;
  return c;
}

std::unique_ptr<DriftEnv> MakeEnv(const VectorEnvConfig& c) {
  return DriftEnv::Create(c.track, c.reference, c.env).value();
}

// A steering controller on the observation (towards the third reference point ahead), with a
// per-env, per-step throttle so that the envs' actions differ.
void Act(const std::vector<double>& obs, int lookahead, int env, int step, double* action) {
  const double x = obs[8 + lookahead + 4], y = obs[8 + lookahead + 5];
  action[0] = std::clamp(1.5 * std::atan2(y, x), -0.8, 0.8);
  action[1] = 0.6 + 0.4 * ((env * 7 + step * 3) % 11) / 10.0;
}

// Bitwise equality of two double arrays (EXPECT_EQ on doubles would pass -0.0 == 0.0).
bool SameBits(const double* a, const double* b, size_t n) {
  return std::memcmp(a, b, n * sizeof(double)) == 0;
}

// Steps `num_envs` envs for `steps` steps through a VectorEnv (with `pool` when not null) and the
// same envs as separate DriftEnvs one after the other, resetting an ended one by hand with the
// documented seed sequence (seed + i, then + num_envs per episode); every output must match bit
// for bit.
void ExpectMatchesSeparateEnvs(int num_envs, ParallelFor* pool, int steps) {
  const VectorEnvConfig config = MakeConfig(num_envs, /*auto_reset=*/true);
  std::unique_ptr<VectorEnv> venv = VectorEnv::Create(config, pool).value();
  const int obs_dim = venv->observation_spec().size();
  const int lookahead = config.env.lookahead_points;

  std::vector<std::unique_ptr<DriftEnv>> envs;
  std::vector<uint64_t> next_seed;
  std::vector<std::vector<double>> obs(num_envs);
  for (int i = 0; i < num_envs; ++i) {
    envs.push_back(MakeEnv(config));
    next_seed.push_back(config.seed + i);
    envs[i]->Reset(next_seed[i], &obs[i]);
    next_seed[i] += num_envs;
  }
  std::vector<double> vobs;
  ASSERT_TRUE(venv->Reset({}, std::nullopt, &vobs).ok());
  ASSERT_EQ(vobs.size(), static_cast<size_t>(num_envs * obs_dim));
  for (int i = 0; i < num_envs; ++i) {
    ASSERT_TRUE(SameBits(vobs.data() + i * obs_dim, obs[i].data(), obs_dim)) << "env " << i;
  }

  int episodes_ended = 0;
  std::vector<double> actions(num_envs * 2);
  StepBatch batch;
  for (int t = 0; t < steps; ++t) {
    for (int i = 0; i < num_envs; ++i) Act(obs[i], lookahead, i, t, &actions[2 * i]);
    ASSERT_TRUE(venv->Step(actions.data(), actions.size(), &batch).ok());
    std::vector<double> finals;
    for (int i = 0; i < num_envs; ++i) {
      StepResult r;
      ASSERT_TRUE(envs[i]->Step(&actions[2 * i], 2, &r).ok());
      const std::string where = "env " + std::to_string(i) + " step " + std::to_string(t);
      EXPECT_TRUE(SameBits(&batch.rewards[i], &r.reward, 1)) << where;
      EXPECT_TRUE(SameBits(&batch.progress_m[i], &r.info.progress_m, 1)) << where;
      EXPECT_TRUE(SameBits(&batch.speed_mps[i], &r.info.speed_mps, 1)) << where;
      EXPECT_TRUE(SameBits(&batch.sideslip_rad[i], &r.info.sideslip_rad, 1)) << where;
      EXPECT_TRUE(SameBits(&batch.time_s[i], &r.info.time_s, 1)) << where;
      EXPECT_TRUE(SameBits(&batch.lap_time_s[i], &r.info.lap_time_s, 1)) << where;
      EXPECT_EQ(batch.terminated[i] != 0, r.terminated) << where;
      EXPECT_EQ(batch.truncated[i] != 0, r.truncated) << where;
      EXPECT_EQ(batch.end_reasons[i], r.end_reason) << where;
      obs[i] = r.observation;
      if (r.terminated || r.truncated) {
        ++episodes_ended;
        finals.insert(finals.end(), r.observation.begin(), r.observation.end());
        envs[i]->Reset(next_seed[i], &obs[i]);
        next_seed[i] += num_envs;
      }
      ASSERT_TRUE(SameBits(batch.observations.data() + i * obs_dim, obs[i].data(), obs_dim))
          << where;
    }
    ASSERT_EQ(batch.final_observations.size(), finals.size()) << "step " << t;
    EXPECT_TRUE(SameBits(batch.final_observations.data(), finals.data(), finals.size()))
        << "step " << t;
  }
  // The run crossed episode boundaries, so the auto-reset seeds were checked too.
  EXPECT_GE(episodes_ended, num_envs);
}

TEST(VectorEnvTest, MatchesSeparateEnvsSteppedSequentially) {
  ExpectMatchesSeparateEnvs(/*num_envs=*/5, /*pool=*/nullptr, /*steps=*/60);
}

TEST(VectorEnvTest, ParallelPoolMatchesSeparateEnvsSteppedSequentially) {
  // 100 envs are 7 chunks of 16: the pool's 3 helpers and the caller share them.
  ParallelFor pool(3);
  ASSERT_EQ(pool.helpers(), 3);
  ExpectMatchesSeparateEnvs(/*num_envs=*/100, &pool, /*steps=*/60);
}

TEST(VectorEnvTest, AutoResetReportsTheNewEpisodeAndTheFinalObservation) {
  const int n = 3, max_steps = 4;
  const VectorEnvConfig config = MakeConfig(n, /*auto_reset=*/true, max_steps);
  std::unique_ptr<VectorEnv> venv = VectorEnv::Create(config).value();
  const int obs_dim = venv->observation_spec().size();
  std::vector<double> obs;
  ASSERT_TRUE(venv->Reset({}, std::nullopt, &obs).ok());
  const std::vector<double> actions = {0.0, 0.8, 0.1, 0.7, -0.1, 0.9};
  StepBatch batch;
  for (int t = 0; t < max_steps - 1; ++t) {
    ASSERT_TRUE(venv->Step(actions.data(), actions.size(), &batch).ok());
    EXPECT_TRUE(batch.final_observations.empty());
  }
  // Step max_steps truncates every episode and starts the next.
  ASSERT_TRUE(venv->Step(actions.data(), actions.size(), &batch).ok());
  ASSERT_EQ(batch.final_observations.size(), static_cast<size_t>(n * obs_dim));
  for (int i = 0; i < n; ++i) {
    EXPECT_EQ(batch.truncated[i], 1) << i;
    EXPECT_EQ(batch.end_reasons[i], EndReason::kMaxSteps) << i;
    // The new episode is env i's second: seed + i + n.
    std::unique_ptr<DriftEnv> fresh = MakeEnv(config);
    std::vector<double> first;
    fresh->Reset(config.seed + i + n, &first);
    EXPECT_TRUE(SameBits(batch.observations.data() + i * obs_dim, first.data(), obs_dim)) << i;
    // The final observation is the old episode's last: it differs from the new first one.
    EXPECT_FALSE(SameBits(batch.final_observations.data() + i * obs_dim, first.data(), obs_dim));
    EXPECT_FALSE(venv->env(i).episode_done()) << i;
  }
  // The new episodes run on.
  ASSERT_TRUE(venv->Step(actions.data(), actions.size(), &batch).ok());
  EXPECT_TRUE(batch.final_observations.empty());
  EXPECT_EQ(batch.truncated[0], 0);
}

TEST(VectorEnvTest, WithoutAutoResetAnEndedEnvNeedsReset) {
  const VectorEnvConfig config = MakeConfig(2, /*auto_reset=*/false, /*max_steps=*/2);
  std::unique_ptr<VectorEnv> venv = VectorEnv::Create(config).value();
  const std::vector<double> actions = {0.0, 0.8, 0.0, 0.8};
  StepBatch batch;
  Status s = venv->Step(actions.data(), actions.size(), &batch);
  EXPECT_EQ(s.code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(s.message().find("env 0 has no running episode"), std::string::npos) << s.message();
  std::vector<double> obs;
  ASSERT_TRUE(venv->Reset({}, std::nullopt, &obs).ok());
  ASSERT_TRUE(venv->Step(actions.data(), actions.size(), &batch).ok());
  ASSERT_TRUE(venv->Step(actions.data(), actions.size(), &batch).ok());
  EXPECT_EQ(batch.truncated[1], 1);
  EXPECT_TRUE(batch.final_observations.empty());
  s = venv->Step(actions.data(), actions.size(), &batch);
  EXPECT_EQ(s.code(), StatusCode::kFailedPrecondition);
  // Resetting env 1 alone is not enough: env 0 ended too.
  ASSERT_TRUE(venv->Reset({1}, std::nullopt, &obs).ok());
  s = venv->Step(actions.data(), actions.size(), &batch);
  EXPECT_NE(s.message().find("env 0 has"), std::string::npos) << s.message();
  ASSERT_TRUE(venv->Reset({0}, std::nullopt, &obs).ok());
  EXPECT_TRUE(venv->Step(actions.data(), actions.size(), &batch).ok());
}

// Next-step autoreset: an env listed in reset_envs is reset with its own next seed instead of
// stepped (its action ignored, even out of range), reporting reward 0, no end and the new
// episode's first observation, bit for bit a separate env's reset; the others step as usual.
TEST(VectorEnvTest, ResetEnvsAreResetInsteadOfStepped) {
  const VectorEnvConfig config = MakeConfig(3, /*auto_reset=*/false, /*max_steps=*/3);
  std::unique_ptr<VectorEnv> venv = VectorEnv::Create(config).value();
  std::vector<double> obs;
  ASSERT_TRUE(venv->Reset({}, std::nullopt, &obs).ok());
  std::vector<double> actions = {0.0, 0.8, 0.0, 0.8, 0.0, 0.8};
  StepBatch batch;
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(venv->Step(actions.data(), 6, &batch).ok());
  ASSERT_EQ(batch.truncated[1], 1);
  actions[2] = 99.0;  // Env 1's action: ignored.
  ASSERT_TRUE(venv->Step(actions.data(), 6, {1, 0, 2}, &batch).ok());
  const int obs_dim = venv->observation_spec().size();
  std::unique_ptr<DriftEnv> twin = MakeEnv(config);
  StepInfo info;
  twin->Reset(config.seed + 1 + 3, &obs, &info);  // Env 1's second episode: seed + 1 + N.
  EXPECT_TRUE(SameBits(batch.observations.data() + obs_dim, obs.data(), obs_dim));
  EXPECT_EQ(batch.rewards[1], 0.0);
  EXPECT_EQ(batch.terminated[1] + batch.truncated[1], 0);
  EXPECT_EQ(batch.end_reasons[1], EndReason::kNone);
  EXPECT_EQ(batch.x_m[1], info.x_m);
  EXPECT_EQ(batch.progress_m[1], 0.0);
  for (int p = 0; p < kRewardParts; ++p) EXPECT_EQ(batch.reward_parts[kRewardParts + p], 0.0);
  // Every env runs a new episode now.
  actions[2] = 0.0;
  ASSERT_TRUE(venv->Step(actions.data(), 6, &batch).ok());
  EXPECT_GT(batch.time_s[1], 0.0);
  Status s = venv->Step(actions.data(), 6, {2, 2}, &batch);
  EXPECT_EQ(s.field(), "reset_env_indices[1]");
  EXPECT_EQ(s.message(), "reset_env_indices[1] = 2 is listed twice");
  s = venv->Step(actions.data(), 6, {3}, &batch);
  EXPECT_EQ(s.message(), "reset_env_indices[0] = 3 is out of range [0, 2]");
}

// Rebuild puts every env on a new config (here another surface) and reference; the envs keep
// their seed sequences and need a reset; a config that cannot be built changes nothing.
TEST(VectorEnvTest, RebuildChangesEveryEnvAndAFailureNone) {
  VectorEnvConfig config = MakeConfig(2, /*auto_reset=*/false);
  config.env.random_start = false;
  std::unique_ptr<VectorEnv> venv = VectorEnv::Create(config).value();
  std::vector<double> obs;
  ASSERT_TRUE(venv->Reset({}, std::nullopt, &obs).ok());
  EnvConfig gravel = config.env;
  gravel.plant.vehicle.surface = SurfaceByName("gravel").value();
  auto straight = std::make_shared<Track>(LoadBuiltinTrack("straight").value());
  auto elsewhere = std::make_shared<Reference>(Reference::Centreline(*straight, {}).value());
  EXPECT_FALSE(venv->Rebuild(elsewhere, gravel).ok());  // Off senato.
  EXPECT_EQ(venv->env(0).config().plant.vehicle.surface.name, "tarmac");
  EXPECT_TRUE(venv->env(0).episode_done() == false);
  SpeedProfileOptions slow;
  slow.mu = 0.3;
  auto reference = std::make_shared<Reference>(Reference::Centreline(*config.track, slow).value());
  ASSERT_TRUE(venv->Rebuild(reference, gravel).ok());
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(venv->env(i).config().plant.vehicle.surface.name, "gravel");
    EXPECT_EQ(&venv->env(i).reference(), reference.get());
  }
  const std::vector<double> actions = {0.0, 0.8, 0.0, 0.8};
  StepBatch batch;
  EXPECT_EQ(venv->Step(actions.data(), 4, &batch).code(), StatusCode::kFailedPrecondition);
  ASSERT_TRUE(venv->Reset({}, std::nullopt, &obs).ok());
  EXPECT_TRUE(venv->Step(actions.data(), 4, &batch).ok());
}

TEST(VectorEnvTest, ABadActionAnywhereLeavesEveryEnvUnmoved) {
  const int n = 4;
  const VectorEnvConfig config = MakeConfig(n, /*auto_reset=*/false, /*max_steps=*/100);
  std::unique_ptr<VectorEnv> venv = VectorEnv::Create(config).value();
  std::unique_ptr<VectorEnv> twin = VectorEnv::Create(config).value();
  std::vector<double> obs;
  ASSERT_TRUE(venv->Reset({}, std::nullopt, &obs).ok());
  ASSERT_TRUE(twin->Reset({}, std::nullopt, &obs).ok());
  const std::vector<double> good = {0.1, 0.7, 0.0, 0.8, -0.2, 0.9, 0.3, 1.0};
  StepBatch batch, twin_batch;
  ASSERT_TRUE(venv->Step(good.data(), good.size(), &batch).ok());
  ASSERT_TRUE(twin->Step(good.data(), good.size(), &twin_batch).ok());

  struct Bad {
    size_t index;
    double value;
    std::string message;
  };
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const std::vector<Bad> bad = {
      {5, 1.5, "actions[5] (env 2 throttle) = 1.5 is outside [0.6, 1]"},
      {0, -0.9, "actions[0] (env 0 steer) = -0.9 is outside [-0.8, 0.8]"},
      {6, nan, "actions[6] (env 3 steer) = nan is outside [-0.8, 0.8]"},
      {7, 0.5, "actions[7] (env 3 throttle) = 0.5 is outside [0.6, 1]"},
  };
  const StepBatch before = batch;
  for (const Bad& b : bad) {
    std::vector<double> actions = good;
    actions[b.index] = b.value;
    Status s = venv->Step(actions.data(), actions.size(), &batch);
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
    EXPECT_EQ(s.message(), b.message);
    EXPECT_EQ(batch.observations, before.observations);  // `out` is left as it was.
  }
  Status s = venv->Step(good.data(), good.size() - 1, &batch);
  EXPECT_EQ(s.message(), "actions has 7 values; this session needs 8 (4 envs x 2)");

  // No env moved: the next good step matches the twin that never saw the bad actions.
  ASSERT_TRUE(venv->Step(good.data(), good.size(), &batch).ok());
  ASSERT_TRUE(twin->Step(good.data(), good.size(), &twin_batch).ok());
  EXPECT_TRUE(SameBits(batch.observations.data(), twin_batch.observations.data(),
                       batch.observations.size()));
  EXPECT_TRUE(SameBits(batch.time_s.data(), twin_batch.time_s.data(), n));
}

TEST(VectorEnvTest, ResetValidatesIndicesAndSeedsThemInListOrder) {
  const int n = 3;
  const VectorEnvConfig config = MakeConfig(n, /*auto_reset=*/false);
  std::unique_ptr<VectorEnv> venv = VectorEnv::Create(config).value();
  std::vector<double> obs;
  EXPECT_EQ(venv->Reset({0, 3}, std::nullopt, &obs).message(),
            "env_indices[1] = 3 is out of range [0, 2]");
  EXPECT_EQ(venv->Reset({2, 0, 2}, std::nullopt, &obs).message(),
            "env_indices[2] = 2 is listed twice");
  EXPECT_EQ(venv->Reset({0, 1, 2, 0}, std::nullopt, &obs).message(),
            "env_indices has 4 entries; the session has 3 envs");
  // A failed reset resets nothing.
  const std::vector<double> actions(2 * n, 0.8);
  StepBatch batch;
  EXPECT_EQ(venv->Step(actions.data(), actions.size(), &batch).code(),
            StatusCode::kFailedPrecondition);

  // With a seed, env_indices[k] starts from seed + k.
  ASSERT_TRUE(venv->Reset({2, 0}, uint64_t{100}, &obs).ok());
  const int obs_dim = venv->observation_spec().size();
  ASSERT_EQ(obs.size(), static_cast<size_t>(2 * obs_dim));
  for (int k = 0; k < 2; ++k) {
    std::unique_ptr<DriftEnv> env = MakeEnv(config);
    std::vector<double> first;
    env->Reset(100 + k, &first);
    EXPECT_TRUE(SameBits(obs.data() + k * obs_dim, first.data(), obs_dim)) << k;
  }
}

TEST(VectorEnvTest, ConfigIsValidNamesTheField) {
  VectorEnvConfig config = MakeConfig(0, false);
  EXPECT_EQ(config.IsValid().message(), "num_envs = 0 is out of range [1, inf)");
  config.num_envs = 1;
  config.track = nullptr;
  EXPECT_EQ(VectorEnv::Create(config).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace driftlab

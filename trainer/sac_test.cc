#include "trainer/sac.h"

#include <gtest/gtest.h>

#include <cmath>

#include "base/random.h"
#include "trainer/sac_autograd_reference.h"

namespace driftlab {
namespace {

// Lower-tail probability P(A <= a) of a = scale * tanh(u), u ~ N(mean, std^2), or the upper-tail
// P(A > a) when `upper`: whichever is small stays accurate far in the tails.
double SquashedTail(double a, double mean, double sd, double scale, bool upper) {
  const double z = (std::atanh(a / scale) - mean) / (sd * std::sqrt(2.0));
  return 0.5 * std::erfc(upper ? z : -z);
}

TEST(SquashedGaussianTest, LogProbMatchesTheNumericalDensity) {
  // Reference: log of the central finite difference of the squashed variable's CDF (erfc),
  // independent of the change-of-variables formula the actor uses.
  const double scale = 0.8;
  for (double mean : {-1.0, 0.0, 0.7}) {
    for (double log_std : {-1.5, -0.3, 0.5}) {
      for (double u : {-3.5, -1.0, 0.0, 0.4, 2.5}) {
        const double a = scale * std::tanh(u);
        const double h = 1e-6 * (scale - std::abs(a));
        const double sd = std::exp(log_std);
        const bool upper = u > mean;
        const double sign = upper ? -1.0 : 1.0;
        const double density = sign *
                               (SquashedTail(a + h, mean, sd, scale, upper) -
                                SquashedTail(a - h, mean, sd, scale, upper)) /
                               (2 * h);
        const double lp = SquashedGaussianLogProb({mean}, {log_std}, {u}, 1, {scale})[0];
        EXPECT_NEAR(lp, std::log(density), 1e-5 * std::max(1.0, std::abs(lp)))
            << "mean " << mean << " log_std " << log_std << " u " << u;
      }
    }
  }
}

TEST(SquashedGaussianTest, StableFarInTheTails) {
  // Naively log(1 - tanh(u)^2) is log(0) = -inf for |u| > ~19 in double; the stable form is not.
  const std::vector<double> lp = SquashedGaussianLogProb({0, 0}, {0, 0}, {30, -40}, 1, {1.0});
  for (double v : lp) EXPECT_TRUE(std::isfinite(v));
  // Two dimensions sum their logs.
  const double one = SquashedGaussianLogProb({0.1}, {-0.2}, {0.3}, 1, {1.0})[0];
  const double two =
      SquashedGaussianLogProb({0.1, 0.1}, {-0.2, -0.2}, {0.3, 0.3}, 2, {1.0, 1.0})[0];
  EXPECT_NEAR(two, 2 * one, 1e-12);
}

TEST(SacConfigTest, ValidityNamesTheField) {
  EXPECT_TRUE(SacConfig().IsValid().ok());
  SacConfig c;
  c.gamma = 1.0;
  EXPECT_NE(c.IsValid().message().find("gamma"), std::string::npos);
  EXPECT_FALSE(SacAgent::Create(3, {1.0}, {0.0}, SacConfig()).ok());  // low >= high.
}

TEST(SacAgentTest, ActionsStayInBoundsAndAreReproducibleForASeed) {
  SacConfig c;
  c.hidden_units = 32;
  auto a = SacAgent::Create(4, {-0.8, 0.6}, {0.8, 1.0}, c).value();
  auto b = SacAgent::Create(4, {-0.8, 0.6}, {0.8, 1.0}, c).value();
  for (int i = 0; i < 50; ++i) {
    const std::vector<double> obs = {0.1 * i, -0.2, 3.0, -1.0 * i};
    double x[2], y[2];
    a->Act(obs, false, x);
    b->Act(obs, false, y);
    EXPECT_EQ(x[0], y[0]);
    EXPECT_EQ(x[1], y[1]);
    EXPECT_GE(x[0], -0.8);
    EXPECT_LE(x[0], 0.8);
    EXPECT_GE(x[1], 0.6);
    EXPECT_LE(x[1], 1.0);
  }
}

// A small continuous-control task: drive x to 0. x' = clip(x + 0.25 a, -2, 2), reward -x^2,
// 20 steps from x ~ U[-1.5, 1.5]. The optimal return from |x0| ~ 0.75 is about -1; a random
// policy scores about -15.
double Rollout(SacAgent* agent, Rng* rng, bool deterministic, ReplayBuffer* buffer) {
  double x = rng->Uniform(-1.5, 1.5), ret = 0.0;
  for (int t = 0; t < 20; ++t) {
    double a;
    if (buffer && buffer->size() < 500) {
      a = rng->Uniform(-1.0, 1.0);  // Warm-up with random actions.
    } else {
      agent->Act({x}, deterministic, &a);
    }
    const double nx = std::clamp(x + 0.25 * a, -2.0, 2.0);
    const double r = -nx * nx;
    if (buffer) {
      EXPECT_TRUE(buffer->Add({x}, &a, r, {nx}, false).ok());
    }
    ret += r;
    x = nx;
  }
  return ret;
}

TEST(SacAgentTest, SaturatedActionsStayExactlyInsideTheBounds) {
  // Regression: a saturated tanh in float32 gave 0.8f = 0.800000012 > 0.8, which the env
  // rejected mid-training. Huge observations saturate the untrained actor.
  SacConfig c;
  c.hidden_units = 16;
  auto agent = SacAgent::Create(2, {-0.8, 0.6}, {0.8, 1.0}, c).value();
  for (double scale : {1e3, -1e3, 1e5, -1e5}) {
    for (bool det : {true, false}) {
      double a[2];
      agent->Act({scale, -scale}, det, a);
      EXPECT_GE(a[0], -0.8);
      EXPECT_LE(a[0], 0.8);
      EXPECT_GE(a[1], 0.6);
      EXPECT_LE(a[1], 1.0);
    }
  }
}

// 200 transitions of 3 observations and 2 actions, the same every time (the checkpoint tests and
// the fixture trainer/testdata/sac_checkpoint_v1.pt were made with them).
ReplayBuffer CheckpointTestBuffer() {
  ReplayBuffer buffer(1000, 3, 2);
  Rng fill(5);
  for (int i = 0; i < 200; ++i) {
    const double act[2] = {fill.Uniform(-1, 1), fill.Uniform(0, 2)};
    EXPECT_TRUE(buffer
                    .Add({fill.Uniform(-1, 1), fill.Uniform(-1, 1), 0.5}, act, fill.Uniform(),
                         {fill.Uniform(-1, 1), 0.0, 0.5}, i % 17 == 0)
                    .ok());
  }
  return buffer;
}

TEST(SacAgentTest, CheckpointRoundTripResumesTheSameRun) {
  SacConfig c;
  c.hidden_units = 32;
  c.batch_size = 16;
  c.actor_update_interval = 3;  // 25 updates end between actor updates: the last info travels.
  auto a = SacAgent::Create(3, {-1.0, 0.0}, {1.0, 2.0}, c).value();
  ReplayBuffer buffer = CheckpointTestBuffer();
  Rng rng(7);
  TransitionBatch batch;
  for (int k = 0; k < 25; ++k) {
    buffer.Sample(c.batch_size, &rng, &batch);
    a->Update(batch);
  }
  const std::string path = ::testing::TempDir() + "/sac.ckpt";
  ASSERT_TRUE(a->Save(path).ok());
  // A fresh agent (another seed, so different weights) loads it and acts identically.
  SacConfig other = c;
  other.seed = 999;
  auto b = SacAgent::Create(3, {-1.0, 0.0}, {1.0, 2.0}, other).value();
  ASSERT_TRUE(b->Load(path).ok());
  EXPECT_EQ(b->critic_updates(), 25);
  EXPECT_EQ(b->alpha(), a->alpha());
  // Resumed training is identical to uninterrupted training: same batches, same updates.
  Rng rng_b = rng;
  for (int k = 0; k < 10; ++k) {
    TransitionBatch ba, bb;
    buffer.Sample(c.batch_size, &rng, &ba);
    buffer.Sample(c.batch_size, &rng_b, &bb);
    const SacUpdateInfo ia = a->Update(ba), ib = b->Update(bb);
    EXPECT_EQ(ia.critic_loss, ib.critic_loss) << "update " << k;
    EXPECT_EQ(ia.actor_loss, ib.actor_loss);
  }
  for (int i = 0; i < 10; ++i) {
    const std::vector<double> obs = {0.1 * i, -0.3, 0.5};
    double x[2], y[2];
    a->Act(obs, true, x);
    b->Act(obs, true, y);
    EXPECT_EQ(x[0], y[0]);
    EXPECT_EQ(x[1], y[1]);
    a->Act(obs, false, x);  // Stochastic too: the generator state travelled.
    b->Act(obs, false, y);
    EXPECT_EQ(x[0], y[0]);
  }
  // Mismatched sizes and unreadable files are named.
  auto wrong = SacAgent::Create(4, {-1.0, 0.0}, {1.0, 2.0}, c).value();
  Status st = wrong->Load(path);
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find("3 observations"), std::string::npos) << st.message();
  st = b->Load(::testing::TempDir() + "/no_such.ckpt");
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find("no_such.ckpt"), std::string::npos);
}

// The networks see obs / observation_scale: an agent with scales acting on obs behaves exactly
// as the same networks without scales acting on the scaled obs; checkpoints carry the scales.
TEST(SacAgentTest, ObservationScaleDividesTheInputsAndTravelsInTheCheckpoint) {
  SacConfig plain;
  plain.hidden_units = 16;
  SacConfig scaled = plain;
  scaled.observation_scale = {10.0, 0.5, 2.0};
  auto a = SacAgent::Create(3, {-1.0, 0.0}, {1.0, 2.0}, scaled).value();
  auto b = SacAgent::Create(3, {-1.0, 0.0}, {1.0, 2.0}, plain).value();  // Same seed: same nets.
  const std::vector<double> obs = {25.0, -0.4, 3.0};
  const std::vector<double> divided = {2.5, -0.8, 1.5};
  double x[2], y[2];
  a->Act(obs, true, x);
  b->Act(divided, true, y);
  EXPECT_FLOAT_EQ(x[0], y[0]);
  EXPECT_FLOAT_EQ(x[1], y[1]);
  // The checkpoint carries the scales: FromCheckpoint rebuilds the same policy; an agent with
  // other scales refuses it.
  const std::string path = ::testing::TempDir() + "/scaled.ckpt";
  ASSERT_TRUE(a->Save(path).ok());
  auto c = SacAgent::FromCheckpoint(path, {-1.0, 0.0}, {1.0, 2.0}).value();
  EXPECT_EQ(c->config().observation_scale, scaled.observation_scale);
  double z[2];
  c->Act(obs, true, z);
  EXPECT_EQ(z[0], x[0]);
  EXPECT_EQ(z[1], x[1]);
  const Status st = b->Load(path);
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("observation scales"), std::string::npos) << st.message();
  // Wrong sizes and non-positive scales are refused.
  SacConfig bad = plain;
  bad.observation_scale = {1.0, 2.0};
  EXPECT_FALSE(SacAgent::Create(3, {-1.0, 0.0}, {1.0, 2.0}, bad).ok());
  bad.observation_scale = {1.0, 0.0, 2.0};
  EXPECT_FALSE(bad.IsValid().ok());
}

TEST(SacAgentTest, LearnsASmallControlTask) {
  SacConfig c;
  c.hidden_units = 64;
  c.batch_size = 64;
  c.gamma = 0.9;
  c.actor_update_interval = 1;
  c.actor_lr = 1e-3;
  c.alpha_lr = 1e-3;
  auto agent = SacAgent::Create(1, {-1.0}, {1.0}, c).value();
  ReplayBuffer buffer(20000, 1, 1);
  Rng rng(3);
  TransitionBatch batch;
  for (int episode = 0; episode < 150; ++episode) {
    Rollout(agent.get(), &rng, false, &buffer);
    if (buffer.size() >= 500) {
      for (int k = 0; k < 20; ++k) {
        buffer.Sample(c.batch_size, &rng, &batch);
        agent->Update(batch);
      }
    }
  }
  double eval = 0.0;
  Rng eval_rng(99);
  for (int i = 0; i < 20; ++i) eval += Rollout(agent.get(), &eval_rng, true, nullptr) / 20;
  RecordProperty("eval_return", std::to_string(eval));
  EXPECT_GT(eval, -3.0) << "mean evaluation return";
  EXPECT_GT(agent->critic_updates(), 2000);
}

}  // namespace
}  // namespace driftlab

namespace driftlab {
namespace {

TEST(SacAgentTest, BellmanTargetBootstrapsOnlyWithoutTermination) {
  // One state, reward 1. Terminated transitions: Q -> 1. Not terminated (a truncated step or a
  // self-loop): Q -> 1 / (1 - gamma) = 10. Entropy switched off (alpha ~ 0), hard target updates.
  for (bool terminated : {true, false}) {
    SacConfig c;
    c.hidden_units = 32;
    c.batch_size = 32;
    c.gamma = 0.9;
    c.tau = 1.0;
    c.auto_entropy = false;
    c.initial_alpha = 1e-9;
    c.critic_lr = 3e-3;
    auto agent = SacAgent::Create(1, {-1.0}, {1.0}, c).value();
    TransitionBatch b;
    b.size = 32;
    b.obs.assign(32, 0.5f);
    b.next_obs.assign(32, 0.5f);
    b.reward.assign(32, 1.0f);
    b.terminated.assign(32, terminated ? 1.0f : 0.0f);
    Rng rng(1);
    b.action.resize(32);
    for (float& a : b.action) a = static_cast<float>(rng.Uniform(-1, 1));
    double q = 0.0;
    for (int k = 0; k < 1500; ++k) q = agent->Update(b).q_mean;
    EXPECT_NEAR(q, terminated ? 1.0 : 10.0, terminated ? 0.05 : 0.5) << "terminated " << terminated;
  }
}

}  // namespace
}  // namespace driftlab

namespace driftlab {
namespace {

// A buffer of transitions for 5 observations and the bounds below.
ReplayBuffer FilledBuffer(int obs_dim) {
  ReplayBuffer buffer(500, obs_dim, 2);
  Rng fill(11);
  for (int i = 0; i < 300; ++i) {
    std::vector<double> o(obs_dim), n(obs_dim);
    for (double& v : o) v = fill.Uniform(-2, 2);
    for (double& v : n) v = fill.Uniform(-2, 2);
    const double act[2] = {fill.Uniform(-0.8, 0.8), fill.Uniform(0.3, 1.0)};
    EXPECT_TRUE(buffer.Add(o, act, fill.Uniform(-1, 1), n, i % 13 == 0).ok());
  }
  return buffer;
}

TEST(SacAgentTest, FastUpdateMatchesLibTorchAutograd) {
  // The hand-written gradients (trainer/mlp.h, sac.cc) against LibTorch autograd running the
  // same algorithm from the same weights and noise: losses, alpha and every parameter after
  // several updates, actor and alpha included, an odd batch (uneven halves) and scaled inputs.
  for (int batch : {8, 7}) {
    for (int actor_every : {1, 2}) {
      SacConfig c;
      c.hidden_units = 16;
      c.batch_size = batch;
      c.actor_update_interval = actor_every;
      c.update_threads = 2;
      c.observation_scale = {1.0, 2.0, 0.5, 4.0, 1.0};
      const std::vector<double> low = {-0.8, 0.3}, high = {0.8, 1.0};
      auto agent = SacAgent::Create(5, low, high, c).value();
      const std::string path = ::testing::TempDir() + "/fresh.pt";
      ASSERT_TRUE(agent->Save(path).ok());
      auto ref = SacAutogradReference::FromFreshCheckpoint(path, 5, low, high, c).value();
      ReplayBuffer buffer = FilledBuffer(5);
      Rng rng(3);
      TransitionBatch b;
      for (int k = 0; k < 6; ++k) {
        buffer.Sample(batch, &rng, &b);
        const SacUpdateInfo mine = agent->Update(b), theirs = ref->Update(b);
        const std::string where = "batch " + std::to_string(batch) + ", actor every " +
                                  std::to_string(actor_every) + ", update " + std::to_string(k);
        EXPECT_NEAR(mine.critic_loss, theirs.critic_loss, 1e-5 * (1 + theirs.critic_loss)) << where;
        EXPECT_NEAR(mine.q_mean, theirs.q_mean, 1e-5) << where;
        EXPECT_EQ(mine.actor_updated, theirs.actor_updated) << where;
        EXPECT_NEAR(mine.actor_loss, theirs.actor_loss, 1e-5) << where;
        EXPECT_NEAR(mine.entropy, theirs.entropy, 1e-5) << where;
        EXPECT_NEAR(mine.alpha, theirs.alpha, 1e-7) << where;
        EXPECT_NEAR(mine.alpha_loss, theirs.alpha_loss, 1e-5) << where;
      }
      ASSERT_TRUE(agent->Save(path).ok());
      // Adam's first steps move each parameter by ~lr = 1e-3; agreement to 1e-5 means the same
      // gradients, not merely the same signs.
      EXPECT_LT(ref->MaxParameterDifference(path).value(), 1e-5) << "batch " << batch;
    }
  }
}

TEST(SacAgentTest, UpdatesAreBitIdenticalOnOneAndTwoThreads) {
  SacConfig c;
  c.hidden_units = 32;
  c.batch_size = 33;
  c.actor_update_interval = 2;
  std::vector<std::unique_ptr<SacAgent>> agents;
  for (int threads : {1, 2}) {
    c.update_threads = threads;
    agents.push_back(SacAgent::Create(5, {-0.8, 0.3}, {0.8, 1.0}, c).value());
  }
  ReplayBuffer buffer = FilledBuffer(5);
  Rng r1(9), r2(9);
  for (int k = 0; k < 20; ++k) {
    TransitionBatch b1, b2;
    buffer.Sample(c.batch_size, &r1, &b1);
    buffer.Sample(c.batch_size, &r2, &b2);
    const SacUpdateInfo i1 = agents[0]->Update(b1), i2 = agents[1]->Update(b2);
    ASSERT_EQ(i1.critic_loss, i2.critic_loss) << k;
    ASSERT_EQ(i1.actor_loss, i2.actor_loss) << k;
    ASSERT_EQ(i1.alpha, i2.alpha) << k;
  }
  double a1[2], a2[2];
  agents[0]->Act({0.1, 0.2, 0.3, 0.4, 0.5}, true, a1);
  agents[1]->Act({0.1, 0.2, 0.3, 0.4, 0.5}, true, a2);
  EXPECT_EQ(a1[0], a2[0]);
  EXPECT_EQ(a1[1], a2[1]);
}

TEST(SacAgentTest, ResumesACheckpointWrittenBeforeTheFastUpdate) {
  // trainer/testdata/sac_checkpoint_v1.pt: written by the LibTorch-autograd agent (LibTorch Adam
  // optimisers) after 7 updates of the run below; the numbers are what that agent printed for
  // the next updates. The Adam moments come across: with fresh critic moments q_mean would differ
  // from the third digit on.
  SacConfig c;
  c.hidden_units = 8;
  c.batch_size = 16;
  c.actor_update_interval = 3;
  auto agent = SacAgent::Create(3, {-1.0, 0.0}, {1.0, 2.0}, c).value();
  ASSERT_TRUE(
      agent->Load(std::string(DRIFTLAB_SOURCE_DIR) + "/trainer/testdata/sac_checkpoint_v1.pt")
          .ok());
  EXPECT_EQ(agent->critic_updates(), 7);
  ReplayBuffer buffer = CheckpointTestBuffer();
  Rng rng(7);
  TransitionBatch batch;
  for (int k = 0; k < 7; ++k) buffer.Sample(c.batch_size, &rng, &batch);
  const double critic_loss[3] = {0.477433294, 0.218576342, 0.249391079};
  const double q_mean[3] = {0.355252832, 0.359694719, 0.358637571};
  for (int k = 0; k < 3; ++k) {
    buffer.Sample(c.batch_size, &rng, &batch);
    const SacUpdateInfo info = agent->Update(batch);
    EXPECT_NEAR(info.critic_loss, critic_loss[k], 1e-5) << k;
    EXPECT_NEAR(info.q_mean, q_mean[k], 1e-5) << k;
    if (k == 1) {
      EXPECT_TRUE(info.actor_updated);
      EXPECT_NEAR(info.actor_loss, 0.140417069, 1e-5);
      EXPECT_NEAR(info.alpha, 0.199944139, 1e-7);
      EXPECT_NEAR(info.entropy, -1.62266016, 1e-5);
    }
  }
  double act[2];
  agent->Act({0.1, -0.2, 0.3}, true, act);
  EXPECT_NEAR(act[0], 0.262155652, 1e-5);
  EXPECT_NEAR(act[1], 1.11177504, 1e-5);
}

}  // namespace
}  // namespace driftlab

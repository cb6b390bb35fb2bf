#include "trainer/overlapped_learner.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <thread>

#include "trainer/rate_limiter.h"

namespace driftlab {
namespace {

TEST(RateLimiterTest, TargetIsTheSequentialLoopsUpdateCount) {
  const RateLimiter r(/*updates_per_insert=*/2, /*min_inserts=*/3, /*max_lag=*/2);
  EXPECT_EQ(r.Target(0), 0);
  EXPECT_EQ(r.Target(2), 0);
  EXPECT_EQ(r.Target(3), 2);  // After the 3rd step: its two updates.
  EXPECT_EQ(r.Target(10), 16);
}

TEST(RateLimiterTest, HoldsTheRatioFromBothSides) {
  // An actor and a learner at full speed: the learner never runs ahead of the data, the actor
  // never more than max_lag updates ahead of the learner, and a drain ends on the exact count.
  const int64_t max_lag = 3;
  RateLimiter limiter(1, 50, max_lag);
  std::atomic<bool> ahead{false}, behind{false};
  std::thread learner([&] {
    while (limiter.AwaitUpdate()) {
      if (limiter.updates() + 1 > limiter.Target(limiter.inserts())) ahead = true;
      limiter.Updated();
    }
  });
  for (int i = 0; i < 2000; ++i) {
    ASSERT_TRUE(limiter.AwaitInsert());
    if (limiter.updates() < limiter.Target(limiter.inserts() + 1) - max_lag) behind = true;
    limiter.Inserted();
    if (i % 500 == 499) {
      ASSERT_TRUE(limiter.AwaitDrained());
      EXPECT_EQ(limiter.updates(), limiter.Target(i + 1));
    }
  }
  ASSERT_TRUE(limiter.AwaitDrained());
  EXPECT_EQ(limiter.updates(), 2000 - 50 + 1);
  limiter.Close();  // Releases the learner waiting for data.
  learner.join();
  EXPECT_FALSE(ahead) << "the learner updated before its data was collected";
  EXPECT_FALSE(behind) << "the actor ran more than max_lag updates ahead";
  EXPECT_FALSE(limiter.AwaitInsert());  // Closed: nothing waits any more.
}

// A one-dimensional task: drive x to 0 (reward -x^2), as in sac_test.cc.
struct ControlTask {
  double x = 0;
  void Reset(Rng* rng) { x = rng->Uniform(-1.5, 1.5); }
  double Step(double a) {
    x = std::clamp(x + 0.25 * a, -2.0, 2.0);
    return -x * x;
  }
};

SacConfig SmallSac() {
  SacConfig c;
  c.hidden_units = 64;
  c.batch_size = 64;
  c.gamma = 0.9;
  c.actor_update_interval = 1;
  c.actor_lr = 1e-3;
  c.alpha_lr = 1e-3;
  c.update_threads = 1;
  return c;
}

double Evaluate(SacAgent* agent) {
  Rng rng(99);
  ControlTask task;
  double total = 0;
  for (int i = 0; i < 20; ++i) {
    task.Reset(&rng);
    for (int t = 0; t < 20; ++t) {
      double a;
      agent->Act({task.x}, true, &a);
      total += task.Step(a) / 20;
    }
  }
  return total;
}

// Trains 150 episodes of 20 steps, one update per step after 500 steps of random actions, on one
// thread or overlapped; returns the evaluation return.
double Train(bool overlapped, int64_t* updates) {
  auto agent = SacAgent::Create(1, {-1.0}, {1.0}, SmallSac()).value();
  ReplayBuffer buffer(20000, 1, 1);
  Rng rng(3), sample_rng(4);
  OverlapConfig oc;
  oc.batch_size = 64;
  oc.min_inserts = 500;
  std::unique_ptr<OverlappedLearner> learner;
  if (overlapped)
    learner = std::make_unique<OverlappedLearner>(agent.get(), &buffer, &sample_rng, oc);
  ControlTask task;
  TransitionBatch batch;
  int64_t steps = 0;
  for (int episode = 0; episode < 150; ++episode) {
    task.Reset(&rng);
    for (int t = 0; t < 20; ++t) {
      const double x = task.x;
      double a;
      if (learner) learner->AwaitInsert();
      if (steps < 500) {
        a = rng.Uniform(-1.0, 1.0);
      } else if (learner) {
        learner->policy().Act({x}, false, &a);
      } else {
        agent->Act({x}, false, &a);
      }
      const double r = task.Step(a);
      ++steps;
      if (learner) {
        EXPECT_TRUE(learner->Add({x}, &a, r, {task.x}, false).ok());
      } else {
        EXPECT_TRUE(buffer.Add({x}, &a, r, {task.x}, false).ok());
        if (steps >= 500) {
          buffer.Sample(64, &sample_rng, &batch);
          agent->Update(batch);
        }
      }
    }
    if (learner) learner->Drain();
  }
  learner.reset();
  *updates = agent->critic_updates();
  return Evaluate(agent.get());
}

TEST(OverlappedLearnerTest, LearnsTheSmallTaskToTheSameReturnAsTheSequentialLoop) {
  int64_t sequential_updates = 0, overlapped_updates = 0;
  const double sequential = Train(false, &sequential_updates);
  const double overlapped = Train(true, &overlapped_updates);
  RecordProperty("sequential_return", std::to_string(sequential));
  RecordProperty("overlapped_return", std::to_string(overlapped));
  // The same number of updates at the same points of collection (within the lag).
  EXPECT_EQ(sequential_updates, 3000 - 500 + 1);
  EXPECT_EQ(overlapped_updates, sequential_updates);
  // The untrained policy scores far below; the trained ones agree within a fraction of that.
  const double untrained = Evaluate(SacAgent::Create(1, {-1.0}, {1.0}, SmallSac()).value().get());
  RecordProperty("untrained_return", std::to_string(untrained));
  EXPECT_LT(untrained, -5.0);
  EXPECT_GT(sequential, -3.0);
  EXPECT_GT(overlapped, -3.0);
  EXPECT_NEAR(overlapped, sequential, 0.5);
}

}  // namespace
}  // namespace driftlab

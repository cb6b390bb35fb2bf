#include "trainer/replay_buffer.h"

#include <gtest/gtest.h>

#include <cmath>
#include <set>

namespace driftlab {
namespace {

TEST(ReplayBufferTest, SamplesOnlyFilledSlots) {
  ReplayBuffer buffer(100, 2, 1);
  for (int i = 0; i < 7; ++i) {
    const double a = i;
    ASSERT_TRUE(buffer.Add({1.0 * i, -1.0 * i}, &a, 10.0 * i, {i + 0.5, 0.0}, i == 6).ok());
  }
  Rng rng(1);
  TransitionBatch batch;
  std::set<int> seen;
  for (int k = 0; k < 50; ++k) {
    buffer.Sample(32, &rng, &batch);
    for (int b = 0; b < batch.size; ++b) {
      const int i = static_cast<int>(batch.obs[2 * b]);
      ASSERT_GE(i, 0);
      ASSERT_LT(i, 7);  // Never an unfilled (zero-initialised beyond 7) slot... index 0 is filled.
      // Every field of the row belongs to the same transition.
      EXPECT_EQ(batch.obs[2 * b + 1], -i);
      EXPECT_EQ(batch.action[b], i);
      EXPECT_EQ(batch.reward[b], 10.0f * i);
      EXPECT_EQ(batch.next_obs[2 * b], i + 0.5f);
      EXPECT_EQ(batch.terminated[b], i == 6 ? 1.0f : 0.0f);
      seen.insert(i);
    }
  }
  EXPECT_EQ(seen.size(), 7u);  // Uniform enough to reach every filled slot.
}

TEST(ReplayBufferTest, OverwritesTheOldestWhenFull) {
  ReplayBuffer buffer(5, 1, 1);
  for (int i = 0; i < 12; ++i) {
    const double a = 0;
    ASSERT_TRUE(buffer.Add({1.0 * i}, &a, 0, {0.0}, false).ok());
  }
  EXPECT_EQ(buffer.size(), 5);
  EXPECT_EQ(buffer.total_added(), 12);
  Rng rng(2);
  TransitionBatch batch;
  buffer.Sample(200, &rng, &batch);
  for (float v : batch.obs) {
    EXPECT_GE(v, 7.0f);  // Only the last five remain.
    EXPECT_LE(v, 11.0f);
  }
}

TEST(ReplayBufferTest, RejectsBadTransitions) {
  ReplayBuffer buffer(5, 2, 1);
  const double a = 0.1, nan = std::nan("");
  EXPECT_FALSE(buffer.Add({1.0}, &a, 0, {1.0, 2.0}, false).ok());
  EXPECT_FALSE(buffer.Add({1.0, nan}, &a, 0, {1.0, 2.0}, false).ok());
  EXPECT_FALSE(buffer.Add({1.0, 2.0}, &nan, 0, {1.0, 2.0}, false).ok());
  EXPECT_FALSE(buffer.Add({1.0, 2.0}, &a, nan, {1.0, 2.0}, false).ok());
  EXPECT_EQ(buffer.size(), 0);
}

}  // namespace
}  // namespace driftlab

namespace driftlab {
namespace {

TEST(ReplayBufferTest, SnapshotRoundTripBeforeAndAfterWrapping) {
  for (int n : {7, 23}) {  // Not full, and wrapped around a capacity of 10.
    ReplayBuffer a(10, 2, 1);
    for (int i = 0; i < n; ++i) {
      const double act = 0.5 * i;
      ASSERT_TRUE(a.Add({1.0 * i, 2.0 * i}, &act, -i, {i + 0.5, 0.0}, i % 3 == 0).ok());
    }
    const std::string path = ::testing::TempDir() + "/replay.bin";
    ASSERT_TRUE(a.Save(path).ok());
    ReplayBuffer b(10, 2, 1);
    ASSERT_TRUE(b.Load(path).ok());
    EXPECT_EQ(b.size(), a.size());
    EXPECT_EQ(b.total_added(), n);
    Rng ra(4), rb(4);
    TransitionBatch x, y;
    a.Sample(50, &ra, &x);
    b.Sample(50, &rb, &y);
    EXPECT_EQ(x.obs, y.obs);
    EXPECT_EQ(x.reward, y.reward);
    EXPECT_EQ(x.terminated, y.terminated);
    // The ring position travels too: the next Add overwrites the same slot in both.
    const double act = 9;
    ASSERT_TRUE(a.Add({99, 99}, &act, 0, {0, 0}, false).ok());
    ASSERT_TRUE(b.Add({99, 99}, &act, 0, {0, 0}, false).ok());
    a.Sample(50, &ra, &x);
    b.Sample(50, &rb, &y);
    EXPECT_EQ(x.obs, y.obs);
    ReplayBuffer wrong(11, 2, 1);
    EXPECT_FALSE(wrong.Load(path).ok());
  }
}

}  // namespace
}  // namespace driftlab

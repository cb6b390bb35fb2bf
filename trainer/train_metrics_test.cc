#include "trainer/train_metrics.h"

#include <gtest/gtest.h>

#include <map>
#include <string>
#include <vector>

namespace driftlab {
namespace {

// The metric names are part of the API (docs/server.md): the server's train jobs and
// driftlabd train both report through TrainMetrics.
TEST(TrainMetricsTest, StableNamesPerCallback) {
  std::map<std::string, std::vector<std::string>> keys;
  TrainMetrics m(
      [&](const char* kind, std::vector<MetricPoint> pts) {
        for (const MetricPoint& p : pts) keys[kind].push_back(p.key);
      },
      [] { return 1.5; });
  EpisodeMetrics e;
  e.episode = 7;
  e.end_reason = "goal";
  e.lap_time_s = 33.0;
  m.OnEpisode(e);
  m.OnUpdate(UpdateMetrics{});
  m.OnStageChange(100, 2);
  EXPECT_EQ(keys["episode"],
            (std::vector<std::string>{"episode_return", "episode_length", "progress_m", "stage",
                                      "env_steps", "lap_time_s"}));
  EXPECT_EQ(keys["update"],
            (std::vector<std::string>{"critic_loss", "actor_loss", "alpha", "entropy", "q_mean"}));
  EXPECT_EQ(keys["stage"], (std::vector<std::string>{"stage_change"}));
}

TEST(TrainMetricsTest, FirstLapIsReportedOnceAndTheBestIsKept) {
  std::vector<MetricPoint> all;
  TrainMetrics m(
      [&](const char*, std::vector<MetricPoint> pts) {
        all.insert(all.end(), pts.begin(), pts.end());
      },
      [] { return 0.0; });
  EvaluationMetrics crash;
  crash.episode = 10;
  crash.end_reason = "collision";
  m.OnEvaluation(crash);
  EXPECT_FALSE(m.has_first_lap());
  EvaluationMetrics lap = crash;
  lap.episode = 20;
  lap.end_reason = "goal";
  lap.lap_time_s = 36.0;
  lap.wall_time_s = 120.0;
  m.OnEvaluation(lap);
  lap.episode = 30;
  lap.lap_time_s = 34.0;
  m.OnEvaluation(lap);
  ASSERT_TRUE(m.has_first_lap());
  EXPECT_EQ(m.first_lap().episode, 20);
  EXPECT_DOUBLE_EQ(m.best_eval_lap_time_s(), 34.0);
  int first = 0;
  for (const MetricPoint& p : all) {
    if (p.key == "first_lap_time_s") {
      ++first;
      EXPECT_EQ(p.step, 20);
      EXPECT_DOUBLE_EQ(p.value, 36.0);
    }
    if (p.key == "first_lap_wall_time_s") {
      EXPECT_DOUBLE_EQ(p.value, 120.0);
    }
  }
  EXPECT_EQ(first, 1);
}

}  // namespace
}  // namespace driftlab

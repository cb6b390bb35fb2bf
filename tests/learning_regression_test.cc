// A learning regression test (issue 26): the tuned preset learns a small task to the goal within
// a fixed budget and seed. The sequential trainer is bit-identical for a seed, so on one machine
// (one BLAS kernel set) this run is one run: it passes or fails the same way every time. What it
// guards is the whole chain that makes a policy lap: the env's observation, the feed-forward, the
// rewards, the SAC update, the evaluation and the best checkpoint. Breaking one known-good
// setting fails it (checked by hand, docs/trainer.md "The learning regression test").
//
// DRIFTLAB_LEARNING_SETTINGS="name=value,..." adds settings on top (the hand check);
// DRIFTLAB_LEARNING_STEPS overrides the budget.
#include <gtest/gtest.h>

#include <cstdlib>
#include <memory>
#include <string>

#include "server/workflows.h"
#include "sim/builtin_tracks.h"
#include "trainer/trainer.h"

namespace driftlab {
namespace {

struct EvaluationLog : MetricsSink {
  std::vector<EvaluationMetrics> evaluations;
  void OnEpisode(const EpisodeMetrics&) override {}
  void OnUpdate(const UpdateMetrics&) override {}
  void OnStageChange(int, int) override {}
  void OnEvaluation(const EvaluationMetrics& m) override { evaluations.push_back(m); }
};

TEST(LearningRegressionTest, TheTunedPresetLearnsAHairpinOnGravelWithinItsBudget) {
  const Surface gravel = SurfaceByName("gravel").value();
  auto track = std::make_shared<Track>(LoadBuiltinTrack("hairpin-1").value());
  StatusOr<TrainingTask> task = MakeTask(track, /*use_plan=*/true, gravel, nullptr);
  ASSERT_TRUE(task.ok()) << task.status().ToString();
  Curriculum curriculum;
  curriculum.circuit = *task;

  TrainerConfig base;
  base.seed = 3;
  base.sac.seed = 3;
  // Small networks, so that the budget fits a CI minute on two cores.
  base.sac.hidden_units = 64;
  base.sac.update_threads = 1;
  base.stage2_episode = 0;  // The hairpin only: no straight, no graded hairpins.
  base.stage3_episode = 0;
  base.warmup_steps = 1000;
  base.eval_every = 10;
  base.episodes = kMaxTrainingEpisodes;
  base.max_env_steps = 50000;
  if (const char* steps = std::getenv("DRIFTLAB_LEARNING_STEPS")) {
    base.max_env_steps = std::atoll(steps);
  }
  if (const char* extra = std::getenv("DRIFTLAB_LEARNING_SETTINGS")) {
    StatusOr<std::vector<TrainingSetting>> s = ParseTrainingSettings(extra);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    base.settings = *s;
  }
  TrainerConfig config = TrainerConfig::ForPreset(TrainingPreset::kMltTgrlTuned, base);
  config.env.plant.vehicle.surface = gravel;
  EvaluationLog log;
  auto trainer = Trainer::Create(curriculum, config, &log);
  ASSERT_TRUE(trainer.ok()) << trainer.status().ToString();
  ASSERT_TRUE((*trainer)->Run().ok());
  const EvaluationMetrics& best = (*trainer)->best_evaluation();
  for (const EvaluationMetrics& m : log.evaluations) {
    std::printf("after %d episodes, %lld env steps: %d of %d laps, mean %.2f s, %.0f m%s\n",
                m.episode, static_cast<long long>(m.env_steps), m.completed, m.laps,
                m.lap_time_mean_s, m.progress_mean_m, m.best ? " (best)" : "");
  }
  const double plan_s = task->reference->total_time_s();
  // The goal: every evaluation lap of the best evaluation (5, on a +-10 % plant) completes,
  // within 1.25 x the plan.
  EXPECT_EQ(best.completed, best.laps) << "best evaluation after " << best.episode << " episodes";
  EXPECT_GT(best.lap_time_mean_s, plan_s * 0.9);
  EXPECT_LT(best.lap_time_mean_s, plan_s * 1.25) << "plan " << plan_s << " s";
}

}  // namespace
}  // namespace driftlab

#include "trainer/trainer.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <filesystem>
#include <memory>

#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

TrainingTask Task(const std::string& name) {
  auto track = std::make_shared<Track>(LoadBuiltinTrack(name).value());
  auto ref = std::make_shared<Reference>(Reference::Centreline(*track, {}).value());
  return {track, ref};
}

Curriculum SmallCurriculum() {
  Curriculum c;
  c.straight = {Task("straight")};
  c.hairpins = {Task("hairpin-1"), Task("hairpin-3")};
  c.circuit = Task("senato");
  return c;
}

struct RecordingSink : MetricsSink {
  std::vector<EpisodeMetrics> episodes;
  std::vector<UpdateMetrics> updates;
  std::vector<std::pair<int, int>> stages;
  std::vector<EvaluationMetrics> evaluations;
  void OnEpisode(const EpisodeMetrics& m) override { episodes.push_back(m); }
  void OnUpdate(const UpdateMetrics& m) override { updates.push_back(m); }
  void OnStageChange(int episode, int stage) override { stages.push_back({episode, stage}); }
  void OnEvaluation(const EvaluationMetrics& m) override { evaluations.push_back(m); }
};

TrainerConfig Tiny(TrainingPreset preset) {
  TrainerConfig c;
  c.sac.hidden_units = 16;
  c.sac.batch_size = 16;
  c.sac.buffer_capacity = 5000;
  c.env.max_steps = 40;
  c.episodes = 6;
  c.stage2_episode = 2;
  c.stage3_episode = 4;
  c.warmup_steps = 30;
  return TrainerConfig::ForPreset(preset, c);
}

TEST(TrainerTest, CurriculumStagesTracksAndMetrics) {
  RecordingSink sink;
  auto trainer = Trainer::Create(SmallCurriculum(), Tiny(TrainingPreset::kMltTgrl), &sink).value();
  trainer->update_metrics_every = 10;
  ASSERT_TRUE(trainer->Run().ok());
  ASSERT_EQ(sink.episodes.size(), 6u);
  const int expected_stage[6] = {1, 1, 2, 2, 3, 3};
  const char* expected_track[6] = {"straight",  "straight", "hairpin-1",
                                   "hairpin-3", "senato",   "senato"};
  int64_t last_steps = 0;
  for (int i = 0; i < 6; ++i) {
    EXPECT_EQ(sink.episodes[i].stage, expected_stage[i]) << i;
    EXPECT_EQ(sink.episodes[i].track, expected_track[i]) << i;
    EXPECT_GT(sink.episodes[i].env_steps, last_steps);
    last_steps = sink.episodes[i].env_steps;
    EXPECT_LE(sink.episodes[i].length, 40);
  }
  // Stage changes are recorded where they happen.
  ASSERT_EQ(sink.stages.size(), 3u);
  EXPECT_EQ(sink.stages[0], std::make_pair(0, 1));
  EXPECT_EQ(sink.stages[1], std::make_pair(2, 2));
  EXPECT_EQ(sink.stages[2], std::make_pair(4, 3));
  // Updates start after the warm-up, one per env step.
  EXPECT_EQ(trainer->agent().critic_updates(), trainer->env_steps() - 30 + 1);
  EXPECT_FALSE(sink.updates.empty());
  EXPECT_EQ(sink.updates.front().update % 10, 0);
}

TEST(TrainerTest, PresetsWithoutCurriculumTrainOnTheCircuitOnly) {
  RecordingSink sink;
  Curriculum only_circuit;
  only_circuit.circuit = Task("senato");
  auto trainer = Trainer::Create(only_circuit, Tiny(TrainingPreset::kClRl), &sink).value();
  ASSERT_TRUE(trainer->Run().ok());
  for (const EpisodeMetrics& m : sink.episodes) {
    EXPECT_EQ(m.stage, 3);
    EXPECT_EQ(m.track, "senato");
  }
  // The curriculum presets refuse a curriculum without its stages.
  EXPECT_FALSE(Trainer::Create(only_circuit, Tiny(TrainingPreset::kMltTgrl), &sink).ok());
  // cai2020 switches the reward preset.
  EXPECT_EQ(Tiny(TrainingPreset::kCai2020).env.reward.preset, RewardConfig::Preset::kCai2020);
  EXPECT_EQ(ParseTrainingPreset("cl-tgrl").value(), TrainingPreset::kClTgrl);
  EXPECT_FALSE(ParseTrainingPreset("ppo").ok());
}

TEST(TrainerTest, ResumedTrainingIsIdenticalToUninterrupted) {
  TrainerConfig c = Tiny(TrainingPreset::kMltTgrl);
  RecordingSink whole;
  auto a = Trainer::Create(SmallCurriculum(), c, &whole).value();
  ASSERT_TRUE(a->Run().ok());
  // The same run in two halves, through a checkpoint, in a new trainer.
  TrainerConfig half = c;
  half.episodes = 3;
  RecordingSink first, second;
  auto b = Trainer::Create(SmallCurriculum(), half, &first).value();
  ASSERT_TRUE(b->Run().ok());
  const std::string dir = ::testing::TempDir();
  ASSERT_TRUE(b->SaveCheckpoint(dir).ok());
  auto resumed = Trainer::Create(SmallCurriculum(), c, &second).value();
  ASSERT_TRUE(resumed->LoadCheckpoint(dir).ok());
  ASSERT_TRUE(resumed->Run().ok());
  ASSERT_EQ(second.episodes.size(), 3u);
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(second.episodes[i].episode, 3 + i);
    EXPECT_EQ(second.episodes[i].episode_return, whole.episodes[3 + i].episode_return) << i;
    EXPECT_EQ(second.episodes[i].env_steps, whole.episodes[3 + i].env_steps);
  }
  EXPECT_EQ(resumed->agent().critic_updates(), a->agent().critic_updates());
  EXPECT_FALSE(resumed->LoadCheckpoint("/nonexistent").ok());
  // A checkpoint of another run (another seed) is refused, naming both.
  TrainerConfig other = c;
  other.seed = 77;
  auto foreign = Trainer::Create(SmallCurriculum(), other, nullptr).value();
  const Status st = foreign->LoadCheckpoint(dir);
  EXPECT_EQ(st.code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(st.message().find("seed=1"), std::string::npos) << st.message();
}

// The overlapped mode (an actor and a learner thread) does the sequential loop's updates: after
// every episode exactly updates_per_step per step past warm-up, and it checkpoints, resumes and
// cancels at episode boundaries like the sequential loop.
TEST(TrainerTest, OverlappedRunKeepsTheUpdateRatioAndResumes) {
  TrainerConfig c = Tiny(TrainingPreset::kMltTgrl);
  c.overlap = true;
  c.updates_per_step = 2;
  c.eval_every = 1;
  RecordingSink sink;
  auto a = Trainer::Create(SmallCurriculum(), c, &sink).value();
  a->update_metrics_every = 7;
  ASSERT_TRUE(a->Run().ok());
  ASSERT_EQ(sink.episodes.size(), 6u);
  for (const EpisodeMetrics& m : sink.episodes) {
    const int64_t owed = std::max<int64_t>(0, m.env_steps - c.warmup_steps + 1) * 2;
    EXPECT_EQ(m.updates, owed) << "episode " << m.episode;
  }
  EXPECT_EQ(sink.evaluations.size(), 2u);  // Circuit episodes 4 and 5.
  ASSERT_FALSE(sink.updates.empty());
  for (size_t i = 0; i < sink.updates.size(); ++i) {
    EXPECT_EQ(sink.updates[i].update, 7 * static_cast<int64_t>(i + 1));  // In order, none lost.
  }
  // Through a checkpoint: the resumed run goes on from the saved counts.
  TrainerConfig half = c;
  half.episodes = 3;
  RecordingSink first, second;
  auto b = Trainer::Create(SmallCurriculum(), half, &first).value();
  ASSERT_TRUE(b->Run().ok());
  const std::string dir = ::testing::TempDir() + "/overlapped";
  std::filesystem::create_directories(dir);
  ASSERT_TRUE(b->SaveCheckpoint(dir).ok());
  auto resumed = Trainer::Create(SmallCurriculum(), c, &second).value();
  ASSERT_TRUE(resumed->LoadCheckpoint(dir).ok());
  ASSERT_TRUE(resumed->Run().ok());
  ASSERT_EQ(second.episodes.size(), 3u);
  EXPECT_EQ(second.episodes[0].episode, 3);
  const EpisodeMetrics& last = second.episodes.back();
  EXPECT_EQ(last.updates, std::max<int64_t>(0, last.env_steps - c.warmup_steps + 1) * 2);
  // More updates per step than the lag allows: the lag grows to one step's updates (a lag of 2
  // with 3 updates a step would wait for an update whose data is not collected).
  TrainerConfig many = c;
  many.episodes = 2;
  many.updates_per_step = 3;
  RecordingSink three;
  auto e = Trainer::Create(SmallCurriculum(), many, &three).value();
  ASSERT_TRUE(e->Run().ok());
  EXPECT_EQ(three.episodes.back().updates,
            std::max<int64_t>(0, three.episodes.back().env_steps - c.warmup_steps + 1) * 3);
  // Cancelled from the sink: stops at the next episode boundary, learner joined.
  std::atomic<bool> cancel{false};
  struct CancelAfterTwo : RecordingSink {
    std::atomic<bool>* cancel = nullptr;
    void OnEpisode(const EpisodeMetrics& m) override {
      RecordingSink::OnEpisode(m);
      if (episodes.size() == 2) cancel->store(true);
    }
  } cancelling;
  cancelling.cancel = &cancel;
  auto d = Trainer::Create(SmallCurriculum(), c, &cancelling).value();
  EXPECT_EQ(d->Run(&cancel).code(), StatusCode::kCancelled);
  EXPECT_EQ(d->episodes_done(), 2);
}

// Cancels after a given number of episodes, from the sink (as a signal handler would).
struct CancellingSink : RecordingSink {
  std::atomic<bool>* cancel;
  size_t after;
  void OnEpisode(const EpisodeMetrics& m) override {
    RecordingSink::OnEpisode(m);
    if (episodes.size() == after) cancel->store(true);
  }
};

TEST(TrainerTest, CancellationStopsAtAnEpisodeBoundary) {
  std::atomic<bool> cancel{false};
  CancellingSink sink;
  sink.cancel = &cancel;
  sink.after = 2;
  auto trainer = Trainer::Create(SmallCurriculum(), Tiny(TrainingPreset::kMltTgrl), &sink).value();
  const Status s = trainer->Run(&cancel);
  EXPECT_EQ(s.code(), StatusCode::kCancelled);
  EXPECT_EQ(trainer->episodes_done(), 2);
  EXPECT_EQ(trainer->env_steps(), sink.episodes.back().env_steps);  // No partial episode.
}

// Training's env departs from the paper's action range and start (docs/paper-notes.md): throttle
// in [0.3, 1] and random starts on the circuit; evaluation laps start at s = 0.
TEST(TrainerTest, TrainingEnvThrottleRangeAndRandomStart) {
  const TrainerConfig c = TrainerConfig::ForPreset(TrainingPreset::kMltTgrl);
  EXPECT_EQ(c.env.throttle_min, 0.3);
  EXPECT_EQ(c.env.throttle_max, 1.0);
  EXPECT_EQ(c.env.steer_action_limit, 0.8);
  EXPECT_TRUE(c.env.random_start);
  EXPECT_TRUE(c.normalise_observations);
  // The bare env keeps the paper's bounds.
  EXPECT_EQ(EnvConfig().throttle_min, 0.6);
  EXPECT_FALSE(EnvConfig().random_start);
}

// Every eval_every circuit episodes one deterministic lap from the start is reported; it touches
// neither the buffer nor the generators, so training is the same with and without it.
TEST(TrainerTest, EvaluationLapsAreReportedAndLeaveTrainingUnchanged) {
  TrainerConfig c = Tiny(TrainingPreset::kMltTgrl);
  c.episodes = 8;  // Circuit episodes 4..7.
  c.eval_every = 2;
  RecordingSink with, without;
  auto a = Trainer::Create(SmallCurriculum(), c, &with).value();
  ASSERT_TRUE(a->Run().ok());
  ASSERT_EQ(with.evaluations.size(), 2u);
  EXPECT_EQ(with.evaluations[0].episode, 6);  // After circuit episodes 4 and 5.
  EXPECT_EQ(with.evaluations[1].episode, 8);
  for (const EvaluationMetrics& m : with.evaluations) {
    EXPECT_GT(m.length, 0);
    EXPECT_FALSE(m.end_reason.empty());
  }
  // Evaluation laps add no training steps.
  EXPECT_EQ(with.evaluations[0].env_steps, with.episodes[5].env_steps);
  EXPECT_EQ(with.evaluations[1].env_steps, with.episodes[7].env_steps);
  EXPECT_LT(a->first_lap().episode, 0);  // No lap in 40 steps.
  c.eval_every = 0;
  auto b = Trainer::Create(SmallCurriculum(), c, &without).value();
  ASSERT_TRUE(b->Run().ok());
  EXPECT_TRUE(without.evaluations.empty());
  ASSERT_EQ(without.episodes.size(), with.episodes.size());
  for (size_t i = 0; i < with.episodes.size(); ++i) {
    EXPECT_EQ(without.episodes[i].episode_return, with.episodes[i].episode_return) << i;
  }
  c.eval_every = -1;
  EXPECT_FALSE(c.IsValid().ok());
}

}  // namespace
}  // namespace driftlab

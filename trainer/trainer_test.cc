#include "trainer/trainer.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

#include "sim/builtin_tracks.h"
#include "trainer/checkpoint.h"
#include "trainer/evaluation.h"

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

// Every setting of the env but the reward's end_reward and the smoothing's enabled, as text.
std::string EnvSettings(const EnvConfig& e) {
  const RewardConfig& r = e.reward;
  const ActionSmoothingConfig& a = e.smoothing;
  std::ostringstream os;
  os.precision(17);
  os << static_cast<int>(r.preset) << " " << r.k1_m2 << " " << r.k2_deg2 << " " << r.k3_m2ps2 << " "
     << r.weight_lateral << " " << r.weight_heading << " " << r.weight_sideslip << " "
     << r.weight_speed << " " << r.speed_discount << " " << r.speed_threshold_mps << " " << r.k4
     << " " << r.k5_per_s << " " << r.k6 << " " << r.k7_per_s << " " << r.penalise_u_turn << " "
     << r.cai_half_speed_mps << " | " << a.steer_lambda_min << " " << a.steer_lambda_max << " "
     << a.v_min_mps << " " << a.v_max_mps << " " << a.throttle_lambda << " | " << e.control_dt_s
     << " " << e.lookahead_points << " " << e.lookahead_spacing_m << " " << e.steer_action_limit
     << " " << e.throttle_min << " " << e.throttle_max << " " << e.max_steps << " "
     << e.u_turn_heading_error_rad << " " << e.random_start << " " << e.max_start_speed_mps << " "
     << e.goal_laps << " " << e.allow_surface_mismatch << " " << e.plant.vehicle.surface.name;
  return os.str();
}

// The paper's ablations: mlt-tgrl with the end reward off, or with AAS off (L = 0), and nothing
// else changed.
TEST(TrainerTest, AblationPresetsTurnOffOnePartOfMltTgrl) {
  for (TrainingPreset p : {TrainingPreset::kMltTgrl, TrainingPreset::kMltRl,
                           TrainingPreset::kClTgrl, TrainingPreset::kClRl, TrainingPreset::kCai2020,
                           TrainingPreset::kMltTgrlNoEndReward, TrainingPreset::kMltTgrlNoAas}) {
    EXPECT_EQ(ParseTrainingPreset(TrainingPresetName(p)).value(), p) << TrainingPresetName(p);
  }
  EXPECT_STREQ(TrainingPresetName(TrainingPreset::kMltTgrlNoEndReward), "mlt-tgrl-no-end-reward");
  EXPECT_STREQ(TrainingPresetName(TrainingPreset::kMltTgrlNoAas), "mlt-tgrl-no-aas");
  const Status unknown = ParseTrainingPreset("mlt-tgrl-no-end").status();
  EXPECT_NE(unknown.message().find("mlt-tgrl-no-aas"), std::string::npos) << unknown.message();

  const TrainerConfig base = TrainerConfig::ForPreset(TrainingPreset::kMltTgrl);
  const TrainerConfig no_end = TrainerConfig::ForPreset(TrainingPreset::kMltTgrlNoEndReward);
  const TrainerConfig no_aas = TrainerConfig::ForPreset(TrainingPreset::kMltTgrlNoAas);
  EXPECT_TRUE(base.env.reward.end_reward);
  EXPECT_TRUE(base.env.smoothing.enabled);
  EXPECT_FALSE(no_end.env.reward.end_reward);
  EXPECT_TRUE(no_end.env.smoothing.enabled);
  EXPECT_TRUE(no_aas.env.reward.end_reward);
  EXPECT_FALSE(no_aas.env.smoothing.enabled);
  for (const TrainerConfig* c : {&no_end, &no_aas}) {
    EXPECT_EQ(EnvSettings(c->env), EnvSettings(base.env));
    EXPECT_EQ(c->episodes, base.episodes);
    EXPECT_EQ(c->stage2_episode, base.stage2_episode);
    EXPECT_EQ(c->stage3_episode, base.stage3_episode);
    EXPECT_EQ(c->reward_scale, base.reward_scale);
    EXPECT_EQ(c->warmup_steps, base.warmup_steps);
    EXPECT_TRUE(PresetUsesPlans(c->preset));
    EXPECT_TRUE(PresetUsesCurriculum(c->preset));
  }
  // Both train through the curriculum like mlt-tgrl.
  RecordingSink sink;
  TrainerConfig tiny = Tiny(TrainingPreset::kMltTgrlNoAas);
  tiny.episodes = 3;
  auto trainer = Trainer::Create(SmallCurriculum(), tiny, &sink).value();
  ASSERT_TRUE(trainer->Run().ok());
  ASSERT_EQ(sink.episodes.size(), 3u);
  EXPECT_EQ(sink.episodes[2].track, "hairpin-1");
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

// A config with a budget of env steps and no episode limit.
TrainerConfig Budgeted(int64_t steps, bool overlap) {
  TrainerConfig c = Tiny(TrainingPreset::kMltTgrl);
  c.episodes = kMaxTrainingEpisodes;
  c.max_env_steps = steps;
  c.overlap = overlap;
  return c;
}

// The budget stops at exactly N env steps, mid-episode: that episode is abandoned (no metrics,
// not counted), and everything before it is the unbudgeted run's.
TEST(TrainerTest, EnvStepBudgetStopsAtExactlyThatManyStepsAndAbandonsTheEpisode) {
  RecordingSink whole;
  auto a = Trainer::Create(SmallCurriculum(), Tiny(TrainingPreset::kMltTgrl), &whole).value();
  ASSERT_TRUE(a->Run().ok());
  ASSERT_EQ(whole.episodes.size(), 6u);
  ASSERT_GT(whole.episodes[3].length, 5);
  const int64_t n = whole.episodes[2].env_steps + 5;  // 5 steps into episode 3.
  RecordingSink sink;
  auto b = Trainer::Create(SmallCurriculum(), Budgeted(n, false), &sink).value();
  ASSERT_TRUE(b->Run().ok());
  EXPECT_TRUE(b->budget_spent());
  EXPECT_EQ(b->env_steps(), n);
  EXPECT_EQ(b->episodes_done(), 3);
  ASSERT_EQ(sink.episodes.size(), 3u);
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(sink.episodes[i].episode_return, whole.episodes[i].episode_return) << i;
  }
  EXPECT_EQ(b->agent().critic_updates(), n - 30 + 1);  // One per step past the warm-up.
  EXPECT_GT(b->train_time_s(), 0.0);
  // A budget that ends with an episode: that episode counts, and no other starts.
  RecordingSink at_end;
  auto c = Trainer::Create(SmallCurriculum(), Budgeted(whole.episodes[1].env_steps, false), &at_end)
               .value();
  ASSERT_TRUE(c->Run().ok());
  EXPECT_EQ(c->episodes_done(), 2);
  EXPECT_EQ(at_end.stages.size(), 1u);  // Stage 2 (episode 2) never began.
  // Out of range.
  TrainerConfig bad = Budgeted(0, false);
  EXPECT_EQ(bad.IsValid().field(), "max_env_steps");
  bad.max_env_steps = 10000000001;
  EXPECT_EQ(bad.IsValid().field(), "max_env_steps");
  bad.max_env_steps = 10000000000;
  EXPECT_TRUE(bad.IsValid().ok());
  for (double t : {0.0, -1.0, 31536001.0, std::nan("")}) {
    bad.max_train_time_s = t;
    EXPECT_EQ(bad.IsValid().field(), "max_train_time_s") << t;
  }
  bad.max_train_time_s = 31536000;
  EXPECT_TRUE(bad.IsValid().ok());
}

// A run cancelled, checkpointed and resumed under the same budget stops at the same total, in
// both loops; the sequential one is the uninterrupted budgeted run's, bit for bit.
TEST(TrainerTest, AResumedRunStopsAtTheSameTotalEnvSteps) {
  for (bool overlap : {false, true}) {
    SCOPED_TRACE(overlap ? "overlapped" : "sequential");
    const int64_t n = 150;  // Episodes are at most 40 steps: past the cancelled 2nd episode.
    RecordingSink whole;
    auto a = Trainer::Create(SmallCurriculum(), Budgeted(n, overlap), &whole).value();
    ASSERT_TRUE(a->Run().ok());
    EXPECT_EQ(a->env_steps(), n);
    EXPECT_EQ(a->episodes_done(), static_cast<int>(whole.episodes.size()));
    ASSERT_FALSE(whole.episodes.empty());
    EXPECT_LE(whole.episodes.back().env_steps, n);
    // Every update owed for the steps taken was done (the overlapped loop drains its learner).
    EXPECT_EQ(a->agent().critic_updates(), n - 30 + 1);

    std::atomic<bool> cancel{false};
    CancellingSink first;
    first.cancel = &cancel;
    first.after = 2;
    auto b = Trainer::Create(SmallCurriculum(), Budgeted(n, overlap), &first).value();
    ASSERT_EQ(b->Run(&cancel).code(), StatusCode::kCancelled);
    ASSERT_LT(b->env_steps(), n);
    const std::string dir = ::testing::TempDir() + (overlap ? "/budget-o" : "/budget-s");
    std::filesystem::create_directories(dir);
    ASSERT_TRUE(b->SaveCheckpoint(dir).ok());
    RecordingSink second;
    auto resumed = Trainer::Create(SmallCurriculum(), Budgeted(n, overlap), &second).value();
    ASSERT_TRUE(resumed->LoadCheckpoint(dir).ok());
    EXPECT_NEAR(resumed->train_time_s(), b->train_time_s(), 1e-9 * b->train_time_s());
    ASSERT_TRUE(resumed->Run().ok());
    EXPECT_TRUE(resumed->budget_spent());
    EXPECT_EQ(resumed->env_steps(), n);
    EXPECT_EQ(resumed->agent().critic_updates(), n - 30 + 1);
    EXPECT_EQ(resumed->episodes_done(), 2 + static_cast<int>(second.episodes.size()));
    if (!overlap) {
      EXPECT_EQ(resumed->episodes_done(), a->episodes_done());
      ASSERT_EQ(first.episodes.size() + second.episodes.size(), whole.episodes.size());
      for (size_t i = 0; i < second.episodes.size(); ++i) {
        EXPECT_EQ(second.episodes[i].episode_return, whole.episodes[2 + i].episode_return) << i;
      }
    }
    // The budget-ended checkpoint resumed under the same budget trains nothing more.
    ASSERT_TRUE(resumed->SaveCheckpoint(dir).ok());
    RecordingSink third;
    auto again = Trainer::Create(SmallCurriculum(), Budgeted(n, overlap), &third).value();
    ASSERT_TRUE(again->LoadCheckpoint(dir).ok());
    ASSERT_TRUE(again->Run().ok());
    EXPECT_TRUE(again->budget_spent());
    EXPECT_EQ(again->env_steps(), n);
    EXPECT_TRUE(third.episodes.empty());
    EXPECT_TRUE(third.stages.empty());
  }
}

// The wall-time budget counts the time of the run's earlier jobs from the checkpoint; a
// checkpoint written before the field existed counts as no time.
TEST(TrainerTest, TimeBudgetCountsTheCheckpointsTrainingTime) {
  TrainerConfig c = Tiny(TrainingPreset::kMltTgrl);
  c.episodes = kMaxTrainingEpisodes;
  c.max_train_time_s = 0.3;
  RecordingSink sink;
  auto a = Trainer::Create(SmallCurriculum(), c, &sink).value();
  ASSERT_TRUE(a->Run().ok());
  EXPECT_TRUE(a->budget_spent());
  EXPECT_GE(a->train_time_s(), 0.3);
  EXPECT_GT(a->env_steps(), 0);
  const double spent = a->train_time_s();
  EXPECT_DOUBLE_EQ(a->train_time_s(), spent);  // Not running: the clock stands still.
  const std::string dir = ::testing::TempDir() + "/time-budget";
  std::filesystem::create_directories(dir);
  ASSERT_TRUE(a->SaveCheckpoint(dir).ok());
  // Resumed under the same total: nothing to do.
  auto b = Trainer::Create(SmallCurriculum(), c, nullptr).value();
  ASSERT_TRUE(b->LoadCheckpoint(dir).ok());
  EXPECT_NEAR(b->train_time_s(), spent, 1e-9 * spent);
  ASSERT_TRUE(b->Run().ok());
  EXPECT_TRUE(b->budget_spent());
  EXPECT_EQ(b->env_steps(), a->env_steps());
  // Under a larger total it trains about the difference.
  TrainerConfig more = c;
  more.max_train_time_s = spent + 0.2;
  auto d = Trainer::Create(SmallCurriculum(), more, nullptr).value();
  ASSERT_TRUE(d->LoadCheckpoint(dir).ok());
  ASSERT_TRUE(d->Run().ok());
  EXPECT_TRUE(d->budget_spent());
  EXPECT_GT(d->env_steps(), a->env_steps());
  EXPECT_GE(d->train_time_s(), spent + 0.2);
  // An older checkpoint (no train_time_s line) loads with no earlier time.
  {
    std::ifstream in(dir + "/trainer.txt");
    std::stringstream kept;
    std::string line;
    while (std::getline(in, line)) {
      if (line.rfind("train_time_s", 0) != 0) kept << line << "\n";
    }
    in.close();
    std::ofstream(dir + "/trainer.txt") << kept.str();
  }
  auto old = Trainer::Create(SmallCurriculum(), c, nullptr).value();
  ASSERT_TRUE(old->LoadCheckpoint(dir).ok());
  EXPECT_EQ(old->train_time_s(), 0.0);
  EXPECT_EQ(old->env_steps(), a->env_steps());
}

// Each evaluation drives eval_laps laps on a plant randomised per lap; the best one so far is
// flagged by the rule (most laps, then the fastest mean lap, then the longest mean progress), and
// its policy is what a run directory names.
TEST(TrainerTest, TheBestEvaluationIsKeptAndARunDirectoryNamesItsPolicy) {
  TrainerConfig c = Tiny(TrainingPreset::kMltTgrl);
  c.episodes = 10;
  c.eval_every = 1;
  c.eval_laps = 3;
  c.eval_randomisation = 0.3;
  RecordingSink sink;
  auto trainer = Trainer::Create(SmallCurriculum(), c, &sink).value();
  ASSERT_TRUE(trainer->Run().ok());
  ASSERT_EQ(sink.evaluations.size(), 6u);
  EvaluationMetrics best;
  best.episode = -1;
  int flagged = 0;
  bool laps_differ = false;
  for (const EvaluationMetrics& m : sink.evaluations) {
    EXPECT_EQ(m.laps, 3);
    EXPECT_GE(m.completed, 0);
    EXPECT_LE(m.completed, 3);
    laps_differ = laps_differ || std::abs(m.progress_mean_m - m.progress_m) > 1e-9;
    const bool better = best.episode < 0 || m.completed > best.completed ||
                        (m.completed == best.completed &&
                         (m.completed > 0 ? m.lap_time_mean_s < best.lap_time_mean_s
                                          : m.progress_mean_m > best.progress_mean_m));
    EXPECT_EQ(m.best, better) << m.episode;
    if (better) {
      best = m;
      ++flagged;
    }
  }
  EXPECT_GE(flagged, 1);
  // The episode's report comes after its evaluation: a checkpoint written there holds it.
  struct BestAtEpisodeEnd : RecordingSink {
    const Trainer* trainer = nullptr;
    std::vector<int> best_episode;
    void OnEpisode(const EpisodeMetrics& m) override {
      RecordingSink::OnEpisode(m);
      best_episode.push_back(trainer->best_evaluation().episode);
    }
  } at_end;
  auto again = Trainer::Create(SmallCurriculum(), c, &at_end).value();
  at_end.trainer = again.get();
  ASSERT_TRUE(again->Run().ok());
  ASSERT_EQ(at_end.best_episode.size(), 10u);
  EXPECT_EQ(at_end.best_episode[3], -1);  // Episodes 0-3: no circuit, no evaluation yet.
  EXPECT_EQ(at_end.best_episode[4], 5);   // Episode 4's evaluation (after 5 episodes) is in.
  // The randomised plant makes a deterministic policy's laps differ (on the nominal one they
  // are one lap three times: below).
  EXPECT_TRUE(laps_differ);
  EXPECT_EQ(trainer->best_evaluation().episode, best.episode);
  EXPECT_EQ(trainer->best_evaluation().progress_mean_m, best.progress_mean_m);

  // The best policy beside the checkpoint: a run directory names it, kFinal the latest.
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / "driftlab_best_policy_test";
  fs::remove_all(dir);
  fs::create_directories(dir);
  ASSERT_TRUE(SaveCheckpointAtomically(*trainer, dir.string()).ok());
  EXPECT_EQ(LocatePolicy(dir.string()).checkpoint, "final");  // No best yet.
  ASSERT_TRUE(SaveBestPolicyAtomically(*trainer, dir.string()).ok());
  const PolicyLocation loc = LocatePolicy(dir.string());
  EXPECT_EQ(loc.checkpoint, "best");
  EXPECT_EQ(loc.checkpoint_pt, (dir / "best" / "checkpoint.pt").string());
  EXPECT_EQ(loc.preset, "mlt-tgrl");
  EXPECT_FALSE(fs::exists(dir / "best" / "replay.bin"));  // The policy alone.
  EXPECT_EQ(LocatePolicy(dir.string(), PolicyChoice::kFinal).checkpoint_pt,
            (dir / "checkpoint" / "checkpoint.pt").string());
  // A resumed run keeps its best evaluation; the policy alone is not a run to resume.
  auto resumed = Trainer::Create(SmallCurriculum(), c, nullptr).value();
  ASSERT_TRUE(resumed->LoadCheckpoint((dir / "checkpoint").string()).ok());
  EXPECT_EQ(resumed->best_evaluation().episode, best.episode);
  EXPECT_EQ(resumed->best_evaluation().completed, best.completed);
  EXPECT_NEAR(resumed->best_evaluation().progress_mean_m, best.progress_mean_m, 1e-6);
  auto other = Trainer::Create(SmallCurriculum(), c, nullptr).value();
  const Status s = other->LoadCheckpoint((dir / "best").string());
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("a policy alone"), std::string::npos) << s.message();
  fs::remove_all(dir);

  // On the nominal plant the three laps are one.
  c.eval_randomisation = 0.0;
  RecordingSink nominal;
  auto n = Trainer::Create(SmallCurriculum(), c, &nominal).value();
  ASSERT_TRUE(n->Run().ok());
  for (const EvaluationMetrics& m : nominal.evaluations) {
    EXPECT_NEAR(m.progress_mean_m, m.progress_m, 1e-9);
  }
  c.eval_laps = 0;
  EXPECT_NE(c.IsValid().message().find("eval_laps"), std::string::npos);
  c.eval_laps = 1;
  c.eval_randomisation = 0.6;
  EXPECT_NE(c.IsValid().message().find("eval_randomisation"), std::string::npos);
}

TEST(TrainingSettingsTest, SettingsParseApplyAndRefuseByName) {
  StatusOr<std::vector<TrainingSetting>> ok =
      ParseTrainingSettings("throttle_min=0.1,observe_vehicle_state=1,spin_heading_error_deg=90");
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  ASSERT_EQ(ok->size(), 3u);
  EXPECT_EQ(FormatTrainingSettings(*ok),
            "throttle_min=0.1,observe_vehicle_state=1,spin_heading_error_deg=90");
  TrainerConfig c;
  ASSERT_TRUE(ApplyTrainingSettings(*ok, &c).ok());
  EXPECT_EQ(c.env.throttle_min, 0.1);
  EXPECT_TRUE(c.env.observe_vehicle_state);
  EXPECT_NEAR(c.env.u_turn_heading_error_rad, M_PI / 2, 1e-12);
  auto refused = [](const std::string& text) {
    StatusOr<std::vector<TrainingSetting>> r = ParseTrainingSettings(text);
    EXPECT_FALSE(r.ok()) << text;
    return r.ok() ? std::string() : r.status().message();
  };
  EXPECT_NE(refused("nonsense=1").find("unknown training setting 'nonsense'"), std::string::npos);
  EXPECT_NE(refused("throttle_min").find("'throttle_min' is not name=value"), std::string::npos);
  EXPECT_NE(refused("throttle_min=2").find("throttle_min = '2' is outside [0, 0.9]"),
            std::string::npos);
  EXPECT_NE(refused("steer_feedforward=0.5").find("0 or 1"), std::string::npos);
  EXPECT_NE(refused("eval_laps=nan").find("eval_laps = 'nan'"), std::string::npos);
  EXPECT_NE(refused("eval_laps= 2").find("has a space"), std::string::npos);
  TrainerConfig bad;
  bad.settings = {{"lookahead_points", "0"}};
  EXPECT_NE(bad.IsValid().message().find("lookahead_points"), std::string::npos);
}

// The tuned preset is mlt-tgrl with TunedSettings on top; a run's own settings come last and
// travel in its checkpoint, so that its evaluation env gives the observation it trained on.
TEST(TrainingSettingsTest, TheTunedPresetAndARunsSettingsReachTheEvaluationEnv) {
  const TrainerConfig tuned = TrainerConfig::ForPreset(TrainingPreset::kMltTgrlTuned);
  EXPECT_TRUE(tuned.IsValid().ok());
  EXPECT_EQ(tuned.env.throttle_min, 0.0);
  EXPECT_TRUE(tuned.env.observe_vehicle_state);
  EXPECT_TRUE(tuned.env.observe_reference_ahead);
  EXPECT_TRUE(tuned.env.start_in_reference_state);
  EXPECT_TRUE(tuned.env.steer_feedforward);
  EXPECT_EQ(tuned.env.lookahead_spacing_m, 5.0);
  EXPECT_EQ(tuned.env.plant.friction_randomisation, 0.1);
  EXPECT_EQ(tuned.env.reward.k5_per_s, 0.0);
  EXPECT_TRUE(PresetUsesPlans(TrainingPreset::kMltTgrlTuned));
  EXPECT_TRUE(PresetUsesCurriculum(TrainingPreset::kMltTgrlTuned));
  EXPECT_EQ(ParseTrainingPreset("mlt-tgrl-tuned").value(), TrainingPreset::kMltTgrlTuned);
  // The paper's preset is untouched by it.
  const TrainerConfig paper = TrainerConfig::ForPreset(TrainingPreset::kMltTgrl);
  EXPECT_EQ(paper.env.throttle_min, 0.3);
  EXPECT_FALSE(paper.env.observe_vehicle_state || paper.env.steer_feedforward);

  TrainerConfig base = Tiny(TrainingPreset::kMltTgrlTuned);
  base.settings = {{"observe_reference_ahead", "0"}};
  const TrainerConfig c = TrainerConfig::ForPreset(TrainingPreset::kMltTgrlTuned, base);
  EXPECT_FALSE(c.env.observe_reference_ahead);
  EXPECT_TRUE(c.env.observe_vehicle_state);
  auto trainer = Trainer::Create(SmallCurriculum(), c, nullptr).value();
  const int trained_obs = trainer->agent().obs_dim();
  EXPECT_EQ(trained_obs, 8 + 30 + 6);
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / "driftlab_settings_test";
  fs::remove_all(dir);
  fs::create_directories(dir);
  ASSERT_TRUE(SaveCheckpointAtomically(*trainer, dir.string()).ok());
  const PolicyLocation loc = LocatePolicy(dir.string());
  EXPECT_EQ(loc.preset, "mlt-tgrl-tuned");
  EXPECT_EQ(loc.settings, "observe_reference_ahead=0");
  StatusOr<EnvConfig> eval = EvaluationEnvConfig(loc.preset, false, loc.settings);
  ASSERT_TRUE(eval.ok());
  EXPECT_FALSE(eval->observe_reference_ahead);
  EXPECT_EQ(eval->plant.friction_randomisation, 0.0);  // The caller randomises.
  EXPECT_FALSE(eval->random_start);
  // The preset's own env has the other observation size: without the settings it would not fit.
  StatusOr<EnvConfig> plain = EvaluationEnvConfig(loc.preset, false);
  EXPECT_TRUE(plain->observe_reference_ahead);
  // A run of other settings does not resume this checkpoint.
  auto other =
      Trainer::Create(SmallCurriculum(), Tiny(TrainingPreset::kMltTgrlTuned), nullptr).value();
  const Status s = other->LoadCheckpoint((dir / "checkpoint").string());
  EXPECT_EQ(s.code(), StatusCode::kFailedPrecondition) << s.ToString();
  fs::remove_all(dir);
}

}  // namespace
}  // namespace driftlab

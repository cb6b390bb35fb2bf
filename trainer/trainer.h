// Trainer: SAC on the drift environment with the paper's track-guided curriculum (Sec. 4.6):
// stage 1 the straight (episodes [0, M)), stage 2 hairpins of graded difficulty ([M, P)), stage 3
// the race circuit (from P). Weights and the replay buffer carry across stages. The references
// (plans or centrelines) come in as data: the trainer never links the planner.
#ifndef DRIFTLAB_TRAINER_TRAINER_H_
#define DRIFTLAB_TRAINER_TRAINER_H_

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "base/status.h"
#include "sim/env.h"
#include "trainer/sac.h"

namespace driftlab {

// The paper's ablation configurations.
enum class TrainingPreset {
  kMltTgrl,  // MLT plan references, curriculum (the paper's method).
  kMltRl,    // MLT plan references, circuit only.
  kClTgrl,   // Centreline references with a speed profile, curriculum.
  kClRl,     // Centreline references, circuit only.
  kCai2020,  // Centreline, Cai et al.'s reward and a fixed action filter, circuit only.
  // The paper's two ablations of its method (its ablation table): mlt-tgrl with one part off.
  kMltTgrlNoEndReward,  // No end reward (RewardConfig.end_reward = false, R_end = 0).
  kMltTgrlNoAas,        // No Adaptive Action Smoothing (L = 0: the net's action is applied).
};
// "mlt-tgrl", "mlt-rl", "cl-tgrl", "cl-rl", "cai2020", "mlt-tgrl-no-end-reward",
// "mlt-tgrl-no-aas"; INVALID_ARGUMENT listing them for another name.
StatusOr<TrainingPreset> ParseTrainingPreset(const std::string& name);
const char* TrainingPresetName(TrainingPreset preset);
bool PresetUsesPlans(TrainingPreset preset);
bool PresetUsesCurriculum(TrainingPreset preset);

// One track with its reference.
struct TrainingTask {
  std::shared_ptr<const Track> track;
  std::shared_ptr<const Reference> reference;
};

// The tracks of each stage; without the curriculum only `circuit` is used.
struct Curriculum {
  std::vector<TrainingTask> straight;
  std::vector<TrainingTask>
      hairpins;  // In order, easy to hard, each for an equal share of stage 2.
  TrainingTask circuit;
};

// The env settings training uses where they differ from EnvConfig's (the paper's) defaults
// (docs/trainer.md, docs/paper-notes.md):
// - throttle in [0.3, 1], not [0.6, 1]: on this plant throttle 0.6 holds 19 m/s on a straight,
//   above the senato plan's top speed (17.3 m/s), and the car cannot slow for the first corner;
//   0.3 holds ~5 m/s, below the slowest plan speed (6 m/s);
// - random starts on a closed track, so that every corner is met from the first circuit episode
//   (evaluation laps start at s = 0).
EnvConfig TrainingEnvConfig();

// The largest TrainerConfig.episodes, and the default episodes under a budget (no limit).
constexpr int kMaxTrainingEpisodes = 10000000;

struct TrainerConfig {
  TrainingPreset preset = TrainingPreset::kMltTgrl;
  SacConfig sac;
  EnvConfig env = TrainingEnvConfig();  // The preset adjusts reward and smoothing (ForPreset).
  int episodes = 300;                   // Total episodes.
  int stage2_episode = 100;             // M: first episode of the hairpin stage (paper: 100).
  int stage3_episode = 200;             // P: first episode of the circuit stage (paper: 200).
  int warmup_steps = 2000;              // Uniform random actions before the policy acts.
  int updates_per_step = 1;             // Critic updates per env step once warm.
  // Rewards are multiplied by this before they reach the critics (metrics report the unscaled
  // return). The paper's end rewards are ~1e5 against ~1e2 per step; unscaled, Q values reach
  // -7e4 and the entropy temperature (alpha ~0.2) is irrelevant to the policy's objective.
  double reward_scale = 1e-3;
  // Divide observations by the env's typical magnitudes (BoxSpec::scale) before the networks
  // (SacConfig.observation_scale; not in the paper, docs/trainer.md).
  bool normalise_observations = true;
  uint64_t seed = 1;  // Env seeds and batch sampling; sac.seed for the networks.
  // Every this many circuit episodes (stage 3), one deterministic evaluation lap on the circuit
  // from its start (s = 0, no random start), not stored in the buffer; 0 = never.
  int eval_every = 10;
  bool stop_at_first_lap = false;  // End Run after the first evaluation lap without collision.
  // Collection and updates on two threads (docs/trainer.md, "Overlapped training"): an actor
  // thread steps the env with the latest published weights while a learner thread updates,
  // held to updates_per_step by a RateLimiter that lets the learner trail by at most
  // overlap_max_lag updates. The same updates at the same points of collection within that lag,
  // but not bit-reproducible (thread timing decides which weights act). false: the sequential
  // loop, bit-identical for a seed.
  bool overlap = false;
  int overlap_max_lag = 2;  // At least updates_per_step is used.
  // A training budget (docs/trainer.md, "Budgets"); unset: none. Run stops once env_steps()
  // reaches max_env_steps (collection steps; evaluation laps take none), abandoning the episode
  // in progress (not counted in episodes_done(), no metrics for it), or once train_time_s()
  // reaches max_train_time_s (checked between steps; evaluation laps count). Both are totals
  // of the run: a resumed run stops at the same env steps, and its time counts the time its
  // checkpoint holds. With a budget, `episodes` is usually kMaxTrainingEpisodes.
  std::optional<int64_t> max_env_steps;    // [1, 10000000000].
  std::optional<double> max_train_time_s;  // (0, 31536000] s (a year).

  // The config a preset implies on top of `base` (reward preset, end reward, action filter).
  static TrainerConfig ForPreset(TrainingPreset preset, const TrainerConfig& base);
  static TrainerConfig ForPreset(TrainingPreset preset) {
    return ForPreset(preset, TrainerConfig());
  }
  Status IsValid() const;
};

struct EpisodeMetrics {
  int episode = 0;
  int stage = 1;  // 1 straight, 2 hairpins, 3 circuit.
  std::string track;
  double episode_return = 0.0;
  int length = 0;  // Steps.
  std::string end_reason;
  double lap_time_s = 0.0;  // When end_reason is "goal"; else 0.
  double progress_m = 0.0;
  int64_t env_steps = 0;     // Total so far.
  int64_t updates = 0;       // Critic updates so far.
  double wall_time_s = 0.0;  // Since Run started.
};

// One deterministic evaluation lap (TrainerConfig.eval_every).
struct EvaluationMetrics {
  int episode = 0;  // Training episodes done before it.
  std::string end_reason;
  double lap_time_s = 0.0;  // When end_reason is "goal"; else 0.
  double progress_m = 0.0;
  int length = 0;
  double episode_return = 0.0;
  int64_t env_steps = 0;     // Training env steps so far.
  double wall_time_s = 0.0;  // Since Run started (including evaluations).
};

struct UpdateMetrics {
  int64_t update = 0;
  SacUpdateInfo info;
};

// Where metrics go (the server streams and stores them; the CLI writes JSON lines). The trainer
// itself prints nothing.
class MetricsSink {
 public:
  virtual ~MetricsSink() = default;
  virtual void OnEpisode(const EpisodeMetrics& m) = 0;
  // Called every `update_metrics_every` critic updates.
  virtual void OnUpdate(const UpdateMetrics& m) = 0;
  virtual void OnStageChange(int episode, int stage) = 0;
  virtual void OnEvaluation(const EvaluationMetrics& m) {}
};

class Trainer {
 public:
  // Fails when a stage the preset needs has no task, or an env cannot be built on a task.
  static StatusOr<std::unique_ptr<Trainer>> Create(const Curriculum& curriculum,
                                                   const TrainerConfig& config, MetricsSink* sink);
  ~Trainer();

  // Trains until `config.episodes` episodes are done, the budget is spent (OK, with
  // budget_spent() true) or `cancel` is set (then returns CANCELLED at the next episode
  // boundary). Resumable: episodes already done (from a checkpoint) are not repeated.
  Status Run(const std::atomic<bool>* cancel = nullptr);

  // Writes everything a run needs to continue exactly into `dir` (which must exist): the agent
  // (checkpoint.pt), the replay buffer (replay.bin) and the counters, generators and training
  // time (trainer.txt). A checkpoint written after a budget stop holds the abandoned episode's
  // steps (in env_steps and the buffer): a run continued from it under a larger budget starts
  // that episode again, and is not bit-identical to one run under the larger budget.
  Status SaveCheckpoint(const std::string& dir) const;
  // Restores a checkpoint written by SaveCheckpoint; Run then continues with the next episode.
  Status LoadCheckpoint(const std::string& dir);

  // The stage of an episode index under this config.
  int StageOf(int episode) const;
  SacAgent& agent() { return *agent_; }
  int episodes_done() const { return episodes_done_; }
  // The first evaluation lap that reached the goal (episode < 0: none yet).
  const EvaluationMetrics& first_lap() const { return first_lap_; }
  int64_t env_steps() const { return env_steps_; }
  // Training wall time of the run, s: the time spent in Run (this call, while it runs, and the
  // earlier ones) plus what a loaded checkpoint held (0 for a checkpoint written before the
  // field existed).
  double train_time_s() const;
  // Whether the last Run ended on max_env_steps or max_train_time_s.
  bool budget_spent() const { return budget_spent_; }

  int update_metrics_every = 100;

 private:
  Trainer() = default;
  DriftEnv& EnvFor(int episode);
  // The settings a checkpoint must match to be resumed by this trainer.
  std::string ConfigKey() const;

  TrainerConfig config_;
  MetricsSink* sink_ = nullptr;
  std::vector<std::unique_ptr<DriftEnv>> straight_, hairpins_;
  std::unique_ptr<DriftEnv> circuit_, eval_env_;
  EvaluationMetrics first_lap_ = NoLap();
  static EvaluationMetrics NoLap() {
    EvaluationMetrics m;
    m.episode = -1;
    return m;
  }
  // Runs one evaluation lap with the agent's deterministic actions (the overlapped mode calls it
  // with the learner drained), reports it and records the first lap.
  void Evaluate(double wall_time_s);
  // Starts episode `episode`: reports a stage change, resets its env into `obs`, fills the
  // metrics' episode, stage and track.
  DriftEnv& BeginEpisode(int episode, int* last_stage, std::vector<double>* obs,
                         EpisodeMetrics* em);
  // Uniform random during warm-up, then sampled from the agent (or `policy`, when not null).
  void ExplorationAction(const DriftEnv& env, const std::vector<double>& obs, SacPolicy* policy,
                         double* action);
  Status RunSequential(const std::atomic<bool>* cancel);
  Status RunOverlapped(const std::atomic<bool>* cancel);
  // Reports an episode's end and evaluates when due; true when Run should stop (first lap).
  bool EndEpisode(int episode, int stage, EpisodeMetrics* em, const StepResult& r,
                  std::chrono::steady_clock::time_point start);
  // Whether the budget is spent (and then sets budget_spent_): checked before every step.
  bool BudgetSpent();
  std::unique_ptr<SacAgent> agent_;
  std::unique_ptr<ReplayBuffer> buffer_;
  Rng rng_{1};
  Rng learner_rng_{2};  // Batch sampling in the overlapped mode (rng_ does it sequentially).
  int episodes_done_ = 0;
  int64_t env_steps_ = 0;
  double earlier_train_time_s_ = 0.0;  // Ended Run calls and the loaded checkpoint's.
  std::optional<std::chrono::steady_clock::time_point> run_start_;  // While Run runs.
  bool budget_spent_ = false;
};

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_TRAINER_H_

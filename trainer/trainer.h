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
  // Tuned beside the paper (docs/trainer.md, "Tuned presets"): mlt-tgrl with the settings of
  // TunedSettings() (the action space reaches the plan, a Markov observation, plan-state starts,
  // spins end, a constant failure penalty, a randomised plant).
  kMltTgrlTuned,  // "mlt-tgrl-tuned".
};
// "mlt-tgrl", "mlt-rl", "cl-tgrl", "cl-rl", "cai2020", "mlt-tgrl-no-end-reward",
// "mlt-tgrl-no-aas", "mlt-tgrl-tuned"; INVALID_ARGUMENT listing them for another name.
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

struct TrainerConfig;

// A named setting of a training run, applied on top of its preset ("name=value"; the names and
// ranges of TrainingSettingNames()): the knobs of the convergence study (docs/trainer.md), each
// one thing, so that an ablation turns exactly one off. A run's settings travel in its checkpoint
// (Trainer's key) and the evaluation env repeats the env's.
struct TrainingSetting {
  std::string name, value;
};
// Parses "name=value[,name=value...]"; INVALID_ARGUMENT naming the setting for an unknown name,
// a malformed pair or a value out of its range (checked by ApplyTrainingSettings).
StatusOr<std::vector<TrainingSetting>> ParseTrainingSettings(const std::string& text);
// "name=value,..." in the order given (empty for none).
std::string FormatTrainingSettings(const std::vector<TrainingSetting>& settings);
// Applies the settings to `config` in order; INVALID_ARGUMENT naming the setting and its range.
Status ApplyTrainingSettings(const std::vector<TrainingSetting>& settings, TrainerConfig* config);
// The known names with their ranges, one per line (for --help and errors).
std::string TrainingSettingNames();
// The settings mlt-tgrl-tuned adds to mlt-tgrl (docs/trainer.md, "Tuned presets").
std::vector<TrainingSetting> TunedSettings();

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
  // Each evaluation drives eval_laps laps (seeds fixed for the run) on a plant whose friction and
  // mass are drawn per lap from U[1 - f, 1 + f] x nominal, f = eval_randomisation (as the evaluate
  // job's randomisation); the best evaluation so far (most laps completed, then the fastest mean
  // lap, then the longest mean progress) is reported with EvaluationMetrics::best, and its
  // policy is what evaluations use by default (docs/trainer.md, "The best checkpoint").
  int eval_laps = 5;                // [1, 100].
  double eval_randomisation = 0.1;  // [0, 0.5].
  bool stop_at_first_lap = false;   // End Run after the first evaluation lap without collision.
  // Named settings applied on top of the preset (ApplyTrainingSettings has applied them to this
  // config already; kept to name the run in its checkpoint and to rebuild its evaluation env).
  std::vector<TrainingSetting> settings;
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

// One evaluation (TrainerConfig.eval_every): eval_laps deterministic laps. end_reason,
// lap_time_s, progress_m, length and episode_return are of its first lap.
struct EvaluationMetrics {
  int episode = 0;  // Training episodes done before it.
  std::string end_reason;
  double lap_time_s = 0.0;  // When end_reason is "goal"; else 0.
  double progress_m = 0.0;
  int length = 0;
  double episode_return = 0.0;
  int laps = 0, completed = 0;   // Over all its laps.
  double lap_time_mean_s = 0.0;  // Mean over the completed laps; 0 when none.
  double lap_time_min_s = 0.0;   // Fastest completed lap; 0 when none.
  double progress_mean_m = 0.0;  // Mean distance driven per lap.
  bool best = false;             // The best evaluation of the run so far.
  int64_t env_steps = 0;         // Training env steps so far.
  double wall_time_s = 0.0;      // Since Run started (including evaluations).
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
  // The best evaluation so far (episode < 0: none yet).
  const EvaluationMetrics& best_evaluation() const { return best_eval_; }
  // Writes the agent alone (checkpoint.pt, no replay buffer) and the run's counters and key
  // (trainer.txt) into `dir`, which must exist: a policy that evaluations can load. The trainer's
  // callers write it on each best evaluation (SaveBestPolicyAtomically, trainer/checkpoint.h).
  Status SavePolicy(const std::string& dir) const;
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
  EvaluationMetrics best_eval_ = NoLap();
  // Whether `m` beats `best` (most completed, then fastest mean lap, then longest progress).
  static bool BetterEvaluation(const EvaluationMetrics& m, const EvaluationMetrics& best);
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

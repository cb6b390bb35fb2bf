#include "trainer/trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <mutex>
#include <sstream>

#include "trainer/overlapped_learner.h"

namespace driftlab {

StatusOr<TrainingPreset> ParseTrainingPreset(const std::string& name) {
  for (TrainingPreset p : {TrainingPreset::kMltTgrl, TrainingPreset::kMltRl,
                           TrainingPreset::kClTgrl, TrainingPreset::kClRl, TrainingPreset::kCai2020,
                           TrainingPreset::kMltTgrlNoEndReward, TrainingPreset::kMltTgrlNoAas}) {
    if (name == TrainingPresetName(p)) return p;
  }
  return Status::InvalidArgument("unknown training preset '" + name +
                                 "' (known: mlt-tgrl, mlt-rl, cl-tgrl, cl-rl, cai2020, "
                                 "mlt-tgrl-no-end-reward, mlt-tgrl-no-aas)");
}

const char* TrainingPresetName(TrainingPreset preset) {
  switch (preset) {
    case TrainingPreset::kMltTgrl:
      return "mlt-tgrl";
    case TrainingPreset::kMltRl:
      return "mlt-rl";
    case TrainingPreset::kClTgrl:
      return "cl-tgrl";
    case TrainingPreset::kClRl:
      return "cl-rl";
    case TrainingPreset::kCai2020:
      return "cai2020";
    case TrainingPreset::kMltTgrlNoEndReward:
      return "mlt-tgrl-no-end-reward";
    case TrainingPreset::kMltTgrlNoAas:
      return "mlt-tgrl-no-aas";
  }
  return "unknown";
}

bool PresetUsesPlans(TrainingPreset p) {
  return p == TrainingPreset::kMltTgrl || p == TrainingPreset::kMltRl ||
         p == TrainingPreset::kMltTgrlNoEndReward || p == TrainingPreset::kMltTgrlNoAas;
}

bool PresetUsesCurriculum(TrainingPreset p) {
  return p == TrainingPreset::kMltTgrl || p == TrainingPreset::kClTgrl ||
         p == TrainingPreset::kMltTgrlNoEndReward || p == TrainingPreset::kMltTgrlNoAas;
}

EnvConfig TrainingEnvConfig() {
  EnvConfig c;
  c.throttle_min = 0.3;
  c.random_start = true;
  return c;
}

TrainerConfig TrainerConfig::ForPreset(TrainingPreset preset, const TrainerConfig& base) {
  TrainerConfig c = base;
  c.preset = preset;
  if (preset == TrainingPreset::kCai2020) {
    c.env.reward = RewardConfig::ForPreset(RewardConfig::Preset::kCai2020);
    // Cai et al. filter the actions with a fixed first-order filter; ours: AAS with equal weights
    // at every speed (0.5 on the previous steer, 0.2 on the previous throttle).
    c.env.smoothing.steer_lambda_min = 0.5;
    c.env.smoothing.steer_lambda_max = 0.5;
  } else {
    c.env.reward = RewardConfig::ForPreset(RewardConfig::Preset::kPaper);
  }
  // The paper's ablations: mlt-tgrl without R_end (Eq. rend), or without AAS (Eq. action, L = 0).
  if (preset == TrainingPreset::kMltTgrlNoEndReward) c.env.reward.end_reward = false;
  if (preset == TrainingPreset::kMltTgrlNoAas) c.env.smoothing.enabled = false;
  return c;
}

Status TrainerConfig::IsValid() const {
  if (Status s = sac.IsValid(); !s.ok()) return s;
  if (Status s = env.IsValid(); !s.ok()) return s;
  constexpr int kMaxEpisodes = kMaxTrainingEpisodes;
  const std::string max = std::to_string(kMaxEpisodes);
  if (episodes < 0 || episodes > kMaxEpisodes) {
    return OutOfRange("TrainerConfig", "episodes", episodes, "[0, " + max + "]");
  }
  if (stage2_episode < 0 || stage2_episode > kMaxEpisodes) {
    return OutOfRange("TrainerConfig", "stage2_episode", stage2_episode, "[0, " + max + "] (M)");
  }
  if (stage3_episode < stage2_episode || stage3_episode > kMaxEpisodes) {
    return OutOfRange("TrainerConfig", "stage3_episode", stage3_episode,
                      "[stage2_episode = " + std::to_string(stage2_episode) + ", " + max + "] (P)");
  }
  if (max_env_steps && (*max_env_steps < 1 || *max_env_steps > 10000000000)) {
    return OutOfRange("TrainerConfig", "max_env_steps", static_cast<double>(*max_env_steps),
                      "[1, 10000000000]");
  }
  if (max_train_time_s && !(*max_train_time_s > 0 && *max_train_time_s <= 31536000)) {
    return OutOfRange("TrainerConfig", "max_train_time_s", *max_train_time_s, "(0, 31536000] s");
  }
  if (warmup_steps < 0) return Status::InvalidArgument("TrainerConfig.warmup_steps must be >= 0");
  if (overlap_max_lag < 1 || overlap_max_lag > 1000) {
    return OutOfRange("TrainerConfig", "overlap_max_lag", overlap_max_lag, "[1, 1000]");
  }
  if (!(reward_scale > 0 && std::isfinite(reward_scale))) {
    return Status::InvalidArgument("TrainerConfig.reward_scale must be positive and finite");
  }
  if (eval_every < 0) return Status::InvalidArgument("TrainerConfig.eval_every must be >= 0");
  if (updates_per_step < 0 || updates_per_step > 100) {
    return Status::InvalidArgument("TrainerConfig.updates_per_step must be in [0, 100]");
  }
  if (sac.buffer_capacity < sac.batch_size) {
    return Status::InvalidArgument(
        "SacConfig.buffer_capacity (" + std::to_string(sac.buffer_capacity) +
        ") must hold at least one batch (batch_size " + std::to_string(sac.batch_size) + ")");
  }
  return Status::Ok();
}

Trainer::~Trainer() = default;

StatusOr<std::unique_ptr<Trainer>> Trainer::Create(const Curriculum& cur,
                                                   const TrainerConfig& config, MetricsSink* sink) {
  if (Status s = config.IsValid(); !s.ok()) return s;
  std::unique_ptr<Trainer> t(new Trainer());
  t->config_ = config;
  t->sink_ = sink;
  t->rng_ = Rng(config.seed);
  t->learner_rng_ = Rng(config.seed ^ 0x9e3779b97f4a7c15ULL);
  auto make = [&](const TrainingTask& task) -> StatusOr<std::unique_ptr<DriftEnv>> {
    if (!task.track || !task.reference) {
      return Status::InvalidArgument("a training task needs a track and a reference");
    }
    return DriftEnv::Create(task.track, task.reference, config.env);
  };
  StatusOr<std::unique_ptr<DriftEnv>> circuit = make(cur.circuit);
  if (!circuit.ok())
    return Status(circuit.status().code(), "circuit: " + circuit.status().message());
  t->circuit_ = std::move(circuit).value();
  EnvConfig eval_config = config.env;
  eval_config.random_start = false;
  StatusOr<std::unique_ptr<DriftEnv>> eval_env =
      DriftEnv::Create(cur.circuit.track, cur.circuit.reference, eval_config);
  if (!eval_env.ok()) return eval_env.status();
  t->eval_env_ = std::move(eval_env).value();
  if (PresetUsesCurriculum(config.preset)) {
    if (config.stage2_episode > 0 && cur.straight.empty()) {
      return Status::InvalidArgument("the curriculum's stage 1 needs a straight track");
    }
    if (config.stage3_episode > config.stage2_episode && cur.hairpins.empty()) {
      return Status::InvalidArgument("the curriculum's stage 2 needs at least one hairpin");
    }
    auto make_all = [&](const std::vector<TrainingTask>& tasks, const char* stage,
                        std::vector<std::unique_ptr<DriftEnv>>* envs) -> Status {
      for (const TrainingTask& task : tasks) {
        StatusOr<std::unique_ptr<DriftEnv>> env = make(task);
        if (!env.ok()) return Status(env.status().code(), stage + env.status().message());
        envs->push_back(std::move(env).value());
      }
      return Status::Ok();
    };
    if (Status s = make_all(cur.straight, "straight: ", &t->straight_); !s.ok()) return s;
    if (Status s = make_all(cur.hairpins, "hairpin: ", &t->hairpins_); !s.ok()) return s;
  }
  // Every env shares the observation layout (same config): one agent and one buffer for all.
  const BoxSpec& obs = t->circuit_->observation_spec();
  const BoxSpec& act = t->circuit_->action_spec();
  SacConfig sac = config.sac;
  if (config.normalise_observations) sac.observation_scale = obs.scale;
  StatusOr<std::unique_ptr<SacAgent>> agent = SacAgent::Create(obs.size(), act.low, act.high, sac);
  if (!agent.ok()) return agent.status();
  t->agent_ = std::move(agent).value();
  t->buffer_ = std::make_unique<ReplayBuffer>(config.sac.buffer_capacity, obs.size(), act.size());
  return t;
}

Status Trainer::SaveCheckpoint(const std::string& dir) const {
  if (Status s = agent_->Save(dir + "/checkpoint.pt"); !s.ok()) return s;
  if (Status s = buffer_->Save(dir + "/replay.bin"); !s.ok()) return s;
  std::ofstream out(dir + "/trainer.txt");
  out << "episodes_done " << episodes_done_ << "\nenv_steps " << env_steps_ << "\nrng "
      << rng_.state() << "\n"
      << ConfigKey() << "\n"
      << "first_lap " << first_lap_.episode << " " << first_lap_.env_steps << " "
      << first_lap_.lap_time_s << " " << first_lap_.wall_time_s << "\n"
      << "learner_rng " << learner_rng_.state() << "\n"
      << "train_time_s " << std::setprecision(17) << train_time_s() << "\n";
  if (!out) return Status::Internal(dir + "/trainer.txt: cannot write");
  return Status::Ok();
}

Status Trainer::LoadCheckpoint(const std::string& dir) {
  std::ifstream in(dir + "/trainer.txt");
  std::string k1, k2, k3;
  int episodes = 0;
  int64_t steps = 0;
  uint64_t rng_state = 0;
  if (!(in >> k1 >> episodes >> k2 >> steps >> k3 >> rng_state) || k1 != "episodes_done" ||
      k2 != "env_steps" || k3 != "rng") {
    return Status::InvalidArgument(dir + "/trainer.txt: missing or not a trainer checkpoint");
  }
  std::string key;
  std::getline(in >> std::ws, key);
  if (key != ConfigKey()) {
    return Status::FailedPrecondition(dir + ": the checkpoint is of another run (" + key +
                                      "); this one is " + ConfigKey());
  }
  std::string k4;
  EvaluationMetrics lap;
  lap.episode = -1;
  if (in >> k4 && k4 == "first_lap") {
    in >> lap.episode >> lap.env_steps >> lap.lap_time_s >> lap.wall_time_s;
    if (lap.episode >= 0) lap.end_reason = "goal";
  }
  // Checkpoints from before the overlapped mode have no learner generator: keep the seed's.
  std::string k5;
  uint64_t learner_state = 0;
  const bool has_learner_rng = in >> k5 >> learner_state && k5 == "learner_rng";
  // Checkpoints from before the budgets have no training time: their earlier time counts 0.
  std::string k6;
  double train_time = 0.0;
  if (!(in >> k6 >> train_time && k6 == "train_time_s" && train_time >= 0)) train_time = 0.0;
  if (Status s = agent_->Load(dir + "/checkpoint.pt"); !s.ok()) return s;
  if (Status s = buffer_->Load(dir + "/replay.bin"); !s.ok()) return s;
  first_lap_ = lap;
  if (has_learner_rng) learner_rng_ = Rng(learner_state);
  earlier_train_time_s_ = train_time;
  episodes_done_ = episodes;
  env_steps_ = steps;
  rng_ = Rng(rng_state);
  return Status::Ok();
}

std::string Trainer::ConfigKey() const {
  std::ostringstream os;
  os << "run preset=" << TrainingPresetName(config_.preset) << " seed=" << config_.seed
     << " sac_seed=" << config_.sac.seed << " stages=" << config_.stage2_episode << ","
     << config_.stage3_episode << " reward_scale=" << config_.reward_scale
     << " warmup=" << config_.warmup_steps << " hidden=" << config_.sac.hidden_layers << "x"
     << config_.sac.hidden_units << " obs_norm=" << (config_.normalise_observations ? 1 : 0)
     << " throttle_min=" << config_.env.throttle_min
     << " random_start=" << (config_.env.random_start ? 1 : 0);
  // Tarmac runs keep the key they had before surfaces existed, so that they still resume.
  const std::string& surface = config_.env.plant.vehicle.surface.name;
  if (surface != "tarmac") os << " surface=" << surface;
  return os.str();
}

int Trainer::StageOf(int episode) const {
  if (!PresetUsesCurriculum(config_.preset)) return 3;
  if (episode < config_.stage2_episode) return 1;
  if (episode < config_.stage3_episode) return 2;
  return 3;
}

DriftEnv& Trainer::EnvFor(int episode) {
  switch (StageOf(episode)) {
    case 1:
      return *straight_[static_cast<size_t>(episode) % straight_.size()];
    case 2: {
      // Graded hairpins in order, each for an equal share of the stage.
      const int into = episode - config_.stage2_episode;
      const int span = std::max(1, config_.stage3_episode - config_.stage2_episode);
      return *hairpins_[std::min(hairpins_.size() - 1,
                                 static_cast<size_t>(into) * hairpins_.size() / span)];
    }
    default:
      return *circuit_;
  }
}

void Trainer::Evaluate(double wall_time_s) {
  std::vector<double> obs;
  eval_env_->Reset(config_.seed * 1000003ULL + 999999937ULL, &obs);
  EvaluationMetrics m;
  m.episode = episodes_done_;
  StepResult r;
  while (!eval_env_->episode_done()) {
    double action[2];
    agent_->Act(obs, /*deterministic=*/true, action);
    if (!eval_env_->Step(action, 2, &r).ok()) break;  // Actions are inside the spec.
    obs = r.observation;
    m.episode_return += r.reward;
    ++m.length;
  }
  m.end_reason = EndReasonName(r.end_reason);
  m.lap_time_s = r.end_reason == EndReason::kGoal ? r.info.lap_time_s : 0.0;
  m.progress_m = r.info.progress_m;
  m.env_steps = env_steps_;
  m.wall_time_s = wall_time_s;
  if (r.end_reason == EndReason::kGoal && first_lap_.episode < 0) first_lap_ = m;
  if (sink_) sink_->OnEvaluation(m);
}

bool Trainer::EndEpisode(int episode, int stage, EpisodeMetrics* em, const StepResult& r,
                         std::chrono::steady_clock::time_point start) {
  auto elapsed = [&start] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  };
  em->end_reason = EndReasonName(r.end_reason);
  em->lap_time_s = r.end_reason == EndReason::kGoal ? r.info.lap_time_s : 0.0;
  em->progress_m = r.info.progress_m;
  em->env_steps = env_steps_;
  em->updates = agent_->critic_updates();
  em->wall_time_s = elapsed();
  episodes_done_ = episode + 1;
  if (sink_) sink_->OnEpisode(*em);
  const int first_circuit_episode =
      PresetUsesCurriculum(config_.preset) ? config_.stage3_episode : 0;
  if (stage == 3 && config_.eval_every > 0 &&
      (episode + 1 - first_circuit_episode) % config_.eval_every == 0) {
    Evaluate(elapsed());
    if (config_.stop_at_first_lap && first_lap_.episode >= 0) return true;
  }
  return false;
}

DriftEnv& Trainer::BeginEpisode(int episode, int* last_stage, std::vector<double>* obs,
                                EpisodeMetrics* em) {
  const int stage = StageOf(episode);
  if (stage != *last_stage) {
    if (sink_) sink_->OnStageChange(episode, stage);
    *last_stage = stage;
  }
  DriftEnv& env = EnvFor(episode);
  env.Reset(config_.seed * 1000003ULL + static_cast<uint64_t>(episode), obs);
  em->episode = episode;
  em->stage = stage;
  em->track = env.track().name();
  return env;
}

void Trainer::ExplorationAction(const DriftEnv& env, const std::vector<double>& obs,
                                SacPolicy* policy, double* action) {
  if (env_steps_ < config_.warmup_steps) {
    const BoxSpec& spec = env.action_spec();
    for (int i = 0; i < 2; ++i) action[i] = rng_.Uniform(spec.low[i], spec.high[i]);
  } else if (policy != nullptr) {
    policy->Act(obs, /*deterministic=*/false, action);
  } else {
    agent_->Act(obs, /*deterministic=*/false, action);
  }
}

double Trainer::train_time_s() const {
  if (!run_start_) return earlier_train_time_s_;
  return earlier_train_time_s_ +
         std::chrono::duration<double>(std::chrono::steady_clock::now() - *run_start_).count();
}

bool Trainer::BudgetSpent() {
  if ((config_.max_env_steps && env_steps_ >= *config_.max_env_steps) ||
      (config_.max_train_time_s && train_time_s() >= *config_.max_train_time_s)) {
    budget_spent_ = true;
  }
  return budget_spent_;
}

Status Trainer::Run(const std::atomic<bool>* cancel) {
  budget_spent_ = false;
  run_start_ = std::chrono::steady_clock::now();
  const Status s = config_.overlap ? RunOverlapped(cancel) : RunSequential(cancel);
  earlier_train_time_s_ = train_time_s();
  run_start_.reset();
  return s;
}

Status Trainer::RunSequential(const std::atomic<bool>* cancel) {
  const auto start = std::chrono::steady_clock::now();
  std::vector<double> obs;
  StepResult r;
  TransitionBatch batch;
  int last_stage = episodes_done_ > 0 ? StageOf(episodes_done_ - 1) : 0;
  for (int episode = episodes_done_; episode < config_.episodes; ++episode) {
    if (BudgetSpent()) break;
    EpisodeMetrics em;
    DriftEnv& env = BeginEpisode(episode, &last_stage, &obs, &em);
    const int stage = em.stage;
    // Cancellation takes effect between episodes, so that a checkpoint always lies on an episode
    // boundary and resuming reproduces the uninterrupted run.
    if (cancel && cancel->load()) return Status::Cancelled("training was cancelled");
    while (!env.episode_done()) {
      // The budget abandons the episode in progress: no metrics, not counted as done.
      if (BudgetSpent()) return Status::Ok();
      double action[2];
      ExplorationAction(env, obs, nullptr, action);
      if (Status s = env.Step(action, 2, &r); !s.ok()) return s;
      // Terminated stops bootstrapping; truncated (max steps) does not.
      if (Status s = buffer_->Add(obs, action, config_.reward_scale * r.reward, r.observation,
                                  r.terminated);
          !s.ok()) {
        return s;
      }
      obs = r.observation;
      em.episode_return += r.reward;
      ++em.length;
      ++env_steps_;
      if (env_steps_ >= config_.warmup_steps && buffer_->size() >= config_.sac.batch_size) {
        for (int u = 0; u < config_.updates_per_step; ++u) {
          buffer_->Sample(config_.sac.batch_size, &rng_, &batch);
          const SacUpdateInfo info = agent_->Update(batch);
          if (sink_ && update_metrics_every > 0 &&
              agent_->critic_updates() % update_metrics_every == 0) {
            sink_->OnUpdate({agent_->critic_updates(), info});
          }
        }
      }
    }
    if (EndEpisode(episode, stage, &em, r, start)) break;
  }
  return Status::Ok();
}

Status Trainer::RunOverlapped(const std::atomic<bool>* cancel) {
  const auto start = std::chrono::steady_clock::now();
  OverlapConfig oc;
  oc.batch_size = config_.sac.batch_size;
  oc.updates_per_step = config_.updates_per_step;
  // The sequential loop updates after step n once n >= warmup and the buffer holds a batch.
  oc.min_inserts = std::max<int64_t>({config_.warmup_steps, config_.sac.batch_size, int64_t{1}});
  oc.max_lag = config_.overlap_max_lag;
  oc.steps_done = env_steps_;
  oc.policy_seed = config_.sac.seed * 1000003ULL + static_cast<uint64_t>(env_steps_) + 1;
  // Update metrics wait for this thread, so that the sink is called from one thread only.
  std::mutex metrics_mu;
  std::vector<UpdateMetrics> pending;
  std::atomic<bool> has_pending{false};
  auto on_update = [&](int64_t updates, const SacUpdateInfo& info) {
    if (!sink_ || update_metrics_every <= 0 || updates % update_metrics_every != 0) return;
    std::lock_guard<std::mutex> lock(metrics_mu);
    pending.push_back({updates, info});
    has_pending.store(true, std::memory_order_release);
  };
  auto deliver = [&] {
    if (!has_pending.load(std::memory_order_acquire)) return;
    std::vector<UpdateMetrics> out;
    {
      std::lock_guard<std::mutex> lock(metrics_mu);
      out.swap(pending);
      has_pending.store(false, std::memory_order_relaxed);
    }
    for (const UpdateMetrics& m : out) sink_->OnUpdate(m);
  };
  auto learner = std::make_unique<OverlappedLearner>(agent_.get(), buffer_.get(), &learner_rng_, oc,
                                                     on_update);
  auto finish = [&](Status s) {
    learner.reset();  // Joins the learner thread.
    deliver();
    return s;
  };

  std::vector<double> obs;
  StepResult r;
  int last_stage = episodes_done_ > 0 ? StageOf(episodes_done_ - 1) : 0;
  for (int episode = episodes_done_; episode < config_.episodes; ++episode) {
    if (BudgetSpent()) break;
    EpisodeMetrics em;
    DriftEnv& env = BeginEpisode(episode, &last_stage, &obs, &em);
    const int stage = em.stage;
    if (cancel && cancel->load()) return finish(Status::Cancelled("training was cancelled"));
    while (!env.episode_done()) {
      // As the sequential loop, with the updates owed for the steps taken done first, so that
      // a checkpoint after the budget holds the same number of updates.
      if (BudgetSpent()) {
        learner->Drain();
        return finish(Status::Ok());
      }
      learner->AwaitInsert();
      double action[2];
      ExplorationAction(env, obs, &learner->policy(), action);
      if (Status s = env.Step(action, 2, &r); !s.ok()) return finish(s);
      if (Status s = learner->Add(obs, action, config_.reward_scale * r.reward, r.observation,
                                  r.terminated);
          !s.ok()) {
        return finish(s);
      }
      obs = r.observation;
      em.episode_return += r.reward;
      ++em.length;
      ++env_steps_;
      deliver();
    }
    // With the learner idle, the episode's metrics, checkpoints and evaluation see one state.
    learner->Drain();
    deliver();
    if (EndEpisode(episode, stage, &em, r, start)) break;
  }
  return finish(Status::Ok());
}

}  // namespace driftlab

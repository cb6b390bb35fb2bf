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
  for (TrainingPreset p :
       {TrainingPreset::kMltTgrl, TrainingPreset::kMltRl, TrainingPreset::kClTgrl,
        TrainingPreset::kClRl, TrainingPreset::kCai2020, TrainingPreset::kMltTgrlNoEndReward,
        TrainingPreset::kMltTgrlNoAas, TrainingPreset::kMltTgrlTuned}) {
    if (name == TrainingPresetName(p)) return p;
  }
  return Status::InvalidArgument("unknown training preset '" + name +
                                 "' (known: mlt-tgrl, mlt-rl, cl-tgrl, cl-rl, cai2020, "
                                 "mlt-tgrl-no-end-reward, mlt-tgrl-no-aas, mlt-tgrl-tuned)");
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
    case TrainingPreset::kMltTgrlTuned:
      return "mlt-tgrl-tuned";
  }
  return "unknown";
}

bool PresetUsesPlans(TrainingPreset p) {
  return p == TrainingPreset::kMltTgrl || p == TrainingPreset::kMltRl ||
         p == TrainingPreset::kMltTgrlNoEndReward || p == TrainingPreset::kMltTgrlNoAas ||
         p == TrainingPreset::kMltTgrlTuned;
}

bool PresetUsesCurriculum(TrainingPreset p) {
  return p == TrainingPreset::kMltTgrl || p == TrainingPreset::kClTgrl ||
         p == TrainingPreset::kMltTgrlNoEndReward || p == TrainingPreset::kMltTgrlNoAas ||
         p == TrainingPreset::kMltTgrlTuned;
}

namespace {

// One named setting: how it is applied, and its range for errors and --help.
struct SettingDef {
  const char* name;
  double lo, hi;
  bool integer;  // Whole numbers only (0/1 for switches).
  const char* range;
  void (*apply)(double v, TrainerConfig* c);
};

const SettingDef kSettings[] = {
    {"throttle_min", 0, 0.9, false, "[0, 0.9]",
     [](double v, TrainerConfig* c) { c->env.throttle_min = v; }},
    {"observe_vehicle_state", 0, 1, true, "0 or 1",
     [](double v, TrainerConfig* c) { c->env.observe_vehicle_state = v != 0; }},
    {"observe_reference_ahead", 0, 1, true, "0 or 1",
     [](double v, TrainerConfig* c) { c->env.observe_reference_ahead = v != 0; }},
    {"lookahead_points", 1, 100, true, "[1, 100]",
     [](double v, TrainerConfig* c) { c->env.lookahead_points = static_cast<int>(v); }},
    {"lookahead_spacing_m", 0.1, 100, false, "[0.1, 100] m",
     [](double v, TrainerConfig* c) { c->env.lookahead_spacing_m = v; }},
    {"start_in_reference_state", 0, 1, true, "0 or 1",
     [](double v, TrainerConfig* c) { c->env.start_in_reference_state = v != 0; }},
    {"steer_feedforward", 0, 1, true, "0 or 1",
     [](double v, TrainerConfig* c) { c->env.steer_feedforward = v != 0; }},
    {"steer_feedforward_s", 0, 2, false, "[0, 2] s",
     [](double v, TrainerConfig* c) { c->env.steer_feedforward_s = v; }},
    {"spin_heading_error_deg", 10, 360, false, "[10, 360] deg",
     [](double v, TrainerConfig* c) { c->env.u_turn_heading_error_rad = v * M_PI / 180.0; }},
    {"train_randomisation", 0, 0.5, false, "[0, 0.5]",
     [](double v, TrainerConfig* c) {
       c->env.plant.friction_randomisation = v;
       c->env.plant.mass_randomisation = v;
     }},
    {"failure_penalty", 0, 1e7, false, "[0, 1e7] (k4)",
     [](double v, TrainerConfig* c) { c->env.reward.k4 = v; }},
    {"failure_penalty_decay_per_s", -10, 10, false, "[-10, 10] 1/s (k5)",
     [](double v, TrainerConfig* c) { c->env.reward.k5_per_s = v; }},
    {"initial_alpha", 1e-6, 10, false, "[1e-6, 10]",
     [](double v, TrainerConfig* c) { c->sac.initial_alpha = v; }},
    {"alpha_lr", 1e-7, 1, false, "[1e-7, 1]",
     [](double v, TrainerConfig* c) { c->sac.alpha_lr = v; }},
    {"reward_scale", 1e-9, 1e3, false, "[1e-9, 1000]",
     [](double v, TrainerConfig* c) { c->reward_scale = v; }},
    {"eval_laps", 1, 100, true, "[1, 100]",
     [](double v, TrainerConfig* c) { c->eval_laps = static_cast<int>(v); }},
    {"eval_randomisation", 0, 0.5, false, "[0, 0.5]",
     [](double v, TrainerConfig* c) { c->eval_randomisation = v; }},
};

const SettingDef* FindSetting(const std::string& name) {
  for (const SettingDef& d : kSettings) {
    if (name == d.name) return &d;
  }
  return nullptr;
}

}  // namespace

std::string TrainingSettingNames() {
  std::string out;
  for (const SettingDef& d : kSettings) out += std::string("  ") + d.name + " " + d.range + "\n";
  return out;
}

StatusOr<std::vector<TrainingSetting>> ParseTrainingSettings(const std::string& text) {
  std::vector<TrainingSetting> out;
  std::stringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    if (item.empty()) continue;
    const auto eq = item.find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == item.size()) {
      return Status::InvalidArgument("setting '" + item + "' is not name=value")
          .WithField("settings");
    }
    if (item.find_first_of(" \t\r\n") != std::string::npos) {
      return Status::InvalidArgument("setting '" + item + "' has a space; give name=value")
          .WithField("settings");
    }
    out.push_back({item.substr(0, eq), item.substr(eq + 1)});
  }
  TrainerConfig probe;
  if (Status s = ApplyTrainingSettings(out, &probe); !s.ok()) return s;
  return out;
}

std::string FormatTrainingSettings(const std::vector<TrainingSetting>& settings) {
  std::string out;
  for (const TrainingSetting& t : settings)
    out += (out.empty() ? "" : ",") + t.name + "=" + t.value;
  return out;
}

Status ApplyTrainingSettings(const std::vector<TrainingSetting>& settings, TrainerConfig* config) {
  for (const TrainingSetting& t : settings) {
    const SettingDef* d = FindSetting(t.name);
    if (d == nullptr) {
      return Status::InvalidArgument("unknown training setting '" + t.name + "'; known:\n" +
                                     TrainingSettingNames())
          .WithField("settings");
    }
    char* end = nullptr;
    const double v = std::strtod(t.value.c_str(), &end);
    if (t.value.empty() || *end != '\0' || !std::isfinite(v) || v < d->lo || v > d->hi ||
        (d->integer && v != std::floor(v))) {
      return Status::InvalidArgument("training setting " + t.name + " = '" + t.value +
                                     "' is outside " + d->range)
          .WithField("settings");
    }
    d->apply(v, config);
  }
  return Status::Ok();
}

std::vector<TrainingSetting> TunedSettings() {
  return {{"throttle_min", "0"},
          {"observe_vehicle_state", "1"},
          {"observe_reference_ahead", "1"},
          {"lookahead_spacing_m", "5"},
          {"start_in_reference_state", "1"},
          {"steer_feedforward", "1"},
          {"spin_heading_error_deg", "90"},
          {"train_randomisation", "0.1"},
          {"failure_penalty", "20000"},
          {"failure_penalty_decay_per_s", "0"}};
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
  if (preset == TrainingPreset::kMltTgrlTuned) {
    // The tuned settings are valid by construction (TrainerTest checks them).
    (void)ApplyTrainingSettings(TunedSettings(), &c);
  }
  // The run's own settings last (IsValid reports a bad one: ApplyTrainingSettings stops there).
  (void)ApplyTrainingSettings(c.settings, &c);
  return c;
}

Status TrainerConfig::IsValid() const {
  {
    TrainerConfig probe;
    if (Status s = ApplyTrainingSettings(settings, &probe); !s.ok()) return s;
  }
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
  if (eval_laps < 1 || eval_laps > 100) {
    return OutOfRange("TrainerConfig", "eval_laps", eval_laps, "[1, 100]");
  }
  if (!(eval_randomisation >= 0 && eval_randomisation <= 0.5)) {
    return OutOfRange("TrainerConfig", "eval_randomisation", eval_randomisation, "[0, 0.5]");
  }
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
  eval_config.plant.friction_randomisation = config.eval_randomisation;
  eval_config.plant.mass_randomisation = config.eval_randomisation;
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
      << "train_time_s " << std::setprecision(17) << train_time_s() << "\n"
      << "best_eval " << best_eval_.episode << " " << best_eval_.env_steps << " " << best_eval_.laps
      << " " << best_eval_.completed << " " << best_eval_.lap_time_mean_s << " "
      << best_eval_.lap_time_min_s << " " << best_eval_.progress_mean_m << "\n";
  if (!out) return Status::Internal(dir + "/trainer.txt: cannot write");
  return Status::Ok();
}

Status Trainer::SavePolicy(const std::string& dir) const {
  if (Status s = agent_->Save(dir + "/checkpoint.pt"); !s.ok()) return s;
  std::ofstream out(dir + "/trainer.txt");
  out << "episodes_done " << episodes_done_ << "\nenv_steps " << env_steps_ << "\nrng "
      << rng_.state() << "\n"
      << ConfigKey() << "\n"
      << "policy_only 1\n";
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
  if (in >> k4 && k4 == "policy_only") {
    return Status::InvalidArgument(dir +
                                   ": a policy alone (a best checkpoint), not a run to resume");
  }
  if (k4 == "first_lap") {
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
  // Checkpoints from before the best checkpoint have no best evaluation: none yet.
  EvaluationMetrics best = NoLap();
  std::string k7;
  if (in >> k7 && k7 == "best_eval") {
    in >> best.episode >> best.env_steps >> best.laps >> best.completed >> best.lap_time_mean_s >>
        best.lap_time_min_s >> best.progress_mean_m;
    if (!in) best = NoLap();
  }

  if (Status s = agent_->Load(dir + "/checkpoint.pt"); !s.ok()) return s;
  if (Status s = buffer_->Load(dir + "/replay.bin"); !s.ok()) return s;
  first_lap_ = lap;
  best_eval_ = best;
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
  // Runs with settings name them (no spaces: LocatePolicy reads the token back).
  if (!config_.settings.empty()) os << " settings=" << FormatTrainingSettings(config_.settings);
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

bool Trainer::BetterEvaluation(const EvaluationMetrics& m, const EvaluationMetrics& best) {
  if (best.episode < 0) return true;
  if (m.completed != best.completed) return m.completed > best.completed;
  if (m.completed > 0) return m.lap_time_mean_s < best.lap_time_mean_s;
  return m.progress_mean_m > best.progress_mean_m;
}

void Trainer::Evaluate(double wall_time_s) {
  EvaluationMetrics m;
  m.episode = episodes_done_;
  m.laps = config_.eval_laps;
  double lap_sum = 0.0, progress_sum = 0.0;
  std::vector<double> obs;
  for (int k = 0; k < config_.eval_laps; ++k) {
    eval_env_->Reset(config_.seed * 1000003ULL + 999999937ULL + static_cast<uint64_t>(k), &obs);
    StepResult r;
    double lap_return = 0.0;
    int length = 0;
    while (!eval_env_->episode_done()) {
      double action[2];
      agent_->Act(obs, /*deterministic=*/true, action);
      if (!eval_env_->Step(action, 2, &r).ok()) break;  // Actions are inside the spec.
      obs = r.observation;
      lap_return += r.reward;
      ++length;
    }
    const bool goal = r.end_reason == EndReason::kGoal;
    if (k == 0) {
      m.end_reason = EndReasonName(r.end_reason);
      m.lap_time_s = goal ? r.info.lap_time_s : 0.0;
      m.progress_m = r.info.progress_m;
      m.length = length;
      m.episode_return = lap_return;
    }
    progress_sum += r.info.progress_m;
    if (goal) {
      ++m.completed;
      lap_sum += r.info.lap_time_s;
      if (m.lap_time_min_s == 0.0 || r.info.lap_time_s < m.lap_time_min_s) {
        m.lap_time_min_s = r.info.lap_time_s;
      }
    }
  }
  m.lap_time_mean_s = m.completed > 0 ? lap_sum / m.completed : 0.0;
  m.progress_mean_m = progress_sum / config_.eval_laps;
  m.env_steps = env_steps_;
  m.wall_time_s = wall_time_s;
  if (m.end_reason == "goal" && first_lap_.episode < 0) first_lap_ = m;
  if (BetterEvaluation(m, best_eval_)) {
    m.best = true;
    best_eval_ = m;
  }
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
  // The evaluation comes before the episode's report, so that a checkpoint the sink writes after
  // an episode holds that evaluation's best (and a resumed run compares with the right one).
  bool stop = false;
  const int first_circuit_episode =
      PresetUsesCurriculum(config_.preset) ? config_.stage3_episode : 0;
  if (stage == 3 && config_.eval_every > 0 &&
      (episode + 1 - first_circuit_episode) % config_.eval_every == 0) {
    Evaluate(elapsed());
    stop = config_.stop_at_first_lap && first_lap_.episode >= 0;
  }
  if (sink_) sink_->OnEpisode(*em);
  return stop;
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

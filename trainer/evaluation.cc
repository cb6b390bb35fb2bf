#include "trainer/evaluation.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <sstream>
#include <utility>

#include "base/angles.h"
#include "trainer/classical_controller.h"
#include "trainer/sac.h"
#include "trainer/trainer.h"

namespace driftlab {

EvaluationSummary SummariseLaps(const std::vector<LapTrace>& laps) {
  EvaluationSummary s;
  s.laps = static_cast<int>(laps.size());
  double lap_sum = 0.0, lap_max_sum = 0.0, total_time = 0.0;
  double speed_int = 0.0, yaw_int = 0.0, offset_int = 0.0, max_abs_offset = -1.0;
  s.lap_time_min_s = 0.0;
  for (const LapTrace& lap : laps) {
    ++s.end_reasons[EndReasonName(lap.end_reason)];
    if (lap.end_reason == EndReason::kGoal) {
      s.lap_time_min_s =
          s.completed == 0 ? lap.lap_time_s : std::min(s.lap_time_min_s, lap.lap_time_s);
      lap_sum += lap.lap_time_s;
      ++s.completed;
    }
    double lap_max_beta = 0.0, prev_t = lap.steps.empty() ? 0.0 : lap.steps.front().time_s;
    for (size_t i = 0; i < lap.steps.size(); ++i) {
      const StepInfo& st = lap.steps[i];
      const double beta = std::abs(RadToDeg(st.sideslip_rad));
      const double yaw = std::abs(RadToDeg(st.heading_error_rad));
      lap_max_beta = std::max(lap_max_beta, beta);
      s.speed_max_mps = std::max(s.speed_max_mps, st.speed_mps);
      s.yaw_error_max_deg = std::max(s.yaw_error_max_deg, yaw);
      if (std::abs(st.centreline_offset_m) > max_abs_offset) {
        max_abs_offset = std::abs(st.centreline_offset_m);
        s.offset_max_m = st.centreline_offset_m;
      }
      // The first step of a trace is the reset state: it carries no duration.
      const double dt = i == 0 ? 0.0 : st.time_s - prev_t;
      prev_t = st.time_s;
      total_time += dt;
      speed_int += dt * st.speed_mps;
      yaw_int += dt * yaw;
      offset_int += dt * st.centreline_offset_m;
    }
    s.sideslip_max_deg = std::max(s.sideslip_max_deg, lap_max_beta);
    lap_max_sum += lap_max_beta;
  }
  if (s.laps > 0) {
    s.completion_rate = static_cast<double>(s.completed) / s.laps;
    s.sideslip_avg_of_lap_max_deg = lap_max_sum / s.laps;
  }
  if (s.completed > 0) s.lap_time_avg_s = lap_sum / s.completed;
  if (total_time > 0) {
    s.speed_avg_mps = speed_int / total_time;
    s.yaw_error_avg_deg = yaw_int / total_time;
    s.offset_avg_m = offset_int / total_time;
  }
  return s;
}

StatusOr<EnvConfig> EvaluationEnvConfig(const std::string& preset_name, bool classical,
                                        const std::string& settings) {
  // A policy is evaluated in the env it was trained in (TrainingEnvConfig, docs/trainer.md).
  EnvConfig env_config = classical ? EnvConfig() : TrainingEnvConfig();
  StatusOr<std::vector<TrainingSetting>> parsed = ParseTrainingSettings(settings);
  if (!parsed.ok()) return parsed.status();
  if (!preset_name.empty()) {
    StatusOr<TrainingPreset> p = ParseTrainingPreset(preset_name);
    if (!p.ok()) return p.status();
    TrainerConfig base;
    base.settings = *parsed;
    env_config = TrainerConfig::ForPreset(*p, base).env;
  } else if (!parsed->empty()) {
    TrainerConfig base;
    base.env = env_config;
    if (Status s = ApplyTrainingSettings(*parsed, &base); !s.ok()) return s;
    env_config = base.env;
  }
  env_config.random_start = false;  // Evaluation laps start at the start line.
  env_config.plant.friction_randomisation = 0.0;
  env_config.plant.mass_randomisation = 0.0;
  if (classical) {
    env_config.throttle_min = 0.0;
    env_config.smoothing.enabled = false;
    env_config.steer_feedforward = false;  // The classical controller's steer is absolute.
  }
  return env_config;
}

namespace {

// A SAC actor's deterministic action for each observation (Torch stays behind SacAgent).
class PolicyController final : public Controller {
 public:
  PolicyController(std::unique_ptr<SacAgent> agent, std::string name)
      : agent_(std::move(agent)), name_(std::move(name)) {}
  std::string name() const override { return name_; }
  void Reset(const DriftEnv& /*env*/) override {}
  Status Act(const DriftEnv& /*env*/, const std::vector<double>& observation,
             double* action) override {
    if (static_cast<int>(observation.size()) != agent_->obs_dim()) {
      return Status::InvalidArgument(
          name_ + ": the policy takes " + std::to_string(agent_->obs_dim()) +
          " observations; this environment gives " + std::to_string(observation.size()));
    }
    agent_->Act(observation, /*deterministic=*/true, action);
    return Status::Ok();
  }

 private:
  std::unique_ptr<SacAgent> agent_;
  std::string name_;
};

}  // namespace

StatusOr<std::unique_ptr<Controller>> LoadPolicyController(const std::string& policy_pt,
                                                           const DriftEnv& env,
                                                           const std::string& name) {
  const BoxSpec& spec = env.action_spec();
  StatusOr<std::unique_ptr<SacAgent>> agent =
      SacAgent::FromCheckpoint(policy_pt, spec.low, spec.high);
  if (!agent.ok()) return agent.status();
  if ((*agent)->obs_dim() != env.observation_spec().size()) {
    return Status::InvalidArgument(
        policy_pt + ": the policy takes " + std::to_string((*agent)->obs_dim()) +
        " observations; this environment gives " + std::to_string(env.observation_spec().size()));
  }
  return std::unique_ptr<Controller>(
      std::make_unique<PolicyController>(std::move(agent).value(), name));
}

StatusOr<std::vector<LapTrace>> RunEvaluationLaps(DriftEnv& env, Controller& controller, int laps,
                                                  uint64_t seed, const std::atomic<bool>* cancel) {
  const int action_size = env.action_spec().size();
  std::vector<LapTrace> traces;
  for (int lap = 0; lap < laps; ++lap) {
    if (cancel && cancel->load()) return Status::Cancelled("evaluation cancelled");
    LapTrace trace;
    std::vector<double> obs;
    StepInfo first;
    env.Reset(seed + lap, &obs, &first);
    controller.Reset(env);
    trace.steps.push_back(first);
    StepResult r;
    std::vector<double> action(action_size);
    while (!env.episode_done()) {
      if (Status s = controller.Act(env, obs, action.data()); !s.ok()) return s;
      if (Status s = env.Step(action.data(), action_size, &r); !s.ok()) return s;
      obs = r.observation;
      trace.steps.push_back(r.info);
    }
    trace.end_reason = r.end_reason;
    trace.lap_time_s = r.info.lap_time_s;
    traces.push_back(std::move(trace));
  }
  return traces;
}

StatusOr<std::vector<LapTrace>> RunEvaluationLaps(
    DriftEnv& env, const std::string& policy_pt, int laps, uint64_t seed,
    const std::atomic<bool>* cancel,
    const std::optional<ClassicalControllerConfig>& classical_config) {
  if (!policy_pt.empty()) {
    StatusOr<std::unique_ptr<Controller>> policy = LoadPolicyController(policy_pt, env);
    if (!policy.ok()) return policy.status();
    return RunEvaluationLaps(env, **policy, laps, seed, cancel);
  }
  ClassicalController classical(classical_config.value_or(
      ClassicalControllerConfig::ForSurface(env.config().plant.vehicle.surface)));
  return RunEvaluationLaps(env, classical, laps, seed, cancel);
}

Status SpeedScaleSearchOptions::IsValid() const {
  auto bad = [](const char* field, double v, const char* allowed) {
    std::ostringstream os;
    os << "SpeedScaleSearchOptions." << field << " = " << v << " must be " << allowed;
    return Status::InvalidArgument(os.str()).WithField(field);
  };
  if (!(resolution > 0 && std::isfinite(resolution))) {
    return bad("resolution", resolution, "positive");
  }
  if (!(coarse_step >= resolution && std::isfinite(coarse_step))) {
    return bad("coarse_step", coarse_step, ">= resolution");
  }
  if (!(min_scale >= resolution && std::isfinite(min_scale))) {
    return bad("min_scale", min_scale, ">= resolution");
  }
  if (!(max_scale >= min_scale && std::isfinite(max_scale))) {
    return bad("max_scale", max_scale, ">= min_scale");
  }
  return Status::Ok();
}

StatusOr<SpeedScaleSearchSummary> SearchSpeedScale(
    const std::function<StatusOr<bool>(double speed_scale)>& completes,
    const SpeedScaleSearchOptions& o) {
  DRIFTLAB_CHECK(o.IsValid().ok());
  // Scales are whole multiples of the resolution, so that every trial is a grid point.
  auto grid = [&o](double v) { return static_cast<long>(std::lround(v / o.resolution)); };
  const long top = grid(o.max_scale), bottom = std::max(grid(o.min_scale), 1L);
  const long step = std::max(grid(o.coarse_step), 1L);
  SpeedScaleSearchSummary summary;
  auto trial = [&](long n, bool* ok) -> Status {
    const double scale = n * o.resolution;
    StatusOr<bool> c = completes(scale);
    if (!c.ok()) return c.status();
    summary.trials.push_back({scale, *c});
    *ok = *c;
    return Status::Ok();
  };
  // Coarse descent: the first completing scale, `lo`, and the failed one above it, `hi`.
  long lo = -1, hi = -1;
  for (long n = top;; n = std::max(n - step, bottom)) {
    bool ok = false;
    if (Status s = trial(n, &ok); !s.ok()) return s;
    if (ok) {
      lo = n;
      break;
    }
    hi = n;
    if (n == bottom) return summary;  // None completed.
  }
  // Bisection on the grid between lo (completed) and hi (failed).
  while (hi > lo + 1) {
    const long mid = lo + (hi - lo) / 2;
    bool ok = false;
    if (Status s = trial(mid, &ok); !s.ok()) return s;
    (ok ? lo : hi) = mid;
  }
  summary.completed = true;
  summary.speed_scale = lo * o.resolution;
  return summary;
}

StatusOr<ClassicalControllerChoice> ChooseClassicalController(
    DriftEnv& env, uint64_t seed, const std::atomic<bool>* cancel,
    const SpeedScaleSearchOptions& options) {
  if (Status s = options.IsValid(); !s.ok()) return s;
  const ClassicalControllerConfig base =
      ClassicalControllerConfig::ForSurface(env.config().plant.vehicle.surface);
  // Every trial lap, by its scale, to hand back the chosen one (or the farthest).
  std::map<double, LapTrace> laps;
  StatusOr<SpeedScaleSearchSummary> search = SearchSpeedScale(
      [&](double scale) -> StatusOr<bool> {
        ClassicalControllerConfig c = base;
        c.speed_scale = scale;
        ClassicalController controller(c);
        StatusOr<std::vector<LapTrace>> lap = RunEvaluationLaps(env, controller, 1, seed, cancel);
        if (!lap.ok()) return lap.status();
        const bool goal = lap->front().end_reason == EndReason::kGoal;
        laps[scale] = std::move(lap->front());
        return goal;
      },
      options);
  if (!search.ok()) return search.status();
  ClassicalControllerChoice choice;
  choice.search = *search;
  choice.completed = search->completed;
  choice.config = base;
  if (search->completed) {
    choice.config.speed_scale = search->speed_scale;
  } else {
    // The floor should finish; when it cannot, it drives at the scale that went farthest.
    double best = -1.0;
    for (const auto& [scale, lap] : laps) {
      const double progress = lap.steps.back().progress_m;
      if (progress > best) {
        best = progress;
        choice.config.speed_scale = scale;
      }
    }
    const LapTrace& lap = laps[choice.config.speed_scale];
    std::ostringstream os;
    os << "the classical controller does not complete " << env.track().name() << " on "
       << env.config().plant.vehicle.surface.name << " at any speed scale from "
       << options.max_scale << " down to " << options.min_scale << "; driving at "
       << choice.config.speed_scale << ", whose lap went farthest ("
       << EndReasonName(lap.end_reason) << " at " << lap.steps.back().progress_m << " m)";
    choice.note = os.str();
  }
  choice.lap = std::move(laps[choice.config.speed_scale]);
  return choice;
}

}  // namespace driftlab

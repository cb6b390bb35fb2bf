#include "server/workflows.h"

#include <filesystem>
#include <fstream>
#include <sstream>

#include "sim/builtin_tracks.h"
#include "trainer/classical_controller.h"
#include "trainer/sac.h"

namespace driftlab {

StatusOr<std::shared_ptr<const Reference>> ReferenceFromPlan(const Plan& plan) {
  std::vector<ReferencePoint> pts;
  for (const PlanNode& n : plan.nodes) {
    pts.push_back({n.x_m, n.y_m, n.yaw_rad, n.speed_mps, n.sideslip_rad, n.yaw_rate_radps,
                   n.time_s});
  }
  return ReferenceFromNodes(pts, plan.closed, plan.lap_time_s, plan.track_name + ":plan");
}

StatusOr<std::shared_ptr<const Reference>> CentrelineReference(const Track& track, bool classical) {
  SpeedProfileOptions profile;
  if (classical) {
    profile.mu = 0.4;
    profile.max_decel_mps2 = 1.0;
  }
  StatusOr<Reference> r = Reference::Centreline(track, profile);
  if (!r.ok()) return r.status();
  return std::shared_ptr<const Reference>(std::make_shared<Reference>(std::move(r).value()));
}

StatusOr<std::shared_ptr<const Reference>> ReferenceFromNodes(
    const std::vector<ReferencePoint>& points, bool closed, double lap_time_s,
    const std::string& name) {
  StatusOr<Reference> ref = Reference::FromPoints(points, closed, lap_time_s, name);
  if (!ref.ok()) return ref.status();
  return std::shared_ptr<const Reference>(std::make_shared<Reference>(std::move(ref).value()));
}

StatusOr<std::shared_ptr<const Reference>> PlanReference(const Track& track, const NoteFn& note,
                                                         const std::atomic<bool>* cancel) {
  PlannerOptions o;
  o.ds_m = 2.0;
  o.boundary_margin_m = 0.5;
  if (note) note("planning " + track.name() + " ...");
  PlannerControl control;
  control.cancel = cancel;
  StatusOr<Plan> plan = PlanMinimumLapTime(track, o, control);
  if (!plan.ok()) return plan.status();
  // A reference needs a good plan, not the planner's 1e-6 defect tolerance.
  if (!plan->summary.converged) {
    if (plan->summary.max_scaled_defect > 1e-3 || plan->summary.max_boundary_violation_m > 0.05) {
      return Status::FailedPrecondition("the plan of '" + track.name() +
                                        "' did not converge: " + plan->summary.termination);
    }
    if (note) {
      std::ostringstream os;
      os << "note: the plan of " << track.name() << " stopped short of the tolerances (max "
         << "scaled defect " << plan->summary.max_scaled_defect << "); used as a reference";
      note(os.str());
    }
  }
  return ReferenceFromPlan(*plan);
}

StatusOr<TrainingTask> MakeTask(std::shared_ptr<const Track> track, bool use_plan,
                                const NoteFn& note, const std::atomic<bool>* cancel) {
  TrainingTask task;
  task.track = std::move(track);
  if (use_plan) {
    StatusOr<std::shared_ptr<const Reference>> ref = PlanReference(*task.track, note, cancel);
    if (!ref.ok()) return ref.status();
    task.reference = *ref;
  } else {
    StatusOr<std::shared_ptr<const Reference>> ref = CentrelineReference(*task.track, false);
    if (!ref.ok()) return ref.status();
    task.reference = *ref;
  }
  return task;
}

StatusOr<Curriculum> BuildCurriculum(TrainingPreset preset, const TrainingTask& circuit,
                                     const NoteFn& note, const std::atomic<bool>* cancel) {
  Curriculum curriculum;
  curriculum.circuit = circuit;
  if (!PresetUsesCurriculum(preset)) return curriculum;
  const bool plans = PresetUsesPlans(preset);
  std::vector<std::string> names = {"straight"};
  for (int level = 1; level <= 5; ++level) names.push_back("hairpin-" + std::to_string(level));
  for (const std::string& name : names) {
    StatusOr<Track> track = LoadBuiltinTrack(name);
    if (!track.ok()) return track.status();
    StatusOr<TrainingTask> task =
        MakeTask(std::make_shared<Track>(std::move(track).value()), plans, note, cancel);
    if (!task.ok()) return task.status();
    (name == "straight" ? curriculum.straight : curriculum.hairpins).push_back(*task);
  }
  return curriculum;
}

Status SaveCheckpointAtomically(const Trainer& trainer, const std::string& dir) {
  namespace fs = std::filesystem;
  const fs::path tmp = fs::path(dir) / "checkpoint.tmp", final_dir = fs::path(dir) / "checkpoint";
  const fs::path old = fs::path(dir) / "checkpoint.old";
  std::error_code ec;
  fs::remove_all(tmp, ec);
  fs::create_directories(tmp, ec);
  if (ec) return Status::Internal(tmp.string() + ": cannot create: " + ec.message());
  if (Status s = trainer.SaveCheckpoint(tmp.string()); !s.ok()) return s;
  fs::remove_all(old, ec);
  if (fs::exists(final_dir)) fs::rename(final_dir, old, ec);
  fs::rename(tmp, final_dir, ec);
  if (ec) return Status::Internal(final_dir.string() + ": cannot replace: " + ec.message());
  fs::remove_all(old, ec);
  return Status::Ok();
}

StatusOr<EnvConfig> EvaluationEnvConfig(const std::string& preset_name, bool classical) {
  // A policy is evaluated in the env it was trained in (TrainingEnvConfig, docs/trainer.md).
  EnvConfig env_config = classical ? EnvConfig() : TrainingEnvConfig();
  if (!preset_name.empty()) {
    StatusOr<TrainingPreset> p = ParseTrainingPreset(preset_name);
    if (!p.ok()) return p.status();
    env_config = TrainerConfig::ForPreset(*p).env;
  }
  env_config.random_start = false;  // Evaluation laps start at the start line.
  if (classical) {
    env_config.throttle_min = 0.0;
    env_config.smoothing.enabled = false;
  }
  return env_config;
}

PolicyLocation LocatePolicy(const std::string& policy) {
  namespace fs = std::filesystem;
  PolicyLocation loc;
  std::string p = policy;
  if (fs::is_directory(fs::path(p) / "checkpoint")) p = (fs::path(p) / "checkpoint").string();
  if (fs::is_directory(p)) p = (fs::path(p) / "checkpoint.pt").string();
  loc.checkpoint_pt = p;
  std::ifstream meta(fs::path(p).parent_path() / "trainer.txt");
  std::string line;
  while (loc.preset.empty() && std::getline(meta, line)) {
    const auto at = line.find("preset=");
    if (at != std::string::npos) loc.preset = line.substr(at + 7, line.find(' ', at) - at - 7);
  }
  return loc;
}

StatusOr<std::vector<LapTrace>> RunEvaluationLaps(DriftEnv& env, const std::string& policy_pt,
                                                  int laps, uint64_t seed,
                                                  const std::atomic<bool>* cancel) {
  const bool classical = policy_pt.empty();
  std::unique_ptr<SacAgent> agent;
  if (!classical) {
    const BoxSpec& spec = env.action_spec();
    StatusOr<std::unique_ptr<SacAgent>> a = SacAgent::FromCheckpoint(policy_pt, spec.low, spec.high);
    if (!a.ok()) return a.status();
    agent = std::move(a).value();
    if (agent->obs_dim() != env.observation_spec().size()) {
      return Status::InvalidArgument(
          policy_pt + ": the policy takes " + std::to_string(agent->obs_dim()) +
          " observations; this environment gives " + std::to_string(env.observation_spec().size()));
    }
  }
  ClassicalController controller;
  std::vector<LapTrace> traces;
  for (int lap = 0; lap < laps; ++lap) {
    if (cancel && cancel->load()) return Status::Cancelled("evaluation cancelled");
    LapTrace trace;
    std::vector<double> obs;
    StepInfo first;
    env.Reset(seed + lap, &obs, &first);
    controller.Reset();
    trace.steps.push_back(first);
    StepResult r;
    while (!env.episode_done()) {
      double action[2];
      if (classical) {
        controller.Act(env, action);
      } else {
        agent->Act(obs, /*deterministic=*/true, action);
      }
      if (Status s = env.Step(action, 2, &r); !s.ok()) return s;
      obs = r.observation;
      trace.steps.push_back(r.info);
    }
    trace.end_reason = r.end_reason;
    trace.lap_time_s = r.info.lap_time_s;
    traces.push_back(std::move(trace));
  }
  return traces;
}

}  // namespace driftlab

#include "server/job_specs.h"

#include <google/protobuf/util/json_util.h>

#include <cmath>
#include <filesystem>
#include <sstream>

#include "server/api.h"
#include "server/job_bodies.h"
#include "trainer/checkpoint.h"
#include "trainer/evaluation.h"

namespace driftlab {
namespace {

// Request fields of each spec by the Options field that IsValid names.
const std::map<std::string, std::string>& PlanFields() {
  static const auto* m = new std::map<std::string, std::string>{
      {"ds_m", "job.spec.plan.ds_m"},
      {"mu", "job.spec.plan.mu"},
      {"max_speed_mps", "job.spec.plan.max_speed_mps"},
      {"min_speed_mps", "job.spec.plan.max_speed_mps"},
      {"boundary_margin_m", "job.spec.plan.boundary_margin_m"},
      {"max_outer_iterations", "job.spec.plan.max_outer_iterations"},
      {"num_threads", "job.spec.plan.threads"},
      {"surface", "job.spec.plan.surface"},
      {"track", "job.spec.plan.track"}};
  return *m;
}
const std::map<std::string, std::string>& TrainFields() {
  static const auto* m = new std::map<std::string, std::string>{
      {"episodes", "job.spec.train.episodes"},
      {"stage2_episode", "job.spec.train.stage2_episode"},
      {"stage3_episode", "job.spec.train.stage3_episode"},
      {"checkpoint_every", "job.spec.train.checkpoint_every"},
      {"max_env_steps", "job.spec.train.max_env_steps"},
      {"max_train_time_s", "job.spec.train.max_train_time_s"},
      {"reference_plan", "job.spec.train.reference_plan"},
      {"surface", "job.spec.train.surface"},
      {"track", "job.spec.train.track"}};
  return *m;
}
const std::map<std::string, std::string>& EvaluateFields() {
  static const auto* m =
      new std::map<std::string, std::string>{{"laps", "job.spec.evaluate.laps"},
                                             {"controller", "job.spec.evaluate.policy_run"},
                                             {"centreline", "job.spec.evaluate.centreline"},
                                             {"reference_plan", "job.spec.evaluate.reference_plan"},
                                             {"surface", "job.spec.evaluate.surface"},
                                             {"randomisation", "job.spec.evaluate.randomisation"},
                                             {"track", "job.spec.evaluate.track"}};
  return *m;
}

StatusOr<TrainingPreset> PresetFrom(pb::Preset p, const std::string& field) {
  switch (p) {
    case pb::PRESET_MLT_TGRL:
      return TrainingPreset::kMltTgrl;
    case pb::PRESET_MLT_RL:
      return TrainingPreset::kMltRl;
    case pb::PRESET_CL_TGRL:
      return TrainingPreset::kClTgrl;
    case pb::PRESET_CL_RL:
      return TrainingPreset::kClRl;
    case pb::PRESET_CAI2020:
      return TrainingPreset::kCai2020;
    case pb::PRESET_MLT_TGRL_NO_END_REWARD:
      return TrainingPreset::kMltTgrlNoEndReward;
    case pb::PRESET_MLT_TGRL_NO_AAS:
      return TrainingPreset::kMltTgrlNoAas;
    case pb::PRESET_MLT_TGRL_TUNED:
      return TrainingPreset::kMltTgrlTuned;
    default:
      return Status::InvalidArgument(
                 "give a preset (PRESET_MLT_TGRL, PRESET_MLT_RL, PRESET_CL_TGRL, PRESET_CL_RL, "
                 "PRESET_CAI2020, PRESET_MLT_TGRL_NO_END_REWARD, PRESET_MLT_TGRL_NO_AAS or "
                 "PRESET_MLT_TGRL_TUNED)")
          .WithField(field);
  }
}

// The episodes a train spec asks for: its own, else no limit under a budget, else 300.
int EpisodesOf(const pb::TrainJobSpec& spec) {
  if (spec.has_episodes()) return spec.episodes();
  if (spec.has_max_env_steps() || spec.has_max_train_time_s()) return kMaxTrainingEpisodes;
  return TrainerConfig().episodes;
}

StatusOr<PreparedJob> PreparePlan(const pb::PlanJobSpec& spec, const JobSpecEnv& env) {
  StatusOr<TrackInput> track = TrackFrom(spec.track(), "job.spec.plan.track");
  if (!track.ok()) return track.status();
  PlanJobOptions o;
  o.track = track->track;
  o.track_label = track->label;
  StatusOr<Surface> surface = SurfaceFrom(spec.surface(), "job.spec.plan.surface", Surface());
  if (!surface.ok()) return surface.status();
  o.planner.vehicle.surface = *surface;
  if (spec.has_ds_m()) o.planner.ds_m = spec.ds_m();
  if (spec.has_mu()) o.planner.vehicle.surface.mu = spec.mu();
  if (spec.has_max_speed_mps()) o.planner.max_speed_mps = spec.max_speed_mps();
  if (spec.has_boundary_margin_m()) o.planner.boundary_margin_m = spec.boundary_margin_m();
  if (spec.has_max_outer_iterations()) o.planner.max_outer_iterations = spec.max_outer_iterations();
  o.planner.num_threads = spec.has_threads() ? spec.threads() : env.planner_threads;
  if (Status s = o.IsValid(); !s.ok()) return s;
  // The problem's size, before any work: memory and time grow with the nodes.
  const double nodes = o.track->length_m() / o.planner.ds_m;
  if (nodes > kMaxPlanNodes) {
    std::ostringstream os;
    os << "job.spec.plan.ds_m: " << QuoteInput(track->label, 60) << " is "
       << FormatNumber(o.track->length_m()) << " m long, " << FormatNumber(std::ceil(nodes))
       << " nodes at ds_m " << FormatNumber(o.planner.ds_m) << " m; the limit is " << kMaxPlanNodes
       << " nodes (ds_m >= "
       << FormatNumber(std::ceil(o.track->length_m() / kMaxPlanNodes * 100) / 100) << " m)";
    return Status::InvalidArgument(os.str()).WithField("job.spec.plan.ds_m");
  }
  PreparedJob p;
  p.submission.kind = JobKind::kPlan;
  p.submission.params = o.Params();
  p.label = "plan " + o.track_label;
  p.planner_threads = o.planner.num_threads;
  p.body = [o](JobContext& ctx) { return RunPlanJob(o, ctx); };
  return p;
}

StatusOr<PreparedJob> PrepareTrainSpec(const pb::TrainJobSpec& spec, const JobSpecEnv& env,
                                       const std::string& resume_checkpoint = "") {
  StatusOr<TrainingPreset> preset = PresetFrom(spec.preset(), "job.spec.train.preset");
  if (!preset.ok()) return preset.status();
  StatusOr<TrackInput> track = TrackFrom(spec.track(), "job.spec.train.track");
  if (!track.ok()) return track.status();
  TrainJobOptions o;
  o.track = track->track;
  o.track_label = track->label;
  o.preset = *preset;
  StatusOr<Surface> surface = SurfaceFrom(spec.surface(), "job.spec.train.surface", Surface());
  if (!surface.ok()) return surface.status();
  StatusOr<int64_t> plan_id =
      ParseOptionalId(spec.reference_plan(), "plans", "job.spec.train.reference_plan");
  if (!plan_id.ok()) return plan_id.status();
  if (*plan_id != 0) {
    StatusOr<std::shared_ptr<const Reference>> r = ReferenceFromStoredPlan(*env.store, *plan_id);
    if (!r.ok()) return r.status().WithField("job.spec.train.reference_plan");
    o.reference = *r;
    o.reference_plan_id = *plan_id;
  }
  TrainerConfig base;
  base.episodes = EpisodesOf(spec);
  if (spec.has_max_env_steps()) base.max_env_steps = spec.max_env_steps();
  if (spec.has_max_train_time_s()) base.max_train_time_s = spec.max_train_time_s();
  if (spec.has_stage2_episode()) base.stage2_episode = spec.stage2_episode();
  if (spec.has_stage3_episode()) base.stage3_episode = spec.stage3_episode();
  base.stop_at_first_lap = spec.until_lap();
  base.overlap = spec.overlap();
  base.seed = spec.has_seed() ? spec.seed() : 1;
  base.sac.seed = base.seed;
  o.config = TrainerConfig::ForPreset(*preset, base);
  o.config.env.plant.vehicle.surface = *surface;
  o.config.env.allow_surface_mismatch = spec.allow_surface_mismatch();
  if (spec.has_checkpoint_every()) o.checkpoint_every = spec.checkpoint_every();
  o.runs_dir = env.runs_dir;
  o.resume_checkpoint = resume_checkpoint;
  if (Status s = o.IsValid(); !s.ok()) return s;
  PreparedJob p;
  p.submission.kind = JobKind::kTrain;
  p.submission.seed = o.config.seed;
  p.submission.params = o.Params();
  p.label = std::string("train ") + TrainingPresetName(o.preset) + " " + o.track_label;
  p.body = [o](JobContext& ctx) { return RunTrainJob(o, ctx); };
  return p;
}

StatusOr<PreparedJob> PrepareEvaluate(const pb::EvaluateJobSpec& spec, const JobSpecEnv& env) {
  StatusOr<TrackInput> track = TrackFrom(spec.track(), "job.spec.evaluate.track");
  if (!track.ok()) return track.status();
  EvaluateJobOptions o;
  o.track = track->track;
  o.track_label = track->label;
  std::string preset;
  std::string policy_surface = "tarmac";  // Runs stored before surfaces trained on tarmac.
  std::string policy_settings;            // The policy run's training settings.
  if (!pb::PolicyCheckpoint_IsValid(spec.policy_checkpoint())) {
    return Status::InvalidArgument(std::to_string(spec.policy_checkpoint()) +
                                   " is not a PolicyCheckpoint (UNSPECIFIED, BEST or LATEST)")
        .WithField("job.spec.evaluate.policy_checkpoint");
  }
  if (spec.policy_checkpoint() != pb::POLICY_CHECKPOINT_UNSPECIFIED &&
      spec.controller_case() != pb::EvaluateJobSpec::kPolicyRun) {
    return Status::InvalidArgument(
               "policy_checkpoint chooses a policy_run's policy; give it "
               "with policy_run only")
        .WithField("job.spec.evaluate.policy_checkpoint");
  }
  if (spec.controller_case() == pb::EvaluateJobSpec::kClassical) {
    if (!spec.classical()) {
      return Status::InvalidArgument("classical must be true when given")
          .WithField("job.spec.evaluate.classical");
    }
    o.classical = true;
    o.method = "classical";
  } else if (spec.controller_case() == pb::EvaluateJobSpec::kNmpc) {
    if (!spec.nmpc()) {
      return Status::InvalidArgument("nmpc must be true when given")
          .WithField("job.spec.evaluate.nmpc");
    }
    o.nmpc = true;
    o.method = "nmpc";
  } else if (spec.controller_case() == pb::EvaluateJobSpec::kPolicyRun) {
    const std::string field = "job.spec.evaluate.policy_run";
    StatusOr<int64_t> run_id = ParseId(spec.policy_run(), "runs", field);
    if (!run_id.ok()) return run_id.status();
    StatusOr<RunRecord> run = env.store->GetRun(*run_id);
    if (!run.ok()) return run.status().WithField(field);
    if (run->kind != JobKind::kTrain) {
      return Status::InvalidArgument(spec.policy_run() + " is a " + JobKindName(run->kind) +
                                     " run, not a train run")
          .WithField(field);
    }
    StatusOr<CheckpointRecord> ckpt = env.store->LatestCheckpoint(*run_id);
    if (!ckpt.ok()) {
      return Status::FailedPrecondition(spec.policy_run() + " has no checkpoint yet")
          .WithField(field);
    }
    // The best evaluation's policy lives beside the run's checkpoints (RUN_DIR/best).
    const std::string run_dir = std::filesystem::path(ckpt->path).parent_path().string();
    const PolicyLocation loc = spec.policy_checkpoint() == pb::POLICY_CHECKPOINT_LATEST
                                   ? LocatePolicy(ckpt->path, PolicyChoice::kFinal)
                                   : (std::filesystem::is_regular_file(
                                          std::filesystem::path(run_dir) / "best" / "checkpoint.pt")
                                          ? LocatePolicy(run_dir, PolicyChoice::kBest)
                                          : LocatePolicy(ckpt->path, PolicyChoice::kFinal));
    o.policy_checkpoint = loc.checkpoint;
    policy_settings = loc.settings;
    const auto trained_on = run->params.find("surface");
    policy_surface = trained_on == run->params.end() ? "tarmac" : trained_on->second;
    o.policy_run_id = *run_id;
    o.policy_pt = loc.checkpoint_pt;
    preset = loc.preset;
    o.method = preset.empty() ? "policy" : preset;
  } else {
    return Status::InvalidArgument("give policy_run (a train run), classical = true or nmpc = true")
        .WithField("job.spec.evaluate.policy_run");
  }
  StatusOr<int64_t> plan_id =
      ParseOptionalId(spec.reference_plan(), "plans", "job.spec.evaluate.reference_plan");
  if (!plan_id.ok()) return plan_id.status();
  if (*plan_id != 0) {
    StatusOr<std::shared_ptr<const Reference>> r = ReferenceFromStoredPlan(*env.store, *plan_id);
    if (!r.ok()) return r.status().WithField("job.spec.evaluate.reference_plan");
    o.reference = *r;
    o.reference_plan_id = *plan_id;
    if (o.nmpc) {
      StatusOr<std::shared_ptr<const Plan>> plan = PlanFromStore(*env.store, *plan_id);
      if (!plan.ok()) return plan.status().WithField("job.spec.evaluate.reference_plan");
      o.nmpc_plan = *plan;
    }
  }
  o.centreline = spec.centreline();
  if (spec.has_laps()) o.laps = spec.laps();
  o.seed = spec.has_seed() ? spec.seed() : 1;
  o.randomisation = spec.randomisation();
  // The NMPC drives in the classical controller's env (full throttle range, no smoothing).
  StatusOr<EnvConfig> env_config =
      EvaluationEnvConfig(preset, o.classical || o.nmpc, policy_settings);
  if (!env_config.ok()) {
    // Only a policy run's stored settings can be wrong here (the preset was checked).
    return Status::InvalidArgument(spec.policy_run() + "'s checkpoint " + o.policy_pt + ": " +
                                   env_config.status().message())
        .WithField("job.spec.evaluate.policy_run");
  }
  o.env = *env_config;
  // By default a policy drives on the surface it was trained on.
  StatusOr<Surface> fallback = SurfaceByName(policy_surface);
  StatusOr<Surface> surface = SurfaceFrom(spec.surface(), "job.spec.evaluate.surface",
                                          fallback.ok() ? *fallback : Surface());
  if (!surface.ok()) return surface.status();
  if (!o.classical && !o.nmpc && surface->name != policy_surface &&
      !spec.allow_surface_mismatch()) {
    return Status::InvalidArgument(spec.policy_run() + " was trained on " + policy_surface +
                                   ", not on " + surface->name +
                                   "; evaluate it there, or allow the mismatch "
                                   "(allow_surface_mismatch)")
        .WithField("job.spec.evaluate.surface");
  }
  o.env.plant.vehicle.surface = *surface;
  o.env.allow_surface_mismatch = spec.allow_surface_mismatch();
  if (Status s = o.IsValid(); !s.ok()) return s;
  PreparedJob p;
  p.submission.kind = JobKind::kEvaluate;
  p.submission.seed = o.seed;
  p.submission.params = o.Params();
  p.label = "evaluate " + o.method + " " + o.track_label;
  p.body = [o](JobContext& ctx) { return RunEvaluateJob(o, ctx); };
  return p;
}

// A train spec that resumes a run (resume_run): the run's own spec, with the new total of
// episodes, the new budget (max_env_steps, max_train_time_s: totals of the run) and the
// request's checkpoint_every and until_lap.
StatusOr<PreparedJob> PrepareTrain(const pb::TrainJobSpec& spec, const JobSpecEnv& env) {
  if (spec.resume_run().empty()) return PrepareTrainSpec(spec, env);
  const std::string field = "job.spec.train.resume_run";
  StatusOr<int64_t> run_id = ParseId(spec.resume_run(), "runs", field);
  if (!run_id.ok()) return run_id.status();
  StatusOr<RunRecord> run = env.store->GetRun(*run_id);
  if (!run.ok()) return run.status().WithField(field);
  if (run->kind != JobKind::kTrain) {
    return Status::InvalidArgument(spec.resume_run() + " is a " + JobKindName(run->kind) +
                                   " run, not a train run")
        .WithField(field);
  }
  if (!JobStateEnded(run->state) && !(env.job_id != 0 && run->job_id == env.job_id)) {
    return Status::FailedPrecondition(spec.resume_run() + " is still " + JobStateName(run->state) +
                                      " (jobs/" + std::to_string(run->job_id) +
                                      "); resume it after it ends")
        .WithField(field);
  }
  StatusOr<CheckpointRecord> ckpt = env.store->LatestCheckpoint(*run_id);
  if (!ckpt.ok()) {
    return Status::FailedPrecondition(spec.resume_run() + " has no checkpoint to resume from")
        .WithField(field);
  }
  pb::JobSpec original;
  google::protobuf::util::JsonParseOptions o;
  o.ignore_unknown_fields = false;
  if (!google::protobuf::util::JsonStringToMessage(run->config_json, &original, o).ok() ||
      !original.has_train()) {
    return Status::FailedPrecondition(spec.resume_run() +
                                      " has no train spec stored (a run of an older server?)")
        .WithField(field);
  }
  // The run's settings are its own: a field given here must equal it.
  pb::TrainJobSpec given = spec;
  given.clear_resume_run();
  given.clear_episodes();
  given.clear_max_env_steps();
  given.clear_max_train_time_s();
  given.clear_checkpoint_every();
  given.clear_until_lap();
  const google::protobuf::Reflection* r = given.GetReflection();
  std::vector<const google::protobuf::FieldDescriptor*> set;
  r->ListFields(given, &set);
  for (const google::protobuf::FieldDescriptor* f : set) {
    pb::TrainJobSpec mine, theirs;
    mine.GetReflection()->SwapFields(&given, &mine, {f});
    const pb::TrainJobSpec& orig = original.train();
    pb::TrainJobSpec copy = orig;
    std::vector<const google::protobuf::FieldDescriptor*> only = {f};
    theirs.GetReflection()->SwapFields(&copy, &theirs, only);
    std::string a, b;
    mine.SerializeToString(&a);
    theirs.SerializeToString(&b);
    if (a != b) {
      return Status::InvalidArgument("job.spec.train." + f->name() + ": differs from " +
                                     spec.resume_run() +
                                     "'s own; leave it unset to resume the run as it was")
          .WithField("job.spec.train." + f->name());
    }
  }
  pb::TrainJobSpec effective = original.train();
  if (spec.has_episodes()) effective.set_episodes(spec.episodes());
  if (spec.has_max_env_steps()) effective.set_max_env_steps(spec.max_env_steps());
  if (spec.has_max_train_time_s()) effective.set_max_train_time_s(spec.max_train_time_s());
  if (spec.has_checkpoint_every()) effective.set_checkpoint_every(spec.checkpoint_every());
  if (spec.until_lap()) effective.set_until_lap(true);
  StatusOr<PreparedJob> p = PrepareTrainSpec(effective, env, ckpt->path);
  if (!p.ok()) return p;
  const int total = EpisodesOf(effective);
  if (ckpt->episode >= total) {
    return Status::InvalidArgument(spec.resume_run() + " has done " +
                                   std::to_string(ckpt->episode) + " of " + std::to_string(total) +
                                   " episodes; give a larger total to train on")
        .WithField("job.spec.train.episodes");
  }
  // A budget the checkpoint has spent (where its counters can be read here) trains nothing.
  if (StatusOr<CheckpointCounters> c = ReadCheckpointCounters(ckpt->path); c.ok()) {
    if (effective.has_max_env_steps() && c->env_steps >= effective.max_env_steps()) {
      return Status::InvalidArgument(
                 spec.resume_run() + " has taken " + std::to_string(c->env_steps) + " of " +
                 std::to_string(effective.max_env_steps()) +
                 " env steps; give a larger max_env_steps (a total) to train on")
          .WithField("job.spec.train.max_env_steps");
    }
    if (effective.has_max_train_time_s() && c->train_time_s >= effective.max_train_time_s()) {
      return Status::InvalidArgument(spec.resume_run() + " has trained " +
                                     FormatNumber(c->train_time_s) + " of " +
                                     FormatNumber(effective.max_train_time_s()) +
                                     " s; give a larger max_train_time_s (a total) to train on")
          .WithField("job.spec.train.max_train_time_s");
    }
  }
  p->submission.resume_run_id = *run_id;
  return p;
}

}  // namespace

grpc::Status PrepareJobSpec(const pb::JobSpec& spec, const JobSpecEnv& env, PreparedJob* out) {
  StatusOr<PreparedJob> prepared = Status::Internal("unreachable");
  std::string field;
  const std::map<std::string, std::string>* fields = nullptr;
  switch (spec.spec_case()) {
    case pb::JobSpec::kPlan:
      prepared = PreparePlan(spec.plan(), env);
      field = "job.spec.plan";
      fields = &PlanFields();
      break;
    case pb::JobSpec::kTrain:
      prepared = PrepareTrain(spec.train(), env);
      field = "job.spec.train";
      fields = &TrainFields();
      break;
    case pb::JobSpec::kEvaluate:
      prepared = PrepareEvaluate(spec.evaluate(), env);
      field = "job.spec.evaluate";
      fields = &EvaluateFields();
      break;
    default:
      return ToGrpc(
          Status::InvalidArgument("give a plan, train or evaluate spec").WithField("job.spec"));
  }
  if (!prepared.ok()) return ToGrpc(prepared.status(), field, *fields);
  const pb::Resources& res = spec.resources();
  if (res.has_cpus() && (res.cpus() < 1 || res.cpus() > 1024)) {
    return ToGrpc(OutOfRange("", "job.spec.resources.cpus", res.cpus(), "[1, 1024]"));
  }
  if (res.has_memory_mib() && (res.memory_mib() < 64 || res.memory_mib() > 16777216)) {
    return ToGrpc(OutOfRange("", "job.spec.resources.memory_mib",
                             static_cast<double>(res.memory_mib()), "[64, 16777216] MiB"));
  }
  if (res.has_time_limit_s() && (res.time_limit_s() < 60 || res.time_limit_s() > 31536000)) {
    return ToGrpc(OutOfRange("", "job.spec.resources.time_limit_s",
                             static_cast<double>(res.time_limit_s()), "[60, 31536000] s"));
  }
  *out = std::move(prepared).value();
  out->resources.cpus = res.cpus();
  out->resources.memory_mib = res.memory_mib();
  out->resources.time_limit_s = res.time_limit_s();
  return grpc::Status::OK;
}

}  // namespace driftlab

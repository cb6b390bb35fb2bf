// JobService: converts a CreateJobRequest into the job body's Options, validates them (one
// range per field, in the Options' IsValid) and queues the body; reads, lists, cancels and
// watches jobs through the job runner.
#include <google/protobuf/util/json_util.h>

#include <cmath>
#include <filesystem>
#include <mutex>
#include <sstream>

#include "server/api.h"
#include "server/job_bodies.h"
#include "server/services.h"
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
      {"reference_plan", "job.spec.train.reference_plan"},
      {"surface", "job.spec.train.surface"},
      {"track", "job.spec.train.track"}};
  return *m;
}
const std::map<std::string, std::string>& EvaluateFields() {
  static const auto* m =
      new std::map<std::string, std::string>{{"laps", "job.spec.evaluate.laps"},
                                             {"controller", "job.spec.evaluate.policy_run"},
                                             {"reference_plan", "job.spec.evaluate.reference_plan"},
                                             {"surface", "job.spec.evaluate.surface"},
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
    default:
      return Status::InvalidArgument(
                 "give a preset (PRESET_MLT_TGRL, PRESET_MLT_RL, "
                 "PRESET_CL_TGRL, PRESET_CL_RL or PRESET_CAI2020)")
          .WithField(field);
  }
}

std::string Serialized(const google::protobuf::Message& m) {
  std::string out;
  google::protobuf::io::StringOutputStream stream(&out);
  google::protobuf::io::CodedOutputStream coded(&stream);
  coded.SetSerializationDeterministic(true);
  m.SerializeToCodedStream(&coded);
  return out;
}

std::string ToJson(const google::protobuf::Message& m) {
  std::string out;
  google::protobuf::util::JsonPrintOptions o;
  o.preserve_proto_field_names = true;
  (void)google::protobuf::util::MessageToJsonString(m, &out, o);
  return out;
}

// A validated job: what the runner stores and the body it runs.
struct Prepared {
  JobSubmission submission;
  JobBody body;
};

class JobServiceImpl final : public pb::JobService::CallbackService {
 public:
  explicit JobServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* CreateJob(grpc::CallbackServerContext* ctx,
                                      const pb::CreateJobRequest* req, pb::Job* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(Create(*req, caller, resp));
    return reactor;
  }
  grpc::ServerUnaryReactor* GetJob(grpc::CallbackServerContext* ctx, const pb::GetJobRequest* req,
                                   pb::Job* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<int64_t> id = ParseId(req->name(), "jobs", "name");
    if (!id.ok()) return Done(reactor, ToGrpc(id.status()));
    StatusOr<JobRecord> job = env_->runner->Get(*id, /*with_request=*/true);
    if (!job.ok()) return Done(reactor, ToGrpc(job.status()));
    ToProto(*job, resp);
    AddSpec(*job, resp);
    return Done(reactor, grpc::Status::OK);
  }
  grpc::ServerUnaryReactor* ListJobs(grpc::CallbackServerContext* ctx,
                                     const pb::ListJobsRequest* req,
                                     pb::ListJobsResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    return Done(reactor, ToGrpc(List(*req, resp)));
  }
  grpc::ServerUnaryReactor* CancelJob(grpc::CallbackServerContext* ctx,
                                      const pb::CancelJobRequest* req, pb::Job* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<int64_t> id = ParseId(req->name(), "jobs", "name");
    if (!id.ok()) return Done(reactor, ToGrpc(id.status()));
    StatusOr<JobRecord> owned = env_->runner->Get(*id);
    if (!owned.ok()) return Done(reactor, ToGrpc(owned.status()));
    if (Status s = MayActOn(caller, owned->principal, req->name(), "cancelling"); !s.ok()) {
      return Done(reactor, ToGrpc(s));
    }
    StatusOr<JobRecord> job = env_->runner->Cancel(*id);
    if (!job.ok()) return Done(reactor, ToGrpc(job.status()));
    StatusOr<JobRecord> now = env_->runner->Get(*id);
    ToProto(now.ok() ? *now : *job, resp);
    return Done(reactor, grpc::Status::OK);
  }
  grpc::ServerWriteReactor<pb::JobEvent>* WatchJob(grpc::CallbackServerContext* ctx,
                                                   const pb::WatchJobRequest* req) override;

 private:
  static grpc::ServerUnaryReactor* Done(grpc::ServerUnaryReactor* r, const grpc::Status& s) {
    r->Finish(s);
    return r;
  }

  // The stored request holds the job's spec (the CreateJobRequest's job).
  static void AddSpec(const JobRecord& job, pb::Job* out) {
    pb::Job stored;
    if (!job.request.empty() && stored.ParseFromString(job.request)) {
      *out->mutable_spec() = stored.spec();
    }
  }

  grpc::Status Create(const pb::CreateJobRequest& req, const Principal& caller, pb::Job* resp) {
    const pb::Job& job = req.job();
    std::string experiment = "default";
    if (!job.experiment().empty()) {
      StatusOr<std::string> e = ParseKey(job.experiment(), "experiments", "job.experiment");
      if (!e.ok()) return ToGrpc(e.status());
      experiment = *e;
    }
    if (job.request_id().size() > 128) {
      return ToGrpc(
          Status::InvalidArgument(QuoteInput(job.request_id()) + " is longer than 128 bytes")
              .WithField("job.request_id"));
    }
    StatusOr<Prepared> prepared = Status::Internal("unreachable");
    std::string field;
    const std::map<std::string, std::string>* fields = nullptr;
    switch (job.spec().spec_case()) {
      case pb::JobSpec::kPlan:
        prepared = PreparePlan(job.spec().plan());
        field = "job.spec.plan";
        fields = &PlanFields();
        break;
      case pb::JobSpec::kTrain:
        prepared = PrepareTrain(job.spec().train());
        field = "job.spec.train";
        fields = &TrainFields();
        break;
      case pb::JobSpec::kEvaluate:
        prepared = PrepareEvaluate(job.spec().evaluate());
        field = "job.spec.evaluate";
        fields = &EvaluateFields();
        break;
      default:
        return ToGrpc(
            Status::InvalidArgument("give a plan, train or evaluate spec").WithField("job.spec"));
    }
    if (!prepared.ok()) return ToGrpc(prepared.status(), field, *fields);
    JobSubmission& sub = prepared->submission;
    pb::Job stored;
    *stored.mutable_spec() = job.spec();
    stored.set_experiment("experiments/" + experiment);
    stored.set_principal(caller.name);
    sub.principal = caller.name;
    sub.request_id = job.request_id();
    sub.request = Serialized(stored);
    sub.experiment = experiment;
    sub.config_json = ToJson(job.spec());
    sub.code_version = env_->code_version;
    StatusOr<JobRecord> created = env_->runner->Submit(sub, std::move(prepared->body));
    if (!created.ok()) {
      return ToGrpc(created.status(), "job.request_id", {{"request_id", "job.request_id"}});
    }
    // A repeated request id returns the first job, whose spec is this one (the requests match).
    ToProto(*created, resp);
    *resp->mutable_spec() = job.spec();
    return grpc::Status::OK;
  }

  StatusOr<Prepared> PreparePlan(const pb::PlanJobSpec& spec) {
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
    if (spec.has_max_outer_iterations())
      o.planner.max_outer_iterations = spec.max_outer_iterations();
    o.planner.num_threads = spec.has_threads() ? spec.threads() : env_->options.planner_threads;
    if (Status s = o.IsValid(); !s.ok()) return s;
    // The problem's size, before any work: memory and time grow with the nodes.
    const double nodes = o.track->length_m() / o.planner.ds_m;
    if (nodes > kMaxPlanNodes) {
      std::ostringstream os;
      os << "job.spec.plan.ds_m: " << QuoteInput(track->label, 60) << " is "
         << FormatNumber(o.track->length_m()) << " m long, " << FormatNumber(std::ceil(nodes))
         << " nodes at ds_m " << FormatNumber(o.planner.ds_m) << " m; the limit is "
         << kMaxPlanNodes << " nodes (ds_m >= "
         << FormatNumber(std::ceil(o.track->length_m() / kMaxPlanNodes * 100) / 100) << " m)";
      return Status::InvalidArgument(os.str()).WithField("job.spec.plan.ds_m");
    }
    Prepared p;
    p.submission.kind = JobKind::kPlan;
    p.submission.params = o.Params();
    p.body = [o](JobContext& ctx) { return RunPlanJob(o, ctx); };
    return p;
  }

  StatusOr<Prepared> PrepareTrain(const pb::TrainJobSpec& spec) {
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
      StatusOr<std::shared_ptr<const Reference>> r =
          ReferenceFromStoredPlan(*env_->store, *plan_id);
      if (!r.ok()) return r.status().WithField("job.spec.train.reference_plan");
      o.reference = *r;
      o.reference_plan_id = *plan_id;
    }
    TrainerConfig base;
    if (spec.has_episodes()) base.episodes = spec.episodes();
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
    o.runs_dir = (std::filesystem::path(env_->options.data_dir) / "runs").string();
    if (Status s = o.IsValid(); !s.ok()) return s;
    Prepared p;
    p.submission.kind = JobKind::kTrain;
    p.submission.seed = o.config.seed;
    p.submission.params = o.Params();
    p.body = [o](JobContext& ctx) { return RunTrainJob(o, ctx); };
    return p;
  }

  StatusOr<Prepared> PrepareEvaluate(const pb::EvaluateJobSpec& spec) {
    StatusOr<TrackInput> track = TrackFrom(spec.track(), "job.spec.evaluate.track");
    if (!track.ok()) return track.status();
    EvaluateJobOptions o;
    o.track = track->track;
    o.track_label = track->label;
    std::string preset;
    std::string policy_surface = "tarmac";  // Runs stored before surfaces trained on tarmac.
    if (spec.controller_case() == pb::EvaluateJobSpec::kClassical) {
      if (!spec.classical()) {
        return Status::InvalidArgument("classical must be true when given")
            .WithField("job.spec.evaluate.classical");
      }
      o.classical = true;
      o.method = "classical";
    } else if (spec.controller_case() == pb::EvaluateJobSpec::kPolicyRun) {
      const std::string field = "job.spec.evaluate.policy_run";
      StatusOr<int64_t> run_id = ParseId(spec.policy_run(), "runs", field);
      if (!run_id.ok()) return run_id.status();
      StatusOr<RunRecord> run = env_->store->GetRun(*run_id);
      if (!run.ok()) return run.status().WithField(field);
      if (run->kind != JobKind::kTrain) {
        return Status::InvalidArgument(spec.policy_run() + " is a " + JobKindName(run->kind) +
                                       " run, not a train run")
            .WithField(field);
      }
      StatusOr<CheckpointRecord> ckpt = env_->store->LatestCheckpoint(*run_id);
      if (!ckpt.ok()) {
        return Status::FailedPrecondition(spec.policy_run() + " has no checkpoint yet")
            .WithField(field);
      }
      const PolicyLocation loc = LocatePolicy(ckpt->path);
      const auto trained_on = run->params.find("surface");
      policy_surface = trained_on == run->params.end() ? "tarmac" : trained_on->second;
      o.policy_run_id = *run_id;
      o.policy_pt = loc.checkpoint_pt;
      preset = loc.preset;
      o.method = preset.empty() ? "policy" : preset;
    } else {
      return Status::InvalidArgument("give policy_run (a train run) or classical = true")
          .WithField("job.spec.evaluate.policy_run");
    }
    StatusOr<int64_t> plan_id =
        ParseOptionalId(spec.reference_plan(), "plans", "job.spec.evaluate.reference_plan");
    if (!plan_id.ok()) return plan_id.status();
    if (*plan_id != 0) {
      StatusOr<std::shared_ptr<const Reference>> r =
          ReferenceFromStoredPlan(*env_->store, *plan_id);
      if (!r.ok()) return r.status().WithField("job.spec.evaluate.reference_plan");
      o.reference = *r;
      o.reference_plan_id = *plan_id;
    }
    o.centreline = spec.centreline();
    if (spec.has_laps()) o.laps = spec.laps();
    o.seed = spec.has_seed() ? spec.seed() : 1;
    StatusOr<EnvConfig> env_config = EvaluationEnvConfig(preset, o.classical);
    if (!env_config.ok()) return env_config.status();
    o.env = *env_config;
    // By default a policy drives on the surface it was trained on.
    StatusOr<Surface> fallback = SurfaceByName(policy_surface);
    StatusOr<Surface> surface = SurfaceFrom(spec.surface(), "job.spec.evaluate.surface",
                                            fallback.ok() ? *fallback : Surface());
    if (!surface.ok()) return surface.status();
    if (!o.classical && surface->name != policy_surface && !spec.allow_surface_mismatch()) {
      return Status::InvalidArgument(spec.policy_run() + " was trained on " + policy_surface +
                                     ", not on " + surface->name +
                                     "; evaluate it there, or allow the mismatch "
                                     "(allow_surface_mismatch)")
          .WithField("job.spec.evaluate.surface");
    }
    o.env.plant.vehicle.surface = *surface;
    o.env.allow_surface_mismatch = spec.allow_surface_mismatch();
    if (Status s = o.IsValid(); !s.ok()) return s;
    Prepared p;
    p.submission.kind = JobKind::kEvaluate;
    p.submission.seed = o.seed;
    p.submission.params = o.Params();
    p.body = [o](JobContext& ctx) { return RunEvaluateJob(o, ctx); };
    return p;
  }

  Status List(const pb::ListJobsRequest& req, pb::ListJobsResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 50);
    if (!size.ok()) return size.status();
    if (!pb::JobKind_IsValid(req.kind())) {
      return Status::InvalidArgument("is not a JobKind").WithField("kind");
    }
    if (!pb::JobState_IsValid(req.state())) {
      return Status::InvalidArgument("is not a JobState").WithField("state");
    }
    JobFilter f;
    f.kind = FromProto(req.kind());
    f.state = FromProto(req.state());
    if (!req.experiment().empty()) {
      StatusOr<std::string> e = ParseKey(req.experiment(), "experiments", "experiment");
      if (!e.ok()) return e.status();
      f.experiment = *e;
    }
    const std::string filter = "jobs|" + std::to_string(req.kind()) + "|" +
                               std::to_string(req.state()) + "|" + req.experiment();
    if (!req.page_token().empty()) {
      StatusOr<std::string> cursor = DecodePageToken(req.page_token(), filter);
      if (!cursor.ok()) return cursor.status();
      f.before_id = std::atoll(cursor->c_str());
    }
    f.limit = *size + 1;
    StatusOr<std::vector<JobRecord>> jobs = env_->store->ListJobs(f);
    if (!jobs.ok()) return jobs.status();
    for (int i = 0; i < static_cast<int>(jobs->size()) && i < *size; ++i) {
      // Live jobs have fresher progress than their stored row (read once, by the list).
      std::optional<JobRecord> live = env_->runner->GetLive((*jobs)[i].id);
      JobRecord& stored = (*jobs)[i];
      stored.last_sequence = std::max<int64_t>(stored.last_sequence, 1);  // As GetJob says.
      ToProto(live ? *live : stored, resp->add_jobs());
    }
    if (static_cast<int>(jobs->size()) > *size) {
      resp->set_next_page_token(EncodePageToken(filter, std::to_string((*jobs)[*size - 1].id)));
    }
    return Status::Ok();
  }

  ServiceEnv* env_;
};

// WatchJob: writes the job's events after a sequence number, one write in flight at a time,
// woken by the job runner; finishes when the job has ended and every event is written.
class WatchReactor : public grpc::ServerWriteReactor<pb::JobEvent> {
 public:
  WatchReactor(JobRunner* runner, int64_t job_id, int64_t after)
      : runner_(runner), job_id_(job_id), after_(after) {
    token_ = runner_->Subscribe(job_id_, [this] { Pump(); });
    Pump();
  }

  void OnWriteDone(bool ok) override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      writing_ = false;
      if (!ok) {
        FinishLocked(grpc::Status(grpc::StatusCode::CANCELLED, "the stream was closed"));
        return;
      }
    }
    Pump();
  }
  void OnCancel() override {
    std::lock_guard<std::mutex> lock(mu_);
    cancelled_ = true;
    if (!writing_) FinishLocked(grpc::Status(grpc::StatusCode::CANCELLED, "cancelled"));
  }
  void OnDone() override {
    runner_->Unsubscribe(token_);
    delete this;
  }

 private:
  void Pump() {
    std::lock_guard<std::mutex> lock(mu_);
    if (writing_ || finished_) return;
    if (cancelled_) {
      FinishLocked(grpc::Status(grpc::StatusCode::CANCELLED, "cancelled"));
      return;
    }
    std::vector<JobEventRecord> events;
    bool ended = false;
    Status s = runner_->EventsAfter(job_id_, after_, 1, &events, &ended);
    if (!s.ok()) {
      FinishLocked(ToGrpc(s));
      return;
    }
    if (events.empty() || final_written_) {
      if (ended || final_written_) FinishLocked(grpc::Status::OK);
      return;  // Woken again by the next event.
    }
    const JobEventRecord& e = events.front();
    if (e.has_job && JobStateEnded(e.job.state))
      final_written_ = true;  // The stream ends after it.
    after_ = e.sequence;
    event_.Clear();
    event_.set_sequence(e.sequence);
    if (e.has_job) {
      ToProto(e.job, event_.mutable_job());
    } else {
      for (const MetricPoint& p : e.metrics) {
        pb::Metric* m = event_.mutable_metrics()->add_metrics();
        m->set_key(p.key);
        m->set_step(p.step);
        m->set_value(p.value);
        m->set_wall_time_s(p.wall_time_s);
      }
    }
    writing_ = true;
    StartWrite(&event_);
  }
  void FinishLocked(const grpc::Status& status) {
    if (finished_) return;
    finished_ = true;
    Finish(status);
  }

  JobRunner* runner_;
  int64_t job_id_;
  int64_t after_;
  int64_t token_ = 0;
  std::mutex mu_;
  pb::JobEvent event_;
  bool writing_ = false, finished_ = false, cancelled_ = false, final_written_ = false;
};

grpc::ServerWriteReactor<pb::JobEvent>* JobServiceImpl::WatchJob(grpc::CallbackServerContext* ctx,
                                                                 const pb::WatchJobRequest* req) {
  auto fail = [](grpc::Status s) {
    class Failed : public grpc::ServerWriteReactor<pb::JobEvent> {
     public:
      explicit Failed(grpc::Status s) { Finish(s); }
      void OnDone() override { delete this; }
    };
    return new Failed(std::move(s));
  };
  Principal caller;
  if (grpc::Status s = Admit(*env_, *ctx, *req, &caller); !s.ok()) return fail(s);
  StatusOr<int64_t> id = ParseId(req->name(), "jobs", "name");
  if (!id.ok()) return fail(ToGrpc(id.status()));
  if (req->after_sequence() < 0) {
    return fail(ToGrpc(OutOfRange("", "after_sequence", req->after_sequence(), "[0, inf)")));
  }
  StatusOr<JobRecord> job = env_->runner->Get(*id);
  if (!job.ok()) return fail(ToGrpc(job.status()));
  return new WatchReactor(env_->runner, *id, req->after_sequence());
}

}  // namespace

std::unique_ptr<grpc::Service> NewJobService(ServiceEnv* env) {
  return std::make_unique<JobServiceImpl>(env);
}

}  // namespace driftlab

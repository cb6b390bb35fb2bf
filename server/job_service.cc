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
#include "server/job_specs.h"
#include "server/services.h"
#include "trainer/checkpoint.h"
#include "trainer/evaluation.h"

namespace driftlab {
namespace {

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

class JobServiceImpl final : public pb::JobService::CallbackService {
 public:
  explicit JobServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* CreateJob(grpc::CallbackServerContext* ctx,
                                      const pb::CreateJobRequest* req, pb::Job* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(CreateJobAs(env_, *req, caller, resp));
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

grpc::Status CreateJobAs(ServiceEnv* env, const pb::CreateJobRequest& req, const Principal& caller,
                         pb::Job* resp) {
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
  JobSpecEnv spec_env;
  spec_env.store = env->store;
  spec_env.planner_threads = env->options.planner_threads;
  spec_env.runs_dir = env->options.runs_dir();
  PreparedJob prepared;
  if (grpc::Status s = PrepareJobSpec(job.spec(), spec_env, &prepared); !s.ok()) return s;
  JobSubmission& sub = prepared.submission;
  if (sub.resume_run_id != 0) {
    // Resuming writes into the run (checkpoints, metrics): its owner's, or an admin's.
    StatusOr<RunRecord> run = env->store->GetRun(sub.resume_run_id);
    if (!run.ok()) return ToGrpc(run.status());
    StatusOr<JobRecord> owner = env->runner->Get(run->job_id);
    if (!owner.ok()) return ToGrpc(owner.status());
    if (Status s = MayActOn(caller, owner->principal, "runs/" + std::to_string(sub.resume_run_id),
                            "resuming");
        !s.ok()) {
      return ToGrpc(s);
    }
  }
  pb::Job stored;
  *stored.mutable_spec() = job.spec();
  stored.set_experiment("experiments/" + experiment);
  stored.set_principal(caller.name);
  sub.principal = caller.name;
  sub.request_id = job.request_id();
  sub.request = Serialized(stored);
  sub.experiment = experiment;
  sub.config_json = ToJson(job.spec());
  sub.code_version = env->code_version;
  sub.executor = env->executor->name();
  ExecutableJob work;
  work.kind = sub.kind;
  work.body = std::move(prepared.body);
  work.resources = prepared.resources;
  work.label = prepared.label;
  work.planner_threads = prepared.planner_threads;
  Executor* executor = env->executor;
  StatusOr<JobRecord> created = env->runner->Submit(
      sub,
      [executor, work = std::move(work)](JobContext& ctx) { return executor->Execute(work, ctx); });
  if (!created.ok()) {
    return ToGrpc(created.status(), "job.request_id", {{"request_id", "job.request_id"}});
  }
  // A repeated request id returns the first job, whose spec is this one (the requests match).
  ToProto(*created, resp);
  *resp->mutable_spec() = job.spec();
  return grpc::Status::OK;
}

std::unique_ptr<grpc::Service> NewJobService(ServiceEnv* env) {
  return std::make_unique<JobServiceImpl>(env);
}

}  // namespace driftlab

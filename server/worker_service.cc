// WorkerService: the worker RPC of a cluster executor (proto/driftlab/v1, "Workers"). A call
// names its job and carries that job's worker token; the reports are applied to the job's
// JobContext as if its body ran here, in the order the worker sent them, each ReportWork once.
#include <google/protobuf/util/json_util.h>

#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

#include "server/api.h"
#include "server/services.h"
#include "server/slurm_executor.h"
#include "server/worker_wire.h"

namespace driftlab {
namespace {

// Threads that run posted work in order of arrival; the destructor runs what is still queued,
// then joins them.
class WorkQueue {
 public:
  explicit WorkQueue(int threads) {
    for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { Loop(); });
  }
  ~WorkQueue() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    cv_.notify_all();
    for (std::thread& t : threads_) t.join();
  }
  void Post(std::function<void()> work) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      queue_.push_back(std::move(work));
    }
    cv_.notify_one();
  }

 private:
  void Loop() {
    std::unique_lock<std::mutex> lock(mu_);
    for (;;) {
      cv_.wait(lock, [&] { return stop_ || !queue_.empty(); });
      if (queue_.empty()) return;
      std::function<void()> work = std::move(queue_.front());
      queue_.pop_front();
      lock.unlock();
      work();
      lock.lock();
    }
  }
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> queue_;
  bool stop_ = false;
  std::vector<std::thread> threads_;
};

// Reports applied at once at most. Each may wait for a store commit, and the store's writer
// commits what is queued together: more in flight, fewer commits.
constexpr int kApplyThreads = 16;

class WorkerServiceImpl final : public pb::WorkerService::CallbackService {
 public:
  explicit WorkerServiceImpl(ServiceEnv* env) : env_(env), apply_(kApplyThreads) {}

  grpc::ServerUnaryReactor* GetWorkerJob(grpc::CallbackServerContext* ctx,
                                         const pb::GetWorkerJobRequest* req,
                                         pb::WorkerJob* resp) override {
    auto* reactor = ctx->DefaultReactor();
    std::shared_ptr<WorkerAttempt> attempt;
    grpc::Status s = Find(*ctx, req->name(), &attempt);
    if (s.ok()) {
      // Contact: the worker's silence is counted from here (its set-up may take a while).
      std::lock_guard<std::mutex> lock(attempt->mu);
      attempt->last_report_unix_s = UnixNow();
    }
    if (s.ok()) s = Describe(*attempt, resp);
    reactor->Finish(s);
    return reactor;
  }

  grpc::ServerUnaryReactor* ReportWork(grpc::CallbackServerContext* ctx,
                                       const pb::ReportWorkRequest* req,
                                       pb::ReportWorkResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    // Applying waits for store commits (result snapshots, plans, laps, checkpoints). gRPC runs
    // every service's callbacks on a few shared threads (two on a 2-core host): blocked there,
    // reports would hold up every other call of the server.
    apply_.Post([this, ctx, req, resp, reactor] {
      std::shared_ptr<WorkerAttempt> attempt;
      grpc::Status s = Find(*ctx, req->name(), &attempt);
      if (s.ok()) s = Apply(*req, attempt.get(), resp);
      reactor->Finish(s);
    });
    return reactor;
  }

 private:
  // The attempt the call's token opens. UNAVAILABLE while the server drains or has not yet
  // re-attached to a job that still runs (the worker retries); FAILED_PRECONDITION once the
  // job has ended (the worker stops).
  grpc::Status Find(const grpc::CallbackServerContext& ctx, const std::string& name,
                    std::shared_ptr<WorkerAttempt>* out) {
    if (env_->draining) return {grpc::StatusCode::UNAVAILABLE, "the server is shutting down"};
    if (!env_->workers) {
      return {grpc::StatusCode::FAILED_PRECONDITION,
              "this server runs jobs in its own threads (--executor local); it has no workers"};
    }
    StatusOr<int64_t> id = ParseId(name, "jobs", "name");
    if (!id.ok()) return ToGrpc(id.status());
    const std::string token = BearerToken(ctx);
    if (token.empty()) {
      return {grpc::StatusCode::UNAUTHENTICATED,
              "a worker call needs its job's worker token (authorization: Bearer TOKEN)"};
    }
    *out = env_->workers->Find(*id, token);
    if (*out) return grpc::Status::OK;
    StatusOr<JobRecord> job = env_->runner->Get(*id);
    if (job.ok() && JobStateEnded(job->state)) {
      return {grpc::StatusCode::FAILED_PRECONDITION,
              name + " has ended (" + JobStateName(job->state) + "); stop"};
    }
    if (job.ok() && job->remote() && !job->worker_token_sha256.empty() &&
        ConstantTimeEquals(Sha256Hex(token), job->worker_token_sha256)) {
      return {grpc::StatusCode::UNAVAILABLE, name + " is not attached yet; retry"};
    }
    return {grpc::StatusCode::PERMISSION_DENIED,
            "the token is not " + name + "'s worker token (or not its current attempt's)"};
  }

  grpc::Status Describe(WorkerAttempt& attempt, pb::WorkerJob* out) {
    StatusOr<JobRecord> job = env_->runner->Get(attempt.job_id, /*with_request=*/true);
    if (!job.ok()) return ToGrpc(job.status());
    pb::Job stored;
    if (!stored.ParseFromString(job->request)) {
      return {grpc::StatusCode::INTERNAL,
              "jobs/" + std::to_string(job->id) + "'s stored request does not parse"};
    }
    ToProto(*job, out->mutable_job());
    *out->mutable_job()->mutable_spec() = stored.spec();
    out->set_run_id(job->run_id);
    out->set_runs_dir(env_->workers->runs_dir);
    out->set_planner_threads(env_->workers->planner_threads);
    out->set_heartbeat_s(env_->workers->heartbeat_s);
    // What the spec names: plans and runs, so that the worker prepares it as CreateJob did.
    std::vector<int64_t> plans, runs;
    const pb::JobSpec& spec = stored.spec();
    auto plan = [&](const std::string& n) {
      StatusOr<int64_t> id = ParseOptionalId(n, "plans", "reference_plan");
      if (id.ok() && *id != 0) plans.push_back(*id);
    };
    auto run = [&](const std::string& n) {
      StatusOr<int64_t> id = ParseOptionalId(n, "runs", "run");
      if (id.ok() && *id != 0) runs.push_back(*id);
    };
    if (spec.has_train()) {
      plan(spec.train().reference_plan());
      run(spec.train().resume_run());
      if (!spec.train().resume_run().empty()) {
        // A resumed run's own spec may name its reference plan.
        StatusOr<int64_t> id = ParseOptionalId(spec.train().resume_run(), "runs", "run");
        StatusOr<RunRecord> r = id.ok() ? env_->store->GetRun(*id) : id.status();
        pb::JobSpec original;
        if (r.ok() && google::protobuf::util::JsonStringToMessage(r->config_json, &original).ok()) {
          plan(original.train().reference_plan());
        }
      }
    }
    if (spec.has_evaluate()) {
      plan(spec.evaluate().reference_plan());
      run(spec.evaluate().policy_run());
    }
    for (int64_t id : plans) {
      StatusOr<PlanRecord> p = env_->store->GetPlan(id);
      if (p.ok()) ToWire(*p, out->add_plans());
    }
    for (int64_t id : runs) {
      StatusOr<RunRecord> r = env_->store->GetRun(id);
      if (!r.ok()) continue;
      StatusOr<CheckpointRecord> c = env_->store->LatestCheckpoint(id);
      ToWire(*r, c.ok() ? *c : CheckpointRecord(), out->add_runs());
    }
    return grpc::Status::OK;
  }

  grpc::Status Apply(const pb::ReportWorkRequest& req, WorkerAttempt* a,
                     pb::ReportWorkResponse* resp) {
    std::lock_guard<std::mutex> lock(a->mu);
    if (!a->ctx) return {grpc::StatusCode::UNAVAILABLE, req.name() + " is being detached; retry"};
    a->last_report_unix_s = UnixNow();
    if (req.sequence() <= a->applied_sequence) {
      // A retry of a call whose answer was lost: the same answer, applied once.
      if (req.sequence() == a->applied_sequence) resp->ParseFromString(a->last_response);
      resp->set_stop(a->stop);
      return grpc::Status::OK;
    }
    JobContext& ctx = *a->ctx;
    // A store that refuses a record ends the job with the store's error (FAILED), and the
    // worker stops: its work can no longer be kept.
    auto store_failed = [&](const Status& s) {
      a->finished = true;
      a->final_status =
          Status(s.code() == StatusCode::kCancelled ? StatusCode::kInternal : s.code(),
                 "the store refused the worker's report: " + s.message());
      a->stop = true;
      a->cv.notify_all();
      return ToGrpc(a->final_status);
    };
    // A result is a snapshot that replaces the one before, and the runner commits each one
    // before going on: apply only the call's last (a training worker's holds one per episode).
    int last_result = -1;
    for (int i = 0; i < req.reports_size(); ++i) {
      if (req.reports(i).has_result()) last_result = i;
    }
    for (int i = 0; i < req.reports_size(); ++i) {
      const pb::WorkerReport& r = req.reports(i);
      switch (r.report_case()) {
        case pb::WorkerReport::kProgress:
          ctx.Progress(r.progress().fraction(), r.progress().text());
          break;
        case pb::WorkerReport::kMetrics: {
          std::vector<MetricPoint> points;
          points.reserve(r.metrics().metrics_size());
          for (const pb::Metric& m : r.metrics().metrics()) {
            points.push_back({m.key(), m.step(), m.value(), m.wall_time_s()});
          }
          ctx.Metrics(std::move(points));
          break;
        }
        case pb::WorkerReport::kResult:
          if (i == last_result) ctx.SetResult([&](JobRecord& j) { ApplyResult(r.result(), &j); });
          break;
        case pb::WorkerReport::kSummary:
          ctx.Summary(r.summary());
          break;
        case pb::WorkerReport::kPlan: {
          PlanRecord p = FromWire(r.plan());
          p.id = 0;
          p.run_id = ctx.run_id();
          p.created_unix_s = UnixNow();
          StatusOr<int64_t> id = ctx.store().PutPlan(p);
          if (!id.ok()) return store_failed(id.status());
          resp->add_created_ids(*id);
          break;
        }
        case pb::WorkerReport::kLap: {
          LapRecord l = FromWire(r.lap());
          l.run_id = ctx.run_id();
          l.created_unix_s = UnixNow();
          StatusOr<int64_t> id = ctx.store().PutLap(l);
          if (!id.ok()) return store_failed(id.status());
          resp->add_created_ids(*id);
          break;
        }
        case pb::WorkerReport::kCheckpoint:
          if (Status s = ctx.store().PutCheckpoint(ctx.run_id(), r.checkpoint().episode(),
                                                   r.checkpoint().path());
              !s.ok()) {
            return store_failed(s);
          }
          break;
        default:
          return {grpc::StatusCode::INVALID_ARGUMENT, "reports: an empty report"};
      }
    }
    if (req.has_finished()) {
      Status st(FromGrpcCode(req.finished().code()), req.finished().message());
      if (st.code() == StatusCode::kCancelled && !a->stop) {
        // Stopped by a signal nobody here sent: scancel from outside, the time limit, preemption.
        st = Status::Aborted("the worker was stopped from outside driftlab (" + st.message() +
                             "): scancel by hand, the time limit or preemption");
      }
      a->finished = true;
      a->final_status = st;
      a->cv.notify_all();
    }
    a->applied_sequence = req.sequence();
    resp->set_stop(false);
    a->last_response = resp->SerializeAsString();
    resp->set_stop(a->stop);
    a->cv.notify_all();
    return grpc::Status::OK;
  }

  ServiceEnv* env_;
  WorkQueue apply_;  // Last: destroyed first, it runs the queued reports while env_ is valid.
};

}  // namespace

std::unique_ptr<grpc::Service> NewWorkerService(ServiceEnv* env) {
  return std::make_unique<WorkerServiceImpl>(env);
}

}  // namespace driftlab

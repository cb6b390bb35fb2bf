// `driftlabd worker --server ADDR --job ID`: one job of a cluster executor, run on a node. It
// fetches the job's spec (WorkerService.GetWorkerJob), prepares it as CreateJob did, runs the
// same body as a local job, and sends what the body reports back (ReportWork) in order, with a
// heartbeat at least every heartbeat_s. The server stores everything; the worker writes only
// checkpoints, into the shared directory. SIGTERM (scancel) stops the body at its next check
// (a train job checkpoints first); a server that is away is retried for --server-wait seconds,
// the reports kept meanwhile.
#include <grpcpp/grpcpp.h>

#include <chrono>
#include <condition_variable>
#include <csignal>
#include <fstream>
#include <iostream>
#include <mutex>
#include <thread>

#include "server/api.h"
#include "server/commands.h"
#include "server/executor.h"
#include "server/job_specs.h"
#include "server/signals.h"
#include "server/worker_wire.h"

namespace driftlab {
namespace {

constexpr const char* kWorkerUsage =
    "usage: driftlabd worker --server HOST:PORT --job ID [--token-file FILE] [--ca FILE]\n"
    "       [--tls-server-name NAME] [--server-wait S]\n"
    "Runs one job of a server's cluster executor (docs/cluster.md); the executor's batch script\n"
    "starts it. The job's worker token comes from --token-file or DRIFTLAB_WORKER_TOKEN.\n"
    "  --ca               PEM CA of the server's certificate: connect with TLS\n"
    "  --server-wait      600 s: how long to retry a server that does not answer\n"
    "exit 0 when the job succeeded, 1 when it failed, 2 on a usage error, 3 when it was\n"
    "cancelled, 4 when the server could not be reached or refused the worker\n";

// The server is away: a restart (its shutdown cancels calls in flight) or a network break. The
// worker never cancels a call itself. (RESOURCE_EXHAUSTED is a message over the size limit
// here, which no retry mends.)
bool Retryable(grpc::StatusCode c) {
  return c == grpc::StatusCode::UNAVAILABLE || c == grpc::StatusCode::DEADLINE_EXCEEDED ||
         c == grpc::StatusCode::CANCELLED;
}

class WorkerClient {
 public:
  WorkerClient(std::shared_ptr<grpc::Channel> channel, std::string token, double wait_s,
               std::ostream& log)
      : stub_(pb::WorkerService::NewStub(channel)),
        token_(std::move(token)),
        wait_s_(wait_s),
        log_(log) {}

  template <typename Call>
  grpc::Status Retrying(const char* what, Call call) {
    double first_failure = 0, backoff = 0.2;
    for (;;) {
      grpc::ClientContext ctx;
      ctx.AddMetadata("authorization", "Bearer " + token_);
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
      const grpc::Status s = call(&ctx);
      if (s.ok() || !Retryable(s.error_code())) {
        if (first_failure > 0 && s.ok()) {
          log_ << "driftlabd worker: the server answers again (after "
               << FormatNumber(std::round(UnixNow() - first_failure)) << " s)" << std::endl;
        }
        return s;
      }
      const double now = UnixNow();
      if (first_failure == 0) {
        first_failure = now;
        log_ << "driftlabd worker: " << what << ": " << s.error_message() << "; retrying for up to "
             << FormatNumber(wait_s_) << " s" << std::endl;
      }
      if (now - first_failure > wait_s_) return s;
      std::this_thread::sleep_for(std::chrono::duration<double>(backoff));
      backoff = std::min(2.0, backoff * 2);
    }
  }

  grpc::Status GetJob(const std::string& name, pb::WorkerJob* out) {
    pb::GetWorkerJobRequest req;
    req.set_name(name);
    return Retrying("GetWorkerJob",
                    [&](grpc::ClientContext* c) { return stub_->GetWorkerJob(c, req, out); });
  }
  grpc::Status Report(const pb::ReportWorkRequest& req, pb::ReportWorkResponse* out) {
    return Retrying("ReportWork",
                    [&](grpc::ClientContext* c) { return stub_->ReportWork(c, req, out); });
  }

 private:
  std::unique_ptr<pb::WorkerService::Stub> stub_;
  std::string token_;
  double wait_s_;
  std::ostream& log_;
};

// The body's reports, queued in order and sent in batches: at once for a plan or lap (whose
// id the body needs) and at the end, else every half second, after 2000 metric rows, and at
// least every heartbeat_s (an empty report: the heartbeat).
class Reporter final : public JobSink {
 public:
  Reporter(WorkerClient* client, std::string name, double heartbeat_s, std::atomic<bool>* cancel)
      : client_(client), name_(std::move(name)), heartbeat_s_(heartbeat_s), cancel_(cancel) {}
  ~Reporter() override { StopHeartbeat(); }

  void StartHeartbeat(const std::atomic<bool>* signalled) {
    thread_ = std::thread([this, signalled] {
      std::unique_lock<std::mutex> lock(mu_);
      while (!stop_) {
        cv_.wait_for(lock, std::chrono::milliseconds(100));
        if (stop_) break;
        if (signalled->load() && !cancel_->load()) {
          stopped_by_signal_ = true;
          cancel_->store(true);
        }
        const double now = UnixNow();
        const bool due = (!pending_.empty() && now - last_send_ >= 0.5) ||
                         now - last_send_ >= std::min(heartbeat_s_, 5.0);
        if (!due) continue;
        lock.unlock();
        (void)Send(nullptr, false, Status::Ok(), nullptr);
        lock.lock();
      }
    });
  }
  void StopHeartbeat() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    cv_.notify_all();
    if (thread_.joinable()) thread_.join();
  }

  void Progress(double fraction, const std::string& text) override {
    std::lock_guard<std::mutex> lock(mu_);
    if (!pending_.empty() && pending_.back().has_progress()) pending_.pop_back();
    pb::WorkerReport r;
    r.mutable_progress()->set_fraction(fraction);
    r.mutable_progress()->set_text(text);
    pending_.push_back(std::move(r));
  }
  void Summary(const std::string& text) override {
    std::lock_guard<std::mutex> lock(mu_);
    pb::WorkerReport r;
    r.set_summary(text);
    pending_.push_back(std::move(r));
  }
  void Metrics(std::vector<MetricPoint> points) override {
    if (points.empty()) return;
    bool flush = false;
    {
      std::lock_guard<std::mutex> lock(mu_);
      pb::WorkerReport r;
      for (const MetricPoint& p : points) {
        pb::Metric* m = r.mutable_metrics()->add_metrics();
        m->set_key(p.key);
        m->set_step(p.step);
        m->set_value(p.value);
        m->set_wall_time_s(p.wall_time_s);
      }
      pending_.push_back(std::move(r));
      pending_rows_ += points.size();
      flush = pending_rows_ >= 2000;
    }
    if (flush) (void)Send(nullptr, false, Status::Ok(), nullptr);
  }
  void SetResult(const std::function<void(JobRecord&)>& update) override {
    std::lock_guard<std::mutex> lock(mu_);
    update(result_);
    if (!pending_.empty() && pending_.back().has_result()) pending_.pop_back();
    pb::WorkerReport r;
    ResultToWire(result_, r.mutable_result());
    pending_.push_back(std::move(r));
  }

  // A plan or lap, stored by the server now: its id.
  StatusOr<int64_t> Create(pb::WorkerReport report) {
    std::vector<int64_t> ids;
    if (Status s = Send(&report, false, Status::Ok(), &ids); !s.ok()) return s;
    if (ids.size() != 1) return Status::Internal("the server returned no id for the record");
    return ids.front();
  }
  Status Add(pb::WorkerReport report) {
    std::lock_guard<std::mutex> lock(mu_);
    pending_.push_back(std::move(report));
    return Status::Ok();
  }
  Status Flush() { return Send(nullptr, false, Status::Ok(), nullptr); }
  // The last report: everything pending and how the body ended.
  Status Finish(const Status& end) { return Send(nullptr, true, end, nullptr); }

  bool stopped_by_signal() const { return stopped_by_signal_; }
  // Why the server refused the worker (the job ended, the token is no longer valid), if it did.
  Status refused() const {
    std::lock_guard<std::mutex> lock(mu_);
    return refused_;
  }

 private:
  Status Send(const pb::WorkerReport* extra, bool finished, const Status& end,
              std::vector<int64_t>* created) {
    std::lock_guard<std::mutex> send_lock(send_mu_);  // One call at a time, in order.
    pb::ReportWorkRequest req;
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!refused_.ok()) return refused_;
      req.set_name(name_);
      req.set_sequence(++sequence_);
      for (pb::WorkerReport& r : pending_) *req.add_reports() = std::move(r);
      pending_.clear();
      pending_rows_ = 0;
      last_send_ = UnixNow();
    }
    if (extra) *req.add_reports() = *extra;
    if (finished) {
      req.mutable_finished()->set_code(static_cast<int>(GrpcCode(end.code())));
      req.mutable_finished()->set_message(end.message());
    }
    pb::ReportWorkResponse resp;
    const grpc::Status s = client_->Report(req, &resp);
    if (!s.ok()) {
      const Status e(FromGrpcCode(static_cast<int>(s.error_code())),
                     "the server refused the report: " + s.error_message());
      std::lock_guard<std::mutex> lock(mu_);
      refused_ = e;
      cancel_->store(true);  // Nothing more can reach the store: stop.
      return e;
    }
    if (resp.stop()) cancel_->store(true);
    if (created) created->assign(resp.created_ids().begin(), resp.created_ids().end());
    return Status::Ok();
  }

  WorkerClient* client_;
  std::string name_;
  double heartbeat_s_;
  std::atomic<bool>* cancel_;
  mutable std::mutex mu_;
  std::mutex send_mu_;
  std::condition_variable cv_;
  std::vector<pb::WorkerReport> pending_;
  size_t pending_rows_ = 0;
  JobRecord result_;
  int64_t sequence_ = 0;
  double last_send_ = 0;
  bool stop_ = false;
  std::atomic<bool> stopped_by_signal_{false};
  Status refused_;
  std::thread thread_;
};

// The store as a worker sees it: the plans and runs its spec names (fetched with the job), and
// writes that go to the server as reports. Anything else is not a worker's business.
class WorkerStore final : public Store {
 public:
  WorkerStore(const pb::WorkerJob& job, Reporter* reporter, std::string where)
      : reporter_(reporter), where_(std::move(where)) {
    for (const pb::WorkerPlan& p : job.plans()) plans_[p.id()] = FromWire(p);
    for (const pb::WorkerRun& r : job.runs()) runs_[r.id()] = r;
  }

  StatusOr<int64_t> CreateRun(const RunRecord&) override { return No("CreateRun"); }
  Status UpdateRun(const RunRecord&) override { return No("UpdateRun"); }
  StatusOr<RunRecord> GetRun(int64_t id) override {
    auto it = runs_.find(id);
    if (it == runs_.end())
      return Status::NotFound("runs/" + std::to_string(id) + " is not this job's");
    const pb::WorkerRun& w = it->second;
    RunRecord r;
    r.id = w.id();
    r.kind = static_cast<JobKind>(static_cast<int>(w.kind()));
    r.state = static_cast<JobState>(static_cast<int>(w.state()));
    r.job_id = w.job_id();
    r.config_json = w.config_json();
    for (const auto& [k, v] : w.params()) r.params[k] = v;
    return r;
  }
  StatusOr<std::vector<RunRecord>> ListRuns(const RunFilter&) override { return No("ListRuns"); }
  StatusOr<std::vector<ExperimentRecord>> ListExperiments(int, const std::string&) override {
    return No("ListExperiments");
  }
  void AppendMetrics(int64_t, std::vector<MetricPoint> points) override {
    reporter_->Metrics(std::move(points));
  }
  StatusOr<std::vector<MetricPoint>> GetMetrics(int64_t, const std::string&) override {
    return No("GetMetrics");
  }
  Status PutJob(const JobRecord&) override { return No("PutJob"); }
  StatusOr<JobRecord> GetJob(int64_t, bool) override { return No("GetJob"); }
  StatusOr<std::optional<JobRecord>> FindJobByRequestId(const std::string&,
                                                        const std::string&) override {
    return No("FindJobByRequestId");
  }
  StatusOr<std::vector<JobRecord>> ListJobs(const JobFilter&) override { return No("ListJobs"); }
  StatusOr<int> MarkUnfinishedJobsInterrupted(double, bool) override { return No("Mark"); }
  StatusOr<std::vector<JobRecord>> ListUnfinishedRemoteJobs() override { return No("List"); }
  Status DropMetricsAfterLatestCheckpoint(int64_t) override { return No("DropMetrics"); }
  StatusOr<int64_t> MaxJobNumber() override { return No("MaxJobNumber"); }
  StatusOr<int64_t> PutPlan(const PlanRecord& plan) override {
    pb::WorkerReport r;
    ToWire(plan, r.mutable_plan());
    return reporter_->Create(std::move(r));
  }
  StatusOr<PlanRecord> GetPlan(int64_t id) override {
    auto it = plans_.find(id);
    if (it == plans_.end()) {
      return Status::NotFound("plans/" + std::to_string(id) + " is not this job's");
    }
    return it->second;
  }
  StatusOr<std::vector<PlanRecord>> ListPlans(const PlanFilter&) override {
    return No("ListPlans");
  }
  StatusOr<int64_t> PutLap(const LapRecord& lap) override {
    pb::WorkerReport r;
    ToWire(lap, r.mutable_lap());
    return reporter_->Create(std::move(r));
  }
  StatusOr<LapRecord> GetLap(int64_t) override { return No("GetLap"); }
  StatusOr<std::vector<LapRecord>> ListLaps(const LapFilter&) override { return No("ListLaps"); }
  Status PutCheckpoint(int64_t, int episode, const std::string& path) override {
    pb::WorkerReport r;
    r.mutable_checkpoint()->set_episode(episode);
    r.mutable_checkpoint()->set_path(path);
    if (Status s = reporter_->Add(std::move(r)); !s.ok()) return s;
    return reporter_->Flush();  // A checkpoint is worth sending now.
  }
  StatusOr<CheckpointRecord> LatestCheckpoint(int64_t run_id) override {
    auto it = runs_.find(run_id);
    if (it == runs_.end() || it->second.checkpoint_path().empty()) {
      return Status::NotFound("runs/" + std::to_string(run_id) + " has no checkpoint");
    }
    return CheckpointRecord{it->second.checkpoint_path(), it->second.checkpoint_episode()};
  }
  Status Flush() override { return reporter_->Flush(); }
  StatusOr<std::string> IntegrityCheck() override { return std::string("ok"); }
  std::string location() const override { return where_; }

 private:
  Status No(const char* what) const {
    return Status::FailedPrecondition(std::string("a worker does not ") + what +
                                      " (only its job's reports reach the store)");
  }
  Reporter* reporter_;
  std::string where_;
  std::map<int64_t, PlanRecord> plans_;
  std::map<int64_t, pb::WorkerRun> runs_;
};

std::string ReadToken(const std::string& file, std::string* error) {
  if (file.empty()) {
    const char* env = std::getenv("DRIFTLAB_WORKER_TOKEN");
    if (env && *env) return env;
    *error = "give --token-file FILE (or DRIFTLAB_WORKER_TOKEN)";
    return "";
  }
  std::ifstream in(file);
  std::string token;
  if (!in || !(in >> token) || token.empty()) {
    *error = "--token-file " + file + ": cannot read a token";
    return "";
  }
  return token;
}

}  // namespace

int RunWorkerCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err) {
  std::string server, token_file, ca_file, server_name;
  int64_t job_id = 0;
  double wait_s = 600;
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has = i + 1 < args.size();
    if (a == "--help" || a == "-h") {
      out << kWorkerUsage;
      return 0;
    } else if (a == "--server" && has) {
      server = args[++i];
    } else if (a == "--job" && has) {
      char* end = nullptr;
      job_id = std::strtoll(args[++i].c_str(), &end, 10);
      if (*end != '\0' || job_id < 1) {
        err << "driftlabd worker: --job needs a job number (5), not '" << args[i] << "'\n";
        return 2;
      }
    } else if (a == "--token-file" && has) {
      token_file = args[++i];
    } else if (a == "--ca" && has) {
      ca_file = args[++i];
    } else if (a == "--tls-server-name" && has) {
      server_name = args[++i];
    } else if (a == "--server-wait" && has) {
      wait_s = std::strtod(args[++i].c_str(), nullptr);
      if (!(wait_s >= 0 && wait_s <= 86400)) {
        err << "driftlabd worker: --server-wait needs seconds in [0, 86400]\n";
        return 2;
      }
    } else {
      err << "driftlabd worker: unknown or incomplete argument '" << a << "'\n" << kWorkerUsage;
      return 2;
    }
  }
  if (server.empty() || job_id == 0) {
    err << "driftlabd worker: give --server HOST:PORT and --job ID\n" << kWorkerUsage;
    return 2;
  }
  std::string error;
  const std::string token = ReadToken(token_file, &error);
  if (token.empty()) {
    err << "driftlabd worker: " << error << "\n";
    return 2;
  }
  std::shared_ptr<grpc::ChannelCredentials> creds = grpc::InsecureChannelCredentials();
  grpc::ChannelArguments channel_args;
  channel_args.SetMaxReceiveMessageSize(64 << 20);
  channel_args.SetMaxSendMessageSize(64 << 20);
  // A restarted server re-attaches to its jobs and then wants each worker's report within
  // --worker-timeout. gRPC's own reconnect backoff (1 s, x1.6 a try, up to 120 s) would keep a
  // worker away long after the server is back: try the connection every second at most.
  channel_args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 200);
  channel_args.SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, 200);
  channel_args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 1000);
  if (!ca_file.empty()) {
    std::ifstream in(ca_file);
    std::string pem((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (pem.empty()) {
      err << "driftlabd worker: --ca " << ca_file << ": cannot read\n";
      return 2;
    }
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = pem;
    creds = grpc::SslCredentials(ssl);
    if (!server_name.empty()) channel_args.SetSslTargetNameOverride(server_name);
  }
  WorkerClient client(grpc::CreateCustomChannel(server, creds, channel_args), token, wait_s, err);
  const std::string name = "jobs/" + std::to_string(job_id);
  pb::WorkerJob job;
  if (grpc::Status s = client.GetJob(name, &job); !s.ok()) {
    err << "driftlabd worker: " << name << " from " << server << ": " << s.error_message() << "\n";
    return 4;
  }
  err << "driftlabd worker: " << name << " (" << JobKindName(FromProto(job.job().kind()))
      << ", run " << job.run_id() << ") on " << HostName() << ", reporting to " << server
      << std::endl;
  std::atomic<bool> cancel{false};
  const std::atomic<bool>* signalled = InstallCancelOnSignal();
  std::signal(SIGPIPE, SIG_IGN);
  Reporter reporter(&client, name, job.heartbeat_s() > 0 ? job.heartbeat_s() : 5.0, &cancel);
  WorkerStore store(job, &reporter, "the store of " + server + " (as a worker of " + name + ")");
  JobSpecEnv env;
  env.store = &store;
  env.planner_threads = std::max(1, job.planner_threads());
  env.runs_dir = job.runs_dir();
  env.job_id = job_id;
  PreparedJob prepared;
  Status end;
  reporter.StartHeartbeat(signalled);  // From here: preparing may take a while.
  if (grpc::Status s = PrepareJobSpec(job.job().spec(), env, &prepared); !s.ok()) {
    end = Status(FromGrpcCode(static_cast<int>(s.error_code())),
                 "the worker on " + HostName() + " cannot prepare the job: " + s.error_message());
  } else {
    JobContext ctx(&reporter, &store, &cancel, job_id, job.run_id(), UnixNow());
    try {
      end = prepared.body(ctx);
    } catch (const std::exception& e) {
      end = Status::Internal(std::string("the job failed with an exception: ") + e.what());
    }
    if (signalled->load() && end.code() == StatusCode::kCancelled) {
      end = Status::Cancelled("the worker got SIGTERM or SIGINT");
    }
  }
  reporter.StopHeartbeat();
  if (Status refused = reporter.refused(); !refused.ok()) {
    err << "driftlabd worker: " << refused.message() << "\n";
    return 4;
  }
  if (Status s = reporter.Finish(end); !s.ok()) {
    err << "driftlabd worker: could not report the end (" << StatusCodeName(end.code()) << " "
        << end.message() << "): " << s.message() << "\n";
    return 4;
  }
  err << "driftlabd worker: " << name << " ended: "
      << (end.ok() ? "OK" : std::string(StatusCodeName(end.code())) + " " + end.message())
      << std::endl;
  if (end.ok()) return 0;
  return end.code() == StatusCode::kCancelled ? 3 : 1;
}

}  // namespace driftlab

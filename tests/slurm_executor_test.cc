// The Slurm executor end to end, with Slurm stood in for: an in-process server with
// `--executor slurm` whose sbatch runs the batch script as a child process here (so every job
// really runs `driftlabd worker`, over the worker RPC), squeue reports that child's state, and
// scancel signals it. What Slurm itself adds (a cluster, its states) is tested against a real
// one-node cluster in tests/slurm_cluster_test.sh; this covers what the executor decides: a
// worker that dies or goes silent, cancel, a server restart, resume, and the worker tokens.
#include "server/slurm_executor.h"

#include <fcntl.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <thread>

#include "driftlab/v1/driftlab.grpc.pb.h"
#include "server/auth.h"
#include "server/service.h"
#include "server/sqlite_store.h"

namespace driftlab {
namespace {

namespace pb = ::driftlab::v1;
using Clock = std::chrono::steady_clock;

// sbatch, squeue and scancel, with each batch job a child process of this test.
class FakeSlurm {
 public:
  ~FakeSlurm() {
    std::lock_guard<std::mutex> lock(mu_);
    for (auto& [id, j] : jobs_) {
      if (!j.ended && j.pid > 0) {
        kill(j.pid, SIGKILL);
        waitpid(j.pid, nullptr, 0);
      }
    }
  }
  // false: sbatch "accepts" jobs but nothing runs them (squeue says RUNNING forever).
  bool run_scripts = true;

  StatusOr<std::string> Submit(const std::vector<std::string>& args, const std::string& script) {
    std::lock_guard<std::mutex> lock(mu_);
    const std::string id = std::to_string(next_++);
    Job j;
    j.args = args;
    j.script = script;
    std::string out;
    for (const std::string& a : args) {
      if (a.rfind("--output=", 0) == 0) out = a.substr(9);
    }
    const size_t p = out.find("%j");
    if (p != std::string::npos) out.replace(p, 2, id);
    if (run_scripts) {
      j.pid = fork();
      if (j.pid == 0) {
        setpgid(0, 0);
        const int fd = open(out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
        if (fd >= 0) {
          dup2(fd, 1);
          dup2(fd, 2);
        }
        execl("/bin/sh", "sh", "-c", script.c_str(), static_cast<char*>(nullptr));
        _exit(127);
      }
    }
    jobs_[id] = j;
    return id;
  }
  Status Cancel(const std::string& id) {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = jobs_.find(id);
    if (it == jobs_.end()) return Status::NotFound("no job " + id);
    it->second.cancelled = true;
    if (it->second.pid > 0 && !it->second.ended) kill(it->second.pid, SIGTERM);
    if (it->second.pid <= 0) it->second.ended = true;
    ++cancels_;
    return Status::Ok();
  }
  StatusOr<std::map<std::string, SlurmCommands::JobInfo>> Query(
      const std::vector<std::string>& ids) {
    std::lock_guard<std::mutex> lock(mu_);
    ++queries_;
    std::map<std::string, SlurmCommands::JobInfo> out;
    for (const std::string& id : ids) {
      auto it = jobs_.find(id);
      if (it == jobs_.end()) continue;
      Job& j = it->second;
      if (!j.ended && j.pid > 0) {
        int status = 0;
        if (waitpid(j.pid, &status, WNOHANG) == j.pid) {
          j.ended = true;
          j.exit_ok = WIFEXITED(status) && WEXITSTATUS(status) == 0;
        }
      }
      SlurmCommands::JobInfo info;
      info.node = "fake-node";
      info.state = !j.ended      ? "RUNNING"
                   : j.cancelled ? "CANCELLED"
                   : j.exit_ok   ? "COMPLETED"
                                 : "FAILED";
      out[id] = info;
    }
    return out;
  }
  // Kills a batch job's process as a node failure would (SIGKILL).
  void Kill(const std::string& id) {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = jobs_.find(id);
    if (it != jobs_.end() && it->second.pid > 0) kill(-it->second.pid, SIGKILL);
  }
  std::vector<std::string> Args(const std::string& id) {
    std::lock_guard<std::mutex> lock(mu_);
    return jobs_[id].args;
  }
  int cancels() {
    std::lock_guard<std::mutex> lock(mu_);
    return cancels_;
  }

 private:
  struct Job {
    std::vector<std::string> args;
    std::string script;
    pid_t pid = -1;
    bool ended = false, cancelled = false, exit_ok = false;
  };
  std::mutex mu_;
  std::map<std::string, Job> jobs_;
  int next_ = 100, cancels_ = 0, queries_ = 0;
};

// The executor's view of FakeSlurm (which outlives servers: a restart keeps the cluster).
class FakeCommands final : public SlurmCommands {
 public:
  explicit FakeCommands(std::shared_ptr<FakeSlurm> s) : s_(std::move(s)) {}
  StatusOr<std::string> Submit(const std::vector<std::string>& a, const std::string& b) override {
    return s_->Submit(a, b);
  }
  Status Cancel(const std::string& id) override { return s_->Cancel(id); }
  StatusOr<std::map<std::string, JobInfo>> Query(const std::vector<std::string>& ids) override {
    return s_->Query(ids);
  }

 private:
  std::shared_ptr<FakeSlurm> s_;
};

int FreePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a = {};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t len = sizeof a;
  getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  close(fd);
  return ntohs(a.sin_port);
}

class SlurmExecutorTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("driftlab_slurm_executor_" + std::to_string(getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
    slurm_ = std::make_shared<FakeSlurm>();
    port_ = FreePort();
  }
  void TearDown() override {
    StopServer();
    slurm_.reset();
    std::filesystem::remove_all(dir_);
  }

  void StartServer(double heartbeat_timeout_s = 20, bool tls = false) {
    StatusOr<std::unique_ptr<SqliteStore>> store = SqliteStore::Open((dir_ / "d.db").string());
    ASSERT_TRUE(store.ok()) << store.status().ToString();
    store_ = std::move(store).value();
    ServerOptions o;
    o.listen = "127.0.0.1:" + std::to_string(port_);
    o.data_dir = dir_.string();
    o.executor = "slurm";
    o.jobs.workers = 16;
    o.slurm.advertise = o.listen;
    o.slurm.shared_dir = (dir_ / "shared").string();
    o.slurm.worker_command = std::string(DRIFTLAB_BIN_DIR) + "/driftlabd";
    o.slurm.poll_s = 0.1;
    o.slurm.heartbeat_s = 0.5;
    o.slurm.heartbeat_timeout_s = heartbeat_timeout_s;
    o.slurm.end_grace_s = 1.0;
    std::shared_ptr<grpc::ChannelCredentials> creds = grpc::InsecureChannelCredentials();
    if (tls) {
      // TLS and tokens, as an exposed server has: the workers verify it with the CA and
      // authenticate with their job's token; users with theirs.
      const std::filesystem::path certs = dir_ / "certs";
      ASSERT_EQ(std::system((std::string(DRIFTLAB_SOURCE_DIR) + "/tests/tls/make_test_certs.sh " +
                             certs.string())
                                .c_str()),
                0);
      o.tls_cert_file = (certs / "server.crt").string();
      o.tls_key_file = (certs / "server.key").string();
      o.slurm.worker_ca_file = (certs / "ca.crt").string();
      o.slurm.tls_server_name = "localhost";
      StatusOr<TokenTable> tokens = TokenTable::Parse("alice " + kUserToken + " run\n", "tokens");
      ASSERT_TRUE(tokens.ok());
      o.tokens = std::make_shared<const TokenTable>(std::move(tokens).value());
      std::ifstream in(certs / "ca.crt");
      grpc::SslCredentialsOptions ssl;
      ssl.pem_root_certs.assign(std::istreambuf_iterator<char>(in),
                                std::istreambuf_iterator<char>());
      creds = grpc::SslCredentials(ssl);
      token_ = kUserToken;
    }
    auto slurm = slurm_;
    o.slurm_commands = std::make_shared<std::function<std::unique_ptr<SlurmCommands>()>>(
        [slurm] { return std::make_unique<FakeCommands>(slurm); });
    StatusOr<std::unique_ptr<DriftlabServer>> server = DriftlabServer::Start(store_.get(), o);
    ASSERT_TRUE(server.ok()) << server.status().ToString();
    server_ = std::move(server).value();
    grpc::ChannelArguments args;
    if (tls) args.SetSslTargetNameOverride("localhost");
    channel_ = grpc::CreateCustomChannel(o.listen, creds, args);
    jobs_ = pb::JobService::NewStub(channel_);
    runs_ = pb::RunService::NewStub(channel_);
    workers_ = pb::WorkerService::NewStub(channel_);
  }
  void StopServer() {
    if (server_) server_->Shutdown(5.0);
    server_.reset();
    store_.reset();
  }

  pb::Job Create(const pb::JobSpec& spec) {
    pb::CreateJobRequest req;
    *req.mutable_job()->mutable_spec() = spec;
    grpc::ClientContext ctx;
    if (!token_.empty()) ctx.AddMetadata("authorization", "Bearer " + token_);
    pb::Job job;
    const grpc::Status s = jobs_->CreateJob(&ctx, req, &job);
    EXPECT_TRUE(s.ok()) << s.error_message();
    return job;
  }
  pb::Job Get(const std::string& name) {
    pb::GetJobRequest req;
    req.set_name(name);
    grpc::ClientContext ctx;
    if (!token_.empty()) ctx.AddMetadata("authorization", "Bearer " + token_);
    pb::Job job;
    EXPECT_TRUE(jobs_->GetJob(&ctx, req, &job).ok());
    return job;
  }
  // Polls the job until `done` holds or `timeout_s` passes; the last job seen.
  pb::Job WaitFor(const std::string& name, const std::function<bool(const pb::Job&)>& done,
                  double timeout_s = 120) {
    const auto end = Clock::now() + std::chrono::duration<double>(timeout_s);
    pb::Job j;
    while (Clock::now() < end) {
      j = Get(name);
      if (done(j)) return j;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    ADD_FAILURE() << name << " did not get there in " << timeout_s
                  << " s; last: " << j.ShortDebugString();
    return j;
  }
  static bool Ended(const pb::Job& j) {
    return j.state() >= pb::JOB_STATE_SUCCEEDED && j.state() <= pb::JOB_STATE_INTERRUPTED;
  }
  std::string Token(const std::string& job_name) {
    std::ifstream in(dir_ / "shared" / "jobs" / job_name.substr(5) / "worker-token");
    std::string t;
    in >> t;
    return t;
  }

  static pb::JobSpec PlanSpec() {
    pb::JobSpec s;
    s.mutable_plan()->mutable_track()->set_track("tracks/straight");
    s.mutable_plan()->set_ds_m(2.0);
    return s;
  }
  static pb::JobSpec TrainSpec(int episodes) {
    pb::JobSpec s;
    pb::TrainJobSpec* t = s.mutable_train();
    t->set_preset(pb::PRESET_CL_RL);  // Centreline references: no planning before training.
    t->mutable_track()->set_track("tracks/straight");
    t->set_episodes(episodes);
    t->set_stage2_episode(episodes);
    t->set_stage3_episode(episodes);
    t->set_checkpoint_every(2);
    return s;
  }

  const std::string kUserToken = "alice-token-0123456789abcdef";
  std::string token_;  // The user's, on a server with tokens.
  std::filesystem::path dir_;
  std::shared_ptr<FakeSlurm> slurm_;
  int port_ = 0;
  std::unique_ptr<SqliteStore> store_;
  std::unique_ptr<DriftlabServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<pb::JobService::Stub> jobs_;
  std::unique_ptr<pb::RunService::Stub> runs_;
  std::unique_ptr<pb::WorkerService::Stub> workers_;
};

TEST_F(SlurmExecutorTest, APlanJobRunsInABatchJobAndItsResultsReachTheStore) {
  StartServer();
  pb::JobSpec spec = PlanSpec();
  spec.mutable_resources()->set_memory_mib(3000);
  const pb::Job created = Create(spec);
  const pb::Job j = WaitFor(created.name(), Ended);
  ASSERT_EQ(j.state(), pb::JOB_STATE_SUCCEEDED) << j.ShortDebugString();
  EXPECT_EQ(j.execution().executor(), "slurm");
  EXPECT_EQ(j.execution().slurm_job_id(), "100");
  EXPECT_EQ(j.execution().node(), "fake-node");
  EXPECT_EQ(j.execution().attempt(), 1);
  EXPECT_TRUE(j.execution().has_last_heartbeat_time());
  ASSERT_TRUE(j.has_plan_result());
  // The worker's plan and lap are the server's rows, with the job's run.
  StatusOr<PlanRecord> plan = store_->GetPlan(std::atoll(j.plan_result().plan().c_str() + 6));
  ASSERT_TRUE(plan.ok()) << plan.status().ToString();
  EXPECT_EQ(plan->run_id, std::atoll(j.run().c_str() + 5));
  EXPECT_GT(plan->nodes.rows, 10);
  EXPECT_NEAR(plan->lap_time_s, j.plan_result().lap_time_s(), 1e-12);
  StatusOr<LapRecord> lap = store_->GetLap(std::atoll(j.plan_result().lap().c_str() + 5));
  ASSERT_TRUE(lap.ok());
  EXPECT_EQ(lap->method, "mlt-plan");
  EXPECT_FALSE(store_->GetMetrics(plan->run_id, "final_lap_time_s")->empty());
  // sbatch got the derived resources and the request's memory.
  const std::vector<std::string> args = slurm_->Args("100");
  auto has = [&](const std::string& a) {
    return std::find(args.begin(), args.end(), a) != args.end();
  };
  EXPECT_TRUE(has("--mem=3000M"));
  EXPECT_TRUE(has("--cpus-per-task=1"));
  EXPECT_TRUE(has("--time=120"));
  EXPECT_TRUE(has("--job-name=driftlab-1"));
  // The attempt is over: its token opens nothing, and its file is gone.
  EXPECT_FALSE(std::filesystem::exists(dir_ / "shared" / "jobs" / "1" / "worker-token"));
}

TEST_F(SlurmExecutorTest, WorkersReachATlsServerWithTokens) {
  StartServer(/*heartbeat_timeout_s=*/20, /*tls=*/true);
  const pb::Job j = WaitFor(Create(PlanSpec()).name(), Ended);
  EXPECT_EQ(j.state(), pb::JOB_STATE_SUCCEEDED) << j.ShortDebugString();
  EXPECT_EQ(j.principal(), "alice");
  EXPECT_TRUE(j.has_plan_result());
}

TEST_F(SlurmExecutorTest, TheWorkerServiceOpensOnlyWithTheJobsOwnToken) {
  slurm_->run_scripts = false;  // The jobs stay "running" with no worker.
  StartServer();
  const pb::Job a = Create(TrainSpec(50)), b = Create(TrainSpec(50));
  WaitFor(b.name(), [](const pb::Job& j) { return !j.execution().slurm_job_id().empty(); });
  auto get = [&](const std::string& name, const std::string& token) {
    grpc::ClientContext ctx;
    if (!token.empty()) ctx.AddMetadata("authorization", "Bearer " + token);
    pb::GetWorkerJobRequest req;
    req.set_name(name);
    pb::WorkerJob out;
    return workers_->GetWorkerJob(&ctx, req, &out);
  };
  EXPECT_EQ(get(a.name(), "").error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(get(a.name(), std::string(64, '0')).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(get(a.name(), Token(b.name())).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(get("jobs/x", Token(a.name())).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  const grpc::Status ok = get(a.name(), Token(a.name()));
  EXPECT_TRUE(ok.ok()) << ok.error_message();
  // A repeated report sequence is applied once.
  auto report = [&](int64_t seq) {
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer " + Token(a.name()));
    pb::ReportWorkRequest req;
    req.set_name(a.name());
    req.set_sequence(seq);
    pb::Metric* m = req.add_reports()->mutable_metrics()->add_metrics();
    m->set_key("probe");
    m->set_step(seq);
    m->set_value(1.0);
    pb::ReportWorkResponse resp;
    return workers_->ReportWork(&ctx, req, &resp);
  };
  ASSERT_TRUE(report(1).ok());
  ASSERT_TRUE(report(1).ok());
  ASSERT_TRUE(report(2).ok());
  store_->Flush();
  EXPECT_EQ(store_->GetMetrics(std::atoll(a.run().c_str() + 5), "probe")->size(), 2u);
}

TEST_F(SlurmExecutorTest, AWorkerKilledOnItsNodeMakesTheJobInterruptedAndResumeContinuesTheRun) {
  StartServer();
  const pb::Job created = Create(TrainSpec(100000));
  WaitFor(created.name(), [](const pb::Job& j) {
    return j.has_train_result() && j.train_result().checkpoint_episode() >= 2;
  });
  const pb::Job before = Get(created.name());
  slurm_->Kill(before.execution().slurm_job_id());
  const auto killed = Clock::now();
  const pb::Job j = WaitFor(created.name(), Ended, 30);
  EXPECT_EQ(j.state(), pb::JOB_STATE_INTERRUPTED);
  EXPECT_EQ(j.error().code(), static_cast<int>(grpc::StatusCode::ABORTED));
  EXPECT_NE(j.error().message().find("without its worker reporting the end"), std::string::npos)
      << j.error().message();
  EXPECT_LT(std::chrono::duration<double>(Clock::now() - killed).count(), 10.0);
  EXPECT_EQ(j.execution().slurm_state(), "FAILED");
  const int64_t run_id = std::atoll(j.run().c_str() + 5);
  StatusOr<CheckpointRecord> ckpt = store_->LatestCheckpoint(run_id);
  ASSERT_TRUE(ckpt.ok());
  const int64_t resumed_at = ckpt->episode;

  // The run continues in a new job (and batch job) from its checkpoint.
  pb::JobSpec resume;
  resume.mutable_train()->set_resume_run(j.run());
  resume.mutable_train()->set_episodes(static_cast<int>(resumed_at) + 3);
  const pb::Job again = Create(resume);
  EXPECT_EQ(again.run(), j.run());
  const pb::Job done = WaitFor(again.name(), Ended);
  ASSERT_EQ(done.state(), pb::JOB_STATE_SUCCEEDED) << done.ShortDebugString();
  EXPECT_EQ(done.train_result().episodes_done(), resumed_at + 3);
  StatusOr<RunRecord> run = store_->GetRun(run_id);
  ASSERT_TRUE(run.ok());
  EXPECT_EQ(run->state, JobState::kSucceeded);
  EXPECT_EQ(run->job_id, std::atoll(again.name().c_str() + 5));
  store_->Flush();
  // Episode metrics go on after the checkpoint's episode, in the same run.
  StatusOr<std::vector<MetricPoint>> returns = store_->GetMetrics(run_id, "episode_return");
  ASSERT_TRUE(returns.ok());
  // Once each: what the killed worker reported after its checkpoint was dropped at the resume.
  EXPECT_EQ(returns->size(), static_cast<size_t>(resumed_at + 3));
  for (size_t i = 0; i < returns->size(); ++i) {
    EXPECT_EQ((*returns)[i].step, static_cast<int64_t>(i)) << "resumed at " << resumed_at;
  }
  // A field that differs from the run's own is refused, naming it.
  pb::JobSpec wrong = resume;
  wrong.mutable_train()->set_preset(pb::PRESET_MLT_TGRL);
  pb::CreateJobRequest req;
  *req.mutable_job()->mutable_spec() = wrong;
  grpc::ClientContext ctx;
  pb::Job out;
  const grpc::Status refused = jobs_->CreateJob(&ctx, req, &out);
  EXPECT_EQ(refused.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(refused.error_message().find("job.spec.train.preset"), std::string::npos)
      << refused.error_message();
}

TEST_F(SlurmExecutorTest, ASilentWorkerIsLostAfterTheTimeoutAndItsBatchJobCancelled) {
  slurm_->run_scripts = false;  // Slurm says RUNNING; no worker ever reports.
  StartServer(/*heartbeat_timeout_s=*/1.5);
  const pb::Job created = Create(PlanSpec());
  const auto start = Clock::now();
  const pb::Job j = WaitFor(created.name(), Ended, 20);
  const double took = std::chrono::duration<double>(Clock::now() - start).count();
  EXPECT_EQ(j.state(), pb::JOB_STATE_INTERRUPTED);
  EXPECT_NE(j.error().message().find("no report from the worker"), std::string::npos)
      << j.error().message();
  EXPECT_GE(took, 1.4);
  EXPECT_LT(took, 6.0);
  EXPECT_EQ(slurm_->cancels(), 1);
}

TEST_F(SlurmExecutorTest, CancelIsScancelAndTheTrainJobKeepsItsCheckpoint) {
  StartServer();
  const pb::Job created = Create(TrainSpec(100000));
  WaitFor(created.name(), [](const pb::Job& j) {
    return j.has_train_result() && j.train_result().episodes_done() >= 1;
  });
  pb::CancelJobRequest req;
  req.set_name(created.name());
  grpc::ClientContext ctx;
  pb::Job out;
  ASSERT_TRUE(jobs_->CancelJob(&ctx, req, &out).ok());
  const pb::Job j = WaitFor(created.name(), Ended, 60);
  EXPECT_EQ(j.state(), pb::JOB_STATE_CANCELLED) << j.ShortDebugString();
  EXPECT_EQ(slurm_->cancels(), 1);
  // The job's result is its error now; the run keeps the checkpoint the worker wrote.
  pb::GetRunRequest get;
  get.set_name(j.run());
  grpc::ClientContext run_ctx;
  pb::Run run;
  ASSERT_TRUE(runs_->GetRun(&run_ctx, get, &run).ok());
  EXPECT_TRUE(run.has_checkpoint());
  EXPECT_GE(run.checkpoint_episode(), 1);
  EXPECT_TRUE(store_->LatestCheckpoint(std::atoll(j.run().c_str() + 5)).ok());
}

TEST_F(SlurmExecutorTest, ARestartedServerReattachesToTheBatchJobStillRunning) {
  StartServer();
  const pb::Job created = Create(TrainSpec(40));
  WaitFor(created.name(), [](const pb::Job& j) {
    return j.has_train_result() && j.train_result().episodes_done() >= 1;
  });
  StopServer();  // The batch job goes on; its worker retries its reports.
  {
    StatusOr<std::unique_ptr<SqliteStore>> s = SqliteStore::Open((dir_ / "d.db").string());
    ASSERT_TRUE(s.ok());
    StatusOr<JobRecord> stored = (*s)->GetJob(std::atoll(created.name().c_str() + 5));
    ASSERT_TRUE(stored.ok());
    EXPECT_EQ(stored->state, JobState::kRunning);  // Not interrupted: detached.
  }
  std::this_thread::sleep_for(std::chrono::seconds(1));
  StartServer();
  const pb::Job j = WaitFor(created.name(), Ended, 120);
  EXPECT_EQ(j.state(), pb::JOB_STATE_SUCCEEDED) << j.ShortDebugString();
  EXPECT_EQ(j.train_result().episodes_done(), 40);
  EXPECT_EQ(j.execution().attempt(), 1);  // The same batch job, not a new one.
  store_->Flush();
  StatusOr<std::vector<MetricPoint>> returns =
      store_->GetMetrics(std::atoll(j.run().c_str() + 5), "episode_return");
  ASSERT_TRUE(returns.ok());
  EXPECT_EQ(returns->size(), 40u);  // Every episode's metrics, none lost or doubled.
}

}  // namespace
}  // namespace driftlab

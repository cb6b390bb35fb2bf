// Server figures (docs/benchmarks.md): StepSession round trips over loopback gRPC from a C++
// client, one env per call and batched, unary and over one StreamSession stream; metric rows into
// SQLite; the worker RPC's ingest from many simulated Slurm workers.
#include <benchmark/benchmark.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <thread>

#include "driftlab/v1/driftlab.grpc.pb.h"
#include "server/auth.h"
#include "server/service.h"
#include "server/sqlite_store.h"

namespace driftlab {
namespace {

namespace pb = ::driftlab::v1;

std::string BenchDb(const char* tag) {
  const auto dir = std::filesystem::temp_directory_path() /
                   ("driftlab_bench_" + std::string(tag) + "_" + std::to_string(getpid()));
  std::filesystem::remove_all(dir);
  return (dir / "bench.db").string();
}

// A server on loopback over a fresh SQLite file, removed with it.
class BenchServer {
 public:
  explicit BenchServer(const char* tag, int step_threads = -1, ServerOptions o = {})
      : db_(BenchDb(tag)) {
    store_ = std::move(SqliteStore::Open(db_)).value();
    o.listen = "127.0.0.1:0";
    o.data_dir = std::filesystem::path(db_).parent_path().string();
    o.sessions.step_threads = step_threads;
    if (o.executor == "slurm" && o.slurm.shared_dir.empty()) {
      o.slurm.shared_dir = (std::filesystem::path(o.data_dir) / "shared").string();
    }
    shared_dir_ = o.slurm.shared_dir;
    server_ = std::move(DriftlabServer::Start(store_.get(), o)).value();
  }
  ~BenchServer() {
    server_->Shutdown(1.0);
    server_.reset();
    store_.reset();
    std::filesystem::remove_all(std::filesystem::path(db_).parent_path());
  }
  std::string target() const { return "127.0.0.1:" + std::to_string(server_->port()); }
  SqliteStore& store() { return *store_; }
  const std::string& shared_dir() const { return shared_dir_; }

 private:
  std::string db_, shared_dir_;
  std::unique_ptr<SqliteStore> store_;
  std::unique_ptr<DriftlabServer> server_;
};

// Creates and resets an auto-resetting session of `envs` envs on senato; returns its name, or
// empty after reporting the error on `state`.
std::string OpenSession(pb::SessionService::Stub& sessions, int envs, benchmark::State& state) {
  pb::CreateSessionRequest c;
  pb::SessionConfig* config = c.mutable_session()->mutable_config();
  config->mutable_track()->set_track("tracks/senato");
  config->set_num_envs(envs);
  config->set_auto_reset(true);
  pb::Session sess;
  grpc::ClientContext ctx;
  grpc::Status st = sessions.CreateSession(&ctx, c, &sess);
  if (!st.ok()) {
    state.SkipWithError(("CreateSession: " + st.error_message()).c_str());
    return "";
  }
  grpc::ClientContext rctx;
  pb::ResetSessionRequest r;
  r.set_session(sess.name());
  pb::ResetSessionResponse rr;
  st = sessions.ResetSession(&rctx, r, &rr);
  if (!st.ok()) {
    state.SkipWithError(("ResetSession: " + st.error_message()).c_str());
    return "";
  }
  return sess.name();
}

pb::StepSessionRequest StepOf(const std::string& session, int envs) {
  pb::StepSessionRequest step;
  step.set_session(session);
  for (int i = 0; i < envs; ++i) {
    step.add_actions(0.02);
    step.add_actions(0.65);
  }
  return step;
}

void BM_SimStep(benchmark::State& state) {
  const int envs = static_cast<int>(state.range(0));
  BenchServer server("sim", static_cast<int>(state.range(1)));
  auto sessions = pb::SessionService::NewStub(
      grpc::CreateChannel(server.target(), grpc::InsecureChannelCredentials()));
  const std::string session = OpenSession(*sessions, envs, state);
  if (session.empty()) return;
  const pb::StepSessionRequest step = StepOf(session, envs);
  pb::StepSessionResponse resp;
  for (auto _ : state) {
    grpc::ClientContext ctx;
    grpc::Status st = sessions->StepSession(&ctx, step, &resp);
    if (!st.ok()) {
      state.SkipWithError(st.error_message().c_str());
      break;
    }
    benchmark::DoNotOptimize(resp.rewards_size());
  }
  state.SetItemsProcessed(state.iterations() * envs);  // Env steps.
  state.counters["calls_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}
// Args: envs per call, threads beside the handler that step a batch (0: the handler alone).
BENCHMARK(BM_SimStep)
    ->ArgNames({"envs", "step_threads"})
    ->Args({1, 0})
    ->Args({16, 0})
    ->Args({64, 0})
    ->Args({256, 0})
    ->Args({64, 1})
    ->Args({256, 1})
    ->UseRealTime()
    ->Unit(benchmark::kMicrosecond);

// StepSession of one env as BM_SimStep, on a server with bearer tokens (mode 1: the admission
// gate's token lookup and scope check on every call) and with TLS as well (mode 2), against
// mode 0 (neither). Certificates: tests/tls/make_test_certs.sh, run once.
const std::string kBenchToken = "bench-token-0123456789abcdefghij";
std::string Slurp(const std::filesystem::path& p) {
  std::ifstream f(p);
  std::ostringstream s;
  s << f.rdbuf();
  return s.str();
}
void BM_SimStepSecured(benchmark::State& state) {
  const int mode = static_cast<int>(state.range(0));
  const auto certs =
      std::filesystem::temp_directory_path() / ("driftlab_bench_certs_" + std::to_string(getpid()));
  ServerOptions o;
  if (mode >= 1) {
    // Four principals, as a small team has; the caller is the last one compared.
    o.tokens = std::make_shared<const TokenTable>(
        TokenTable::Parse("a aaaaaaaaaaaaaaaaaaaaaaaa admin\nb bbbbbbbbbbbbbbbbbbbbbbbb run\n"
                          "c cccccccccccccccccccccccc read\nbench " +
                              kBenchToken + " run\n",
                          "bench")
            .value());
  }
  if (mode >= 2) {
    const std::string cmd =
        std::string(DRIFTLAB_BENCH_SOURCE_DIR) + "/tests/tls/make_test_certs.sh " + certs.string();
    if (std::system(cmd.c_str()) != 0) {
      state.SkipWithError("make_test_certs.sh failed");
      return;
    }
    o.tls_cert_file = (certs / "server.crt").string();
    o.tls_key_file = (certs / "server.key").string();
  }
  BenchServer server("secured", 0, o);
  std::shared_ptr<grpc::ChannelCredentials> creds = grpc::InsecureChannelCredentials();
  if (mode >= 2) {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = Slurp(certs / "ca.crt");
    creds = grpc::SslCredentials(ssl);
  }
  auto sessions = pb::SessionService::NewStub(grpc::CreateChannel(server.target(), creds));
  auto authorize = [&](grpc::ClientContext* ctx) {
    if (mode >= 1) ctx->AddMetadata("authorization", "Bearer " + kBenchToken);
  };
  pb::CreateSessionRequest c;
  c.mutable_session()->mutable_config()->mutable_track()->set_track("tracks/senato");
  c.mutable_session()->mutable_config()->set_auto_reset(true);
  pb::Session sess;
  grpc::ClientContext cctx;
  authorize(&cctx);
  grpc::Status st = sessions->CreateSession(&cctx, c, &sess);
  pb::ResetSessionRequest r;
  r.set_session(sess.name());
  pb::ResetSessionResponse rr;
  grpc::ClientContext rctx;
  authorize(&rctx);
  if (st.ok()) st = sessions->ResetSession(&rctx, r, &rr);
  if (!st.ok()) {
    state.SkipWithError(st.error_message().c_str());
    return;
  }
  const pb::StepSessionRequest step = StepOf(sess.name(), 1);
  pb::StepSessionResponse resp;
  for (auto _ : state) {
    grpc::ClientContext ctx;
    authorize(&ctx);
    st = sessions->StepSession(&ctx, step, &resp);
    if (!st.ok()) {
      state.SkipWithError(st.error_message().c_str());
      break;
    }
  }
  state.SetLabel(mode == 0 ? "plaintext" : mode == 1 ? "tokens" : "TLS + tokens");
  std::filesystem::remove_all(certs);
}
BENCHMARK(BM_SimStepSecured)
    ->ArgName("mode")
    ->Arg(0)
    ->Arg(1)
    ->Arg(2)
    ->UseRealTime()
    ->Unit(benchmark::kMicrosecond);

// The same steps over one StreamSession stream, lock-step (Write, then Read its answer), as a
// client stepping one env at a time does: no per-call set-up.
void BM_SimStepStream(benchmark::State& state) {
  const int envs = static_cast<int>(state.range(0));
  BenchServer server("simstream", 0);
  auto sessions = pb::SessionService::NewStub(
      grpc::CreateChannel(server.target(), grpc::InsecureChannelCredentials()));
  const std::string session = OpenSession(*sessions, envs, state);
  if (session.empty()) return;
  pb::SessionRequest req;
  *req.mutable_step() = StepOf(session, envs);
  pb::SessionResponse resp;
  grpc::ClientContext ctx;
  auto stream = sessions->StreamSession(&ctx);
  for (auto _ : state) {
    if (!stream->Write(req) || !stream->Read(&resp)) {
      state.SkipWithError("the stream ended");
      break;
    }
    if (resp.has_error()) {
      state.SkipWithError(resp.error().message().c_str());
      break;
    }
    benchmark::DoNotOptimize(resp.step().rewards_size());
  }
  stream->WritesDone();
  while (stream->Read(&resp)) {
  }
  stream->Finish();
  state.SetItemsProcessed(state.iterations() * envs);  // Env steps.
  state.counters["calls_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_SimStepStream)
    ->ArgNames({"envs"})
    ->Arg(1)
    ->Arg(16)
    ->UseRealTime()
    ->Unit(benchmark::kMicrosecond);

// Unary StepSession round trips with K client threads in flight at once, each on its own one-env
// session (one call per thread at a time): items = calls.
void BM_SimStepConcurrentClients(benchmark::State& state) {
  const int clients = static_cast<int>(state.range(0));
  BenchServer server("simc");
  struct Client {
    std::unique_ptr<pb::SessionService::Stub> sessions;
    pb::StepSessionRequest step;
  };
  std::vector<Client> cs(clients);
  for (Client& c : cs) {
    // A channel per client thread, as separate client processes would have.
    grpc::ChannelArguments args;
    args.SetInt("grpc.channel_id", static_cast<int>(&c - cs.data()));
    c.sessions = pb::SessionService::NewStub(
        grpc::CreateCustomChannel(server.target(), grpc::InsecureChannelCredentials(), args));
    const std::string session = OpenSession(*c.sessions, 1, state);
    if (session.empty()) return;
    c.step = StepOf(session, 1);
  }
  constexpr int kCallsPerThread = 500;
  for (auto _ : state) {
    std::vector<std::thread> threads;
    for (Client& c : cs) {
      threads.emplace_back([&c] {
        pb::StepSessionResponse resp;
        for (int i = 0; i < kCallsPerThread; ++i) {
          grpc::ClientContext ctx;
          c.sessions->StepSession(&ctx, c.step, &resp);
        }
      });
    }
    for (std::thread& t : threads) t.join();
  }
  state.SetItemsProcessed(state.iterations() * clients * kCallsPerThread);
}
BENCHMARK(BM_SimStepConcurrentClients)
    ->Arg(1)
    ->Arg(2)
    ->Arg(4)
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

// Metric rows committed per second: batches of 1000 rows, each committed (Flush) inside the
// timing.
void BM_StoreMetricRows(benchmark::State& state) {
  const std::string db = BenchDb("store");
  auto store = std::move(SqliteStore::Open(db)).value();
  RunRecord r;
  r.experiment = "bench";
  r.kind = JobKind::kTrain;
  r.state = JobState::kRunning;
  r.config_json = "{}";
  const int64_t run = *store->CreateRun(r);
  const int batch = static_cast<int>(state.range(0));
  int64_t step = 0;
  for (auto _ : state) {
    std::vector<MetricPoint> pts;
    pts.reserve(batch);
    for (int i = 0; i < batch; ++i, ++step) {
      pts.push_back({i % 2 ? "critic_loss" : "episode_return", step, 0.5 * step, 0.001 * step});
    }
    store->AppendMetrics(run, std::move(pts));
    store->Flush();  // Committed, durable.
  }
  state.SetItemsProcessed(state.iterations() * batch);
  store.reset();
  std::filesystem::remove_all(std::filesystem::path(db).parent_path());
}
BENCHMARK(BM_StoreMetricRows)->Arg(1000)->UseRealTime()->Unit(benchmark::kMicrosecond);

// ----- The worker RPC's ingest (issue 14) ------------------------------------------------------
// A server with --executor slurm whose Slurm is stood in for (sbatch accepts every job and runs
// nothing, squeue says RUNNING for every id), so that simulated workers in this process, one
// thread and one channel each, report for its jobs as `driftlabd worker` would.

// What the stand-in saw; a cancel means the executor gave a job up (it must not here).
struct IdleSlurmState {
  std::atomic<int64_t> next_id{1000};
  std::atomic<int> cancels{0};
};

class IdleSlurm final : public SlurmCommands {
 public:
  explicit IdleSlurm(std::shared_ptr<IdleSlurmState> state) : state_(std::move(state)) {}
  StatusOr<std::string> Submit(const std::vector<std::string>&, const std::string&) override {
    return std::to_string(state_->next_id++);
  }
  Status Cancel(const std::string&) override {
    ++state_->cancels;
    return Status::Ok();
  }
  StatusOr<std::map<std::string, JobInfo>> Query(const std::vector<std::string>& ids) override {
    std::map<std::string, JobInfo> out;
    for (const std::string& id : ids) out[id] = JobInfo{"RUNNING", "", "bench-node"};
    return out;
  }

 private:
  std::shared_ptr<IdleSlurmState> state_;
};

double ThreadCpuS() {
  timespec t;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}
double ProcessCpuS() {
  timespec t;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

// CPU seconds of each thread of this process (/proc/self/task/TID/stat: utime + stime).
std::map<int, double> ThreadCpuByTid() {
  std::map<int, double> out;
  const double tick_s = 1.0 / static_cast<double>(sysconf(_SC_CLK_TCK));
  for (const auto& e : std::filesystem::directory_iterator("/proc/self/task")) {
    std::string stat = Slurp(e.path() / "stat");
    const size_t close = stat.rfind(')');  // The name may hold spaces.
    if (close == std::string::npos) continue;
    std::istringstream in(stat.substr(close + 2));
    std::string field;
    double utime = 0, stime = 0;
    for (int i = 3; i <= 15 && in >> field; ++i) {
      if (i == 14) utime = std::stod(field);
      if (i == 15) stime = std::stod(field);
    }
    out[std::stoi(e.path().filename().string())] = (utime + stime) * tick_s;
  }
  return out;
}

// The metric keys of a train job (trainer/train_metrics.cc): OnUpdate's five, every 100 critic
// updates, and OnEpisode's five (lap_time_s only on a lap).
const char* const kUpdateKeys[] = {"critic_loss", "actor_loss", "alpha", "entropy", "q_mean"};
const char* const kEpisodeKeys[] = {"episode_return", "episode_length", "progress_m", "stage",
                                    "env_steps"};

// What one ReportWork carries.
enum class WorkerBatch {
  // What `driftlabd worker` sends for a train job every 0.5 s (server/worker_command.cc) at
  // ~830 env steps/s and ~113 steps an episode (docs/benchmarks.md, "Training throughput"): 4
  // episodes, each its update metrics (5 rows), its episode metrics (5 rows), a progress line and
  // a result snapshot, in the body's order (the worker replaces a pending progress or result
  // only when it is the last item queued, so none is replaced). 16 items (WorkerReport), 40
  // rows, 4 result snapshots.
  kTrainer,
  // One progress line, one result snapshot and one metric batch of 64 rows (~6 episodes' rows).
  kFolded,
  // kTrainer with only the last episode's progress line and result snapshot (a snapshot replaces
  // the one before): 10 items, 40 rows, 1 result snapshot.
  kTrainerFolded,
  kHeartbeat,  // No reports.
};

struct SimWorker {
  std::unique_ptr<pb::WorkerService::Stub> stub;
  std::string name, token;  // "jobs/5" and its worker token.
  int64_t job_id = 0, run_id = 0;
  int64_t sequence = 0, episode = 0, update = 0;
  // Totals over every round (warm-up included) and over the timed rounds.
  int64_t rows_sent = 0, timed_reports = 0, timed_rows = 0;
  double timed_cpu_s = 0;  // This thread's CPU in the timed rounds (the client's share).
  std::string error;

  void AddMetrics(pb::ReportWorkRequest& req, const char* const* keys, int n, int64_t step) {
    pb::MetricBatch* b = req.add_reports()->mutable_metrics();
    for (int i = 0; i < n; ++i) {
      pb::Metric* m = b->add_metrics();
      m->set_key(keys[i % 5]);
      m->set_step(step + i / 5);
      m->set_value(0.25 * static_cast<double>(step + i));
      m->set_wall_time_s(0.001 * static_cast<double>(step));
    }
    rows_sent += n;
  }
  void AddProgressAndResult(pb::ReportWorkRequest& req) {
    pb::WorkerProgress* p = req.add_reports()->mutable_progress();
    p->set_fraction(static_cast<double>(episode % 300) / 300.0);
    p->set_text("episode " + std::to_string(episode) +
                "/300, stage 3 (senato), collision, return 41.2, 187.3 m, 832 env steps/s, ETA "
                "4 min 12 s");
    pb::WorkerResult* r = req.add_reports()->mutable_result();
    r->set_episodes_done(episode);
    r->set_env_steps(113 * episode);
    r->set_has_checkpoint(episode >= 50);
    r->set_checkpoint_episode(episode / 50 * 50);
  }

  // One ReportWork; false (and `error`) when the server refused it or told the worker to stop.
  bool Report(WorkerBatch batch) {
    pb::ReportWorkRequest req;
    req.set_name(name);
    req.set_sequence(++sequence);
    const int64_t rows_before = rows_sent;
    if (batch == WorkerBatch::kTrainer || batch == WorkerBatch::kTrainerFolded) {
      for (int e = 0; e < 4; ++e, ++episode, update += 113) {
        AddMetrics(req, kUpdateKeys, 5, update);
        AddMetrics(req, kEpisodeKeys, 5, episode);
        if (batch == WorkerBatch::kTrainer || e == 3) AddProgressAndResult(req);
      }
    } else if (batch == WorkerBatch::kFolded) {
      // 32 update rows and 32 episode rows.
      pb::MetricBatch* b = req.add_reports()->mutable_metrics();
      for (int i = 0; i < 64; ++i) {
        pb::Metric* m = b->add_metrics();
        const bool upd = i % 2 == 0;
        m->set_key(upd ? kUpdateKeys[(i / 2) % 5] : kEpisodeKeys[(i / 2) % 5]);
        m->set_step(upd ? update + i / 10 : episode + i / 10);
        m->set_value(0.25 * i);
        m->set_wall_time_s(0.001 * i);
      }
      rows_sent += 64;
      episode += 6;
      update += 6 * 113;
      AddProgressAndResult(req);
    }
    grpc::ClientContext ctx;
    ctx.AddMetadata("authorization", "Bearer " + token);
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
    pb::ReportWorkResponse resp;
    const grpc::Status st = stub->ReportWork(&ctx, req, &resp);
    if (!st.ok() || resp.stop()) {
      error = name + ": ReportWork: " + (st.ok() ? "told to stop" : st.error_message());
      rows_sent = rows_before;
      return false;
    }
    return true;
  }
};

// BM_WorkerIngest/workers:N/batch:B: N simulated workers, each on its own channel (its own TCP
// connection, as workers on separate nodes have; channels with equal arguments would share one),
// send ReportWork back to back, one call in flight each, for 0.5 s a round; the store is
// flushed inside the round (every row committed). B is a WorkerBatch. Counters: reports, metric
// rows and job events (the runner's event log: every report item is one, counted by the jobs'
// last_sequence) per second of wall time; the server's CPU per report (the process's CPU minus
// the client threads'; gRPC's own threads count as the server's); cores busy (the process, the
// client threads) and the busiest server thread's share of a core; and the latency of a public
// API call (GetServerInfo every 10 ms) made meanwhile. Client and server share this machine's
// cores.
void WorkerIngest(benchmark::State& state, int workers, WorkerBatch batch) {
  auto slurm = std::make_shared<IdleSlurmState>();
  ServerOptions o;
  o.executor = "slurm";
  o.slurm.advertise = "127.0.0.1:9";   // Nobody runs the batch script.
  o.slurm.heartbeat_timeout_s = 3600;  // Nothing is declared lost.
  o.jobs.workers = std::max(workers, 1);
  o.jobs.queue_limit = 4096;
  o.slurm_commands = std::make_shared<std::function<std::unique_ptr<SlurmCommands>()>>(
      [slurm] { return std::make_unique<IdleSlurm>(slurm); });
  BenchServer server("ingest", 0, o);
  auto jobs = pb::JobService::NewStub(
      grpc::CreateChannel(server.target(), grpc::InsecureChannelCredentials()));

  std::vector<SimWorker> ws(workers);
  for (SimWorker& w : ws) {
    pb::CreateJobRequest c;
    pb::TrainJobSpec* t = c.mutable_job()->mutable_spec()->mutable_train();
    t->set_preset(pb::PRESET_CL_RL);
    t->mutable_track()->set_track("tracks/senato");
    pb::Job job;
    grpc::ClientContext ctx;
    if (grpc::Status st = jobs->CreateJob(&ctx, c, &job); !st.ok()) {
      state.SkipWithError(("CreateJob: " + st.error_message()).c_str());
      return;
    }
    w.name = job.name();
    w.job_id = std::stoll(job.name().substr(5));
    w.run_id = std::stoll(job.run().substr(5));
  }
  // Each job's token, once its executor has submitted it; then GetWorkerJob, as a worker starts.
  for (SimWorker& w : ws) {
    grpc::ChannelArguments args;
    args.SetInt("grpc.channel_id", static_cast<int>(&w - ws.data()));
    w.stub = pb::WorkerService::NewStub(
        grpc::CreateCustomChannel(server.target(), grpc::InsecureChannelCredentials(), args));
    const auto token_file = std::filesystem::path(server.shared_dir()) / "jobs" /
                            std::to_string(w.job_id) / "worker-token";
    grpc::Status st;
    for (int tries = 0; tries < 500; ++tries) {
      pb::GetJobRequest g;
      g.set_name(w.name);
      pb::Job job;
      grpc::ClientContext gctx;
      st = jobs->GetJob(&gctx, g, &job);
      if (st.ok() && !job.execution().slurm_job_id().empty()) {
        std::istringstream in(Slurp(token_file));
        in >> w.token;
        pb::GetWorkerJobRequest r;
        r.set_name(w.name);
        pb::WorkerJob wj;
        grpc::ClientContext wctx;
        wctx.AddMetadata("authorization", "Bearer " + w.token);
        st = w.stub->GetWorkerJob(&wctx, r, &wj);
        if (st.ok()) break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    if (!st.ok() || w.token.empty()) {
      state.SkipWithError((w.name + " did not start: " + st.error_message()).c_str());
      return;
    }
  }
  auto events = [&] {
    int64_t sum = 0;
    for (const SimWorker& w : ws) {
      pb::GetJobRequest g;
      g.set_name(w.name);
      pb::Job job;
      grpc::ClientContext ctx;
      if (jobs->GetJob(&ctx, g, &job).ok()) sum += job.last_sequence();
    }
    return sum;
  };

  // A client of the public API beside the workers: GetServerInfo every 10 ms, its latency.
  auto info = pb::InfoService::NewStub(
      grpc::CreateCustomChannel(server.target(), grpc::InsecureChannelCredentials(), [] {
        grpc::ChannelArguments a;
        a.SetInt("grpc.channel_id", -1);
        return a;
      }()));
  std::vector<double> api_ms;

  // One round: every worker reports until `round_s` have passed (or `reports` each, if given).
  std::atomic<bool> failed{false};
  auto round = [&](double round_s, int reports, bool timed) {
    const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(round_s);
    std::thread probe;
    if (timed) {
      probe = std::thread([&info, &api_ms, until] {
        while (std::chrono::steady_clock::now() < until) {
          pb::ServerInfo si;
          grpc::ClientContext ctx;
          const auto t0 = std::chrono::steady_clock::now();
          if (info->GetServerInfo(&ctx, pb::GetServerInfoRequest(), &si).ok()) {
            api_ms.push_back(
                std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0)
                    .count());
          }
          std::this_thread::sleep_for(std::chrono::milliseconds(10));
        }
      });
    }
    std::vector<std::thread> threads;
    threads.reserve(ws.size());
    for (SimWorker& w : ws) {
      threads.emplace_back([&w, &failed, until, reports, timed, batch] {
        const double cpu0 = ThreadCpuS();
        const int64_t rows0 = w.rows_sent;
        int64_t n = 0;
        while (reports > 0 ? n < reports : std::chrono::steady_clock::now() < until) {
          if (!w.Report(batch)) {
            failed = true;
            break;
          }
          ++n;
        }
        if (timed) {
          w.timed_reports += n;
          w.timed_rows += w.rows_sent - rows0;
          w.timed_cpu_s += ThreadCpuS() - cpu0;
        }
      });
    }
    for (std::thread& t : threads) t.join();
    if (probe.joinable()) probe.join();
  };
  round(0, 2, false);  // Warm-up: the first calls on each connection.
  const int64_t events0 = events();
  const std::map<int, double> threads0 = ThreadCpuByTid();
  double process_cpu_s = 0, wall_s = 0;
  for (auto _ : state) {
    const double cpu0 = ProcessCpuS();
    const auto t0 = std::chrono::steady_clock::now();
    round(0.5, 0, true);
    if (Status s = server.store().Flush(); !s.ok()) {
      state.SkipWithError(("Flush: " + s.message()).c_str());
      break;
    }
    wall_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    process_cpu_s += ProcessCpuS() - cpu0;
    if (failed) break;
  }
  // The busiest of the server's threads (those that outlive the rounds): near 1, that thread
  // (the store's writer, here) bounds the rate.
  double busiest_s = 0;
  for (const auto& [tid, cpu_s] : ThreadCpuByTid()) {
    auto before = threads0.find(tid);
    if (before != threads0.end()) busiest_s = std::max(busiest_s, cpu_s - before->second);
  }
  if (failed) {
    for (const SimWorker& w : ws) {
      if (!w.error.empty()) {
        state.SkipWithError(w.error.c_str());
        return;
      }
    }
  }
  const int64_t event_count = events() - events0;
  int64_t reports = 0, rows = 0, rows_sent = 0, stored = 0;
  double client_cpu_s = 0;
  for (const SimWorker& w : ws) {
    reports += w.timed_reports;
    rows += w.timed_rows;
    rows_sent += w.rows_sent;
    client_cpu_s += w.timed_cpu_s;
    for (const char* const* keys : {kUpdateKeys, kEpisodeKeys}) {
      for (int k = 0; k < 5; ++k) {
        StatusOr<std::vector<MetricPoint>> m = server.store().GetMetrics(w.run_id, keys[k]);
        if (m.ok()) stored += static_cast<int64_t>(m->size());
      }
    }
  }
  // Every row sent is in the store (read back once, after the timing).
  if (stored != rows_sent) {
    state.SkipWithError(("stored " + std::to_string(stored) + " metric rows of " +
                         std::to_string(rows_sent) + " sent")
                            .c_str());
    return;
  }
  if (slurm->cancels != 0) {
    state.SkipWithError("the executor cancelled a batch job (a worker was declared lost)");
    return;
  }
  using benchmark::Counter;
  state.counters["reports_per_s"] = Counter(static_cast<double>(reports), Counter::kIsRate);
  state.counters["rows_per_s"] = Counter(static_cast<double>(rows), Counter::kIsRate);
  state.counters["events_per_s"] = Counter(static_cast<double>(event_count), Counter::kIsRate);
  state.counters["server_cpu_us_per_report"] =
      reports > 0 ? 1e6 * (process_cpu_s - client_cpu_s) / static_cast<double>(reports) : 0;
  // Cores busy: the whole process, and the simulated workers' threads of it.
  state.counters["cores"] = wall_s > 0 ? process_cpu_s / wall_s : 0;
  state.counters["client_cores"] = wall_s > 0 ? client_cpu_s / wall_s : 0;
  state.counters["busiest_thread_cpu"] = wall_s > 0 ? busiest_s / wall_s : 0;
  if (!api_ms.empty()) {
    std::sort(api_ms.begin(), api_ms.end());
    state.counters["api_median_ms"] = api_ms[api_ms.size() / 2];
    state.counters["api_p99_ms"] = api_ms[api_ms.size() * 99 / 100];
  }
}

void BM_WorkerIngest(benchmark::State& state) {
  WorkerIngest(state, static_cast<int>(state.range(0)), static_cast<WorkerBatch>(state.range(1)));
}
// Args: simulated workers; batch 0 = WorkerBatch::kTrainer, 1 = kFolded, 2 = kTrainerFolded.
BENCHMARK(BM_WorkerIngest)
    ->ArgNames({"workers", "batch"})
    ->ArgsProduct({{1, 4, 16, 64, 256}, {0}})
    ->ArgsProduct({{1, 16, 256}, {1, 2}})
    ->Iterations(4)
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

// The server's cost of a heartbeat: an empty ReportWork (token check, the attempt's lock, the
// stored answer for a retry), from one worker and from 16.
void BM_WorkerHeartbeat(benchmark::State& state) {
  WorkerIngest(state, static_cast<int>(state.range(0)), WorkerBatch::kHeartbeat);
}
BENCHMARK(BM_WorkerHeartbeat)
    ->ArgName("workers")
    ->Arg(1)
    ->Arg(16)
    ->Iterations(4)
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace driftlab

// Server figures (docs/benchmarks.md): StepSession round trips over loopback gRPC from a C++
// client, one env per call and batched, unary and over one StreamSession stream; metric rows into
// SQLite.
#include <benchmark/benchmark.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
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
    server_ = std::move(DriftlabServer::Start(store_.get(), o)).value();
  }
  ~BenchServer() {
    server_->Shutdown(1.0);
    server_.reset();
    store_.reset();
    std::filesystem::remove_all(std::filesystem::path(db_).parent_path());
  }
  std::string target() const { return "127.0.0.1:" + std::to_string(server_->port()); }

 private:
  std::string db_;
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

}  // namespace
}  // namespace driftlab

// Server figures (docs/benchmarks.md): Step round trips over loopback gRPC from a C++ client, one
// env per call and batched; metric rows into SQLite.
#include <benchmark/benchmark.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <filesystem>
#include <thread>

#include "driftlab/v1/driftlab.grpc.pb.h"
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

void BM_SimStep(benchmark::State& state) {
  const int envs = static_cast<int>(state.range(0));
  const int step_threads = static_cast<int>(state.range(1));
  const std::string db = BenchDb("sim");
  auto store = std::move(SqliteStore::Open(db)).value();
  ServerOptions o;
  o.listen = "127.0.0.1:0";
  o.data_dir = std::filesystem::path(db).parent_path().string();
  o.sessions.step_threads = step_threads;
  auto server = std::move(DriftlabServer::Start(store.get(), o)).value();
  auto channel = grpc::CreateChannel("127.0.0.1:" + std::to_string(server->port()),
                                     grpc::InsecureChannelCredentials());
  auto sim = pb::Sim::NewStub(channel);
  pb::CreateSessionRequest c;
  c.mutable_track()->set_name("senato");
  c.set_num_envs(envs);
  c.set_auto_reset(true);
  pb::CreateSessionResponse sess;
  {
    grpc::ClientContext ctx;
    if (!sim->CreateSession(&ctx, c, &sess).ok()) state.SkipWithError("CreateSession failed");
  }
  {
    grpc::ClientContext ctx;
    pb::ResetRequest r;
    r.set_session_id(sess.session_id());
    pb::ResetResponse rr;
    sim->Reset(&ctx, r, &rr);
  }
  pb::StepRequest step;
  step.set_session_id(sess.session_id());
  for (int i = 0; i < envs; ++i) {
    step.add_actions(0.02);
    step.add_actions(0.65);
  }
  pb::StepResponse resp;
  for (auto _ : state) {
    grpc::ClientContext ctx;
    grpc::Status st = sim->Step(&ctx, step, &resp);
    if (!st.ok()) {
      state.SkipWithError(st.error_message().c_str());
      break;
    }
    benchmark::DoNotOptimize(resp.rewards_size());
  }
  state.SetItemsProcessed(state.iterations() * envs);  // Env steps.
  state.counters["calls_per_s"] = benchmark::Counter(static_cast<double>(state.iterations()),
                                                     benchmark::Counter::kIsRate);
  server->Shutdown(1.0);
  std::filesystem::remove_all(std::filesystem::path(db).parent_path());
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

// Unary Step round trips with K client threads in flight at once, each on its own one-env
// session (one call per thread at a time): items = calls.
void BM_SimStepConcurrentClients(benchmark::State& state) {
  const int clients = static_cast<int>(state.range(0));
  const std::string db = BenchDb("simc");
  auto store = std::move(SqliteStore::Open(db)).value();
  ServerOptions o;
  o.listen = "127.0.0.1:0";
  o.data_dir = std::filesystem::path(db).parent_path().string();
  auto server = std::move(DriftlabServer::Start(store.get(), o)).value();
  const std::string target = "127.0.0.1:" + std::to_string(server->port());
  struct Client {
    std::unique_ptr<pb::Sim::Stub> sim;
    pb::StepRequest step;
  };
  std::vector<Client> cs(clients);
  for (Client& c : cs) {
    // A channel per client thread, as separate client processes would have.
    grpc::ChannelArguments args;
    args.SetInt("grpc.channel_id", static_cast<int>(&c - cs.data()));
    c.sim = pb::Sim::NewStub(grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args));
    pb::CreateSessionRequest req;
    req.mutable_track()->set_name("senato");
    req.set_auto_reset(true);
    pb::CreateSessionResponse sess;
    grpc::ClientContext ctx;
    c.sim->CreateSession(&ctx, req, &sess);
    grpc::ClientContext rctx;
    pb::ResetRequest r;
    r.set_session_id(sess.session_id());
    pb::ResetResponse rr;
    c.sim->Reset(&rctx, r, &rr);
    c.step.set_session_id(sess.session_id());
    c.step.add_actions(0.02);
    c.step.add_actions(0.65);
  }
  constexpr int kCallsPerThread = 500;
  for (auto _ : state) {
    std::vector<std::thread> threads;
    for (Client& c : cs) {
      threads.emplace_back([&c] {
        pb::StepResponse resp;
        for (int i = 0; i < kCallsPerThread; ++i) {
          grpc::ClientContext ctx;
          c.sim->Step(&ctx, c.step, &resp);
        }
      });
    }
    for (std::thread& t : threads) t.join();
  }
  state.SetItemsProcessed(state.iterations() * clients * kCallsPerThread);
  server->Shutdown(1.0);
  std::filesystem::remove_all(std::filesystem::path(db).parent_path());
}
BENCHMARK(BM_SimStepConcurrentClients)->Arg(1)->Arg(2)->Arg(4)->UseRealTime()->Unit(benchmark::kMillisecond);

// Metric rows committed per second: batches of 1000 rows, each committed (Flush) inside the
// timing.
void BM_StoreMetricRows(benchmark::State& state) {
  const std::string db = BenchDb("store");
  auto store = std::move(SqliteStore::Open(db)).value();
  RunRecord r;
  r.experiment = "bench";
  r.kind = "train";
  r.status = "running";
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

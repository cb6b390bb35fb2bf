// The gRPC service end to end: a real server on loopback over a real SQLite file, driven by the
// generated C++ client. The crash test runs build/bin/driftlabd as a child process.
#include <gtest/gtest.h>
#include <grpcpp/grpcpp.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <thread>

#include "driftlab/v1/driftlab.grpc.pb.h"
#include "server/service.h"
#include "server/sqlite_store.h"
#include "sim/builtin_tracks.h"
#include "sim/env.h"
#include "sim/reference.h"
#include "trainer/trainer.h"

namespace driftlab {
namespace {

namespace pb = ::driftlab::v1;
using Clock = std::chrono::steady_clock;

std::filesystem::path TempDir(const std::string& tag) {
  auto dir = std::filesystem::temp_directory_path() /
             ("driftlab_e2e_" + std::to_string(getpid()) + "_" + tag);
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

struct Stubs {
  explicit Stubs(const std::string& target) {
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(64 << 20);
    channel = grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args);
    jobs = pb::Jobs::NewStub(channel);
    sim = pb::Sim::NewStub(channel);
    query = pb::Query::NewStub(channel);
  }
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<pb::Jobs::Stub> jobs;
  std::unique_ptr<pb::Sim::Stub> sim;
  std::unique_ptr<pb::Query::Stub> query;
};

// Reads a WatchJob stream to its end.
std::vector<pb::JobEvent> WatchAll(Stubs& s, const std::string& job, int64_t after = 0,
                                   grpc::Status* status = nullptr) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
  pb::WatchJobRequest req;
  req.set_job_id(job);
  req.set_after_sequence(after);
  auto reader = s.jobs->WatchJob(&ctx, req);
  std::vector<pb::JobEvent> events;
  pb::JobEvent e;
  while (reader->Read(&e)) events.push_back(e);
  grpc::Status st = reader->Finish();
  if (status) *status = st;
  EXPECT_TRUE(st.ok()) << st.error_message();
  return events;
}

class ServerTest : public ::testing::Test {
 protected:
  void StartServer(ServerOptions options = {}) {
    dir_ = TempDir(::testing::UnitTest::GetInstance()->current_test_info()->name());
    StatusOr<std::unique_ptr<SqliteStore>> store = SqliteStore::Open((dir_ / "test.db").string());
    ASSERT_TRUE(store.ok()) << store.status().ToString();
    store_ = std::move(store).value();
    options.listen = "127.0.0.1:0";
    options.data_dir = dir_.string();
    StatusOr<std::unique_ptr<DriftlabServer>> server = DriftlabServer::Start(store_.get(), options);
    ASSERT_TRUE(server.ok()) << server.status().ToString();
    server_ = std::move(server).value();
    stubs_ = std::make_unique<Stubs>("127.0.0.1:" + std::to_string(server_->port()));
  }
  void TearDown() override {
    if (server_) server_->Shutdown(5.0);
    server_.reset();
    store_.reset();
    std::filesystem::remove_all(dir_);
  }

  std::filesystem::path dir_;
  std::unique_ptr<SqliteStore> store_;
  std::unique_ptr<DriftlabServer> server_;
  std::unique_ptr<Stubs> stubs_;
};

TEST_F(ServerTest, PlanJobEndToEnd) {
  StartServer();
  pb::PlanRequest req;
  req.set_request_id("plan-senato-1");
  req.set_experiment("e2e");
  req.mutable_track()->set_name("senato");
  req.set_ds_m(2.0);
  pb::Job job;
  {
    grpc::ClientContext ctx;
    ASSERT_TRUE(stubs_->jobs->SubmitPlan(&ctx, req, &job).ok());
  }
  EXPECT_EQ(job.kind(), pb::JOB_KIND_PLAN);
  EXPECT_TRUE(job.state() == pb::JOB_STATE_QUEUED || job.state() == pb::JOB_STATE_RUNNING);

  // Submitting again with the same request id returns the same job; a different request with it
  // is refused.
  {
    grpc::ClientContext ctx;
    pb::Job again;
    ASSERT_TRUE(stubs_->jobs->SubmitPlan(&ctx, req, &again).ok());
    EXPECT_EQ(again.id(), job.id());
    pb::PlanRequest other = req;
    other.set_ds_m(1.0);
    grpc::ClientContext ctx2;
    grpc::Status st = stubs_->jobs->SubmitPlan(&ctx2, other, &again);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(st.error_message().find("request_id"), std::string::npos);
  }

  std::vector<pb::JobEvent> events = WatchAll(*stubs_, job.id());
  ASSERT_FALSE(events.empty());
  for (size_t i = 0; i < events.size(); ++i) EXPECT_EQ(events[i].sequence(), static_cast<int64_t>(i + 1));
  int metric_events = 0;
  for (const auto& e : events) metric_events += e.has_metrics();
  EXPECT_GT(metric_events, 0);  // Solver progress streamed.
  ASSERT_TRUE(events.back().has_job());
  const pb::Job& done = events.back().job();
  ASSERT_EQ(done.state(), pb::JOB_STATE_SUCCEEDED) << done.error();
  EXPECT_GT(done.plan_id(), 0);
  ASSERT_EQ(done.lap_ids_size(), 1);
  EXPECT_NEAR(done.lap_time_s(), 30.1, 1.0);

  // The plan of senato is refused as the reference of another track, at submit.
  {
    pb::TrainRequest t;
    t.set_preset("mlt-tgrl");
    t.mutable_track()->set_name("vendrell");
    t.set_reference_plan_id(done.plan_id());
    grpc::ClientContext ctx;
    pb::Job j;
    grpc::Status st = stubs_->jobs->SubmitTrain(&ctx, t, &j);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << st.error_message();
    EXPECT_NE(st.error_message().find("reference_plan_id"), std::string::npos) << st.error_message();
  }

  // Resuming from a sequence number gives exactly the later events.
  std::vector<pb::JobEvent> tail = WatchAll(*stubs_, job.id(), events.size() - 2);
  ASSERT_EQ(tail.size(), 2u);
  EXPECT_EQ(tail[0].sequence(), static_cast<int64_t>(events.size() - 1));

  // The plan is stored: its time column ends at the lap time, and it is a lap in ListLaps.
  pb::Plan plan;
  {
    grpc::ClientContext ctx;
    pb::GetPlanRequest g;
    g.set_plan_id(done.plan_id());
    ASSERT_TRUE(stubs_->query->GetPlan(&ctx, g, &plan).ok());
  }
  EXPECT_EQ(plan.track(), "senato");
  EXPECT_TRUE(plan.converged());
  const pb::Trace& nodes = plan.nodes();
  int time_col = -1;
  for (int c = 0; c < nodes.columns_size(); ++c) {
    if (nodes.columns(c) == "time_s") time_col = c;
  }
  ASSERT_GE(time_col, 0);
  ASSERT_GT(nodes.rows(), 100);
  // Closed track: the last node is one interval short of the lap; the lap time exceeds it.
  const double last_t = nodes.values(time_col * nodes.rows() + nodes.rows() - 1);
  EXPECT_GT(plan.lap_time_s(), last_t);
  EXPECT_LT(plan.lap_time_s() - last_t, 1.0);
  {
    grpc::ClientContext ctx;
    pb::ListLapsRequest l;
    l.set_track("senato");
    l.set_method("mlt-plan");
    pb::ListLapsResponse laps;
    ASSERT_TRUE(stubs_->query->ListLaps(&ctx, l, &laps).ok());
    ASSERT_EQ(laps.laps_size(), 1);
    EXPECT_EQ(laps.laps(0).id(), done.lap_ids(0));
    EXPECT_DOUBLE_EQ(laps.laps(0).lap_time_s(), plan.lap_time_s());
    EXPECT_FALSE(laps.laps(0).has_trace());
  }
  {
    grpc::ClientContext ctx;
    pb::GetRunRequest r;
    r.set_run_id(done.run_id());
    pb::Run run;
    ASSERT_TRUE(stubs_->query->GetRun(&ctx, r, &run).ok());
    EXPECT_EQ(run.experiment(), "e2e");
    EXPECT_EQ(run.status(), "succeeded");
    EXPECT_EQ(run.params().at("track"), "senato");
    EXPECT_DOUBLE_EQ(run.latest_metrics().at("final_lap_time_s"), plan.lap_time_s());
    EXPECT_NE(run.config_json().find("senato"), std::string::npos);
  }
}

TEST_F(ServerTest, TrainJobStreamsMetricsIsCancelledAndItsPolicyEvaluates) {
  StartServer();
  pb::TrainRequest req;
  req.set_preset("cl-rl");  // Centreline reference: no planning before the first episode.
  req.mutable_track()->set_name("hairpin-1");
  req.set_episodes(100000);
  req.set_checkpoint_every(2);
  pb::Job job;
  {
    grpc::ClientContext ctx;
    grpc::Status st = stubs_->jobs->SubmitTrain(&ctx, req, &job);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  // Watch until a few episodes have been streamed, then cancel.
  int episodes_seen = 0;
  int64_t last_seq = 0;
  {
    grpc::ClientContext ctx;
    pb::WatchJobRequest w;
    w.set_job_id(job.id());
    auto reader = stubs_->jobs->WatchJob(&ctx, w);
    pb::JobEvent e;
    while (episodes_seen < 4 && reader->Read(&e)) {
      last_seq = e.sequence();
      for (const auto& m : e.metrics().metrics()) episodes_seen += m.key() == "episode_return";
    }
    ctx.TryCancel();
    reader->Finish();
  }
  ASSERT_GE(episodes_seen, 4);
  {
    grpc::ClientContext ctx;
    pb::CancelJobRequest c;
    c.set_job_id(job.id());
    pb::Job j;
    ASSERT_TRUE(stubs_->jobs->CancelJob(&ctx, c, &j).ok());
  }
  // A reconnecting watcher resumes after the last event it saw, through to the end.
  std::vector<pb::JobEvent> rest = WatchAll(*stubs_, job.id(), last_seq);
  ASSERT_FALSE(rest.empty());
  EXPECT_EQ(rest.front().sequence(), last_seq + 1);
  const pb::Job& end = rest.back().job();
  EXPECT_EQ(end.state(), pb::JOB_STATE_CANCELLED);
  EXPECT_TRUE(end.has_checkpoint());
  // Every streamed episode is stored.
  pb::GetMetricHistoryResponse hist;
  {
    grpc::ClientContext ctx;
    pb::GetMetricHistoryRequest h;
    h.set_run_id(end.run_id());
    h.set_key("episode_return");
    ASSERT_TRUE(stubs_->query->GetMetricHistory(&ctx, h, &hist).ok());
  }
  EXPECT_GE(hist.total_points(), episodes_seen);
  EXPECT_EQ(hist.steps_size(), hist.total_points());
  {
    // Downsampled on the server: bucket means.
    grpc::ClientContext ctx;
    pb::GetMetricHistoryRequest h;
    h.set_run_id(end.run_id());
    h.set_key("episode_return");
    h.set_max_points(2);
    pb::GetMetricHistoryResponse small;
    ASSERT_TRUE(stubs_->query->GetMetricHistory(&ctx, h, &small).ok());
    ASSERT_EQ(small.values_size(), 2);
    const int n = hist.values_size(), half = n / 2;
    double first = 0;
    for (int i = 0; i < half; ++i) first += hist.values(i);
    EXPECT_NEAR(small.values(0), first / half, 1e-9 * std::abs(first) + 1e-9);
    EXPECT_EQ(small.steps(1), hist.steps(n - 1));
  }
  {
    grpc::ClientContext ctx;
    pb::GetJobRequest g;
    g.set_job_id(job.id());
    pb::Job j;
    ASSERT_TRUE(stubs_->jobs->GetJob(&ctx, g, &j).ok());
    EXPECT_EQ(j.state(), pb::JOB_STATE_CANCELLED);
    grpc::ClientContext ctx2;
    pb::CancelJobRequest c;
    c.set_job_id(job.id());
    EXPECT_EQ(stubs_->jobs->CancelJob(&ctx2, c, &j).error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  }

  // Evaluate the cancelled run's checkpoint for two laps: laps stored with their traces.
  pb::EvaluateRequest ev;
  ev.set_policy_run_id(end.run_id());
  ev.mutable_track()->set_name("hairpin-1");
  ev.set_centreline(true);
  ev.set_laps(2);
  pb::Job ej;
  {
    grpc::ClientContext ctx;
    grpc::Status st = stubs_->jobs->SubmitEvaluate(&ctx, ev, &ej);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  std::vector<pb::JobEvent> evs = WatchAll(*stubs_, ej.id());
  const pb::Job& edone = evs.back().job();
  ASSERT_EQ(edone.state(), pb::JOB_STATE_SUCCEEDED) << edone.error();
  ASSERT_EQ(edone.lap_ids_size(), 2);
  grpc::ClientContext ctx;
  pb::GetLapRequest gl;
  gl.set_lap_id(edone.lap_ids(0));
  pb::Lap lap;
  ASSERT_TRUE(stubs_->query->GetLap(&ctx, gl, &lap).ok());
  EXPECT_EQ(lap.method(), "cl-rl");
  EXPECT_GT(lap.trace().rows(), 1);
  EXPECT_EQ(lap.trace().values_size(), lap.trace().rows() * lap.trace().columns_size());
}

// Remote steps equal a local env's steps bit for bit (same seed, same actions).
TEST_F(ServerTest, SessionStepsMatchALocalEnvAndBatchesWork) {
  StartServer();
  pb::CreateSessionRequest c;
  c.mutable_track()->set_name("senato");
  c.set_seed(11);
  c.set_num_envs(4);
  pb::CreateSessionResponse sess;
  {
    grpc::ClientContext ctx;
    grpc::Status st = stubs_->sim->CreateSession(&ctx, c, &sess);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  ASSERT_EQ(sess.observation_spec().low_size(), 38);
  ASSERT_EQ(sess.action_spec().names_size(), 2);
  // The preset's training env (TrainingEnvConfig: throttle from 0.3, docs/trainer.md).
  EXPECT_DOUBLE_EQ(sess.action_spec().low(1), TrainingEnvConfig().throttle_min);
  {
    // Step before Reset.
    grpc::ClientContext ctx;
    pb::StepRequest s;
    s.set_session_id(sess.session_id());
    for (int i = 0; i < 4; ++i) {
      s.add_actions(0.0);
      s.add_actions(0.7);
    }
    pb::StepResponse r;
    EXPECT_EQ(stubs_->sim->Step(&ctx, s, &r).error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  }
  pb::ResetResponse reset;
  {
    grpc::ClientContext ctx;
    pb::ResetRequest r;
    r.set_session_id(sess.session_id());
    ASSERT_TRUE(stubs_->sim->Reset(&ctx, r, &reset).ok());
  }
  ASSERT_EQ(reset.observations_size(), 4 * 38);

  // The same env locally: env 2 resets with seed 11 + 2.
  StatusOr<Track> track = LoadBuiltinTrack("senato");
  auto tr = std::make_shared<Track>(std::move(track).value());
  auto ref = std::make_shared<Reference>(*Reference::Centreline(*tr, SpeedProfileOptions()));
  EnvConfig local_config = TrainerConfig::ForPreset(TrainingPreset::kMltTgrl).env;
  local_config.random_start = false;  // The session's default: the start line.
  auto local = DriftEnv::Create(tr, ref, local_config);
  ASSERT_TRUE(local.ok());
  std::vector<double> obs;
  (*local)->Reset(13, &obs);
  for (int k = 0; k < 38; ++k) ASSERT_EQ(obs[k], reset.observations(2 * 38 + k));
  for (int step = 0; step < 40; ++step) {
    const double steer = 0.1 * std::sin(0.2 * step), throttle = 0.65;
    pb::StepRequest s;
    s.set_session_id(sess.session_id());
    for (int i = 0; i < 4; ++i) {
      s.add_actions(steer);
      s.add_actions(throttle);
    }
    grpc::ClientContext ctx;
    pb::StepResponse r;
    grpc::Status st = stubs_->sim->Step(&ctx, s, &r);
    ASSERT_TRUE(st.ok()) << st.error_message();
    const double a[2] = {steer, throttle};
    StepResult lr;
    ASSERT_TRUE((*local)->Step(a, 2, &lr).ok());
    ASSERT_EQ(r.rewards_size(), 4);
    EXPECT_EQ(r.rewards(2), lr.reward);
    for (int k = 0; k < 38; ++k) ASSERT_EQ(r.observations(2 * 38 + k), lr.observation[k]) << step;
    if (lr.terminated) break;
  }
  // Bad actions name the element; nothing moves.
  {
    pb::StepRequest s;
    s.set_session_id(sess.session_id());
    for (int i = 0; i < 4; ++i) {
      s.add_actions(0.0);
      s.add_actions(i == 3 ? 1.5 : 0.7);
    }
    grpc::ClientContext ctx;
    pb::StepResponse r;
    grpc::Status st = stubs_->sim->Step(&ctx, s, &r);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(st.error_message().find("actions[7] (env 3"), std::string::npos) << st.error_message();
  }
  {
    grpc::ClientContext ctx;
    pb::CloseSessionRequest cl;
    cl.set_session_id(sess.session_id());
    pb::CloseSessionResponse r;
    ASSERT_TRUE(stubs_->sim->CloseSession(&ctx, cl, &r).ok());
    grpc::ClientContext ctx2;
    pb::StepRequest s;
    s.set_session_id(sess.session_id());
    pb::StepResponse sr;
    EXPECT_EQ(stubs_->sim->Step(&ctx2, s, &sr).error_code(), grpc::StatusCode::NOT_FOUND);
  }
}

TEST_F(ServerTest, ThirtyTwoConcurrentSessionsAndTheQuota) {
  ServerOptions o;
  o.sessions.max_sessions = 32;
  StartServer(o);
  std::atomic<int> ok{0};
  std::vector<std::thread> threads;
  std::vector<std::string> ids(32);
  for (int t = 0; t < 32; ++t) {
    threads.emplace_back([&, t] {
      pb::CreateSessionRequest c;
      c.mutable_track()->set_name("straight");
      c.set_seed(t);
      c.set_auto_reset(true);
      pb::CreateSessionResponse sess;
      grpc::ClientContext ctx;
      if (!stubs_->sim->CreateSession(&ctx, c, &sess).ok()) return;
      ids[t] = sess.session_id();
      grpc::ClientContext rc;
      pb::ResetRequest r;
      r.set_session_id(sess.session_id());
      pb::ResetResponse rr;
      if (!stubs_->sim->Reset(&rc, r, &rr).ok()) return;
      for (int i = 0; i < 200; ++i) {
        pb::StepRequest s;
        s.set_session_id(sess.session_id());
        s.add_actions(0.0);
        s.add_actions(1.0);
        grpc::ClientContext sc;
        pb::StepResponse sr;
        if (!stubs_->sim->Step(&sc, s, &sr).ok()) return;
      }
      ++ok;
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(ok.load(), 32);
  {
    pb::CreateSessionRequest c;
    c.mutable_track()->set_name("straight");
    grpc::ClientContext ctx;
    pb::CreateSessionResponse sess;
    grpc::Status st = stubs_->sim->CreateSession(&ctx, c, &sess);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << st.error_message();
  }
  pb::ServerInfo info;
  grpc::ClientContext ctx;
  ASSERT_TRUE(stubs_->query->GetServerInfo(&ctx, pb::GetServerInfoRequest(), &info).ok());
  EXPECT_EQ(info.open_sessions(), 32);
  EXPECT_FALSE(info.version().empty());
}

TEST_F(ServerTest, IdleSessionsExpire) {
  ServerOptions o;
  o.sessions.idle_timeout_s = 0.2;
  StartServer(o);
  pb::CreateSessionRequest c;
  c.mutable_track()->set_name("straight");
  pb::CreateSessionResponse sess;
  {
    grpc::ClientContext ctx;
    ASSERT_TRUE(stubs_->sim->CreateSession(&ctx, c, &sess).ok());
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(800));
  grpc::ClientContext ctx;
  pb::ResetRequest r;
  r.set_session_id(sess.session_id());
  pb::ResetResponse rr;
  grpc::Status st = stubs_->sim->Reset(&ctx, r, &rr);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_NE(st.error_message().find("expired"), std::string::npos);
}

TEST_F(ServerTest, AnIdleWorkerTakesAJobEvenWithQueueLimitZero) {
  ServerOptions o;
  o.jobs.workers = 1;
  o.jobs.queue_limit = 0;
  StartServer(o);
  pb::PlanRequest p;
  p.mutable_track()->set_name("straight");
  p.set_ds_m(2.0);
  grpc::ClientContext ctx;
  pb::Job j;
  grpc::Status st = stubs_->jobs->SubmitPlan(&ctx, p, &j);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(WatchAll(*stubs_, j.id()).back().job().state(), pb::JOB_STATE_SUCCEEDED);
}

TEST_F(ServerTest, AFullQueueIsResourceExhausted) {
  ServerOptions o;
  o.jobs.workers = 1;
  o.jobs.queue_limit = 1;
  StartServer(o);
  pb::TrainRequest req;
  req.set_preset("cl-rl");
  req.mutable_track()->set_name("straight");
  req.set_episodes(100000);
  std::vector<std::string> ids;
  grpc::Status last;
  for (int i = 0; i < 4; ++i) {
    grpc::ClientContext ctx;
    pb::Job j;
    last = stubs_->jobs->SubmitTrain(&ctx, req, &j);
    if (last.ok()) ids.push_back(j.id());
    if (!last.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(300));  // Let the worker take the first.
  }
  EXPECT_EQ(last.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_NE(last.error_message().find("queue is full"), std::string::npos);
  for (const std::string& id : ids) {
    grpc::ClientContext ctx;
    pb::CancelJobRequest c;
    c.set_job_id(id);
    pb::Job j;
    stubs_->jobs->CancelJob(&ctx, c, &j);
  }
}

// Every RPC refuses a bad request with its code and a message naming the field.
TEST_F(ServerTest, BadRequestsGetTheirStatusAndNameTheField) {
  StartServer();
  struct Case {
    std::string name;
    std::function<grpc::Status()> call;
    grpc::StatusCode code;
    std::string needle;
  };
  auto& s = *stubs_;
  std::vector<Case> cases = {
      {"plan without track", [&] { grpc::ClientContext c; pb::Job j; return s.jobs->SubmitPlan(&c, pb::PlanRequest(), &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "track"},
      {"plan unknown track", [&] { grpc::ClientContext c; pb::Job j; pb::PlanRequest r; r.mutable_track()->set_name("nowhere"); return s.jobs->SubmitPlan(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "track.name"},
      {"plan malformed csv", [&] { grpc::ClientContext c; pb::Job j; pb::PlanRequest r; r.mutable_track()->set_csv("x_m,y_m\n1,2,abc\n"); return s.jobs->SubmitPlan(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "track.csv"},
      {"plan NaN mu", [&] { grpc::ClientContext c; pb::Job j; pb::PlanRequest r; r.mutable_track()->set_name("senato"); r.set_mu(std::nan("")); return s.jobs->SubmitPlan(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "mu = nan"},
      {"plan negative ds", [&] { grpc::ClientContext c; pb::Job j; pb::PlanRequest r; r.mutable_track()->set_name("senato"); r.set_ds_m(-1); return s.jobs->SubmitPlan(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "ds_m"},
      {"train unknown preset", [&] { grpc::ClientContext c; pb::Job j; pb::TrainRequest r; r.set_preset("magic"); r.mutable_track()->set_name("senato"); return s.jobs->SubmitTrain(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "preset"},
      {"train unknown plan", [&] { grpc::ClientContext c; pb::Job j; pb::TrainRequest r; r.set_preset("mlt-tgrl"); r.mutable_track()->set_name("senato"); r.set_reference_plan_id(999); return s.jobs->SubmitTrain(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "reference_plan_id"},
      {"train bad stages", [&] { grpc::ClientContext c; pb::Job j; pb::TrainRequest r; r.set_preset("mlt-tgrl"); r.mutable_track()->set_name("senato"); r.set_stage2_episode(50); r.set_stage3_episode(10); return s.jobs->SubmitTrain(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "stage3_episode"},
      {"evaluate no policy", [&] { grpc::ClientContext c; pb::Job j; pb::EvaluateRequest r; r.mutable_track()->set_name("senato"); return s.jobs->SubmitEvaluate(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "policy"},
      {"evaluate unknown run", [&] { grpc::ClientContext c; pb::Job j; pb::EvaluateRequest r; r.mutable_track()->set_name("senato"); r.set_policy_run_id(42); return s.jobs->SubmitEvaluate(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "policy_run_id"},
      {"get unknown job", [&] { grpc::ClientContext c; pb::Job j; pb::GetJobRequest r; r.set_job_id("job-77"); return s.jobs->GetJob(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "job_id"},
      {"get empty job", [&] { grpc::ClientContext c; pb::Job j; return s.jobs->GetJob(&c, pb::GetJobRequest(), &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "job_id"},
      {"cancel unknown job", [&] { grpc::ClientContext c; pb::Job j; pb::CancelJobRequest r; r.set_job_id("job-77"); return s.jobs->CancelJob(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "job_id"},
      {"list jobs bad page", [&] { grpc::ClientContext c; pb::ListJobsResponse j; pb::ListJobsRequest r; r.set_page_token("zz"); return s.jobs->ListJobs(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "page_token"},
      {"list jobs big page", [&] { grpc::ClientContext c; pb::ListJobsResponse j; pb::ListJobsRequest r; r.set_page_size(5000); return s.jobs->ListJobs(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "page_size"},
      {"watch unknown job", [&] {
         grpc::ClientContext c; pb::WatchJobRequest r; r.set_job_id("job-77");
         auto reader = s.jobs->WatchJob(&c, r); pb::JobEvent e; while (reader->Read(&e)) {} return reader->Finish(); },
       grpc::StatusCode::NOT_FOUND, "job_id"},
      {"session unknown track", [&] { grpc::ClientContext c; pb::CreateSessionResponse j; pb::CreateSessionRequest r; r.mutable_track()->set_name("nowhere"); return s.sim->CreateSession(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "track.name"},
      {"session too many envs", [&] { grpc::ClientContext c; pb::CreateSessionResponse j; pb::CreateSessionRequest r; r.mutable_track()->set_name("straight"); r.set_num_envs(100000); return s.sim->CreateSession(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "num_envs"},
      {"session unknown preset", [&] { grpc::ClientContext c; pb::CreateSessionResponse j; pb::CreateSessionRequest r; r.mutable_track()->set_name("straight"); r.set_preset("x"); return s.sim->CreateSession(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "preset"},
      {"reset unknown session", [&] { grpc::ClientContext c; pb::ResetResponse j; pb::ResetRequest r; r.set_session_id("sess-99"); return s.sim->Reset(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "session_id"},
      {"step unknown session", [&] { grpc::ClientContext c; pb::StepResponse j; pb::StepRequest r; r.set_session_id("nope"); return s.sim->Step(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "session_id"},
      {"close unknown session", [&] { grpc::ClientContext c; pb::CloseSessionResponse j; pb::CloseSessionRequest r; r.set_session_id("nope"); return s.sim->CloseSession(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "session_id"},
      {"unknown run", [&] { grpc::ClientContext c; pb::Run j; pb::GetRunRequest r; r.set_run_id(5); return s.query->GetRun(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "run_id"},
      {"history without key", [&] { grpc::ClientContext c; pb::GetMetricHistoryResponse j; pb::GetMetricHistoryRequest r; r.set_run_id(1); return s.query->GetMetricHistory(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "key"},
      {"unknown lap", [&] { grpc::ClientContext c; pb::Lap j; pb::GetLapRequest r; r.set_lap_id(3); return s.query->GetLap(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "lap_id"},
      {"laps bad limit", [&] { grpc::ClientContext c; pb::ListLapsResponse j; pb::ListLapsRequest r; r.set_max_lap_time_s(-1); return s.query->ListLaps(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "max_lap_time_s"},
      {"unknown plan", [&] { grpc::ClientContext c; pb::Plan j; pb::GetPlanRequest r; r.set_plan_id(3); return s.query->GetPlan(&c, r, &j); },
       grpc::StatusCode::NOT_FOUND, "plan_id"},
      {"reset duplicate env", [&] {
         grpc::ClientContext c0; pb::CreateSessionRequest cr; cr.mutable_track()->set_name("straight"); cr.set_num_envs(2);
         pb::CreateSessionResponse sess; s.sim->CreateSession(&c0, cr, &sess);
         grpc::ClientContext c; pb::ResetResponse j; pb::ResetRequest r; r.set_session_id(sess.session_id());
         r.add_env_indices(1); r.add_env_indices(1); return s.sim->Reset(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "listed twice"},
      {"reset too many envs", [&] {
         grpc::ClientContext c0; pb::CreateSessionRequest cr; cr.mutable_track()->set_name("straight");
         pb::CreateSessionResponse sess; s.sim->CreateSession(&c0, cr, &sess);
         grpc::ClientContext c; pb::ResetResponse j; pb::ResetRequest r; r.set_session_id(sess.session_id());
         for (int i = 0; i < 1000; ++i) r.add_env_indices(0);
         return s.sim->Reset(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "env_indices has 1000 entries"},
      {"runs bad kind", [&] { grpc::ClientContext c; pb::ListRunsResponse j; pb::ListRunsRequest r; r.set_kind(static_cast<pb::JobKind>(17)); return s.query->ListRuns(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "kind"},
      {"oversized csv", [&] { grpc::ClientContext c; pb::Job j; pb::PlanRequest r; r.mutable_track()->set_csv(std::string(9 << 20, '1')); return s.jobs->SubmitPlan(&c, r, &j); },
       grpc::StatusCode::INVALID_ARGUMENT, "track.csv"},
      {"oversized message", [&] { grpc::ClientContext c; pb::StepResponse j; pb::StepRequest r; r.set_session_id(std::string(70 << 20, 'x')); return s.sim->Step(&c, r, &j); },
       grpc::StatusCode::RESOURCE_EXHAUSTED, ""},
  };
  for (const Case& c : cases) {
    grpc::Status st = c.call();
    EXPECT_EQ(st.error_code(), c.code) << c.name << ": " << st.error_message();
    EXPECT_NE(st.error_message().find(c.needle), std::string::npos) << c.name << ": " << st.error_message();
  }
  // The server is still serving after all of them.
  grpc::ClientContext ctx;
  pb::ServerInfo info;
  EXPECT_TRUE(s.query->GetServerInfo(&ctx, pb::GetServerInfoRequest(), &info).ok());
}

// ----- the server binary: graceful shutdown and kill -9 --------------------------------------

struct Child {
  pid_t pid = -1;
  int port = 0;
};

// Starts driftlabd serve on a free port and waits for its "serving on" line.
Child StartDaemon(const std::filesystem::path& db, const std::filesystem::path& log) {
  Child c;
  c.pid = fork();
  if (c.pid == 0) {
    FILE* f = freopen(log.c_str(), "w", stderr);
    (void)f;
    execl(DRIFTLAB_BIN_DIR "/driftlabd", "driftlabd", "serve", "--listen", "127.0.0.1:0", "--db",
          db.c_str(), "--grace", "20", static_cast<char*>(nullptr));
    _exit(127);
  }
  for (int i = 0; i < 300 && c.port == 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    std::ifstream in(log);
    std::string line;
    while (std::getline(in, line)) {
      const auto at = line.find("serving on 127.0.0.1:");
      if (at != std::string::npos) c.port = std::atoi(line.c_str() + at + 21);
    }
  }
  return c;
}

int64_t EpisodesStored(Stubs& s, int64_t run) {
  grpc::ClientContext ctx;
  pb::GetMetricHistoryRequest h;
  h.set_run_id(run);
  h.set_key("episode_return");
  pb::GetMetricHistoryResponse r;
  if (!s.query->GetMetricHistory(&ctx, h, &r).ok()) return -1;
  return r.total_points();
}

TEST(ServerProcessTest, KillNineLosesNothingCommittedAndRestartMarksTheJobInterrupted) {
  const auto dir = TempDir("kill9");
  const auto db = dir / "d.db";
  Child a = StartDaemon(db, dir / "a.log");
  ASSERT_GT(a.port, 0) << "driftlabd did not start";
  int64_t run = 0, before = 0;
  std::string job_id;
  {
    Stubs s("127.0.0.1:" + std::to_string(a.port));
    pb::TrainRequest req;
    req.set_preset("cl-rl");
    req.mutable_track()->set_name("straight");
    req.set_episodes(100000);
    pb::Job job;
    grpc::ClientContext ctx;
    ASSERT_TRUE(s.jobs->SubmitTrain(&ctx, req, &job).ok());
    run = job.run_id();
    job_id = job.id();
    const auto until = Clock::now() + std::chrono::seconds(60);
    while (EpisodesStored(s, run) < 5 && Clock::now() < until) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    before = EpisodesStored(s, run);
    ASSERT_GE(before, 5);
  }
  kill(a.pid, SIGKILL);
  int status = 0;
  waitpid(a.pid, &status, 0);

  Child b = StartDaemon(db, dir / "b.log");
  ASSERT_GT(b.port, 0);
  {
    Stubs s("127.0.0.1:" + std::to_string(b.port));
    EXPECT_GE(EpisodesStored(s, run), before);
    grpc::ClientContext ctx;
    pb::GetJobRequest g;
    g.set_job_id(job_id);
    pb::Job j;
    ASSERT_TRUE(s.jobs->GetJob(&ctx, g, &j).ok());
    EXPECT_EQ(j.state(), pb::JOB_STATE_INTERRUPTED);
    // A watcher of the interrupted job gets its final state and the end of the stream.
    std::vector<pb::JobEvent> ev = WatchAll(s, job_id);
    ASSERT_EQ(ev.size(), 1u);
    EXPECT_EQ(ev[0].job().state(), pb::JOB_STATE_INTERRUPTED);
    // So does one reconnecting with the sequence number it had reached before the crash.
    ev = WatchAll(s, job_id, 57);
    ASSERT_EQ(ev.size(), 1u);
    EXPECT_EQ(ev[0].sequence(), 58);
    EXPECT_EQ(ev[0].job().state(), pb::JOB_STATE_INTERRUPTED);
    // New jobs continue the numbering.
    pb::PlanRequest p;
    p.mutable_track()->set_name("straight");
    grpc::ClientContext ctx2;
    pb::Job pj;
    ASSERT_TRUE(s.jobs->SubmitPlan(&ctx2, p, &pj).ok());
    EXPECT_NE(pj.id(), job_id);
  }
  // SIGTERM: a clean exit 0.
  kill(b.pid, SIGTERM);
  waitpid(b.pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  StatusOr<std::unique_ptr<SqliteStore>> store = SqliteStore::Open(db.string());
  ASSERT_TRUE(store.ok());
  EXPECT_EQ(*(*store)->IntegrityCheck(), "ok");
  EXPECT_EQ((*store)->GetRun(run)->status, "interrupted");
  std::filesystem::remove_all(dir);
}

TEST(ServerProcessTest, SigtermCheckpointsARunningTrainJobAndExitsZero) {
  const auto dir = TempDir("sigterm");
  const auto db = dir / "d.db";
  Child a = StartDaemon(db, dir / "a.log");
  ASSERT_GT(a.port, 0);
  int64_t run = 0;
  {
    Stubs s("127.0.0.1:" + std::to_string(a.port));
    pb::TrainRequest req;
    req.set_preset("cl-rl");
    req.mutable_track()->set_name("straight");
    req.set_episodes(100000);
    req.set_checkpoint_every(100000);
    pb::Job job;
    grpc::ClientContext ctx;
    ASSERT_TRUE(s.jobs->SubmitTrain(&ctx, req, &job).ok());
    run = job.run_id();
    const auto until = Clock::now() + std::chrono::seconds(60);
    while (EpisodesStored(s, run) < 3 && Clock::now() < until) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
  kill(a.pid, SIGTERM);
  int status = 0;
  waitpid(a.pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  StatusOr<std::unique_ptr<SqliteStore>> store = SqliteStore::Open(db.string());
  ASSERT_TRUE(store.ok());
  EXPECT_EQ((*store)->GetRun(run)->status, "interrupted");
  StatusOr<std::string> ckpt = (*store)->LatestCheckpoint(run);
  ASSERT_TRUE(ckpt.ok()) << ckpt.status().ToString();
  EXPECT_TRUE(std::filesystem::exists(std::filesystem::path(*ckpt) / "checkpoint.pt"));
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace driftlab

// The v1 gRPC API end to end: a real server on loopback over a real SQLite file, driven by the
// generated C++ client. The crash and shutdown tests run build/bin/driftlabd as a child process.
#include <google/protobuf/wrappers.pb.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/codegen/client_unary_call.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <map>
#include <set>
#include <thread>
#include <utility>
#include <vector>

#include "base/random.h"
#include "driftlab/v1/driftlab.grpc.pb.h"
#include "google/rpc/error_details.pb.h"
#include "google/rpc/status.pb.h"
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
using JobStub = pb::JobService::Stub;
using RunStub = pb::RunService::Stub;
using PlanStub = pb::PlanService::Stub;
using LapStub = pb::LapService::Stub;
using SessionStub = pb::SessionService::Stub;
using TrackStub = pb::TrackService::Stub;
using InfoStub = pb::InfoService::Stub;
using StudyStub = pb::StudyService::Stub;
constexpr auto kInvalid = grpc::StatusCode::INVALID_ARGUMENT;
constexpr auto kNotFound = grpc::StatusCode::NOT_FOUND;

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
    jobs = pb::JobService::NewStub(channel);
    runs = pb::RunService::NewStub(channel);
    plans = pb::PlanService::NewStub(channel);
    laps = pb::LapService::NewStub(channel);
    sessions = pb::SessionService::NewStub(channel);
    tracks = pb::TrackService::NewStub(channel);
    info = pb::InfoService::NewStub(channel);
    studies = pb::StudyService::NewStub(channel);
  }
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<JobStub> jobs;
  std::unique_ptr<RunStub> runs;
  std::unique_ptr<PlanStub> plans;
  std::unique_ptr<LapStub> laps;
  std::unique_ptr<SessionStub> sessions;
  std::unique_ptr<TrackStub> tracks;
  std::unique_ptr<InfoStub> info;
  std::unique_ptr<StudyStub> studies;
};

// One unary call with a fresh context and a deadline.
template <typename Stub, typename Req, typename Resp>
grpc::Status Call(Stub& stub, grpc::Status (Stub::*method)(grpc::ClientContext*, const Req&, Resp*),
                  const Req& req, Resp* resp) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
  return (stub.*method)(&ctx, req, resp);
}

// A call to make later, its response thrown away (for tables of cases).
template <typename Stub, typename Req, typename Resp>
std::function<grpc::Status()> Bind(
    Stub* stub, grpc::Status (Stub::*method)(grpc::ClientContext*, const Req&, Resp*), Req req) {
  return [stub, method, req] {
    Resp resp;
    return Call(*stub, method, req, &resp);
  };
}

// The resource id of a name: 3 for "jobs/3".
int64_t NameId(const std::string& name) {
  const auto slash = name.rfind('/');
  return slash == std::string::npos ? -1 : std::atoll(name.c_str() + slash + 1);
}

// The field violations of a status: the google.rpc.BadRequest in its binary details.
std::vector<std::pair<std::string, std::string>> FieldViolations(const grpc::Status& st) {
  std::vector<std::pair<std::string, std::string>> out;
  google::rpc::Status details;
  if (st.error_details().empty() || !details.ParseFromString(st.error_details())) return out;
  for (const google::protobuf::Any& any : details.details()) {
    google::rpc::BadRequest bad;
    if (!any.UnpackTo(&bad)) continue;
    for (const auto& v : bad.field_violations()) out.emplace_back(v.field(), v.description());
  }
  return out;
}

// Checks an INVALID_ARGUMENT status against the contract: its details hold a BadRequest whose
// first violation is `field`, the details' status repeats code and message, and the message is
// "<field>: <description>". `field` may list alternatives separated by '|'.
void ExpectBadField(const grpc::Status& st, const std::string& field, const std::string& what) {
  ASSERT_EQ(st.error_code(), kInvalid) << what << ": " << st.error_message();
  google::rpc::Status details;
  ASSERT_TRUE(details.ParseFromString(st.error_details()))
      << what << ": no google.rpc.Status in grpc-status-details-bin";
  EXPECT_EQ(details.code(), static_cast<int>(kInvalid)) << what;
  EXPECT_EQ(details.message(), st.error_message()) << what;
  const auto violations = FieldViolations(st);
  ASSERT_FALSE(violations.empty())
      << what << ": no BadRequest field violation; message " << st.error_message();
  std::vector<std::string> allowed;
  for (size_t at = 0, bar; at <= field.size(); at = bar + 1) {
    bar = field.find('|', at);
    if (bar == std::string::npos) bar = field.size();
    allowed.push_back(field.substr(at, bar - at));
  }
  const std::string& got = violations.front().first;
  const bool allowed_field = std::find(allowed.begin(), allowed.end(), got) != allowed.end();
  EXPECT_TRUE(allowed_field) << what << ": field \"" << got << "\", want \"" << field
                             << "\"; message " << st.error_message();
  // The message names the field first: "<field>: <description>" (the contract), or the
  // description itself when that already starts with the field ("<field> = 7 is out of range").
  const std::string& description = violations.front().second;
  EXPECT_FALSE(description.empty()) << what;
  EXPECT_EQ(st.error_message().rfind(got, 0), 0u) << what << ": " << st.error_message();
  EXPECT_TRUE(st.error_message() == got + ": " + description || st.error_message() == description)
      << what << ": message \"" << st.error_message() << "\", description \"" << description
      << "\"";
}

pb::CreateJobRequest PlanJob(const std::string& track, double ds_m) {
  pb::CreateJobRequest r;
  pb::PlanJobSpec* p = r.mutable_job()->mutable_spec()->mutable_plan();
  p->mutable_track()->set_track(track);
  p->set_ds_m(ds_m);
  return r;
}

pb::CreateJobRequest TrainJob(pb::Preset preset, const std::string& track) {
  pb::CreateJobRequest r;
  pb::TrainJobSpec* t = r.mutable_job()->mutable_spec()->mutable_train();
  t->set_preset(preset);
  t->mutable_track()->set_track(track);
  return r;
}

pb::CreateSessionRequest SessionOn(const std::string& track) {
  pb::CreateSessionRequest r;
  r.mutable_session()->mutable_config()->mutable_track()->set_track(track);
  return r;
}

// Reads a WatchJob stream to its end.
std::vector<pb::JobEvent> WatchAll(Stubs& s, const std::string& job, int64_t after = 0) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(300));
  pb::WatchJobRequest req;
  req.set_name(job);
  req.set_after_sequence(after);
  auto reader = s.jobs->WatchJob(&ctx, req);
  std::vector<pb::JobEvent> events;
  pb::JobEvent e;
  while (reader->Read(&e)) events.push_back(e);
  grpc::Status st = reader->Finish();
  EXPECT_TRUE(st.ok()) << st.error_message();
  return events;
}

// Creates a job and watches it to its end; returns the final job (from the last event).
pb::Job RunToEnd(Stubs& s, const pb::CreateJobRequest& req) {
  pb::Job job;
  grpc::Status st = Call(*s.jobs, &JobStub::CreateJob, req, &job);
  EXPECT_TRUE(st.ok()) << st.error_message();
  if (!st.ok()) return job;
  std::vector<pb::JobEvent> events = WatchAll(s, job.name());
  EXPECT_FALSE(events.empty());
  if (events.empty() || !events.back().has_job()) return job;
  return events.back().job();
}

pb::Run GetRun(Stubs& s, const std::string& name) {
  pb::GetRunRequest r;
  r.set_name(name);
  pb::Run run;
  grpc::Status st = Call(*s.runs, &RunStub::GetRun, r, &run);
  EXPECT_TRUE(st.ok()) << name << ": " << st.error_message();
  return run;
}

// Follows next_page_token from a first request to the end; returns the item names in order and
// sets *pages. Fails the test on an error or more than 100 pages.
template <typename Stub, typename Req, typename Resp>
std::vector<std::string> ListAll(
    Stub& stub, grpc::Status (Stub::*method)(grpc::ClientContext*, const Req&, Resp*), Req req,
    const std::function<std::vector<std::string>(const Resp&)>& names, int* pages = nullptr) {
  std::vector<std::string> out;
  int n = 0;
  for (; n < 100; ++n) {
    Resp resp;
    grpc::Status st = Call(stub, method, req, &resp);
    EXPECT_TRUE(st.ok()) << req.GetDescriptor()->name() << ": " << st.error_message();
    if (!st.ok()) break;
    for (std::string& name : names(resp)) out.push_back(std::move(name));
    if (resp.next_page_token().empty()) {
      ++n;
      break;
    }
    req.set_page_token(resp.next_page_token());
  }
  EXPECT_LT(n, 100);
  if (pages) *pages = n;
  return out;
}

template <typename Item>
std::vector<std::string> NamesOf(const google::protobuf::RepeatedPtrField<Item>& items) {
  std::vector<std::string> out;
  for (const Item& i : items) out.push_back(i.name());
  return out;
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
  // Stops the server (running jobs are interrupted) and starts another on the same store.
  void RestartServer(ServerOptions options = {}) {
    server_->Shutdown(5.0);
    server_.reset();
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
  pb::CreateJobRequest req = PlanJob("tracks/senato", 2.0);
  req.mutable_job()->set_request_id("plan-senato-1");
  req.mutable_job()->set_experiment("experiments/e2e");
  pb::Job job;
  {
    grpc::Status st = Call(*stubs_->jobs, &JobStub::CreateJob, req, &job);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  EXPECT_EQ(job.name().rfind("jobs/", 0), 0u) << job.name();
  EXPECT_EQ(job.kind(), pb::JOB_KIND_PLAN);
  EXPECT_EQ(job.experiment(), "experiments/e2e");
  EXPECT_TRUE(job.state() == pb::JOB_STATE_QUEUED || job.state() == pb::JOB_STATE_RUNNING);
  EXPECT_TRUE(job.has_create_time());
  EXPECT_EQ(job.spec().plan().track().track(), "tracks/senato");  // CreateJob returns the spec.
  EXPECT_EQ(job.run().rfind("runs/", 0), 0u) << job.run();

  // Creating again with the same request id returns the same job; a different spec with it is
  // refused.
  {
    pb::Job again;
    ASSERT_TRUE(Call(*stubs_->jobs, &JobStub::CreateJob, req, &again).ok());
    EXPECT_EQ(again.name(), job.name());
    pb::CreateJobRequest other = req;
    other.mutable_job()->mutable_spec()->mutable_plan()->set_ds_m(1.0);
    ExpectBadField(Call(*stubs_->jobs, &JobStub::CreateJob, other, &again), "job.request_id",
                   "reused request id");
  }

  std::vector<pb::JobEvent> events = WatchAll(*stubs_, job.name());
  ASSERT_FALSE(events.empty());
  for (size_t i = 0; i < events.size(); ++i) {
    EXPECT_EQ(events[i].sequence(), static_cast<int64_t>(i + 1));
  }
  int metric_events = 0;
  for (const auto& e : events) metric_events += e.has_metrics();
  EXPECT_GT(metric_events, 0);  // Solver progress streamed.
  ASSERT_TRUE(events.back().has_job());
  const pb::Job& done = events.back().job();
  ASSERT_EQ(done.state(), pb::JOB_STATE_SUCCEEDED) << done.error().message();
  EXPECT_FALSE(done.has_spec());  // Events carry jobs without spec.
  EXPECT_TRUE(done.has_start_time());
  EXPECT_TRUE(done.has_end_time());
  ASSERT_TRUE(done.has_plan_result());
  const pb::PlanJobResult& result = done.plan_result();
  EXPECT_EQ(result.plan().rfind("plans/", 0), 0u) << result.plan();
  EXPECT_EQ(result.lap().rfind("laps/", 0), 0u) << result.lap();
  EXPECT_NEAR(result.lap_time_s(), 30.1, 1.0);
  EXPECT_TRUE(result.converged());

  // GetJob: the spec again, and the sequence number of the last event the watch delivered.
  {
    pb::GetJobRequest g;
    g.set_name(job.name());
    pb::Job j;
    ASSERT_TRUE(Call(*stubs_->jobs, &JobStub::GetJob, g, &j).ok());
    EXPECT_EQ(j.state(), pb::JOB_STATE_SUCCEEDED);
    EXPECT_EQ(j.spec().plan().ds_m(), 2.0);
    EXPECT_EQ(j.last_sequence(), events.back().sequence());
    EXPECT_EQ(j.plan_result().plan(), result.plan());
    // Watching after the last event ends at once with nothing.
    EXPECT_TRUE(WatchAll(*stubs_, job.name(), j.last_sequence()).empty());
  }

  // The plan of senato is refused as the reference of another track, at create.
  {
    pb::CreateJobRequest t = TrainJob(pb::PRESET_MLT_TGRL, "tracks/vendrell");
    t.mutable_job()->mutable_spec()->mutable_train()->set_reference_plan(result.plan());
    pb::Job j;
    ExpectBadField(Call(*stubs_->jobs, &JobStub::CreateJob, t, &j), "job.spec.train.reference_plan",
                   "plan of another track");
  }

  // Resuming from a sequence number gives exactly the later events.
  std::vector<pb::JobEvent> tail = WatchAll(*stubs_, job.name(), events.size() - 2);
  ASSERT_EQ(tail.size(), 2u);
  EXPECT_EQ(tail[0].sequence(), static_cast<int64_t>(events.size() - 1));

  // The plan is stored: its time column ends at the lap time; its summary has the settings used.
  pb::Plan plan;
  {
    pb::GetPlanRequest g;
    g.set_name(result.plan());
    ASSERT_TRUE(Call(*stubs_->plans, &PlanStub::GetPlan, g, &plan).ok());
  }
  EXPECT_EQ(plan.name(), result.plan());
  EXPECT_EQ(plan.run(), done.run());
  EXPECT_EQ(plan.track(), "senato");
  EXPECT_TRUE(plan.converged());
  EXPECT_TRUE(plan.closed());
  EXPECT_DOUBLE_EQ(plan.lap_time_s(), result.lap_time_s());
  EXPECT_EQ(plan.summary().ds_m(), 2.0);
  EXPECT_DOUBLE_EQ(plan.summary().boundary_margin_m(), 0.05);  // The documented default.
  EXPECT_DOUBLE_EQ(plan.summary().mu(), 0.6);
  EXPECT_GT(plan.summary().nodes(), 100);
  EXPECT_GT(plan.summary().outer_iterations(), 0);
  EXPECT_FALSE(plan.summary().termination().empty());
  const pb::Trace& nodes = plan.nodes();
  int time_col = -1, offset_col = -1;
  for (int c = 0; c < nodes.columns_size(); ++c) {
    if (nodes.columns(c) == "time_s") time_col = c;
    if (nodes.columns(c) == "offset_m") offset_col = c;
  }
  ASSERT_GE(time_col, 0);
  EXPECT_GE(offset_col, 0);  // One name per quantity: offset_m, as in laps.
  ASSERT_GT(nodes.rows(), 100);
  ASSERT_EQ(nodes.values_size(), nodes.rows() * nodes.columns_size());
  // Closed track: the last node is one interval short of the lap; the lap time exceeds it.
  const double last_t = nodes.values(time_col * nodes.rows() + nodes.rows() - 1);
  EXPECT_GT(plan.lap_time_s(), last_t);
  EXPECT_LT(plan.lap_time_s() - last_t, 1.0);
  {
    pb::ListLapsRequest l;
    l.set_run(done.run());
    l.set_method("mlt-plan");
    pb::ListLapsResponse laps;
    ASSERT_TRUE(Call(*stubs_->laps, &LapStub::ListLaps, l, &laps).ok());
    ASSERT_EQ(laps.laps_size(), 1);
    EXPECT_EQ(laps.laps(0).name(), result.lap());
    EXPECT_EQ(laps.laps(0).track(), "senato");
    EXPECT_DOUBLE_EQ(laps.laps(0).lap_time_s(), plan.lap_time_s());
    EXPECT_TRUE(laps.laps(0).completed());
    EXPECT_EQ(laps.laps(0).end_reason(), pb::END_REASON_GOAL);
    EXPECT_FALSE(laps.laps(0).has_trace());
    EXPECT_EQ(laps.laps(0).statistics().laps(), 1);
  }
  {
    pb::ListPlansRequest l;
    pb::ListPlansResponse plans;
    ASSERT_TRUE(Call(*stubs_->plans, &PlanStub::ListPlans, l, &plans).ok());
    ASSERT_EQ(plans.plans_size(), 1);
    EXPECT_EQ(plans.plans(0).name(), result.plan());
    EXPECT_FALSE(plans.plans(0).has_nodes());
  }
  {
    pb::Run run = GetRun(*stubs_, done.run());
    EXPECT_EQ(run.name(), done.run());
    EXPECT_EQ(run.experiment(), "experiments/e2e");
    EXPECT_EQ(run.kind(), pb::JOB_KIND_PLAN);
    EXPECT_EQ(run.state(), pb::JOB_STATE_SUCCEEDED);
    EXPECT_EQ(run.job(), job.name());
    EXPECT_EQ(run.spec().plan().track().track(), "tracks/senato");
    ASSERT_TRUE(run.params().count("track"));
    EXPECT_NE(run.params().at("track").find("senato"), std::string::npos);
    ASSERT_TRUE(run.latest_metrics().count("final_lap_time_s"));
    EXPECT_DOUBLE_EQ(run.latest_metrics().at("final_lap_time_s"), plan.lap_time_s());
    EXPECT_TRUE(run.latest_metrics().count("converged"));
    EXPECT_TRUE(run.latest_metrics().count("solve_time_s"));
  }
  {
    pb::ListExperimentsResponse ex;
    ASSERT_TRUE(
        Call(*stubs_->runs, &RunStub::ListExperiments, pb::ListExperimentsRequest(), &ex).ok());
    ASSERT_EQ(ex.experiments_size(), 1);
    EXPECT_EQ(ex.experiments(0).name(), "experiments/e2e");
    EXPECT_EQ(ex.experiments(0).run_count(), 1);
  }
}

TEST_F(ServerTest, TrainJobStreamsMetricsIsCancelledAndItsPolicyEvaluates) {
  StartServer();
  pb::CreateJobRequest req = TrainJob(pb::PRESET_CL_RL, "tracks/hairpin-1");  // No plan needed.
  req.mutable_job()->mutable_spec()->mutable_train()->set_episodes(100000);
  req.mutable_job()->mutable_spec()->mutable_train()->set_checkpoint_every(2);
  pb::Job job;
  {
    grpc::Status st = Call(*stubs_->jobs, &JobStub::CreateJob, req, &job);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  EXPECT_EQ(job.kind(), pb::JOB_KIND_TRAIN);
  // Watch until a few episodes have been streamed, then cancel.
  int episodes_seen = 0;
  int64_t last_seq = 0;
  bool saw_partial_result = false;
  {
    grpc::ClientContext ctx;
    pb::WatchJobRequest w;
    w.set_name(job.name());
    auto reader = stubs_->jobs->WatchJob(&ctx, w);
    pb::JobEvent e;
    while (episodes_seen < 4 && reader->Read(&e)) {
      EXPECT_EQ(e.sequence(), last_seq + 1);
      last_seq = e.sequence();
      for (const auto& m : e.metrics().metrics()) episodes_seen += m.key() == "episode_return";
      if (e.has_job() && e.job().has_train_result()) saw_partial_result = true;
    }
    ctx.TryCancel();
    reader->Finish();
  }
  ASSERT_GE(episodes_seen, 4);
  {
    pb::CancelJobRequest c;
    c.set_name(job.name());
    pb::Job j;
    grpc::Status st = Call(*stubs_->jobs, &JobStub::CancelJob, c, &j);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  // A reconnecting watcher resumes after the last event it saw, through to the end.
  std::vector<pb::JobEvent> rest = WatchAll(*stubs_, job.name(), last_seq);
  ASSERT_FALSE(rest.empty());
  EXPECT_EQ(rest.front().sequence(), last_seq + 1);
  ASSERT_TRUE(rest.back().has_job());
  for (const pb::JobEvent& e : rest)
    saw_partial_result |= e.has_job() && e.job().has_train_result();
  EXPECT_TRUE(saw_partial_result);  // Train results arrive while it runs.
  const pb::Job& end = rest.back().job();
  EXPECT_EQ(end.state(), pb::JOB_STATE_CANCELLED);
  // The progress line while it ran had the rate and an ETA; the final one says how it went.
  bool saw_rate = false;
  for (const pb::JobEvent& e : rest) {
    saw_rate |=
        e.has_job() && e.job().progress_text().find(" env steps/s, ETA ") != std::string::npos;
  }
  EXPECT_TRUE(saw_rate);
  EXPECT_EQ(end.progress_text().rfind("cancelled: ", 0), 0u) << end.progress_text();
  EXPECT_NE(end.progress_text().find(" training laps; no evaluation lap; ends: "),
            std::string::npos)
      << end.progress_text();
  ASSERT_TRUE(end.has_error());
  EXPECT_EQ(end.error().code(), static_cast<int>(grpc::StatusCode::CANCELLED));
  // The checkpoint is on the run whatever the job's end.
  const pb::Run run = GetRun(*stubs_, end.run());
  EXPECT_EQ(run.state(), pb::JOB_STATE_CANCELLED);
  EXPECT_TRUE(run.has_checkpoint());
  EXPECT_GE(run.checkpoint_episode(), 2);
  EXPECT_EQ(run.seed(), 1u);  // The default.
  EXPECT_EQ(run.error().code(), static_cast<int>(grpc::StatusCode::CANCELLED));
  EXPECT_EQ(run.spec().train().preset(), pb::PRESET_CL_RL);
  EXPECT_TRUE(run.latest_metrics().count("episode_return"));
  // Every streamed episode is stored.
  pb::GetMetricHistoryResponse hist;
  {
    pb::GetMetricHistoryRequest h;
    h.set_run(end.run());
    h.set_key("episode_return");
    ASSERT_TRUE(Call(*stubs_->runs, &RunStub::GetMetricHistory, h, &hist).ok());
  }
  EXPECT_GE(hist.total_points(), episodes_seen);
  EXPECT_EQ(hist.steps_size(), hist.total_points());
  EXPECT_EQ(hist.wall_time_s_size(), hist.total_points());
  {
    // Downsampled on the server: bucket means.
    pb::GetMetricHistoryRequest h;
    h.set_run(end.run());
    h.set_key("episode_return");
    h.set_max_points(2);
    pb::GetMetricHistoryResponse small;
    ASSERT_TRUE(Call(*stubs_->runs, &RunStub::GetMetricHistory, h, &small).ok());
    ASSERT_EQ(small.values_size(), 2);
    EXPECT_EQ(small.total_points(), hist.total_points());
    const int n = hist.values_size(), half = n / 2;
    double first = 0;
    for (int i = 0; i < half; ++i) first += hist.values(i);
    EXPECT_NEAR(small.values(0), first / half, 1e-9 * std::abs(first) + 1e-9);
    EXPECT_EQ(small.steps(1), hist.steps(n - 1));
  }
  {
    pb::GetJobRequest g;
    g.set_name(job.name());
    pb::Job j;
    ASSERT_TRUE(Call(*stubs_->jobs, &JobStub::GetJob, g, &j).ok());
    EXPECT_EQ(j.state(), pb::JOB_STATE_CANCELLED);
    EXPECT_EQ(j.last_sequence(), rest.back().sequence());
    pb::CancelJobRequest c;
    c.set_name(job.name());
    EXPECT_EQ(Call(*stubs_->jobs, &JobStub::CancelJob, c, &j).error_code(),
              grpc::StatusCode::FAILED_PRECONDITION);
  }

  // Evaluate the cancelled run's checkpoint for two laps: laps stored with their traces.
  pb::CreateJobRequest ev;
  pb::EvaluateJobSpec* e = ev.mutable_job()->mutable_spec()->mutable_evaluate();
  e->set_policy_run(end.run());
  e->mutable_track()->set_track("tracks/hairpin-1");
  e->set_centreline(true);
  e->set_laps(2);
  const pb::Job edone = RunToEnd(*stubs_, ev);
  ASSERT_EQ(edone.state(), pb::JOB_STATE_SUCCEEDED) << edone.error().message();
  EXPECT_EQ(edone.kind(), pb::JOB_KIND_EVALUATE);
  ASSERT_TRUE(edone.has_evaluate_result());
  ASSERT_EQ(edone.evaluate_result().laps_size(), 2);
  EXPECT_EQ(edone.evaluate_result().statistics().laps(), 2);
  // The job ends with the paper's columns in its progress line.
  EXPECT_NE(edone.progress_text().find("/2 laps completed"), std::string::npos)
      << edone.progress_text();
  EXPECT_NE(edone.progress_text().find("; sideslip max "), std::string::npos);
  EXPECT_NE(edone.progress_text().find(" deg; offset max "), std::string::npos);
  const pb::Run erun = GetRun(*stubs_, edone.run());
  EXPECT_TRUE(erun.latest_metrics().count("completion_rate"));
  EXPECT_TRUE(erun.latest_metrics().count("offset_max_m"));
  pb::GetLapRequest gl;
  gl.set_name(edone.evaluate_result().laps(0));
  pb::Lap lap;
  ASSERT_TRUE(Call(*stubs_->laps, &LapStub::GetLap, gl, &lap).ok());
  EXPECT_EQ(lap.name(), edone.evaluate_result().laps(0));
  EXPECT_EQ(lap.run(), edone.run());
  EXPECT_EQ(lap.method(), "cl-rl");
  EXPECT_NE(lap.end_reason(), pb::END_REASON_UNSPECIFIED);  // Every stored lap has ended.
  EXPECT_EQ(lap.statistics().laps(), 1);
  EXPECT_GT(lap.trace().rows(), 1);
  EXPECT_EQ(lap.trace().values_size(), lap.trace().rows() * lap.trace().columns_size());
  bool has_offset = false;
  for (const std::string& c : lap.trace().columns()) has_offset |= c == "offset_m";
  EXPECT_TRUE(has_offset);
}

// A train run keeps its best evaluation's policy beside its checkpoints; an evaluate job drives
// it by default, and the latest checkpoint when asked (EvaluateJobSpec.policy_checkpoint).
TEST_F(ServerTest, AnEvaluateJobDrivesTheRunsBestPolicyUnlessAskedForTheLatest) {
  StartServer();
  pb::CreateJobRequest req = TrainJob(pb::PRESET_CL_RL, "tracks/hairpin-1");
  req.mutable_job()->mutable_spec()->mutable_train()->set_episodes(20);  // Two evaluations.
  const pb::Job trained = RunToEnd(*stubs_, req);
  ASSERT_EQ(trained.state(), pb::JOB_STATE_SUCCEEDED) << trained.error().message();
  pb::GetMetricHistoryRequest h;
  h.set_run(trained.run());
  h.set_key("eval_laps_completed");
  pb::GetMetricHistoryResponse hist;
  ASSERT_TRUE(Call(*stubs_->runs, &RunStub::GetMetricHistory, h, &hist).ok());
  EXPECT_EQ(hist.total_points(), 2);  // After episodes 10 and 20, 5 laps each.
  h.set_key("eval_best");
  ASSERT_TRUE(Call(*stubs_->runs, &RunStub::GetMetricHistory, h, &hist).ok());
  ASSERT_GE(hist.total_points(), 1);  // The first evaluation is the best so far.
  EXPECT_EQ(hist.steps(0), 10);
  auto evaluate = [&](pb::PolicyCheckpoint which) {
    pb::CreateJobRequest ev;
    pb::EvaluateJobSpec* e = ev.mutable_job()->mutable_spec()->mutable_evaluate();
    e->set_policy_run(trained.run());
    e->mutable_track()->set_track("tracks/hairpin-1");
    e->set_centreline(true);
    e->set_laps(1);
    e->set_policy_checkpoint(which);
    const pb::Job done = RunToEnd(*stubs_, ev);
    EXPECT_EQ(done.state(), pb::JOB_STATE_SUCCEEDED) << done.error().message();
    return GetRun(*stubs_, done.run());
  };
  EXPECT_EQ(evaluate(pb::POLICY_CHECKPOINT_UNSPECIFIED).params().at("policy_checkpoint"), "best");
  EXPECT_EQ(evaluate(pb::POLICY_CHECKPOINT_BEST).params().at("policy_checkpoint"), "best");
  EXPECT_EQ(evaluate(pb::POLICY_CHECKPOINT_LATEST).params().at("policy_checkpoint"), "final");
  // It chooses among a run's policies: refused for the classical controller, and out of range.
  pb::CreateJobRequest bad;
  pb::EvaluateJobSpec* b = bad.mutable_job()->mutable_spec()->mutable_evaluate();
  b->set_classical(true);
  b->mutable_track()->set_track("tracks/hairpin-1");
  b->set_policy_checkpoint(pb::POLICY_CHECKPOINT_BEST);
  pb::Job refused;
  grpc::Status st = Call(*stubs_->jobs, &JobStub::CreateJob, bad, &refused);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(st.error_message().find("job.spec.evaluate.policy_checkpoint"), std::string::npos)
      << st.error_message();
  b->set_policy_run(trained.run());
  b->set_policy_checkpoint(static_cast<pb::PolicyCheckpoint>(7));
  st = Call(*stubs_->jobs, &JobStub::CreateJob, bad, &refused);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(st.error_message().find("7 is not a PolicyCheckpoint"), std::string::npos)
      << st.error_message();
}

// Remote steps equal a local env's steps bit for bit (same seed, same actions).
TEST_F(ServerTest, SessionStepsMatchALocalEnvAndBatchesWork) {
  StartServer();
  pb::CreateSessionRequest c = SessionOn("tracks/senato");
  c.mutable_session()->mutable_config()->set_seed(11);
  c.mutable_session()->mutable_config()->set_num_envs(4);
  pb::Session sess;
  {
    grpc::Status st = Call(*stubs_->sessions, &SessionStub::CreateSession, c, &sess);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  EXPECT_EQ(sess.name().rfind("sessions/", 0), 0u) << sess.name();
  EXPECT_EQ(sess.num_envs(), 4);
  EXPECT_GT(sess.control_period_s(), 0);
  EXPECT_GT(sess.track_length_m(), 100);
  EXPECT_TRUE(sess.has_create_time());
  EXPECT_TRUE(sess.has_expire_time());
  ASSERT_EQ(sess.observation_spec().low_size(), 38);
  ASSERT_EQ(sess.action_spec().names_size(), 2);
  // The preset's training env (TrainingEnvConfig: throttle from 0.3, docs/trainer.md).
  EXPECT_DOUBLE_EQ(sess.action_spec().low(1), TrainingEnvConfig().throttle_min);
  {
    // Step before Reset.
    pb::StepSessionRequest s;
    s.set_session(sess.name());
    for (int i = 0; i < 4; ++i) {
      s.add_actions(0.0);
      s.add_actions(0.7);
    }
    pb::StepSessionResponse r;
    EXPECT_EQ(Call(*stubs_->sessions, &SessionStub::StepSession, s, &r).error_code(),
              grpc::StatusCode::FAILED_PRECONDITION);
  }
  pb::ResetSessionResponse reset;
  {
    pb::ResetSessionRequest r;
    r.set_session(sess.name());
    ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::ResetSession, r, &reset).ok());
  }
  ASSERT_EQ(reset.obs_dim(), 38);
  ASSERT_EQ(reset.observations_size(), 4 * 38);

  // The same env locally: env 2 resets with seed 11 + 2.
  StatusOr<Track> track = LoadBuiltinTrack("senato");
  ASSERT_TRUE(track.ok());
  auto tr = std::make_shared<Track>(std::move(track).value());
  auto ref = std::make_shared<Reference>(*Reference::Centreline(*tr, SpeedProfileOptions()));
  EnvConfig local_config = TrainerConfig::ForPreset(TrainingPreset::kMltTgrl).env;
  local_config.random_start = false;  // The session's default: the start line.
  auto local = DriftEnv::Create(tr, ref, local_config);
  ASSERT_TRUE(local.ok());
  std::vector<double> obs;
  (*local)->Reset(13, &obs);
  for (int k = 0; k < 38; ++k) ASSERT_EQ(obs[k], reset.observations(2 * 38 + k));
  int steps = 0;
  for (int step = 0; step < 40; ++step) {
    const double steer = 0.1 * std::sin(0.2 * step), throttle = 0.65;
    pb::StepSessionRequest s;
    s.set_session(sess.name());
    for (int i = 0; i < 4; ++i) {
      s.add_actions(steer);
      s.add_actions(throttle);
    }
    pb::StepSessionResponse r;
    grpc::Status st = Call(*stubs_->sessions, &SessionStub::StepSession, s, &r);
    ASSERT_TRUE(st.ok()) << st.error_message();
    ++steps;
    const double a[2] = {steer, throttle};
    StepResult lr;
    ASSERT_TRUE((*local)->Step(a, 2, &lr).ok());
    ASSERT_EQ(r.obs_dim(), 38);
    ASSERT_EQ(r.rewards_size(), 4);
    ASSERT_EQ(r.end_reasons_size(), 4);
    EXPECT_EQ(r.rewards(2), lr.reward);
    for (int k = 0; k < 38; ++k) ASSERT_EQ(r.observations(2 * 38 + k), lr.observation[k]) << step;
    if (lr.terminated) break;
  }
  {
    pb::GetSessionRequest g;
    g.set_name(sess.name());
    pb::Session got;
    ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::GetSession, g, &got).ok());
    EXPECT_EQ(got.name(), sess.name());
    EXPECT_EQ(got.steps(), steps);
    EXPECT_EQ(got.num_envs(), 4);
    EXPECT_EQ(got.config().seed(), 11u);
    EXPECT_EQ(got.config().track().track(), "tracks/senato");
  }
  // Bad actions name the element; nothing moves.
  {
    pb::StepSessionRequest s;
    s.set_session(sess.name());
    for (int i = 0; i < 4; ++i) {
      s.add_actions(0.0);
      s.add_actions(i == 3 ? 1.5 : 0.7);
    }
    pb::StepSessionResponse r;
    grpc::Status st = Call(*stubs_->sessions, &SessionStub::StepSession, s, &r);
    ExpectBadField(st, "actions[7]", "out-of-range action");
    EXPECT_NE(st.error_message().find("env 3"), std::string::npos) << st.error_message();
  }
  {
    pb::ListSessionsResponse list;
    ASSERT_TRUE(
        Call(*stubs_->sessions, &SessionStub::ListSessions, pb::ListSessionsRequest(), &list).ok());
    ASSERT_EQ(list.sessions_size(), 1);
    EXPECT_EQ(list.sessions(0).name(), sess.name());
  }
  {
    pb::DeleteSessionRequest d;
    d.set_name(sess.name());
    pb::DeleteSessionResponse r;
    ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::DeleteSession, d, &r).ok());
    EXPECT_EQ(Call(*stubs_->sessions, &SessionStub::DeleteSession, d, &r).error_code(), kNotFound);
    pb::StepSessionRequest s;
    s.set_session(sess.name());
    pb::StepSessionResponse sr;
    EXPECT_EQ(Call(*stubs_->sessions, &SessionStub::StepSession, s, &sr).error_code(), kNotFound);
    pb::GetSessionRequest g;
    g.set_name(sess.name());
    pb::Session got;
    EXPECT_EQ(Call(*stubs_->sessions, &SessionStub::GetSession, g, &got).error_code(), kNotFound);
    pb::ListSessionsResponse list;
    ASSERT_TRUE(
        Call(*stubs_->sessions, &SessionStub::ListSessions, pb::ListSessionsRequest(), &list).ok());
    EXPECT_EQ(list.sessions_size(), 0);
  }
}

// The reward terms of a step: recomputed here from the observation's tracking errors and the
// speed with the paper's weights (docs/env.md), and summing to the step's reward; the end term
// is the paper's failure penalty on a crash.
TEST_F(ServerTest, StepRewardTermsRecomputeAndSumToTheReward) {
  StartServer();
  pb::CreateSessionRequest c = SessionOn("tracks/senato");
  c.mutable_session()->mutable_config()->set_num_envs(2);
  pb::Session sess;
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::CreateSession, c, &sess).ok());
  const std::vector<std::string> names(sess.reward_term_names().begin(),
                                       sess.reward_term_names().end());
  ASSERT_EQ(names, (std::vector<std::string>{"lateral", "heading", "sideslip", "speed", "end"}));
  pb::ResetSessionRequest reset;
  reset.set_session(sess.name());
  pb::ResetSessionResponse rr;
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &rr).ok());
  const double kDeg = 180.0 / M_PI;
  bool ended = false;
  for (int step = 0; step < 400 && !ended; ++step) {
    pb::StepSessionRequest s;
    s.set_session(sess.name());
    // Env 0 drives straight on; env 1 steers hard left at full throttle and crashes.
    s.add_actions(0.0);
    s.add_actions(0.7);
    s.add_actions(0.8);
    s.add_actions(1.0);
    pb::StepSessionResponse r;
    grpc::Status st = Call(*stubs_->sessions, &SessionStub::StepSession, s, &r);
    ASSERT_TRUE(st.ok()) << st.error_message();
    ASSERT_EQ(r.reward_terms_size(), 2 * 5);
    ASSERT_EQ(r.x_m_size(), 2);
    for (int e = 0; e < 2; ++e) {
      const double* o = r.observations().data() + e * r.obs_dim();
      const double* t = r.reward_terms().data() + e * 5;
      const double k = std::abs(r.speed_mps(e)) < 5.0 ? 0.5 : 1.0;  // K below 5 m/s.
      const double psi = o[2] * kDeg, beta = o[4] * kDeg;
      EXPECT_NEAR(t[0], k * 20 * std::exp(-o[0] * o[0] / 8.0), 1e-9) << step;
      EXPECT_NEAR(t[1], k * 40 * (2 * std::exp(-psi * psi / 3200.0) - 1), 1e-9) << step;
      EXPECT_NEAR(t[2], k * 20 * (2 * std::exp(-beta * beta / 3200.0) - 1), 1e-9) << step;
      EXPECT_NEAR(t[3], k * 40 * std::exp(-o[6] * o[6] / 5.0), 1e-9) << step;
      const bool failed = r.end_reasons(e) == pb::END_REASON_COLLISION ||
                          r.end_reasons(e) == pb::END_REASON_ROLLOVER ||
                          r.end_reasons(e) == pb::END_REASON_U_TURN;
      EXPECT_NEAR(t[4], failed ? -1e5 * std::exp(-0.05 * r.time_s(e)) : 0.0, 1e-6) << step;
      EXPECT_NEAR(t[0] + t[1] + t[2] + t[3] + t[4], r.rewards(e),
                  1e-9 * (1 + std::abs(r.rewards(e))))
          << step;
      if (r.terminated(e) || r.truncated(e)) {
        EXPECT_EQ(e, 1) << "the straight-on env ended at step " << step;
        EXPECT_TRUE(failed) << r.end_reasons(e);
        ended = true;
      }
    }
  }
  EXPECT_TRUE(ended) << "the hard-left env never crashed";
}

// ResetSessionRequest.options (issue 15): a start position lands where asked for this reset
// only; a new surface rebuilds every env (the session reports it, the centreline is re-profiled)
// and is refused for a subset of envs; bad options name their field, over the unary call and
// in-band on a stream. StepSessionRequest.reset_env_indices resets an ended env in the next step
// (reward 0, its action ignored) instead of stepping it.
TEST_F(ServerTest, ResetOptionsAndNextStepResets) {
  StartServer();
  pb::CreateSessionRequest c = SessionOn("tracks/senato");
  c.mutable_session()->mutable_config()->set_num_envs(2);
  c.mutable_session()->mutable_config()->set_max_steps(2);
  pb::Session sess;
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::CreateSession, c, &sess).ok());
  pb::ResetSessionRequest reset;
  reset.set_session(sess.name());
  reset.mutable_options()->set_start_s_m(120.0);
  pb::ResetSessionResponse rr;
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &rr).ok());
  ASSERT_EQ(rr.track_s_m_size(), 2);
  for (int e = 0; e < 2; ++e) {
    EXPECT_NEAR(rr.track_s_m(e), 120.0, 0.05);
    EXPECT_NEAR(rr.centreline_offset_m(e), 0.0, 0.05);
    EXPECT_GT(rr.speed_mps(e), 0.0);
  }
  reset.clear_options();
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &rr).ok());
  EXPECT_NEAR(rr.track_s_m(0), 0.0, 0.05);  // The start was that reset's only.
  const double lap_tarmac = sess.reference_lap_time_s();

  reset.mutable_options()->set_surface("surfaces/snow");
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &rr).ok());
  pb::GetSessionRequest get;
  get.set_name(sess.name());
  pb::Session now;
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::GetSession, get, &now).ok());
  EXPECT_EQ(now.surface(), "surfaces/snow");
  EXPECT_EQ(now.config().surface(), "surfaces/snow");
  EXPECT_GT(now.reference_lap_time_s(), 1.2 * lap_tarmac);  // Snow's centreline profile.

  pb::ResetSessionResponse bad;
  reset.add_env_indices(0);
  reset.mutable_options()->set_surface("surfaces/gravel");
  ExpectBadField(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &bad),
                 "options.surface", "a surface for one env of two");
  reset.clear_env_indices();
  reset.mutable_options()->set_surface("surfaces/lava");
  ExpectBadField(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &bad),
                 "options.surface", "an unknown surface");
  reset.clear_options();
  reset.mutable_options()->set_start_s_m(5000);
  grpc::Status st = Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &bad);
  ExpectBadField(st, "options.start_s_m", "a start beyond the track");
  EXPECT_EQ(st.error_message().rfind("options.start_s_m: 5000 is beyond the track's " +
                                         FormatNumber(sess.track_length_m()) + " m",
                                     0),
            0u)
      << st.error_message();
  reset.clear_options();
  reset.mutable_options()->set_reference("fast");
  ExpectBadField(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &bad),
                 "options.reference", "a reference that is no plan");
  reset.clear_options();
  reset.mutable_options()->set_start_fraction(1.5);
  {
    grpc::ClientContext ctx;
    auto stream = stubs_->sessions->StreamSession(&ctx);
    pb::SessionRequest req;
    *req.mutable_reset() = reset;
    pb::SessionResponse resp;
    ASSERT_TRUE(stream->Write(req) && stream->Read(&resp));
    ASSERT_TRUE(resp.has_error());
    EXPECT_EQ(resp.error().message(), "options.start_fraction: 1.5 is out of range [0, 1)");
    stream->WritesDone();
    EXPECT_TRUE(stream->Finish().ok());
  }
  // Still snow: no refusal changed the session.
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::GetSession, get, &now).ok());
  EXPECT_EQ(now.surface(), "surfaces/snow");

  // Next-step resets: both envs end at max_steps 2; the next step resets env 1 instead of
  // stepping it (its out-of-range action ignored) and env 0 stays ended, so it must be listed.
  reset.clear_options();
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &rr).ok());
  pb::StepSessionRequest step;
  step.set_session(sess.name());
  for (double a : {0.0, 0.7, 0.0, 0.7}) step.add_actions(a);
  pb::StepSessionResponse r;
  for (int k = 0; k < 2; ++k) {
    ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::StepSession, step, &r).ok());
  }
  EXPECT_TRUE(r.truncated(0) && r.truncated(1));
  EXPECT_EQ(r.final_observations_size(), 0);  // No auto_reset.
  step.set_actions(2, 9.0);
  step.add_reset_env_indices(1);
  EXPECT_EQ(Call(*stubs_->sessions, &SessionStub::StepSession, step, &r).error_code(),
            grpc::StatusCode::FAILED_PRECONDITION);  // Env 0 ended and is not listed.
  step.add_reset_env_indices(0);
  st = Call(*stubs_->sessions, &SessionStub::StepSession, step, &r);
  ASSERT_TRUE(st.ok()) << st.error_message();
  for (int e = 0; e < 2; ++e) {
    EXPECT_EQ(r.rewards(e), 0.0);
    EXPECT_FALSE(r.terminated(e) || r.truncated(e));
    EXPECT_EQ(r.end_reasons(e), pb::END_REASON_UNSPECIFIED);
    EXPECT_EQ(r.time_s(e), 0.0);
  }
  step.set_reset_env_indices(1, 1);
  ExpectBadField(Call(*stubs_->sessions, &SessionStub::StepSession, step, &r),
                 "reset_env_indices[1]", "an env listed twice");
}

// A lap driven in a session and saved with CreateLap: its statistics are the server's,
// recomputed here from a local twin env's step infos; it lists and reads back with the server's
// s_m and offset_m; bad traces name their field; the call needs the run scope (security test).
TEST_F(ServerTest, ALapDrivenInASessionIsSavedWithTheServersStatistics) {
  StartServer();
  pb::Session sess;
  ASSERT_TRUE(
      Call(*stubs_->sessions, &SessionStub::CreateSession, SessionOn("tracks/senato"), &sess).ok());
  pb::ResetSessionRequest reset;
  reset.set_session(sess.name());
  pb::ResetSessionResponse rr;
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::ResetSession, reset, &rr).ok());
  StatusOr<Track> track = LoadBuiltinTrack("senato");
  ASSERT_TRUE(track.ok());
  auto tr = std::make_shared<Track>(std::move(track).value());
  auto ref = std::make_shared<Reference>(*Reference::Centreline(*tr, SpeedProfileOptions()));
  EnvConfig local_config = TrainerConfig::ForPreset(TrainingPreset::kMltTgrl).env;
  local_config.random_start = false;
  auto local = DriftEnv::Create(tr, ref, local_config);
  ASSERT_TRUE(local.ok());
  std::vector<double> obs;
  (*local)->Reset(1, &obs);
  std::vector<StepInfo> infos;
  std::vector<double> x, y, speed, beta, time, heading, yaw;
  pb::EndReason end = pb::END_REASON_UNSPECIFIED;
  for (int step = 0; step < 120; ++step) {
    const double a[2] = {0.05 * std::sin(0.1 * step), 0.8};
    pb::StepSessionRequest s;
    s.set_session(sess.name());
    s.add_actions(a[0]);
    s.add_actions(a[1]);
    pb::StepSessionResponse r;
    ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::StepSession, s, &r).ok());
    StepResult lr;
    ASSERT_TRUE((*local)->Step(a, 2, &lr).ok());
    infos.push_back(lr.info);
    ASSERT_EQ(r.x_m(0), lr.info.x_m);
    ASSERT_EQ(r.y_m(0), lr.info.y_m);
    ASSERT_EQ(r.yaw_rad(0), lr.info.yaw_rad);
    x.push_back(r.x_m(0));
    y.push_back(r.y_m(0));
    yaw.push_back(r.yaw_rad(0));
    speed.push_back(r.speed_mps(0));
    beta.push_back(r.sideslip_rad(0));
    time.push_back(r.time_s(0));
    heading.push_back(r.observations(2));  // e_psi_rad.
    end = r.end_reasons(0);
    if (r.terminated(0) || r.truncated(0)) break;
  }
  ASSERT_GT(infos.size(), 10u);
  pb::CreateLapRequest req;
  pb::Lap* lap = req.mutable_lap();
  lap->set_track("tracks/senato");
  lap->set_method("python:e2e-test");
  lap->set_end_reason(end);
  pb::Trace* trace = lap->mutable_trace();
  trace->set_rows(static_cast<int>(x.size()));
  auto add = [&](const char* name, const std::vector<double>& v) {
    trace->add_columns(name);
    trace->mutable_values()->Add(v.begin(), v.end());
  };
  add("time_s", time);
  add("x_m", x);
  add("y_m", y);
  add("yaw_rad", yaw);
  add("speed_mps", speed);
  add("sideslip_rad", beta);
  add("heading_error_rad", heading);
  pb::Lap made;
  {
    grpc::Status st = Call(*stubs_->laps, &LapStub::CreateLap, req, &made);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  EXPECT_EQ(made.name().rfind("laps/", 0), 0u);
  EXPECT_EQ(made.method(), "python:e2e-test");
  EXPECT_EQ(made.track(), "senato");
  EXPECT_EQ(made.surface(), "surfaces/tarmac");
  EXPECT_FALSE(made.completed());
  EXPECT_EQ(made.trace().rows(), 0);  // Without its trace.
  // The paper's columns from the local env's infos (row 0 carries no duration).
  double speed_max = 0, beta_max = 0, yaw_max = 0, off_max = 0, t_sum = 0, v_int = 0, yaw_int = 0,
         off_int = 0;
  for (size_t i = 0; i < infos.size(); ++i) {
    const StepInfo& st = infos[i];
    speed_max = std::max(speed_max, st.speed_mps);
    beta_max = std::max(beta_max, std::abs(st.sideslip_rad) * 180 / M_PI);
    yaw_max = std::max(yaw_max, std::abs(st.heading_error_rad) * 180 / M_PI);
    if (std::abs(st.centreline_offset_m) > std::abs(off_max)) off_max = st.centreline_offset_m;
    if (i == 0) continue;
    const double dt = st.time_s - infos[i - 1].time_s;
    t_sum += dt;
    v_int += dt * st.speed_mps;
    yaw_int += dt * std::abs(st.heading_error_rad) * 180 / M_PI;
    off_int += dt * st.centreline_offset_m;
  }
  const pb::LapStatistics& got = made.statistics();
  EXPECT_NEAR(got.speed_max_mps(), speed_max, 1e-9);
  EXPECT_NEAR(got.speed_avg_mps(), v_int / t_sum, 1e-9);
  EXPECT_NEAR(got.sideslip_max_deg(), beta_max, 1e-9);
  EXPECT_NEAR(got.yaw_error_max_deg(), yaw_max, 1e-6);
  EXPECT_NEAR(got.yaw_error_avg_deg(), yaw_int / t_sum, 1e-6);
  EXPECT_NEAR(got.offset_max_m(), off_max, 1e-6);
  EXPECT_NEAR(got.offset_avg_m(), off_int / t_sum, 1e-6);
  {
    pb::ListLapsRequest l;
    l.set_method("python:e2e-test");
    pb::ListLapsResponse list;
    ASSERT_TRUE(Call(*stubs_->laps, &LapStub::ListLaps, l, &list).ok());
    ASSERT_EQ(list.laps_size(), 1);
    EXPECT_EQ(list.laps(0).name(), made.name());
    pb::GetLapRequest g;
    g.set_name(made.name());
    pb::Lap full;
    ASSERT_TRUE(Call(*stubs_->laps, &LapStub::GetLap, g, &full).ok());
    ASSERT_EQ(full.trace().rows(), static_cast<int>(infos.size()));
    ASSERT_EQ(full.trace().columns(0), "s_m");
    ASSERT_EQ(full.trace().columns(1), "offset_m");
    const int rows = full.trace().rows();
    for (int i = 0; i < rows; ++i) {
      EXPECT_NEAR(full.trace().values(i), infos[i].track_s_m, 1e-6) << i;
      EXPECT_NEAR(full.trace().values(rows + i), infos[i].centreline_offset_m, 1e-6) << i;
    }
  }
  // Bad laps name their field.
  auto refused = [&](const std::function<void(pb::Lap*)>& spoil, const std::string& field) {
    pb::CreateLapRequest bad = req;
    spoil(bad.mutable_lap());
    pb::Lap out;
    ExpectBadField(Call(*stubs_->laps, &LapStub::CreateLap, bad, &out), field, field);
  };
  refused([](pb::Lap* l) { l->set_method(""); }, "lap.method");
  refused([](pb::Lap* l) { l->set_method(std::string(65, 'm')); }, "lap.method");
  refused([](pb::Lap* l) { l->set_track(""); }, "lap.track");
  refused([](pb::Lap* l) { l->mutable_trace()->set_columns(3, "wobble"); }, "lap.trace.columns[3]");
  refused([](pb::Lap* l) { l->mutable_trace()->set_columns(3, "x_m"); }, "lap.trace.columns[3]");
  refused([](pb::Lap* l) { l->mutable_trace()->set_values(5, std::nan("")); }, "lap.trace.values");
  refused([](pb::Lap* l) { l->mutable_trace()->set_values(1, -1.0); }, "lap.trace.values");
  refused([](pb::Lap* l) { l->mutable_trace()->set_rows(1); }, "lap.trace.rows");
  refused([](pb::Lap* l) { l->mutable_trace()->mutable_values()->RemoveLast(); },
          "lap.trace.values");
  refused(
      [&](pb::Lap* l) {  // x_m moved 1 km off the track.
        for (size_t i = 0; i < x.size(); ++i)
          l->mutable_trace()->set_values(static_cast<int>(x.size() + i), x[i] + 1000);
      },
      "lap.trace.values");
  refused(
      [](pb::Lap* l) {  // A GOAL that covers a few metres.
        l->set_end_reason(pb::END_REASON_GOAL);
        l->set_lap_time_s(l->trace().values(l->trace().rows() - 1));
      },
      "lap.end_reason");
  refused([](pb::Lap* l) { l->set_lap_time_s(30); }, "lap.lap_time_s");
  refused([](pb::Lap* l) { l->set_end_reason(pb::END_REASON_NOT_CONVERGED); }, "lap.end_reason");
  refused([](pb::Lap* l) { l->set_run("runs/x"); }, "lap.run");
  for (const char* missing : {"tracks/nowhere", "runs/999"}) {
    pb::CreateLapRequest bad = req;
    if (missing[0] == 't')
      bad.mutable_lap()->set_track(missing);
    else
      bad.mutable_lap()->set_run(missing);
    pb::Lap out;
    EXPECT_EQ(Call(*stubs_->laps, &LapStub::CreateLap, bad, &out).error_code(), kNotFound)
        << missing;
  }
}

// StreamSession: the same resets and steps over one stream give bit-identical answers to the unary
// calls on a twin session; a bad request is answered in-band and the stream goes on.
TEST_F(ServerTest, StreamSessionMatchesUnaryCallsAndErrorsAreInBand) {
  StartServer();
  pb::CreateSessionRequest c = SessionOn("tracks/senato");
  c.mutable_session()->mutable_config()->set_seed(5);
  c.mutable_session()->mutable_config()->set_num_envs(3);
  c.mutable_session()->mutable_config()->set_auto_reset(true);
  pb::Session unary, streamed;
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::CreateSession, c, &unary).ok());
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::CreateSession, c, &streamed).ok());
  ASSERT_NE(unary.name(), streamed.name());

  // The script: a reset, steps, a partial reset with a seed, a bad step (an action out of range),
  // a request for an unknown session, more steps.
  std::vector<pb::SessionRequest> script;
  {
    pb::SessionRequest r;
    r.mutable_reset();
    script.push_back(r);
  }
  auto step = [&](int k, double throttle) {
    pb::SessionRequest r;
    for (int i = 0; i < 3; ++i) {
      r.mutable_step()->add_actions(0.2 * std::sin(0.1 * k + i));
      r.mutable_step()->add_actions(throttle);
    }
    return r;
  };
  for (int k = 0; k < 30; ++k) script.push_back(step(k, 0.8));
  {
    pb::SessionRequest r;
    r.mutable_reset()->add_env_indices(1);
    r.mutable_reset()->set_seed(0);
    script.push_back(r);
  }
  const size_t bad_step = script.size();
  script.push_back(step(0, 7.0));
  const size_t unknown = script.size();
  {
    pb::SessionRequest r;
    r.mutable_step()->set_session("sessions/0123456789abcdef");
    script.push_back(r);
  }
  for (int k = 30; k < 60; ++k) script.push_back(step(k, 0.8));

  // Unary calls on one session.
  std::vector<pb::SessionResponse> want;
  for (size_t i = 0; i < script.size(); ++i) {
    pb::SessionRequest r = script[i];
    pb::SessionResponse out;
    grpc::Status st;
    if (r.has_reset()) {
      r.mutable_reset()->set_session(unary.name());
      st = Call(*stubs_->sessions, &SessionStub::ResetSession, r.reset(), out.mutable_reset());
    } else {
      if (i != unknown) r.mutable_step()->set_session(unary.name());
      st = Call(*stubs_->sessions, &SessionStub::StepSession, r.step(), out.mutable_step());
    }
    if (!st.ok()) {
      out.mutable_error()->set_code(st.error_code());
      out.mutable_error()->set_message(st.error_message());
    }
    want.push_back(out);
  }
  ASSERT_EQ(want[bad_step].error().code(), static_cast<int>(kInvalid));
  ASSERT_EQ(want[unknown].error().code(), static_cast<int>(kNotFound));

  // The same over one stream on the twin, lock-step.
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
  auto stream = stubs_->sessions->StreamSession(&ctx);
  for (size_t i = 0; i < script.size(); ++i) {
    pb::SessionRequest r = script[i];
    if (r.has_reset()) r.mutable_reset()->set_session(streamed.name());
    if (r.has_step() && i != unknown) r.mutable_step()->set_session(streamed.name());
    ASSERT_TRUE(stream->Write(r)) << i;
    pb::SessionResponse got;
    ASSERT_TRUE(stream->Read(&got)) << "the stream ended at request " << i;
    if (want[i].has_error()) {
      ASSERT_TRUE(got.has_error()) << i << ": " << got.ShortDebugString();
      EXPECT_EQ(got.error().code(), want[i].error().code()) << i << ": " << got.error().message();
      if (i == bad_step) {
        EXPECT_NE(got.error().message().find("actions[1]"), std::string::npos)
            << got.error().message();
        EXPECT_EQ(got.error().message(), want[i].error().message());
      }
      continue;
    }
    ASSERT_EQ(got.response_case(), want[i].response_case()) << i << ": " << got.error().message();
    // Bit-identical: the same bytes on the wire.
    ASSERT_EQ(got.SerializeAsString(), want[i].SerializeAsString())
        << "request " << i << "\nstream: " << got.ShortDebugString().substr(0, 500)
        << "\nunary:  " << want[i].ShortDebugString().substr(0, 500);
  }
  ASSERT_TRUE(stream->WritesDone());
  pb::SessionResponse extra;
  EXPECT_FALSE(stream->Read(&extra));
  grpc::Status st = stream->Finish();
  EXPECT_TRUE(st.ok()) << st.error_message();

  // Both sessions counted their steps alike.
  pb::GetSessionRequest g;
  pb::Session a, b;
  g.set_name(unary.name());
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::GetSession, g, &a).ok());
  g.set_name(streamed.name());
  ASSERT_TRUE(Call(*stubs_->sessions, &SessionStub::GetSession, g, &b).ok());
  EXPECT_EQ(a.steps(), b.steps());
  EXPECT_GE(b.steps(), 60);
}

TEST_F(ServerTest, ThirtyTwoConcurrentSessionsAndTheQuota) {
  ServerOptions o;
  o.sessions.max_sessions = 32;
  StartServer(o);
  std::atomic<int> ok{0};
  std::vector<std::thread> threads;
  std::vector<std::string> names(32);
  for (int t = 0; t < 32; ++t) {
    threads.emplace_back([&, t] {
      pb::CreateSessionRequest c = SessionOn("tracks/straight");
      c.mutable_session()->mutable_config()->set_seed(t);
      c.mutable_session()->mutable_config()->set_auto_reset(true);
      pb::Session sess;
      if (!Call(*stubs_->sessions, &SessionStub::CreateSession, c, &sess).ok()) return;
      names[t] = sess.name();
      pb::ResetSessionRequest r;
      r.set_session(sess.name());
      pb::ResetSessionResponse rr;
      if (!Call(*stubs_->sessions, &SessionStub::ResetSession, r, &rr).ok()) return;
      for (int i = 0; i < 200; ++i) {
        pb::StepSessionRequest s;
        s.set_session(sess.name());
        s.add_actions(0.0);
        s.add_actions(1.0);
        pb::StepSessionResponse sr;
        if (!Call(*stubs_->sessions, &SessionStub::StepSession, s, &sr).ok()) return;
      }
      ++ok;
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(ok.load(), 32);
  {
    pb::Session sess;
    grpc::Status st =
        Call(*stubs_->sessions, &SessionStub::CreateSession, SessionOn("tracks/straight"), &sess);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << st.error_message();
  }
  pb::ServerInfo info;
  ASSERT_TRUE(
      Call(*stubs_->info, &InfoStub::GetServerInfo, pb::GetServerInfoRequest(), &info).ok());
  EXPECT_EQ(info.open_sessions(), 32);
  EXPECT_EQ(info.max_sessions(), 32);
  EXPECT_FALSE(info.version().empty());
  EXPECT_TRUE(info.has_start_time());
  // ListSessions pages through all 32, each once.
  pb::ListSessionsRequest l;
  l.set_page_size(10);
  int pages = 0;
  std::vector<std::string> listed =
      ListAll<SessionStub, pb::ListSessionsRequest, pb::ListSessionsResponse>(
          *stubs_->sessions, &SessionStub::ListSessions, l,
          [](const pb::ListSessionsResponse& r) { return NamesOf(r.sessions()); }, &pages);
  EXPECT_EQ(pages, 4);
  EXPECT_EQ(std::set<std::string>(listed.begin(), listed.end()),
            std::set<std::string>(names.begin(), names.end()));
  EXPECT_EQ(listed.size(), 32u);
}

TEST_F(ServerTest, IdleSessionsExpire) {
  ServerOptions o;
  o.sessions.idle_timeout_s = 0.2;
  StartServer(o);
  pb::Session sess;
  ASSERT_TRUE(
      Call(*stubs_->sessions, &SessionStub::CreateSession, SessionOn("tracks/straight"), &sess)
          .ok());
  EXPECT_DOUBLE_EQ(sess.idle_timeout_s(), 0.2);
  std::this_thread::sleep_for(std::chrono::milliseconds(800));
  pb::ResetSessionRequest r;
  r.set_session(sess.name());
  pb::ResetSessionResponse rr;
  grpc::Status st = Call(*stubs_->sessions, &SessionStub::ResetSession, r, &rr);
  EXPECT_EQ(st.error_code(), kNotFound);
  EXPECT_NE(st.error_message().find("expired"), std::string::npos) << st.error_message();
  pb::ListSessionsResponse list;
  ASSERT_TRUE(
      Call(*stubs_->sessions, &SessionStub::ListSessions, pb::ListSessionsRequest(), &list).ok());
  EXPECT_EQ(list.sessions_size(), 0);
}

TEST_F(ServerTest, AnIdleWorkerTakesAJobEvenWithQueueLimitZero) {
  ServerOptions o;
  o.jobs.workers = 1;
  o.jobs.queue_limit = 0;
  StartServer(o);
  EXPECT_EQ(RunToEnd(*stubs_, PlanJob("tracks/straight", 2.0)).state(), pb::JOB_STATE_SUCCEEDED);
}

TEST_F(ServerTest, AFullQueueIsResourceExhausted) {
  ServerOptions o;
  o.jobs.workers = 1;
  o.jobs.queue_limit = 1;
  StartServer(o);
  pb::CreateJobRequest req = TrainJob(pb::PRESET_CL_RL, "tracks/straight");
  req.mutable_job()->mutable_spec()->mutable_train()->set_episodes(100000);
  std::vector<std::string> names;
  grpc::Status last;
  for (int i = 0; i < 4; ++i) {
    pb::Job j;
    last = Call(*stubs_->jobs, &JobStub::CreateJob, req, &j);
    if (!last.ok()) break;
    names.push_back(j.name());
    std::this_thread::sleep_for(std::chrono::milliseconds(300));  // Let the worker take the first.
  }
  EXPECT_EQ(last.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_NE(last.error_message().find("queue is full"), std::string::npos) << last.error_message();
  EXPECT_EQ(names.size(), 2u);  // One running, one queued.
  for (const std::string& name : names) {
    pb::CancelJobRequest c;
    c.set_name(name);
    pb::Job j;
    EXPECT_TRUE(Call(*stubs_->jobs, &JobStub::CancelJob, c, &j).ok());
  }
}

// Every RPC refuses a bad request with its code and a message naming the field; INVALID_ARGUMENT
// carries the field's path in a google.rpc.BadRequest.
TEST_F(ServerTest, BadRequestsGetTheirStatusAndNameTheField) {
  StartServer();
  Stubs& s = *stubs_;
  // Sessions for the reset and step cases.
  pb::Session two, one;
  {
    pb::CreateSessionRequest c = SessionOn("tracks/straight");
    c.mutable_session()->mutable_config()->set_num_envs(2);
    ASSERT_TRUE(Call(*s.sessions, &SessionStub::CreateSession, c, &two).ok());
    ASSERT_TRUE(
        Call(*s.sessions, &SessionStub::CreateSession, SessionOn("tracks/straight"), &one).ok());
    pb::ResetSessionRequest r;
    r.set_session(one.name());
    pb::ResetSessionResponse rr;
    ASSERT_TRUE(Call(*s.sessions, &SessionStub::ResetSession, r, &rr).ok());
  }
  using Edit = std::function<void(pb::CreateJobRequest*)>;
  auto plan = [](const Edit& edit) {
    pb::CreateJobRequest r = PlanJob("tracks/senato", 2.0);
    edit(&r);
    return r;
  };
  auto train = [](const Edit& edit) {
    pb::CreateJobRequest r = TrainJob(pb::PRESET_MLT_TGRL, "tracks/senato");
    edit(&r);
    return r;
  };
  auto evaluate = [](const Edit& edit) {
    pb::CreateJobRequest r;
    pb::EvaluateJobSpec* e = r.mutable_job()->mutable_spec()->mutable_evaluate();
    e->set_classical(true);
    e->mutable_track()->set_track("tracks/senato");
    e->set_centreline(true);
    edit(&r);
    return r;
  };
  using SEdit = std::function<void(pb::SessionConfig*)>;
  auto session = [](const SEdit& edit) {
    pb::CreateSessionRequest r = SessionOn("tracks/straight");
    edit(r.mutable_session()->mutable_config());
    return r;
  };
  auto P = [](pb::CreateJobRequest* r) { return r->mutable_job()->mutable_spec()->mutable_plan(); };
  auto T = [](pb::CreateJobRequest* r) {
    return r->mutable_job()->mutable_spec()->mutable_train();
  };
  auto E = [](pb::CreateJobRequest* r) {
    return r->mutable_job()->mutable_spec()->mutable_evaluate();
  };
  auto create = [&](pb::CreateJobRequest r) { return Bind(s.jobs.get(), &JobStub::CreateJob, r); };
  auto create_session = [&](pb::CreateSessionRequest r) {
    return Bind(s.sessions.get(), &SessionStub::CreateSession, r);
  };
  auto reset = [&](const std::string& name, std::vector<int> envs) {
    pb::ResetSessionRequest r;
    r.set_session(name);
    for (int e : envs) r.add_env_indices(e);
    return Bind(s.sessions.get(), &SessionStub::ResetSession, r);
  };
  auto step = [&](const std::string& name, std::vector<double> actions) {
    pb::StepSessionRequest r;
    r.set_session(name);
    for (double a : actions) r.add_actions(a);
    return Bind(s.sessions.get(), &SessionStub::StepSession, r);
  };
  auto named = [](auto req, const std::string& name) {
    req.set_name(name);
    return req;
  };
  auto token = [](auto req) {
    req.set_page_token("zz");
    return req;
  };
  auto watch = [&](const std::string& name, int64_t after) {
    return std::function<grpc::Status()>([&s, name, after] {
      grpc::ClientContext c;
      c.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
      pb::WatchJobRequest r;
      r.set_name(name);
      r.set_after_sequence(after);
      auto reader = s.jobs->WatchJob(&c, r);
      pb::JobEvent e;
      while (reader->Read(&e)) {
      }
      return reader->Finish();
    });
  };
  pb::ListLapsRequest bad_laps;
  bad_laps.set_max_lap_time_s(-1);
  pb::ListLapsRequest bare_run_laps;
  bare_run_laps.set_run("5");
  pb::ListRunsRequest bad_kind_runs;
  bad_kind_runs.set_kind(static_cast<pb::JobKind>(17));
  pb::ListRunsRequest bare_experiment_runs;
  bare_experiment_runs.set_experiment("e2e");
  pb::ListJobsRequest bad_kind_jobs;
  bad_kind_jobs.set_kind(static_cast<pb::JobKind>(17));
  pb::ListJobsRequest bad_state_jobs;
  bad_state_jobs.set_state(static_cast<pb::JobState>(42));
  pb::ListJobsRequest negative_page_jobs;
  negative_page_jobs.set_page_size(-1);
  pb::ListJobsRequest bare_experiment_jobs;
  bare_experiment_jobs.set_experiment("e2e");
  pb::GetMetricHistoryRequest no_key;
  no_key.set_run("runs/1");
  pb::GetMetricHistoryRequest bare_run_history;
  bare_run_history.set_run("1");
  bare_run_history.set_key("episode_return");
  pb::GetMetricHistoryRequest negative_points;
  negative_points.set_run("runs/1");
  negative_points.set_key("episode_return");
  negative_points.set_max_points(-1);
  pb::ListTracksRequest negative_page_tracks;
  negative_page_tracks.set_page_size(-5);
  pb::StepSessionRequest huge_step;
  huge_step.set_session(std::string(70 << 20, 'x'));

  struct Case {
    std::string name;
    std::function<grpc::Status()> call;
    grpc::StatusCode code;
    std::string field;   // INVALID_ARGUMENT: the first violation's path ('|': alternatives).
    std::string needle;  // In the message.
  };
  const std::vector<Case> cases = {
      // JobService.CreateJob
      {"job without spec", create(pb::CreateJobRequest()), kInvalid, "job.spec", ""},
      {"plan without track", create(plan([&](auto* r) { P(r)->clear_track(); })), kInvalid,
       "job.spec.plan.track", ""},
      {"plan unknown track",
       create(plan([&](auto* r) { P(r)->mutable_track()->set_track("tracks/nowhere"); })),
       kNotFound, "", "tracks/nowhere"},
      {"plan bare track name",
       create(plan([&](auto* r) { P(r)->mutable_track()->set_track("senato"); })), kInvalid,
       "job.spec.plan.track.track", "senato"},
      {"plan malformed csv",
       create(plan([&](auto* r) { P(r)->mutable_track()->set_csv("x_m,y_m\n1,2,abc\n"); })),
       kInvalid, "job.spec.plan.track.csv", ""},
      {"plan oversized csv",
       create(plan([&](auto* r) { P(r)->mutable_track()->set_csv(std::string(9 << 20, '1')); })),
       kInvalid, "job.spec.plan.track.csv", ""},
      {"plan NaN mu", create(plan([&](auto* r) { P(r)->set_mu(std::nan("")); })), kInvalid,
       "job.spec.plan.mu", "nan"},
      {"plan negative ds", create(plan([&](auto* r) { P(r)->set_ds_m(-1); })), kInvalid,
       "job.spec.plan.ds_m", "-1"},
      {"plan zero ds", create(plan([&](auto* r) { P(r)->set_ds_m(0); })), kInvalid,
       "job.spec.plan.ds_m", ""},
      {"plan margin too large", create(plan([&](auto* r) { P(r)->set_boundary_margin_m(6); })),
       kInvalid, "job.spec.plan.boundary_margin_m", ""},
      {"plan zero outer iterations",
       create(plan([&](auto* r) { P(r)->set_max_outer_iterations(0); })), kInvalid,
       "job.spec.plan.max_outer_iterations", ""},
      {"plan too many threads", create(plan([&](auto* r) { P(r)->set_threads(65); })), kInvalid,
       "job.spec.plan.threads", "65"},
      {"bare experiment", create(plan([&](auto* r) { r->mutable_job()->set_experiment("e2e"); })),
       kInvalid, "job.experiment", ""},
      {"train without preset",
       create(train([&](auto* r) { T(r)->set_preset(pb::PRESET_UNSPECIFIED); })), kInvalid,
       "job.spec.train.preset", ""},
      {"train unknown preset",
       create(train([&](auto* r) { T(r)->set_preset(static_cast<pb::Preset>(17)); })), kInvalid,
       "job.spec.train.preset", ""},
      {"train unknown plan", create(train([&](auto* r) { T(r)->set_reference_plan("plans/999"); })),
       kNotFound, "", "plans/999"},
      {"train bare plan", create(train([&](auto* r) { T(r)->set_reference_plan("999"); })),
       kInvalid, "job.spec.train.reference_plan", ""},
      {"train bad stages", create(train([&](auto* r) {
         T(r)->set_stage2_episode(50);
         T(r)->set_stage3_episode(10);
       })),
       kInvalid, "job.spec.train.stage3_episode", ""},
      {"train negative episodes", create(train([&](auto* r) { T(r)->set_episodes(-1); })), kInvalid,
       "job.spec.train.episodes", "-1"},
      {"train zero checkpoint interval",
       create(train([&](auto* r) { T(r)->set_checkpoint_every(0); })), kInvalid,
       "job.spec.train.checkpoint_every", ""},
      {"train zero env-step budget", create(train([&](auto* r) { T(r)->set_max_env_steps(0); })),
       kInvalid, "job.spec.train.max_env_steps", "[1, 10000000000]"},
      {"train negative time budget",
       create(train([&](auto* r) { T(r)->set_max_train_time_s(-1); })), kInvalid,
       "job.spec.train.max_train_time_s", "-1"},
      {"train NaN time budget",
       create(train([&](auto* r) { T(r)->set_max_train_time_s(std::nan("")); })), kInvalid,
       "job.spec.train.max_train_time_s", "nan"},
      {"train time budget over a year",
       create(train([&](auto* r) { T(r)->set_max_train_time_s(31536001); })), kInvalid,
       "job.spec.train.max_train_time_s", "(0, 31536000]"},
      {"evaluate no controller", create(evaluate([&](auto* r) { E(r)->clear_controller(); })),
       kInvalid,
       "job.spec.evaluate.policy_run|job.spec.evaluate.controller|job.spec.evaluate.classical", ""},
      {"evaluate classical false", create(evaluate([&](auto* r) { E(r)->set_classical(false); })),
       kInvalid, "job.spec.evaluate.classical", ""},
      {"evaluate unknown run", create(evaluate([&](auto* r) { E(r)->set_policy_run("runs/42"); })),
       kNotFound, "", "runs/42"},
      {"evaluate bare run", create(evaluate([&](auto* r) { E(r)->set_policy_run("42"); })),
       kInvalid, "job.spec.evaluate.policy_run", ""},
      {"evaluate zero laps", create(evaluate([&](auto* r) { E(r)->set_laps(0); })), kInvalid,
       "job.spec.evaluate.laps", ""},
      {"evaluate randomisation above 0.5",
       create(evaluate([&](auto* r) { E(r)->set_randomisation(0.6); })), kInvalid,
       "job.spec.evaluate.randomisation", "[0, 0.5]"},
      {"evaluate unknown plan", create(evaluate([&](auto* r) {
         E(r)->set_centreline(false);
         E(r)->set_reference_plan("plans/5");
       })),
       kNotFound, "", "plans/5"},
      // JobService, the rest
      {"get unknown job",
       Bind(s.jobs.get(), &JobStub::GetJob, named(pb::GetJobRequest(), "jobs/77")), kNotFound, "",
       "jobs/77"},
      {"get bare job", Bind(s.jobs.get(), &JobStub::GetJob, named(pb::GetJobRequest(), "77")),
       kInvalid, "name", ""},
      {"get old-style job",
       Bind(s.jobs.get(), &JobStub::GetJob, named(pb::GetJobRequest(), "job-77")), kInvalid, "name",
       ""},
      {"get empty job", Bind(s.jobs.get(), &JobStub::GetJob, pb::GetJobRequest()), kInvalid, "name",
       ""},
      {"cancel unknown job",
       Bind(s.jobs.get(), &JobStub::CancelJob, named(pb::CancelJobRequest(), "jobs/77")), kNotFound,
       "", "jobs/77"},
      {"cancel bare job",
       Bind(s.jobs.get(), &JobStub::CancelJob, named(pb::CancelJobRequest(), "77")), kInvalid,
       "name", ""},
      {"list jobs bad token", Bind(s.jobs.get(), &JobStub::ListJobs, token(pb::ListJobsRequest())),
       kInvalid, "page_token", ""},
      {"list jobs negative page", Bind(s.jobs.get(), &JobStub::ListJobs, negative_page_jobs),
       kInvalid, "page_size", "-1"},
      {"list jobs bad kind", Bind(s.jobs.get(), &JobStub::ListJobs, bad_kind_jobs), kInvalid,
       "kind", ""},
      {"list jobs bad state", Bind(s.jobs.get(), &JobStub::ListJobs, bad_state_jobs), kInvalid,
       "state", ""},
      {"list jobs bare experiment", Bind(s.jobs.get(), &JobStub::ListJobs, bare_experiment_jobs),
       kInvalid, "experiment", ""},
      {"watch unknown job", watch("jobs/77", 0), kNotFound, "", "jobs/77"},
      {"watch bare job", watch("77", 0), kInvalid, "name", ""},
      // SessionService
      {"session without config",
       Bind(s.sessions.get(), &SessionStub::CreateSession, pb::CreateSessionRequest()), kInvalid,
       "session.config|session.config.track|session", ""},
      {"session unknown track",
       create_session(session([](auto* c) { c->mutable_track()->set_track("tracks/nowhere"); })),
       kNotFound, "", "tracks/nowhere"},
      {"session bare track",
       create_session(session([](auto* c) { c->mutable_track()->set_track("straight"); })),
       kInvalid, "session.config.track.track", ""},
      {"session too many envs", create_session(session([](auto* c) { c->set_num_envs(100000); })),
       kInvalid, "session.config.num_envs", "100000"},
      {"session zero envs", create_session(session([](auto* c) { c->set_num_envs(0); })), kInvalid,
       "session.config.num_envs", ""},
      {"session unknown preset",
       create_session(session([](auto* c) { c->set_preset(static_cast<pb::Preset>(17)); })),
       kInvalid, "session.config.preset", ""},
      {"session zero max steps", create_session(session([](auto* c) { c->set_max_steps(0); })),
       kInvalid, "session.config.max_steps", ""},
      {"session unknown plan",
       create_session(session([](auto* c) { c->set_reference_plan("plans/9"); })), kNotFound, "",
       "plans/9"},
      {"get unknown session",
       Bind(s.sessions.get(), &SessionStub::GetSession,
            named(pb::GetSessionRequest(), "sessions/00ff")),
       kNotFound, "", "sessions/00ff"},
      {"get bare session",
       Bind(s.sessions.get(), &SessionStub::GetSession, named(pb::GetSessionRequest(), "00ff")),
       kInvalid, "name", ""},
      {"delete unknown session",
       Bind(s.sessions.get(), &SessionStub::DeleteSession,
            named(pb::DeleteSessionRequest(), "sessions/00ff")),
       kNotFound, "", "sessions/00ff"},
      {"list sessions bad token",
       Bind(s.sessions.get(), &SessionStub::ListSessions, token(pb::ListSessionsRequest())),
       kInvalid, "page_token", ""},
      {"reset unknown session", reset("sessions/00ff", {}), kNotFound, "", "sessions/00ff"},
      {"reset bare session", reset("00ff", {}), kInvalid, "session", ""},
      {"reset duplicate env", reset(two.name(), {1, 1}), kInvalid, "env_indices[1]|env_indices",
       "twice"},
      {"reset env out of range", reset(two.name(), {0, 2}), kInvalid, "env_indices[1]", ""},
      {"reset too many envs", reset(one.name(), std::vector<int>(1000, 0)), kInvalid, "env_indices",
       "1000"},
      {"step unknown session", step("sessions/00ff", {0, 0.5}), kNotFound, "", "sessions/00ff"},
      {"step wrong action count", step(one.name(), {0, 0.5, 0}), kInvalid, "actions", "3"},
      {"step NaN action", step(one.name(), {std::nan(""), 0.5}), kInvalid, "actions[0]", "nan"},
      {"step oversized message", Bind(s.sessions.get(), &SessionStub::StepSession, huge_step),
       grpc::StatusCode::RESOURCE_EXHAUSTED, "", ""},
      // RunService
      {"unknown run", Bind(s.runs.get(), &RunStub::GetRun, named(pb::GetRunRequest(), "runs/5")),
       kNotFound, "", "runs/5"},
      {"bare run", Bind(s.runs.get(), &RunStub::GetRun, named(pb::GetRunRequest(), "5")), kInvalid,
       "name", ""},
      {"history without key", Bind(s.runs.get(), &RunStub::GetMetricHistory, no_key), kInvalid,
       "key", ""},
      {"history bare run", Bind(s.runs.get(), &RunStub::GetMetricHistory, bare_run_history),
       kInvalid, "run", ""},
      {"history negative points", Bind(s.runs.get(), &RunStub::GetMetricHistory, negative_points),
       kInvalid, "max_points", ""},
      {"runs bad kind", Bind(s.runs.get(), &RunStub::ListRuns, bad_kind_runs), kInvalid, "kind",
       ""},
      {"runs bare experiment", Bind(s.runs.get(), &RunStub::ListRuns, bare_experiment_runs),
       kInvalid, "experiment", ""},
      {"runs bad token", Bind(s.runs.get(), &RunStub::ListRuns, token(pb::ListRunsRequest())),
       kInvalid, "page_token", ""},
      {"experiments bad token",
       Bind(s.runs.get(), &RunStub::ListExperiments, token(pb::ListExperimentsRequest())), kInvalid,
       "page_token", ""},
      // LapService
      {"unknown lap", Bind(s.laps.get(), &LapStub::GetLap, named(pb::GetLapRequest(), "laps/3")),
       kNotFound, "", "laps/3"},
      {"bare lap", Bind(s.laps.get(), &LapStub::GetLap, named(pb::GetLapRequest(), "3")), kInvalid,
       "name", ""},
      {"laps negative limit", Bind(s.laps.get(), &LapStub::ListLaps, bad_laps), kInvalid,
       "max_lap_time_s", ""},
      {"laps bare run", Bind(s.laps.get(), &LapStub::ListLaps, bare_run_laps), kInvalid, "run", ""},
      {"laps bad token", Bind(s.laps.get(), &LapStub::ListLaps, token(pb::ListLapsRequest())),
       kInvalid, "page_token", ""},
      // PlanService
      {"unknown plan",
       Bind(s.plans.get(), &PlanStub::GetPlan, named(pb::GetPlanRequest(), "plans/3")), kNotFound,
       "", "plans/3"},
      {"bare plan", Bind(s.plans.get(), &PlanStub::GetPlan, named(pb::GetPlanRequest(), "3")),
       kInvalid, "name", ""},
      {"plans bad token", Bind(s.plans.get(), &PlanStub::ListPlans, token(pb::ListPlansRequest())),
       kInvalid, "page_token", ""},
      // TrackService
      {"unknown track",
       Bind(s.tracks.get(), &TrackStub::GetTrack, named(pb::GetTrackRequest(), "tracks/nowhere")),
       kNotFound, "", "nowhere"},
      {"bare track",
       Bind(s.tracks.get(), &TrackStub::GetTrack, named(pb::GetTrackRequest(), "senato")), kInvalid,
       "name", ""},
      {"tracks bad token",
       Bind(s.tracks.get(), &TrackStub::ListTracks, token(pb::ListTracksRequest())), kInvalid,
       "page_token", ""},
      {"tracks negative page", Bind(s.tracks.get(), &TrackStub::ListTracks, negative_page_tracks),
       kInvalid, "page_size", ""},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    grpc::Status st = c.call();
    EXPECT_EQ(st.error_code(), c.code) << c.name << ": " << st.error_message();
    EXPECT_NE(st.error_message().find(c.needle), std::string::npos)
        << c.name << ": " << st.error_message();
    EXPECT_LT(st.error_message().size(), 400u)
        << c.name << ": " << st.error_message().substr(0, 400);
    if (c.code == kInvalid && st.error_code() == kInvalid) ExpectBadField(st, c.field, c.name);
  }
  // Nothing was created by the refused requests, and the server is still serving.
  pb::ListJobsResponse jobs;
  ASSERT_TRUE(Call(*s.jobs, &JobStub::ListJobs, pb::ListJobsRequest(), &jobs).ok());
  EXPECT_EQ(jobs.jobs_size(), 0);
  pb::ServerInfo info;
  ASSERT_TRUE(Call(*s.info, &InfoStub::GetServerInfo, pb::GetServerInfoRequest(), &info).ok());
  EXPECT_EQ(info.open_sessions(), 2);
}

// Regression: an out-of-range integer was printed through a double ("1e+07").
TEST_F(ServerTest, OutOfRangeIntegersArePrintedAsIntegers) {
  StartServer();
  struct Case {
    std::function<grpc::Status()> call;
    std::string field, value;
  };
  pb::CreateJobRequest episodes = TrainJob(pb::PRESET_CL_RL, "tracks/straight");
  episodes.mutable_job()->mutable_spec()->mutable_train()->set_episodes(10000001);
  pb::CreateJobRequest checkpoint = TrainJob(pb::PRESET_CL_RL, "tracks/straight");
  checkpoint.mutable_job()->mutable_spec()->mutable_train()->set_checkpoint_every(20000000);
  pb::CreateJobRequest budget = TrainJob(pb::PRESET_CL_RL, "tracks/straight");
  budget.mutable_job()->mutable_spec()->mutable_train()->set_max_env_steps(10000000001);
  pb::CreateJobRequest laps;
  laps.mutable_job()->mutable_spec()->mutable_evaluate()->set_classical(true);
  laps.mutable_job()->mutable_spec()->mutable_evaluate()->mutable_track()->set_track(
      "tracks/straight");
  laps.mutable_job()->mutable_spec()->mutable_evaluate()->set_centreline(true);
  laps.mutable_job()->mutable_spec()->mutable_evaluate()->set_laps(1000000);
  pb::CreateSessionRequest envs = SessionOn("tracks/straight");
  envs.mutable_session()->mutable_config()->set_num_envs(2000000);
  const std::vector<Case> cases = {
      {Bind(stubs_->jobs.get(), &JobStub::CreateJob, episodes), "job.spec.train.episodes",
       "10000001"},
      {Bind(stubs_->jobs.get(), &JobStub::CreateJob, checkpoint), "job.spec.train.checkpoint_every",
       "20000000"},
      {Bind(stubs_->jobs.get(), &JobStub::CreateJob, budget), "job.spec.train.max_env_steps",
       "10000000001"},
      {Bind(stubs_->jobs.get(), &JobStub::CreateJob, laps), "job.spec.evaluate.laps", "1000000"},
      {Bind(stubs_->sessions.get(), &SessionStub::CreateSession, envs), "session.config.num_envs",
       "2000000"},
  };
  for (const Case& c : cases) {
    grpc::Status st = c.call();
    ExpectBadField(st, c.field, c.field);
    EXPECT_NE(st.error_message().find(c.value), std::string::npos) << st.error_message();
    EXPECT_EQ(st.error_message().find("e+"), std::string::npos) << st.error_message();
  }
}

// Regression: a long bogus input was echoed whole into the status message.
TEST_F(ServerTest, ALongBogusNameGivesAShortMessage) {
  StartServer();
  const std::string junk(10 * 1024, 'q');
  pb::CreateJobRequest track = PlanJob("tracks/" + junk, 2.0);
  pb::CreateJobRequest plan = TrainJob(pb::PRESET_MLT_TGRL, "tracks/senato");
  plan.mutable_job()->mutable_spec()->mutable_train()->set_reference_plan("plans/" + junk);
  pb::CreateJobRequest csv_name = PlanJob("tracks/senato", 2.0);
  csv_name.mutable_job()->mutable_spec()->mutable_plan()->mutable_track()->set_csv(
      "x_m,y_m\n1,2,abc\n");
  csv_name.mutable_job()->mutable_spec()->mutable_plan()->mutable_track()->set_csv_name(junk);
  pb::GetJobRequest job;
  job.set_name("jobs/" + junk);
  pb::GetTrackRequest get_track;
  get_track.set_name("tracks/" + junk);
  pb::GetSessionRequest session;
  session.set_name("sessions/" + junk);
  pb::GetRunRequest run;
  run.set_name(junk);
  const std::vector<std::pair<std::string, std::function<grpc::Status()>>> cases = {
      {"track", Bind(stubs_->jobs.get(), &JobStub::CreateJob, track)},
      {"reference plan", Bind(stubs_->jobs.get(), &JobStub::CreateJob, plan)},
      {"csv name", Bind(stubs_->jobs.get(), &JobStub::CreateJob, csv_name)},
      {"job", Bind(stubs_->jobs.get(), &JobStub::GetJob, job)},
      {"get track", Bind(stubs_->tracks.get(), &TrackStub::GetTrack, get_track)},
      {"session", Bind(stubs_->sessions.get(), &SessionStub::GetSession, session)},
      {"run", Bind(stubs_->runs.get(), &RunStub::GetRun, run)},
  };
  for (const auto& [what, call] : cases) {
    grpc::Status st = call();
    EXPECT_FALSE(st.ok()) << what;
    EXPECT_LT(st.error_message().size(), 300u)
        << what << ": " << st.error_message().size() << " bytes";
    for (const auto& [field, description] : FieldViolations(st)) {
      EXPECT_LT(field.size() + description.size(), 300u) << what;
    }
  }
}

// Regression: an explicit zero in an `optional` field was taken for "unset" (the default).
TEST_F(ServerTest, APlanWithZeroBoundaryMarginGetsAZeroMargin) {
  StartServer();
  pb::CreateJobRequest req = PlanJob("tracks/straight", 2.0);
  req.mutable_job()->mutable_spec()->mutable_plan()->set_boundary_margin_m(0.0);
  const pb::Job done = RunToEnd(*stubs_, req);
  ASSERT_EQ(done.state(), pb::JOB_STATE_SUCCEEDED) << done.error().message();
  pb::GetPlanRequest g;
  g.set_name(done.plan_result().plan());
  pb::Plan plan;
  ASSERT_TRUE(Call(*stubs_->plans, &PlanStub::GetPlan, g, &plan).ok());
  EXPECT_EQ(plan.summary().boundary_margin_m(), 0.0);
  const pb::Run run = GetRun(*stubs_, done.run());
  ASSERT_TRUE(run.params().count("boundary_margin_m")) << run.ShortDebugString().substr(0, 1000);
  EXPECT_EQ(std::stod(run.params().at("boundary_margin_m")), 0.0)
      << run.params().at("boundary_margin_m");
  EXPECT_TRUE(run.spec().plan().has_boundary_margin_m());
  EXPECT_EQ(run.spec().plan().boundary_margin_m(), 0.0);
}

TEST_F(ServerTest, SeedZeroIsHonouredAndZeroEpisodesTrainsNone) {
  StartServer();
  pb::CreateJobRequest req = TrainJob(pb::PRESET_CL_RL, "tracks/straight");
  req.mutable_job()->mutable_spec()->mutable_train()->set_seed(0);
  req.mutable_job()->mutable_spec()->mutable_train()->set_episodes(0);
  const pb::Job done = RunToEnd(*stubs_, req);
  ASSERT_EQ(done.state(), pb::JOB_STATE_SUCCEEDED) << done.error().message();
  EXPECT_EQ(done.train_result().episodes_done(), 0);
  const pb::Run run = GetRun(*stubs_, done.run());
  EXPECT_EQ(run.seed(), 0u);
  ASSERT_TRUE(run.params().count("episodes")) << run.ShortDebugString().substr(0, 1000);
  EXPECT_EQ(run.params().at("episodes"), "0");
  EXPECT_FALSE(run.latest_metrics().count("episode_return"));
  pb::GetMetricHistoryRequest h;
  h.set_run(done.run());
  h.set_key("episode_return");
  pb::GetMetricHistoryResponse hist;
  grpc::Status st = Call(*stubs_->runs, &RunStub::GetMetricHistory, h, &hist);
  if (st.ok()) {
    EXPECT_EQ(hist.total_points(), 0);
  }

  // An evaluate job with seed 0 too.
  pb::CreateJobRequest ev;
  pb::EvaluateJobSpec* e = ev.mutable_job()->mutable_spec()->mutable_evaluate();
  e->set_classical(true);
  e->mutable_track()->set_track("tracks/straight");
  e->set_centreline(true);
  e->set_laps(1);
  e->set_seed(0);
  const pb::Job edone = RunToEnd(*stubs_, ev);
  ASSERT_EQ(edone.state(), pb::JOB_STATE_SUCCEEDED) << edone.error().message();
  EXPECT_EQ(GetRun(*stubs_, edone.run()).seed(), 0u);
  EXPECT_EQ(edone.evaluate_result().laps_size(), 1);
}

// A budget of env steps ends the job at exactly that many steps (episodes unset: no limit), with
// a checkpoint; resuming the run takes the budget as the new total, and refuses a spent one.
TEST_F(ServerTest, ATrainJobStopsAtItsEnvStepBudgetAndResumesToANewTotal) {
  StartServer();
  pb::CreateJobRequest req = TrainJob(pb::PRESET_CL_RL, "tracks/straight");
  req.mutable_job()->mutable_spec()->mutable_train()->set_max_env_steps(50);
  const pb::Job done = RunToEnd(*stubs_, req);
  ASSERT_EQ(done.state(), pb::JOB_STATE_SUCCEEDED) << done.error().message();
  EXPECT_EQ(done.train_result().env_steps(), 50);
  EXPECT_TRUE(done.train_result().has_checkpoint());
  EXPECT_NE(done.progress_text().find("budget spent"), std::string::npos) << done.progress_text();
  const pb::Run run = GetRun(*stubs_, done.run());
  EXPECT_EQ(run.params().at("max_env_steps"), "50");
  EXPECT_EQ(run.params().at("episodes"), "10000000");

  pb::CreateJobRequest resume;
  resume.mutable_job()->mutable_spec()->mutable_train()->set_resume_run(done.run());
  resume.mutable_job()->mutable_spec()->mutable_train()->set_max_env_steps(50);
  pb::Job refused;
  grpc::Status st = Call(*stubs_->jobs, &JobStub::CreateJob, resume, &refused);
  ExpectBadField(st, "job.spec.train.max_env_steps", "resume with a spent budget");
  EXPECT_NE(st.error_message().find("50 of 50"), std::string::npos) << st.error_message();
  resume.mutable_job()->mutable_spec()->mutable_train()->set_max_env_steps(120);
  const pb::Job more = RunToEnd(*stubs_, resume);
  ASSERT_EQ(more.state(), pb::JOB_STATE_SUCCEEDED) << more.error().message();
  EXPECT_EQ(more.run(), done.run());
  EXPECT_EQ(more.train_result().env_steps(), 120);
}

// The NMPC as an evaluate job (docs/nmpc.md): it tracks a stored plan's states and controls, its
// laps are stored as method "nmpc", and a centreline reference is refused (it needs a plan).
TEST_F(ServerTest, AnNmpcEvaluateJobTracksAStoredPlan) {
  StartServer();
  // Planned as the server plans a tracking reference: 0.5 m corner clearance (the 5 cm default
  // of a lap-time plan leaves the plant's model gap no room).
  pb::CreateJobRequest plan = PlanJob("tracks/hairpin-1", 2.0);
  plan.mutable_job()->mutable_spec()->mutable_plan()->set_boundary_margin_m(0.5);
  const pb::Job planned = RunToEnd(*stubs_, plan);
  ASSERT_EQ(planned.state(), pb::JOB_STATE_SUCCEEDED) << planned.error().message();
  pb::CreateJobRequest ev;
  pb::EvaluateJobSpec* e = ev.mutable_job()->mutable_spec()->mutable_evaluate();
  e->set_nmpc(true);
  e->mutable_track()->set_track("tracks/hairpin-1");
  e->set_reference_plan(planned.plan_result().plan());
  e->set_laps(1);
  const pb::Job done = RunToEnd(*stubs_, ev);
  ASSERT_EQ(done.state(), pb::JOB_STATE_SUCCEEDED) << done.error().message();
  ASSERT_EQ(done.evaluate_result().laps_size(), 1);
  EXPECT_EQ(done.evaluate_result().statistics().completed_laps(), 1);
  pb::GetLapRequest g;
  g.set_name(done.evaluate_result().laps(0));
  pb::Lap lap;
  ASSERT_TRUE(Call(*stubs_->laps, &LapStub::GetLap, g, &lap).ok());
  EXPECT_EQ(lap.method(), "nmpc");
  EXPECT_TRUE(lap.completed()) << lap.end_reason();
  // Within 10 % of the plan it tracked (a lap of the plant, not of the planning model).
  EXPECT_LT(lap.lap_time_s(), 1.10 * planned.plan_result().lap_time_s());
  EXPECT_EQ(GetRun(*stubs_, done.run()).params().at("controller"), "nmpc");
  pb::CreateJobRequest bad = ev;
  bad.mutable_job()->mutable_spec()->mutable_evaluate()->clear_reference_plan();
  bad.mutable_job()->mutable_spec()->mutable_evaluate()->set_centreline(true);
  pb::Job out;
  ExpectBadField(Call(*stubs_->jobs, &JobStub::CreateJob, bad, &out),
                 "job.spec.evaluate.centreline", "nmpc with a centreline");
}

// Page tokens continue where the page ended (not at an offset) and are bound to their filter.
TEST_F(ServerTest, PageTokensAreStableUnderInsertsAndBoundToTheirFilter) {
  StartServer();
  std::vector<std::string> created;
  auto create = [&] {
    pb::Job j;
    grpc::Status st = Call(*stubs_->jobs, &JobStub::CreateJob, PlanJob("tracks/straight", 2.0), &j);
    EXPECT_TRUE(st.ok()) << st.error_message();
    created.push_back(j.name());
  };
  for (int i = 0; i < 3; ++i) create();
  pb::ListJobsRequest l;
  l.set_page_size(2);
  pb::ListJobsResponse page1;
  ASSERT_TRUE(Call(*stubs_->jobs, &JobStub::ListJobs, l, &page1).ok());
  ASSERT_EQ(page1.jobs_size(), 2);
  EXPECT_EQ(page1.jobs(0).name(), created[2]);  // Newest first.
  EXPECT_EQ(page1.jobs(1).name(), created[1]);
  EXPECT_FALSE(page1.jobs(0).has_spec());
  ASSERT_FALSE(page1.next_page_token().empty());
  create();  // An insert between the pages.
  l.set_page_token(page1.next_page_token());
  pb::ListJobsResponse page2;
  ASSERT_TRUE(Call(*stubs_->jobs, &JobStub::ListJobs, l, &page2).ok());
  ASSERT_EQ(page2.jobs_size(), 1) << "a duplicate or a gap: " << page2.ShortDebugString();
  EXPECT_EQ(page2.jobs(0).name(), created[0]);
  EXPECT_TRUE(page2.next_page_token().empty());

  // The token with another filter.
  pb::ListJobsRequest other = l;
  other.set_kind(pb::JOB_KIND_PLAN);
  pb::ListJobsResponse r;
  ExpectBadField(Call(*stubs_->jobs, &JobStub::ListJobs, other, &r), "page_token",
                 "token with a kind");
  other = l;
  other.set_experiment("experiments/default");
  ExpectBadField(Call(*stubs_->jobs, &JobStub::ListJobs, other, &r), "page_token",
                 "token with an experiment");
  // A page size beyond 1000 is capped, not refused.
  pb::ListJobsRequest big;
  big.set_page_size(5000);
  grpc::Status st = Call(*stubs_->jobs, &JobStub::ListJobs, big, &r);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(r.jobs_size(), 4);
}

// Every List method pages: page size 1 walks the same items in the same order as one big page.
TEST_F(ServerTest, EveryListMethodPages) {
  StartServer();
  for (const char* experiment : {"experiments/a", "experiments/b", "experiments/c"}) {
    pb::CreateJobRequest req = PlanJob("tracks/straight", 2.0);
    req.mutable_job()->set_experiment(experiment);
    ASSERT_EQ(RunToEnd(*stubs_, req).state(), pb::JOB_STATE_SUCCEEDED);
  }
  for (int i = 0; i < 3; ++i) {
    pb::Session sess;
    ASSERT_TRUE(
        Call(*stubs_->sessions, &SessionStub::CreateSession, SessionOn("tracks/straight"), &sess)
            .ok());
  }
  auto check = [](const std::string& what, int min_items, auto list) {
    SCOPED_TRACE(what);
    int pages_small = 0, pages_big = 0;
    const std::vector<std::string> small = list(1, &pages_small);
    const std::vector<std::string> big = list(1000, &pages_big);
    EXPECT_GE(static_cast<int>(big.size()), min_items);
    EXPECT_EQ(pages_big, 1);
    EXPECT_EQ(small, big);
    EXPECT_EQ(pages_small, static_cast<int>(big.size()));
    EXPECT_EQ(std::set<std::string>(big.begin(), big.end()).size(), big.size());  // No duplicates.
  };
  Stubs& s = *stubs_;
  check("ListExperiments", 3, [&](int size, int* pages) {
    pb::ListExperimentsRequest r;
    r.set_page_size(size);
    return ListAll<RunStub, pb::ListExperimentsRequest, pb::ListExperimentsResponse>(
        *s.runs, &RunStub::ListExperiments, r,
        [](const pb::ListExperimentsResponse& x) { return NamesOf(x.experiments()); }, pages);
  });
  check("ListRuns", 3, [&](int size, int* pages) {
    pb::ListRunsRequest r;
    r.set_page_size(size);
    return ListAll<RunStub, pb::ListRunsRequest, pb::ListRunsResponse>(
        *s.runs, &RunStub::ListRuns, r,
        [](const pb::ListRunsResponse& x) { return NamesOf(x.runs()); }, pages);
  });
  check("ListJobs", 3, [&](int size, int* pages) {
    pb::ListJobsRequest r;
    r.set_page_size(size);
    return ListAll<JobStub, pb::ListJobsRequest, pb::ListJobsResponse>(
        *s.jobs, &JobStub::ListJobs, r,
        [](const pb::ListJobsResponse& x) { return NamesOf(x.jobs()); }, pages);
  });
  check("ListLaps", 3, [&](int size, int* pages) {  // Equal lap times: the order needs a tie-break.
    pb::ListLapsRequest r;
    r.set_page_size(size);
    return ListAll<LapStub, pb::ListLapsRequest, pb::ListLapsResponse>(
        *s.laps, &LapStub::ListLaps, r,
        [](const pb::ListLapsResponse& x) { return NamesOf(x.laps()); }, pages);
  });
  check("ListPlans", 3, [&](int size, int* pages) {
    pb::ListPlansRequest r;
    r.set_page_size(size);
    return ListAll<PlanStub, pb::ListPlansRequest, pb::ListPlansResponse>(
        *s.plans, &PlanStub::ListPlans, r,
        [](const pb::ListPlansResponse& x) { return NamesOf(x.plans()); }, pages);
  });
  check("ListTracks", 3, [&](int size, int* pages) {
    pb::ListTracksRequest r;
    r.set_page_size(size);
    return ListAll<TrackStub, pb::ListTracksRequest, pb::ListTracksResponse>(
        *s.tracks, &TrackStub::ListTracks, r,
        [](const pb::ListTracksResponse& x) { return NamesOf(x.tracks()); }, pages);
  });
  check("ListSessions", 3, [&](int size, int* pages) {
    pb::ListSessionsRequest r;
    r.set_page_size(size);
    return ListAll<SessionStub, pb::ListSessionsRequest, pb::ListSessionsResponse>(
        *s.sessions, &SessionStub::ListSessions, r,
        [](const pb::ListSessionsResponse& x) { return NamesOf(x.sessions()); }, pages);
  });
  // A filtered walk: one experiment's runs.
  pb::ListRunsRequest r;
  r.set_experiment("experiments/b");
  pb::ListRunsResponse runs;
  ASSERT_TRUE(Call(*s.runs, &RunStub::ListRuns, r, &runs).ok());
  ASSERT_EQ(runs.runs_size(), 1);
  EXPECT_EQ(runs.runs(0).experiment(), "experiments/b");
  // Tracks are by name, with their resource names.
  pb::GetTrackRequest g;
  g.set_name("tracks/senato");
  pb::Track senato;
  ASSERT_TRUE(Call(*s.tracks, &TrackStub::GetTrack, g, &senato).ok());
  EXPECT_EQ(senato.name(), "tracks/senato");
  EXPECT_TRUE(senato.closed());
  EXPECT_GT(senato.length_m(), 100);
  // Its centreline, as the server uses it: against the track loaded here (positions on the
  // path, widths), rows a metre or so apart, and the edges the widths give inside 10 m.
  const pb::Trace& c = senato.centreline();
  ASSERT_EQ(c.columns_size(), 6);
  EXPECT_EQ(c.columns(0), "s_m");
  EXPECT_EQ(c.columns(4), "width_left_m");
  const int rows = c.rows();
  ASSERT_GE(rows, static_cast<int>(senato.length_m()));
  ASSERT_EQ(c.values_size(), 6 * rows);
  const Track local = LoadBuiltinTrack("senato").value();
  for (int i = 0; i < rows; i += 37) {
    const double s_m = c.values(i), x = c.values(rows + i), y = c.values(2 * rows + i);
    const Eigen::Vector2d p = local.centreline().Position(s_m);
    EXPECT_NEAR(x, p.x(), 1e-9);
    EXPECT_NEAR(y, p.y(), 1e-9);
    EXPECT_NEAR(c.values(4 * rows + i), local.WidthLeft(s_m), 1e-12);
    EXPECT_GT(c.values(5 * rows + i), 0.5);
    if (i > 0) {
      const double step = std::hypot(x - c.values(rows + i - 1), y - c.values(2 * rows + i - 1));
      EXPECT_NEAR(step, senato.length_m() / rows, 0.05);
    }
  }
  // ListTracks leaves it out.
  pb::ListTracksResponse listed;
  ASSERT_TRUE(Call(*s.tracks, &TrackStub::ListTracks, pb::ListTracksRequest(), &listed).ok());
  ASSERT_GT(listed.tracks_size(), 0);
  EXPECT_EQ(listed.tracks(0).centreline().rows(), 0);
}

// grpc.health.v1.Health/Check. No C++ stub of health.proto ships with Debian's gRPC, so the call
// goes through wire-compatible well-known types: HealthCheckRequest{string service = 1} is a
// StringValue and HealthCheckResponse{ServingStatus status = 1} an Int32Value.
grpc::Status HealthCheck(const std::shared_ptr<grpc::Channel>& channel, const std::string& service,
                         int* serving_status) {
  static const grpc::internal::RpcMethod kCheck("/grpc.health.v1.Health/Check",
                                                grpc::internal::RpcMethod::NORMAL_RPC);
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  google::protobuf::StringValue req;
  req.set_value(service);
  google::protobuf::Int32Value resp;
  grpc::Status st = grpc::internal::BlockingUnaryCall(channel.get(), kCheck, &ctx, req, &resp);
  *serving_status = resp.value();
  return st;
}

TEST_F(ServerTest, HealthIsServingPerServiceName) {
  StartServer();
  constexpr int kServing = 1;
  for (const char* service :
       {"", "driftlab.v1.JobService", "driftlab.v1.RunService", "driftlab.v1.PlanService",
        "driftlab.v1.LapService", "driftlab.v1.SessionService", "driftlab.v1.TrackService",
        "driftlab.v1.InfoService"}) {
    int status = -1;
    grpc::Status st = HealthCheck(stubs_->channel, service, &status);
    ASSERT_TRUE(st.ok()) << "'" << service << "': " << st.error_message();
    EXPECT_EQ(status, kServing) << "'" << service << "'";
  }
  int status = -1;
  EXPECT_EQ(HealthCheck(stubs_->channel, "driftlab.v1.Jobs", &status).error_code(), kNotFound);
}

// ----- studies (server/studies.h) -------------------------------------------------------------

pb::Study GetStudy(Stubs& s, const std::string& name) {
  pb::GetStudyRequest r;
  r.set_name(name);
  pb::Study study;
  grpc::Status st = Call(*s.studies, &StudyStub::GetStudy, r, &study);
  EXPECT_TRUE(st.ok()) << name << ": " << st.error_message();
  return study;
}

pb::Job GetJobOf(Stubs& s, const std::string& name) {
  pb::GetJobRequest r;
  r.set_name(name);
  pb::Job job;
  grpc::Status st = Call(*s.jobs, &JobStub::GetJob, r, &job);
  EXPECT_TRUE(st.ok()) << name << ": " << st.error_message();
  return job;
}

// Polls the study until `done` holds (or `timeout_s` passes: the last state is returned).
pb::Study WaitStudy(Stubs& s, const std::string& name,
                    const std::function<bool(const pb::Study&)>& done, double timeout_s = 180) {
  const auto deadline = Clock::now() + std::chrono::duration<double>(timeout_s);
  pb::Study study;
  while (Clock::now() < deadline) {
    study = GetStudy(s, name);
    if (done(study)) return study;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ADD_FAILURE() << name << " did not get there in " << timeout_s << " s";
  return study;
}

bool Ended(const pb::Study& s) { return s.state() != pb::STUDY_STATE_RUNNING; }

const pb::StudyCell* CellOf(const pb::Study& s, const std::string& method) {
  for (const pb::StudyCell& c : s.cells()) {
    if (c.method() == method) return &c;
  }
  return nullptr;
}

// A train cell is training and its run has a checkpoint (a restart or cancel resumes from it).
std::function<bool(const pb::Study&)> TrainingWithCheckpoint(Stubs& s, const std::string& method) {
  return [&s, method](const pb::Study& st) {
    const pb::StudyCell* c = CellOf(st, method);
    if (!c || c->state() != pb::STUDY_CELL_STATE_TRAINING || c->train_run().empty()) return false;
    return GetRun(s, c->train_run()).has_checkpoint();
  };
}

pb::CreateStudyRequest TinyStudy(const std::vector<std::string>& methods,
                                 const std::string& surface, int64_t env_steps) {
  pb::CreateStudyRequest r;
  pb::StudySpec* spec = r.mutable_study()->mutable_spec();
  for (const std::string& m : methods) spec->add_methods(m);
  spec->add_tracks()->mutable_track()->set_track("tracks/hairpin");
  spec->add_surfaces(surface);
  spec->set_train_env_steps(env_steps);
  spec->set_eval_laps(2);
  spec->set_checkpoint_every(3);
  spec->set_max_parallel_jobs(1);
  return r;
}

TEST_F(ServerTest, StudySpecsAreValidatedNamingTheField) {
  StartServer();
  const pb::CreateStudyRequest good = TinyStudy({"plan", "cl-rl"}, "gravel", 100);
  struct Case {
    std::string what, field;
    std::function<void(pb::StudySpec*)> edit;
  };
  const std::vector<Case> cases = {
      {"no methods", "study.spec.methods", [](pb::StudySpec* s) { s->clear_methods(); }},
      {"unknown method", "study.spec.methods[1]",
       [](pb::StudySpec* s) { s->set_methods(1, "ppo"); }},
      {"a method twice", "study.spec.methods[2]", [](pb::StudySpec* s) { s->add_methods("plan"); }},
      {"no tracks", "study.spec.tracks", [](pb::StudySpec* s) { s->clear_tracks(); }},
      {"zero seeds", "study.spec.tracks[0].seeds",
       [](pb::StudySpec* s) { s->mutable_tracks(0)->set_seeds(0); }},
      {"unknown surface", "study.spec.surfaces[0]",
       [](pb::StudySpec* s) { s->set_surfaces(0, "lava"); }},
      {"no budget", "study.spec.train_env_steps", [](pb::StudySpec* s) { s->clear_budget(); }},
      {"zero env steps", "study.spec.train_env_steps",
       [](pb::StudySpec* s) { s->set_train_env_steps(0); }},
      {"negative time", "study.spec.train_time_s",
       [](pb::StudySpec* s) { s->set_train_time_s(-1); }},
      {"zero laps", "study.spec.eval_laps", [](pb::StudySpec* s) { s->set_eval_laps(0); }},
      {"zero parallel", "study.spec.max_parallel_jobs",
       [](pb::StudySpec* s) { s->set_max_parallel_jobs(0); }},
      {"randomisation above 0.5", "study.spec.eval_randomisation",
       [](pb::StudySpec* s) { s->set_eval_randomisation(0.6); }},
      {"negative randomisation", "study.spec.eval_randomisation",
       [](pb::StudySpec* s) { s->set_eval_randomisation(-0.1); }},
  };
  for (const Case& c : cases) {
    pb::CreateStudyRequest r = good;
    c.edit(r.mutable_study()->mutable_spec());
    pb::Study out;
    ExpectBadField(Call(*stubs_->studies, &StudyStub::CreateStudy, r, &out), c.field, c.what);
  }
  pb::CreateStudyRequest unknown = good;
  unknown.mutable_study()->mutable_spec()->mutable_tracks(0)->mutable_track()->set_track(
      "tracks/nowhere");
  pb::Study refused;
  const grpc::Status st = Call(*stubs_->studies, &StudyStub::CreateStudy, unknown, &refused);
  EXPECT_EQ(st.error_code(), kNotFound) << st.error_message();  // As CreateJob answers it.
  EXPECT_EQ(st.error_message().rfind("study.spec.tracks[0].track: 'tracks/nowhere': unknown", 0),
            0u)
      << st.error_message();
  // Model-based methods alone need no budget; nothing was stored for the refused ones.
  pb::CreateStudyRequest plan_only = TinyStudy({"plan"}, "tarmac", 1);
  plan_only.mutable_study()->mutable_spec()->clear_budget();
  pb::Study created;
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::CreateStudy, plan_only, &created).ok());
  EXPECT_EQ(created.name(), "studies/1");
  pb::GetStudyRequest missing;
  missing.set_name("studies/7");
  pb::Study none;
  EXPECT_EQ(Call(*stubs_->studies, &StudyStub::GetStudy, missing, &none).error_code(), kNotFound);
}

// A study of a plan, the classical floor and a trained method: one plan job serves the plan row
// and the trained method's reference; a server restart interrupts the train job, and the study
// resumes it from its checkpoint in the same run, never running a finished cell again.
TEST_F(ServerTest, AStudyRunsItsCellsAsJobsAndContinuesAfterARestart) {
  StartServer();
  pb::CreateStudyRequest req = TinyStudy({"plan", "classical", "mlt-tgrl"}, "gravel", 6000);
  req.set_request_id("tiny");
  pb::Study study;
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::CreateStudy, req, &study).ok());
  ASSERT_EQ(study.cells_size(), 3);
  EXPECT_EQ(study.experiment(), "experiments/study-1");
  EXPECT_EQ(study.cells(2).seed(), 1u);
  EXPECT_EQ(study.cells(0).seed(), 0u);  // Deterministic methods have one cell, no seed.
  // The same request id returns the same study; another spec under it is refused.
  pb::Study again;
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::CreateStudy, req, &again).ok());
  EXPECT_EQ(again.name(), study.name());
  pb::CreateStudyRequest other = req;
  other.mutable_study()->mutable_spec()->set_eval_laps(3);
  ExpectBadField(Call(*stubs_->studies, &StudyStub::CreateStudy, other, &again), "request_id",
                 "a request id reused for another spec");

  const pb::Study before =
      WaitStudy(*stubs_, study.name(), TrainingWithCheckpoint(*stubs_, "mlt-tgrl"));
  const pb::StudyCell* plan_before = CellOf(before, "plan");
  const pb::StudyCell* classical_before = CellOf(before, "classical");
  ASSERT_EQ(plan_before->state(), pb::STUDY_CELL_STATE_SUCCEEDED);
  ASSERT_EQ(classical_before->state(), pb::STUDY_CELL_STATE_SUCCEEDED);
  const std::string train_run = CellOf(before, "mlt-tgrl")->train_run();

  RestartServer();
  const pb::Study after = WaitStudy(*stubs_, study.name(), Ended);
  ASSERT_EQ(after.state(), pb::STUDY_STATE_SUCCEEDED);
  EXPECT_EQ(after.cells_done(), 3);
  for (const pb::StudyCell& c : after.cells()) {
    EXPECT_EQ(c.state(), pb::STUDY_CELL_STATE_SUCCEEDED)
        << c.method() << ": " << c.error().message();
  }
  // Finished cells are not run again.
  EXPECT_EQ(CellOf(after, "plan")->jobs_size(), 1);
  EXPECT_EQ(CellOf(after, "plan")->DebugString(), plan_before->DebugString());
  EXPECT_EQ(CellOf(after, "classical")->jobs().size(), classical_before->jobs().size());
  pb::ListJobsRequest plans;
  plans.set_kind(pb::JOB_KIND_PLAN);
  pb::ListJobsResponse plan_jobs;
  ASSERT_TRUE(Call(*stubs_->jobs, &JobStub::ListJobs, plans, &plan_jobs).ok());
  EXPECT_EQ(plan_jobs.jobs_size(), 1);

  // The train cell: interrupted, resumed in its run, then evaluated with the study's laps.
  const pb::StudyCell& trained = *CellOf(after, "mlt-tgrl");
  EXPECT_EQ(trained.train_run(), train_run);
  EXPECT_EQ(trained.train_attempts(), 2);
  ASSERT_EQ(trained.jobs_size(), 3);
  EXPECT_EQ(GetJobOf(*stubs_, trained.jobs(0)).state(), pb::JOB_STATE_INTERRUPTED);
  const pb::Job resumed = GetJobOf(*stubs_, trained.jobs(1));
  EXPECT_EQ(resumed.spec().train().resume_run(), train_run);
  EXPECT_EQ(resumed.train_result().env_steps(), 6000);
  EXPECT_EQ(trained.env_steps(), 6000);
  EXPECT_GT(trained.train_time_s(), 0);
  const pb::Job evaluated = GetJobOf(*stubs_, trained.jobs(2));
  EXPECT_EQ(evaluated.spec().evaluate().policy_run(), train_run);
  EXPECT_EQ(evaluated.spec().evaluate().surface(), "surfaces/gravel");
  // Driven on the reference it trained with: the study's plan (not planned again).
  EXPECT_EQ(evaluated.spec().evaluate().reference_plan(), after.references(0).plan());
  EXPECT_EQ(trained.laps_size(), 2);
  // Its reference is the study's plan.
  const pb::Job first = GetJobOf(*stubs_, trained.jobs(0));
  EXPECT_EQ(first.spec().train().reference_plan(), after.references(0).plan());
  EXPECT_EQ(trained.plan(), after.references(0).plan());

  // Each cell's statistics, against what the store holds independently of the study: the plan's
  // own lap time, and the classical cell's stored laps.
  pb::GetPlanRequest gp;
  gp.set_name(after.references(0).plan());
  pb::Plan plan;
  ASSERT_TRUE(Call(*stubs_->plans, &PlanStub::GetPlan, gp, &plan).ok());
  EXPECT_DOUBLE_EQ(CellOf(after, "plan")->statistics().lap_time_min_s(), plan.lap_time_s());
  EXPECT_EQ(plan.summary().ds_m(), 2.0);
  EXPECT_EQ(plan.summary().boundary_margin_m(), 0.5);
  const pb::StudyCell& classical = *CellOf(after, "classical");
  pb::ListLapsRequest ll;
  ll.set_run(classical.evaluate_run());
  pb::ListLapsResponse laps;
  ASSERT_TRUE(Call(*stubs_->laps, &LapStub::ListLaps, ll, &laps).ok());
  ASSERT_EQ(laps.laps_size(), 2);
  int completed = 0;
  double best = 1e9, speed_max = 0;
  for (const pb::Lap& l : laps.laps()) {
    if (l.completed()) {
      ++completed;
      best = std::min(best, l.lap_time_s());
    }
    speed_max = std::max(speed_max, l.statistics().speed_max_mps());
  }
  EXPECT_EQ(classical.statistics().completed_laps(), completed);
  EXPECT_EQ(classical.statistics().laps(), 2);
  if (completed > 0) {
    EXPECT_DOUBLE_EQ(classical.statistics().lap_time_min_s(), best);
  }
  EXPECT_DOUBLE_EQ(classical.statistics().speed_max_mps(), speed_max);

  pb::ListStudiesRequest list;
  pb::ListStudiesResponse listed;
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::ListStudies, list, &listed).ok());
  ASSERT_EQ(listed.studies_size(), 1);
  EXPECT_EQ(listed.studies(0).state(), pb::STUDY_STATE_SUCCEEDED);
  EXPECT_EQ(listed.studies(0).cells_size(), 0);   // Lists leave the cells out ...
  EXPECT_EQ(listed.studies(0).cells_total(), 3);  // ... and count them.
}

// CancelStudy stops its jobs (a train job checkpoints); ResumeStudy continues from there.
TEST_F(ServerTest, ACancelledStudyResumesFromItsCheckpoint) {
  StartServer();
  pb::Study study;
  ASSERT_TRUE(
      Call(*stubs_->studies, &StudyStub::CreateStudy, TinyStudy({"cl-rl"}, "tarmac", 6000), &study)
          .ok());
  WaitStudy(*stubs_, study.name(), TrainingWithCheckpoint(*stubs_, "cl-rl"));
  pb::CancelStudyRequest cancel;
  cancel.set_name(study.name());
  pb::Study cancelled;
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::CancelStudy, cancel, &cancelled).ok());
  EXPECT_EQ(cancelled.state(), pb::STUDY_STATE_CANCELLED);
  EXPECT_EQ(cancelled.cells(0).state(), pb::STUDY_CELL_STATE_CANCELLED);
  EXPECT_EQ(Call(*stubs_->studies, &StudyStub::CancelStudy, cancel, &cancelled).error_code(),
            grpc::StatusCode::FAILED_PRECONDITION);
  const std::string first_job = cancelled.cells(0).jobs(0);
  const auto deadline = Clock::now() + std::chrono::seconds(60);
  while (GetJobOf(*stubs_, first_job).state() == pb::JOB_STATE_RUNNING && Clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(GetJobOf(*stubs_, first_job).state(), pb::JOB_STATE_CANCELLED);
  // A re-evaluation runs succeeded cells only; a cancelled train cell is ResumeStudy's.
  pb::ReevaluateStudyRequest reevaluate;
  reevaluate.set_name(study.name());
  pb::Study refused;
  EXPECT_EQ(Call(*stubs_->studies, &StudyStub::ReevaluateStudy, reevaluate, &refused).error_code(),
            grpc::StatusCode::FAILED_PRECONDITION);

  pb::ResumeStudyRequest resume;
  resume.set_name(study.name());
  pb::Study resumed;
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::ResumeStudy, resume, &resumed).ok());
  EXPECT_EQ(resumed.state(), pb::STUDY_STATE_RUNNING);
  const pb::Study done = WaitStudy(*stubs_, study.name(), Ended);
  ASSERT_EQ(done.state(), pb::STUDY_STATE_SUCCEEDED);
  const pb::StudyCell& c = done.cells(0);
  EXPECT_EQ(c.state(), pb::STUDY_CELL_STATE_SUCCEEDED) << c.error().message();
  EXPECT_EQ(c.train_attempts(), 2);
  ASSERT_EQ(c.jobs_size(), 3);
  EXPECT_EQ(GetJobOf(*stubs_, c.jobs(1)).spec().train().resume_run(), c.train_run());
  EXPECT_EQ(c.env_steps(), 6000);
  // A centreline method is evaluated on the centreline it trained on.
  const pb::Job evaluation = GetJobOf(*stubs_, c.jobs(2));
  EXPECT_TRUE(evaluation.spec().evaluate().centreline());
  EXPECT_TRUE(evaluation.spec().evaluate().reference_plan().empty());
  // A finished study resumes as it is: nothing runs again.
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::ResumeStudy, resume, &resumed).ok());
  EXPECT_EQ(resumed.state(), pb::STUDY_STATE_SUCCEEDED);
  EXPECT_EQ(resumed.cells(0).jobs_size(), 3);
}

// ReevaluateStudy on an ended study: every cell but the plan is evaluated again under new
// settings, stored in the spec; a train cell keeps its training (no train job, the same run and
// env steps), and each randomised lap's plant is the draw its seed gives (the plant's formula
// from the lap's seed, computed here).
TEST_F(ServerTest, AnEndedStudyIsReevaluatedOnARandomisedPlantKeepingItsTraining) {
  StartServer();
  pb::CreateStudyRequest req = TinyStudy({"plan", "classical", "cl-rl"}, "gravel", 1500);
  req.mutable_study()->mutable_spec()->set_eval_randomisation(0.0);
  pb::Study study;
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::CreateStudy, req, &study).ok());
  EXPECT_EQ(study.spec().eval_randomisation(), 0.0);
  pb::ReevaluateStudyRequest running;
  running.set_name(study.name());
  pb::Study out;
  EXPECT_EQ(Call(*stubs_->studies, &StudyStub::ReevaluateStudy, running, &out).error_code(),
            grpc::StatusCode::FAILED_PRECONDITION);  // Still running.
  const pb::Study before = WaitStudy(*stubs_, study.name(), Ended);
  ASSERT_EQ(before.state(), pb::STUDY_STATE_SUCCEEDED);
  for (const pb::StudyCell& c : before.cells()) {
    ASSERT_EQ(c.state(), pb::STUDY_CELL_STATE_SUCCEEDED) << c.method() << c.error().message();
  }
  // On the nominal plant a deterministic controller's laps are the same lap.
  const pb::StudyCell& classical_before = *CellOf(before, "classical");
  pb::ListLapsRequest ll;
  ll.set_run(classical_before.evaluate_run());
  pb::ListLapsResponse nominal;
  ASSERT_TRUE(Call(*stubs_->laps, &LapStub::ListLaps, ll, &nominal).ok());
  ASSERT_EQ(nominal.laps_size(), 2);
  EXPECT_EQ(nominal.laps(0).statistics().speed_max_mps(),
            nominal.laps(1).statistics().speed_max_mps());

  // Bad requests name the field.
  pb::ReevaluateStudyRequest bad;
  bad.set_name(study.name());
  bad.add_methods("plan");
  ExpectBadField(Call(*stubs_->studies, &StudyStub::ReevaluateStudy, bad, &out), "methods[0]",
                 "the plan row");
  bad.set_methods(0, "mlt-tgrl");
  ExpectBadField(Call(*stubs_->studies, &StudyStub::ReevaluateStudy, bad, &out), "methods[0]",
                 "a method not in the study");
  bad.set_methods(0, "classical");
  bad.set_eval_randomisation(0.2);
  ExpectBadField(Call(*stubs_->studies, &StudyStub::ReevaluateStudy, bad, &out), "methods",
                 "methods with new settings");
  bad.clear_methods();
  bad.set_eval_randomisation(0.7);
  ExpectBadField(Call(*stubs_->studies, &StudyStub::ReevaluateStudy, bad, &out),
                 "eval_randomisation", "randomisation out of range");

  pb::ReevaluateStudyRequest again;
  again.set_name(study.name());
  again.set_eval_randomisation(0.2);
  again.set_eval_laps(3);
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::ReevaluateStudy, again, &out).ok());
  EXPECT_EQ(out.state(), pb::STUDY_STATE_RUNNING);
  const pb::Study after = WaitStudy(*stubs_, study.name(), Ended);
  ASSERT_EQ(after.state(), pb::STUDY_STATE_SUCCEEDED);
  EXPECT_EQ(after.spec().eval_randomisation(), 0.2);
  EXPECT_EQ(after.spec().eval_laps(), 3);
  // The plan row is untouched.
  EXPECT_EQ(CellOf(after, "plan")->DebugString(), CellOf(before, "plan")->DebugString());
  // The train cell: the same training, one new evaluate job on the randomised plant.
  const pb::StudyCell& trained = *CellOf(after, "cl-rl");
  const pb::StudyCell& trained_before = *CellOf(before, "cl-rl");
  ASSERT_EQ(trained.state(), pb::STUDY_CELL_STATE_SUCCEEDED) << trained.error().message();
  EXPECT_EQ(trained.train_run(), trained_before.train_run());
  EXPECT_EQ(trained.env_steps(), trained_before.env_steps());
  EXPECT_EQ(trained.train_attempts(), trained_before.train_attempts());
  ASSERT_EQ(trained.jobs_size(), trained_before.jobs_size() + 1);
  const pb::Job evaluation = GetJobOf(*stubs_, trained.jobs(trained.jobs_size() - 1));
  EXPECT_EQ(evaluation.kind(), pb::JOB_KIND_EVALUATE);
  EXPECT_EQ(evaluation.spec().evaluate().policy_run(), trained.train_run());
  EXPECT_EQ(evaluation.spec().evaluate().randomisation(), 0.2);
  EXPECT_NE(trained.evaluate_run(), trained_before.evaluate_run());
  EXPECT_EQ(trained.laps_size(), 3);
  EXPECT_EQ(trained.statistics().laps(), 3);

  // The classical cell's new laps: each lap's plant is its seed's draw, within +-20 %, and
  // the laps differ.
  const pb::StudyCell& classical = *CellOf(after, "classical");
  ASSERT_EQ(classical.state(), pb::STUDY_CELL_STATE_SUCCEEDED) << classical.error().message();
  EXPECT_NE(classical.evaluate_run(), classical_before.evaluate_run());
  pb::GetMetricHistoryRequest mh;
  mh.set_run(classical.evaluate_run());
  mh.set_key("lap_friction_mu");
  pb::GetMetricHistoryResponse mu;
  ASSERT_TRUE(Call(*stubs_->runs, &RunStub::GetMetricHistory, mh, &mu).ok());
  mh.set_key("lap_mass_kg");
  pb::GetMetricHistoryResponse mass;
  ASSERT_TRUE(Call(*stubs_->runs, &RunStub::GetMetricHistory, mh, &mass).ok());
  ASSERT_EQ(mu.values_size(), 3);
  ASSERT_EQ(mass.values_size(), 3);
  const Surface gravel = SurfaceByName("gravel").value();
  const VehicleParams nominal_vehicle = PlantParams().vehicle;
  std::set<double> drawn;
  for (int k = 0; k < 3; ++k) {
    // The closed form: the plant draws U[1 - f, 1 + f] from the lap's seed (1 + k).
    Rng rng(1 + k);
    const double mu_k = gravel.mu * rng.Uniform(0.8, 1.2);
    const double mass_k = nominal_vehicle.mass_kg * rng.Uniform(0.8, 1.2);
    EXPECT_EQ(mu.steps(k), k);
    EXPECT_NEAR(mu.values(k), mu_k, 1e-12) << "lap " << k;
    EXPECT_NEAR(mass.values(k), mass_k, 1e-9) << "lap " << k;
    drawn.insert(mu.values(k));
  }
  EXPECT_EQ(drawn.size(), 3u);
  ll.set_run(classical.evaluate_run());
  pb::ListLapsResponse randomised;
  ASSERT_TRUE(Call(*stubs_->laps, &LapStub::ListLaps, ll, &randomised).ok());
  ASSERT_EQ(randomised.laps_size(), 3);
  std::set<double> speeds;
  for (const pb::Lap& l : randomised.laps()) speeds.insert(l.statistics().speed_max_mps());
  EXPECT_GT(speeds.size(), 1u) << "randomised laps should differ";

  // A re-evaluation of one method leaves the others' cells as they are.
  pb::ReevaluateStudyRequest one;
  one.set_name(study.name());
  one.add_methods("classical");
  ASSERT_TRUE(Call(*stubs_->studies, &StudyStub::ReevaluateStudy, one, &out).ok());
  const pb::Study last = WaitStudy(*stubs_, study.name(), Ended);
  EXPECT_EQ(CellOf(last, "cl-rl")->DebugString(), CellOf(after, "cl-rl")->DebugString());
  EXPECT_NE(CellOf(last, "classical")->evaluate_run(), classical.evaluate_run());
  // The same settings and seeds: the same laps as the evaluation before.
  EXPECT_EQ(CellOf(last, "classical")->statistics().speed_max_mps(),
            classical.statistics().speed_max_mps());
}

// ----- the server binary: graceful shutdown and kill -9 --------------------------------------

struct Child {
  pid_t pid = -1;
  int port = 0;
};

// Starts driftlabd serve on a free port and waits for its "serving on" line.
Child StartDaemon(const std::filesystem::path& dir, const std::string& log_name) {
  const std::filesystem::path db = dir / "d.db", data = dir / "data", log = dir / log_name;
  Child c;
  c.pid = fork();
  if (c.pid == 0) {
    FILE* f = freopen(log.c_str(), "w", stderr);
    (void)f;
    execl(DRIFTLAB_BIN_DIR "/driftlabd", "driftlabd", "serve", "--listen", "127.0.0.1:0", "--db",
          db.c_str(), "--data-dir", data.c_str(), "--grace", "20", static_cast<char*>(nullptr));
    _exit(127);
  }
  for (int i = 0; i < 600 && c.port == 0; ++i) {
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

int64_t EpisodesStored(Stubs& s, const std::string& run) {
  pb::GetMetricHistoryRequest h;
  h.set_run(run);
  h.set_key("episode_return");
  pb::GetMetricHistoryResponse r;
  if (!Call(*s.runs, &RunStub::GetMetricHistory, h, &r).ok()) return -1;
  return r.total_points();
}

pb::Job GetJob(Stubs& s, const std::string& name) {
  pb::GetJobRequest g;
  g.set_name(name);
  pb::Job j;
  grpc::Status st = Call(*s.jobs, &JobStub::GetJob, g, &j);
  EXPECT_TRUE(st.ok()) << st.error_message();
  return j;
}

// A study report from a store built by hand, not by a study: known laps, a plan and a training
// run's metrics, and the study's cells with statistics whose aggregate is computed here by hand.
// `driftctl study report` (python3 -m driftlab.report) must print those numbers and draw every
// figure from what the server reads out of that store.
std::vector<std::map<std::string, std::string>> ReadCsv(const std::filesystem::path& path) {
  std::ifstream in(path);
  std::vector<std::vector<std::string>> rows;
  std::string line;
  while (std::getline(in, line)) {
    std::vector<std::string> fields(1);
    bool quoted = false;
    for (char ch : line) {
      if (ch == '"') {
        quoted = !quoted;
      } else if (ch == ',' && !quoted) {
        fields.emplace_back();
      } else if (ch != '\r') {
        fields.back() += ch;
      }
    }
    rows.push_back(fields);
  }
  std::vector<std::map<std::string, std::string>> out;
  for (size_t r = 1; r < rows.size(); ++r) {
    std::map<std::string, std::string> m;
    for (size_t c = 0; c < rows[0].size() && c < rows[r].size(); ++c) m[rows[0][c]] = rows[r][c];
    out.push_back(m);
  }
  return out;
}

TEST(ServerProcessTest, AStudyReportFromAHandBuiltStoreHasTheHandComputedTable) {
  const auto dir = TempDir("handbuilt");
  {
    StatusOr<std::unique_ptr<SqliteStore>> opened = SqliteStore::Open((dir / "d.db").string());
    ASSERT_TRUE(opened.ok()) << opened.status().ToString();
    Store& store = **opened;
    auto run = [&](JobKind kind, uint64_t seed) {
      RunRecord r;
      r.experiment = "handbuilt";
      r.kind = kind;
      r.state = JobState::kSucceeded;
      r.config_json = "{}";
      r.seed = seed;
      r.code_version = "test";
      r.created_unix_s = 100;
      r.params = {{"track", "hairpin"}, {"surface", "gravel"}};
      StatusOr<int64_t> id = store.CreateRun(r);
      EXPECT_TRUE(id.ok());
      return *id;
    };
    // A straight 50 m line for the plan and every lap; the plan drifts (25 deg) from 20 m on.
    const int n = 26;
    auto trace = [&](double speed, double sideslip_deg, bool lap) {
      TraceTable t;
      std::vector<double> s(n), x(n), y(n, 0.0), yaw(n, 0.0), v(n, speed), beta(n), steer(n, 0.05),
          time(n);
      for (int i = 0; i < n; ++i) {
        s[i] = x[i] = 2.0 * i;
        beta[i] = (s[i] >= 20 ? sideslip_deg : 0.0) * M_PI / 180;
        time[i] = s[i] / speed;
      }
      EXPECT_TRUE(t.AddColumn("s_m", s).ok());
      EXPECT_TRUE(t.AddColumn("x_m", x).ok());
      EXPECT_TRUE(t.AddColumn("y_m", y).ok());
      EXPECT_TRUE(t.AddColumn("yaw_rad", yaw).ok());
      EXPECT_TRUE(t.AddColumn("speed_mps", v).ok());
      EXPECT_TRUE(t.AddColumn("sideslip_rad", beta).ok());
      EXPECT_TRUE(t.AddColumn("steer_rad", steer).ok());
      EXPECT_TRUE(t.AddColumn("time_s", time).ok());
      EXPECT_TRUE(
          t.AddColumn(lap ? "throttle_action" : "slip_ratio", std::vector<double>(n, 0.5)).ok());
      return t;
    };
    PlanRecord plan;
    plan.run_id = run(JobKind::kPlan, 0);
    plan.track = "hairpin";
    plan.lap_time_s = 3.5;
    plan.converged = true;
    plan.summary_json = "{}";
    plan.nodes = trace(14.0, 25.0, false);
    plan.surface = "gravel";
    StatusOr<int64_t> plan_id = store.PutPlan(plan);
    ASSERT_TRUE(plan_id.ok());
    auto lap = [&](int64_t run_id, const std::string& method, double lap_time, double speed) {
      LapRecord l;
      l.run_id = run_id;
      l.track = "hairpin";
      l.method = method;
      l.completed = lap_time > 0;
      l.end_reason = lap_time > 0 ? "goal" : "collision";
      l.lap_time_s = lap_time;
      l.speed_max_mps = speed;
      l.trace = trace(speed, 10.0, true);
      l.surface = "gravel";
      StatusOr<int64_t> id = store.PutLap(l);
      EXPECT_TRUE(id.ok());
      return "laps/" + std::to_string(*id);
    };
    const std::string plan_lap = lap(plan.run_id, "mlt-plan", 3.5, 14.0);
    // Two seeds of mlt-tgrl: their evaluations' statistics, and their training curves.
    struct Seed {
      double lap_a, lap_b, completion, sideslip_max, offset_avg;
    };
    const Seed seeds[2] = {{4.1, 4.3, 1.0, 18.0, 0.2}, {4.4, 0.0, 0.5, 24.0, -0.4}};
    pb::Study study;
    study.set_name("studies/1");
    study.set_experiment("experiments/handbuilt");
    study.set_state(pb::STUDY_STATE_SUCCEEDED);
    study.set_principal("anonymous");
    pb::StudySpec* spec = study.mutable_spec();
    spec->add_methods("plan");
    spec->add_methods("mlt-tgrl");
    pb::StudyTrack* track = spec->add_tracks();
    track->mutable_track()->set_track("tracks/hairpin");
    track->set_seeds(2);
    spec->add_surfaces("surfaces/gravel");
    spec->set_train_env_steps(300);
    pb::StudyReference* ref = study.add_references();
    ref->set_track("hairpin");
    ref->set_surface("surfaces/gravel");
    ref->set_plan("plans/" + std::to_string(*plan_id));
    pb::StudyCell* p = study.add_cells();
    p->set_method("plan");
    p->set_track("hairpin");
    p->set_surface("surfaces/gravel");
    p->set_state(pb::STUDY_CELL_STATE_SUCCEEDED);
    p->set_plan(ref->plan());
    p->set_evaluate_run("runs/" + std::to_string(plan.run_id));
    p->add_laps(plan_lap);
    p->mutable_statistics()->set_laps(1);
    p->mutable_statistics()->set_completed_laps(1);
    p->mutable_statistics()->set_completion_rate(1);
    p->mutable_statistics()->set_lap_time_min_s(3.5);
    p->mutable_statistics()->set_lap_time_avg_s(3.5);
    for (int k = 0; k < 2; ++k) {
      const Seed& sd = seeds[k];
      const int64_t train = run(JobKind::kTrain, k + 1);
      std::vector<MetricPoint> points;
      for (int e = 0; e < 30; ++e) {
        points.push_back({"episode_return", e, -100.0 + 5 * e + k, 0.1 * e});
        points.push_back({"env_steps", e, 10.0 * (e + 1), 0.1 * e});
        points.push_back({"stage", e, e < 10 ? 1.0 : e < 20 ? 2.0 : 3.0, 0.1 * e});
      }
      store.AppendMetrics(train, points);
      const int64_t eval = run(JobKind::kEvaluate, k + 1);
      pb::StudyCell* c = study.add_cells();
      c->set_method("mlt-tgrl");
      c->set_track("hairpin");
      c->set_surface("surfaces/gravel");
      c->set_seed(k + 1);
      c->set_state(pb::STUDY_CELL_STATE_SUCCEEDED);
      c->set_plan(ref->plan());
      c->set_train_run("runs/" + std::to_string(train));
      c->set_evaluate_run("runs/" + std::to_string(eval));
      c->set_env_steps(300);
      c->set_train_time_s(60.0 + 30 * k);
      c->set_trained(true);
      c->add_laps(lap(eval, "mlt-tgrl", sd.lap_a, 13.0));
      c->add_laps(lap(eval, "mlt-tgrl", sd.lap_b, 13.0));
      pb::LapStatistics* s = c->mutable_statistics();
      s->set_laps(2);
      s->set_completed_laps(sd.lap_b > 0 ? 2 : 1);
      s->set_completion_rate(sd.completion);
      s->set_lap_time_min_s(sd.lap_b > 0 ? std::min(sd.lap_a, sd.lap_b) : sd.lap_a);
      s->set_lap_time_avg_s(sd.lap_b > 0 ? (sd.lap_a + sd.lap_b) / 2 : sd.lap_a);
      s->set_sideslip_max_deg(sd.sideslip_max);
      s->set_offset_avg_m(sd.offset_avg);
    }
    study.set_cells_done(3);
    StudyRecord row;
    row.principal = "anonymous";
    row.active = false;
    row.created_unix_s = row.updated_unix_s = 100;
    row.body = study.SerializeAsString();
    ASSERT_TRUE(store.CreateStudy(row).ok());
    ASSERT_TRUE(store.Flush().ok());
  }
  Child server = StartDaemon(dir, "server.log");
  ASSERT_GT(server.port, 0) << "driftlabd did not start";
  const std::filesystem::path out = dir / "report";
  const std::string command = "DRIFTLAB_SERVER=127.0.0.1:" + std::to_string(server.port) + " " +
                              DRIFTLAB_BIN_DIR "/driftctl study report 1 --out '" + out.string() +
                              "' > '" + (dir / "report.log").string() + "' 2>&1";
  const int rc = std::system(command.c_str());
  kill(server.pid, SIGTERM);
  int status = 0;
  waitpid(server.pid, &status, 0);
  std::ifstream log(dir / "report.log");
  const std::string printed((std::istreambuf_iterator<char>(log)),
                            std::istreambuf_iterator<char>());
  ASSERT_EQ(rc, 0) << printed;

  const auto rows = ReadCsv(out / "table.csv");
  ASSERT_EQ(rows.size(), 2u) << printed;
  EXPECT_EQ(rows[0].at("method"), "plan");
  EXPECT_DOUBLE_EQ(std::stod(rows[0].at("lap_time_avg_s_mean")), 3.5);
  const auto& m = rows[1];
  EXPECT_EQ(m.at("method"), "mlt-tgrl");
  EXPECT_EQ(m.at("n"), "2");
  // By hand: lap time avg per seed 4.2 and 4.4; completion 1 and 0.5; max sideslip 18 and 24.
  auto near = [](const std::string& v, double want) {
    return std::fabs(std::stod(v) - want) < 1e-6 * std::max(1.0, std::fabs(want));
  };
  EXPECT_TRUE(near(m.at("lap_time_avg_s_mean"), 4.3)) << m.at("lap_time_avg_s_mean");
  EXPECT_TRUE(near(m.at("lap_time_avg_s_sd"), std::sqrt(0.02))) << m.at("lap_time_avg_s_sd");
  EXPECT_TRUE(near(m.at("lap_time_min_s_mean"), 4.25)) << m.at("lap_time_min_s_mean");
  EXPECT_TRUE(near(m.at("completion_rate_mean"), 0.75)) << m.at("completion_rate_mean");
  EXPECT_TRUE(near(m.at("completion_rate_sd"), std::sqrt(0.125))) << m.at("completion_rate_sd");
  EXPECT_TRUE(near(m.at("sideslip_max_deg_mean"), 21.0)) << m.at("sideslip_max_deg_mean");
  EXPECT_TRUE(near(m.at("sideslip_max_deg_sd"), std::sqrt(18.0))) << m.at("sideslip_max_deg_sd");
  EXPECT_TRUE(near(m.at("offset_avg_m_mean"), -0.1)) << m.at("offset_avg_m_mean");
  EXPECT_TRUE(near(m.at("train_time_s_mean"), 75.0)) << m.at("train_time_s_mean");
  EXPECT_EQ(ReadCsv(out / "cells.csv").size(), 3u);
  std::ifstream md(out / "table.md");
  const std::string table((std::istreambuf_iterator<char>(md)), std::istreambuf_iterator<char>());
  EXPECT_NE(table.find("| mlt-tgrl |"), std::string::npos) << table;
  EXPECT_NE(table.find("4.30 ± 0.14"), std::string::npos) << table;  // sqrt(0.02) = 0.1414.
  for (const char* figure : {"plan", "laps", "ablation", "training"}) {
    for (const char* ext : {".png", ".svg"}) {
      const auto file = out / "figures" / (std::string(figure) + "-hairpin-gravel" + ext);
      EXPECT_TRUE(std::filesystem::exists(file)) << file << "\n" << printed;
      if (std::filesystem::exists(file)) {
        EXPECT_GT(std::filesystem::file_size(file), 1000u) << file;
      }
    }
  }
  std::filesystem::remove_all(dir);
}

// A study survives kill -9: the killed server's train job is interrupted at the next start, and
// the study resumes it from its latest checkpoint by itself, in the same run, to the budget.
TEST(ServerProcessTest, AStudyContinuesAfterKillNine) {
  const auto dir = TempDir("study_kill9");
  Child a = StartDaemon(dir, "a.log");
  ASSERT_GT(a.port, 0) << "driftlabd did not start";
  std::string name, train_run;
  {
    Stubs s("127.0.0.1:" + std::to_string(a.port));
    pb::Study study;
    ASSERT_TRUE(
        Call(*s.studies, &StudyStub::CreateStudy, TinyStudy({"cl-rl"}, "tarmac", 8000), &study)
            .ok());
    name = study.name();
    const pb::Study training = WaitStudy(s, name, TrainingWithCheckpoint(s, "cl-rl"));
    train_run = training.cells(0).train_run();
  }
  kill(a.pid, SIGKILL);
  int status = 0;
  waitpid(a.pid, &status, 0);
  Child b = StartDaemon(dir, "b.log");
  ASSERT_GT(b.port, 0) << "driftlabd did not start again";
  {
    Stubs s("127.0.0.1:" + std::to_string(b.port));
    const pb::Study done = WaitStudy(s, name, Ended);
    ASSERT_EQ(done.state(), pb::STUDY_STATE_SUCCEEDED);
    const pb::StudyCell& c = done.cells(0);
    EXPECT_EQ(c.state(), pb::STUDY_CELL_STATE_SUCCEEDED) << c.error().message();
    EXPECT_EQ(c.train_run(), train_run);
    EXPECT_EQ(c.train_attempts(), 2);
    EXPECT_EQ(c.env_steps(), 8000);
    ASSERT_EQ(c.jobs_size(), 3);
    EXPECT_EQ(GetJob(s, c.jobs(0)).state(), pb::JOB_STATE_INTERRUPTED);
    EXPECT_EQ(GetJob(s, c.jobs(1)).spec().train().resume_run(), train_run);
    EXPECT_EQ(c.laps_size(), 2);
  }
  kill(b.pid, SIGTERM);
  waitpid(b.pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  std::filesystem::remove_all(dir);
}

TEST(ServerProcessTest, KillNineLosesNothingCommittedAndRestartMarksTheJobInterrupted) {
  const auto dir = TempDir("kill9");
  Child a = StartDaemon(dir, "a.log");
  ASSERT_GT(a.port, 0) << "driftlabd did not start";
  std::string run, job_name;
  int64_t before = 0, seen_sequence = 0;
  {
    Stubs s("127.0.0.1:" + std::to_string(a.port));
    pb::CreateJobRequest req = TrainJob(pb::PRESET_CL_RL, "tracks/straight");
    req.mutable_job()->mutable_spec()->mutable_train()->set_episodes(100000);
    pb::Job job;
    ASSERT_TRUE(Call(*s.jobs, &JobStub::CreateJob, req, &job).ok());
    run = job.run();
    job_name = job.name();
    // A watcher sees a few episodes.
    {
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
      pb::WatchJobRequest w;
      w.set_name(job_name);
      auto reader = s.jobs->WatchJob(&ctx, w);
      pb::JobEvent e;
      int episodes = 0;
      while (episodes < 5 && reader->Read(&e)) {
        seen_sequence = e.sequence();
        for (const auto& m : e.metrics().metrics()) episodes += m.key() == "episode_return";
      }
      ctx.TryCancel();
      reader->Finish();
    }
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

  Child b = StartDaemon(dir, "b.log");
  ASSERT_GT(b.port, 0);
  {
    Stubs s("127.0.0.1:" + std::to_string(b.port));
    EXPECT_GE(EpisodesStored(s, run), before);
    const pb::Job j = GetJob(s, job_name);
    EXPECT_EQ(j.state(), pb::JOB_STATE_INTERRUPTED);
    ASSERT_TRUE(j.has_error());
    EXPECT_EQ(j.error().code(), static_cast<int>(grpc::StatusCode::ABORTED));
    // The final state is a new event, after every event delivered before the crash.
    EXPECT_GT(j.last_sequence(), seen_sequence);
    // A watcher of the interrupted job gets its final state as event last_sequence and the end.
    std::vector<pb::JobEvent> ev = WatchAll(s, job_name);
    ASSERT_EQ(ev.size(), 1u);
    EXPECT_EQ(ev[0].sequence(), j.last_sequence());
    EXPECT_EQ(ev[0].job().state(), pb::JOB_STATE_INTERRUPTED);
    // So does one reconnecting with the sequence number it had reached before the crash.
    ev = WatchAll(s, job_name, seen_sequence);
    ASSERT_EQ(ev.size(), 1u);
    EXPECT_EQ(ev[0].sequence(), j.last_sequence());
    EXPECT_EQ(ev[0].job().state(), pb::JOB_STATE_INTERRUPTED);
    // One that had the final state already gets nothing more.
    ev = WatchAll(s, job_name, j.last_sequence());
    EXPECT_TRUE(ev.empty()) << "after_sequence " << j.last_sequence() << ": " << ev.size()
                            << " events, the first " << ev[0].ShortDebugString().substr(0, 200);
    const pb::Run r = GetRun(s, run);
    EXPECT_EQ(r.state(), pb::JOB_STATE_INTERRUPTED);
    EXPECT_EQ(r.error().code(), static_cast<int>(grpc::StatusCode::ABORTED));
    // New jobs continue the numbering.
    pb::Job pj;
    ASSERT_TRUE(Call(*s.jobs, &JobStub::CreateJob, PlanJob("tracks/straight", 2.0), &pj).ok());
    EXPECT_GT(NameId(pj.name()), NameId(job_name)) << pj.name();
    EXPECT_GT(NameId(pj.run()), NameId(run)) << pj.run();
  }
  // SIGTERM: a clean exit 0.
  kill(b.pid, SIGTERM);
  waitpid(b.pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  StatusOr<std::unique_ptr<SqliteStore>> store = SqliteStore::Open((dir / "d.db").string());
  ASSERT_TRUE(store.ok());
  EXPECT_EQ(*(*store)->IntegrityCheck(), "ok");
  std::filesystem::remove_all(dir);
}

TEST(ServerProcessTest, SigtermCheckpointsARunningTrainJobAndExitsZero) {
  const auto dir = TempDir("sigterm");
  Child a = StartDaemon(dir, "a.log");
  ASSERT_GT(a.port, 0);
  std::string run, job_name;
  std::atomic<int64_t> watched_sequence{0};
  std::atomic<bool> watched_final{false};
  std::thread watcher;
  {
    Stubs s("127.0.0.1:" + std::to_string(a.port));
    pb::CreateJobRequest req = TrainJob(pb::PRESET_CL_RL, "tracks/straight");
    req.mutable_job()->mutable_spec()->mutable_train()->set_episodes(100000);
    req.mutable_job()->mutable_spec()->mutable_train()->set_checkpoint_every(100000);
    pb::Job job;
    ASSERT_TRUE(Call(*s.jobs, &JobStub::CreateJob, req, &job).ok());
    run = job.run();
    job_name = job.name();
    // A watcher to the end of the stream, through the shutdown.
    watcher = std::thread([&, port = a.port] {
      Stubs w("127.0.0.1:" + std::to_string(port));
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(180));
      pb::WatchJobRequest r;
      r.set_name(job_name);
      auto reader = w.jobs->WatchJob(&ctx, r);
      pb::JobEvent e;
      while (reader->Read(&e)) {
        watched_sequence = e.sequence();
        watched_final = e.has_job() && e.job().state() == pb::JOB_STATE_INTERRUPTED;
      }
      reader->Finish();
    });
    const auto until = Clock::now() + std::chrono::seconds(60);
    while (EpisodesStored(s, run) < 3 && Clock::now() < until) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    ASSERT_GE(EpisodesStored(s, run), 3);
  }
  kill(a.pid, SIGTERM);
  int status = 0;
  waitpid(a.pid, &status, 0);
  watcher.join();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  {
    StatusOr<std::unique_ptr<SqliteStore>> store = SqliteStore::Open((dir / "d.db").string());
    ASSERT_TRUE(store.ok());
    EXPECT_EQ(*(*store)->IntegrityCheck(), "ok");
    StatusOr<CheckpointRecord> ckpt = (*store)->LatestCheckpoint(NameId(run));
    ASSERT_TRUE(ckpt.ok()) << ckpt.status().ToString();
    EXPECT_GE(ckpt->episode, 3);
    EXPECT_TRUE(std::filesystem::exists(std::filesystem::path(ckpt->path) / "checkpoint.pt"))
        << ckpt->path;
  }
  // After a restart the run shows its checkpoint, and the job's last sequence is the last event a
  // watch delivers.
  Child b = StartDaemon(dir, "b.log");
  ASSERT_GT(b.port, 0);
  {
    Stubs s("127.0.0.1:" + std::to_string(b.port));
    const pb::Run r = GetRun(s, run);
    EXPECT_EQ(r.state(), pb::JOB_STATE_INTERRUPTED);
    EXPECT_TRUE(r.has_checkpoint());
    EXPECT_GE(r.checkpoint_episode(), 3);
    const pb::Job j = GetJob(s, job_name);
    EXPECT_EQ(j.state(), pb::JOB_STATE_INTERRUPTED);
    EXPECT_EQ(j.error().code(), static_cast<int>(grpc::StatusCode::ABORTED));
    std::vector<pb::JobEvent> ev = WatchAll(s, job_name);
    ASSERT_FALSE(ev.empty());
    EXPECT_EQ(ev.back().sequence(), j.last_sequence());
    EXPECT_EQ(ev.back().job().state(), pb::JOB_STATE_INTERRUPTED);
    EXPECT_GE(j.last_sequence(), watched_sequence.load());
    // The watcher that saw the final state before the shutdown saw the last event.
    if (watched_final) {
      EXPECT_EQ(j.last_sequence(), watched_sequence.load());
    }
  }
  kill(b.pid, SIGTERM);
  waitpid(b.pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << status;
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace driftlab

#include <gtest/gtest.h>
#include <sqlite3.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <thread>

#include "server/sqlite_store.h"
#include "server/trace_blob.h"

namespace driftlab {
namespace {

// What schemas 6 (studies) and 5 (executors) added, as SQLite can take it away: for the
// older-schema tests.
constexpr const char* kUndoSchema5 =
    "DROP TABLE studies; "
    "ALTER TABLE jobs DROP COLUMN executor; ALTER TABLE jobs DROP COLUMN slurm_job_id; "
    "ALTER TABLE jobs DROP COLUMN slurm_state; ALTER TABLE jobs DROP COLUMN slurm_reason; "
    "ALTER TABLE jobs DROP COLUMN node; ALTER TABLE jobs DROP COLUMN last_heartbeat_unix_s; "
    "ALTER TABLE jobs DROP COLUMN attempt; ALTER TABLE jobs DROP COLUMN worker_token_sha256; "
    "ALTER TABLE checkpoints DROP COLUMN metrics_rowid; ";

class StoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("driftlab_store_test_" + std::to_string(getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    path_ = (dir_ / "sub" / "test.db").string();
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::unique_ptr<SqliteStore> Open() {
    StatusOr<std::unique_ptr<SqliteStore>> s = SqliteStore::Open(path_);
    EXPECT_TRUE(s.ok()) << s.status().ToString();
    return s.ok() ? std::move(s).value() : nullptr;
  }
  int64_t NewRun(Store& s, const std::string& experiment = "e1", JobKind kind = JobKind::kTrain) {
    RunRecord r;
    r.experiment = experiment;
    r.kind = kind;
    r.state = JobState::kQueued;
    r.config_json = "{}";
    r.seed = 7;
    r.code_version = "test";
    r.created_unix_s = 100;
    r.params = {{"preset", "mlt-tgrl"}, {"track", "senato"}};
    StatusOr<int64_t> id = s.CreateRun(r);
    EXPECT_TRUE(id.ok()) << id.status().ToString();
    return id.ok() ? *id : 0;
  }
  std::filesystem::path dir_;
  std::string path_;
};

TEST(TraceBlobTest, RoundTripKeepsColumnsAndBits) {
  TraceTable t;
  ASSERT_TRUE(t.AddColumn("time_s", {0.0, 0.05, 0.1}).ok());
  ASSERT_TRUE(t.AddColumn("speed_mps", {1.0, std::numeric_limits<double>::quiet_NaN(), -0.0}).ok());
  EXPECT_FALSE(t.AddColumn("short", {1.0}).ok());
  StatusOr<TraceTable> back = DecodeTraceBlob(EncodeTraceBlob(t));
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->columns, (std::vector<std::string>{"time_s", "speed_mps"}));
  EXPECT_EQ(back->rows, 3);
  EXPECT_EQ(back->Column("time_s")[1], 0.05);
  EXPECT_TRUE(std::isnan(back->Column("speed_mps")[1]));
  EXPECT_TRUE(std::signbit(back->Column("speed_mps")[2]));
  EXPECT_TRUE(back->Column("missing").empty());
}

TEST(TraceBlobTest, CorruptBlobsAreRejectedWithAReason) {
  TraceTable t;
  ASSERT_TRUE(t.AddColumn("x", {1, 2, 3}).ok());
  const std::string blob = EncodeTraceBlob(t);
  EXPECT_NE(DecodeTraceBlob("nonsense").status().message().find("no DLTR header"),
            std::string::npos);
  EXPECT_NE(DecodeTraceBlob(blob.substr(0, blob.size() - 1)).status().message().find("value bytes"),
            std::string::npos);
  std::string v2 = blob;
  v2[4] = 2;
  EXPECT_NE(DecodeTraceBlob(v2).status().message().find("version 2"), std::string::npos);
}

TEST_F(StoreTest, CreatesTheSchemaWithWalAndStrictTables) {
  auto s = Open();
  ASSERT_TRUE(s);
  EXPECT_EQ(*s->IntegrityCheck(), "ok");
  s.reset();
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path_.c_str(), &db), SQLITE_OK);
  auto scalar = [db](const char* sql) {
    sqlite3_stmt* st = nullptr;
    sqlite3_prepare_v2(db, sql, -1, &st, nullptr);
    std::string out;
    if (sqlite3_step(st) == SQLITE_ROW)
      out = reinterpret_cast<const char*>(sqlite3_column_text(st, 0));
    sqlite3_finalize(st);
    return out;
  };
  EXPECT_EQ(scalar("PRAGMA journal_mode"), "wal");
  EXPECT_EQ(scalar("PRAGMA user_version"), std::to_string(SqliteStore::SchemaVersion()));
  // STRICT: a text in a REAL column is refused.
  char* msg = nullptr;
  EXPECT_NE(
      sqlite3_exec(db, "INSERT INTO metrics VALUES(1, 'k', 0, 'abc', 0)", nullptr, nullptr, &msg),
      SQLITE_OK);
  sqlite3_free(msg);
  sqlite3_close(db);
}

TEST_F(StoreTest, RefusesANewerSchemaAndAForeignFile) {
  {
    auto s = Open();
    ASSERT_TRUE(s);
  }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path_.c_str(), &db), SQLITE_OK);
  sqlite3_exec(db, "PRAGMA user_version = 99", nullptr, nullptr, nullptr);
  sqlite3_close(db);
  StatusOr<std::unique_ptr<SqliteStore>> newer = SqliteStore::Open(path_);
  ASSERT_FALSE(newer.ok());
  EXPECT_EQ(newer.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(newer.status().message().find("schema version 99 is newer"), std::string::npos);
  EXPECT_NE(newer.status().message().find(path_), std::string::npos);

  const std::string junk = (dir_ / "junk.db").string();
  FILE* f = fopen(junk.c_str(), "w");
  fputs("this is not a database, just text that is long enough to be looked at ...........\n", f);
  fclose(f);
  StatusOr<std::unique_ptr<SqliteStore>> foreign = SqliteStore::Open(junk);
  ASSERT_FALSE(foreign.ok());
  EXPECT_NE(foreign.status().message().find(junk), std::string::npos);

  // Another application's SQLite database is refused, not migrated.
  const std::string other = (dir_ / "other.db").string();
  ASSERT_EQ(sqlite3_open(other.c_str(), &db), SQLITE_OK);
  sqlite3_exec(db, "CREATE TABLE notes(x TEXT)", nullptr, nullptr, nullptr);
  sqlite3_close(db);
  StatusOr<std::unique_ptr<SqliteStore>> theirs = SqliteStore::Open(other);
  ASSERT_FALSE(theirs.ok());
  EXPECT_NE(theirs.status().message().find("another application"), std::string::npos);
  ASSERT_EQ(sqlite3_open(other.c_str(), &db), SQLITE_OK);
  sqlite3_stmt* st = nullptr;
  sqlite3_prepare_v2(db, "SELECT COUNT(*) FROM sqlite_master", -1, &st, nullptr);
  ASSERT_EQ(sqlite3_step(st), SQLITE_ROW);
  EXPECT_EQ(sqlite3_column_int(st, 0), 1);  // Untouched: only its own table.
  sqlite3_finalize(st);
  sqlite3_close(db);
}

TEST_F(StoreTest, RunsWithParamsAndLatestMetrics) {
  auto s = Open();
  const int64_t a = NewRun(*s, "e1"), b = NewRun(*s, "e2", JobKind::kPlan);
  ASSERT_GT(b, a);
  s->AppendMetrics(a, {{"return", 0, 1.0, 0.1}, {"return", 1, 2.0, 0.2}, {"loss", 5, 0.5, 0.3}});
  s->AppendMetrics(a, {{"return", 2, 3.0, 0.4}});
  ASSERT_TRUE(s->Flush().ok());
  StatusOr<RunRecord> r = s->GetRun(a);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->experiment, "e1");
  EXPECT_EQ(r->params.at("preset"), "mlt-tgrl");
  EXPECT_EQ(r->latest_metrics.at("return"), 3.0);
  EXPECT_EQ(r->latest_metrics.at("loss"), 0.5);
  RunFilter rf;
  rf.experiment = "e1";
  EXPECT_EQ(s->ListRuns(rf)->size(), 1u);
  rf = RunFilter();
  rf.kind = JobKind::kPlan;
  EXPECT_EQ(s->ListRuns(rf)->front().id, b);
  rf = RunFilter();
  EXPECT_EQ(s->ListRuns(rf)->front().id, b);  // Newest first.
  rf.before_id = b;                           // Keyset: the next page starts below b.
  EXPECT_EQ(s->ListRuns(rf)->front().id, a);
  EXPECT_EQ(s->ListExperiments(10, "")->size(), 2u);
  EXPECT_EQ(s->ListExperiments(10, "e1")->front().name, "e2");
  EXPECT_EQ(s->GetRun(999).status().code(), StatusCode::kNotFound);
  RunRecord upd = *r;
  upd.state = JobState::kSucceeded;
  upd.finished_unix_s = 200;
  ASSERT_TRUE(s->UpdateRun(upd).ok());
  EXPECT_EQ(s->GetRun(a)->state, JobState::kSucceeded);
}

TEST_F(StoreTest, NanMetricsSurviveTheRoundTrip) {
  auto s = Open();
  const int64_t run = NewRun(*s);
  const double inf = std::numeric_limits<double>::infinity();
  s->AppendMetrics(run, {{"lap_time_s", 0, std::nan(""), 1.0},
                         {"lap_time_s", 1, 31.5, 2.0},
                         {"lap_time_s", 2, inf, 3.0},
                         {"lap_time_s", 3, -0.25, 4.0}});
  ASSERT_TRUE(s->Flush().ok());
  s.reset();
  s = Open();  // From the file, not a cache.
  StatusOr<std::vector<MetricPoint>> m = s->GetMetrics(run, "lap_time_s");
  ASSERT_TRUE(m.ok());
  ASSERT_EQ(m->size(), 4u);
  EXPECT_TRUE(std::isnan((*m)[0].value));
  EXPECT_EQ((*m)[1].value, 31.5);
  EXPECT_EQ((*m)[2].value, inf);
  EXPECT_EQ((*m)[3].value, -0.25);
  EXPECT_EQ((*m)[3].wall_time_s, 4.0);
  EXPECT_EQ(s->GetRun(run)->latest_metrics.at("lap_time_s"), -0.25);
}

TEST_F(StoreTest, JobsByIdRequestIdAndFilterAndInterruption) {
  auto s = Open();
  const int64_t run = NewRun(*s);
  for (int i = 1; i <= 3; ++i) {
    JobRecord j;
    j.id = i;
    j.kind = i == 2 ? JobKind::kPlan : JobKind::kTrain;
    j.state = i == 3 ? JobState::kSucceeded : JobState::kRunning;
    j.request_id = i == 1 ? "req-a" : "";
    j.request = std::string("\x00\x01\x02", 3);
    j.experiment = "e1";
    j.run_id = run;
    j.lap_ids = {4, 5};
    ASSERT_TRUE(s->PutJob(j).ok());
  }
  EXPECT_EQ(s->GetJob(1)->request, std::string("\x00\x01\x02", 3));
  // Later writes of a job (progress, state) keep its request.
  JobRecord update = *s->GetJob(1);
  update.request.clear();
  update.progress = 0.5;
  ASSERT_TRUE(s->PutJob(update).ok());
  EXPECT_EQ(s->GetJob(1)->request, std::string("\x00\x01\x02", 3));
  EXPECT_EQ(s->GetJob(1)->progress, 0.5);
  EXPECT_EQ(s->GetJob(1)->lap_ids, (std::vector<int64_t>{4, 5}));
  EXPECT_EQ((*s->FindJobByRequestId("anonymous", "req-a"))->id, 1);
  EXPECT_FALSE(s->FindJobByRequestId("bob", "req-a")->has_value());  // Each principal's own.
  EXPECT_FALSE(s->FindJobByRequestId("anonymous", "")->has_value());
  EXPECT_EQ(s->GetJob(1, /*with_request=*/false)->request, "");
  EXPECT_EQ(*s->MaxJobNumber(), 3);
  JobFilter f;
  f.kind = JobKind::kTrain;
  EXPECT_EQ(s->ListJobs(f)->size(), 2u);
  EXPECT_EQ(s->ListJobs(f)->front().id, 3);
  f.before_id = 3;
  EXPECT_EQ(s->ListJobs(f)->front().id, 1);
  EXPECT_EQ(*s->MarkUnfinishedJobsInterrupted(300), 2);
  EXPECT_EQ(s->GetJob(1)->state, JobState::kInterrupted);
  EXPECT_EQ(s->GetJob(1)->error_code, StatusCode::kAborted);
  EXPECT_EQ(s->GetJob(3)->state, JobState::kSucceeded);
  EXPECT_EQ(s->GetRun(run)->state, JobState::kInterrupted);
  EXPECT_EQ(s->GetRun(run)->error_code, StatusCode::kAborted);
  EXPECT_EQ(s->GetJob(9).status().code(), StatusCode::kNotFound);
}

// A batch job may still run after the server stops: a restart with keep_remote leaves its job
// and run running (with the executor fields it stored) for the executor to re-attach.
TEST_F(StoreTest, RemoteJobsSurviveARestartMarking) {
  auto s = Open();
  const int64_t local_run = NewRun(*s), remote_run = NewRun(*s);
  JobRecord local;
  local.id = 1;
  local.kind = JobKind::kPlan;
  local.state = JobState::kRunning;
  local.run_id = local_run;
  local.experiment = "e1";
  ASSERT_TRUE(s->PutJob(local).ok());
  JobRecord remote = local;
  remote.id = 2;
  remote.run_id = remote_run;
  remote.executor = "slurm";
  remote.slurm_job_id = "4711";
  remote.slurm_state = "RUNNING";
  remote.node = "node7";
  remote.attempt = 2;
  remote.last_heartbeat_unix_s = 123.5;
  remote.worker_token_sha256 = std::string(64, 'a');
  ASSERT_TRUE(s->PutJob(remote).ok());
  JobRecord submitting = remote;  // Before sbatch answered: nothing to re-attach to.
  submitting.id = 3;
  submitting.run_id = NewRun(*s);
  submitting.slurm_job_id.clear();
  ASSERT_TRUE(s->PutJob(submitting).ok());
  StatusOr<JobRecord> got = s->GetJob(2);
  ASSERT_TRUE(got.ok());
  EXPECT_TRUE(got->remote());
  EXPECT_EQ(got->slurm_job_id, "4711");
  EXPECT_EQ(got->node, "node7");
  EXPECT_EQ(got->attempt, 2);
  EXPECT_EQ(got->last_heartbeat_unix_s, 123.5);
  EXPECT_EQ(got->worker_token_sha256, std::string(64, 'a'));
  ASSERT_EQ(s->ListUnfinishedRemoteJobs()->size(), 1u);
  EXPECT_EQ(s->ListUnfinishedRemoteJobs()->front().id, 2);
  EXPECT_EQ(*s->MarkUnfinishedJobsInterrupted(300, /*keep_remote=*/true), 2);
  EXPECT_EQ(s->GetJob(1)->state, JobState::kInterrupted);
  EXPECT_EQ(s->GetJob(3)->state, JobState::kInterrupted);
  EXPECT_EQ(s->GetJob(2)->state, JobState::kRunning);
  EXPECT_EQ(s->GetRun(local_run)->state, JobState::kInterrupted);
  EXPECT_NE(s->GetRun(remote_run)->state, JobState::kInterrupted);
  // Without keep_remote (a server restarted with the local executor) it is interrupted too.
  EXPECT_EQ(*s->MarkUnfinishedJobsInterrupted(400), 1);
  EXPECT_EQ(s->GetJob(2)->state, JobState::kInterrupted);
  EXPECT_TRUE(s->ListUnfinishedRemoteJobs()->empty());
}

// A run resumed from its checkpoint reports the episodes after it again: the rows stored after
// the checkpoint go, and the latest values are those before it.
TEST_F(StoreTest, DropMetricsAfterTheLatestCheckpoint) {
  auto s = Open();
  const int64_t run = NewRun(*s), other = NewRun(*s);
  EXPECT_TRUE(s->DropMetricsAfterLatestCheckpoint(run).ok());  // No checkpoint: nothing.
  s->AppendMetrics(run, {{"episode_return", 0, 1.0, 0}, {"episode_return", 1, 2.0, 0}});
  s->AppendMetrics(other, {{"episode_return", 0, 9.0, 0}});
  ASSERT_TRUE(s->PutCheckpoint(run, 2, "/ckpt").ok());
  s->AppendMetrics(run, {{"episode_return", 2, 3.0, 0}, {"critic_loss", 100, 0.5, 0}});
  s->AppendMetrics(other, {{"episode_return", 1, 8.0, 0}});
  ASSERT_TRUE(s->Flush().ok());
  EXPECT_EQ(s->GetRun(run)->latest_metrics.at("episode_return"), 3.0);
  ASSERT_TRUE(s->DropMetricsAfterLatestCheckpoint(run).ok());
  StatusOr<std::vector<MetricPoint>> kept = s->GetMetrics(run, "episode_return");
  ASSERT_TRUE(kept.ok());
  ASSERT_EQ(kept->size(), 2u);
  EXPECT_EQ(kept->back().step, 1);
  EXPECT_TRUE(s->GetMetrics(run, "critic_loss")->empty());
  EXPECT_EQ(s->GetRun(run)->latest_metrics.at("episode_return"), 2.0);
  EXPECT_EQ(s->GetRun(run)->latest_metrics.count("critic_loss"), 0u);
  EXPECT_EQ(s->GetMetrics(other, "episode_return")->size(), 2u);  // Another run's stay.
}

TEST_F(StoreTest, PlansLapsAndCheckpoints) {
  auto s = Open();
  const int64_t run = NewRun(*s);
  PlanRecord p;
  p.run_id = run;
  p.track = "senato";
  p.lap_time_s = 30.1;
  p.converged = true;
  p.summary_json = "{\"x\":1}";
  ASSERT_TRUE(p.nodes.AddColumn("x_m", {1, 2, 3}).ok());
  const int64_t plan_id = *s->PutPlan(p);
  EXPECT_EQ(s->GetPlan(plan_id)->nodes.Column("x_m"), (std::vector<double>{1, 2, 3}));
  EXPECT_EQ(s->GetPlan(plan_id + 1).status().code(), StatusCode::kNotFound);
  PlanFilter pf;
  pf.track = s->GetPlan(plan_id)->track;
  StatusOr<std::vector<PlanRecord>> plans = s->ListPlans(pf);
  ASSERT_EQ(plans->size(), 1u);
  EXPECT_EQ(plans->front().id, plan_id);
  EXPECT_TRUE(plans->front().nodes.empty());  // Lists carry no nodes.
  pf.before_id = plan_id;
  EXPECT_TRUE(s->ListPlans(pf)->empty());
  for (double t : {33.0, 0.0, 31.0, 35.0}) {
    LapRecord l;
    l.run_id = run;
    l.track = t == 35.0 ? "vendrell" : "senato";
    l.method = "mlt-tgrl";
    l.completed = t > 0;
    l.end_reason = t > 0 ? "goal" : "collision";
    l.lap_time_s = t;
    ASSERT_TRUE(l.trace.AddColumn("speed_mps", std::vector<double>(1000, t)).ok());
    ASSERT_TRUE(s->PutLap(l).ok());
  }
  LapFilter f;
  f.track = "senato";
  StatusOr<std::vector<LapRecord>> laps = s->ListLaps(f);
  ASSERT_EQ(laps->size(), 3u);
  EXPECT_EQ((*laps)[0].lap_time_s, 31.0);  // Fastest completed first, then the rest.
  EXPECT_EQ((*laps)[1].lap_time_s, 33.0);
  EXPECT_FALSE((*laps)[2].completed);
  EXPECT_TRUE((*laps)[0].trace.empty());  // Lists carry no traces.
  f.max_lap_time_s = 32;
  EXPECT_EQ(s->ListLaps(f)->size(), 1u);
  // Keyset paging walks the same order one row at a time, also across an insert before the
  // cursor (a faster lap) that an offset would have shifted.
  f = LapFilter();
  f.track = "senato";
  f.limit = 1;
  std::vector<double> seen;
  for (int page = 0; page < 3; ++page) {
    StatusOr<std::vector<LapRecord>> one = s->ListLaps(f);
    ASSERT_EQ(one->size(), 1u);
    seen.push_back(one->front().lap_time_s);
    f.after = LapFilter::After{one->front().completed, one->front().lap_time_s, one->front().id};
    if (page == 0) {
      LapRecord faster;
      faster.run_id = run;
      faster.track = "senato";
      faster.completed = true;
      faster.end_reason = "goal";
      faster.lap_time_s = 30.0;
      ASSERT_TRUE(s->PutLap(faster).ok());
    }
  }
  EXPECT_EQ(seen, (std::vector<double>{31.0, 33.0, 0.0}));
  f = LapFilter();
  f.completed_only = true;
  EXPECT_EQ(s->ListLaps(f)->size(), 4u);  // With the one inserted while paging.
  EXPECT_EQ(s->GetLap((*laps)[0].id)->trace.Column("speed_mps").size(), 1000u);
  EXPECT_EQ(s->LatestCheckpoint(run).status().code(), StatusCode::kNotFound);
  ASSERT_TRUE(s->PutCheckpoint(run, 50, "/a").ok());
  ASSERT_TRUE(s->PutCheckpoint(run, 100, "/b").ok());
  EXPECT_EQ(s->LatestCheckpoint(run)->path, "/b");
  EXPECT_EQ(s->LatestCheckpoint(run)->episode, 100);
}

TEST_F(StoreTest, PlansAndLapsKeepTheirSurfaceAndFilterByIt) {
  auto s = Open();
  const int64_t run = NewRun(*s);
  for (const char* surface : {"tarmac", "gravel", "gravel"}) {
    PlanRecord p;
    p.run_id = run;
    p.track = "senato";
    p.surface = surface;
    ASSERT_TRUE(s->PutPlan(p).ok());
    LapRecord l;
    l.run_id = run;
    l.track = "senato";
    l.surface = surface;
    l.completed = true;
    l.lap_time_s = 31;
    ASSERT_TRUE(s->PutLap(l).ok());
  }
  PlanFilter pf;
  pf.surface = "gravel";
  StatusOr<std::vector<PlanRecord>> plans = s->ListPlans(pf);
  ASSERT_EQ(plans->size(), 2u);
  EXPECT_EQ(plans->front().surface, "gravel");
  EXPECT_EQ(s->GetPlan(plans->front().id)->surface, "gravel");
  pf.surface = "snow";
  EXPECT_TRUE(s->ListPlans(pf)->empty());
  LapFilter lf;
  lf.surface = "tarmac";
  StatusOr<std::vector<LapRecord>> laps = s->ListLaps(lf);
  ASSERT_EQ(laps->size(), 1u);
  EXPECT_EQ(s->GetLap(laps->front().id)->surface, "tarmac");
  lf.surface = "";
  EXPECT_EQ(s->ListLaps(lf)->size(), 3u);
}

TEST_F(StoreTest, ASchema2DatabaseReadsItsPlansAndLapsAsTarmac) {
  // A row written before surfaces existed: schema 3 taken back to schema 2 (the surface columns
  // dropped), then opened again, which runs migration 3.
  {
    auto s = Open();
    PlanRecord p;
    p.track = "senato";
    p.surface = "gravel";
    ASSERT_TRUE(s->PutPlan(p).ok());
  }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path_.c_str(), &db), SQLITE_OK);
  // Down to schema 2 the way SQLite can: a table without the column, then user_version 2.
  ASSERT_EQ(sqlite3_exec(
                db,
                (std::string(kUndoSchema5) +
                 "ALTER TABLE plans DROP COLUMN surface; ALTER TABLE laps DROP COLUMN "
                 "surface; DROP INDEX jobs_request_id; ALTER TABLE jobs DROP COLUMN principal; "
                 "CREATE UNIQUE INDEX jobs_request_id ON jobs(request_id) WHERE request_id <> ''; "
                 "PRAGMA user_version = 2;")
                    .c_str(),
                nullptr, nullptr, nullptr),
            SQLITE_OK)
      << sqlite3_errmsg(db);
  sqlite3_close(db);
  auto s = Open();  // Migrates 2 -> 3.
  PlanFilter pf;
  StatusOr<std::vector<PlanRecord>> plans = s->ListPlans(pf);
  ASSERT_EQ(plans->size(), 1u);
  EXPECT_EQ(plans->front().surface, "tarmac");
}

TEST_F(StoreTest, ASchema3DatabaseReadsItsJobsAsAnonymous) {
  {
    auto s = Open();
    JobRecord j;
    j.id = 1;
    j.kind = JobKind::kPlan;
    j.principal = "alice";
    ASSERT_TRUE(s->PutJob(j).ok());
  }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path_.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(
                db,
                (std::string(kUndoSchema5) +
                 "DROP INDEX jobs_request_id; ALTER TABLE jobs DROP COLUMN principal; "
                 "CREATE UNIQUE INDEX jobs_request_id ON jobs(request_id) WHERE request_id <> ''; "
                 "PRAGMA user_version = 3;")
                    .c_str(),
                nullptr, nullptr, nullptr),
            SQLITE_OK)
      << sqlite3_errmsg(db);
  sqlite3_close(db);
  auto s = Open();  // Migrates 3 -> 4.
  StatusOr<JobRecord> j = s->GetJob(1);
  ASSERT_TRUE(j.ok()) << j.status().ToString();
  EXPECT_EQ(j->principal, "anonymous");
}

TEST_F(StoreTest, ListsLeaveOutRequestsAndConfigsThatGetHas) {
  auto s = Open();
  const std::string big(1 << 20, 'x');  // An uploaded track's worth.
  RunRecord r;
  r.experiment = "e";
  r.kind = JobKind::kPlan;
  r.config_json = big;
  StatusOr<int64_t> run = s->CreateRun(r);
  ASSERT_TRUE(run.ok());
  JobRecord j;
  j.id = 1;
  j.kind = JobKind::kPlan;
  j.run_id = *run;
  j.request = big;
  j.principal = "bob";
  ASSERT_TRUE(s->PutJob(j).ok());
  StatusOr<std::vector<JobRecord>> jobs = s->ListJobs(JobFilter{});
  ASSERT_TRUE(jobs.ok());
  ASSERT_EQ(jobs->size(), 1u);
  EXPECT_EQ(jobs->front().request, "");
  EXPECT_EQ(jobs->front().principal, "bob");
  EXPECT_EQ(s->GetJob(1)->request, big);
  StatusOr<std::vector<RunRecord>> runs = s->ListRuns(RunFilter{});
  ASSERT_TRUE(runs.ok());
  ASSERT_EQ(runs->size(), 1u);
  EXPECT_EQ(runs->front().config_json, "");
  EXPECT_EQ(s->GetRun(*run)->config_json, big);
}

TEST_F(StoreTest, ConcurrentWritersAndReadersAllLand) {
  auto s = Open();
  const int64_t run = NewRun(*s);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < 250; ++i) {
        s->AppendMetrics(run, {{"k" + std::to_string(t), i, static_cast<double>(i), 0.0}});
        if (i % 50 == 0) (void)s->GetRun(run);
      }
    });
  }
  for (auto& th : threads) th.join();
  ASSERT_TRUE(s->Flush().ok());
  for (int t = 0; t < 4; ++t) {
    EXPECT_EQ(s->GetMetrics(run, "k" + std::to_string(t))->size(), 250u);
    EXPECT_EQ(s->GetRun(run)->latest_metrics.at("k" + std::to_string(t)), 249.0);
  }
}

TEST_F(StoreTest, StudiesAreStoredFoundByRequestIdAndListedNewestFirst) {
  std::unique_ptr<SqliteStore> store = Open();
  ASSERT_TRUE(store);
  StudyRecord a;
  a.principal = "ada";
  a.request_id = "paper";
  a.active = true;
  a.created_unix_s = a.updated_unix_s = 100;
  a.body = std::string("\0body\xff", 6);  // Bytes, not text.
  StatusOr<int64_t> first = store->CreateStudy(a);
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  StatusOr<int64_t> dup = store->CreateStudy(a);
  EXPECT_EQ(dup.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(dup.status().field(), "request_id");
  StudyRecord b = a;
  b.principal = "bob";  // Request ids are each principal's own.
  StatusOr<int64_t> second = store->CreateStudy(b);
  ASSERT_TRUE(second.ok()) << second.status().ToString();
  EXPECT_GT(*second, *first);

  StatusOr<StudyRecord> got = store->GetStudy(*first);
  ASSERT_TRUE(got.ok());
  EXPECT_EQ(got->body, a.body);
  EXPECT_EQ(got->principal, "ada");
  EXPECT_TRUE(got->active);
  StatusOr<std::optional<StudyRecord>> found = store->FindStudyByRequestId("bob", "paper");
  ASSERT_TRUE(found.ok() && found->has_value());
  EXPECT_EQ((*found)->id, *second);
  EXPECT_FALSE(store->FindStudyByRequestId("bob", "other")->has_value());

  got->active = false;
  got->updated_unix_s = 200;
  got->body = "ended";
  ASSERT_TRUE(store->UpdateStudy(*got).ok());
  StatusOr<std::vector<StudyRecord>> active = store->ListStudies(0, 10, true);
  ASSERT_TRUE(active.ok());
  ASSERT_EQ(active->size(), 1u);
  EXPECT_EQ((*active)[0].id, *second);
  StatusOr<std::vector<StudyRecord>> all = store->ListStudies(0, 10, false);
  ASSERT_EQ(all->size(), 2u);
  EXPECT_EQ((*all)[0].id, *second);  // Newest first.
  EXPECT_EQ((*all)[1].body, "ended");
  StatusOr<std::vector<StudyRecord>> page = store->ListStudies(*second, 10, false);
  ASSERT_EQ(page->size(), 1u);
  EXPECT_EQ((*page)[0].id, *first);
  EXPECT_EQ(store->GetStudy(99).status().code(), StatusCode::kNotFound);
}

}  // namespace
}  // namespace driftlab

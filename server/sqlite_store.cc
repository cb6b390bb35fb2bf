#include "server/sqlite_store.h"

#include <sqlite3.h>

#include <cmath>
#include <condition_variable>
#include <cstdlib>
#include <ctime>
#include <deque>
#include <filesystem>
#include <functional>
#include <future>
#include <iostream>
#include <limits>
#include <mutex>
#include <sstream>
#include <thread>
#include <unordered_map>
#include <utility>

namespace driftlab {
namespace {

// Each entry moves the schema from version i to i + 1.
const char* const kMigrations[] = {
    R"SQL(
CREATE TABLE experiments(
  id INTEGER PRIMARY KEY,
  name TEXT NOT NULL UNIQUE,
  created_unix_s REAL NOT NULL
) STRICT;
CREATE TABLE runs(
  id INTEGER PRIMARY KEY,
  experiment_id INTEGER NOT NULL REFERENCES experiments(id),
  kind TEXT NOT NULL,
  status TEXT NOT NULL,
  config_json TEXT NOT NULL,
  seed INTEGER NOT NULL,
  code_version TEXT NOT NULL,
  created_unix_s REAL NOT NULL,
  started_unix_s REAL NOT NULL DEFAULT 0,
  finished_unix_s REAL NOT NULL DEFAULT 0,
  error TEXT NOT NULL DEFAULT '',
  job_id TEXT NOT NULL DEFAULT ''
) STRICT;
CREATE INDEX runs_experiment ON runs(experiment_id, id);
CREATE TABLE params(
  run_id INTEGER NOT NULL REFERENCES runs(id),
  key TEXT NOT NULL,
  value TEXT NOT NULL,
  PRIMARY KEY(run_id, key)
) STRICT, WITHOUT ROWID;
-- value is NULL for NaN (SQLite stores NaN as NULL); NOT NULL otherwise.
CREATE TABLE metrics(
  run_id INTEGER NOT NULL,
  key TEXT NOT NULL,
  step INTEGER NOT NULL,
  value REAL,
  wall_time_s REAL NOT NULL
) STRICT;
CREATE INDEX metrics_run_key_step ON metrics(run_id, key, step);
CREATE TABLE latest_metrics(
  run_id INTEGER NOT NULL,
  key TEXT NOT NULL,
  step INTEGER NOT NULL,
  value REAL,
  PRIMARY KEY(run_id, key)
) STRICT, WITHOUT ROWID;
CREATE TABLE jobs(
  id TEXT PRIMARY KEY,
  number INTEGER NOT NULL,
  kind TEXT NOT NULL,
  state TEXT NOT NULL,
  request_id TEXT NOT NULL,
  request BLOB NOT NULL,
  experiment TEXT NOT NULL,
  run_id INTEGER NOT NULL,
  progress REAL NOT NULL,
  progress_text TEXT NOT NULL,
  created_unix_s REAL NOT NULL,
  started_unix_s REAL NOT NULL,
  finished_unix_s REAL NOT NULL,
  error TEXT NOT NULL,
  plan_id INTEGER NOT NULL,
  lap_ids TEXT NOT NULL,
  has_checkpoint INTEGER NOT NULL,
  lap_time_s REAL NOT NULL
) STRICT;
CREATE UNIQUE INDEX jobs_request_id ON jobs(request_id) WHERE request_id <> '';
CREATE INDEX jobs_number ON jobs(number);
CREATE TABLE plans(
  id INTEGER PRIMARY KEY,
  run_id INTEGER NOT NULL,
  track TEXT NOT NULL,
  closed INTEGER NOT NULL,
  lap_time_s REAL NOT NULL,
  converged INTEGER NOT NULL,
  summary_json TEXT NOT NULL,
  nodes BLOB NOT NULL,
  created_unix_s REAL NOT NULL
) STRICT;
CREATE TABLE laps(
  id INTEGER PRIMARY KEY,
  run_id INTEGER NOT NULL,
  track TEXT NOT NULL,
  method TEXT NOT NULL,
  completed INTEGER NOT NULL,
  end_reason TEXT NOT NULL,
  lap_time_s REAL NOT NULL,
  sideslip_max_deg REAL NOT NULL,
  speed_max_mps REAL NOT NULL,
  speed_avg_mps REAL NOT NULL,
  yaw_error_max_deg REAL NOT NULL,
  offset_max_m REAL NOT NULL,
  offset_avg_m REAL NOT NULL,
  created_unix_s REAL NOT NULL,
  trace BLOB NOT NULL
) STRICT;
CREATE INDEX laps_track_method ON laps(track, method, lap_time_s);
CREATE INDEX laps_run ON laps(run_id);
CREATE TABLE checkpoints(
  run_id INTEGER NOT NULL,
  episode INTEGER NOT NULL,
  path TEXT NOT NULL,
  created_unix_s REAL NOT NULL
) STRICT;
CREATE INDEX checkpoints_run ON checkpoints(run_id, episode);
)SQL",
    // Version 2: error codes, typed job results, plan listing.
    R"SQL(
ALTER TABLE runs ADD COLUMN error_code INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN error_code INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN converged INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN episodes_done INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN env_steps INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN checkpoint_episode INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN first_lap_time_s REAL NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN first_lap_episode INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN best_lap_time_s REAL NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN statistics BLOB NOT NULL DEFAULT x'';
ALTER TABLE jobs ADD COLUMN last_sequence INTEGER NOT NULL DEFAULT 1;
UPDATE runs SET error_code = 10 WHERE status = 'interrupted';
UPDATE runs SET error_code = 1 WHERE status = 'cancelled';
UPDATE runs SET error_code = 13 WHERE status = 'failed';
UPDATE jobs SET error_code = 10 WHERE state = 'interrupted';
UPDATE jobs SET error_code = 1 WHERE state = 'cancelled';
UPDATE jobs SET error_code = 13 WHERE state = 'failed';
ALTER TABLE laps ADD COLUMN yaw_error_avg_deg REAL NOT NULL DEFAULT 0;
-- Version 1 stored the old API's request messages; they do not parse as the new ones.
UPDATE jobs SET request = x'';
CREATE INDEX plans_track ON plans(track, id);
CREATE INDEX laps_order ON laps(completed, lap_time_s, id);
)SQL",
    // Version 3: surfaces. Everything stored before was planned or driven on tarmac.
    R"SQL(
ALTER TABLE plans ADD COLUMN surface TEXT NOT NULL DEFAULT 'tarmac';
ALTER TABLE laps ADD COLUMN surface TEXT NOT NULL DEFAULT 'tarmac';
)SQL",
    // Version 4: principals. Jobs before had no authentication: "anonymous".
    R"SQL(
ALTER TABLE jobs ADD COLUMN principal TEXT NOT NULL DEFAULT 'anonymous';
DROP INDEX jobs_request_id;
CREATE UNIQUE INDEX jobs_request_id ON jobs(principal, request_id) WHERE request_id <> '';
)SQL",
    // Version 5: executors. Jobs before ran in a thread of the server.
    R"SQL(
ALTER TABLE jobs ADD COLUMN executor TEXT NOT NULL DEFAULT 'local';
ALTER TABLE jobs ADD COLUMN slurm_job_id TEXT NOT NULL DEFAULT '';
ALTER TABLE jobs ADD COLUMN slurm_state TEXT NOT NULL DEFAULT '';
ALTER TABLE jobs ADD COLUMN slurm_reason TEXT NOT NULL DEFAULT '';
ALTER TABLE jobs ADD COLUMN node TEXT NOT NULL DEFAULT '';
ALTER TABLE jobs ADD COLUMN last_heartbeat_unix_s REAL NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN attempt INTEGER NOT NULL DEFAULT 0;
ALTER TABLE jobs ADD COLUMN worker_token_sha256 TEXT NOT NULL DEFAULT '';
ALTER TABLE checkpoints ADD COLUMN metrics_rowid INTEGER NOT NULL DEFAULT 0;
)SQL",
    // Version 6: studies (server/studies.h).
    R"SQL(
CREATE TABLE studies(
  id INTEGER PRIMARY KEY,
  principal TEXT NOT NULL,
  request_id TEXT NOT NULL DEFAULT '',
  active INTEGER NOT NULL,
  created_unix_s REAL NOT NULL,
  updated_unix_s REAL NOT NULL,
  body BLOB NOT NULL
);
CREATE UNIQUE INDEX studies_request_id ON studies(principal, request_id) WHERE request_id <> '';
CREATE INDEX studies_active ON studies(active, id);
)SQL",
};
constexpr int kNumMigrations = sizeof(kMigrations) / sizeof(kMigrations[0]);

// A prepared statement in use: reset when it goes out of scope, so that no statement keeps a
// read snapshot (or a write lock) open between calls.
class Stmt {
 public:
  explicit Stmt(sqlite3_stmt* s) : s_(s) {}
  Stmt(const Stmt&) = delete;
  Stmt& operator=(const Stmt&) = delete;
  ~Stmt() {
    if (s_) sqlite3_reset(s_);
  }
  operator sqlite3_stmt*() const { return s_; }  // NOLINT: used as the handle.

 private:
  sqlite3_stmt* s_;
};

// A connection with its prepared statements.
class Conn {
 public:
  ~Conn() {
    for (auto& [sql, stmt] : stmts_) sqlite3_finalize(stmt);
    if (db_) sqlite3_close(db_);
  }
  Status Open(const std::string& path, int busy_ms) {
    if (sqlite3_open_v2(path.c_str(), &db_,
                        SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX,
                        nullptr) != SQLITE_OK) {
      return Status::InvalidArgument(
          path + ": cannot open database: " + (db_ ? sqlite3_errmsg(db_) : "out of memory"));
    }
    sqlite3_busy_timeout(db_, busy_ms);
    sqlite3_extended_result_codes(db_, 1);
    return Status::Ok();
  }
  Status Exec(const std::string& sql) {
    char* msg = nullptr;
    if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &msg) != SQLITE_OK) {
      std::string m = msg ? msg : sqlite3_errmsg(db_);
      sqlite3_free(msg);
      return Status::Internal("sqlite: " + m);
    }
    return Status::Ok();
  }
  // A prepared statement with its bindings cleared. Every statement is a literal of this file;
  // one that does not compile is a bug.
  sqlite3_stmt* Raw(const char* sql) {
    auto it = stmts_.find(sql);
    if (it != stmts_.end()) {
      sqlite3_reset(it->second);
      sqlite3_clear_bindings(it->second);
      return it->second;
    }
    sqlite3_stmt* stmt = nullptr;
    if (sqlite3_prepare_v3(db_, sql, -1, SQLITE_PREPARE_PERSISTENT, &stmt, nullptr) != SQLITE_OK) {
      std::cerr << "driftlab store: cannot prepare [" << sql << "]: " << sqlite3_errmsg(db_)
                << "\n";
      std::abort();
    }
    stmts_.emplace(sql, stmt);
    return stmt;
  }
  std::string Error() const { return sqlite3_errmsg(db_); }
  sqlite3* db() { return db_; }

 private:
  sqlite3* db_ = nullptr;
  std::unordered_map<const char*, sqlite3_stmt*> stmts_;
};

// Binds values by position from 1.
struct Binder {
  sqlite3_stmt* s;
  int i = 1;
  Binder& operator()(int64_t v) {
    sqlite3_bind_int64(s, i++, v);
    return *this;
  }
  Binder& operator()(int v) {
    sqlite3_bind_int64(s, i++, v);
    return *this;
  }
  Binder& operator()(uint64_t v) {
    sqlite3_bind_int64(s, i++, static_cast<int64_t>(v));
    return *this;
  }
  Binder& operator()(bool v) {
    sqlite3_bind_int64(s, i++, v ? 1 : 0);
    return *this;
  }
  Binder& operator()(double v) {
    if (std::isnan(v)) {
      sqlite3_bind_null(s, i++);
    } else {
      sqlite3_bind_double(s, i++, v);
    }
    return *this;
  }
  Binder& operator()(const std::string& v) {
    sqlite3_bind_text(s, i++, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
    return *this;
  }
  Binder& operator()(const char* v) { return (*this)(std::string(v)); }
  Binder& Blob(const std::string& v) {
    sqlite3_bind_blob(s, i++, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
    return *this;
  }
};

std::string Text(sqlite3_stmt* s, int col) {
  const unsigned char* t = sqlite3_column_text(s, col);
  return t ? std::string(reinterpret_cast<const char*>(t), sqlite3_column_bytes(s, col)) : "";
}
std::string BlobOf(sqlite3_stmt* s, int col) {
  const void* b = sqlite3_column_blob(s, col);
  return b ? std::string(static_cast<const char*>(b), sqlite3_column_bytes(s, col)) : "";
}
double Real(sqlite3_stmt* s, int col) {
  return sqlite3_column_type(s, col) == SQLITE_NULL ? std::numeric_limits<double>::quiet_NaN()
                                                    : sqlite3_column_double(s, col);
}
int64_t Int(sqlite3_stmt* s, int col) { return sqlite3_column_int64(s, col); }

Status StepDone(Conn& c, sqlite3_stmt* s, const char* what) {
  const int rc = sqlite3_step(s);
  if (rc != SQLITE_DONE && rc != SQLITE_ROW) {
    return Status::Internal(std::string("sqlite: ") + what + ": " + c.Error());
  }
  return Status::Ok();
}

std::string JoinIds(const std::vector<int64_t>& ids) {
  std::string out;
  for (int64_t id : ids) out += (out.empty() ? "" : ",") + std::to_string(id);
  return out;
}
std::vector<int64_t> SplitIds(const std::string& s) {
  std::vector<int64_t> ids;
  std::stringstream ss(s);
  std::string part;
  while (std::getline(ss, part, ',')) {
    if (!part.empty()) ids.push_back(std::stoll(part));
  }
  return ids;
}

// Job ids are stored as text ("job-<n>") beside their number, as in schema version 1.
std::string JobIdText(int64_t id) { return id == 0 ? "" : "job-" + std::to_string(id); }

// Error codes are stored as gRPC's numbers (google.rpc.Code), so the column reads the same in
// any client of the database.
constexpr std::pair<StatusCode, int64_t> kStoredCodes[] = {
    {StatusCode::kOk, 0},
    {StatusCode::kCancelled, 1},
    {StatusCode::kInvalidArgument, 3},
    {StatusCode::kNotFound, 5},
    {StatusCode::kResourceExhausted, 8},
    {StatusCode::kFailedPrecondition, 9},
    {StatusCode::kAborted, 10},
    {StatusCode::kInternal, 13},
    {StatusCode::kUnavailable, 14},
    {StatusCode::kPermissionDenied, 7},
};
int64_t StoredCode(StatusCode c) {
  for (const auto& [code, stored] : kStoredCodes) {
    if (code == c) return stored;
  }
  return 2;  // UNKNOWN
}
StatusCode CodeOf(int64_t stored) {
  for (const auto& [code, number] : kStoredCodes) {
    if (number == stored) return code;
  }
  return StatusCode::kInternal;
}

int64_t JobNumber(const std::string& id) {
  const auto dash = id.rfind('-');
  if (dash == std::string::npos) return 0;
  char* end = nullptr;
  const long long n = std::strtoll(id.c_str() + dash + 1, &end, 10);
  return *end == '\0' ? n : 0;
}

}  // namespace

class SqliteStore::Impl {
 public:
  std::string path;
  SqliteStoreOptions options;
  Conn writer, reader;
  std::mutex read_mu;

  struct Op {
    std::function<Status(Conn&)> fn;
    std::promise<Status>* done = nullptr;  // Null for fire-and-forget writes.
  };
  std::mutex mu;
  std::condition_variable cv;
  std::deque<Op> queue;
  bool stop = false;
  Status last_async_error;
  std::thread thread;

  void WriterLoop() {
    std::vector<Op> batch;
    for (;;) {
      {
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] { return stop || !queue.empty(); });
        if (queue.empty() && stop) return;
        while (!queue.empty() && static_cast<int>(batch.size()) < options.max_batch) {
          batch.push_back(std::move(queue.front()));
          queue.pop_front();
        }
      }
      std::vector<Status> results(batch.size());
      Status begin = writer.Exec("BEGIN IMMEDIATE");
      if (begin.ok()) {
        for (size_t i = 0; i < batch.size(); ++i) {
          // A savepoint per write: a failed one leaves the others of the batch intact.
          writer.Exec("SAVEPOINT w");
          results[i] = batch[i].fn(writer);
          if (!results[i].ok()) writer.Exec("ROLLBACK TO w");
          writer.Exec("RELEASE w");
        }
        Status commit = writer.Exec("COMMIT");
        if (!commit.ok()) {
          writer.Exec("ROLLBACK");
          for (Status& r : results) r = commit;
        }
      } else {
        for (Status& r : results) r = begin;
      }
      for (size_t i = 0; i < batch.size(); ++i) {
        if (batch[i].done) {
          batch[i].done->set_value(results[i]);
        } else if (!results[i].ok()) {
          std::lock_guard<std::mutex> lock(mu);
          last_async_error = results[i];
        }
      }
      batch.clear();
    }
  }

  void Enqueue(Op op) {
    {
      std::lock_guard<std::mutex> lock(mu);
      queue.push_back(std::move(op));
    }
    cv.notify_one();
  }

  // Runs `fn` on the writer connection inside a transaction and waits for its commit.
  Status Write(std::function<Status(Conn&)> fn) {
    std::promise<Status> done;
    std::future<Status> f = done.get_future();
    Enqueue(Op{std::move(fn), &done});
    return f.get();
  }

  int64_t ExperimentId(Conn& c, const std::string& name, double now, Status* st) {
    {
      Stmt s(
          c.Raw("INSERT INTO experiments(name, created_unix_s) VALUES(?, ?) "
                "ON CONFLICT(name) DO NOTHING"));
      Binder{s}(name)(now);
      *st = StepDone(c, s, "insert experiment");
    }
    Stmt q(c.Raw("SELECT id FROM experiments WHERE name = ?"));
    Binder{q}(name);
    return sqlite3_step(q) == SQLITE_ROW ? Int(q, 0) : 0;
  }
};

SqliteStore::SqliteStore(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

SqliteStore::~SqliteStore() {
  {
    std::lock_guard<std::mutex> lock(impl_->mu);
    impl_->stop = true;
  }
  impl_->cv.notify_one();
  if (impl_->thread.joinable()) impl_->thread.join();
}

int SqliteStore::SchemaVersion() { return kNumMigrations; }

StatusOr<std::unique_ptr<SqliteStore>> SqliteStore::Open(const std::string& path,
                                                         const SqliteStoreOptions& options) {
  auto impl = std::make_unique<Impl>();
  impl->path = path;
  impl->options = options;
  const std::filesystem::path parent = std::filesystem::path(path).parent_path();
  std::error_code ec;
  if (!parent.empty()) std::filesystem::create_directories(parent, ec);
  if (Status s = impl->writer.Open(path, options.busy_timeout_ms); !s.ok()) return s;
  Conn& w = impl->writer;
  auto fail = [&path](const Status& s) {
    return Status(s.code() == StatusCode::kInternal ? StatusCode::kFailedPrecondition : s.code(),
                  path + ": " + s.message());
  };
  if (Status s = w.Exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=NORMAL; "
                        "PRAGMA foreign_keys=ON;");
      !s.ok()) {
    return fail(s);  // e.g. "file is not a database".
  }
  Stmt v(w.Raw("PRAGMA user_version"));
  if (!v || sqlite3_step(v) != SQLITE_ROW) return fail(Status::Internal(w.Error()));
  const int version = static_cast<int>(Int(v, 0));
  sqlite3_reset(v);
  // 0x44524c42 = "DRLB": marks the file as driftlab's.
  constexpr int kApplicationId = 0x44524c42;
  Stmt app(w.Raw("PRAGMA application_id"));
  const int application_id = sqlite3_step(app) == SQLITE_ROW ? static_cast<int>(Int(app, 0)) : 0;
  sqlite3_reset(app);
  Stmt tables(w.Raw("SELECT COUNT(*) FROM sqlite_master"));
  const int64_t objects = sqlite3_step(tables) == SQLITE_ROW ? Int(tables, 0) : 0;
  sqlite3_reset(tables);
  if (application_id != kApplicationId && (version != 0 || objects != 0)) {
    return Status::FailedPrecondition(path +
                                      ": is a SQLite database of another application (not "
                                      "driftlab's); refusing to change it");
  }
  if (version > kNumMigrations) {
    return Status::FailedPrecondition(path + ": database schema version " +
                                      std::to_string(version) + " is newer than this build's (" +
                                      std::to_string(kNumMigrations) + ")");
  }
  for (int i = version; i < kNumMigrations; ++i) {
    Status s = w.Exec(std::string("BEGIN IMMEDIATE;") + kMigrations[i] +
                      "PRAGMA user_version=" + std::to_string(i + 1) +
                      "; PRAGMA application_id=" + std::to_string(kApplicationId) + "; COMMIT;");
    if (!s.ok()) {
      w.Exec("ROLLBACK");
      return fail(Status::Internal("migration to schema " + std::to_string(i + 1) +
                                   " failed: " + s.message()));
    }
  }
  if (Status s = impl->reader.Open(path, options.busy_timeout_ms); !s.ok()) return s;
  impl->reader.Exec("PRAGMA foreign_keys=ON;");
  Impl* raw = impl.get();
  impl->thread = std::thread([raw] { raw->WriterLoop(); });
  return std::unique_ptr<SqliteStore>(new SqliteStore(std::move(impl)));
}

std::string SqliteStore::location() const { return impl_->path; }

StatusOr<int64_t> SqliteStore::CreateRun(const RunRecord& run) {
  int64_t id = 0;
  Status st = impl_->Write([&](Conn& c) {
    Status e;
    const int64_t exp = impl_->ExperimentId(c, run.experiment, run.created_unix_s, &e);
    if (!e.ok()) return e;
    Stmt s(
        c.Raw("INSERT INTO runs(experiment_id, kind, status, config_json, seed, code_version, "
              "created_unix_s, started_unix_s, finished_unix_s, error, job_id, error_code) "
              "VALUES(?,?,?,?,?,?,?,?,?,?,?,?)"));
    Binder{s}(exp)(JobKindName(run.kind))(JobStateName(run.state))(run.config_json)(run.seed)(
        run.code_version)(run.created_unix_s)(run.started_unix_s)(run.finished_unix_s)(run.error)(
        JobIdText(run.job_id))(StoredCode(run.error_code));
    if (Status r = StepDone(c, s, "insert run"); !r.ok()) return r;
    id = sqlite3_last_insert_rowid(c.db());
    for (const auto& [k, v] : run.params) {
      Stmt p(c.Raw("INSERT OR REPLACE INTO params(run_id, key, value) VALUES(?,?,?)"));
      Binder{p}(id)(k)(v);
      if (Status r = StepDone(c, p, "insert param"); !r.ok()) return r;
    }
    return Status::Ok();
  });
  if (!st.ok()) return st;
  return id;
}

Status SqliteStore::UpdateRun(const RunRecord& run) {
  return impl_->Write([&](Conn& c) {
    Stmt s(
        c.Raw("UPDATE runs SET status=?, started_unix_s=?, finished_unix_s=?, error=?, job_id=?, "
              "error_code=? WHERE id=?"));
    Binder{s}(JobStateName(run.state))(run.started_unix_s)(run.finished_unix_s)(run.error)(
        JobIdText(run.job_id))(StoredCode(run.error_code))(run.id);
    if (Status r = StepDone(c, s, "update run"); !r.ok()) return r;
    if (sqlite3_changes(c.db()) == 0) return Status::NotFound("run " + std::to_string(run.id));
    return Status::Ok();
  });
}

namespace {
#define DRIFTLAB_RUN_COLUMNS(config)                                                        \
  "SELECT r.id, e.name, r.kind, r.status, " config                                          \
  ", r.seed, r.code_version, "                                                              \
  "r.created_unix_s, r.started_unix_s, r.finished_unix_s, r.error, r.job_id, r.error_code " \
  "FROM runs r "                                                                            \
  "JOIN experiments e ON e.id = r.experiment_id "
constexpr const char* kRunColumns = DRIFTLAB_RUN_COLUMNS("r.config_json");
// Lists leave out the config (the job's spec, with an uploaded track's text).
constexpr const char* kRunListColumns = DRIFTLAB_RUN_COLUMNS("''");
#undef DRIFTLAB_RUN_COLUMNS

RunRecord ReadRun(sqlite3_stmt* s) {
  RunRecord r;
  r.id = Int(s, 0);
  r.experiment = Text(s, 1);
  r.kind = JobKindFromName(Text(s, 2));
  r.state = JobStateFromName(Text(s, 3));
  r.config_json = Text(s, 4);
  r.seed = static_cast<uint64_t>(Int(s, 5));
  r.code_version = Text(s, 6);
  r.created_unix_s = Real(s, 7);
  r.started_unix_s = Real(s, 8);
  r.finished_unix_s = Real(s, 9);
  r.error = Text(s, 10);
  r.job_id = JobNumber(Text(s, 11));
  r.error_code = CodeOf(Int(s, 12));
  return r;
}

void ReadRunDetails(Conn& c, RunRecord* r) {
  Stmt p(c.Raw("SELECT key, value FROM params WHERE run_id = ?"));
  Binder{p}(r->id);
  while (sqlite3_step(p) == SQLITE_ROW) r->params[Text(p, 0)] = Text(p, 1);
  Stmt m(c.Raw("SELECT key, value FROM latest_metrics WHERE run_id = ?"));
  Binder{m}(r->id);
  while (sqlite3_step(m) == SQLITE_ROW) r->latest_metrics[Text(m, 0)] = Real(m, 1);
}
}  // namespace

StatusOr<RunRecord> SqliteStore::GetRun(int64_t id) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Conn& c = impl_->reader;
  static const std::string sql = std::string(kRunColumns) + "WHERE r.id = ?";
  Stmt s(c.Raw(sql.c_str()));
  Binder{s}(id);
  if (sqlite3_step(s) != SQLITE_ROW) {
    return Status::NotFound("runs/" + std::to_string(id) + " does not exist");
  }
  RunRecord r = ReadRun(s);
  sqlite3_reset(s);
  ReadRunDetails(c, &r);
  return r;
}

StatusOr<std::vector<RunRecord>> SqliteStore::ListRuns(const RunFilter& f) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Conn& c = impl_->reader;
  static const std::string sql = std::string(kRunListColumns) +
                                 "WHERE (?1 = '' OR e.name = ?1) AND (?2 = '' OR r.kind = ?2) "
                                 "AND (?3 = 0 OR r.id < ?3) ORDER BY r.id DESC LIMIT ?4";
  Stmt s(c.Raw(sql.c_str()));
  Binder{s}(f.experiment)(JobKindName(f.kind))(f.before_id)(f.limit);
  std::vector<RunRecord> runs;
  while (sqlite3_step(s) == SQLITE_ROW) runs.push_back(ReadRun(s));
  sqlite3_reset(s);
  for (RunRecord& r : runs) ReadRunDetails(c, &r);
  return runs;
}

StatusOr<std::vector<ExperimentRecord>> SqliteStore::ListExperiments(int limit,
                                                                     const std::string& after) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Conn& c = impl_->reader;
  Stmt s(c.Raw(
      "SELECT e.name, e.created_unix_s, (SELECT COUNT(*) FROM runs r WHERE r.experiment_id = e.id) "
      "FROM experiments e WHERE e.name > ?1 ORDER BY e.name LIMIT ?2"));
  Binder{s}(after)(limit);
  std::vector<ExperimentRecord> out;
  while (sqlite3_step(s) == SQLITE_ROW) out.push_back({Text(s, 0), Real(s, 1), Int(s, 2)});
  return out;
}

void SqliteStore::AppendMetrics(int64_t run_id, std::vector<MetricPoint> points) {
  if (points.empty()) return;
  impl_->Enqueue(Impl::Op{[run_id, points = std::move(points)](Conn& c) {
    Stmt s(c.Raw("INSERT INTO metrics(run_id, key, step, value, wall_time_s) VALUES(?,?,?,?,?)"));
    std::unordered_map<std::string, const MetricPoint*> latest;
    for (const MetricPoint& p : points) {
      sqlite3_reset(s);
      Binder{s}(run_id)(p.key)(p.step)(p.value)(p.wall_time_s);
      if (Status r = StepDone(c, s, "insert metric"); !r.ok()) return r;
      const MetricPoint*& l = latest[p.key];
      if (!l || p.step >= l->step) l = &p;
    }
    Stmt u(
        c.Raw("INSERT INTO latest_metrics(run_id, key, step, value) VALUES(?1,?2,?3,?4) "
              "ON CONFLICT(run_id, key) DO UPDATE SET step = ?3, value = ?4 WHERE ?3 >= step"));
    for (const auto& [key, p] : latest) {
      sqlite3_reset(u);
      Binder{u}(run_id)(key)(p->step)(p->value);
      if (Status r = StepDone(c, u, "update latest metric"); !r.ok()) return r;
    }
    return Status::Ok();
  }});
}

StatusOr<std::vector<MetricPoint>> SqliteStore::GetMetrics(int64_t run_id, const std::string& key) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Conn& c = impl_->reader;
  Stmt s(
      c.Raw("SELECT step, value, wall_time_s FROM metrics WHERE run_id = ? AND key = ? "
            "ORDER BY step, rowid"));
  Binder{s}(run_id)(key);
  std::vector<MetricPoint> out;
  while (sqlite3_step(s) == SQLITE_ROW) out.push_back({key, Int(s, 0), Real(s, 1), Real(s, 2)});
  return out;
}

Status SqliteStore::PutJob(const JobRecord& j) {
  const std::string statistics = j.statistics.empty() ? "" : EncodeTraceBlob(j.statistics);
  return impl_->Write([&](Conn& c) {
    // The request, its id and the creation time are written once; later writes update the rest.
    Stmt s(c.Raw(
        "INSERT INTO jobs(id, number, kind, state, request_id, request, experiment, "
        "run_id, progress, progress_text, created_unix_s, started_unix_s, finished_unix_s, error, "
        "plan_id, lap_ids, has_checkpoint, lap_time_s, error_code, converged, episodes_done, "
        "env_steps, checkpoint_episode, first_lap_time_s, first_lap_episode, best_lap_time_s, "
        "statistics, last_sequence, principal, executor, slurm_job_id, slurm_state, "
        "slurm_reason, node, last_heartbeat_unix_s, attempt, worker_token_sha256) "
        "VALUES(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?) "
        "ON CONFLICT(id) DO UPDATE SET state=excluded.state, progress=excluded.progress, "
        "progress_text=excluded.progress_text, started_unix_s=excluded.started_unix_s, "
        "finished_unix_s=excluded.finished_unix_s, error=excluded.error, plan_id=excluded.plan_id, "
        "lap_ids=excluded.lap_ids, has_checkpoint=excluded.has_checkpoint, "
        "lap_time_s=excluded.lap_time_s, error_code=excluded.error_code, "
        "converged=excluded.converged, episodes_done=excluded.episodes_done, "
        "env_steps=excluded.env_steps, checkpoint_episode=excluded.checkpoint_episode, "
        "first_lap_time_s=excluded.first_lap_time_s, first_lap_episode=excluded.first_lap_episode, "
        "best_lap_time_s=excluded.best_lap_time_s, statistics=excluded.statistics, "
        "last_sequence=excluded.last_sequence, executor=excluded.executor, "
        "slurm_job_id=excluded.slurm_job_id, slurm_state=excluded.slurm_state, "
        "slurm_reason=excluded.slurm_reason, node=excluded.node, "
        "last_heartbeat_unix_s=excluded.last_heartbeat_unix_s, attempt=excluded.attempt, "
        "worker_token_sha256=excluded.worker_token_sha256 "
        // Rows are written outside the runner's lock: an older snapshot never overwrites a newer.
        "WHERE excluded.last_sequence >= jobs.last_sequence"));
    Binder b{s};
    b(JobIdText(j.id))(j.id)(JobKindName(j.kind))(JobStateName(j.state))(j.request_id)
        .Blob(j.request)(j.experiment)(j.run_id)(j.progress)(j.progress_text)(j.created_unix_s)(
            j.started_unix_s)(j.finished_unix_s)(j.error)(j.plan_id)(JoinIds(j.lap_ids))(
            j.has_checkpoint)(j.lap_time_s)(StoredCode(j.error_code))(j.converged)(j.episodes_done)(
            j.env_steps)(j.checkpoint_episode)(j.first_lap_time_s)(j.first_lap_episode)(
            j.best_lap_time_s)
        .Blob(statistics)(j.last_sequence)(j.principal)(j.executor)(j.slurm_job_id)(j.slurm_state)(
            j.slurm_reason)(j.node)(j.last_heartbeat_unix_s)(j.attempt)(j.worker_token_sha256);
    return StepDone(c, s, "write job");
  });
}

namespace {
#define DRIFTLAB_JOB_COLUMNS(request)                                                         \
  "SELECT number, kind, state, request_id, " request                                          \
  ", experiment, run_id, progress, "                                                          \
  "progress_text, created_unix_s, started_unix_s, finished_unix_s, error, plan_id, lap_ids, " \
  "has_checkpoint, lap_time_s, error_code, converged, episodes_done, env_steps, "             \
  "checkpoint_episode, first_lap_time_s, first_lap_episode, best_lap_time_s, statistics, "    \
  "last_sequence, principal, executor, slurm_job_id, slurm_state, slurm_reason, node, "       \
  "last_heartbeat_unix_s, attempt, worker_token_sha256 FROM jobs "
constexpr const char* kJobColumns = DRIFTLAB_JOB_COLUMNS("request");
// Lists leave out the request (it holds an uploaded track, up to 8 MiB a job).
constexpr const char* kJobListColumns = DRIFTLAB_JOB_COLUMNS("x''");
#undef DRIFTLAB_JOB_COLUMNS
JobRecord ReadJob(sqlite3_stmt* s) {
  JobRecord j;
  j.id = Int(s, 0);
  j.kind = JobKindFromName(Text(s, 1));
  j.state = JobStateFromName(Text(s, 2));
  j.request_id = Text(s, 3);
  j.request = BlobOf(s, 4);
  j.experiment = Text(s, 5);
  j.run_id = Int(s, 6);
  j.progress = Real(s, 7);
  j.progress_text = Text(s, 8);
  j.created_unix_s = Real(s, 9);
  j.started_unix_s = Real(s, 10);
  j.finished_unix_s = Real(s, 11);
  j.error = Text(s, 12);
  j.plan_id = Int(s, 13);
  j.lap_ids = SplitIds(Text(s, 14));
  j.has_checkpoint = Int(s, 15) != 0;
  j.lap_time_s = Real(s, 16);
  j.error_code = CodeOf(Int(s, 17));
  j.converged = Int(s, 18) != 0;
  j.episodes_done = Int(s, 19);
  j.env_steps = Int(s, 20);
  j.checkpoint_episode = Int(s, 21);
  j.first_lap_time_s = Real(s, 22);
  j.first_lap_episode = Int(s, 23);
  j.best_lap_time_s = Real(s, 24);
  const std::string stats = BlobOf(s, 25);
  if (!stats.empty()) {
    StatusOr<TraceTable> t = DecodeTraceBlob(stats);
    if (t.ok()) j.statistics = std::move(t).value();
  }
  j.last_sequence = Int(s, 26);
  j.principal = Text(s, 27);
  j.executor = Text(s, 28);
  j.slurm_job_id = Text(s, 29);
  j.slurm_state = Text(s, 30);
  j.slurm_reason = Text(s, 31);
  j.node = Text(s, 32);
  j.last_heartbeat_unix_s = Real(s, 33);
  j.attempt = static_cast<int>(Int(s, 34));
  j.worker_token_sha256 = Text(s, 35);
  return j;
}
}  // namespace

StatusOr<JobRecord> SqliteStore::GetJob(int64_t id, bool with_request) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  static const std::string sql = std::string(kJobColumns) + "WHERE number = ?";
  static const std::string sql_without = std::string(kJobListColumns) + "WHERE number = ?";
  Stmt s(impl_->reader.Raw(with_request ? sql.c_str() : sql_without.c_str()));
  Binder{s}(id);
  if (sqlite3_step(s) != SQLITE_ROW) {
    return Status::NotFound("jobs/" + std::to_string(id) + " does not exist");
  }
  return ReadJob(s);
}

StatusOr<std::optional<JobRecord>> SqliteStore::FindJobByRequestId(const std::string& principal,
                                                                   const std::string& request_id) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  static const std::string sql =
      std::string(kJobColumns) + "WHERE principal = ? AND request_id = ? AND request_id <> ''";
  Stmt s(impl_->reader.Raw(sql.c_str()));
  Binder{s}(principal)(request_id);
  if (sqlite3_step(s) != SQLITE_ROW) return std::optional<JobRecord>();
  return std::optional<JobRecord>(ReadJob(s));
}

StatusOr<std::vector<JobRecord>> SqliteStore::ListJobs(const JobFilter& f) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  static const std::string sql = std::string(kJobListColumns) +
                                 "WHERE (?1 = '' OR kind = ?1) AND (?2 = '' OR state = ?2) AND "
                                 "(?3 = '' OR experiment = ?3) AND (?4 = 0 OR number < ?4) "
                                 "ORDER BY number DESC LIMIT ?5";
  Stmt s(impl_->reader.Raw(sql.c_str()));
  Binder{s}(JobKindName(f.kind))(JobStateName(f.state))(f.experiment)(f.before_id)(f.limit);
  std::vector<JobRecord> out;
  while (sqlite3_step(s) == SQLITE_ROW) out.push_back(ReadJob(s));
  return out;
}

StatusOr<int> SqliteStore::MarkUnfinishedJobsInterrupted(double now, bool keep_remote) {
  int n = 0;
  // Statements are cached by their text's address: one static string per variant.
  static const std::string runs_sql[2] = {
      "UPDATE runs SET status='interrupted', error_code=10, finished_unix_s=?, error=? "
      "WHERE status IN ('queued','running')",
      // JobRecord::remote(): a batch job that may still run.
      "UPDATE runs SET status='interrupted', error_code=10, finished_unix_s=?, error=? "
      "WHERE status IN ('queued','running') AND id NOT IN (SELECT run_id FROM jobs WHERE "
      "state IN ('queued','running') AND executor <> 'local' AND slurm_job_id <> '')"};
  // The crashed process may have numbered events past its last stored row (metric events are
  // not stored with a number; rows are written at least once a second): the interrupted state
  // is numbered past any of them, so watchers that saw them get it.
  static const std::string jobs_sql[2] = {
      "UPDATE jobs SET state='interrupted', error_code=10, last_sequence=last_sequence+1000000, "
      "finished_unix_s=?, error=? WHERE state IN ('queued','running')",
      "UPDATE jobs SET state='interrupted', error_code=10, last_sequence=last_sequence+1000000, "
      "finished_unix_s=?, error=? WHERE state IN ('queued','running') AND NOT "
      "(executor <> 'local' AND slurm_job_id <> '')"};
  Status st = impl_->Write([&](Conn& c) {
    const char* msg = "the server stopped while the job ran";
    Stmt r(c.Raw(runs_sql[keep_remote].c_str()));
    Binder{r}(now)(msg);
    if (Status e = StepDone(c, r, "mark runs"); !e.ok()) return e;
    Stmt s(c.Raw(jobs_sql[keep_remote].c_str()));
    Binder{s}(now)(msg);
    if (Status e = StepDone(c, s, "mark jobs"); !e.ok()) return e;
    n = sqlite3_changes(c.db());
    return Status::Ok();
  });
  if (!st.ok()) return st;
  return n;
}

StatusOr<std::vector<JobRecord>> SqliteStore::ListUnfinishedRemoteJobs() {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  static const std::string sql = std::string(kJobColumns) +
                                 "WHERE state IN ('queued','running') AND executor <> 'local' "
                                 "AND slurm_job_id <> '' ORDER BY number";
  Stmt s(impl_->reader.Raw(sql.c_str()));
  std::vector<JobRecord> out;
  while (sqlite3_step(s) == SQLITE_ROW) out.push_back(ReadJob(s));
  return out;
}

StatusOr<int64_t> SqliteStore::MaxJobNumber() {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Stmt s(impl_->reader.Raw("SELECT COALESCE(MAX(number), 0) FROM jobs"));
  if (sqlite3_step(s) != SQLITE_ROW) return Status::Internal("sqlite: " + impl_->reader.Error());
  return Int(s, 0);
}

StatusOr<int64_t> SqliteStore::PutPlan(const PlanRecord& p) {
  int64_t id = 0;
  const std::string blob = EncodeTraceBlob(p.nodes);
  Status st = impl_->Write([&](Conn& c) {
    Stmt s(c.Raw(
        "INSERT INTO plans(run_id, track, closed, lap_time_s, converged, summary_json, nodes, "
        "created_unix_s, surface) VALUES(?,?,?,?,?,?,?,?,?)"));
    Binder{s}(p.run_id)(p.track)(p.closed)(p.lap_time_s)(p.converged)(p.summary_json)
        .Blob(blob)(p.created_unix_s)(p.surface);
    if (Status r = StepDone(c, s, "insert plan"); !r.ok()) return r;
    id = sqlite3_last_insert_rowid(c.db());
    return Status::Ok();
  });
  if (!st.ok()) return st;
  return id;
}

StatusOr<PlanRecord> SqliteStore::GetPlan(int64_t id) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Stmt s(impl_->reader.Raw(
      "SELECT id, run_id, track, closed, lap_time_s, converged, summary_json, nodes, "
      "created_unix_s, surface FROM plans WHERE id = ?"));
  Binder{s}(id);
  if (sqlite3_step(s) != SQLITE_ROW) {
    return Status::NotFound("plans/" + std::to_string(id) + " does not exist");
  }
  PlanRecord p;
  p.id = Int(s, 0);
  p.run_id = Int(s, 1);
  p.track = Text(s, 2);
  p.closed = Int(s, 3) != 0;
  p.lap_time_s = Real(s, 4);
  p.converged = Int(s, 5) != 0;
  p.summary_json = Text(s, 6);
  StatusOr<TraceTable> nodes = DecodeTraceBlob(BlobOf(s, 7));
  if (!nodes.ok())
    return Status::Internal("plan " + std::to_string(id) + ": " + nodes.status().message());
  p.nodes = std::move(nodes).value();
  // Plans stored before the trace columns were unified named the offset lateral_m.
  for (std::string& column : p.nodes.columns) {
    if (column == "lateral_m") column = "offset_m";
  }
  p.created_unix_s = Real(s, 8);
  p.surface = Text(s, 9);
  return p;
}

StatusOr<std::vector<PlanRecord>> SqliteStore::ListPlans(const PlanFilter& f) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Stmt s(impl_->reader.Raw(
      "SELECT id, run_id, track, closed, lap_time_s, converged, summary_json, created_unix_s, "
      "surface FROM plans WHERE (?1 = '' OR track = ?1) AND (?2 = 0 OR id < ?2) "
      "AND (?4 = '' OR surface = ?4) ORDER BY id DESC LIMIT ?3"));
  Binder{s}(f.track)(f.before_id)(f.limit)(f.surface);
  std::vector<PlanRecord> out;
  while (sqlite3_step(s) == SQLITE_ROW) {
    PlanRecord p;
    p.id = Int(s, 0);
    p.run_id = Int(s, 1);
    p.track = Text(s, 2);
    p.closed = Int(s, 3) != 0;
    p.lap_time_s = Real(s, 4);
    p.converged = Int(s, 5) != 0;
    p.summary_json = Text(s, 6);
    p.created_unix_s = Real(s, 7);
    p.surface = Text(s, 8);
    out.push_back(std::move(p));
  }
  return out;
}

StatusOr<int64_t> SqliteStore::PutLap(const LapRecord& l) {
  int64_t id = 0;
  const std::string blob = EncodeTraceBlob(l.trace);
  Status st = impl_->Write([&](Conn& c) {
    Stmt s(
        c.Raw("INSERT INTO laps(run_id, track, method, completed, end_reason, lap_time_s, "
              "sideslip_max_deg, speed_max_mps, speed_avg_mps, yaw_error_max_deg, offset_max_m, "
              "offset_avg_m, created_unix_s, trace, yaw_error_avg_deg, surface) "
              "VALUES(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)"));
    Binder{s}(l.run_id)(l.track)(l.method)(l.completed)(l.end_reason)(l.lap_time_s)(
        l.sideslip_max_deg)(l.speed_max_mps)(l.speed_avg_mps)(l.yaw_error_max_deg)(l.offset_max_m)(
        l.offset_avg_m)(l.created_unix_s)
        .Blob(blob)(l.yaw_error_avg_deg)(l.surface);
    if (Status r = StepDone(c, s, "insert lap"); !r.ok()) return r;
    id = sqlite3_last_insert_rowid(c.db());
    return Status::Ok();
  });
  if (!st.ok()) return st;
  return id;
}

namespace {
constexpr const char* kLapColumns =
    "SELECT id, run_id, track, method, completed, end_reason, lap_time_s, sideslip_max_deg, "
    "speed_max_mps, speed_avg_mps, yaw_error_max_deg, offset_max_m, offset_avg_m, "
    "created_unix_s, yaw_error_avg_deg, surface FROM laps ";
LapRecord ReadLap(sqlite3_stmt* s) {
  LapRecord l;
  l.id = Int(s, 0);
  l.run_id = Int(s, 1);
  l.track = Text(s, 2);
  l.method = Text(s, 3);
  l.completed = Int(s, 4) != 0;
  l.end_reason = Text(s, 5);
  l.lap_time_s = Real(s, 6);
  l.sideslip_max_deg = Real(s, 7);
  l.speed_max_mps = Real(s, 8);
  l.speed_avg_mps = Real(s, 9);
  l.yaw_error_max_deg = Real(s, 10);
  l.offset_max_m = Real(s, 11);
  l.offset_avg_m = Real(s, 12);
  l.created_unix_s = Real(s, 13);
  l.yaw_error_avg_deg = Real(s, 14);
  l.surface = Text(s, 15);
  return l;
}
}  // namespace

StatusOr<LapRecord> SqliteStore::GetLap(int64_t id) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  static const std::string sql =
      std::string(kLapColumns).replace(std::string(kLapColumns).find(" FROM"), 0, ", trace") +
      "WHERE id = ?";
  Stmt s(impl_->reader.Raw(sql.c_str()));
  Binder{s}(id);
  if (sqlite3_step(s) != SQLITE_ROW) {
    return Status::NotFound("laps/" + std::to_string(id) + " does not exist");
  }
  LapRecord l = ReadLap(s);
  StatusOr<TraceTable> trace = DecodeTraceBlob(BlobOf(s, 16));
  if (!trace.ok())
    return Status::Internal("lap " + std::to_string(id) + ": " + trace.status().message());
  l.trace = std::move(trace).value();
  return l;
}

StatusOr<std::vector<LapRecord>> SqliteStore::ListLaps(const LapFilter& f) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  static const std::string sql =
      std::string(kLapColumns) +
      "WHERE (?1 = '' OR track = ?1) AND (?2 = '' OR method = ?2) AND (?3 = 0 OR run_id = ?3) "
      "AND (?4 = 0 OR (completed = 1 AND lap_time_s <= ?5)) AND (?6 = 0 OR completed = 1) "
      // Keyset: rows after (?8 completed, ?9 lap time, ?10 id) in the list order.
      "AND (?7 = 0 OR completed < ?8 OR (completed = ?8 AND ("
      "  (?8 = 1 AND (lap_time_s > ?9 OR (lap_time_s = ?9 AND id < ?10))) OR "
      "  (?8 = 0 AND id < ?10)))) "
      "AND (?12 = '' OR surface = ?12) "
      "ORDER BY completed DESC, CASE WHEN completed = 1 THEN lap_time_s END ASC, id DESC "
      "LIMIT ?11";
  Stmt s(impl_->reader.Raw(sql.c_str()));
  const LapFilter::After after = f.after.value_or(LapFilter::After{});
  Binder{s}(f.track)(f.method)(f.run_id)(f.max_lap_time_s.has_value())(
      f.max_lap_time_s.value_or(0.0))(f.completed_only)(f.after.has_value())(after.completed)(
      after.lap_time_s)(after.id)(f.limit)(f.surface);
  std::vector<LapRecord> out;
  while (sqlite3_step(s) == SQLITE_ROW) out.push_back(ReadLap(s));
  return out;
}

Status SqliteStore::PutCheckpoint(int64_t run_id, int episode, const std::string& path) {
  const double now = static_cast<double>(time(nullptr));
  return impl_->Write([=](Conn& c) {
    // The metrics stored so far (writes are ordered): a resume drops the ones after.
    Stmt s(
        c.Raw("INSERT INTO checkpoints(run_id, episode, path, created_unix_s, metrics_rowid) "
              "VALUES(?,?,?,?,(SELECT COALESCE(MAX(rowid), 0) FROM metrics))"));
    Binder{s}(run_id)(episode)(path)(now);
    return StepDone(c, s, "insert checkpoint");
  });
}

Status SqliteStore::DropMetricsAfterLatestCheckpoint(int64_t run_id) {
  return impl_->Write([=](Conn& c) {
    Stmt mark(c.Raw(
        "SELECT metrics_rowid FROM checkpoints WHERE run_id = ? ORDER BY episode DESC, rowid DESC "
        "LIMIT 1"));
    Binder{mark}(run_id);
    if (sqlite3_step(mark) != SQLITE_ROW) return Status::Ok();
    const int64_t last = Int(mark, 0);
    if (last <= 0) return Status::Ok();  // Stored before schema 5: unknown.
    sqlite3_reset(mark);
    // Inside the writer's transaction, in a savepoint of its own (all or nothing).
    Stmt d(c.Raw("DELETE FROM metrics WHERE run_id = ? AND rowid > ?"));
    Binder{d}(run_id)(last);
    Status st = StepDone(c, d, "drop metrics");
    if (st.ok()) {
      Stmt l(c.Raw("DELETE FROM latest_metrics WHERE run_id = ?"));
      Binder{l}(run_id);
      st = StepDone(c, l, "drop latest metrics");
    }
    if (st.ok()) {
      Stmt r(c.Raw(
          "INSERT INTO latest_metrics(run_id, key, step, value) SELECT run_id, key, step, value "
          "FROM (SELECT run_id, key, step, value, ROW_NUMBER() OVER (PARTITION BY key ORDER BY "
          "step DESC, rowid DESC) AS n FROM metrics WHERE run_id = ?) WHERE n = 1"));
      Binder{r}(run_id);
      st = StepDone(c, r, "rebuild latest metrics");
    }
    return st;
  });
}

StatusOr<CheckpointRecord> SqliteStore::LatestCheckpoint(int64_t run_id) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Stmt s(impl_->reader.Raw(
      "SELECT path, episode FROM checkpoints WHERE run_id = ? ORDER BY episode DESC, rowid DESC "
      "LIMIT 1"));
  Binder{s}(run_id);
  if (sqlite3_step(s) != SQLITE_ROW) {
    return Status::NotFound("runs/" + std::to_string(run_id) + " has no checkpoint");
  }
  return CheckpointRecord{Text(s, 0), Int(s, 1)};
}

namespace {

StudyRecord StudyFromRow(sqlite3_stmt* s) {
  StudyRecord r;
  r.id = Int(s, 0);
  r.principal = Text(s, 1);
  r.request_id = Text(s, 2);
  r.active = Int(s, 3) != 0;
  r.created_unix_s = Real(s, 4);
  r.updated_unix_s = Real(s, 5);
  r.body = BlobOf(s, 6);
  return r;
}

#define DRIFTLAB_STUDY_COLUMNS \
  "SELECT id, principal, request_id, active, created_unix_s, updated_unix_s, body FROM studies "

}  // namespace

StatusOr<int64_t> SqliteStore::CreateStudy(const StudyRecord& r) {
  int64_t id = 0;
  Status st = impl_->Write([&](Conn& c) {
    Stmt s(c.Raw(
        "INSERT INTO studies(principal, request_id, active, created_unix_s, updated_unix_s, body) "
        "VALUES(?,?,?,?,?,?)"));
    Binder{s}(r.principal)(r.request_id)(r.active)(r.created_unix_s)(r.updated_unix_s).Blob(r.body);
    const int rc = sqlite3_step(s);
    if ((rc & 0xff) == SQLITE_CONSTRAINT) {
      return Status::InvalidArgument("request id " + QuoteInput(r.request_id) +
                                     " was used for another study")
          .WithField("request_id");
    }
    if (rc != SQLITE_DONE) return Status::Internal("sqlite: insert study: " + c.Error());
    id = sqlite3_last_insert_rowid(c.db());
    return Status::Ok();
  });
  if (!st.ok()) return st;
  return id;
}

Status SqliteStore::UpdateStudy(const StudyRecord& r) {
  return impl_->Write([&](Conn& c) {
    Stmt s(c.Raw("UPDATE studies SET active = ?, updated_unix_s = ?, body = ? WHERE id = ?"));
    Binder{s}(r.active)(r.updated_unix_s).Blob(r.body)(r.id);
    return StepDone(c, s, "update study");
  });
}

StatusOr<StudyRecord> SqliteStore::GetStudy(int64_t id) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Stmt s(impl_->reader.Raw(DRIFTLAB_STUDY_COLUMNS "WHERE id = ?"));
  Binder{s}(id);
  if (sqlite3_step(s) != SQLITE_ROW) {
    return Status::NotFound("studies/" + std::to_string(id) + " does not exist");
  }
  return StudyFromRow(s);
}

StatusOr<std::optional<StudyRecord>> SqliteStore::FindStudyByRequestId(
    const std::string& principal, const std::string& request_id) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Stmt s(impl_->reader.Raw(DRIFTLAB_STUDY_COLUMNS "WHERE principal = ? AND request_id = ?"));
  Binder{s}(principal)(request_id);
  if (sqlite3_step(s) != SQLITE_ROW) return std::optional<StudyRecord>();
  return std::optional<StudyRecord>(StudyFromRow(s));
}

StatusOr<std::vector<StudyRecord>> SqliteStore::ListStudies(int64_t before_id, int limit,
                                                            bool active_only) {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Stmt s(impl_->reader.Raw(DRIFTLAB_STUDY_COLUMNS
                           "WHERE (?1 = 0 OR id < ?1) AND (?2 = 0 OR active = 1) "
                           "ORDER BY id DESC LIMIT ?3"));
  Binder{s}(before_id)(active_only)(limit);
  std::vector<StudyRecord> out;
  while (sqlite3_step(s) == SQLITE_ROW) out.push_back(StudyFromRow(s));
  return out;
}

Status SqliteStore::Flush() {
  Status st = impl_->Write([](Conn&) { return Status::Ok(); });
  std::lock_guard<std::mutex> lock(impl_->mu);
  if (!impl_->last_async_error.ok()) {
    Status e = impl_->last_async_error;
    impl_->last_async_error = Status::Ok();
    return e;
  }
  return st;
}

StatusOr<std::string> SqliteStore::IntegrityCheck() {
  std::lock_guard<std::mutex> lock(impl_->read_mu);
  Stmt s(impl_->reader.Raw("PRAGMA integrity_check"));
  std::string out;
  while (sqlite3_step(s) == SQLITE_ROW) out += (out.empty() ? "" : "\n") + Text(s, 0);
  return out;
}

const char* JobKindName(JobKind kind) {
  switch (kind) {
    case JobKind::kPlan:
      return "plan";
    case JobKind::kTrain:
      return "train";
    case JobKind::kEvaluate:
      return "evaluate";
    case JobKind::kUnspecified:
      break;
  }
  return "";
}

const char* JobStateName(JobState state) {
  switch (state) {
    case JobState::kQueued:
      return "queued";
    case JobState::kRunning:
      return "running";
    case JobState::kSucceeded:
      return "succeeded";
    case JobState::kFailed:
      return "failed";
    case JobState::kCancelled:
      return "cancelled";
    case JobState::kInterrupted:
      return "interrupted";
    case JobState::kUnspecified:
      break;
  }
  return "";
}

JobKind JobKindFromName(const std::string& name) {
  for (JobKind k : {JobKind::kPlan, JobKind::kTrain, JobKind::kEvaluate}) {
    if (name == JobKindName(k)) return k;
  }
  return JobKind::kUnspecified;
}

JobState JobStateFromName(const std::string& name) {
  for (JobState s : {JobState::kQueued, JobState::kRunning, JobState::kSucceeded, JobState::kFailed,
                     JobState::kCancelled, JobState::kInterrupted}) {
    if (name == JobStateName(s)) return s;
  }
  return JobState::kUnspecified;
}

bool JobStateEnded(JobState s) {
  return s == JobState::kSucceeded || s == JobState::kFailed || s == JobState::kCancelled ||
         s == JobState::kInterrupted;
}

}  // namespace driftlab

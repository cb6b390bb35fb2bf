// The embedded store: one SQLite file in WAL mode.
//
// One writer thread owns the write connection and commits whatever has queued in one
// transaction (so metric appends batch themselves under load); synchronous writes wait for
// their commit. Reads use a second connection and see committed data. Tables are STRICT,
// statements prepared once, and the schema migrates by `PRAGMA user_version`.
#ifndef DRIFTLAB_SERVER_SQLITE_STORE_H_
#define DRIFTLAB_SERVER_SQLITE_STORE_H_

#include <memory>
#include <string>

#include "server/store.h"

namespace driftlab {

struct SqliteStoreOptions {
  int busy_timeout_ms = 5000;
  int max_batch = 4096;  // Queued writes committed in one transaction at most.
};

class SqliteStore : public Store {
 public:
  // Opens (creating when missing, with its directory) and migrates the database at `path`.
  // Fails naming the path when it cannot be opened, is not a driftlab database, or has a newer
  // schema than this build.
  static StatusOr<std::unique_ptr<SqliteStore>> Open(const std::string& path,
                                                     const SqliteStoreOptions& options = {});
  ~SqliteStore() override;  // Flushes and closes.

  // The schema version this build writes.
  static int SchemaVersion();

  StatusOr<int64_t> CreateRun(const RunRecord& run) override;
  Status UpdateRun(const RunRecord& run) override;
  StatusOr<RunRecord> GetRun(int64_t id) override;
  StatusOr<std::vector<RunRecord>> ListRuns(const RunFilter& filter) override;
  StatusOr<std::vector<ExperimentRecord>> ListExperiments(int limit,
                                                          const std::string& after_name) override;
  void AppendMetrics(int64_t run_id, std::vector<MetricPoint> points) override;
  StatusOr<std::vector<MetricPoint>> GetMetrics(int64_t run_id, const std::string& key) override;
  Status PutJob(const JobRecord& job) override;
  StatusOr<JobRecord> GetJob(int64_t id, bool with_request = true) override;
  StatusOr<std::optional<JobRecord>> FindJobByRequestId(const std::string& principal,
                                                        const std::string& request_id) override;
  StatusOr<std::vector<JobRecord>> ListJobs(const JobFilter& filter) override;
  Status DropMetricsAfterLatestCheckpoint(int64_t run_id) override;
  StatusOr<int> MarkUnfinishedJobsInterrupted(double now_unix_s, bool keep_remote = false) override;
  StatusOr<std::vector<JobRecord>> ListUnfinishedRemoteJobs() override;
  StatusOr<int64_t> MaxJobNumber() override;
  StatusOr<int64_t> PutPlan(const PlanRecord& plan) override;
  StatusOr<PlanRecord> GetPlan(int64_t id) override;
  StatusOr<std::vector<PlanRecord>> ListPlans(const PlanFilter& filter) override;
  StatusOr<int64_t> PutLap(const LapRecord& lap) override;
  StatusOr<LapRecord> GetLap(int64_t id) override;
  StatusOr<std::vector<LapRecord>> ListLaps(const LapFilter& filter) override;
  Status PutCheckpoint(int64_t run_id, int episode, const std::string& path) override;
  StatusOr<CheckpointRecord> LatestCheckpoint(int64_t run_id) override;
  StatusOr<int64_t> CreateStudy(const StudyRecord& study) override;
  Status UpdateStudy(const StudyRecord& study) override;
  StatusOr<StudyRecord> GetStudy(int64_t id) override;
  StatusOr<std::optional<StudyRecord>> FindStudyByRequestId(const std::string& principal,
                                                            const std::string& request_id) override;
  StatusOr<std::vector<StudyRecord>> ListStudies(int64_t before_id, int limit,
                                                 bool active_only) override;
  Status Flush() override;
  StatusOr<std::string> IntegrityCheck() override;
  std::string location() const override;

  class Impl;

 private:
  explicit SqliteStore(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_SQLITE_STORE_H_

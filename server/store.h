// The server's store: experiments, runs (with params, metrics and latest metrics), jobs, plans,
// laps and checkpoints. An interface, so that a multi-node deployment can swap in another
// database; SqliteStore (server/sqlite_store.h) is the embedded default.
//
// Writes are ordered per store. Append* calls may be batched by the implementation: they are
// durable after Flush() returns (and, in SqliteStore, within its flush interval).
#ifndef DRIFTLAB_SERVER_STORE_H_
#define DRIFTLAB_SERVER_STORE_H_

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "server/trace_blob.h"
#include "sim/status.h"

namespace driftlab {

struct RunRecord {
  int64_t id = 0;
  std::string experiment;
  std::string kind;        // "plan", "train", "evaluate".
  std::string status;      // "queued", "running", "succeeded", "failed", "cancelled", "interrupted".
  std::string config_json;
  uint64_t seed = 0;
  std::string code_version;
  double created_unix_s = 0, started_unix_s = 0, finished_unix_s = 0;
  std::string error;
  std::string job_id;
  std::map<std::string, std::string> params;
  std::map<std::string, double> latest_metrics;
};

struct MetricPoint {
  std::string key;
  int64_t step = 0;
  double value = 0.0;      // NaN survives the round trip.
  double wall_time_s = 0.0;
};

struct JobRecord {
  std::string id;
  std::string kind;        // As RunRecord::kind.
  std::string state;       // "queued", "running", "succeeded", "failed", "cancelled", "interrupted".
  std::string request_id;
  std::string request;     // The serialized request (opaque bytes).
  std::string experiment;
  int64_t run_id = 0;
  double progress = 0.0;
  std::string progress_text;
  double created_unix_s = 0, started_unix_s = 0, finished_unix_s = 0;
  std::string error;
  int64_t plan_id = 0;
  std::vector<int64_t> lap_ids;
  bool has_checkpoint = false;
  double lap_time_s = 0.0;
  int64_t last_sequence = 0;  // The runner's latest event number (not stored).
};

struct PlanRecord {
  int64_t id = 0;
  int64_t run_id = 0;
  std::string track;
  bool closed = true;
  double lap_time_s = 0.0;
  bool converged = false;
  std::string summary_json;
  TraceTable nodes;
  double created_unix_s = 0;
};

struct LapRecord {
  int64_t id = 0;
  int64_t run_id = 0;
  std::string track, method;
  bool completed = false;
  std::string end_reason;
  double lap_time_s = 0.0;
  double sideslip_max_deg = 0, speed_max_mps = 0, speed_avg_mps = 0, yaw_error_max_deg = 0;
  double offset_max_m = 0, offset_avg_m = 0;
  double created_unix_s = 0;
  TraceTable trace;        // Empty in list results.
};

struct LapFilter {
  std::string track, method;
  int64_t run_id = 0;
  double max_lap_time_s = 0.0;  // 0: none; otherwise completed laps at most this long.
  bool completed_only = false;
  int limit = 100;
  int offset = 0;
};

struct JobFilter {
  std::string kind, state, experiment;  // Empty: any.
  int limit = 50;
  int offset = 0;
};

struct ExperimentRecord {
  std::string name;
  double created_unix_s = 0;
  int64_t run_count = 0;
};

class Store {
 public:
  virtual ~Store() = default;

  // Experiments are created on first use.
  virtual StatusOr<int64_t> CreateRun(const RunRecord& run) = 0;
  virtual Status UpdateRun(const RunRecord& run) = 0;  // Status, times, error, job id.
  virtual StatusOr<RunRecord> GetRun(int64_t id) = 0;  // NOT_FOUND naming the id.
  virtual StatusOr<std::vector<RunRecord>> ListRuns(const std::string& experiment,
                                                    const std::string& kind, int limit,
                                                    int offset) = 0;
  virtual StatusOr<std::vector<ExperimentRecord>> ListExperiments() = 0;

  // Batched: durable after Flush (or the flush interval).
  virtual void AppendMetrics(int64_t run_id, std::vector<MetricPoint> points) = 0;
  virtual StatusOr<std::vector<MetricPoint>> GetMetrics(int64_t run_id, const std::string& key) = 0;

  virtual Status PutJob(const JobRecord& job) = 0;  // Insert or replace.
  virtual StatusOr<JobRecord> GetJob(const std::string& id) = 0;
  virtual StatusOr<std::optional<JobRecord>> FindJobByRequestId(const std::string& request_id) = 0;
  virtual StatusOr<std::vector<JobRecord>> ListJobs(const JobFilter& filter) = 0;
  // Marks every queued or running job (and its run) interrupted; returns how many. For start-up
  // after a crash.
  virtual StatusOr<int> MarkUnfinishedJobsInterrupted(double now_unix_s) = 0;
  // The largest numeric suffix of a job id ("job-<n>"), for continuing the numbering.
  virtual StatusOr<int64_t> MaxJobNumber() = 0;

  virtual StatusOr<int64_t> PutPlan(const PlanRecord& plan) = 0;
  virtual StatusOr<PlanRecord> GetPlan(int64_t id) = 0;

  virtual StatusOr<int64_t> PutLap(const LapRecord& lap) = 0;
  virtual StatusOr<LapRecord> GetLap(int64_t id) = 0;
  virtual StatusOr<std::vector<LapRecord>> ListLaps(const LapFilter& filter) = 0;

  virtual Status PutCheckpoint(int64_t run_id, int episode, const std::string& path) = 0;
  // The latest checkpoint path of a run; NOT_FOUND when it has none.
  virtual StatusOr<std::string> LatestCheckpoint(int64_t run_id) = 0;

  // Makes every earlier write durable.
  virtual Status Flush() = 0;
  // "ok" on a healthy database.
  virtual StatusOr<std::string> IntegrityCheck() = 0;
  virtual std::string location() const = 0;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_STORE_H_

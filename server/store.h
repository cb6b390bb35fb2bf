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

#include "base/metric.h"
#include "base/status.h"
#include "server/trace_blob.h"

namespace driftlab {

// What a job does; stored by name ("plan", "train", "evaluate").
enum class JobKind { kUnspecified = 0, kPlan, kTrain, kEvaluate };
// Where a job is in its life; stored by name ("queued", ..., "interrupted").
enum class JobState {
  kUnspecified = 0,
  kQueued,
  kRunning,
  kSucceeded,
  kFailed,
  kCancelled,
  kInterrupted,  // The server stopped while it ran.
};
const char* JobKindName(JobKind kind);               // "plan"; "" for kUnspecified.
const char* JobStateName(JobState state);            // "queued"; "" for kUnspecified.
JobKind JobKindFromName(const std::string& name);    // kUnspecified when unknown.
JobState JobStateFromName(const std::string& name);  // kUnspecified when unknown.
// Whether a state is final: succeeded, failed, cancelled or interrupted.
bool JobStateEnded(JobState state);

struct RunRecord {
  int64_t id = 0;
  std::string experiment;
  JobKind kind = JobKind::kUnspecified;
  JobState state = JobState::kQueued;
  std::string config_json;  // The job's spec, as the service writes it (JSON).
  uint64_t seed = 0;
  std::string code_version;
  double created_unix_s = 0, started_unix_s = 0, finished_unix_s = 0;
  StatusCode error_code = StatusCode::kOk;
  std::string error;
  int64_t job_id = 0;
  std::map<std::string, std::string> params;
  std::map<std::string, double> latest_metrics;
};

struct JobRecord {
  int64_t id = 0;  // The job's number: jobs/<id>.
  JobKind kind = JobKind::kUnspecified;
  JobState state = JobState::kQueued;
  std::string request_id;
  std::string request;  // The serialized request (opaque bytes), compared on a repeated id.
  std::string experiment;
  int64_t run_id = 0;
  double progress = 0.0;
  std::string progress_text;
  double created_unix_s = 0, started_unix_s = 0, finished_unix_s = 0;
  StatusCode error_code = StatusCode::kOk;  // Set with `error` when it failed, was cancelled
  std::string error;                        // or interrupted.
  // Results, as far as the job has produced them:
  int64_t plan_id = 0;           // Plan jobs.
  std::vector<int64_t> lap_ids;  // Plan (the plan's lap) and evaluate jobs.
  double lap_time_s = 0.0;       // Plan: planned; evaluate: best completed lap.
  bool converged = false;        // Plan jobs.
  bool has_checkpoint = false;   // Train jobs.
  int64_t episodes_done = 0, env_steps = 0, checkpoint_episode = 0;  // Train jobs.
  double first_lap_time_s = 0.0;        // Train: the first evaluation lap (0: none yet) ...
  int64_t first_lap_episode = 0;        // ... after this many episodes.
  double best_lap_time_s = 0.0;         // Train: the best evaluation lap (0: none yet).
  TraceTable statistics;                // Evaluate: the paper's columns, one row (may be empty).
  int64_t last_sequence = 0;            // The runner's latest event number (not stored).
  std::string principal = "anonymous";  // Who created it (the token's name).
  // Where it runs (server/executor.h): "local" (a thread of the server) or "slurm".
  std::string executor = "local";
  std::string slurm_job_id;  // The batch job of the current attempt; empty before sbatch.
  std::string slurm_state, slurm_reason;  // As squeue last reported them.
  std::string node;                       // The node it runs on (the server's host when local).
  double last_heartbeat_unix_s = 0.0;     // The worker's latest report; 0: none yet.
  int attempt = 0;                        // Batch jobs submitted for it.
  std::string worker_token_sha256;        // The attempt's worker token, hashed; not in the API.
  // Whether the job runs outside the server (a batch job a restarted server can re-attach to).
  bool remote() const { return executor != "local" && !slurm_job_id.empty(); }
};

struct PlanRecord {
  int64_t id = 0;
  int64_t run_id = 0;
  std::string track;
  bool closed = true;
  double lap_time_s = 0.0;
  bool converged = false;
  std::string summary_json;  // The planner's summary (PlanSummaryJson).
  TraceTable nodes;          // Empty in list results.
  double created_unix_s = 0;
  std::string surface = "tarmac";  // The surface it was planned on (a catalogue name).
};

struct LapRecord {
  int64_t id = 0;
  int64_t run_id = 0;
  std::string track, method;
  bool completed = false;
  std::string end_reason;  // "goal", "collision", ..., "not_converged" (a plan's lap).
  double lap_time_s = 0.0;
  double sideslip_max_deg = 0, speed_max_mps = 0, speed_avg_mps = 0, yaw_error_max_deg = 0;
  double offset_max_m = 0, offset_avg_m = 0;
  double yaw_error_avg_deg = 0;
  double created_unix_s = 0;
  TraceTable trace;                // Empty in list results.
  std::string surface = "tarmac";  // The surface it was driven (or planned) on.
};

// Lists page by keyset (the sort key of the last row returned), stable under inserts.
struct LapFilter {
  std::string track, method;
  std::string surface;  // Empty: any.
  int64_t run_id = 0;
  std::optional<double> max_lap_time_s;  // Only completed laps at most this long.
  bool completed_only = false;
  int limit = 100;
  // Rows after this one in the list order (fastest completed first, then newest first).
  struct After {
    bool completed = false;
    double lap_time_s = 0.0;
    int64_t id = 0;
  };
  std::optional<After> after;
};

struct JobFilter {
  JobKind kind = JobKind::kUnspecified;     // Unspecified: any.
  JobState state = JobState::kUnspecified;  // Unspecified: any.
  std::string experiment;                   // Empty: any.
  int limit = 50;
  int64_t before_id = 0;  // Newest first: ids below this one; 0: from the newest.
};

struct RunFilter {
  std::string experiment;                // Empty: any.
  JobKind kind = JobKind::kUnspecified;  // Unspecified: any.
  int limit = 50;
  int64_t before_id = 0;  // As JobFilter.
};

struct PlanFilter {
  std::string track;    // Empty: any.
  std::string surface;  // Empty: any.
  int limit = 50;
  int64_t before_id = 0;  // As JobFilter.
};

struct ExperimentRecord {
  std::string name;
  double created_unix_s = 0;
  int64_t run_count = 0;
};

struct CheckpointRecord {
  std::string path;
  int64_t episode = 0;
};

// A study (server/studies.h): who made it, whether it still makes jobs, and its state as the
// API's serialized Study message (the store does not read it).
struct StudyRecord {
  int64_t id = 0;
  std::string principal;
  std::string request_id;  // Empty: none.
  bool active = false;     // Its cells are still being run (RUNNING).
  double created_unix_s = 0;
  double updated_unix_s = 0;
  std::string body;
};

class Store {
 public:
  virtual ~Store() = default;

  // Experiments are created on first use.
  virtual StatusOr<int64_t> CreateRun(const RunRecord& run) = 0;
  virtual Status UpdateRun(const RunRecord& run) = 0;  // Status, times, error, job id.
  virtual StatusOr<RunRecord> GetRun(int64_t id) = 0;  // NOT_FOUND naming the id.
  // Without config_json (it may hold an uploaded track): GetRun has it.
  virtual StatusOr<std::vector<RunRecord>> ListRuns(const RunFilter& filter) = 0;
  // By name, after `after_name` (empty: from the first).
  virtual StatusOr<std::vector<ExperimentRecord>> ListExperiments(
      int limit, const std::string& after_name) = 0;

  // Batched: durable after Flush (or the flush interval).
  virtual void AppendMetrics(int64_t run_id, std::vector<MetricPoint> points) = 0;
  virtual StatusOr<std::vector<MetricPoint>> GetMetrics(int64_t run_id, const std::string& key) = 0;
  // Deletes the run's metrics stored after its latest checkpoint (and makes its latest metrics
  // those before), for a run resumed from that checkpoint: the resumed training reports them
  // again. Nothing when the run has no checkpoint, or one stored before schema 5.
  virtual Status DropMetricsAfterLatestCheckpoint(int64_t run_id) = 0;

  virtual Status PutJob(const JobRecord& job) = 0;  // Insert or replace.
  // `with_request` false leaves the request (up to 8 MiB) unread.
  virtual StatusOr<JobRecord> GetJob(int64_t id, bool with_request = true) = 0;
  // The job `principal` created with `request_id` (request ids are each principal's own).
  virtual StatusOr<std::optional<JobRecord>> FindJobByRequestId(const std::string& principal,
                                                                const std::string& request_id) = 0;
  // Without the request (it may hold an uploaded track): GetJob has it.
  virtual StatusOr<std::vector<JobRecord>> ListJobs(const JobFilter& filter) = 0;
  // Marks every queued or running job (and its run) interrupted; returns how many. For start-up
  // after a crash. With `keep_remote`, jobs whose batch job may still run elsewhere
  // (JobRecord::remote()) are left as they are, for the executor to re-attach.
  virtual StatusOr<int> MarkUnfinishedJobsInterrupted(double now_unix_s,
                                                      bool keep_remote = false) = 0;
  // Queued or running jobs that run elsewhere (JobRecord::remote()), with their requests, oldest
  // first.
  virtual StatusOr<std::vector<JobRecord>> ListUnfinishedRemoteJobs() = 0;
  // The largest job id, for continuing the numbering.
  virtual StatusOr<int64_t> MaxJobNumber() = 0;

  virtual StatusOr<int64_t> PutPlan(const PlanRecord& plan) = 0;
  virtual StatusOr<PlanRecord> GetPlan(int64_t id) = 0;
  virtual StatusOr<std::vector<PlanRecord>> ListPlans(const PlanFilter& filter) = 0;

  virtual StatusOr<int64_t> PutLap(const LapRecord& lap) = 0;
  virtual StatusOr<LapRecord> GetLap(int64_t id) = 0;
  virtual StatusOr<std::vector<LapRecord>> ListLaps(const LapFilter& filter) = 0;

  virtual Status PutCheckpoint(int64_t run_id, int episode, const std::string& path) = 0;
  // The latest checkpoint of a run; NOT_FOUND when it has none.
  virtual StatusOr<CheckpointRecord> LatestCheckpoint(int64_t run_id) = 0;

  // Studies. A store without them (a worker's) answers FAILED_PRECONDITION.
  // Inserts `study` (its id is assigned); INVALID_ARGUMENT when the principal has a study with
  // the same non-empty request id.
  virtual StatusOr<int64_t> CreateStudy(const StudyRecord& study);
  virtual Status UpdateStudy(const StudyRecord& study);  // active, updated time and body.
  virtual StatusOr<StudyRecord> GetStudy(int64_t id);    // NOT_FOUND naming the id.
  virtual StatusOr<std::optional<StudyRecord>> FindStudyByRequestId(const std::string& principal,
                                                                    const std::string& request_id);
  // Newest first, ids below `before_id` (0: any), at most `limit`; only active ones when asked.
  virtual StatusOr<std::vector<StudyRecord>> ListStudies(int64_t before_id, int limit,
                                                         bool active_only);

  // Makes every earlier write durable.
  virtual Status Flush() = 0;
  // "ok" on a healthy database.
  virtual StatusOr<std::string> IntegrityCheck() = 0;
  virtual std::string location() const = 0;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_STORE_H_

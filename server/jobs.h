// The job runner: a bounded queue in front of a fixed set of worker threads, after the
// long-running-operation pattern. Each job has a run in the store (params, metrics, results) and
// an in-memory event log (state changes and metric batches, numbered from 1) that watchers read
// and resume from. Job bodies cancel cooperatively through JobContext::cancelled().
//
// Proto-free: the service converts records to API messages.
#ifndef DRIFTLAB_SERVER_JOBS_H_
#define DRIFTLAB_SERVER_JOBS_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "base/status.h"
#include "server/store.h"

namespace driftlab {

struct JobEventRecord {
  int64_t sequence = 0;
  bool has_job = false;  // A state/progress snapshot ...
  JobRecord job;
  std::vector<MetricPoint> metrics;  // ... or a metric batch.
};

class JobRunnerImpl;

// Where a job body's reports go: the runner's event log and store for a job in this process, or
// the worker RPC for a job run on a cluster node (server/worker.h).
class JobSink {
 public:
  virtual ~JobSink() = default;
  virtual void Progress(double fraction, const std::string& text) = 0;
  virtual void Summary(const std::string& text) = 0;
  virtual void Metrics(std::vector<MetricPoint> points) = 0;
  virtual void SetResult(const std::function<void(JobRecord&)>& update) = 0;
  // Whether the cancel flag was set because the server is shutting down.
  virtual bool ShuttingDown() const { return false; }
  // The job keeps running elsewhere after the body returns: leave its stored state as it is.
  virtual void Detach() {}
};

// What a running job body sees.
class JobContext {
 public:
  JobContext(JobSink* sink, Store* store, const std::atomic<bool>* cancel, int64_t job_id,
             int64_t run_id, double start_unix_s)
      : sink_(sink),
        store_(store),
        cancel_(cancel),
        job_id_(job_id),
        run_id_(run_id),
        start_(start_unix_s) {}
  // Set by CancelJob or by shutdown; the body should return soon after (CANCELLED).
  const std::atomic<bool>* cancel_flag() const { return cancel_; }
  bool cancelled() const { return cancel_->load(); }
  // Whether cancelled() comes from the server's shutdown rather than a client.
  bool shutting_down() const { return sink_->ShuttingDown(); }
  int64_t run_id() const { return run_id_; }
  int64_t job_id() const { return job_id_; }
  // Seconds since the job started.
  double elapsed_s() const;
  // Progress in [0, 1] with a line of text; emitted as a job event (stored at most once a second).
  void Progress(double fraction, const std::string& text) { sink_->Progress(fraction, text); }
  // The line the job's progress text becomes when it ends (succeeded, or after its state name
  // when cancelled or interrupted): how it went. Without one: "done".
  void Summary(const std::string& text) { sink_->Summary(text); }
  // Stores the metrics with the run and emits them as one event.
  void Metrics(std::vector<MetricPoint> points) { sink_->Metrics(std::move(points)); }
  // Changes the job's result fields (plan id, lap ids, ...) and emits the job.
  void SetResult(const std::function<void(JobRecord&)>& update) { sink_->SetResult(update); }
  // For an executor whose job outlives this process (a batch job): the runner leaves the job's
  // stored state (running) for a later server to re-attach to.
  void Detach() { sink_->Detach(); }
  Store& store() { return *store_; }

 private:
  JobSink* sink_;
  Store* store_;
  const std::atomic<bool>* cancel_;
  int64_t job_id_ = 0;
  int64_t run_id_ = 0;
  double start_ = 0.0;
};

// A body's status decides the job's end: OK succeeded; CANCELLED cancelled (interrupted when the
// server was shutting down); ABORTED interrupted (its process was lost: a dead batch job);
// anything else failed.
using JobBody = std::function<Status(JobContext&)>;

struct JobRunnerOptions {
  int workers = 1;
  int queue_limit = 16;              // Queued (not yet running) jobs; beyond: RESOURCE_EXHAUSTED.
  int max_queued_per_principal = 0;  // Queued jobs of one principal; 0: only queue_limit.
  size_t max_events_per_job =
      100000;  // Older events are dropped (a watcher resumes at the oldest kept).
};

// A new job's description.
struct JobSubmission {
  JobKind kind = JobKind::kUnspecified;
  std::string request_id;   // Idempotency key; empty: none.
  std::string request;      // Serialized request, compared on a repeated request id.
  std::string experiment;   // The experiment's name.
  std::string config_json;  // Stored with the run.
  std::map<std::string, std::string> params;
  uint64_t seed = 0;
  std::string code_version;
  std::string principal = "anonymous";  // Who submits it (JobRecord::principal).
  std::string executor = "local";       // JobRecord::executor.
  int64_t resume_run_id = 0;            // Continue this run (its job moves here); 0: a new run.
};

class JobRunner {
 public:
  JobRunner(Store* store, const JobRunnerOptions& options);
  ~JobRunner();  // Shutdown(0) if not done; joins every worker (waits for running bodies).

  // Continues the job numbering after the store's jobs. Call once before Submit.
  Status Start();

  // Queues a job; returns it at once (QUEUED). A request id seen before returns that job, or
  // INVALID_ARGUMENT when it came with a different request or principal. RESOURCE_EXHAUSTED when
  // the queue is full or the principal has max_queued_per_principal queued; UNAVAILABLE after
  // Shutdown began.
  StatusOr<JobRecord> Submit(const JobSubmission& submission, JobBody body);
  // A queued or running job of an earlier server process whose work still goes on elsewhere
  // (JobRecord::remote()), taken over as running: `body` watches it to its end. Its events are
  // numbered on from the stored last_sequence (past any an earlier process numbered). Call
  // after Start.
  Status Adopt(const JobRecord& job, JobBody body);
  // The job; its `request` (the serialized request, up to the message limit) only when asked.
  StatusOr<JobRecord> Get(int64_t id, bool with_request = false);
  // The job while this runner holds it in memory (queued, running, or recently ended), without
  // its request; nullopt otherwise (no store read).
  std::optional<JobRecord> GetLive(int64_t id);
  // A queued job is cancelled at once; a running one is asked to stop. FAILED_PRECONDITION for a
  // job that has ended.
  StatusOr<JobRecord> Cancel(int64_t id);

  // Events after `after_sequence` (at most `max`), and whether the job has ended (no more events
  // will come once these are read). A job of an earlier server process (or one retired from
  // memory) yields its final state, numbered as its stored last_sequence (or after_sequence + 1
  // when that is larger), every time: a watcher stops after an event that carries an ended
  // state.
  Status EventsAfter(int64_t id, int64_t after_sequence, size_t max,
                     std::vector<JobEventRecord>* events, bool* ended);
  // Calls `fn` (on the thread that emits) whenever the job has a new event or ends; returns a
  // token for Unsubscribe. After Unsubscribe returns, `fn` is not running and is not called again.
  int64_t Subscribe(int64_t id, std::function<void()> fn);
  void Unsubscribe(int64_t token);

  // Stops accepting jobs, cancels queued ones, asks running ones to stop, and waits up to
  // `grace_s` for them. Jobs still running after the grace period, and those that stopped
  // because of the shutdown, are marked INTERRUPTED. Returns how many were interrupted.
  int Shutdown(double grace_s);
  // Whether a job body was still running at the end of Shutdown's grace period. Its thread is
  // joined by the destructor; a process about to exit may skip that with _Exit.
  bool has_stragglers() const;

  int workers() const;
  int queue_limit() const;
  int max_queued_per_principal() const;

 private:
  std::unique_ptr<JobRunnerImpl> impl_;
};

double UnixNow();

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_JOBS_H_

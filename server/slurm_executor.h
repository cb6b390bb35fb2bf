// The Slurm executor: each job becomes a batch job (sbatch) that runs `driftlabd worker` on a
// node; the worker runs the job's body there and reports over the worker RPC
// (proto/driftlab/v1: WorkerService) into the job's JobContext here. The server stays the only
// writer of the store. Cancel is scancel; a batch job that ends without its worker reporting the
// end, or a worker silent for heartbeat_timeout_s while Slurm says it runs, makes the job
// interrupted (ABORTED). A restarted server re-attaches to the batch jobs still queued or
// running (Reattach): squeue tells it which.
//
// No scheduling here: Slurm decides where and when; this only submits, cancels and watches.
// Proto-free; docs/cluster.md.
#ifndef DRIFTLAB_SERVER_SLURM_EXECUTOR_H_
#define DRIFTLAB_SERVER_SLURM_EXECUTOR_H_

#include <atomic>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "base/status.h"
#include "server/executor.h"

namespace driftlab {

struct SlurmExecutorOptions {
  std::string advertise;           // HOST:PORT at which the nodes reach this server. Required.
  std::string partition, account;  // sbatch --partition, --account; empty: Slurm's.
  std::vector<std::string> sbatch_options;  // More sbatch arguments, after the derived ones.
  // A directory every node sees at the same path: checkpoints (runs/<run id>/), and each job's
  // batch output and worker token (jobs/<job id>/).
  std::string shared_dir;
  std::string worker_command;         // driftlabd on the nodes; empty: this executable.
  double heartbeat_s = 5.0;           // How often a worker reports at the latest.
  double heartbeat_timeout_s = 30.0;  // Silence of a running worker after which it is lost.
  double poll_s = 2.0;                // squeue period.
  // After Slurm says the batch job ended: how long its worker's last report may take.
  double end_grace_s = 10.0;
  // TLS: the workers verify the server with this CA file (empty: plaintext), under this name
  // (empty: the host of `advertise`).
  std::string worker_ca_file, tls_server_name;
  Status IsValid() const;  // field() names the option ("advertise", ...).
};

// The Slurm commands, behind an interface so that tests can stand in for Slurm.
class SlurmCommands {
 public:
  virtual ~SlurmCommands() = default;
  // sbatch ARGS with `script` on stdin: the batch job's id.
  virtual StatusOr<std::string> Submit(const std::vector<std::string>& args,
                                       const std::string& script) = 0;
  virtual Status Cancel(const std::string& job_id) = 0;
  struct JobInfo {
    std::string state;   // squeue's %T: PENDING, RUNNING, COMPLETED, ...
    std::string reason;  // %r
    std::string node;    // %N
  };
  // squeue for these ids. An id missing from the answer is a batch job Slurm no longer knows.
  virtual StatusOr<std::map<std::string, JobInfo>> Query(const std::vector<std::string>& ids) = 0;
};

// sbatch, scancel and squeue from PATH (SLURM_CONF as the environment has it).
std::unique_ptr<SlurmCommands> NewSlurmCommands();

// Whether a squeue state means the batch job has ended (or is ending: COMPLETING).
bool SlurmStateEnded(const std::string& state);

// One batch job's worker, as the worker RPC sees it: what it may read and where its reports go.
struct WorkerAttempt {
  int64_t job_id = 0;
  JobContext* ctx = nullptr;
  std::string token_sha256;
  std::mutex mu;
  std::condition_variable cv;  // Notified on a report and on the end.
  double last_report_unix_s = 0.0;
  int64_t applied_sequence = 0;  // The worker's latest ReportWork applied ...
  std::string last_response;     // ... and what it answered (serialized), for a retry.
  bool stop = false;             // Cancelled: the next answer tells the worker to stop.
  bool finished = false;         // The worker reported the body's end:
  Status final_status;
};

// The attempts now running, by job; the worker service authenticates against it.
class WorkerHub {
 public:
  std::shared_ptr<WorkerAttempt> Register(int64_t job_id, JobContext* ctx,
                                          const std::string& token_sha256);
  void Unregister(int64_t job_id, const std::shared_ptr<WorkerAttempt>& attempt);
  // The attempt of `job_id` if `token` is its token; nullptr otherwise (compared in constant
  // time).
  std::shared_ptr<WorkerAttempt> Find(int64_t job_id, const std::string& token) const;
  size_t size() const;

  // What GetWorkerJob tells a worker.
  std::string runs_dir;
  int planner_threads = 1;
  double heartbeat_s = 5.0;

 private:
  mutable std::mutex mu_;
  std::map<int64_t, std::shared_ptr<WorkerAttempt>> attempts_;
};

class SlurmExecutor final : public Executor {
 public:
  SlurmExecutor(const SlurmExecutorOptions& options, std::unique_ptr<SlurmCommands> commands,
                WorkerHub* hub);
  ~SlurmExecutor() override;
  const char* name() const override { return "slurm"; }
  Status Start() override;  // The squeue poller.
  void Stop() override;
  Status Execute(const ExecutableJob& job, JobContext& ctx) override;
  Status Reattach(const JobRecord& job, JobContext& ctx) override;

  // What a job asks Slurm for: its request's resources, the rest derived from its kind
  // (docs/cluster.md).
  static JobResources DeriveResources(const ExecutableJob& job);
  // sbatch's arguments and the batch script for one attempt.
  std::vector<std::string> SbatchArgs(const ExecutableJob& job, int64_t job_id,
                                      const std::string& job_dir) const;
  std::string BatchScript(int64_t job_id, const std::string& token_file) const;

 private:
  Status Watch(const std::string& slurm_id, const std::shared_ptr<WorkerAttempt>& attempt,
               JobContext& ctx);
  void PollLoop();
  void Track(const std::string& id);
  void Untrack(const std::string& id);
  // The latest squeue answer for `id`; false until a poll after Track has seen it or not.
  bool Polled(const std::string& id, SlurmCommands::JobInfo* info, bool* known);
  std::string PollError();  // The latest squeue failure; empty after a good poll.

  SlurmExecutorOptions options_;
  std::unique_ptr<SlurmCommands> commands_;
  WorkerHub* hub_;
  std::string worker_command_;

  std::mutex poll_mu_;
  std::condition_variable poll_cv_;
  bool stop_ = false;
  std::thread poller_;
  struct Tracked {
    bool polled = false, known = false;
    SlurmCommands::JobInfo info;
  };
  std::map<std::string, Tracked> tracked_;
  std::string poll_error_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_SLURM_EXECUTOR_H_

// Executors: how a job's work is carried out (DESIGN.md, "Executors"). The job runner owns the
// queue, the state machine and the store; an executor only starts a job's work, cancels it and
// watches it to its end, reporting through the job's JobContext.
//   local  the body runs in the runner's thread (LocalExecutor, the default).
//   slurm  a batch job runs `driftlabd worker`, which runs the same body on a node and reports
//          over the worker RPC (server/slurm_executor.h).
//
// Proto-free.
#ifndef DRIFTLAB_SERVER_EXECUTOR_H_
#define DRIFTLAB_SERVER_EXECUTOR_H_

#include <cstdint>
#include <memory>
#include <string>

#include "base/status.h"
#include "server/jobs.h"
#include "server/store.h"

namespace driftlab {

// What a job asks for where it runs (JobSpec.resources); 0: derived from the job
// (docs/cluster.md).
struct JobResources {
  int cpus = 0;
  int64_t memory_mib = 0;
  int64_t time_limit_s = 0;
};

struct ExecutableJob {
  JobKind kind = JobKind::kUnspecified;
  JobBody body;  // The work, as a thread of this process runs it.
  JobResources resources;
  std::string label;        // "plan senato": how the job is named to a scheduler.
  int planner_threads = 0;  // Plan jobs: the Ceres threads the body uses.
};

class Executor {
 public:
  virtual ~Executor() = default;
  virtual const char* name() const = 0;  // "local", "slurm".
  // Carries the job out to its end, reporting through ctx, and returns as a job body does
  // (jobs.h: OK, CANCELLED, ABORTED when its process was lost, or the failure). When
  // ctx.shutting_down(), a remote executor detaches (JobContext::Detach) and returns.
  virtual Status Execute(const ExecutableJob& job, JobContext& ctx) = 0;
  // Watches the work of a job that an earlier server process started (JobRecord::remote()) to
  // its end, as Execute. The local executor has none: ABORTED.
  virtual Status Reattach(const JobRecord& job, JobContext& ctx) = 0;
  // Called once while the server starts, before jobs are adopted; OK by default.
  virtual Status Start() { return Status::Ok(); }
  virtual void Stop() {}
};

// Runs the body in the calling thread and records the host as the job's node.
std::unique_ptr<Executor> NewLocalExecutor();

// This machine's host name ("localhost" when it has none).
std::string HostName();

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_EXECUTOR_H_

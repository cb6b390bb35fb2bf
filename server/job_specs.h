// A JobSpec of the API as a job the runner can run: validated (one range per field, in the job
// body's Options::IsValid) and turned into the body's Options. The job service does this when a
// job is created; `driftlabd worker` does it again on a cluster node from the spec it fetched,
// so that a local and a remote job run the same body with the same settings.
//
// Internal to the gRPC layer (it includes the generated messages).
#ifndef DRIFTLAB_SERVER_JOB_SPECS_H_
#define DRIFTLAB_SERVER_JOB_SPECS_H_

#include <grpcpp/grpcpp.h>

#include <string>

#include "driftlab/v1/driftlab.pb.h"
#include "server/executor.h"
#include "server/jobs.h"
#include "server/store.h"

namespace driftlab {

namespace pb = ::driftlab::v1;

// What preparing a spec reads: stored plans (reference_plan) and runs (policy_run,
// resume_run) from `store`; the server's defaults.
struct JobSpecEnv {
  Store* store = nullptr;
  int planner_threads = 1;
  std::string runs_dir;  // Checkpoints go to runs_dir/<run id>/.
  // The job being prepared, when it exists already (a worker preparing its job's spec): a
  // resume_run that this job holds counts as resumable.
  int64_t job_id = 0;
};

// A validated job: what the runner stores (kind, params, seed, resume_run_id) and the body.
struct PreparedJob {
  JobSubmission submission;
  JobBody body;
  JobResources resources;   // spec.resources; 0 where unset.
  std::string label;        // "plan senato", "train mlt-tgrl senato": a batch job's name.
  int planner_threads = 0;  // Plan jobs: the Ceres threads the body uses.
};

// INVALID_ARGUMENT (or NOT_FOUND, FAILED_PRECONDITION) naming the request's field path
// ("job.spec.plan.ds_m: ..."), as CreateJob answers.
grpc::Status PrepareJobSpec(const pb::JobSpec& spec, const JobSpecEnv& env, PreparedJob* out);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_JOB_SPECS_H_

// The gRPC server: the services of proto/driftlab/v1 (JobService, RunService, PlanService,
// LapService, SessionService, TrackService, InfoService), standard health and
// reflection, over a Store, a JobRunner and a SessionManager. This header keeps gRPC and the
// generated code out of its includers.
#ifndef DRIFTLAB_SERVER_SERVICE_H_
#define DRIFTLAB_SERVER_SERVICE_H_

#include <functional>
#include <memory>
#include <string>

#include "base/status.h"
#include "server/auth.h"
#include "server/jobs.h"
#include "server/sessions.h"
#include "server/slurm_executor.h"
#include "server/store.h"

namespace driftlab {

struct ServerOptions {
  std::string listen = "127.0.0.1:50051";  // Port 0 picks a free one (see DriftlabServer::port).
  std::string data_dir = "var";            // Checkpoints go to data_dir/runs/<run id>/.
  JobRunnerOptions jobs;
  SessionLimits sessions;
  int max_message_bytes = 64 << 20;  // Responses: traces of long laps fit.
  // Requests: an 8 MiB track CSV and its job fit. gRPC reads a whole request before the
  // handler's admission check, so this bounds what an unauthenticated caller can make it parse.
  int max_receive_bytes = 12 << 20;
  int planner_threads = 1;  // Default Ceres threads of a plan job.
  // TLS: PEM files of the server's certificate chain and key; with client_ca, clients must
  // present a certificate it signed (mutual TLS). All empty: plaintext.
  std::string tls_cert_file, tls_key_file, tls_client_ca_file;
  // Bearer tokens (server/auth.h); null: none, every call runs as "anonymous" with admin scope.
  std::shared_ptr<const TokenTable> tokens;
  // Serve a non-loopback `listen` without TLS and tokens (refused otherwise).
  bool insecure = false;
  // Where jobs run: "local" (threads of this process) or "slurm" (batch jobs; docs/cluster.md).
  std::string executor = "local";
  SlurmExecutorOptions slurm;
  // Stands in for sbatch, scancel and squeue (tests); null: the real commands.
  std::shared_ptr<std::function<std::unique_ptr<SlurmCommands>()>> slurm_commands;
  // Where train jobs write checkpoints: data_dir/runs, or the shared directory's runs/.
  std::string runs_dir() const;
  // OK, or the first bad option (field() names it).
  Status IsValid() const;
};

class DriftlabServer {
 public:
  // Starts listening and serving. `store` must outlive the server.
  static StatusOr<std::unique_ptr<DriftlabServer>> Start(Store* store,
                                                         const ServerOptions& options);
  ~DriftlabServer();

  int port() const;
  // Graceful shutdown: refuse new calls (UNAVAILABLE) and jobs, report NOT_SERVING, stop running
  // jobs (a train job checkpoints at its next episode boundary) within `grace_s`, end the streams,
  // flush the store. Returns how many jobs were interrupted.
  int Shutdown(double grace_s);
  // After Shutdown: a job body outlived the grace period (its thread is joined on destruction;
  // a process about to exit can _Exit instead).
  bool has_stragglers() const;

  class Impl;

 private:
  explicit DriftlabServer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_SERVICE_H_

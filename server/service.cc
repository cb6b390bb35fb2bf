// The server: the services of proto/driftlab/v1 (each in server/<resource>_service.cc), standard
// health and reflection, over a Store, a JobRunner and a SessionManager.
#include "server/service.h"

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <thread>

#include "server/build_info.h"
#include "server/reflection_v1.h"
#include "server/services.h"
#include "server/slurm_executor.h"
#include "server/studies.h"

namespace driftlab {

const char* const kServiceNames[9] = {
    "driftlab.v1.JobService",     "driftlab.v1.RunService",     "driftlab.v1.PlanService",
    "driftlab.v1.LapService",     "driftlab.v1.SessionService", "driftlab.v1.TrackService",
    "driftlab.v1.SurfaceService", "driftlab.v1.InfoService",    "driftlab.v1.StudyService"};

Status ServerOptions::IsValid() const {
  if (listen.empty() || listen.size() > 256) {
    return Status::InvalidArgument("listen: give host:port").WithField("listen");
  }
  if (data_dir.empty()) return Status::InvalidArgument("data_dir is empty").WithField("data_dir");
  if (executor != "local" && executor != "slurm") {
    return Status::InvalidArgument("--executor " + QuoteInput(executor, 32) +
                                   ": give local or slurm")
        .WithField("executor");
  }
  // Local workers are threads that run jobs; Slurm's mostly wait for their batch jobs.
  const int max_workers = executor == "slurm" ? 4096 : 64;
  if (jobs.workers < 1 || jobs.workers > max_workers) {
    return OutOfRange("ServerOptions", "workers", jobs.workers,
                      "[1, " + std::to_string(max_workers) + "]");
  }
  if (executor == "slurm") {
    if (Status s = slurm.IsValid(); !s.ok()) return s;
    if (!tls_client_ca_file.empty()) {
      return Status::InvalidArgument(
                 "--executor slurm with --tls-client-ca: workers present no client "
                 "certificate; their per-job tokens authenticate them (docs/cluster.md)")
          .WithField("tls_client_ca_file");
    }
    if (!tls_cert_file.empty() && slurm.worker_ca_file.empty()) {
      return Status::InvalidArgument(
                 "--executor slurm with TLS needs --worker-ca FILE: the CA the workers verify "
                 "this server's certificate with")
          .WithField("worker_ca_file");
    }
  }
  if (jobs.queue_limit < 0 || jobs.queue_limit > 100000) {
    return OutOfRange("ServerOptions", "queue_limit", jobs.queue_limit, "[0, 100000]");
  }
  if (sessions.max_sessions < 0 || sessions.max_sessions > 100000) {
    return OutOfRange("ServerOptions", "max_sessions", sessions.max_sessions, "[0, 100000]");
  }
  if (!(sessions.idle_timeout_s > 0 && sessions.idle_timeout_s <= 7 * 86400)) {
    return OutOfRange("ServerOptions", "session_idle_timeout_s", sessions.idle_timeout_s,
                      "(0, 604800] s");
  }
  if (sessions.step_threads < -1 || sessions.step_threads > 256) {
    return OutOfRange("ServerOptions", "step_threads", sessions.step_threads, "[-1, 256]");
  }
  if (max_message_bytes < (1 << 20)) {
    return OutOfRange("ServerOptions", "max_message_bytes", max_message_bytes, "[1 MiB, 2 GiB)");
  }
  if (max_receive_bytes < (1 << 20) || max_receive_bytes > max_message_bytes) {
    return OutOfRange("ServerOptions", "max_receive_bytes", max_receive_bytes,
                      "[1 MiB, max_message_bytes]");
  }
  if (planner_threads < 1 || planner_threads > 64) {
    return OutOfRange("ServerOptions", "planner_threads", planner_threads, "[1, 64]");
  }
  if (jobs.max_queued_per_principal < 0 || jobs.max_queued_per_principal > 100000) {
    return OutOfRange("ServerOptions", "max_queued_per_principal", jobs.max_queued_per_principal,
                      "[0, 100000]");
  }
  if (sessions.max_sessions_per_principal < 0 || sessions.max_sessions_per_principal > 100000) {
    return OutOfRange("ServerOptions", "max_sessions_per_principal",
                      sessions.max_sessions_per_principal, "[0, 100000]");
  }
  if (tls_cert_file.empty() != tls_key_file.empty()) {
    return Status::InvalidArgument("give both --tls-cert and --tls-key, or neither")
        .WithField(tls_cert_file.empty() ? "tls_cert_file" : "tls_key_file");
  }
  if (!tls_client_ca_file.empty() && tls_cert_file.empty()) {
    return Status::InvalidArgument("--tls-client-ca needs --tls-cert and --tls-key")
        .WithField("tls_client_ca_file");
  }
  if (!IsLoopbackListen(listen) && !insecure && (tls_cert_file.empty() || !tokens)) {
    return Status::FailedPrecondition(
               "--listen " + QuoteInput(listen, 64) +
               " reaches other machines, and anyone who reaches it could run jobs and read "
               "every result: give --tls-cert, --tls-key and --auth-tokens (docs/deploy.md), or "
               "--insecure to serve it without " +
               std::string(tls_cert_file.empty() && !tokens ? "TLS and tokens"
                           : tls_cert_file.empty()          ? "TLS"
                                                            : "tokens"))
        .WithField("listen");
  }
  return Status::Ok();
}

std::string ServerOptions::runs_dir() const {
  return ((std::filesystem::path(executor == "slurm" ? slurm.shared_dir : data_dir)) / "runs")
      .string();
}

class DriftlabServer::Impl {
 public:
  ServiceEnv env;
  std::unique_ptr<WorkerHub> hub;
  std::unique_ptr<Executor> executor;  // Outlives the runner, whose threads call it.
  std::unique_ptr<JobRunner> runner;
  std::unique_ptr<SessionManager> sessions;
  std::unique_ptr<StudyManager> studies;                 // Stopped before the runner shuts down.
  std::vector<std::unique_ptr<grpc::Service>> services;  // Outlive the grpc::Server.
  std::unique_ptr<grpc::Server> server;
  int port = 0;
  std::thread reaper;
  std::mutex reaper_mu;
  std::condition_variable reaper_cv;
  bool stop_reaper = false;
};

DriftlabServer::DriftlabServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

DriftlabServer::~DriftlabServer() {
  if (impl_->server) Shutdown(0.0);
}

int DriftlabServer::port() const { return impl_->port; }

bool DriftlabServer::has_stragglers() const { return impl_->runner->has_stragglers(); }

StatusOr<std::unique_ptr<DriftlabServer>> DriftlabServer::Start(Store* store,
                                                                const ServerOptions& options) {
  if (Status s = options.IsValid(); !s.ok()) return s;
  auto impl = std::make_unique<Impl>();
  const bool slurm = options.executor == "slurm";
  if (slurm) {
    impl->hub = std::make_unique<WorkerHub>();
    impl->hub->runs_dir = options.runs_dir();
    impl->hub->planner_threads = options.planner_threads;
    impl->executor = std::make_unique<SlurmExecutor>(
        options.slurm, options.slurm_commands ? (*options.slurm_commands)() : NewSlurmCommands(),
        impl->hub.get());
  } else {
    impl->executor = NewLocalExecutor();
  }
  if (Status s = impl->executor->Start(); !s.ok()) return s;
  // Batch jobs of an earlier process may still run: the Slurm executor re-attaches to them.
  StatusOr<int> interrupted = store->MarkUnfinishedJobsInterrupted(UnixNow(), slurm);
  if (!interrupted.ok()) return interrupted.status();
  impl->runner = std::make_unique<JobRunner>(store, options.jobs);
  if (Status s = impl->runner->Start(); !s.ok()) return s;
  impl->sessions = std::make_unique<SessionManager>(options.sessions);
  ServiceEnv& env = impl->env;
  env.store = store;
  env.runner = impl->runner.get();
  env.executor = impl->executor.get();
  env.workers = impl->hub.get();
  env.sessions = impl->sessions.get();
  impl->studies = std::make_unique<StudyManager>(&env);
  env.studies = impl->studies.get();
  env.options = options;
  env.code_version = std::string(kDriftlabVersion) + " (" + kDriftlabBuild + ")";
  env.started_unix_s = UnixNow();

  impl->services.push_back(NewJobService(&env));
  impl->services.push_back(NewRunService(&env));
  impl->services.push_back(NewPlanService(&env));
  impl->services.push_back(NewLapService(&env));
  impl->services.push_back(NewSessionService(&env));
  impl->services.push_back(NewTrackService(&env));
  impl->services.push_back(NewSurfaceService(&env));
  impl->services.push_back(NewInfoService(&env));
  impl->services.push_back(NewStudyService(&env));
  impl->services.push_back(NewWorkerService(&env));
  // Reflection v1 beside Debian gRPC's v1alpha plugin; both open, like health.
  std::vector<std::string> listed(std::begin(kServiceNames), std::end(kServiceNames));
  listed.insert(listed.end(), {"driftlab.v1.WorkerService", "grpc.health.v1.Health",
                               "grpc.reflection.v1.ServerReflection",
                               "grpc.reflection.v1alpha.ServerReflection"});
  impl->services.push_back(NewReflectionV1Service(std::move(listed)));

  // Running studies continue (their jobs of an earlier process were interrupted: resumed),
  // loaded before the first call can reach them.
  if (grpc::Status s = impl->studies->Start(); !s.ok()) {
    impl->runner->Shutdown(0);
    return Status::Internal("studies: " + s.error_message());
  }
  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  std::shared_ptr<grpc::ServerCredentials> credentials = grpc::InsecureServerCredentials();
  if (!options.tls_cert_file.empty()) {
    StatusOr<TlsFiles> tls =
        LoadTlsFiles(options.tls_cert_file, options.tls_key_file, options.tls_client_ca_file);
    if (!tls.ok()) {
      impl->runner->Shutdown(0);
      return tls.status();
    }
    grpc::SslServerCredentialsOptions ssl(
        tls->client_ca_pem.empty() ? GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE
                                   : GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
    ssl.pem_root_certs = tls->client_ca_pem;
    ssl.pem_key_cert_pairs.push_back({tls->key_pem, tls->cert_pem});
    credentials = grpc::SslServerCredentials(ssl);
  }
  builder.AddListeningPort(options.listen, credentials, &impl->port);
  builder.SetMaxReceiveMessageSize(options.max_receive_bytes);
  builder.SetMaxSendMessageSize(options.max_message_bytes);
  for (auto& service : impl->services) builder.RegisterService(service.get());
  impl->server = builder.BuildAndStart();
  if (!impl->server || impl->port == 0) {
    impl->runner->Shutdown(0);
    return Status::InvalidArgument("cannot listen on " + QuoteInput(options.listen) +
                                   " (in use, or not host:port)")
        .WithField("listen");
  }
  if (slurm) {
    // Once serving (a start that fails before leaves them as they are, for the next try).
    StatusOr<std::vector<JobRecord>> remote = store->ListUnfinishedRemoteJobs();
    if (!remote.ok()) return remote.status();
    Executor* executor = impl->executor.get();
    // Adopt queues each in front: the newest first, so that the oldest is taken first.
    for (auto it = remote->rbegin(); it != remote->rend(); ++it) {
      const JobRecord job = *it;
      if (Status s = impl->runner->Adopt(
              job, [executor, job](JobContext& ctx) { return executor->Reattach(job, ctx); });
          !s.ok()) {
        return s;
      }
    }
  }
  grpc::HealthCheckServiceInterface* health = impl->server->GetHealthCheckService();
  health->SetServingStatus(true);
  for (const char* name : kServiceNames) health->SetServingStatus(name, true);
  Impl* raw = impl.get();
  const double period = std::max(0.05, std::min(1.0, options.sessions.idle_timeout_s / 4));
  impl->reaper = std::thread([raw, period] {
    std::unique_lock<std::mutex> lock(raw->reaper_mu);
    while (!raw->reaper_cv.wait_for(lock, std::chrono::duration<double>(period),
                                    [raw] { return raw->stop_reaper; })) {
      raw->sessions->ExpireIdle(UnixNow());
    }
  });
  return std::unique_ptr<DriftlabServer>(new DriftlabServer(std::move(impl)));
}

int DriftlabServer::Shutdown(double grace_s) {
  if (!impl_->server) return 0;
  impl_->env.draining = true;
  grpc::HealthCheckServiceInterface* health = impl_->server->GetHealthCheckService();
  health->SetServingStatus(false);
  for (const char* name : kServiceNames) health->SetServingStatus(name, false);
  impl_->studies->Stop();  // No new jobs while the runner stops.
  const int interrupted = impl_->runner->Shutdown(grace_s);
  impl_->executor->Stop();
  // Watch streams end with their jobs; give in-flight calls a moment, then cancel the rest.
  impl_->server->Shutdown(std::chrono::system_clock::now() + std::chrono::milliseconds(500));
  impl_->server->Wait();
  impl_->server.reset();
  {
    std::lock_guard<std::mutex> lock(impl_->reaper_mu);
    impl_->stop_reaper = true;
  }
  impl_->reaper_cv.notify_all();
  if (impl_->reaper.joinable()) impl_->reaper.join();
  impl_->env.store->Flush();
  return interrupted;
}

}  // namespace driftlab

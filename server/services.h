// Internal to the gRPC layer: what every service of proto/driftlab/v1 shares, and one factory
// per service (each in its own thin file, server/<resource>_service.cc, that converts a request,
// validates it and delegates to the store, the job runner or the session manager).
#ifndef DRIFTLAB_SERVER_SERVICES_H_
#define DRIFTLAB_SERVER_SERVICES_H_

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/codegen/service_type.h>

#include <atomic>
#include <memory>
#include <string>

#include "server/auth.h"
#include "server/executor.h"
#include "server/jobs.h"
#include "server/service.h"
#include "server/sessions.h"
#include "server/store.h"

namespace driftlab {
namespace v1 {
class CreateJobRequest;
class Job;
}  // namespace v1

class WorkerHub;
class StudyManager;

struct ServiceEnv {
  Store* store = nullptr;
  JobRunner* runner = nullptr;
  Executor* executor = nullptr;
  WorkerHub* workers = nullptr;  // The Slurm executor's; null with the local executor.
  SessionManager* sessions = nullptr;
  StudyManager* studies = nullptr;
  ServerOptions options;
  std::string code_version;
  double started_unix_s = 0.0;
  std::atomic<bool> draining{false};
};

std::unique_ptr<grpc::Service> NewJobService(ServiceEnv* env);
std::unique_ptr<grpc::Service> NewRunService(ServiceEnv* env);
std::unique_ptr<grpc::Service> NewPlanService(ServiceEnv* env);
std::unique_ptr<grpc::Service> NewLapService(ServiceEnv* env);
std::unique_ptr<grpc::Service> NewSessionService(ServiceEnv* env);
std::unique_ptr<grpc::Service> NewTrackService(ServiceEnv* env);
std::unique_ptr<grpc::Service> NewInfoService(ServiceEnv* env);
std::unique_ptr<grpc::Service> NewStudyService(ServiceEnv* env);
std::unique_ptr<grpc::Service> NewSurfaceService(ServiceEnv* env);
// Internal: the workers of a cluster executor (server/worker_service.cc).
std::unique_ptr<grpc::Service> NewWorkerService(ServiceEnv* env);

// The fully qualified names of the services above, for health checking.
extern const char* const kServiceNames[9];

// CreateJob as the job service answers it (validation, idempotency, quotas), for a caller inside
// the server: the study manager submits its cells' jobs as the study's principal.
grpc::Status CreateJobAs(ServiceEnv* env, const ::driftlab::v1::CreateJobRequest& req,
                         const Principal& caller, ::driftlab::v1::Job* resp);

// ----- admission (server/admission.cc): the first thing every handler does ---------------------

// Refuses a call while the server drains (UNAVAILABLE), without a known bearer token when the
// server has tokens (UNAUTHENTICATED), or from a principal without the scope that the method of
// `request_type` needs (PERMISSION_DENIED); else sets *caller.
grpc::Status Authenticate(const ServiceEnv& env, const grpc::CallbackServerContext& ctx,
                          const google::protobuf::Descriptor* request_type, Principal* caller);
// Every string of `request` at most 256 bytes (a track CSV 8 MiB), every repeated field at most
// 65536 elements (a trace's values 640000): else INVALID_ARGUMENT naming the field path and its
// limit.
Status CheckRequestBounds(const google::protobuf::Message& request);
// Authenticate, then CheckRequestBounds.
grpc::Status Admit(const ServiceEnv& env, const grpc::CallbackServerContext& ctx,
                   const google::protobuf::Message& request, Principal* caller);
// Admit for a unary handler: false after finishing `reactor` with the refusal.
bool Admitted(const ServiceEnv& env, grpc::CallbackServerContext* ctx,
              grpc::ServerUnaryReactor* reactor, const google::protobuf::Message& request,
              Principal* caller);
// The bearer token of the call's `authorization` metadata; empty when there is none.
std::string BearerToken(const grpc::CallbackServerContext& ctx);
// The scope a method needs, by full name ("driftlab.v1.JobService.CreateJob").
StatusOr<Scope> MethodScope(const std::string& full_method_name);
// OK when `caller` is `owner` or an admin; else PERMISSION_DENIED naming the resource, its
// owner and the action ("cancelling").
Status MayActOn(const Principal& caller, const std::string& owner, const std::string& resource,
                const char* action);

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_SERVICES_H_

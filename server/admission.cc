// The one gate every method of proto/driftlab/v1 passes before its handler does any work:
// draining, authentication (bearer token), the scope the method needs, and the request's size
// bounds. gRPC C++ (1.51) server interceptors cannot refuse a call before its handler runs, and
// AuthMetadataProcessor only works with TLS; so each handler's first line calls Admit, the
// method's scope comes from one table here, and tests/server_security_test.cc checks that every
// method of every service has an entry and refuses a call without a token.
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <google/protobuf/reflection.h>
#include <google/protobuf/unknown_field_set.h>

#include <map>
#include <mutex>

#include "server/api.h"
#include "server/services.h"

namespace driftlab {
namespace {

using google::protobuf::Descriptor;
using google::protobuf::FieldDescriptor;
using google::protobuf::Message;
using google::protobuf::Reflection;

// The scope each method needs, by full method name. Methods that act on a resource of another
// principal (CancelJob, the session calls) need admin for that, checked by the service.
const std::map<std::string, Scope>& MethodScopes() {
  static const auto* m = new std::map<std::string, Scope>{
      {"driftlab.v1.JobService.CreateJob", Scope::kRun},
      {"driftlab.v1.JobService.GetJob", Scope::kRead},
      {"driftlab.v1.JobService.ListJobs", Scope::kRead},
      {"driftlab.v1.JobService.CancelJob", Scope::kRun},
      {"driftlab.v1.JobService.WatchJob", Scope::kRead},
      {"driftlab.v1.RunService.ListExperiments", Scope::kRead},
      {"driftlab.v1.RunService.ListRuns", Scope::kRead},
      {"driftlab.v1.RunService.GetRun", Scope::kRead},
      {"driftlab.v1.RunService.GetMetricHistory", Scope::kRead},
      {"driftlab.v1.PlanService.GetPlan", Scope::kRead},
      {"driftlab.v1.PlanService.ListPlans", Scope::kRead},
      {"driftlab.v1.LapService.ListLaps", Scope::kRead},
      {"driftlab.v1.LapService.GetLap", Scope::kRead},
      {"driftlab.v1.LapService.CreateLap", Scope::kRun},
      {"driftlab.v1.SessionService.CreateSession", Scope::kRun},
      {"driftlab.v1.SessionService.GetSession", Scope::kRead},
      {"driftlab.v1.SessionService.ListSessions", Scope::kRead},
      {"driftlab.v1.SessionService.DeleteSession", Scope::kRun},
      {"driftlab.v1.SessionService.ResetSession", Scope::kRun},
      {"driftlab.v1.SessionService.StepSession", Scope::kRun},
      {"driftlab.v1.SessionService.StreamSession", Scope::kRun},
      {"driftlab.v1.TrackService.GetTrack", Scope::kRead},
      {"driftlab.v1.TrackService.ListTracks", Scope::kRead},
      {"driftlab.v1.SurfaceService.GetSurface", Scope::kRead},
      {"driftlab.v1.SurfaceService.ListSurfaces", Scope::kRead},
      {"driftlab.v1.InfoService.GetServerInfo", Scope::kRead},
      {"driftlab.v1.StudyService.CreateStudy", Scope::kRun},
      {"driftlab.v1.StudyService.GetStudy", Scope::kRead},
      {"driftlab.v1.StudyService.ListStudies", Scope::kRead},
      {"driftlab.v1.StudyService.CancelStudy", Scope::kRun},
      {"driftlab.v1.StudyService.ResumeStudy", Scope::kRun},
      {"driftlab.v1.StudyService.ReevaluateStudy", Scope::kRun},
  };
  return *m;
}

struct MethodInfo {
  std::string name;  // "driftlab.v1.JobService.CreateJob"
  Scope scope = Scope::kAdmin;
};

// Each request type of the API belongs to one method (AIP-131 and on): the method of a request
// is found from its type, so no handler names its method by hand.
const std::map<const Descriptor*, MethodInfo>& MethodsByRequest() {
  static const auto* m = [] {
    auto* out = new std::map<const Descriptor*, MethodInfo>;
    const auto* pool = google::protobuf::DescriptorPool::generated_pool();
    for (const char* service_name : kServiceNames) {
      const google::protobuf::ServiceDescriptor* s = pool->FindServiceByName(service_name);
      if (!s) continue;
      for (int i = 0; i < s->method_count(); ++i) {
        const google::protobuf::MethodDescriptor* md = s->method(i);
        auto it = MethodScopes().find(md->full_name());
        // A method missing from the table needs admin (server_security_test fails on it).
        (*out)[md->input_type()] = {md->full_name(),
                                    it == MethodScopes().end() ? Scope::kAdmin : it->second};
      }
    }
    return out;
  }();
  return *m;
}

// The bytes a string field may hold, by full field name; every other string at most
// kMaxStringBytes.
constexpr size_t kMaxStringBytes = 256;
constexpr int kMaxRepeated = 65536;
// The elements a repeated field may hold: a saved lap's trace (CreateLap) up to its 20000 rows of
// 32 columns, every other field kMaxRepeated.
int RepeatedLimit(const FieldDescriptor* f) {
  if (f->full_name() == "driftlab.v1.Trace.values") return 20000 * 32;
  return kMaxRepeated;
}
size_t StringLimit(const FieldDescriptor* f) {
  if (f->full_name() == "driftlab.v1.TrackSource.csv") return kMaxTrackCsvBytes;
  return kMaxStringBytes;
}

Status StringTooLong(const std::string& path, size_t size, size_t limit) {
  return Status::InvalidArgument(path + ": " + std::to_string(size) + " bytes; the limit is " +
                                 (limit >= (1 << 20) ? std::to_string(limit >> 20) + " MiB"
                                                     : std::to_string(limit) + " bytes"))
      .WithField(path);
}

Status CheckBounds(const Message& m, const std::string& prefix) {
  const Reflection* r = m.GetReflection();
  const google::protobuf::UnknownFieldSet& unknown = r->GetUnknownFields(m);
  if (!unknown.empty()) {
    const std::string where = prefix.empty() ? m.GetDescriptor()->name() : prefix;
    return Status::InvalidArgument(where + ": unknown field number " +
                                   std::to_string(unknown.field(0).number()) +
                                   " (a newer client than this server? ignoring it could run "
                                   "another experiment than asked)")
        .WithField(where);
  }
  std::vector<const FieldDescriptor*> fields;
  r->ListFields(m, &fields);
  for (const FieldDescriptor* f : fields) {
    const std::string path = prefix.empty() ? f->name() : prefix + "." + f->name();
    if (f->is_repeated()) {
      const int n = r->FieldSize(m, f);
      if (n > RepeatedLimit(f)) {
        return Status::InvalidArgument(path + ": " + std::to_string(n) +
                                       " elements; the limit is " +
                                       std::to_string(RepeatedLimit(f)))
            .WithField(path);
      }
      if (f->cpp_type() != FieldDescriptor::CPPTYPE_STRING &&
          f->cpp_type() != FieldDescriptor::CPPTYPE_MESSAGE) {
        continue;  // Numbers: the count is all (the step's hot path makes no strings).
      }
      for (int i = 0; i < n; ++i) {
        auto item = [&] { return path + "[" + std::to_string(i) + "]"; };
        if (f->cpp_type() == FieldDescriptor::CPPTYPE_STRING) {
          std::string scratch;
          const std::string& v = r->GetRepeatedStringReference(m, f, i, &scratch);
          if (v.size() > StringLimit(f)) return StringTooLong(item(), v.size(), StringLimit(f));
        } else if (Status s = CheckBounds(r->GetRepeatedMessage(m, f, i), item()); !s.ok()) {
          return s;
        }
      }
    } else if (f->cpp_type() == FieldDescriptor::CPPTYPE_STRING) {
      std::string scratch;
      const std::string& v = r->GetStringReference(m, f, &scratch);
      if (v.size() > StringLimit(f)) return StringTooLong(path, v.size(), StringLimit(f));
    } else if (f->cpp_type() == FieldDescriptor::CPPTYPE_MESSAGE) {
      if (Status s = CheckBounds(r->GetMessage(m, f), path); !s.ok()) return s;
    }
  }
  return Status::Ok();
}

// The bearer token of the call's `authorization` metadata; empty when there is none.
std::string BearerToken(const grpc::CallbackServerContext& ctx, bool* present) {
  const auto& md = ctx.client_metadata();
  auto it = md.find("authorization");
  *present = it != md.end();
  if (!*present) return "";
  const std::string value(it->second.data(), it->second.size());
  const std::string scheme = "bearer ";
  if (value.size() <= scheme.size()) return "";
  for (size_t i = 0; i < scheme.size(); ++i) {
    if (std::tolower(static_cast<unsigned char>(value[i])) != scheme[i]) return "";
  }
  return value.substr(scheme.size());
}

}  // namespace

Status CheckRequestBounds(const Message& request) { return CheckBounds(request, ""); }

std::string BearerToken(const grpc::CallbackServerContext& ctx) {
  bool present = false;
  return BearerToken(ctx, &present);
}

StatusOr<Scope> MethodScope(const std::string& full_method_name) {
  auto it = MethodScopes().find(full_method_name);
  if (it == MethodScopes().end()) return Status::NotFound(full_method_name + " has no scope");
  return it->second;
}

grpc::Status Authenticate(const ServiceEnv& env, const grpc::CallbackServerContext& ctx,
                          const Descriptor* request_type, Principal* caller) {
  if (env.draining) return {grpc::StatusCode::UNAVAILABLE, "the server is shutting down"};
  auto it = MethodsByRequest().find(request_type);
  const MethodInfo method = it == MethodsByRequest().end()
                                ? MethodInfo{request_type->full_name(), Scope::kAdmin}
                                : it->second;
  const TokenTable* tokens = env.options.tokens.get();  // Null: no tokens (loopback, --insecure).
  if (!tokens) {
    *caller = AnonymousPrincipal();
    return grpc::Status::OK;
  }
  bool present = false;
  const std::string token = BearerToken(ctx, &present);
  const Principal* who = token.empty() ? nullptr : tokens->Find(token);
  if (!who) {
    return {grpc::StatusCode::UNAUTHENTICATED,
            present ? "the bearer token is not one of this server's (metadata 'authorization: "
                      "Bearer TOKEN'; driftctl: DRIFTLAB_TOKEN or --token-file)"
                    : "this server needs a token: send metadata 'authorization: Bearer TOKEN' "
                      "(driftctl: DRIFTLAB_TOKEN or --token-file)"};
  }
  if (!who->may(method.scope)) {
    return {grpc::StatusCode::PERMISSION_DENIED, method.name + " needs the " +
                                                     ScopeName(method.scope) + " scope; " +
                                                     who->name + " has " + ScopeName(who->scope)};
  }
  *caller = *who;
  return grpc::Status::OK;
}

grpc::Status Admit(const ServiceEnv& env, const grpc::CallbackServerContext& ctx,
                   const Message& request, Principal* caller) {
  if (grpc::Status s = Authenticate(env, ctx, request.GetDescriptor(), caller); !s.ok()) return s;
  if (Status s = CheckRequestBounds(request); !s.ok()) return ToGrpc(s);
  return grpc::Status::OK;
}

bool Admitted(const ServiceEnv& env, grpc::CallbackServerContext* ctx,
              grpc::ServerUnaryReactor* reactor, const Message& request, Principal* caller) {
  grpc::Status s = Admit(env, *ctx, request, caller);
  if (s.ok()) return true;
  reactor->Finish(s);
  return false;
}

Status MayActOn(const Principal& caller, const std::string& owner, const std::string& resource,
                const char* action) {
  if (caller.name == owner || caller.may(Scope::kAdmin)) return Status::Ok();
  return Status::PermissionDenied(resource + " belongs to " + owner + "; " + action +
                                  " another principal's needs the admin scope (" + caller.name +
                                  " has " + ScopeName(caller.scope) + ")");
}

}  // namespace driftlab

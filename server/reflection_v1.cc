// grpc.reflection.v1.ServerReflection over the generated descriptor pool: one bidirectional
// stream, one response per request (the reactor style of SessionService.StreamSession).
#include "server/reflection_v1.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>
#include <grpcpp/grpcpp.h>

#include <set>
#include <utility>

#include "base/status.h"
#include "grpc/reflection/v1/reflection.grpc.pb.h"
#include "server/lockstep_stream.h"

namespace driftlab {
namespace {

namespace rpb = grpc::reflection::v1;
using google::protobuf::Descriptor;
using google::protobuf::DescriptorPool;
using google::protobuf::FieldDescriptor;
using google::protobuf::FileDescriptor;

// Larger requests are refused rather than echoed back in original_request: no name a client
// can look up comes near this.
constexpr size_t kMaxRequestBytes = 64 * 1024;

void SetError(grpc::StatusCode code, const std::string& message, rpb::ServerReflectionResponse* r) {
  r->mutable_error_response()->set_error_code(static_cast<int32_t>(code));
  r->mutable_error_response()->set_error_message(message);
}

// `file` and then every file it depends on, directly or not, each once (depth first, in import
// order), serialized.
void AddFileWithDependencies(const FileDescriptor* file, std::set<std::string>* seen,
                             rpb::FileDescriptorResponse* out) {
  if (!seen->insert(file->name()).second) return;
  google::protobuf::FileDescriptorProto proto;
  file->CopyTo(&proto);
  proto.SerializeToString(out->add_file_descriptor_proto());
  for (int i = 0; i < file->dependency_count(); ++i) {
    AddFileWithDependencies(file->dependency(i), seen, out);
  }
}

void AnswerFile(const FileDescriptor* file, rpb::ServerReflectionResponse* r) {
  std::set<std::string> seen;
  AddFileWithDependencies(file, &seen, r->mutable_file_descriptor_response());
}

// Fills `r` for `req`.
void AnswerRequest(const std::vector<std::string>& services,
                   const rpb::ServerReflectionRequest& req, rpb::ServerReflectionResponse* r) {
  const DescriptorPool* pool = DescriptorPool::generated_pool();
  if (req.ByteSizeLong() > kMaxRequestBytes) {
    SetError(grpc::StatusCode::INVALID_ARGUMENT,
             "request of " + std::to_string(req.ByteSizeLong()) + " bytes; the limit is 65536", r);
    return;
  }
  r->set_valid_host(req.host());
  *r->mutable_original_request() = req;
  switch (req.message_request_case()) {
    case rpb::ServerReflectionRequest::kListServices:
      for (const std::string& name : services) {
        r->mutable_list_services_response()->add_service()->set_name(name);
      }
      return;
    case rpb::ServerReflectionRequest::kFileByFilename:
      if (const FileDescriptor* f = pool->FindFileByName(req.file_by_filename())) {
        return AnswerFile(f, r);
      }
      return SetError(grpc::StatusCode::NOT_FOUND,
                      "file " + QuoteInput(req.file_by_filename()) + " not found", r);
    case rpb::ServerReflectionRequest::kFileContainingSymbol:
      if (const FileDescriptor* f = pool->FindFileContainingSymbol(req.file_containing_symbol())) {
        return AnswerFile(f, r);
      }
      return SetError(grpc::StatusCode::NOT_FOUND,
                      "symbol " + QuoteInput(req.file_containing_symbol()) + " not found", r);
    case rpb::ServerReflectionRequest::kFileContainingExtension: {
      const rpb::ExtensionRequest& ext = req.file_containing_extension();
      const Descriptor* type = pool->FindMessageTypeByName(ext.containing_type());
      if (type == nullptr) {
        return SetError(grpc::StatusCode::NOT_FOUND,
                        "message type " + QuoteInput(ext.containing_type()) + " not found", r);
      }
      const FieldDescriptor* field = pool->FindExtensionByNumber(type, ext.extension_number());
      if (field == nullptr) {
        return SetError(grpc::StatusCode::NOT_FOUND,
                        "extension " + std::to_string(ext.extension_number()) + " of " +
                            QuoteInput(ext.containing_type()) + " not found",
                        r);
      }
      return AnswerFile(field->file(), r);
    }
    case rpb::ServerReflectionRequest::kAllExtensionNumbersOfType: {
      const Descriptor* type = pool->FindMessageTypeByName(req.all_extension_numbers_of_type());
      if (type == nullptr) {
        return SetError(
            grpc::StatusCode::NOT_FOUND,
            "message type " + QuoteInput(req.all_extension_numbers_of_type()) + " not found", r);
      }
      std::vector<const FieldDescriptor*> extensions;
      pool->FindAllExtensions(type, &extensions);
      rpb::ExtensionNumberResponse* out = r->mutable_all_extension_numbers_response();
      out->set_base_type_name(type->full_name());
      for (const FieldDescriptor* e : extensions) out->add_extension_number(e->number());
      return;
    }
    case rpb::ServerReflectionRequest::MESSAGE_REQUEST_NOT_SET:
      break;
  }
  SetError(grpc::StatusCode::UNIMPLEMENTED,
           "give one of file_by_filename, file_containing_symbol, file_containing_extension, "
           "all_extension_numbers_of_type or list_services",
           r);
}

class ReflectionStream
    : public LockStepStream<rpb::ServerReflectionRequest, rpb::ServerReflectionResponse> {
 public:
  explicit ReflectionStream(const std::vector<std::string>* services) : services_(services) {
    Begin();
  }

 private:
  grpc::Status Answer(const rpb::ServerReflectionRequest& request,
                      rpb::ServerReflectionResponse* response) override {
    AnswerRequest(*services_, request, response);
    return grpc::Status::OK;
  }

  const std::vector<std::string>* services_;
};

class ReflectionV1Service final : public rpb::ServerReflection::CallbackService {
 public:
  explicit ReflectionV1Service(std::vector<std::string> services)
      : services_(std::move(services)) {}

  grpc::ServerBidiReactor<rpb::ServerReflectionRequest, rpb::ServerReflectionResponse>*
  ServerReflectionInfo(grpc::CallbackServerContext*) override {
    return new ReflectionStream(&services_);
  }

 private:
  const std::vector<std::string> services_;
};

}  // namespace

std::unique_ptr<grpc::Service> NewReflectionV1Service(std::vector<std::string> service_names) {
  return std::make_unique<ReflectionV1Service>(std::move(service_names));
}

}  // namespace driftlab

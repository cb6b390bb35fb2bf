// Reflection v1 on a real server on loopback, driven by a stub generated from
// proto/grpc/reflection/v1/reflection.proto, and checked against two independent references:
// Debian's v1alpha reflection plugin on the same server (its messages are wire-identical, so the
// v1 messages are sent to it through a generic stub), and a fresh DescriptorPool rebuilt from the
// returned FileDescriptorProtos alone.
#include "server/reflection_v1.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "driftlab/v1/driftlab.grpc.pb.h"
#include "grpc/reflection/v1/reflection.grpc.pb.h"

namespace driftlab {
namespace {

namespace rpb = ::grpc::reflection::v1;
using Request = rpb::ServerReflectionRequest;
using Response = rpb::ServerReflectionResponse;
constexpr const char* kV1alphaMethod =
    "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo";

// Services without handlers (every call UNIMPLEMENTED): they put driftlab.proto on the server.
class ReflectionV1Test : public ::testing::Test {
 protected:
  void SetUp() override {
    grpc::reflection::InitProtoReflectionServerBuilderPlugin();  // v1alpha, as driftlabd does.
    reflection_ = NewReflectionV1Service(kNames);
    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    builder.RegisterService(&jobs_);
    builder.RegisterService(&info_);
    builder.RegisterService(reflection_.get());
    server_ = builder.BuildAndStart();
    ASSERT_TRUE(server_ != nullptr);
    ASSERT_GT(port, 0);
    channel_ = grpc::CreateChannel("127.0.0.1:" + std::to_string(port),
                                   grpc::InsecureChannelCredentials());
  }
  void TearDown() override {
    if (server_) server_->Shutdown();
  }

  // The v1 answers to `requests`, sent in order on one stream.
  std::vector<Response> AskV1(const std::vector<Request>& requests) {
    auto stub = rpb::ServerReflection::NewStub(channel_);
    grpc::ClientContext ctx;
    auto stream = stub->ServerReflectionInfo(&ctx);
    std::vector<Response> out;
    for (const Request& r : requests) {
      EXPECT_TRUE(stream->Write(r));
      Response resp;
      EXPECT_TRUE(stream->Read(&resp));
      out.push_back(resp);
    }
    stream->WritesDone();
    const grpc::Status s = stream->Finish();
    EXPECT_TRUE(s.ok()) << s.error_message();
    return out;
  }

  // The v1alpha plugin's answers to the same requests: the v1 messages on the wire of v1alpha.
  std::vector<Response> AskV1alpha(const std::vector<Request>& requests) {
    grpc::TemplatedGenericStub<Request, Response> stub(channel_);
    grpc::CompletionQueue cq;
    grpc::ClientContext ctx;
    auto call = stub.PrepareCall(&ctx, kV1alphaMethod, &cq);
    auto await = [&cq](intptr_t tag) {
      void* got = nullptr;
      bool ok = false;
      EXPECT_TRUE(cq.Next(&got, &ok));
      EXPECT_EQ(reinterpret_cast<intptr_t>(got), tag);
      EXPECT_TRUE(ok) << "step " << tag;
    };
    call->StartCall(reinterpret_cast<void*>(1));
    await(1);
    std::vector<Response> out;
    for (const Request& r : requests) {
      call->Write(r, reinterpret_cast<void*>(2));
      await(2);
      Response resp;
      call->Read(&resp, reinterpret_cast<void*>(3));
      await(3);
      out.push_back(resp);
    }
    call->WritesDone(reinterpret_cast<void*>(4));
    await(4);
    grpc::Status status;
    call->Finish(&status, reinterpret_cast<void*>(5));
    await(5);
    EXPECT_TRUE(status.ok()) << status.error_message();
    cq.Shutdown();
    return out;
  }

  static Request Symbol(const std::string& s) {
    Request r;
    r.set_file_containing_symbol(s);
    return r;
  }
  static Request File(const std::string& f) {
    Request r;
    r.set_file_by_filename(f);
    return r;
  }
  static Request List() {
    Request r;
    r.set_list_services("");
    return r;
  }

  const std::vector<std::string> kNames = {"driftlab.v1.JobService", "driftlab.v1.InfoService",
                                           "grpc.reflection.v1.ServerReflection",
                                           "grpc.reflection.v1alpha.ServerReflection"};
  driftlab::v1::JobService::CallbackService jobs_;
  driftlab::v1::InfoService::CallbackService info_;
  std::unique_ptr<grpc::Service> reflection_;
  std::unique_ptr<grpc::Server> server_;
  std::shared_ptr<grpc::Channel> channel_;
};

std::vector<std::string> FileNames(const Response& r) {
  std::vector<std::string> names;
  for (const std::string& bytes : r.file_descriptor_response().file_descriptor_proto()) {
    google::protobuf::FileDescriptorProto f;
    EXPECT_TRUE(f.ParseFromString(bytes));
    names.push_back(f.name());
  }
  return names;
}

std::vector<std::string> ServiceNames(const Response& r) {
  std::vector<std::string> names;
  for (const auto& s : r.list_services_response().service()) names.push_back(s.name());
  return names;
}

TEST_F(ReflectionV1Test, ListServicesAnswersTheGivenNames) {
  const std::vector<Response> r = AskV1({List()});
  ASSERT_EQ(r[0].message_response_case(), Response::kListServicesResponse);
  EXPECT_EQ(ServiceNames(r[0]), kNames);
  EXPECT_TRUE(r[0].original_request().has_list_services());
}

TEST_F(ReflectionV1Test, FileContainingSymbolGivesTheFileThenItsDependencies) {
  const std::vector<Response> r =
      AskV1({Symbol("driftlab.v1.JobService"), Symbol("driftlab.v1.JobService.CreateJob"),
             Symbol("driftlab.v1.Job"), File("driftlab/v1/driftlab.proto"),
             File("google/protobuf/timestamp.proto")});
  for (size_t i = 0; i < 4; ++i) {
    ASSERT_EQ(r[i].message_response_case(), Response::kFileDescriptorResponse) << i;
    const std::vector<std::string> names = FileNames(r[i]);
    ASSERT_FALSE(names.empty());
    EXPECT_EQ(names[0], "driftlab/v1/driftlab.proto");
    const std::set<std::string> set(names.begin(), names.end());
    EXPECT_EQ(set.size(), names.size()) << "a file sent twice";
    for (const char* dep : {"google/protobuf/timestamp.proto", "google/rpc/status.proto",
                            "google/protobuf/any.proto"}) {
      EXPECT_TRUE(set.count(dep)) << dep << " missing from request " << i;
    }
    EXPECT_EQ(r[i].file_descriptor_response().SerializeAsString(),
              r[0].file_descriptor_response().SerializeAsString());
  }
  EXPECT_EQ(FileNames(r[4]), std::vector<std::string>{"google/protobuf/timestamp.proto"});
}

// What a client does with the answer: build the descriptors from the files alone, in a pool of
// its own, and find the service and its methods as the server's generated pool has them.
TEST_F(ReflectionV1Test, AnswerRebuildsTheServiceInAFreshPool) {
  const Response r = AskV1({Symbol("driftlab.v1.JobService")})[0];
  std::map<std::string, google::protobuf::FileDescriptorProto> files;
  for (const std::string& bytes : r.file_descriptor_response().file_descriptor_proto()) {
    google::protobuf::FileDescriptorProto f;
    ASSERT_TRUE(f.ParseFromString(bytes));
    files[f.name()] = f;
  }
  google::protobuf::DescriptorPool pool;
  std::set<std::string> built;
  // Dependencies first; every import must be among the files sent.
  std::function<void(const std::string&)> build = [&](const std::string& name) {
    if (built.count(name)) return;
    ASSERT_TRUE(files.count(name)) << "import " << name << " was not sent";
    for (const std::string& dep : files[name].dependency()) build(dep);
    ASSERT_NE(pool.BuildFile(files[name]), nullptr) << name;
    built.insert(name);
  };
  for (const auto& [name, f] : files) build(name);
  const google::protobuf::ServiceDescriptor* rebuilt =
      pool.FindServiceByName("driftlab.v1.JobService");
  const google::protobuf::ServiceDescriptor* generated =
      google::protobuf::DescriptorPool::generated_pool()->FindServiceByName(
          "driftlab.v1.JobService");
  ASSERT_NE(rebuilt, nullptr);
  ASSERT_NE(generated, nullptr);
  ASSERT_EQ(rebuilt->method_count(), generated->method_count());
  for (int i = 0; i < generated->method_count(); ++i) {
    EXPECT_EQ(rebuilt->method(i)->full_name(), generated->method(i)->full_name());
    EXPECT_EQ(rebuilt->method(i)->input_type()->full_name(),
              generated->method(i)->input_type()->full_name());
    EXPECT_EQ(rebuilt->method(i)->server_streaming(), generated->method(i)->server_streaming());
  }
  google::protobuf::FileDescriptorProto direct;
  generated->file()->CopyTo(&direct);
  EXPECT_EQ(files["driftlab/v1/driftlab.proto"].SerializeAsString(), direct.SerializeAsString());
}

TEST_F(ReflectionV1Test, UnknownNamesAreNotFoundAndTheStreamGoesOn) {
  Request ext;
  ext.mutable_file_containing_extension()->set_containing_type("driftlab.v1.Job");
  ext.mutable_file_containing_extension()->set_extension_number(1000);
  Request no_type;
  no_type.mutable_file_containing_extension()->set_containing_type("no.such.Type");
  Request numbers;
  numbers.set_all_extension_numbers_of_type("no.such.Type");
  const std::vector<Response> r =
      AskV1({Symbol("driftlab.v1.NoSuchService"), File("no/such.proto"), ext, no_type, numbers,
             Request(), Symbol(std::string(70000, 'x')), Symbol("driftlab.v1.JobService")});
  const std::vector<std::pair<grpc::StatusCode, std::string>> want = {
      {grpc::StatusCode::NOT_FOUND, "'driftlab.v1.NoSuchService'"},
      {grpc::StatusCode::NOT_FOUND, "'no/such.proto'"},
      {grpc::StatusCode::NOT_FOUND, "extension 1000 of 'driftlab.v1.Job'"},
      {grpc::StatusCode::NOT_FOUND, "'no.such.Type'"},
      {grpc::StatusCode::NOT_FOUND, "'no.such.Type'"},
      {grpc::StatusCode::UNIMPLEMENTED, "give one of"},
      {grpc::StatusCode::INVALID_ARGUMENT, "the limit is 65536"},
  };
  for (size_t i = 0; i < want.size(); ++i) {
    ASSERT_EQ(r[i].message_response_case(), Response::kErrorResponse) << i;
    EXPECT_EQ(r[i].error_response().error_code(), want[i].first) << i;
    EXPECT_NE(r[i].error_response().error_message().find(want[i].second), std::string::npos)
        << r[i].error_response().error_message();
    EXPECT_LE(r[i].error_response().error_message().size(), 200u);
  }
  EXPECT_EQ(r[0].original_request().file_containing_symbol(), "driftlab.v1.NoSuchService");
  EXPECT_FALSE(r[6].has_original_request()) << "a 70 KB request echoed back";
  EXPECT_EQ(r[7].message_response_case(), Response::kFileDescriptorResponse);
}

TEST_F(ReflectionV1Test, ExtensionNumbersOfATypeWithoutExtensionsAreEmpty) {
  Request r;
  r.set_all_extension_numbers_of_type("driftlab.v1.Job");
  const Response resp = AskV1({r})[0];
  ASSERT_EQ(resp.message_response_case(), Response::kAllExtensionNumbersResponse);
  EXPECT_EQ(resp.all_extension_numbers_response().base_type_name(), "driftlab.v1.Job");
  EXPECT_EQ(resp.all_extension_numbers_response().extension_number_size(), 0);
}

// The independent reference: the v1alpha plugin of Debian's grpc++_reflection, on the same
// server, answers the same requests with the same files, byte for byte.
TEST_F(ReflectionV1Test, AgreesWithTheV1alphaPlugin) {
  Request numbers;
  numbers.set_all_extension_numbers_of_type("driftlab.v1.Job");
  const std::vector<Request> requests = {Symbol("driftlab.v1.JobService"),
                                         Symbol("driftlab.v1.InfoService.GetServerInfo"),
                                         File("driftlab/v1/driftlab.proto"),
                                         File("google/rpc/status.proto"),
                                         numbers,
                                         Symbol("driftlab.v1.NoSuchService"),
                                         List()};
  const std::vector<Response> v1 = AskV1(requests);
  // One stream per request for v1alpha: gRPC 1.51's v1alpha keeps one response message for the
  // whole stream, so its files pile up from one answer to the next (v1 clears it).
  std::vector<Response> alpha;
  for (const Request& r : requests) alpha.push_back(AskV1alpha({r})[0]);
  ASSERT_EQ(v1.size(), alpha.size());
  for (size_t i = 0; i + 1 < requests.size(); ++i) {
    ASSERT_EQ(v1[i].message_response_case(), alpha[i].message_response_case()) << i;
    EXPECT_EQ(v1[i].file_descriptor_response().SerializeAsString(),
              alpha[i].file_descriptor_response().SerializeAsString())
        << i << ": " << ::testing::PrintToString(FileNames(v1[i])) << " against "
        << ::testing::PrintToString(FileNames(alpha[i]));
    EXPECT_EQ(v1[i].all_extension_numbers_response().SerializeAsString(),
              alpha[i].all_extension_numbers_response().SerializeAsString());
    EXPECT_EQ(v1[i].error_response().error_code(), alpha[i].error_response().error_code());
    EXPECT_EQ(v1[i].original_request().SerializeAsString(),
              alpha[i].original_request().SerializeAsString());
  }
  ASSERT_GE(FileNames(v1[0]).size(), 3u);
  // v1alpha lists what the server registered; so does v1, given the same names.
  std::vector<std::string> a = ServiceNames(alpha.back()), b = ServiceNames(v1.back());
  std::sort(a.begin(), a.end());
  std::sort(b.begin(), b.end());
  EXPECT_EQ(a, b);
}

}  // namespace
}  // namespace driftlab

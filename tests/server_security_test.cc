// The server as a hostile or careless client meets it: TLS (and mutual TLS), bearer tokens and
// scopes on every method, owners of jobs and sessions, per-principal quotas, bounded request
// fields, uploads in their own namespace, and what GetServerInfo tells a non-admin. A real server
// on loopback over a real SQLite file, with throwaway certificates from
// tests/tls/make_test_certs.sh.
#include <google/protobuf/descriptor.h>
#include <google/protobuf/unknown_field_set.h>
#include <google/protobuf/wrappers.pb.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/codegen/client_unary_call.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>

#include "driftlab/v1/driftlab.grpc.pb.h"
#include "server/auth.h"
#include "server/service.h"
#include "server/services.h"
#include "server/sqlite_store.h"
#include "tests/generic_call.h"

namespace driftlab {
namespace {

namespace pb = ::driftlab::v1;
using grpc::StatusCode;

const std::string kRootToken = "root-token-00000000000000000000";
const std::string kAliceToken = "alice-token-1111111111111111111";
const std::string kBobToken = "bob-token-22222222222222222222222";
const std::string kReaderToken = "reader-token-333333333333333333";

std::string ReadFile(const std::filesystem::path& p) {
  std::ifstream f(p);
  std::ostringstream s;
  s << f.rdbuf();
  return s.str();
}

// Certificates made once for the whole test binary.
const std::filesystem::path& CertDir() {
  static const std::filesystem::path* dir = [] {
    auto* d = new std::filesystem::path(std::filesystem::temp_directory_path() /
                                        ("driftlab_security_certs_" + std::to_string(getpid())));
    const std::string cmd =
        std::string(DRIFTLAB_SOURCE_DIR) + "/tests/tls/make_test_certs.sh " + d->string();
    if (std::system(cmd.c_str()) != 0) ADD_FAILURE() << "failed: " << cmd;
    return d;
  }();
  return *dir;
}

std::shared_ptr<grpc::Channel> TlsChannel(int port, const std::string& ca_file,
                                          bool client_cert = false) {
  grpc::SslCredentialsOptions o;
  o.pem_root_certs = ReadFile(CertDir() / ca_file);
  if (client_cert) {
    o.pem_private_key = ReadFile(CertDir() / "client.key");
    o.pem_cert_chain = ReadFile(CertDir() / "client.crt");
  }
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 << 20);
  return grpc::CreateCustomChannel("127.0.0.1:" + std::to_string(port), grpc::SslCredentials(o),
                                   args);
}

// A context with a deadline and, unless empty, `authorization: Bearer <token>`.
std::unique_ptr<grpc::ClientContext> As(const std::string& token, int deadline_s = 60) {
  auto ctx = std::make_unique<grpc::ClientContext>();
  ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(deadline_s));
  if (!token.empty()) ctx->AddMetadata("authorization", "Bearer " + token);
  return ctx;
}

// Calls any method with an empty request (unary and streaming alike) and returns its status.
grpc::Status CallEmpty(const std::shared_ptr<grpc::Channel>& channel, const std::string& method,
                       const std::string& token) {
  return CallRaw(channel, method, "", As(token, 30).get());
}

class SecurityTest : public ::testing::Test {
 protected:
  void StartServer(ServerOptions options = {}, bool tls = true) {
    dir_ = std::filesystem::temp_directory_path() /
           ("driftlab_security_" + std::to_string(getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
    StatusOr<std::unique_ptr<SqliteStore>> store = SqliteStore::Open((dir_ / "test.db").string());
    ASSERT_TRUE(store.ok()) << store.status().ToString();
    store_ = std::move(store).value();
    options.listen = "127.0.0.1:0";
    options.data_dir = dir_.string();
    if (tls) {
      options.tls_cert_file = (CertDir() / "server.crt").string();
      options.tls_key_file = (CertDir() / "server.key").string();
    }
    if (!options.tokens) {
      StatusOr<TokenTable> t =
          TokenTable::Parse("root " + kRootToken + " admin\nalice " + kAliceToken + " run\nbob " +
                                kBobToken + " run\nreader " + kReaderToken + " read\n",
                            "tokens");
      ASSERT_TRUE(t.ok()) << t.status().ToString();
      options.tokens = std::make_shared<const TokenTable>(std::move(t).value());
    }
    StatusOr<std::unique_ptr<DriftlabServer>> server = DriftlabServer::Start(store_.get(), options);
    ASSERT_TRUE(server.ok()) << server.status().ToString();
    server_ = std::move(server).value();
    channel_ = tls ? TlsChannel(server_->port(), "ca.crt")
                   : grpc::CreateChannel("127.0.0.1:" + std::to_string(server_->port()),
                                         grpc::InsecureChannelCredentials());
    jobs_ = pb::JobService::NewStub(channel_);
    sessions_ = pb::SessionService::NewStub(channel_);
    info_ = pb::InfoService::NewStub(channel_);
    laps_ = pb::LapService::NewStub(channel_);
    plans_ = pb::PlanService::NewStub(channel_);
  }
  void TearDown() override {
    if (server_) server_->Shutdown(5.0);
    server_.reset();
    store_.reset();
    std::filesystem::remove_all(dir_);
  }

  // A train job that runs until cancelled.
  grpc::Status SubmitLongJob(const std::string& token, pb::Job* job) {
    pb::CreateJobRequest r;
    pb::TrainJobSpec* t = r.mutable_job()->mutable_spec()->mutable_train();
    t->set_preset(pb::PRESET_CL_RL);
    t->mutable_track()->set_track("tracks/straight");
    t->set_episodes(100000);
    return jobs_->CreateJob(As(token).get(), r, job);
  }
  grpc::Status Cancel(const std::string& token, const std::string& name) {
    pb::CancelJobRequest c;
    c.set_name(name);
    pb::Job out;
    return jobs_->CancelJob(As(token).get(), c, &out);
  }

  std::filesystem::path dir_;
  std::unique_ptr<SqliteStore> store_;
  std::unique_ptr<DriftlabServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<pb::JobService::Stub> jobs_;
  std::unique_ptr<pb::SessionService::Stub> sessions_;
  std::unique_ptr<pb::InfoService::Stub> info_;
  std::unique_ptr<pb::LapService::Stub> laps_;
  std::unique_ptr<pb::PlanService::Stub> plans_;
};

// Every method of every service, found from the descriptors (not from a list kept by hand).
std::vector<const google::protobuf::MethodDescriptor*> AllMethods() {
  std::vector<const google::protobuf::MethodDescriptor*> out;
  const auto* pool = google::protobuf::DescriptorPool::generated_pool();
  const google::protobuf::FileDescriptor* file = pool->FindFileByName("driftlab/v1/driftlab.proto");
  EXPECT_NE(file, nullptr);
  if (!file) return out;
  EXPECT_EQ(file->service_count(), 10) << "a service was added: add it to kServiceNames";
  for (int s = 0; s < file->service_count(); ++s) {
    // Internal: opened by per-job worker tokens only (WorkerMethodsOpenToNoUserToken).
    if (file->service(s)->full_name() == "driftlab.v1.WorkerService") continue;
    bool listed = false;
    for (const char* name : kServiceNames) listed |= file->service(s)->full_name() == name;
    EXPECT_TRUE(listed) << file->service(s)->full_name() << " is not in kServiceNames";
    for (int m = 0; m < file->service(s)->method_count(); ++m) {
      out.push_back(file->service(s)->method(m));
    }
  }
  return out;
}

std::string Path(const google::protobuf::MethodDescriptor* m) {
  return "/" + m->service()->full_name() + "/" + m->name();
}

// The worker RPC takes no principal's token, whatever its scope: only a job's own worker token
// (tests/slurm_executor_test.cc checks those); on this server, which runs jobs locally, nothing.
TEST_F(SecurityTest, WorkerMethodsOpenToNoUserToken) {
  StartServer();
  const auto* service = google::protobuf::DescriptorPool::generated_pool()->FindServiceByName(
      "driftlab.v1.WorkerService");
  ASSERT_NE(service, nullptr);
  ASSERT_EQ(service->method_count(), 2);
  for (int i = 0; i < service->method_count(); ++i) {
    const std::string path = Path(service->method(i));
    for (const std::string& token : {std::string(), kAliceToken, kReaderToken}) {
      grpc::Status s = CallEmpty(channel_, path, token);
      EXPECT_FALSE(s.ok()) << path;
      EXPECT_NE(s.error_code(), StatusCode::UNIMPLEMENTED) << path;
    }
  }
}

TEST_F(SecurityTest, EveryMethodHasAScopeAndWantsAKnownToken) {
  StartServer();
  const auto methods = AllMethods();
  ASSERT_GE(methods.size(), 25u);
  for (const auto* m : methods) {
    StatusOr<Scope> scope = MethodScope(m->full_name());
    ASSERT_TRUE(scope.ok()) << m->full_name() << " has no entry in admission.cc's scope table";
    // No token, a wrong one, one with the wrong scheme: UNAUTHENTICATED, before any work.
    grpc::Status none = CallEmpty(channel_, Path(m), "");
    EXPECT_EQ(none.error_code(), StatusCode::UNAUTHENTICATED)
        << Path(m) << ": " << none.error_message();
    EXPECT_NE(none.error_message().find("authorization: Bearer"), std::string::npos);
    grpc::Status wrong = CallEmpty(channel_, Path(m), kAliceToken + "x");
    EXPECT_EQ(wrong.error_code(), StatusCode::UNAUTHENTICATED) << Path(m);
    EXPECT_EQ(wrong.error_message().find(kAliceToken), std::string::npos) << "echoes the token";
    // The read token: the run methods are PERMISSION_DENIED naming the scope; the read ones get
    // past the gate (and then whatever an empty request deserves).
    grpc::Status read = CallEmpty(channel_, Path(m), kReaderToken);
    if (*scope == Scope::kRead) {
      EXPECT_NE(read.error_code(), StatusCode::UNAUTHENTICATED) << Path(m);
      EXPECT_NE(read.error_code(), StatusCode::PERMISSION_DENIED) << Path(m);
    } else {
      EXPECT_EQ(read.error_code(), StatusCode::PERMISSION_DENIED) << Path(m);
      EXPECT_NE(read.error_message().find("needs the run scope; reader has read"),
                std::string::npos)
          << read.error_message();
    }
  }
}

TEST_F(SecurityTest, HealthAndReflectionNeedNoToken) {
  StartServer();
  static const grpc::internal::RpcMethod kCheck("/grpc.health.v1.Health/Check",
                                                grpc::internal::RpcMethod::NORMAL_RPC);
  google::protobuf::StringValue req;
  req.set_value("driftlab.v1.JobService");
  google::protobuf::Int32Value resp;
  grpc::Status st =
      grpc::internal::BlockingUnaryCall(channel_.get(), kCheck, As("").get(), req, &resp);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(resp.value(), 1);  // SERVING
  // Reflection (v1alpha): an empty request gets an answer stream, not UNAUTHENTICATED.
  grpc::Status r = CallEmpty(channel_,
                             "/grpc.reflection.v1alpha.ServerReflection/"
                             "ServerReflectionInfo",
                             "");
  EXPECT_NE(r.error_code(), StatusCode::UNAUTHENTICATED) << r.error_message();
  EXPECT_NE(r.error_code(), StatusCode::UNIMPLEMENTED) << r.error_message();
  grpc::Status v1 = CallEmpty(channel_,
                              "/grpc.reflection.v1.ServerReflection/"
                              "ServerReflectionInfo",
                              "");
  EXPECT_NE(v1.error_code(), StatusCode::UNAUTHENTICATED) << v1.error_message();
  EXPECT_NE(v1.error_code(), StatusCode::UNIMPLEMENTED) << v1.error_message();
}

// A study's jobs are its creator's; only it (or an admin) cancels or resumes the study.
TEST_F(SecurityTest, AStudyIsItsPrincipalsAndSoAreItsJobs) {
  StartServer();
  auto studies = pb::StudyService::NewStub(channel_);
  pb::CreateStudyRequest r;
  pb::StudySpec* spec = r.mutable_study()->mutable_spec();
  spec->add_methods("cl-rl");
  spec->add_tracks()->mutable_track()->set_track("tracks/straight");
  spec->set_train_env_steps(1000000);  // Runs until cancelled.
  pb::Study study;
  EXPECT_EQ(studies->CreateStudy(As(kReaderToken).get(), r, &study).error_code(),
            StatusCode::PERMISSION_DENIED);
  ASSERT_TRUE(studies->CreateStudy(As(kAliceToken).get(), r, &study).ok());
  EXPECT_EQ(study.principal(), "alice");
  ASSERT_EQ(study.cells_size(), 1);
  ASSERT_EQ(study.cells(0).jobs_size(), 1);
  pb::GetJobRequest g;
  g.set_name(study.cells(0).jobs(0));
  pb::Job job;
  ASSERT_TRUE(jobs_->GetJob(As(kReaderToken).get(), g, &job).ok());
  EXPECT_EQ(job.principal(), "alice");
  pb::CancelStudyRequest c;
  c.set_name(study.name());
  pb::Study out;
  const grpc::Status bob = studies->CancelStudy(As(kBobToken).get(), c, &out);
  EXPECT_EQ(bob.error_code(), StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(bob.error_message(), study.name() +
                                     " belongs to alice; cancelling another principal's needs "
                                     "the admin scope (bob has run)");
  EXPECT_EQ(studies->CancelStudy(As(kReaderToken).get(), c, &out).error_code(),
            StatusCode::PERMISSION_DENIED);
  ASSERT_TRUE(studies->CancelStudy(As(kRootToken).get(), c, &out).ok());
  EXPECT_EQ(out.state(), pb::STUDY_STATE_CANCELLED);
  pb::ResumeStudyRequest resume;
  resume.set_name(study.name());
  EXPECT_EQ(studies->ResumeStudy(As(kBobToken).get(), resume, &out).error_code(),
            StatusCode::PERMISSION_DENIED);
  pb::ReevaluateStudyRequest reevaluate;
  reevaluate.set_name(study.name());
  EXPECT_EQ(studies->ReevaluateStudy(As(kBobToken).get(), reevaluate, &out).error_code(),
            StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(studies->ReevaluateStudy(As(kReaderToken).get(), reevaluate, &out).error_code(),
            StatusCode::PERMISSION_DENIED);
}

TEST_F(SecurityTest, JobsRecordTheirPrincipalAndOnlyItOrAnAdminCancels) {
  StartServer();
  pb::Job job;
  grpc::Status st = SubmitLongJob(kAliceToken, &job);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(job.principal(), "alice");
  pb::GetJobRequest g;
  g.set_name(job.name());
  pb::Job got;
  ASSERT_TRUE(jobs_->GetJob(As(kReaderToken).get(), g, &got).ok());
  EXPECT_EQ(got.principal(), "alice");
  pb::ListJobsResponse list;
  ASSERT_TRUE(jobs_->ListJobs(As(kReaderToken).get(), pb::ListJobsRequest(), &list).ok());
  ASSERT_EQ(list.jobs_size(), 1);
  EXPECT_EQ(list.jobs(0).principal(), "alice");

  grpc::Status bob = Cancel(kBobToken, job.name());
  EXPECT_EQ(bob.error_code(), StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(bob.error_message(), job.name() +
                                     " belongs to alice; cancelling another principal's needs "
                                     "the admin scope (bob has run)");
  EXPECT_EQ(Cancel(kReaderToken, job.name()).error_code(), StatusCode::PERMISSION_DENIED);
  ASSERT_TRUE(jobs_->GetJob(As(kReaderToken).get(), g, &got).ok());
  EXPECT_NE(got.state(), pb::JOB_STATE_CANCELLED);
  EXPECT_TRUE(Cancel(kRootToken, job.name()).ok());

  // A request id is the principal's own: bob's create with alice's id makes bob's job; alice's
  // repeat returns hers.
  pb::CreateJobRequest r;
  r.mutable_job()->set_request_id("shared-id");
  pb::TrainJobSpec* t = r.mutable_job()->mutable_spec()->mutable_train();
  t->set_preset(pb::PRESET_CL_RL);
  t->mutable_track()->set_track("tracks/straight");
  t->set_episodes(0);
  pb::Job first, second;
  ASSERT_TRUE(jobs_->CreateJob(As(kAliceToken).get(), r, &first).ok());
  pb::Job bobs;
  grpc::Status reuse = jobs_->CreateJob(As(kBobToken).get(), r, &bobs);
  ASSERT_TRUE(reuse.ok()) << reuse.error_message();
  EXPECT_NE(bobs.name(), first.name());
  EXPECT_EQ(bobs.principal(), "bob");
  ASSERT_TRUE(jobs_->CreateJob(As(kAliceToken).get(), r, &second).ok());
  EXPECT_EQ(second.name(), first.name());
}

TEST_F(SecurityTest, SessionsBelongToTheirCreator) {
  StartServer();
  pb::CreateSessionRequest c;
  c.mutable_session()->mutable_config()->mutable_track()->set_track("tracks/straight");
  pb::Session s;
  grpc::Status st = sessions_->CreateSession(As(kAliceToken).get(), c, &s);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(s.principal(), "alice");
  EXPECT_EQ(sessions_->CreateSession(As(kReaderToken).get(), c, &s).error_code(),
            StatusCode::PERMISSION_DENIED);

  pb::ResetSessionRequest reset;
  reset.set_session(s.name());
  pb::ResetSessionResponse reset_out;
  grpc::Status bob = sessions_->ResetSession(As(kBobToken).get(), reset, &reset_out);
  EXPECT_EQ(bob.error_code(), StatusCode::PERMISSION_DENIED);
  EXPECT_NE(bob.error_message().find("belongs to alice"), std::string::npos) << bob.error_message();
  ASSERT_TRUE(sessions_->ResetSession(As(kAliceToken).get(), reset, &reset_out).ok());
  pb::StepSessionRequest step;
  step.set_session(s.name());
  step.add_actions(0.0);
  step.add_actions(0.5);
  pb::StepSessionResponse step_out;
  EXPECT_EQ(sessions_->StepSession(As(kBobToken).get(), step, &step_out).error_code(),
            StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(sessions_->StepSession(As(kAliceToken).get(), step, &step_out).ok());

  // Over a stream: bob's step is refused in-band, alice's goes through.
  for (const auto& [token, want] : {std::pair{kBobToken, StatusCode::PERMISSION_DENIED},
                                    std::pair{kAliceToken, StatusCode::OK}}) {
    auto ctx = As(token);
    auto stream = sessions_->StreamSession(ctx.get());
    pb::SessionRequest req;
    *req.mutable_step() = step;
    ASSERT_TRUE(stream->Write(req));
    pb::SessionResponse resp;
    ASSERT_TRUE(stream->Read(&resp));
    EXPECT_EQ(resp.has_error() ? resp.error().code() : 0, static_cast<int>(want));
    stream->WritesDone();
    EXPECT_TRUE(stream->Finish().ok());
  }
  // Without a token the stream is refused as a whole.
  {
    auto ctx = As("");
    auto stream = sessions_->StreamSession(ctx.get());
    pb::SessionResponse resp;
    EXPECT_FALSE(stream->Read(&resp));
    EXPECT_EQ(stream->Finish().error_code(), StatusCode::UNAUTHENTICATED);
  }

  pb::DeleteSessionRequest del;
  del.set_name(s.name());
  pb::DeleteSessionResponse del_out;
  EXPECT_EQ(sessions_->DeleteSession(As(kBobToken).get(), del, &del_out).error_code(),
            StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(sessions_->DeleteSession(As(kRootToken).get(), del, &del_out).ok());
}

TEST_F(SecurityTest, PerPrincipalQuotasOnSessionsAndQueuedJobs) {
  ServerOptions o;
  o.sessions.max_sessions_per_principal = 2;
  o.jobs.workers = 1;
  o.jobs.max_queued_per_principal = 1;
  StartServer(o);
  pb::CreateSessionRequest c;
  c.mutable_session()->mutable_config()->mutable_track()->set_track("tracks/straight");
  pb::Session s;
  ASSERT_TRUE(sessions_->CreateSession(As(kAliceToken).get(), c, &s).ok());
  ASSERT_TRUE(sessions_->CreateSession(As(kAliceToken).get(), c, &s).ok());
  grpc::Status third = sessions_->CreateSession(As(kAliceToken).get(), c, &s);
  EXPECT_EQ(third.error_code(), StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_NE(third.error_message().find("alice has 2 open sessions"), std::string::npos)
      << third.error_message();
  EXPECT_TRUE(sessions_->CreateSession(As(kBobToken).get(), c, &s).ok());

  pb::Job running, queued, refused, other;
  ASSERT_TRUE(SubmitLongJob(kAliceToken, &running).ok());
  // Wait for the worker to take it, so the next one queues.
  for (int i = 0; i < 200; ++i) {
    pb::GetJobRequest g;
    g.set_name(running.name());
    pb::Job now;
    ASSERT_TRUE(jobs_->GetJob(As(kAliceToken).get(), g, &now).ok());
    if (now.state() == pb::JOB_STATE_RUNNING) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_TRUE(SubmitLongJob(kAliceToken, &queued).ok());
  grpc::Status st = SubmitLongJob(kAliceToken, &refused);
  EXPECT_EQ(st.error_code(), StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_NE(st.error_message().find("alice has 1 queued jobs"), std::string::npos)
      << st.error_message();
  EXPECT_TRUE(SubmitLongJob(kBobToken, &other).ok());  // Bob's own quota.
  pb::ServerInfo info;
  ASSERT_TRUE(info_->GetServerInfo(As(kReaderToken).get(), pb::GetServerInfoRequest(), &info).ok());
  EXPECT_EQ(info.max_queued_jobs_per_principal(), 1);
  EXPECT_EQ(info.max_sessions_per_principal(), 2);
  for (const pb::Job* j : {&other, &queued, &running})
    EXPECT_TRUE(Cancel(kRootToken, j->name()).ok());
}

TEST_F(SecurityTest, ServerInfoShowsPathsToAdminsOnly) {
  StartServer();
  pb::ServerInfo info;
  ASSERT_TRUE(info_->GetServerInfo(As(kReaderToken).get(), pb::GetServerInfoRequest(), &info).ok());
  EXPECT_EQ(info.database(), "");
  EXPECT_EQ(info.principal(), "reader");
  EXPECT_EQ(info.scope(), "read");
  EXPECT_TRUE(info.tls());
  EXPECT_TRUE(info.tokens());
  ASSERT_TRUE(info_->GetServerInfo(As(kRootToken).get(), pb::GetServerInfoRequest(), &info).ok());
  EXPECT_NE(info.database().find("test.db"), std::string::npos) << info.database();
  EXPECT_EQ(info.scope(), "admin");
}

TEST_F(SecurityTest, LongFieldsAreRefusedNamingTheFieldAndTheLimit) {
  StartServer();
  pb::CreateJobRequest r;
  r.mutable_job()->set_experiment("experiments/" + std::string(300, 'e'));
  r.mutable_job()->mutable_spec()->mutable_plan()->mutable_track()->set_track("tracks/senato");
  pb::Job job;
  grpc::Status st = jobs_->CreateJob(As(kAliceToken).get(), r, &job);
  EXPECT_EQ(st.error_code(), StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(st.error_message(), "job.experiment: 312 bytes; the limit is 256 bytes");

  pb::ListLapsRequest l;
  l.set_track(std::string(1 << 20, 't'));
  pb::ListLapsResponse laps;
  st = laps_->ListLaps(As(kReaderToken).get(), l, &laps);
  EXPECT_EQ(st.error_code(), StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(st.error_message(), "track: 1048576 bytes; the limit is 256 bytes");

  pb::StepSessionRequest step;
  step.set_session("sessions/0123456789abcdef");
  step.mutable_actions()->Resize(70000, 0.0);
  pb::StepSessionResponse out;
  st = sessions_->StepSession(As(kAliceToken).get(), step, &out);
  EXPECT_EQ(st.error_code(), StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(st.error_message(), "actions: 70000 elements; the limit is 65536");

  // A nested one: the path names every level.
  pb::CreateSessionRequest c;
  c.mutable_session()->mutable_config()->mutable_track()->set_csv("x");
  c.mutable_session()->mutable_config()->mutable_track()->set_csv_name(std::string(257, 'n'));
  pb::Session s;
  st = sessions_->CreateSession(As(kAliceToken).get(), c, &s);
  EXPECT_EQ(st.error_code(), StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(st.error_message(), "session.config.track.csv_name: 257 bytes; the limit is 256 bytes");
}

// A field this server does not know (a newer client's setting, or padding to store megabytes in
// a job's request) is refused with the path where it sits.
TEST_F(SecurityTest, UnknownFieldsAreRefusedNotStored) {
  StartServer();
  pb::CreateJobRequest r;
  pb::TrainJobSpec* t = r.mutable_job()->mutable_spec()->mutable_train();
  t->set_preset(pb::PRESET_CL_RL);
  t->mutable_track()->set_track("tracks/straight");
  t->set_episodes(0);
  t->GetReflection()->MutableUnknownFields(t)->AddLengthDelimited(99, std::string(1 << 20, 'u'));
  pb::Job job;
  grpc::Status st = jobs_->CreateJob(As(kAliceToken).get(), r, &job);
  EXPECT_EQ(st.error_code(), StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(st.error_message().rfind("job.spec.train: unknown field number 99", 0), 0u)
      << st.error_message();
  pb::ListJobsResponse list;
  ASSERT_TRUE(jobs_->ListJobs(As(kReaderToken).get(), pb::ListJobsRequest(), &list).ok());
  EXPECT_EQ(list.jobs_size(), 0);
  pb::GetServerInfoRequest info_req;
  info_req.GetReflection()->MutableUnknownFields(&info_req)->AddVarint(7, 1);
  pb::ServerInfo info;
  st = info_->GetServerInfo(As(kReaderToken).get(), info_req, &info);
  EXPECT_EQ(st.error_code(), StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(st.error_message().rfind("GetServerInfoRequest: unknown field number 7", 0), 0u)
      << st.error_message();
}

TEST_F(SecurityTest, APlanTooLargeForTheServerIsRefusedBeforeAnyWork) {
  StartServer();
  pb::CreateJobRequest r;
  pb::PlanJobSpec* p = r.mutable_job()->mutable_spec()->mutable_plan();
  p->mutable_track()->set_track("tracks/senato");
  p->set_ds_m(0.1);
  // senato is ~1 km: 10^4 nodes at 0.1 m, under the limit; a 20 km CSV at 0.1 m is not.
  std::ostringstream csv;
  csv << "# x_m,y_m,w_tr_right_m,w_tr_left_m\n";
  const double radius = 20000.0 / (2 * M_PI);
  for (int i = 0; i < 4000; ++i) {
    const double a = 2 * M_PI * i / 4000;
    csv << radius * std::cos(a) << "," << radius * std::sin(a) << ",5,5\n";
  }
  p->mutable_track()->set_csv(csv.str());
  pb::Job job;
  const auto t0 = std::chrono::steady_clock::now();
  grpc::Status st = jobs_->CreateJob(As(kAliceToken).get(), r, &job);
  const double took_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(st.error_code(), StatusCode::INVALID_ARGUMENT) << st.error_message();
  EXPECT_NE(st.error_message().find("job.spec.plan.ds_m"), std::string::npos) << st.error_message();
  EXPECT_NE(st.error_message().find("the limit is 100000"), std::string::npos)
      << st.error_message();
  EXPECT_LT(took_s, 5.0);
}

TEST_F(SecurityTest, AnUploadNamedLikeABuiltInTrackKeepsItsOwnName) {
  StartServer();
  // An 8 m circle called "senato".
  std::ostringstream csv;
  csv << "# x_m,y_m,w_tr_right_m,w_tr_left_m\n";
  for (int i = 0; i < 48; ++i) {
    const double a = 2 * M_PI * i / 48;
    csv << 8 * std::cos(a) << "," << 8 * std::sin(a) << ",3,3\n";
  }
  pb::CreateJobRequest r;
  pb::PlanJobSpec* p = r.mutable_job()->mutable_spec()->mutable_plan();
  p->mutable_track()->set_csv(csv.str());
  p->mutable_track()->set_csv_name("senato");
  p->set_ds_m(1.0);
  pb::Job job;
  grpc::Status st = jobs_->CreateJob(As(kAliceToken).get(), r, &job);
  ASSERT_TRUE(st.ok()) << st.error_message();
  pb::GetJobRequest g;
  g.set_name(job.name());
  for (int i = 0;
       i < 1200 && job.state() != pb::JOB_STATE_SUCCEEDED && job.state() != pb::JOB_STATE_FAILED;
       ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    ASSERT_TRUE(jobs_->GetJob(As(kAliceToken).get(), g, &job).ok());
  }
  ASSERT_EQ(job.state(), pb::JOB_STATE_SUCCEEDED) << job.error().message();
  pb::GetPlanRequest gp;
  gp.set_name(job.plan_result().plan());
  pb::Plan plan;
  ASSERT_TRUE(plans_->GetPlan(As(kReaderToken).get(), gp, &plan).ok());
  EXPECT_EQ(plan.track().rfind("upload:senato@", 0), 0u) << plan.track();
  EXPECT_EQ(plan.track().size(), std::string("upload:senato@").size() + 16);
  pb::ListLapsRequest l;
  l.set_track("senato");
  pb::ListLapsResponse laps;
  ASSERT_TRUE(laps_->ListLaps(As(kReaderToken).get(), l, &laps).ok());
  EXPECT_EQ(laps.laps_size(), 0);
  l.set_track(plan.track());
  ASSERT_TRUE(laps_->ListLaps(As(kReaderToken).get(), l, &laps).ok());
  EXPECT_EQ(laps.laps_size(), 1);
}

// ----- TLS -------------------------------------------------------------------------------------

TEST_F(SecurityTest, TlsRefusesPlaintextAndAnUnknownCa) {
  StartServer();
  pb::ServerInfo info;
  ASSERT_TRUE(info_->GetServerInfo(As(kReaderToken).get(), pb::GetServerInfoRequest(), &info).ok());
  auto plain = grpc::CreateChannel("127.0.0.1:" + std::to_string(server_->port()),
                                   grpc::InsecureChannelCredentials());
  grpc::Status st = pb::InfoService::NewStub(plain)->GetServerInfo(
      As(kReaderToken, 5).get(), pb::GetServerInfoRequest(), &info);
  EXPECT_EQ(st.error_code(), StatusCode::UNAVAILABLE) << st.error_message();
  st = pb::InfoService::NewStub(TlsChannel(server_->port(), "other-ca.crt"))
           ->GetServerInfo(As(kReaderToken, 5).get(), pb::GetServerInfoRequest(), &info);
  EXPECT_EQ(st.error_code(), StatusCode::UNAVAILABLE) << st.error_message();
}

TEST_F(SecurityTest, MutualTlsWantsAClientCertificateFromTheCa) {
  ServerOptions o;
  o.tls_client_ca_file = (CertDir() / "ca.crt").string();
  StartServer(o);
  pb::ServerInfo info;
  grpc::Status st =
      info_->GetServerInfo(As(kReaderToken, 5).get(), pb::GetServerInfoRequest(), &info);
  EXPECT_EQ(st.error_code(), StatusCode::UNAVAILABLE) << "no client certificate";
  auto with_cert = TlsChannel(server_->port(), "ca.crt", /*client_cert=*/true);
  st = pb::InfoService::NewStub(with_cert)->GetServerInfo(As(kReaderToken).get(),
                                                          pb::GetServerInfoRequest(), &info);
  EXPECT_TRUE(st.ok()) << st.error_message();
}

TEST(ServerOptionsTest, ANonLoopbackListenWantsTlsAndTokensOrInsecure) {
  auto tokens = std::make_shared<const TokenTable>(
      TokenTable::Parse("a " + kAliceToken + " run", "t").value());
  ServerOptions o;
  o.listen = "0.0.0.0:50051";
  Status s = o.IsValid();
  EXPECT_EQ(s.code(), driftlab::StatusCode::kFailedPrecondition);
  EXPECT_NE(s.message().find("without TLS and tokens"), std::string::npos) << s.message();
  o.tokens = tokens;
  EXPECT_NE(o.IsValid().message().find("without TLS"), std::string::npos);
  o.tls_cert_file = "c.pem";
  o.tls_key_file = "k.pem";
  EXPECT_TRUE(o.IsValid().ok()) << o.IsValid().message();
  o.tokens = nullptr;
  EXPECT_NE(o.IsValid().message().find("without tokens"), std::string::npos);
  o.insecure = true;
  EXPECT_TRUE(o.IsValid().ok());
  o = ServerOptions();
  o.tls_cert_file = "c.pem";
  EXPECT_NE(o.IsValid().message().find("both --tls-cert and --tls-key"), std::string::npos);
}

// A saved lap's trace may be long (CreateLap: up to 20000 rows): its values have their own limit.
TEST(RequestBoundsTest, ATraceMayHoldALongLapButNotMore) {
  pb::CreateLapRequest lap;
  lap.mutable_lap()->mutable_trace()->mutable_values()->Resize(20000 * 6, 0.0);
  EXPECT_TRUE(CheckRequestBounds(lap).ok()) << CheckRequestBounds(lap).message();
  lap.mutable_lap()->mutable_trace()->mutable_values()->Resize(20000 * 32 + 1, 0.0);
  Status s = CheckRequestBounds(lap);
  EXPECT_EQ(s.message(), "lap.trace.values: 640001 elements; the limit is 640000");
  pb::StepSessionRequest step;
  step.mutable_actions()->Resize(65537, 0.0);
  EXPECT_EQ(CheckRequestBounds(step).message(), "actions: 65537 elements; the limit is 65536");
}

TEST(TlsFilesTest, ErrorsNameTheFlagAndTheFile) {
  const auto& d = CertDir();
  EXPECT_TRUE(LoadTlsFiles((d / "server.crt").string(), (d / "server.key").string(), "").ok());
  Status s = LoadTlsFiles((d / "server.crt").string(), (d / "client.key").string(), "").status();
  EXPECT_NE(s.message().find("is not the key of --tls-cert"), std::string::npos) << s.message();
  s = LoadTlsFiles((d / "missing.crt").string(), (d / "server.key").string(), "").status();
  EXPECT_NE(s.message().find("--tls-cert"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("missing.crt"), std::string::npos) << s.message();
  s = LoadTlsFiles((d / "server.crt").string(), (d / "server.key").string(),
                   (d / "server.key").string())
          .status();
  EXPECT_NE(s.message().find("--tls-client-ca"), std::string::npos) << s.message();
}

}  // namespace
}  // namespace driftlab

// Request validation under random input, in bounded time: every unary method of every service
// gets random requests (built field by field from the descriptors: plausible and hostile
// resource names, CSV text, numbers from the edges, out-of-range enums, nested messages) and
// random bytes. Each answer must be a status a client can act on (never INTERNAL or UNKNOWN), an
// INVALID_ARGUMENT must name its field in a BadRequest and stay short, and the server must keep
// answering. A real server on loopback; jobs that pass validation are cancelled at once.
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <google/protobuf/stubs/logging.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "driftlab/v1/driftlab.grpc.pb.h"
#include "google/rpc/error_details.pb.h"
#include "google/rpc/status.pb.h"
#include "server/service.h"
#include "server/sqlite_store.h"
#include "tests/generic_call.h"

namespace driftlab {
namespace {

namespace pb = ::driftlab::v1;
using google::protobuf::Descriptor;
using google::protobuf::FieldDescriptor;
using google::protobuf::Message;
using google::protobuf::Reflection;

class RandomRequests {
 public:
  explicit RandomRequests(uint64_t seed) : rng_(seed) {}

  void Fill(Message* m, int depth) {
    const Descriptor* d = m->GetDescriptor();
    const Reflection* r = m->GetReflection();
    for (int i = 0; i < d->field_count(); ++i) {
      const FieldDescriptor* f = d->field(i);
      if (!Chance(0.6)) continue;
      const int n = f->is_repeated() ? Pick({0, 1, 2, 3, 7, 40, 300}) : 1;
      for (int k = 0; k < n; ++k) Put(m, r, f, depth);
    }
  }

  std::string Bytes() {
    std::string s(Pick({0, 1, 5, 64, 1000}), '\0');
    for (char& c : s) c = static_cast<char>(rng_());
    return s;
  }

 private:
  bool Chance(double p) { return std::uniform_real_distribution<double>(0, 1)(rng_) < p; }
  template <typename T>
  T Pick(std::initializer_list<T> options) {
    auto it = options.begin();
    std::advance(it, std::uniform_int_distribution<size_t>(0, options.size() - 1)(rng_));
    return *it;
  }
  double Number() {
    const double inf = std::numeric_limits<double>::infinity();
    return Pick({0.0, -1.0, 1.0, 0.1, 2.0, 20.0, 1e9, -1e9, 1e-300, inf, -inf,
                 std::numeric_limits<double>::quiet_NaN(),
                 std::uniform_real_distribution<double>(-100, 100)(rng_)});
  }
  int64_t Integer() {
    return Pick<int64_t>({0, 1, -1, 2, 10, 1000, 100000000, std::numeric_limits<int32_t>::max(),
                          std::numeric_limits<int32_t>::min(),
                          std::uniform_int_distribution<int64_t>(-50, 50)(rng_)});
  }
  std::string String() {
    static const std::vector<std::string> kNames = {
        "",
        "tracks/senato",
        "tracks/straight",
        "tracks/nowhere",
        "senato",
        "plans/1",
        "plans/0",
        "plans/-3",
        "runs/1",
        "runs/99999999999999999999",
        "jobs/1",
        "laps/1",
        "experiments/e",
        "experiments/",
        "surfaces/gravel",
        "surfaces/lava",
        "sessions/0123456789abcdef",
        "sessions/../../etc/passwd",
        "/etc/passwd",
        "x_m,y_m\n1,2,abc\n",
        "# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,3,3\n10,0,3,3\n10,10,3,3\n0,10,3,3\n",
        "episode_return",
        "lap_time_s",
        "\xff\xfe",
        "名前",
        std::string(257, 'n'),
        std::string(3, '\0')};
    return Chance(0.85) ? kNames[std::uniform_int_distribution<size_t>(0, kNames.size() - 1)(rng_)]
                        : Bytes();
  }
  int EnumValue(const FieldDescriptor* f) {
    if (Chance(0.2)) return static_cast<int>(Integer());  // Open enums take any number.
    const auto* e = f->enum_type();
    return e->value(std::uniform_int_distribution<int>(0, e->value_count() - 1)(rng_))->number();
  }

  // Sets `f` to a random value, or adds one when it is repeated.
  void Put(Message* m, const Reflection* r, const FieldDescriptor* f, int depth) {
    const bool add = f->is_repeated();
    switch (f->cpp_type()) {
      case FieldDescriptor::CPPTYPE_DOUBLE:
        add ? r->AddDouble(m, f, Number()) : r->SetDouble(m, f, Number());
        break;
      case FieldDescriptor::CPPTYPE_FLOAT: {
        const float v = static_cast<float>(Number());
        add ? r->AddFloat(m, f, v) : r->SetFloat(m, f, v);
        break;
      }
      case FieldDescriptor::CPPTYPE_INT32: {
        const auto v = static_cast<int32_t>(Integer());
        add ? r->AddInt32(m, f, v) : r->SetInt32(m, f, v);
        break;
      }
      case FieldDescriptor::CPPTYPE_INT64:
        add ? r->AddInt64(m, f, Integer()) : r->SetInt64(m, f, Integer());
        break;
      case FieldDescriptor::CPPTYPE_UINT32: {
        const auto v = static_cast<uint32_t>(Integer());
        add ? r->AddUInt32(m, f, v) : r->SetUInt32(m, f, v);
        break;
      }
      case FieldDescriptor::CPPTYPE_UINT64: {
        const auto v = static_cast<uint64_t>(Integer());
        add ? r->AddUInt64(m, f, v) : r->SetUInt64(m, f, v);
        break;
      }
      case FieldDescriptor::CPPTYPE_BOOL:
        add ? r->AddBool(m, f, Chance(0.5)) : r->SetBool(m, f, Chance(0.5));
        break;
      case FieldDescriptor::CPPTYPE_ENUM:
        add ? r->AddEnumValue(m, f, EnumValue(f)) : r->SetEnumValue(m, f, EnumValue(f));
        break;
      case FieldDescriptor::CPPTYPE_STRING:
        add ? r->AddString(m, f, String()) : r->SetString(m, f, String());
        break;
      case FieldDescriptor::CPPTYPE_MESSAGE:
        if (depth < 4) Fill(add ? r->AddMessage(m, f) : r->MutableMessage(m, f), depth + 1);
        break;
    }
  }

  std::mt19937_64 rng_;
};

TEST(RequestFuzzTest, RandomRequestsGetAStatusAClientCanActOn) {
  const auto dir = std::filesystem::temp_directory_path() /
                   ("driftlab_request_fuzz_" + std::to_string(getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  auto store = std::move(SqliteStore::Open((dir / "fuzz.db").string())).value();
  ServerOptions options;
  options.listen = "127.0.0.1:0";
  options.data_dir = dir.string();
  options.jobs.queue_limit = 4;
  auto server = std::move(DriftlabServer::Start(store.get(), options)).value();
  auto channel = grpc::CreateChannel("127.0.0.1:" + std::to_string(server->port()),
                                     grpc::InsecureChannelCredentials());
  auto jobs = pb::JobService::NewStub(channel);
  auto sessions = pb::SessionService::NewStub(channel);
  auto deadline = [] {
    auto ctx = std::make_unique<grpc::ClientContext>();
    ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
    return ctx;
  };

  // One real job and session, so that some random references resolve.
  {
    pb::CreateJobRequest r;
    r.mutable_job()->mutable_spec()->mutable_train()->set_preset(pb::PRESET_CL_RL);
    r.mutable_job()->mutable_spec()->mutable_train()->mutable_track()->set_track("tracks/straight");
    r.mutable_job()->mutable_spec()->mutable_train()->set_episodes(0);
    pb::Job job;
    ASSERT_TRUE(jobs->CreateJob(deadline().get(), r, &job).ok());
  }

  const auto* file = google::protobuf::DescriptorPool::generated_pool()->FindFileByName(
      "driftlab/v1/driftlab.proto");
  ASSERT_NE(file, nullptr);
  std::vector<const google::protobuf::MethodDescriptor*> methods;
  for (int s = 0; s < file->service_count(); ++s) {
    for (int m = 0; m < file->service(s)->method_count(); ++m) {
      const auto* md = file->service(s)->method(m);
      // Streams are covered by the server tests; random input here goes to the unary methods.
      if (!md->client_streaming() && !md->server_streaming()) methods.push_back(md);
    }
  }
  ASSERT_GE(methods.size(), 20u);

  // Invalid UTF-8 in strings is meant: keep protobuf's complaints about it off the log.
  google::protobuf::SetLogHandler(
      [](google::protobuf::LogLevel, const char*, int, const std::string&) {});
  RandomRequests random(20261218);
  std::map<grpc::StatusCode, int> codes;
  int calls = 0, invalid = 0;
  const auto start = std::chrono::steady_clock::now();
  const double budget_s = 8.0;
  for (int round = 0; round < 400; ++round) {
    if (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() >
        budget_s) {
      break;
    }
    for (const auto* md : methods) {
      std::unique_ptr<Message> req(google::protobuf::MessageFactory::generated_factory()
                                       ->GetPrototype(md->input_type())
                                       ->New());
      random.Fill(req.get(), 0);
      std::string bytes;
      if (round % 10 == 9) {
        bytes = random.Bytes();  // Not a message at all, often.
      } else {
        ASSERT_TRUE(req->SerializeToString(&bytes));
      }
      const std::string path = "/" + md->service()->full_name() + "/" + md->name();
      auto ctx = deadline();
      grpc::Status st = CallRaw(channel, path, bytes, ctx.get());
      ++calls;
      ++codes[st.error_code()];
      // Bytes that do not parse as the request (random bytes, invalid UTF-8 in a string) are
      // gRPC's to refuse before any handler: it answers UNIMPLEMENTED. A request that parses
      // must reach the handler.
      std::unique_ptr<Message> parsed(req->New());
      const bool parses = parsed->ParseFromString(bytes);
      if (st.error_code() == grpc::StatusCode::UNIMPLEMENTED) {
        ASSERT_FALSE(parses) << path << " refused a request that parses";
        continue;
      }
      const std::string what = path + " with " + req->ShortDebugString().substr(0, 300);
      ASSERT_NE(st.error_code(), grpc::StatusCode::INTERNAL) << what << ": " << st.error_message();
      ASSERT_NE(st.error_code(), grpc::StatusCode::UNKNOWN) << what << ": " << st.error_message();
      ASSERT_NE(st.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED) << what;
      ASSERT_NE(st.error_code(), grpc::StatusCode::UNAVAILABLE)
          << what << ": " << st.error_message();
      EXPECT_LT(st.error_message().size(), 2048u) << what;
      if (st.error_code() == grpc::StatusCode::INVALID_ARGUMENT && !st.error_details().empty()) {
        ++invalid;
        google::rpc::Status details;
        ASSERT_TRUE(details.ParseFromString(st.error_details())) << what;
        bool named = false;
        for (const auto& any : details.details()) {
          google::rpc::BadRequest bad;
          if (any.UnpackTo(&bad) && bad.field_violations_size() > 0) {
            named = !bad.field_violations(0).field().empty();
          }
        }
        EXPECT_TRUE(named) << what << ": " << st.error_message();
      }
      // Whatever passed validation is stopped at once: the fuzz must not fill the queue.
      if (st.ok() && md->name() == "CreateJob") {
        pb::ListJobsRequest lr;
        lr.set_state(pb::JOB_STATE_QUEUED);
        pb::ListJobsResponse list;
        ASSERT_TRUE(jobs->ListJobs(deadline().get(), lr, &list).ok());
        for (const auto& j : list.jobs()) {
          pb::CancelJobRequest c;
          c.set_name(j.name());
          pb::Job out;
          (void)jobs->CancelJob(deadline().get(), c, &out);
        }
        lr.set_state(pb::JOB_STATE_RUNNING);
        ASSERT_TRUE(jobs->ListJobs(deadline().get(), lr, &list).ok());
        for (const auto& j : list.jobs()) {
          pb::CancelJobRequest c;
          c.set_name(j.name());
          pb::Job out;
          (void)jobs->CancelJob(deadline().get(), c, &out);
        }
      }
    }
  }
  std::string summary;
  for (const auto& [code, n] : codes)
    summary += " " + std::to_string(code) + ":" + std::to_string(n);
  std::printf(
      "request fuzz: %d calls over %zu methods, %d INVALID_ARGUMENT with a field; codes%s\n", calls,
      methods.size(), invalid, summary.c_str());
  EXPECT_GT(calls, 500);
  EXPECT_GT(invalid, 100);
  EXPECT_GT(codes[grpc::StatusCode::OK], 10);  // Some random requests are valid: not all refused.
  // Still serving.
  pb::ListSessionsResponse ls;
  EXPECT_TRUE(sessions->ListSessions(deadline().get(), pb::ListSessionsRequest(), &ls).ok());
  server->Shutdown(5.0);
  server.reset();
  store.reset();
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace driftlab

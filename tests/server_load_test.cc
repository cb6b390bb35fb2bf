// A bounded load test of build/bin/driftlabd as a child process on loopback, with tokens: many
// clients at once create and step sessions (unary and streaming), watch a running train job and
// page through the lists while the store holds jobs with 8 MiB uploads (the quotas themselves:
// server_security_test).
// The server's resident memory is sampled from /proc throughout. Nothing may be lost: every call
// that should succeed does, every session counts every step, and the lists stay small.
// Figures: docs/server.md, "Load".
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>
#include <thread>
#include <vector>

#include "driftlab/v1/driftlab.grpc.pb.h"

namespace driftlab {
namespace {

namespace pb = ::driftlab::v1;
using Clock = std::chrono::steady_clock;

const std::string kToken = "load-test-token-0123456789abcdef";

// The server's resident set, in MiB (VmRSS of /proc/PID/status).
double RssMiB(pid_t pid) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(f, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::atof(line.c_str() + 6) / 1024.0;
  }
  return -1;
}

struct Daemon {
  pid_t pid = -1;
  int port = 0;
};

Daemon Start(const std::filesystem::path& dir) {
  std::ofstream(dir / "tokens") << "load " << kToken << " run\n";
  std::filesystem::permissions(
      dir / "tokens", std::filesystem::perms::owner_read | std::filesystem::perms::owner_write);
  const std::string log = (dir / "server.log").string();
  Daemon d;
  d.pid = fork();
  if (d.pid == 0) {
    (void)!freopen(log.c_str(), "w", stderr);
    const std::string db = (dir / "load.db").string(), tokens = (dir / "tokens").string();
    execl(DRIFTLAB_BIN_DIR "/driftlabd", "driftlabd", "serve", "--listen", "127.0.0.1:0", "--db",
          db.c_str(), "--auth-tokens", tokens.c_str(), "--workers", "1", "--max-sessions", "256",
          "--max-sessions-per-principal", "200", "--queue-limit", "64", "--step-threads", "0",
          static_cast<char*>(nullptr));
    _exit(127);
  }
  for (int i = 0; i < 600 && d.port == 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    std::ifstream in(log);
    std::string line;
    while (std::getline(in, line)) {
      const auto at = line.find("serving on 127.0.0.1:");
      if (at != std::string::npos) d.port = std::atoi(line.c_str() + at + 21);
    }
  }
  return d;
}

std::unique_ptr<grpc::ClientContext> Ctx(int deadline_s = 60) {
  auto ctx = std::make_unique<grpc::ClientContext>();
  ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(deadline_s));
  ctx->AddMetadata("authorization", "Bearer " + kToken);
  return ctx;
}

// An 8 MiB upload: a circle of many points (parses, and is kept in each job's request).
std::string BigCsv() {
  std::ostringstream csv;
  csv << "# x_m,y_m,w_tr_right_m,w_tr_left_m\n";
  const int n = 200000;
  for (int i = 0; csv.tellp() < (8 << 20) - 64 && i < n; ++i) {
    const double a = 2 * M_PI * i / n;
    csv << 3000 * std::cos(a) << "," << 3000 * std::sin(a) << ",5.000000,5.000000\n";
  }
  return csv.str();
}

TEST(ServerLoadTest, ManyClientsSessionsAndWatchersAtOnceLoseNothing) {
  const auto dir =
      std::filesystem::temp_directory_path() / ("driftlab_load_" + std::to_string(getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  Daemon d = Start(dir);
  // The child goes with the test, whichever way it ends.
  struct Reaper {
    pid_t pid;
    ~Reaper() {
      if (pid > 0 && kill(pid, 0) == 0) {
        kill(pid, SIGKILL);
        waitpid(pid, nullptr, 0);
      }
    }
  } reaper{d.pid};
  ASSERT_GT(d.port, 0) << "driftlabd did not start";
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 << 20);
  args.SetMaxSendMessageSize(64 << 20);
  auto channel = grpc::CreateCustomChannel("127.0.0.1:" + std::to_string(d.port),
                                           grpc::InsecureChannelCredentials(), args);
  auto jobs = pb::JobService::NewStub(channel);
  auto runs = pb::RunService::NewStub(channel);
  auto laps = pb::LapService::NewStub(channel);
  auto sessions = pb::SessionService::NewStub(channel);
  const double rss_idle = RssMiB(d.pid);

  // Six cancelled jobs with 8 MiB uploads (the probe that once made every List fail), and one
  // train job that runs throughout for the watchers.
  const std::string csv = BigCsv();
  for (int i = 0; i < 6; ++i) {
    pb::CreateJobRequest r;
    pb::PlanJobSpec* p = r.mutable_job()->mutable_spec()->mutable_plan();
    p->mutable_track()->set_csv(csv);
    p->mutable_track()->set_csv_name("big");
    p->set_ds_m(20.0);
    r.mutable_job()->set_experiment("experiments/load");
    pb::Job job;
    grpc::Status st = jobs->CreateJob(Ctx().get(), r, &job);
    ASSERT_TRUE(st.ok()) << st.error_message();
    pb::CancelJobRequest c;
    c.set_name(job.name());
    ASSERT_TRUE(jobs->CancelJob(Ctx().get(), c, &job).ok());
  }
  pb::Job train;
  {
    pb::CreateJobRequest r;
    pb::TrainJobSpec* t = r.mutable_job()->mutable_spec()->mutable_train();
    t->set_preset(pb::PRESET_CL_RL);
    t->mutable_track()->set_track("tracks/straight");
    t->set_episodes(100000);
    ASSERT_TRUE(jobs->CreateJob(Ctx().get(), r, &train).ok());
  }

  std::atomic<bool> stop{false};
  std::atomic<double> rss_peak{rss_idle};
  std::thread sampler([&] {
    while (!stop) {
      const double r = RssMiB(d.pid);
      double p = rss_peak.load();
      while (r > p && !rss_peak.compare_exchange_weak(p, r)) {
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  });

  constexpr int kSessionClients = 24, kSteps = 150, kWatchers = 16, kListers = 8;
  std::atomic<int> failures{0}, steps_ok{0}, list_calls{0}, watch_events{0};
  std::mutex mu;
  std::vector<std::string> first_failures;
  auto fail = [&](const std::string& what) {
    ++failures;
    std::lock_guard<std::mutex> lock(mu);
    if (first_failures.size() < 5) first_failures.push_back(what);
  };
  const auto t0 = Clock::now();
  std::vector<std::thread> threads;
  for (int c = 0; c < kSessionClients; ++c) {
    threads.emplace_back([&, c] {
      pb::CreateSessionRequest cr;
      cr.mutable_session()->mutable_config()->mutable_track()->set_track("tracks/straight");
      cr.mutable_session()->mutable_config()->set_num_envs(c % 3 == 0 ? 8 : 1);
      cr.mutable_session()->mutable_config()->set_auto_reset(true);
      pb::Session s;
      grpc::Status st = sessions->CreateSession(Ctx().get(), cr, &s);
      if (!st.ok()) return fail("create: " + st.error_message());
      pb::ResetSessionRequest reset;
      reset.set_session(s.name());
      pb::ResetSessionResponse rr;
      if (!(st = sessions->ResetSession(Ctx().get(), reset, &rr)).ok()) {
        return fail("reset: " + st.error_message());
      }
      pb::StepSessionRequest step;
      step.set_session(s.name());
      for (int e = 0; e < s.num_envs(); ++e) {
        step.add_actions(0.0);
        step.add_actions(0.6);
      }
      if (c % 2 == 0) {  // Unary.
        for (int i = 0; i < kSteps; ++i) {
          pb::StepSessionResponse out;
          if (!(st = sessions->StepSession(Ctx().get(), step, &out)).ok()) {
            return fail("step: " + st.error_message());
          }
          ++steps_ok;
        }
      } else {  // One stream.
        auto ctx = Ctx(120);
        auto stream = sessions->StreamSession(ctx.get());
        pb::SessionRequest req;
        *req.mutable_step() = step;
        for (int i = 0; i < kSteps; ++i) {
          pb::SessionResponse out;
          if (!stream->Write(req) || !stream->Read(&out) || out.has_error()) {
            return fail("stream step " + std::to_string(i));
          }
          ++steps_ok;
        }
        stream->WritesDone();
        if (!(st = stream->Finish()).ok()) return fail("stream: " + st.error_message());
      }
      pb::GetSessionRequest g;
      g.set_name(s.name());
      pb::Session after;
      if (!(st = sessions->GetSession(Ctx().get(), g, &after)).ok() || after.steps() != kSteps) {
        return fail("steps counted " + std::to_string(after.steps()));
      }
      pb::DeleteSessionRequest del;
      del.set_name(s.name());
      pb::DeleteSessionResponse dr;
      if (!(st = sessions->DeleteSession(Ctx().get(), del, &dr)).ok()) {
        fail("delete: " + st.error_message());
      }
    });
  }
  for (int w = 0; w < kWatchers; ++w) {
    threads.emplace_back([&] {
      auto ctx = Ctx(120);
      pb::WatchJobRequest req;
      req.set_name(train.name());
      auto reader = jobs->WatchJob(ctx.get(), req);
      pb::JobEvent e;
      int64_t last = 0;
      while (!stop && reader->Read(&e)) {
        if (e.sequence() <= last) fail("watch: sequence went back");
        last = e.sequence();
        ++watch_events;
      }
      ctx->TryCancel();
      reader->Finish();
    });
  }
  for (int l = 0; l < kListers; ++l) {
    threads.emplace_back([&] {
      while (!stop) {
        pb::ListJobsResponse lj;
        pb::ListJobsRequest jr;
        jr.set_page_size(1000);
        grpc::Status st = jobs->ListJobs(Ctx().get(), jr, &lj);
        if (!st.ok() || lj.jobs_size() != 7) fail("ListJobs: " + st.error_message());
        pb::ListRunsResponse lr;
        pb::ListRunsRequest rq;
        rq.set_page_size(1000);
        st = runs->ListRuns(Ctx().get(), rq, &lr);
        if (!st.ok() || lr.runs_size() != 7) fail("ListRuns: " + st.error_message());
        // No blob rides along: seven jobs with 8 MiB uploads list in a few KiB.
        if (lj.ByteSizeLong() > 64 * 1024 || lr.ByteSizeLong() > 64 * 1024) {
          fail("a list carries blobs: " + std::to_string(lj.ByteSizeLong()) + " bytes");
        }
        pb::ListExperimentsResponse le;
        st = runs->ListExperiments(Ctx().get(), pb::ListExperimentsRequest(), &le);
        if (!st.ok()) fail("ListExperiments: " + st.error_message());
        pb::ListLapsResponse ll;
        st = laps->ListLaps(Ctx().get(), pb::ListLapsRequest(), &ll);
        if (!st.ok()) fail("ListLaps: " + st.error_message());
        list_calls += 4;
      }
    });
  }
  for (int c = 0; c < kSessionClients; ++c) threads[c].join();
  const double busy_s = std::chrono::duration<double>(Clock::now() - t0).count();
  stop = true;
  // Watchers end when their context is cancelled; wake them with a job event.
  pb::CancelJobRequest cancel;
  cancel.set_name(train.name());
  pb::Job cancelled;
  EXPECT_TRUE(jobs->CancelJob(Ctx().get(), cancel, &cancelled).ok());
  for (size_t t = kSessionClients; t < threads.size(); ++t) threads[t].join();
  sampler.join();
  const double rss_end = RssMiB(d.pid);
  int total_envs = 0;
  for (int c = 0; c < kSessionClients; ++c) total_envs += c % 3 == 0 ? 8 : 1;

  EXPECT_EQ(failures.load(), 0) << (first_failures.empty() ? "" : first_failures.front());
  EXPECT_EQ(steps_ok.load(), kSessionClients * kSteps);
  EXPECT_GT(watch_events.load(), kWatchers);
  // Bounded memory: the server's footprint under this load (it measured ~200 MiB; the probe
  // that listed blobs went past 2 GiB).
  EXPECT_LT(rss_peak.load(), 1024.0);
  std::printf(
      "load: %d session clients x %d steps (%d envs in all), %d watchers, %d listers over 7 jobs "
      "with 8 MiB uploads: %.1f s, %d steps, %.0f steps/s, %d list calls, %d watch events, "
      "0 lost; server RSS idle %.0f MiB, peak %.0f MiB, end %.0f MiB\n",
      kSessionClients, kSteps, total_envs, kWatchers, kListers, busy_s, steps_ok.load(),
      steps_ok.load() / busy_s, list_calls.load(), watch_events.load(), rss_idle, rss_peak.load(),
      rss_end);

  // The store has every job after a clean stop and restart is not needed: SIGTERM, exit 0.
  kill(d.pid, SIGTERM);
  int status = 0;
  waitpid(d.pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "status " << status;
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace driftlab

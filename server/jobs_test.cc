#include "server/jobs.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <thread>

#include "server/sqlite_store.h"

namespace driftlab {
namespace {

class JobRunnerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("driftlab_jobs_test_" + std::to_string(getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    store_ = std::move(SqliteStore::Open((dir_ / "j.db").string())).value();
  }
  void TearDown() override {
    store_.reset();
    std::filesystem::remove_all(dir_);
  }
  static JobSubmission Sub(const std::string& request = "r", const std::string& request_id = "") {
    JobSubmission s;
    s.kind = "plan";
    s.request = request;
    s.request_id = request_id;
    s.config_json = "{}";
    return s;
  }
  // Waits until the job has ended; returns its final state.
  std::string WaitEnded(JobRunner& r, const std::string& id) {
    for (int i = 0; i < 500; ++i) {
      const std::string st = r.Get(id)->state;
      if (st != "queued" && st != "running") return st;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return "timeout";
  }
  std::filesystem::path dir_;
  std::unique_ptr<SqliteStore> store_;
};

TEST_F(JobRunnerTest, EventsAreNumberedAndEndWithTheFinalState) {
  JobRunner r(store_.get(), {});
  ASSERT_TRUE(r.Start().ok());
  StatusOr<JobRecord> job = r.Submit(Sub(), [](JobContext& ctx) {
    for (int i = 0; i < 5; ++i) {
      ctx.Metrics({{"x", i, static_cast<double>(i), 0.0}});
      ctx.Progress((i + 1) / 5.0, "step");
    }
    return Status::Ok();
  });
  ASSERT_TRUE(job.ok());
  EXPECT_EQ(WaitEnded(r, job->id), "succeeded");
  std::vector<JobEventRecord> events;
  bool ended = false;
  ASSERT_TRUE(r.EventsAfter(job->id, 0, 1000, &events, &ended).ok());
  ASSERT_TRUE(ended);
  for (size_t i = 0; i < events.size(); ++i) EXPECT_EQ(events[i].sequence, static_cast<int64_t>(i + 1));
  EXPECT_TRUE(events.back().has_job);
  EXPECT_EQ(events.back().job.state, "succeeded");
  EXPECT_TRUE(events.back().job.request.empty());  // Events do not carry the request.
  ASSERT_TRUE(r.EventsAfter(job->id, events.size() - 2, 1000, &events, &ended).ok());
  EXPECT_EQ(events.size(), 2u);
  ASSERT_TRUE(store_->Flush().ok());
  EXPECT_EQ(store_->GetMetrics(job->run_id, "x")->size(), 5u);
  EXPECT_EQ(store_->GetJob(job->id)->request, "r");
}

TEST_F(JobRunnerTest, IdempotentSubmitAndCancelOfAQueuedJob) {
  JobRunnerOptions o;
  o.workers = 1;
  JobRunner r(store_.get(), o);
  ASSERT_TRUE(r.Start().ok());
  std::atomic<bool> release{false};
  auto blocker = [&](JobContext& ctx) {
    while (!release && !ctx.cancelled()) std::this_thread::sleep_for(std::chrono::milliseconds(5));
    return Status::Ok();
  };
  StatusOr<JobRecord> a = r.Submit(Sub("a", "id-a"), blocker);
  StatusOr<JobRecord> again = r.Submit(Sub("a", "id-a"), blocker);
  ASSERT_TRUE(a.ok() && again.ok());
  EXPECT_EQ(a->id, again->id);
  EXPECT_EQ(r.Submit(Sub("other", "id-a"), blocker).status().code(), StatusCode::kInvalidArgument);
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  StatusOr<JobRecord> b = r.Submit(Sub("b"), blocker);  // Queued behind a.
  ASSERT_TRUE(b.ok());
  StatusOr<JobRecord> cancelled = r.Cancel(b->id);
  ASSERT_TRUE(cancelled.ok());
  EXPECT_EQ(cancelled->state, "cancelled");
  EXPECT_EQ(r.Cancel(b->id).status().code(), StatusCode::kFailedPrecondition);
  release = true;
  EXPECT_EQ(WaitEnded(r, a->id), "succeeded");
}

TEST_F(JobRunnerTest, ABodyPastTheGracePeriodStaysInterrupted) {
  auto r = std::make_unique<JobRunner>(store_.get(), JobRunnerOptions());
  ASSERT_TRUE(r->Start().ok());
  StatusOr<JobRecord> job = r->Submit(Sub(), [](JobContext&) {
    std::this_thread::sleep_for(std::chrono::milliseconds(400));  // Ignores cancellation.
    return Status::Ok();
  });
  ASSERT_TRUE(job.ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(r->Shutdown(0.05), 1);
  EXPECT_TRUE(r->has_stragglers());
  EXPECT_EQ(r->Submit(Sub(), [](JobContext&) { return Status::Ok(); }).status().code(),
            StatusCode::kUnavailable);
  r.reset();  // Joins the body, which then returns OK: the job must stay interrupted.
  ASSERT_TRUE(store_->Flush().ok());
  EXPECT_EQ(store_->GetJob(job->id)->state, "interrupted");
  EXPECT_EQ(store_->GetRun(job->run_id)->status, "interrupted");
}

TEST_F(JobRunnerTest, RetiredJobsAnswerFromTheStore) {
  JobRunnerOptions o;
  o.queue_limit = 100;
  JobRunner r(store_.get(), o);
  ASSERT_TRUE(r.Start().ok());
  std::vector<std::string> ids;
  for (int i = 0; i < 40; ++i) {
    ids.push_back(r.Submit(Sub(std::to_string(i)), [](JobContext&) { return Status::Ok(); })->id);
  }
  for (const std::string& id : ids) ASSERT_EQ(WaitEnded(r, id), "succeeded");
  // The oldest left memory; its watch still ends with its final state.
  std::vector<JobEventRecord> events;
  bool ended = false;
  ASSERT_TRUE(r.EventsAfter(ids.front(), 3, 10, &events, &ended).ok());
  ASSERT_EQ(events.size(), 1u);
  EXPECT_EQ(events[0].sequence, 4);
  EXPECT_EQ(events[0].job.state, "succeeded");
  EXPECT_TRUE(ended);
}

}  // namespace
}  // namespace driftlab

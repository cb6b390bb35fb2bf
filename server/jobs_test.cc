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
    s.kind = JobKind::kPlan;
    s.request = request;
    s.request_id = request_id;
    s.config_json = "{}";
    return s;
  }
  // Waits until the job has ended; returns its final state.
  std::string WaitEnded(JobRunner& r, int64_t id) {
    for (int i = 0; i < 500; ++i) {
      const JobState st = r.Get(id)->state;
      if (JobStateEnded(st)) return JobStateName(st);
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
  for (size_t i = 0; i < events.size(); ++i)
    EXPECT_EQ(events[i].sequence, static_cast<int64_t>(i + 1));
  EXPECT_TRUE(events.back().has_job);
  EXPECT_EQ(events.back().job.state, JobState::kSucceeded);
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
  EXPECT_EQ(cancelled->state, JobState::kCancelled);
  EXPECT_EQ(cancelled->error_code, StatusCode::kCancelled);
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
  EXPECT_EQ(store_->GetJob(job->id)->state, JobState::kInterrupted);
  EXPECT_EQ(store_->GetJob(job->id)->error_code, StatusCode::kAborted);
  EXPECT_EQ(store_->GetRun(job->run_id)->state, JobState::kInterrupted);
}

TEST_F(JobRunnerTest, RetiredJobsAnswerFromTheStore) {
  JobRunnerOptions o;
  o.queue_limit = 100;
  JobRunner r(store_.get(), o);
  ASSERT_TRUE(r.Start().ok());
  std::vector<int64_t> ids;
  for (int i = 0; i < 40; ++i) {
    ids.push_back(r.Submit(Sub(std::to_string(i)), [](JobContext&) { return Status::Ok(); })->id);
  }
  for (int64_t id : ids) ASSERT_EQ(WaitEnded(r, id), "succeeded");
  // The oldest left memory; its watch still ends with its final state.
  std::vector<JobEventRecord> events;
  bool ended = false;
  ASSERT_TRUE(r.EventsAfter(ids.front(), 0, 10, &events, &ended).ok());
  ASSERT_EQ(events.size(), 1u);
  EXPECT_EQ(events[0].sequence, r.Get(ids.front())->last_sequence);
  EXPECT_EQ(events[0].job.state, JobState::kSucceeded);
  EXPECT_TRUE(ended);
  // A watcher that has seen the final event gets nothing more.
  ASSERT_TRUE(r.EventsAfter(ids.front(), events[0].sequence, 10, &events, &ended).ok());
  EXPECT_TRUE(events.empty());
  EXPECT_TRUE(ended);
}

// Regression: after a restart GetJob said last_sequence = 1 while the watch stream numbered the
// final event after whatever the watcher had seen.
TEST_F(JobRunnerTest, LastSequenceAgreesWithTheWatchStreamAfterARestart) {
  int64_t id = 0, final_sequence = 0;
  {
    JobRunner r(store_.get(), {});
    ASSERT_TRUE(r.Start().ok());
    StatusOr<JobRecord> job = r.Submit(Sub(), [](JobContext& ctx) {
      for (int i = 0; i < 3; ++i) ctx.Metrics({{"x", i, 1.0, 0.0}});
      return Status::Ok();
    });
    ASSERT_TRUE(job.ok());
    id = job->id;
    ASSERT_EQ(WaitEnded(r, id), "succeeded");
    std::vector<JobEventRecord> events;
    bool ended = false;
    ASSERT_TRUE(r.EventsAfter(id, 0, 1000, &events, &ended).ok());
    final_sequence = events.back().sequence;
    EXPECT_EQ(r.Get(id)->last_sequence, final_sequence);
    r.Shutdown(1.0);
  }
  ASSERT_TRUE(store_->Flush().ok());
  JobRunner again(store_.get(), {});
  ASSERT_TRUE(again.Start().ok());
  EXPECT_EQ(again.Get(id)->last_sequence, final_sequence);
  std::vector<JobEventRecord> events;
  bool ended = false;
  ASSERT_TRUE(again.EventsAfter(id, 0, 10, &events, &ended).ok());
  ASSERT_EQ(events.size(), 1u);
  EXPECT_EQ(events[0].sequence, final_sequence);
  EXPECT_EQ(events[0].job.last_sequence, final_sequence);
  EXPECT_TRUE(ended);
  // A watcher one event short gets exactly the final one; one that saw it gets nothing.
  ASSERT_TRUE(again.EventsAfter(id, final_sequence - 1, 10, &events, &ended).ok());
  ASSERT_EQ(events.size(), 1u);
  EXPECT_EQ(events[0].sequence, final_sequence);
  ASSERT_TRUE(again.EventsAfter(id, final_sequence, 10, &events, &ended).ok());
  EXPECT_TRUE(events.empty());
  EXPECT_TRUE(ended);
}

}  // namespace
}  // namespace driftlab

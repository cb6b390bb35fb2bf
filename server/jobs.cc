#include "server/jobs.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <exception>
#include <map>
#include <mutex>
#include <thread>

namespace driftlab {

// The runner's state; JobRunner (jobs.h) forwards to it.
class JobRunnerImpl {
 public:
  JobRunnerImpl(Store* store, const JobRunnerOptions& options);
  ~JobRunnerImpl();
  Status Start();
  StatusOr<JobRecord> Submit(const JobSubmission& submission, JobBody body);
  Status Adopt(const JobRecord& job, JobBody body);
  StatusOr<JobRecord> Get(int64_t id, bool with_request);
  std::optional<JobRecord> GetLive(int64_t id, bool with_request);
  StatusOr<JobRecord> Cancel(int64_t id);
  Status EventsAfter(int64_t id, int64_t after_sequence, size_t max,
                     std::vector<JobEventRecord>* events, bool* ended);
  int64_t Subscribe(int64_t id, std::function<void()> fn);
  void Unsubscribe(int64_t token);
  int Shutdown(double grace_s);
  bool has_stragglers() const { return stragglers_; }
  const JobRunnerOptions& options() const { return options_; }

 private:
  struct Live;
  class Sink;
  void WorkerLoop();
  void Run(const std::shared_ptr<Live>& live);
  // Appends an event (under mu_) and notifies subscribers (outside mu_).
  void Emit(const std::shared_ptr<Live>& live, JobEventRecord event);
  void EmitJob(const std::shared_ptr<Live>& live, bool persist);
  // Numbers and logs an event of the job's current state; returns it. Needs mu_.
  JobRecord LogJobEventLocked(const std::shared_ptr<Live>& live);
  void Notify(int64_t id);
  void Retire(int64_t id);
  RunRecord RunOf(const JobRecord& job, JobState state) const;

  Store* store_;
  JobRunnerOptions options_;
  std::mutex mu_;
  std::condition_variable cv_, idle_cv_;
  std::map<int64_t, std::shared_ptr<Live>> live_;  // Jobs of this process.
  std::deque<std::shared_ptr<Live>> queue_;
  std::deque<int64_t> ended_;  // Ended jobs still in live_, oldest first.
  std::vector<std::thread> threads_;
  int64_t next_number_ = 1;
  int running_ = 0;
  bool accepting_ = false, stopping_ = false;
  std::atomic<bool> stragglers_{false};

  std::mutex sub_mu_;
  int64_t next_token_ = 1;
  std::map<int64_t, std::pair<int64_t, std::function<void()>>> subscribers_;
};

double UnixNow() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

struct JobRunnerImpl::Live {
  JobRecord job;        // Without `request` (kept once below, not in every event).
  std::string request;  // The serialized request, for idempotency checks.
  JobBody body;
  std::atomic<bool> cancel{false};
  std::atomic<bool> shutdown_cancel{false};
  bool adopted = false;   // Taken over from an earlier process (Adopt): already running.
  bool detached = false;  // The body returned, the work goes on elsewhere (JobSink::Detach).
  // Its batch job ran when the server began to shut down: whatever the grace period, it is
  // left running in the store (for the next server) unless its body returns its end.
  bool remote_at_shutdown = false;
  std::deque<JobEventRecord> events;
  int64_t sequence = 0;
  int64_t final_sequence = 0;  // The event that carries the ended state; 0 while running.
  double last_persist_s = 0.0;
  std::string summary;  // JobContext::Summary: the final progress text.
};

double JobContext::elapsed_s() const { return UnixNow() - start_; }

// A job body's reports in this process: into the job's event log and the store.
class JobRunnerImpl::Sink final : public JobSink {
 public:
  Sink(JobRunnerImpl* runner, std::shared_ptr<Live> live, int64_t run_id)
      : runner_(runner), live_(std::move(live)), run_id_(run_id) {}

  void Summary(const std::string& text) override {
    std::lock_guard<std::mutex> lock(runner_->mu_);
    live_->summary = text;
  }

  void Progress(double fraction, const std::string& text) override {
    bool persist = false;
    {
      std::lock_guard<std::mutex> lock(runner_->mu_);
      live_->job.progress = std::min(1.0, std::max(0.0, fraction));
      live_->job.progress_text = text;
      const double now = UnixNow();
      if (now - live_->last_persist_s >= 1.0) {
        live_->last_persist_s = now;
        persist = true;
      }
    }
    runner_->EmitJob(live_, persist);
  }

  void Metrics(std::vector<MetricPoint> points) override {
    if (points.empty()) return;
    runner_->store_->AppendMetrics(run_id_, points);
    JobEventRecord e;
    e.metrics = std::move(points);
    runner_->Emit(live_, std::move(e));
  }

  void SetResult(const std::function<void(JobRecord&)>& update) override {
    {
      std::lock_guard<std::mutex> lock(runner_->mu_);
      update(live_->job);
    }
    runner_->EmitJob(live_, /*persist=*/true);
  }

  bool ShuttingDown() const override { return live_->shutdown_cancel.load(); }

  void Detach() override {
    std::lock_guard<std::mutex> lock(runner_->mu_);
    live_->detached = true;
  }

 private:
  JobRunnerImpl* runner_;
  std::shared_ptr<Live> live_;
  int64_t run_id_;
};

JobRunnerImpl::JobRunnerImpl(Store* store, const JobRunnerOptions& options)
    : store_(store), options_(options) {}

JobRunnerImpl::~JobRunnerImpl() {
  bool started;
  {
    std::lock_guard<std::mutex> lock(mu_);
    started = !stopping_ && accepting_;
  }
  if (started) Shutdown(0.0);
  for (std::thread& t : threads_) {
    if (t.joinable()) t.join();
  }
}

Status JobRunnerImpl::Start() {
  StatusOr<int64_t> max = store_->MaxJobNumber();
  if (!max.ok()) return max.status();
  std::lock_guard<std::mutex> lock(mu_);
  next_number_ = *max + 1;
  accepting_ = true;
  for (int i = 0; i < options_.workers; ++i) threads_.emplace_back([this] { WorkerLoop(); });
  return Status::Ok();
}

RunRecord JobRunnerImpl::RunOf(const JobRecord& job, JobState state) const {
  RunRecord r;
  r.id = job.run_id;
  r.state = state;
  r.error_code = job.error_code;
  r.started_unix_s = job.started_unix_s;
  r.finished_unix_s = job.finished_unix_s;
  r.error = job.error;
  r.job_id = job.id;
  return r;
}

StatusOr<JobRecord> JobRunnerImpl::Submit(const JobSubmission& sub, JobBody body) {
  std::shared_ptr<Live> live;
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (!accepting_) return Status::Unavailable("the server is shutting down; no new jobs");
    if (sub.resume_run_id != 0) {
      for (const auto& [id, l] : live_) {
        if (l->job.run_id == sub.resume_run_id && !JobStateEnded(l->job.state)) {
          return Status::FailedPrecondition("runs/" + std::to_string(sub.resume_run_id) +
                                            " is already being resumed by jobs/" +
                                            std::to_string(id))
              .WithField("resume_run");
        }
      }
    }
    if (!sub.request_id.empty()) {
      std::optional<JobRecord> seen;
      for (const auto& [id, l] : live_) {
        if (l->job.request_id == sub.request_id && l->job.principal == sub.principal) {
          seen = l->job;
          seen->request = l->request;
          seen->last_sequence = l->sequence;
        }
      }
      if (!seen) {
        StatusOr<std::optional<JobRecord>> found =
            store_->FindJobByRequestId(sub.principal, sub.request_id);
        if (!found.ok()) return found.status();
        seen = *found;
      }
      if (seen) {
        if (seen->kind != sub.kind || seen->request != sub.request) {
          return Status::InvalidArgument("request_id " + QuoteInput(sub.request_id) +
                                         " was already used for a different request (jobs/" +
                                         std::to_string(seen->id) + ")")
              .WithField("request_id");
        }
        seen->request.clear();
        return *seen;
      }
    }
    // Jobs that an idle worker takes at once do not count against the queue limit.
    const int idle = std::max(0, options_.workers - running_);
    if (static_cast<int>(queue_.size()) >= options_.queue_limit + idle) {
      return Status::ResourceExhausted("the job queue is full (" +
                                       std::to_string(options_.queue_limit) +
                                       " queued); retry later");
    }
    if (options_.max_queued_per_principal > 0) {
      int mine = 0;
      for (const auto& q : queue_) mine += q->job.principal == sub.principal;
      if (mine >= options_.max_queued_per_principal + idle) {
        return Status::ResourceExhausted(
            sub.principal + " has " + std::to_string(mine) +
            " queued jobs, the most one principal may queue (--max-queued-per-principal " +
            std::to_string(options_.max_queued_per_principal) + "); retry when one has started");
      }
    }
    RunRecord run;
    run.experiment = sub.experiment;
    run.kind = sub.kind;
    run.state = JobState::kQueued;
    run.config_json = sub.config_json;
    run.seed = sub.seed;
    run.code_version = sub.code_version;
    run.created_unix_s = UnixNow();
    run.params = sub.params;
    JobRecord job;
    job.id = next_number_;
    run.job_id = job.id;
    StatusOr<int64_t> run_id = sub.resume_run_id;
    if (sub.resume_run_id != 0) {
      // The run continues under this job: queued again, its earlier end cleared.
      run.id = sub.resume_run_id;
      if (Status s = store_->UpdateRun(run); !s.ok()) return s;
      // What the run reported after its checkpoint comes again from the resumed training.
      if (Status s = store_->DropMetricsAfterLatestCheckpoint(run.id); !s.ok()) return s;
    } else {
      run_id = store_->CreateRun(run);
      if (!run_id.ok()) return run_id.status();
    }
    job.kind = sub.kind;
    job.state = JobState::kQueued;
    job.request_id = sub.request_id;
    job.request = sub.request;
    job.principal = sub.principal;
    job.executor = sub.executor;
    job.experiment = run.experiment;
    job.run_id = *run_id;
    job.created_unix_s = run.created_unix_s;
    job.progress_text = "queued";
    if (Status s = store_->PutJob(job); !s.ok()) return s;
    ++next_number_;
    live = std::make_shared<Live>();
    live->job = job;
    live->job.request.clear();
    live->request = sub.request;
    live->body = std::move(body);
    live_[job.id] = live;
    // The queued event is numbered before a worker can see the job: numbered after, it could
    // follow the job's final event (a worker may run a short job to its end first).
    LogJobEventLocked(live);
    queue_.push_back(live);
  }
  Notify(live->job.id);
  cv_.notify_one();
  return Get(live->job.id, /*with_request=*/false);
}

Status JobRunnerImpl::Adopt(const JobRecord& job, JobBody body) {
  std::shared_ptr<Live> live = std::make_shared<Live>();
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (!accepting_) return Status::Unavailable("the server is shutting down");
    if (live_.count(job.id)) {
      return Status::FailedPrecondition("jobs/" + std::to_string(job.id) + " is already held");
    }
    live->job = job;
    live->request = job.request;
    live->job.request.clear();
    live->job.state = JobState::kRunning;
    if (live->job.started_unix_s == 0) live->job.started_unix_s = UnixNow();
    live->adopted = true;
    live->body = std::move(body);
    // The earlier process may have numbered metric events past its last stored row (as
    // MarkUnfinishedJobsInterrupted): number on past any of them.
    live->sequence = std::max<int64_t>(job.last_sequence, 1) + 1000000;
    live_[job.id] = live;
    next_number_ = std::max(next_number_, job.id + 1);
    LogJobEventLocked(live);
    queue_.push_front(live);  // Its work is already under way: first in line for a thread.
  }
  Notify(job.id);
  cv_.notify_one();
  return Status::Ok();
}

std::optional<JobRecord> JobRunnerImpl::GetLive(int64_t id, bool with_request) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = live_.find(id);
  if (it == live_.end()) return std::nullopt;
  JobRecord j = it->second->job;
  if (with_request) j.request = it->second->request;
  j.last_sequence = it->second->sequence;
  return j;
}

StatusOr<JobRecord> JobRunnerImpl::Get(int64_t id, bool with_request) {
  if (std::optional<JobRecord> live = GetLive(id, with_request)) return *live;
  StatusOr<JobRecord> stored = store_->GetJob(id, with_request);
  if (stored.ok()) stored->last_sequence = std::max<int64_t>(stored->last_sequence, 1);
  return stored;
}

StatusOr<JobRecord> JobRunnerImpl::Cancel(int64_t id) {
  std::shared_ptr<Live> live;
  JobRecord cancelled;
  {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = live_.find(id);
    if (it == live_.end()) {
      StatusOr<JobRecord> stored = store_->GetJob(id, /*with_request=*/false);
      if (!stored.ok()) return stored.status();
      return Status::FailedPrecondition("jobs/" + std::to_string(id) + " has already ended (" +
                                        JobStateName(stored->state) + ")");
    }
    live = it->second;
    if (JobStateEnded(live->job.state)) {
      return Status::FailedPrecondition("jobs/" + std::to_string(id) + " has already ended (" +
                                        JobStateName(live->job.state) + ")");
    }
    live->cancel = true;
    if (live->job.state != JobState::kQueued)
      return live->job;  // The body stops at its next check.
    for (auto q = queue_.begin(); q != queue_.end(); ++q) {
      if (*q == live) {
        queue_.erase(q);
        break;
      }
    }
    live->job.state = JobState::kCancelled;
    live->job.error_code = StatusCode::kCancelled;
    live->job.error = "cancelled by a client before it ran";
    live->job.finished_unix_s = UnixNow();
    live->job.progress_text = "cancelled before it ran";
    live->body = nullptr;  // Frees what the body holds (its track, the request's copy).
    cancelled = LogJobEventLocked(live);  // The state and its final event together.
  }
  store_->UpdateRun(RunOf(cancelled, JobState::kCancelled));
  store_->PutJob(cancelled);
  Notify(id);
  Retire(id);
  std::lock_guard<std::mutex> lock(mu_);
  return live->job;
}

void JobRunnerImpl::WorkerLoop() {
  for (;;) {
    std::shared_ptr<Live> live;
    {
      std::unique_lock<std::mutex> lock(mu_);
      cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      live = queue_.front();
      queue_.pop_front();
      if (!live->adopted) {
        live->job.state = JobState::kRunning;
        live->job.started_unix_s = UnixNow();
        live->job.progress_text = "running";
      }
      ++running_;
    }
    Run(live);
    {
      std::lock_guard<std::mutex> lock(mu_);
      --running_;
    }
    idle_cv_.notify_all();
  }
}

void JobRunnerImpl::Run(const std::shared_ptr<Live>& live) {
  JobRecord started;
  {
    std::lock_guard<std::mutex> lock(mu_);
    started = live->job;
  }
  store_->UpdateRun(RunOf(started, JobState::kRunning));
  EmitJob(live, /*persist=*/true);
  Sink sink(this, live, started.run_id);
  JobContext ctx(&sink, store_, &live->cancel, started.id, started.run_id, started.started_unix_s);
  Status st;
  try {
    st = live->body(ctx);
  } catch (const std::exception& e) {
    st = Status::Internal(std::string("the job failed with an exception: ") + e.what());
  }
  JobRecord ended;
  {
    std::lock_guard<std::mutex> lock(mu_);
    JobRecord& j = live->job;
    live->body = nullptr;
    // Past the shutdown grace period the job was already marked INTERRUPTED and published.
    if (JobStateEnded(j.state)) return;
    // Its batch job runs on: the stored row stays as it is (running), for the next server.
    if (live->detached) return;
    j.finished_unix_s = UnixNow();
    if (st.ok()) {
      j.state = JobState::kSucceeded;
      j.progress = 1.0;
      j.progress_text = live->summary.empty() ? "done" : live->summary;
    } else if (st.code() == StatusCode::kCancelled) {
      j.state = live->shutdown_cancel ? JobState::kInterrupted : JobState::kCancelled;
      j.error_code = live->shutdown_cancel ? StatusCode::kAborted : StatusCode::kCancelled;
      j.error = live->shutdown_cancel ? "the server shut down while the job ran"
                                      : "cancelled by a client";
      j.progress_text = JobStateName(j.state);
      if (!live->summary.empty()) j.progress_text += ": " + live->summary;
    } else if (st.code() == StatusCode::kAborted) {
      // Its process was lost (a batch job that died): a train job keeps its checkpoint.
      j.state = JobState::kInterrupted;
      j.error_code = StatusCode::kAborted;
      j.error = st.message();
      j.progress_text = "interrupted";
      if (!live->summary.empty()) j.progress_text += ": " + live->summary;
    } else {
      j.state = JobState::kFailed;
      j.error_code = st.code();
      j.error = st.message();
      j.progress_text = "failed";
    }
    // The ended state and its final event together: whoever sees the one sees the other.
    ended = LogJobEventLocked(live);
  }
  store_->UpdateRun(RunOf(ended, ended.state));
  store_->PutJob(ended);
  Notify(ended.id);
  Retire(ended.id);
}

void JobRunnerImpl::Retire(int64_t id) {
  // Ended jobs keep their event log for watchers for a while; beyond the newest
  // kMaxEndedJobsKept, a watcher gets the stored final state only.
  constexpr size_t kMaxEndedJobsKept = 32;
  std::lock_guard<std::mutex> lock(mu_);
  ended_.push_back(id);
  while (ended_.size() > kMaxEndedJobsKept) {
    live_.erase(ended_.front());
    ended_.pop_front();
  }
}

void JobRunnerImpl::Emit(const std::shared_ptr<Live>& live, JobEventRecord event) {
  int64_t id = 0;
  {
    std::lock_guard<std::mutex> lock(mu_);
    event.sequence = ++live->sequence;
    if (event.has_job) event.job.last_sequence = event.sequence;
    if (event.has_job && JobStateEnded(event.job.state) && live->final_sequence == 0) {
      live->final_sequence = event.sequence;
    }
    live->events.push_back(std::move(event));
    while (live->events.size() > options_.max_events_per_job) live->events.pop_front();
    id = live->job.id;
  }
  Notify(id);
}

void JobRunnerImpl::EmitJob(const std::shared_ptr<Live>& live, bool persist) {
  // The event is numbered and logged first, so that the stored row carries its sequence number
  // (GetJob's last_sequence after a restart is then the number a watcher receives).
  JobRecord snapshot;
  {
    std::lock_guard<std::mutex> lock(mu_);
    snapshot = LogJobEventLocked(live);
  }
  if (persist) store_->PutJob(snapshot);
  Notify(snapshot.id);
}

JobRecord JobRunnerImpl::LogJobEventLocked(const std::shared_ptr<Live>& live) {
  JobEventRecord e;
  e.has_job = true;
  e.sequence = ++live->sequence;
  e.job = live->job;
  e.job.last_sequence = e.sequence;
  if (JobStateEnded(e.job.state) && live->final_sequence == 0) live->final_sequence = e.sequence;
  JobRecord snapshot = e.job;
  live->events.push_back(std::move(e));
  while (live->events.size() > options_.max_events_per_job) live->events.pop_front();
  return snapshot;
}

void JobRunnerImpl::Notify(int64_t id) {
  std::lock_guard<std::mutex> lock(sub_mu_);
  for (auto& [token, sub] : subscribers_) {
    if (sub.first == id) sub.second();
  }
}

Status JobRunnerImpl::EventsAfter(int64_t id, int64_t after, size_t max,
                                  std::vector<JobEventRecord>* events, bool* ended) {
  events->clear();
  {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = live_.find(id);
    if (it != live_.end()) {
      const Live& l = *it->second;
      if (!l.events.empty()) {
        // Sequence numbers are consecutive: index straight into the log.
        const int64_t first = l.events.front().sequence;
        for (size_t i = static_cast<size_t>(std::max<int64_t>(0, after + 1 - first));
             i < l.events.size() && events->size() < max; ++i) {
          events->push_back(l.events[i]);
        }
      }
      const int64_t last = events->empty() ? after : events->back().sequence;
      *ended = l.final_sequence > 0 && last >= l.sequence;
      return Status::Ok();
    }
  }
  StatusOr<JobRecord> stored = store_->GetJob(id, /*with_request=*/false);
  if (!stored.ok()) return stored.status();
  // A job of an earlier process (or retired): its final state, numbered as GetJob says
  // (last_sequence); nothing for a watcher that has seen it.
  *ended = true;
  if (after >= std::max<int64_t>(stored->last_sequence, 1)) return Status::Ok();
  {
    JobEventRecord e;
    e.sequence = std::max<int64_t>(stored->last_sequence, 1);
    e.has_job = true;
    e.job = *stored;
    e.job.request.clear();
    e.job.last_sequence = e.sequence;
    events->push_back(std::move(e));
  }
  *ended = true;
  return Status::Ok();
}

int64_t JobRunnerImpl::Subscribe(int64_t id, std::function<void()> fn) {
  std::lock_guard<std::mutex> lock(sub_mu_);
  const int64_t token = next_token_++;
  subscribers_[token] = {id, std::move(fn)};
  return token;
}

void JobRunnerImpl::Unsubscribe(int64_t token) {
  std::lock_guard<std::mutex> lock(sub_mu_);
  subscribers_.erase(token);
}

int JobRunnerImpl::Shutdown(double grace_s) {
  std::vector<std::shared_ptr<Live>> dropped;
  {
    std::lock_guard<std::mutex> lock(mu_);
    accepting_ = false;
    for (auto& l : queue_) {
      if (l->adopted) {  // Its batch job runs on; the next server adopts it again.
        l->detached = true;
        continue;
      }
      l->job.state = JobState::kInterrupted;
      l->job.error_code = StatusCode::kAborted;
      l->job.error = "the server shut down before the job ran";
      l->job.finished_unix_s = UnixNow();
      dropped.push_back(l);
    }
    queue_.clear();
    for (auto& [id, l] : live_) {
      if (l->job.state == JobState::kRunning) {
        l->remote_at_shutdown = l->job.remote();
        l->shutdown_cancel = true;
        l->cancel = true;
      }
    }
  }
  for (auto& l : dropped) {
    store_->UpdateRun(RunOf(l->job, JobState::kInterrupted));
    EmitJob(l, /*persist=*/true);
  }
  int interrupted = static_cast<int>(dropped.size());
  std::vector<std::shared_ptr<Live>> stragglers;
  {
    std::unique_lock<std::mutex> lock(mu_);
    idle_cv_.wait_for(lock, std::chrono::duration<double>(grace_s), [&] { return running_ == 0; });
    stopping_ = true;
    for (auto& [id, l] : live_) {
      if (l->shutdown_cancel && l->job.state == JobState::kInterrupted) ++interrupted;
      if (l->job.state == JobState::kRunning && !l->detached && !l->remote_at_shutdown) {
        l->job.state = JobState::kInterrupted;
        l->job.error_code = StatusCode::kAborted;
        l->job.error = "the server shut down while the job ran (grace period over)";
        l->job.finished_unix_s = UnixNow();
        stragglers.push_back(l);
      }
    }
  }
  cv_.notify_all();
  for (auto& l : stragglers) {
    store_->UpdateRun(RunOf(l->job, JobState::kInterrupted));
    EmitJob(l, /*persist=*/true);
  }
  interrupted += static_cast<int>(stragglers.size());
  if (stragglers.empty()) {
    for (std::thread& t : threads_) t.join();
    threads_.clear();
  } else {
    stragglers_ = true;  // The destructor joins them.
  }
  return interrupted;
}

JobRunner::JobRunner(Store* store, const JobRunnerOptions& options)
    : impl_(std::make_unique<JobRunnerImpl>(store, options)) {}
JobRunner::~JobRunner() = default;
Status JobRunner::Start() { return impl_->Start(); }
StatusOr<JobRecord> JobRunner::Submit(const JobSubmission& submission, JobBody body) {
  return impl_->Submit(submission, std::move(body));
}
Status JobRunner::Adopt(const JobRecord& job, JobBody body) {
  return impl_->Adopt(job, std::move(body));
}
StatusOr<JobRecord> JobRunner::Get(int64_t id, bool with_request) {
  return impl_->Get(id, with_request);
}
std::optional<JobRecord> JobRunner::GetLive(int64_t id) {
  return impl_->GetLive(id, /*with_request=*/false);
}
StatusOr<JobRecord> JobRunner::Cancel(int64_t id) { return impl_->Cancel(id); }
Status JobRunner::EventsAfter(int64_t id, int64_t after_sequence, size_t max,
                              std::vector<JobEventRecord>* events, bool* ended) {
  return impl_->EventsAfter(id, after_sequence, max, events, ended);
}
int64_t JobRunner::Subscribe(int64_t id, std::function<void()> fn) {
  return impl_->Subscribe(id, std::move(fn));
}
void JobRunner::Unsubscribe(int64_t token) { impl_->Unsubscribe(token); }
int JobRunner::Shutdown(double grace_s) { return impl_->Shutdown(grace_s); }
bool JobRunner::has_stragglers() const { return impl_->has_stragglers(); }
int JobRunner::workers() const { return impl_->options().workers; }
int JobRunner::queue_limit() const { return impl_->options().queue_limit; }
int JobRunner::max_queued_per_principal() const {
  return impl_->options().max_queued_per_principal;
}

}  // namespace driftlab

#include "server/slurm_executor.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "server/auth.h"

namespace driftlab {
namespace {

// Runs `argv` (no shell) with `input` on stdin; its stdout and stderr. Kills it after
// `timeout_s`. The exit status is the return value (-1: could not run or killed).
int RunCommand(const std::vector<std::string>& argv, const std::string& input, double timeout_s,
               std::string* out, std::string* err) {
  int in_pipe[2], out_pipe[2], err_pipe[2];
  if (pipe2(in_pipe, O_CLOEXEC) != 0) return -1;
  if (pipe2(out_pipe, O_CLOEXEC) != 0 || pipe2(err_pipe, O_CLOEXEC) != 0) return -1;
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  const pid_t pid = fork();
  if (pid < 0) return -1;
  if (pid == 0) {
    dup2(in_pipe[0], 0);
    dup2(out_pipe[1], 1);
    dup2(err_pipe[1], 2);
    execvp(args[0], args.data());
    const char* msg = "cannot run the command: ";
    (void)!write(2, msg, std::strlen(msg));
    (void)!write(2, std::strerror(errno), std::strlen(std::strerror(errno)));
    _exit(127);
  }
  close(in_pipe[0]);
  close(out_pipe[1]);
  close(err_pipe[1]);
  size_t written = 0;
  fcntl(in_pipe[1], F_SETFL, O_NONBLOCK);
  if (input.empty()) {
    close(in_pipe[1]);
    in_pipe[1] = -1;
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  int open_fds = 2;
  char buf[4096];
  while (open_fds > 0 || in_pipe[1] >= 0) {
    pollfd fds[3];
    int n = 0;
    if (out_pipe[0] >= 0) fds[n++] = {out_pipe[0], POLLIN, 0};
    if (err_pipe[0] >= 0) fds[n++] = {err_pipe[0], POLLIN, 0};
    if (in_pipe[1] >= 0) fds[n++] = {in_pipe[1], POLLOUT, 0};
    const int left_ms = static_cast<int>(std::chrono::duration_cast<std::chrono::milliseconds>(
                                             deadline - std::chrono::steady_clock::now())
                                             .count());
    if (left_ms <= 0 || poll(fds, n, left_ms) < 0) {
      if (errno == EINTR && left_ms > 0) continue;
      kill(pid, SIGKILL);
      break;
    }
    for (int i = 0; i < n; ++i) {
      if (!fds[i].revents) continue;
      if (fds[i].fd == in_pipe[1]) {
        const ssize_t w = write(in_pipe[1], input.data() + written, input.size() - written);
        if (w > 0) written += static_cast<size_t>(w);
        if (w < 0 || written == input.size()) {
          close(in_pipe[1]);
          in_pipe[1] = -1;
        }
        continue;
      }
      const ssize_t r = read(fds[i].fd, buf, sizeof buf);
      if (r > 0) {
        (fds[i].fd == out_pipe[0] ? out : err)->append(buf, static_cast<size_t>(r));
      } else {
        close(fds[i].fd);
        (fds[i].fd == out_pipe[0] ? out_pipe[0] : err_pipe[0]) = -1;
        --open_fds;
      }
    }
  }
  if (in_pipe[1] >= 0) close(in_pipe[1]);
  if (out_pipe[0] >= 0) close(out_pipe[0]);
  if (err_pipe[0] >= 0) close(err_pipe[0]);
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

std::string Trimmed(std::string s) {
  while (!s.empty() && std::isspace(static_cast<unsigned char>(s.back()))) s.pop_back();
  size_t i = 0;
  while (i < s.size() && std::isspace(static_cast<unsigned char>(s[i]))) ++i;
  return s.substr(i);
}

class RealSlurmCommands final : public SlurmCommands {
 public:
  StatusOr<std::string> Submit(const std::vector<std::string>& args,
                               const std::string& script) override {
    std::vector<std::string> argv = {"sbatch"};
    argv.insert(argv.end(), args.begin(), args.end());
    std::string out, err;
    const int rc = RunCommand(argv, script, 60, &out, &err);
    if (rc != 0) {
      return Status::Unavailable("sbatch failed (exit " + std::to_string(rc) +
                                 "): " + Trimmed(err.empty() ? out : err));
    }
    // --parsable: "ID" or "ID;CLUSTER".
    std::string id = Trimmed(out.substr(0, out.find(';')));
    if (id.empty() || id.find_first_not_of("0123456789_") != std::string::npos) {
      return Status::Internal("sbatch printed no job id: " + Trimmed(out));
    }
    return id;
  }

  Status Cancel(const std::string& job_id) override {
    std::string out, err;
    const int rc = RunCommand({"scancel", job_id}, "", 60, &out, &err);
    if (rc != 0) return Status::Unavailable("scancel " + job_id + " failed: " + Trimmed(err));
    return Status::Ok();
  }

  StatusOr<std::map<std::string, JobInfo>> Query(const std::vector<std::string>& ids) override {
    std::map<std::string, JobInfo> found;
    if (ids.empty()) return found;
    std::string list;
    for (const std::string& id : ids) list += (list.empty() ? "" : ",") + id;
    std::string out, err;
    const int rc = RunCommand(
        {"squeue", "--noheader", "--states=all", "--jobs=" + list, "--format=%i|%T|%r|%N"}, "", 60,
        &out, &err);
    if (rc != 0) {
      // One id Slurm has purged makes squeue refuse the whole list: ask one by one.
      if (err.find("Invalid job id") != std::string::npos) {
        if (ids.size() == 1) return found;
        for (const std::string& id : ids) {
          StatusOr<std::map<std::string, JobInfo>> one = Query({id});
          if (!one.ok()) return one.status();
          found.insert(one->begin(), one->end());
        }
        return found;
      }
      return Status::Unavailable("squeue failed (exit " + std::to_string(rc) +
                                 "): " + Trimmed(err));
    }
    std::istringstream lines(out);
    std::string line;
    while (std::getline(lines, line)) {
      std::vector<std::string> f;
      std::stringstream ls(line);
      std::string part;
      while (std::getline(ls, part, '|')) f.push_back(Trimmed(part));
      if (f.size() < 2) continue;
      JobInfo info;
      info.state = f[1];
      if (f.size() > 2 && f[2] != "None") info.reason = f[2];
      if (f.size() > 3 && f[3] != "(null)") info.node = f[3];
      found[f[0]] = info;
    }
    return found;
  }
};

// 'text' for a POSIX shell.
std::string ShellQuote(const std::string& s) {
  std::string out = "'";
  for (char c : s) {
    if (c == '\'') {
      out += "'\\''";
    } else {
      out += c;
    }
  }
  return out + "'";
}

std::string SelfExecutable() {
  std::error_code ec;
  std::filesystem::path p = std::filesystem::read_symlink("/proc/self/exe", ec);
  return ec ? "driftlabd" : p.string();
}

}  // namespace

std::unique_ptr<SlurmCommands> NewSlurmCommands() { return std::make_unique<RealSlurmCommands>(); }

bool SlurmStateEnded(const std::string& state) {
  static const char* const kEnded[] = {"COMPLETED", "COMPLETING",    "CANCELLED",    "FAILED",
                                       "TIMEOUT",   "NODE_FAIL",     "PREEMPTED",    "BOOT_FAIL",
                                       "DEADLINE",  "OUT_OF_MEMORY", "SPECIAL_EXIT", "REVOKED"};
  for (const char* e : kEnded) {
    if (state.rfind(e, 0) == 0) return true;  // "CANCELLED by 0" in some versions.
  }
  return false;
}

Status SlurmExecutorOptions::IsValid() const {
  if (advertise.empty() || advertise.rfind(':') == std::string::npos) {
    return Status::InvalidArgument(
               "--executor slurm needs --advertise HOST:PORT: the address at which the nodes "
               "reach this server")
        .WithField("advertise");
  }
  if (shared_dir.empty()) {
    return Status::InvalidArgument("--executor slurm needs --shared-dir DIR")
        .WithField("shared_dir");
  }
  if (!(heartbeat_s > 0 && heartbeat_s <= 3600)) {
    return OutOfRange("--worker-heartbeat", "", heartbeat_s, "(0, 3600] s")
        .WithField("heartbeat_s");
  }
  if (!(heartbeat_timeout_s >= 2 * heartbeat_s)) {
    return Status::InvalidArgument("--worker-timeout " + FormatNumber(heartbeat_timeout_s) +
                                   " s must be at least twice --worker-heartbeat (" +
                                   FormatNumber(heartbeat_s) + " s)")
        .WithField("heartbeat_timeout_s");
  }
  if (!(poll_s > 0 && poll_s <= 600)) {
    return OutOfRange("--slurm-poll", "", poll_s, "(0, 600] s").WithField("poll_s");
  }
  for (const std::string& a : sbatch_options) {
    if (a.empty() || a[0] != '-') {
      return Status::InvalidArgument("--slurm-option " + QuoteInput(a) +
                                     ": give an sbatch option, e.g. --slurm-option=--qos=long")
          .WithField("sbatch_options");
    }
  }
  return Status::Ok();
}

// ----- WorkerHub --------------------------------------------------------------------------------

std::shared_ptr<WorkerAttempt> WorkerHub::Register(int64_t job_id, JobContext* ctx,
                                                   const std::string& token_sha256) {
  auto a = std::make_shared<WorkerAttempt>();
  a->job_id = job_id;
  a->ctx = ctx;
  a->token_sha256 = token_sha256;
  std::lock_guard<std::mutex> lock(mu_);
  attempts_[job_id] = a;
  return a;
}

void WorkerHub::Unregister(int64_t job_id, const std::shared_ptr<WorkerAttempt>& attempt) {
  std::shared_ptr<WorkerAttempt> held;
  {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = attempts_.find(job_id);
    if (it == attempts_.end() || it->second != attempt) return;
    held = it->second;
    attempts_.erase(it);
  }
  // A report being applied holds the attempt's lock: after this, none uses its ctx.
  std::lock_guard<std::mutex> lock(held->mu);
  held->ctx = nullptr;
}

std::shared_ptr<WorkerAttempt> WorkerHub::Find(int64_t job_id, const std::string& token) const {
  std::shared_ptr<WorkerAttempt> a;
  {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = attempts_.find(job_id);
    if (it != attempts_.end()) a = it->second;
  }
  const std::string hash = Sha256Hex(token);
  if (!a || !ConstantTimeEquals(hash, a->token_sha256)) return nullptr;
  return a;
}

size_t WorkerHub::size() const {
  std::lock_guard<std::mutex> lock(mu_);
  return attempts_.size();
}

// ----- SlurmExecutor ---------------------------------------------------------------------------

SlurmExecutor::SlurmExecutor(const SlurmExecutorOptions& options,
                             std::unique_ptr<SlurmCommands> commands, WorkerHub* hub)
    : options_(options), commands_(std::move(commands)), hub_(hub) {
  worker_command_ = options_.worker_command.empty() ? SelfExecutable() : options_.worker_command;
  hub_->heartbeat_s = options_.heartbeat_s;
}

SlurmExecutor::~SlurmExecutor() { Stop(); }

Status SlurmExecutor::Start() {
  if (Status s = options_.IsValid(); !s.ok()) return s;
  std::error_code ec;
  for (const char* sub : {"runs", "jobs"}) {
    std::filesystem::create_directories(std::filesystem::path(options_.shared_dir) / sub, ec);
    if (ec) {
      return Status::InvalidArgument("--shared-dir " + options_.shared_dir + ": cannot create " +
                                     sub + "/: " + ec.message())
          .WithField("shared_dir");
    }
  }
  std::lock_guard<std::mutex> lock(poll_mu_);
  if (!poller_.joinable()) poller_ = std::thread([this] { PollLoop(); });
  return Status::Ok();
}

void SlurmExecutor::Stop() {
  {
    std::lock_guard<std::mutex> lock(poll_mu_);
    stop_ = true;
  }
  poll_cv_.notify_all();
  if (poller_.joinable()) poller_.join();
}

void SlurmExecutor::Track(const std::string& id) {
  {
    std::lock_guard<std::mutex> lock(poll_mu_);
    tracked_[id] = Tracked();
  }
  poll_cv_.notify_all();  // Poll now: the new job's state.
}

void SlurmExecutor::Untrack(const std::string& id) {
  std::lock_guard<std::mutex> lock(poll_mu_);
  tracked_.erase(id);
}

bool SlurmExecutor::Polled(const std::string& id, SlurmCommands::JobInfo* info, bool* known) {
  std::lock_guard<std::mutex> lock(poll_mu_);
  auto it = tracked_.find(id);
  if (it == tracked_.end() || !it->second.polled) return false;
  *info = it->second.info;
  *known = it->second.known;
  return true;
}

void SlurmExecutor::PollLoop() {
  std::unique_lock<std::mutex> lock(poll_mu_);
  while (!stop_) {
    std::vector<std::string> ids;
    for (const auto& [id, t] : tracked_) ids.push_back(id);
    if (!ids.empty()) {
      lock.unlock();
      StatusOr<std::map<std::string, SlurmCommands::JobInfo>> found = commands_->Query(ids);
      lock.lock();
      if (found.ok()) {
        poll_error_.clear();
        for (const std::string& id : ids) {
          auto t = tracked_.find(id);
          if (t == tracked_.end()) continue;  // Untracked meanwhile.
          auto f = found->find(id);
          t->second.polled = true;
          t->second.known = f != found->end();
          if (f != found->end()) t->second.info = f->second;
        }
      } else {
        poll_error_ = found.status().message();  // Kept; the jobs' states stay as they were.
      }
    }
    poll_cv_.wait_for(lock, std::chrono::duration<double>(options_.poll_s));
  }
}

JobResources SlurmExecutor::DeriveResources(const ExecutableJob& job) {
  JobResources r = job.resources;
  switch (job.kind) {
    case JobKind::kPlan:
      if (r.cpus == 0) r.cpus = std::max(1, job.planner_threads);
      if (r.memory_mib == 0) r.memory_mib = 2048;
      if (r.time_limit_s == 0) r.time_limit_s = 2 * 3600;
      break;
    case JobKind::kTrain:
      // The sequential loop uses one core for BLAS and one for the env; overlap two threads.
      if (r.cpus == 0) r.cpus = 2;
      if (r.memory_mib == 0) r.memory_mib = 4096;
      if (r.time_limit_s == 0) r.time_limit_s = 24 * 3600;
      break;
    default:
      if (r.cpus == 0) r.cpus = 1;
      if (r.memory_mib == 0) r.memory_mib = 2048;
      if (r.time_limit_s == 0) r.time_limit_s = 4 * 3600;
      break;
  }
  return r;
}

std::vector<std::string> SlurmExecutor::SbatchArgs(const ExecutableJob& job, int64_t job_id,
                                                   const std::string& job_dir) const {
  const JobResources r = DeriveResources(job);
  std::vector<std::string> args = {
      "--parsable", "--job-name=driftlab-" + std::to_string(job_id),
      // A node failure ends the job (interrupted, resumable) instead of starting the same batch
      // script again behind the executor's back.
      "--no-requeue", "--cpus-per-task=" + std::to_string(r.cpus),
      "--mem=" + std::to_string(r.memory_mib) + "M",
      // Slurm's minutes, rounded up.
      "--time=" + std::to_string((r.time_limit_s + 59) / 60),
      "--output=" + job_dir + "/slurm-%j.out", "--chdir=" + job_dir, "--comment=" + job.label};
  if (!options_.partition.empty()) args.push_back("--partition=" + options_.partition);
  if (!options_.account.empty()) args.push_back("--account=" + options_.account);
  args.insert(args.end(), options_.sbatch_options.begin(), options_.sbatch_options.end());
  return args;
}

std::string SlurmExecutor::BatchScript(int64_t job_id, const std::string& token_file) const {
  std::string cmd = "exec " + ShellQuote(worker_command_) + " worker --server " +
                    ShellQuote(options_.advertise) + " --job " + std::to_string(job_id) +
                    " --token-file " + ShellQuote(token_file);
  if (!options_.worker_ca_file.empty()) cmd += " --ca " + ShellQuote(options_.worker_ca_file);
  if (!options_.tls_server_name.empty()) {
    cmd += " --tls-server-name " + ShellQuote(options_.tls_server_name);
  }
  return "#!/bin/sh\n# driftlab job " + std::to_string(job_id) + " (docs/cluster.md)\n" + cmd +
         "\n";
}

Status SlurmExecutor::Execute(const ExecutableJob& job, JobContext& ctx) {
  const int64_t id = ctx.job_id();
  const std::string job_dir =
      (std::filesystem::path(options_.shared_dir) / "jobs" / std::to_string(id)).string();
  std::error_code ec;
  std::filesystem::create_directories(job_dir, ec);
  if (ec) return Status::Internal(job_dir + ": cannot create: " + ec.message());
  // Only this user (whom the batch jobs run as) looks inside: the token and the output.
  std::filesystem::permissions(job_dir, std::filesystem::perms::owner_all,
                               std::filesystem::perm_options::replace, ec);
  // The worker's token: a file only this user reads, on the shared directory (sbatch's
  // environment may not be exported to the job, and a command line is visible to all).
  const std::string token = RandomToken();
  const std::string token_file = job_dir + "/worker-token";
  {
    std::filesystem::remove(token_file, ec);
    const int fd = open(token_file.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
    if (fd < 0) return Status::Internal(token_file + ": cannot write: " + std::strerror(errno));
    const std::string line = token + "\n";
    const bool ok = write(fd, line.data(), line.size()) == static_cast<ssize_t>(line.size());
    close(fd);
    if (!ok) return Status::Internal(token_file + ": cannot write");
  }
  std::shared_ptr<WorkerAttempt> attempt = hub_->Register(id, &ctx, Sha256Hex(token));
  ctx.SetResult([&](JobRecord& j) {
    j.executor = "slurm";
    j.attempt += 1;
    j.worker_token_sha256 = attempt->token_sha256;
    j.slurm_job_id.clear();
    j.slurm_state = "SUBMITTING";
    j.slurm_reason.clear();
    j.node.clear();
    j.last_heartbeat_unix_s = 0;
  });
  StatusOr<std::string> slurm_id =
      commands_->Submit(SbatchArgs(job, id, job_dir), BatchScript(id, token_file));
  if (!slurm_id.ok()) {
    hub_->Unregister(id, attempt);
    std::filesystem::remove(token_file, ec);
    ctx.SetResult([](JobRecord& j) { j.slurm_state.clear(); });
    return slurm_id.status();
  }
  ctx.SetResult([&](JobRecord& j) {
    j.slurm_job_id = *slurm_id;
    j.slurm_state = "PENDING";
  });
  ctx.Progress(0.0, "submitted to Slurm as batch job " + *slurm_id);
  const Status st = Watch(*slurm_id, attempt, ctx);
  return st;
}

Status SlurmExecutor::Reattach(const JobRecord& job, JobContext& ctx) {
  if (job.worker_token_sha256.empty() || job.slurm_job_id.empty()) {
    return Status::Aborted("jobs/" + std::to_string(job.id) + " has no batch job to re-attach to");
  }
  std::shared_ptr<WorkerAttempt> attempt = hub_->Register(job.id, &ctx, job.worker_token_sha256);
  ctx.Progress(job.progress, "re-attached to Slurm batch job " + job.slurm_job_id +
                                 (job.progress_text.empty() ? "" : "; " + job.progress_text));
  return Watch(job.slurm_job_id, attempt, ctx);
}

Status SlurmExecutor::Watch(const std::string& slurm_id,
                            const std::shared_ptr<WorkerAttempt>& attempt, JobContext& ctx) {
  const int64_t id = ctx.job_id();
  Track(slurm_id);
  const std::string token_file =
      (std::filesystem::path(options_.shared_dir) / "jobs" / std::to_string(id) / "worker-token")
          .string();
  // Every way out, an exception's too, ends the attempt: no report reaches ctx after it.
  struct Attempt {
    SlurmExecutor* self;
    const std::string& slurm_id;
    const std::shared_ptr<WorkerAttempt>& attempt;
    ~Attempt() {
      self->Untrack(slurm_id);
      self->hub_->Unregister(attempt->job_id, attempt);
    }
  } guard{this, slurm_id, attempt};
  auto done = [&](Status st) {
    std::error_code ec;
    std::filesystem::remove(token_file, ec);
    return st;
  };
  SlurmCommands::JobInfo shown;
  double running_since = 0, ended_at = 0, cancelled_at = 0, persisted_heartbeat = 0;
  double last_poll_ok = UnixNow();
  bool scancelled = false;
  for (;;) {
    double last_report = 0;
    {
      std::unique_lock<std::mutex> lock(attempt->mu);
      attempt->cv.wait_for(lock, std::chrono::milliseconds(250), [&] { return attempt->finished; });
      if (attempt->finished) {
        const Status st = attempt->final_status;
        const double last = attempt->last_report_unix_s;
        lock.unlock();
        // The worker exits right after its last report: show the batch job's own end
        // (COMPLETED, FAILED when the worker failed, CANCELLED after scancel), waiting a few
        // polls for it (not while the server shuts down: the end is recorded first).
        // COMPLETING is not that end: Slurm is still reaping the job's processes.
        const double until = UnixNow() + 2 * options_.poll_s + 5.0;
        SlurmCommands::JobInfo info;
        bool known = true;
        while (UnixNow() < until && !ctx.shutting_down()) {
          if (Polled(slurm_id, &info, &known) &&
              (!known || (SlurmStateEnded(info.state) && info.state.rfind("COMPLETING", 0) != 0))) {
            break;
          }
          std::this_thread::sleep_for(std::chrono::milliseconds(100));
        }
        const bool polled = Polled(slurm_id, &info, &known) && known;
        ctx.SetResult([&](JobRecord& j) {
          if (polled) {
            j.slurm_state = info.state;
            j.slurm_reason = info.reason;
            if (!info.node.empty()) j.node = info.node;
          }
          j.last_heartbeat_unix_s = last;
        });
        return done(st);
      }
      last_report = attempt->last_report_unix_s;
    }
    const double now = UnixNow();
    if (ctx.cancelled()) {
      if (ctx.shutting_down()) {
        // The batch job runs on; the next server re-attaches (its worker retries meanwhile).
        ctx.Detach();
        return Status::Cancelled("detached at shutdown");
      }
      if (!scancelled) {
        {
          std::lock_guard<std::mutex> lock(attempt->mu);
          attempt->stop = true;
        }
        // Slurm signals the worker (SIGTERM), which stops at its body's next check; should
        // scancel fail, the worker's next report is answered with stop.
        (void)commands_->Cancel(slurm_id);
        scancelled = true;
        cancelled_at = now;
      }
    }
    // A worker that has reported and then fell silent is lost, whatever squeue says (or
    // whether it answers at all).
    auto lost = [&](double heard, const std::string& node) {
      (void)commands_->Cancel(slurm_id);
      return done(Status::Aborted("no report from the worker of Slurm batch job " + slurm_id +
                                  (node.empty() ? "" : " on " + node) + " for " +
                                  FormatNumber(std::round(now - heard)) + " s (--worker-timeout " +
                                  FormatNumber(options_.heartbeat_timeout_s) +
                                  " s); cancelled it"));
    };
    SlurmCommands::JobInfo info;
    bool known = true;
    const std::string poll_error = PollError();
    if (poll_error.empty()) last_poll_ok = now;
    if (Polled(slurm_id, &info, &known)) {
      if (!known) info.state = "GONE";
      if (!poll_error.empty()) info.reason = "squeue: " + poll_error;
      if (info.state != shown.state || info.reason != shown.reason || info.node != shown.node ||
          last_report - persisted_heartbeat >= options_.heartbeat_s) {
        shown = info;
        persisted_heartbeat = last_report;
        ctx.SetResult([&](JobRecord& j) {
          j.slurm_state = info.state;
          j.slurm_reason = info.reason;
          if (!info.node.empty()) j.node = info.node;
          if (last_report > 0) j.last_heartbeat_unix_s = last_report;
        });
      }
      const bool ended = !known || SlurmStateEnded(info.state);
      if (ended) {
        if (ended_at == 0) ended_at = now;
        if (now - ended_at >= options_.end_grace_s) {
          if (scancelled) {
            return done(Status::Cancelled("cancelled by a client (scancel " + slurm_id + ")"));
          }
          return done(Status::Aborted("Slurm batch job " + slurm_id + " ended (" +
                                      (known ? info.state : "no longer known") +
                                      (shown.node.empty() ? "" : " on " + shown.node) +
                                      ") without its worker reporting the end; see " +
                                      options_.shared_dir + "/jobs/" + std::to_string(id) +
                                      "/slurm-" + slurm_id + ".out"));
        }
      } else if (info.state == "RUNNING") {
        if (running_since == 0) running_since = now;
        const double heard = std::max(last_report, running_since);
        if (now - heard > options_.heartbeat_timeout_s) return lost(heard, info.node);
      } else {
        running_since = 0;  // Suspended, requeued, ...: the clock starts again when it runs.
      }
    } else if (last_report > 0 && now - last_report > options_.heartbeat_timeout_s) {
      return lost(last_report, shown.node);
    }
    // Slurm has not answered for long and the worker not at all: nothing says it still runs.
    if (now - last_poll_ok > std::max(600.0, 10 * options_.heartbeat_timeout_s) &&
        (last_report == 0 || now - last_report > options_.heartbeat_timeout_s)) {
      return done(Status::Aborted(
          "squeue has failed for " + FormatNumber(std::round(now - last_poll_ok)) + " s (" +
          poll_error + ") and the worker of Slurm batch job " + slurm_id + " does not report"));
    }
    if (scancelled && now - cancelled_at > 120.0) {
      return done(Status::Cancelled("cancelled by a client; Slurm batch job " + slurm_id +
                                    " did not end within 120 s of scancel"));
    }
  }
}

std::string SlurmExecutor::PollError() {
  std::lock_guard<std::mutex> lock(poll_mu_);
  return poll_error_;
}

}  // namespace driftlab

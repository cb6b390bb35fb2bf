#include "server/sessions.h"

#include <cmath>
#include <sstream>
#include <thread>

namespace driftlab {

namespace {
int StepThreads(const SessionLimits& l) {
  if (l.step_threads >= 0) return l.step_threads;
  return std::max(0, static_cast<int>(std::thread::hardware_concurrency()) - 1);
}
// Envs per chunk of a parallel batch: an env step is ~5 us, a hand-off ~1 us.
constexpr size_t kEnvsPerChunk = 16;
}  // namespace

SessionManager::SessionManager(const SessionLimits& limits)
    : limits_(limits), pool_(StepThreads(limits)) {}

struct SessionManager::Session {
  std::mutex mu;
  std::vector<std::unique_ptr<DriftEnv>> envs;
  std::vector<uint8_t> ready;       // Reset and not ended.
  std::vector<uint64_t> next_seed;  // Seed of each env's next reset.
  std::vector<StepResult> results;  // Per env, reused across steps.
  std::vector<std::vector<double>> reset_obs;
  std::vector<uint8_t> reset;       // Per env: auto-reset in this step.
  bool auto_reset = false;
  double last_used_s = 0.0;
  bool closed = false;
};

StatusOr<SessionInfo> SessionManager::Create(const SessionSpec& spec, double now_s) {
  if (spec.num_envs < 1 || spec.num_envs > limits_.max_envs_per_session) {
    return Status::InvalidArgument("num_envs = " + std::to_string(spec.num_envs) +
                                   " is out of range [1, " +
                                   std::to_string(limits_.max_envs_per_session) + "]");
  }
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (static_cast<int>(sessions_.size()) >= limits_.max_sessions) {
      return Status::ResourceExhausted("the server has " + std::to_string(sessions_.size()) +
                                       " open sessions, its limit; close one first");
    }
  }
  auto s = std::make_shared<Session>();
  for (int i = 0; i < spec.num_envs; ++i) {
    StatusOr<std::unique_ptr<DriftEnv>> env = DriftEnv::Create(spec.track, spec.reference, spec.env);
    if (!env.ok()) return env.status();
    s->envs.push_back(std::move(env).value());
    s->next_seed.push_back(spec.seed + static_cast<uint64_t>(i));
  }
  s->ready.assign(spec.num_envs, 0);
  s->auto_reset = spec.auto_reset;
  s->last_used_s = now_s;
  std::lock_guard<std::mutex> lock(mu_);
  if (static_cast<int>(sessions_.size()) >= limits_.max_sessions) {
    return Status::ResourceExhausted("the server has " + std::to_string(sessions_.size()) +
                                     " open sessions, its limit; close one first");
  }
  SessionInfo info;
  info.id = "sess-" + std::to_string(next_++);
  info.observation_spec = s->envs[0]->observation_spec();
  info.action_spec = s->envs[0]->action_spec();
  info.control_period_s = s->envs[0]->config().control_dt_s;
  s->last_used_s = now_s;
  sessions_[info.id] = s;
  return info;
}

StatusOr<std::shared_ptr<SessionManager::Session>> SessionManager::Find(const std::string& id,
                                                                        double now_s) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = sessions_.find(id);
  if (it == sessions_.end()) {
    return Status::NotFound("session_id '" + id + "' is not open (never created, closed, or expired)");
  }
  it->second->last_used_s = now_s;
  return it->second;
}

Status SessionManager::Reset(const std::string& id, const std::vector<int>& env_indices,
                             std::optional<uint64_t> seed, double now_s,
                             std::vector<double>* observations, int* obs_dim) {
  StatusOr<std::shared_ptr<Session>> found = Find(id, now_s);
  if (!found.ok()) return found.status();
  Session& s = **found;
  std::lock_guard<std::mutex> lock(s.mu);
  if (s.closed) return Status::NotFound("session_id '" + id + "' is closed");
  const int n = static_cast<int>(s.envs.size());
  std::vector<int> list = env_indices;
  if (list.empty()) {
    for (int i = 0; i < n; ++i) list.push_back(i);
  }
  if (static_cast<int>(list.size()) > n) {
    return Status::InvalidArgument("env_indices has " + std::to_string(list.size()) +
                                   " entries; the session has " + std::to_string(n) + " envs");
  }
  std::vector<uint8_t> seen(n, 0);
  for (size_t k = 0; k < list.size(); ++k) {
    if (list[k] >= 0 && list[k] < n && seen[list[k]]++) {
      return Status::InvalidArgument("env_indices[" + std::to_string(k) + "] = " +
                                     std::to_string(list[k]) + " is listed twice");
    }
    if (list[k] < 0 || list[k] >= n) {
      return Status::InvalidArgument("env_indices[" + std::to_string(k) + "] = " +
                                     std::to_string(list[k]) + " is out of range [0, " +
                                     std::to_string(n - 1) + "]");
    }
  }
  *obs_dim = s.envs[0]->observation_spec().size();
  observations->clear();
  observations->reserve(list.size() * *obs_dim);
  std::vector<double> obs;
  for (size_t k = 0; k < list.size(); ++k) {
    const int i = list[k];
    if (seed) s.next_seed[i] = *seed + k;
    s.envs[i]->Reset(s.next_seed[i], &obs);
    // The next reset of this env without a seed continues its own sequence.
    s.next_seed[i] += static_cast<uint64_t>(n);
    s.ready[i] = 1;
    observations->insert(observations->end(), obs.begin(), obs.end());
  }
  return Status::Ok();
}

Status SessionManager::Step(const std::string& id, const double* actions, size_t count,
                            double now_s, StepBatch* out) {
  StatusOr<std::shared_ptr<Session>> found = Find(id, now_s);
  if (!found.ok()) return found.status();
  Session& s = **found;
  std::lock_guard<std::mutex> lock(s.mu);
  if (s.closed) return Status::NotFound("session_id '" + id + "' is closed");
  const size_t n = s.envs.size();
  const BoxSpec& spec = s.envs[0]->action_spec();
  const size_t dim = static_cast<size_t>(spec.size());
  if (count != n * dim) {
    return Status::InvalidArgument("actions has " + std::to_string(count) + " values; this session needs " +
                                   std::to_string(n * dim) + " (" + std::to_string(n) + " envs x " +
                                   std::to_string(dim) + ")");
  }
  for (size_t i = 0; i < count; ++i) {
    const size_t e = i / dim, k = i % dim;
    const double a = actions[i];
    if (!(a >= spec.low[k] && a <= spec.high[k])) {
      std::ostringstream os;
      os << "actions[" << i << "] (env " << e << " " << spec.names[k] << ") = " << a
         << " is outside [" << spec.low[k] << ", " << spec.high[k] << "]";
      return Status::InvalidArgument(os.str());
    }
  }
  for (size_t e = 0; e < n; ++e) {
    if (!s.ready[e]) {
      return Status::FailedPrecondition("env " + std::to_string(e) +
                                        " has no running episode (never reset, or it ended); "
                                        "call Reset");
    }
  }
  const int obs_dim = s.envs[0]->observation_spec().size();
  out->obs_dim = obs_dim;
  out->observations.resize(n * obs_dim);
  for (auto* v : {&out->rewards, &out->lap_time_s, &out->progress_m, &out->speed_mps,
                  &out->sideslip_rad, &out->time_s}) {
    v->resize(n);
  }
  out->terminated.resize(n);
  out->truncated.resize(n);
  out->end_reasons.resize(n);
  out->final_observations.clear();
  s.results.resize(n);
  s.reset_obs.resize(n);
  s.reset.assign(n, 0);
  std::vector<uint8_t>& reset = s.reset;
  // Each env writes only its own slots, so the batch steps in parallel and stays deterministic.
  auto step_one = [&](size_t e) {
    DriftEnv& env = *s.envs[e];
    StepResult& r = s.results[e];
    // Validated above (actions in range, episode running): Step cannot fail here.
    (void)env.Step(actions + e * dim, static_cast<int>(dim), &r);
    out->rewards[e] = r.reward;
    out->terminated[e] = r.terminated;
    out->truncated[e] = r.truncated;
    out->end_reasons[e] = r.end_reason;
    out->lap_time_s[e] = r.info.lap_time_s;
    out->progress_m[e] = r.info.progress_m;
    out->speed_mps[e] = r.info.speed_mps;
    out->sideslip_rad[e] = r.info.sideslip_rad;
    out->time_s[e] = r.info.time_s;
    const std::vector<double>* next = &r.observation;
    if (r.terminated || r.truncated) {
      if (s.auto_reset) {
        env.Reset(s.next_seed[e], &s.reset_obs[e]);
        s.next_seed[e] += n;
        next = &s.reset_obs[e];
        reset[e] = 1;
      } else {
        s.ready[e] = 0;
      }
    }
    std::copy(next->begin(), next->end(), out->observations.begin() + e * obs_dim);
  };
  pool_.Run(n, kEnvsPerChunk, step_one);
  for (size_t e = 0; e < n; ++e) {
    if (reset[e]) {
      const std::vector<double>& last = s.results[e].observation;
      out->final_observations.insert(out->final_observations.end(), last.begin(), last.end());
    }
  }
  return Status::Ok();
}

Status SessionManager::Close(const std::string& id) {
  std::shared_ptr<Session> s;
  {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = sessions_.find(id);
    if (it == sessions_.end()) return Status::NotFound("session_id '" + id + "' is not open");
    s = it->second;
    sessions_.erase(it);
  }
  std::lock_guard<std::mutex> lock(s->mu);
  s->closed = true;
  return Status::Ok();
}

int SessionManager::ExpireIdle(double now_s) {
  std::lock_guard<std::mutex> lock(mu_);
  int n = 0;
  for (auto it = sessions_.begin(); it != sessions_.end();) {
    if (now_s - it->second->last_used_s > limits_.idle_timeout_s) {
      it = sessions_.erase(it);
      ++n;
    } else {
      ++it;
    }
  }
  return n;
}

int SessionManager::open() const {
  std::lock_guard<std::mutex> lock(mu_);
  return static_cast<int>(sessions_.size());
}

}  // namespace driftlab

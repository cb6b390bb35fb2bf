#include "server/sessions.h"

#include <algorithm>
#include <cstdio>
#include <map>
#include <mutex>
#include <random>
#include <thread>
#include <utility>

#include "base/parallel.h"

namespace driftlab {

namespace {
int StepThreads(const SessionLimits& l) {
  if (l.step_threads >= 0) return l.step_threads;
  return std::max(0, static_cast<int>(std::thread::hardware_concurrency()) - 1);
}

Status TooManySessions(size_t open) {
  return Status::ResourceExhausted("the server has " + std::to_string(open) +
                                   " open sessions, its limit; close one first");
}
}  // namespace

struct SessionManager::Impl {
  struct Session {
    std::mutex mu;  // One call on the session at a time.
    std::unique_ptr<VectorEnv> envs;
    std::shared_ptr<const Reference> reference;  // The envs' reference; guarded by mu.
    SessionInfo info;          // Its id, specs and description; last_used_s and steps are
                               // guarded by Impl::mu.
    double last_used_s = 0.0;  // Guarded by Impl::mu.
    bool closed = false;       // Guarded by mu.
  };

  explicit Impl(const SessionLimits& l) : limits(l), pool(StepThreads(l)) {}

  // The open session `id`, marked as used at now_s; NOT_FOUND when it is not open.
  StatusOr<std::shared_ptr<Session>> Find(const std::string& id, double now_s) {
    std::lock_guard<std::mutex> lock(mu);
    auto it = sessions.find(id);
    if (it == sessions.end()) {
      return Status::NotFound(QuoteInput("sessions/" + id, 60) +
                              " is not open (never created, deleted, or expired)");
    }
    it->second->last_used_s = now_s;
    return it->second;
  }

  // OK while the server and `principal` are under their session limits. Needs mu.
  Status CheckQuota(const std::string& principal) const {
    if (static_cast<int>(sessions.size()) >= limits.max_sessions) {
      return TooManySessions(sessions.size());
    }
    if (limits.max_sessions_per_principal > 0) {
      int mine = 0;
      for (const auto& [id, s] : sessions) mine += s->info.principal == principal;
      if (mine >= limits.max_sessions_per_principal) {
        return Status::ResourceExhausted(
            principal + " has " + std::to_string(mine) +
            " open sessions, the most one principal may hold (--max-sessions-per-principal " +
            std::to_string(limits.max_sessions_per_principal) + "); close one first");
      }
    }
    return Status::Ok();
  }

  const SessionLimits limits;
  ParallelFor pool;  // Shared by every session's steps.
  mutable std::mutex mu;
  std::map<std::string, std::shared_ptr<Session>> sessions;
  std::mt19937_64 ids{std::random_device{}()};  // Session ids; guarded by mu.
};

SessionManager::SessionManager(const SessionLimits& limits)
    : impl_(std::make_unique<Impl>(limits)) {}

SessionManager::~SessionManager() = default;

const SessionLimits& SessionManager::limits() const { return impl_->limits; }

StatusOr<SessionInfo> SessionManager::Create(const SessionSpec& spec, double now_s) {
  Impl& m = *impl_;
  if (spec.num_envs < 1 || spec.num_envs > m.limits.max_envs_per_session) {
    return OutOfRange("SessionSpec", "num_envs", spec.num_envs,
                      "[1, " + std::to_string(m.limits.max_envs_per_session) + "]");
  }
  {
    std::lock_guard<std::mutex> lock(m.mu);
    if (Status q = m.CheckQuota(spec.principal); !q.ok()) return q;
  }
  // Build the envs outside the lock; the quota is checked again before the session opens.
  VectorEnvConfig config;
  config.track = spec.track;
  config.reference = spec.reference;
  config.env = spec.env;
  config.num_envs = spec.num_envs;
  config.seed = spec.seed;
  config.auto_reset = spec.auto_reset;
  StatusOr<std::unique_ptr<VectorEnv>> envs = VectorEnv::Create(config, &m.pool);
  if (!envs.ok()) return envs.status();
  auto s = std::make_shared<Impl::Session>();
  s->envs = std::move(envs).value();
  s->reference = spec.reference;
  SessionInfo info;
  info.observation_spec = s->envs->observation_spec();
  info.action_spec = s->envs->action_spec();
  info.control_period_s = s->envs->env_config().control_dt_s;
  std::lock_guard<std::mutex> lock(m.mu);
  if (Status q = m.CheckQuota(spec.principal); !q.ok()) return q;
  do {
    char id[17];
    std::snprintf(id, sizeof id, "%016llx", static_cast<unsigned long long>(m.ids()));
    info.id = id;
  } while (m.sessions.count(info.id) != 0);
  info.num_envs = spec.num_envs;
  info.reference_lap_time_s = spec.reference->total_time_s();
  info.track_length_m = spec.track->length_m();
  info.surface = spec.env.plant.vehicle.surface.name;
  info.created_s = now_s;
  info.description = spec.description;
  info.principal = spec.principal;
  info.track = spec.track;
  s->info = info;
  s->last_used_s = now_s;
  m.sessions[info.id] = s;
  info.last_used_s = now_s;
  return info;
}

Status SessionManager::Reset(const std::string& id, const std::vector<int>& env_indices,
                             std::optional<uint64_t> seed, const SessionResetOptions& options,
                             double now_s, std::vector<double>* observations, int* obs_dim,
                             std::vector<StepInfo>* infos) {
  StatusOr<std::shared_ptr<Impl::Session>> found = impl_->Find(id, now_s);
  if (!found.ok()) return found.status();
  Impl::Session& s = **found;
  std::lock_guard<std::mutex> lock(s.mu);
  if (s.closed) return Status::NotFound("sessions/" + id + " is deleted");
  if (options.reference || options.surface) {
    // Rebuild every env, after checking what the reset will then check, so that an error
    // leaves the session as it was.
    const std::string field = options.surface ? "surface" : "reference";
    const int n = s.envs->num_envs();
    std::vector<int> sorted = env_indices;
    std::sort(sorted.begin(), sorted.end());
    bool all = sorted.empty() || static_cast<int>(sorted.size()) == n;
    for (int k = 0; all && k < static_cast<int>(sorted.size()); ++k) all = sorted[k] == k;
    if (!all) {
      return Status::InvalidArgument(
                 "a new reference or surface is every env's, so the reset must reset them all "
                 "(leave env_indices empty); it lists " +
                 std::to_string(env_indices.size()) + " of " + std::to_string(n))
          .WithField(field);
    }
    std::shared_ptr<const Reference> reference =
        options.reference ? options.reference : s.reference;
    if (Status st = options.start.IsValid(*s.info.track, *reference); !st.ok()) return st;
    EnvConfig config = s.envs->env_config();
    if (options.surface) config.plant.vehicle.surface = *options.surface;
    if (Status st = s.envs->Rebuild(reference, config); !st.ok()) {
      return st.field().empty() ? st.WithField(options.reference ? "reference" : field) : st;
    }
    s.reference = reference;
    std::lock_guard<std::mutex> lock_m(impl_->mu);
    s.info.surface = config.plant.vehicle.surface.name;
    s.info.reference_lap_time_s = reference->total_time_s();
    s.info.description = options.description;
  }
  if (Status st = s.envs->Reset(env_indices, seed, options.start, observations, infos); !st.ok())
    return st;
  *obs_dim = s.envs->observation_spec().size();
  return Status::Ok();
}

Status SessionManager::Step(const std::string& id, const double* actions, size_t count,
                            const std::vector<int>& reset_envs, double now_s, StepBatch* out) {
  StatusOr<std::shared_ptr<Impl::Session>> found = impl_->Find(id, now_s);
  if (!found.ok()) return found.status();
  Impl::Session& s = **found;
  std::lock_guard<std::mutex> lock(s.mu);
  if (s.closed) return Status::NotFound("sessions/" + id + " is deleted");
  Status st = s.envs->Step(actions, count, reset_envs, out);
  if (st.ok()) {
    std::lock_guard<std::mutex> lock_m(impl_->mu);
    ++s.info.steps;
  }
  return st;
}

Status SessionManager::Close(const std::string& id) {
  std::shared_ptr<Impl::Session> s;
  {
    std::lock_guard<std::mutex> lock(impl_->mu);
    auto it = impl_->sessions.find(id);
    if (it == impl_->sessions.end()) {
      return Status::NotFound(QuoteInput("sessions/" + id, 60) + " is not open");
    }
    s = it->second;
    impl_->sessions.erase(it);
  }
  std::lock_guard<std::mutex> lock(s->mu);
  s->closed = true;
  return Status::Ok();
}

int SessionManager::ExpireIdle(double now_s) {
  Impl& m = *impl_;
  std::lock_guard<std::mutex> lock(m.mu);
  int n = 0;
  for (auto it = m.sessions.begin(); it != m.sessions.end();) {
    if (now_s - it->second->last_used_s > m.limits.idle_timeout_s) {
      it = m.sessions.erase(it);
      ++n;
    } else {
      ++it;
    }
  }
  return n;
}

int SessionManager::open() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  return static_cast<int>(impl_->sessions.size());
}

StatusOr<SessionInfo> SessionManager::Get(const std::string& id) const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  auto it = impl_->sessions.find(id);
  if (it == impl_->sessions.end()) {
    return Status::NotFound(QuoteInput("sessions/" + id, 60) + " is not open");
  }
  SessionInfo info = it->second->info;
  info.last_used_s = it->second->last_used_s;
  return info;
}

StatusOr<std::string> SessionManager::OwnerOf(const std::string& id) const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  auto it = impl_->sessions.find(id);
  if (it == impl_->sessions.end()) {
    return Status::NotFound(QuoteInput("sessions/" + id, 60) +
                            " is not open (never created, deleted, or expired)");
  }
  return it->second->info.principal;
}

std::vector<SessionInfo> SessionManager::List(const std::string& after_id, int limit) const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  std::vector<SessionInfo> out;
  for (auto it = impl_->sessions.upper_bound(after_id);
       it != impl_->sessions.end() && static_cast<int>(out.size()) < limit; ++it) {
    out.push_back(it->second->info);
    out.back().last_used_s = it->second->last_used_s;
  }
  return out;
}

}  // namespace driftlab

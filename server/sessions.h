// Simulator sessions: sets of drift environments that a remote client resets and steps. Each
// session holds num_envs envs on one track and reference, stepped together by one call. Idle
// sessions expire; the number open is capped. Proto-free: the service converts.
#ifndef DRIFTLAB_SERVER_SESSIONS_H_
#define DRIFTLAB_SERVER_SESSIONS_H_

#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "server/parallel.h"
#include "sim/env.h"
#include "sim/status.h"

namespace driftlab {

struct SessionLimits {
  int max_sessions = 64;
  int max_envs_per_session = 1024;
  double idle_timeout_s = 600.0;
  // Threads beside the caller that step the envs of a large batch (-1: one per core but one).
  int step_threads = -1;
};

struct SessionSpec {
  std::shared_ptr<const Track> track;
  std::shared_ptr<const Reference> reference;
  EnvConfig env;
  int num_envs = 1;
  uint64_t seed = 1;
  bool auto_reset = false;
};

// One Step of every env of a session. Per-env arrays have num_envs entries; observations are
// row-major [num_envs][obs_dim].
struct StepBatch {
  int obs_dim = 0;
  std::vector<double> observations, rewards, lap_time_s, progress_m, speed_mps, sideslip_rad, time_s;
  std::vector<uint8_t> terminated, truncated;
  std::vector<EndReason> end_reasons;
  std::vector<double> final_observations;  // With auto_reset: the last observation of each ended env.
};

// What a client needs to know about a new session.
struct SessionInfo {
  std::string id;
  BoxSpec observation_spec, action_spec;
  double control_period_s = 0.0;
};

class SessionManager {
 public:
  explicit SessionManager(const SessionLimits& limits);

  // RESOURCE_EXHAUSTED when max_sessions are open; INVALID_ARGUMENT for num_envs out of range or
  // an env that cannot be built.
  StatusOr<SessionInfo> Create(const SessionSpec& spec, double now_s);
  // Resets the listed envs (all when empty; each at most once); env k of the list with seed + k
  // when given, else with its own next seed. Writes their observations, row-major.
  Status Reset(const std::string& id, const std::vector<int>& env_indices,
               std::optional<uint64_t> seed, double now_s, std::vector<double>* observations,
               int* obs_dim);
  // Steps every env with actions [num_envs][2]. Every action is validated before any env moves:
  // INVALID_ARGUMENT naming actions[i] (env, element and range). FAILED_PRECONDITION for an env
  // that was never reset or whose episode ended (without auto_reset).
  Status Step(const std::string& id, const double* actions, size_t count, double now_s,
              StepBatch* out);
  Status Close(const std::string& id);
  // Closes sessions idle for longer than the timeout; returns how many.
  int ExpireIdle(double now_s);
  int open() const;
  const SessionLimits& limits() const { return limits_; }

 private:
  struct Session;
  StatusOr<std::shared_ptr<Session>> Find(const std::string& id, double now_s);

  SessionLimits limits_;
  ParallelFor pool_;
  mutable std::mutex mu_;
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  uint64_t next_ = 1;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_SESSIONS_H_

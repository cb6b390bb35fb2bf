// Simulator sessions: sets of drift environments that a remote client resets and steps. Each
// session is a VectorEnv (sim/vector_env.h) of num_envs envs on one track and reference, stepped
// together by one call; the manager owns the sessions' ids, caps how many are open, expires idle
// ones and shares one step pool among them. Proto-free: the service converts.
#ifndef DRIFTLAB_SERVER_SESSIONS_H_
#define DRIFTLAB_SERVER_SESSIONS_H_

#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "base/status.h"
#include "sim/env.h"
#include "sim/vector_env.h"

namespace driftlab {

struct SessionLimits {
  int max_sessions = 64;
  int max_sessions_per_principal = 0;  // Open sessions of one principal; 0: only max_sessions.
  int max_envs_per_session = 1024;
  double idle_timeout_s = 600.0;
  // Threads beside the caller that step the envs of a large batch (-1: one per core but one).
  int step_threads = -1;
};

struct SessionSpec {
  std::shared_ptr<const Track> track;
  std::shared_ptr<const Reference> reference;
  EnvConfig env;
  int num_envs = 1;   // In [1, SessionLimits::max_envs_per_session].
  uint64_t seed = 1;  // Env i's first episode uses seed + i.
  bool auto_reset = false;
  std::string description;              // Opaque to the manager: returned with the session's info.
  std::string principal = "anonymous";  // Who creates it (counted against its quota).
};

// A reset's choices beside the seed (ResetSessionRequest.options, converted by the service).
struct SessionResetOptions {
  EpisodeStart start;  // This reset's start; later resets start as the session's config says.
  // A new reference and/or plant surface for every env (the reset must then list them all): the
  // envs are rebuilt on it and keep it. Null / unset: keep the current one.
  std::shared_ptr<const Reference> reference;
  std::optional<Surface> surface;
  std::string description;  // With a rebuild: the session's new SessionSpec::description.
};

// What a client needs to know about a new session.
struct SessionInfo {
  std::string id;  // 16 hex digits, unguessable.
  BoxSpec observation_spec, action_spec;
  double control_period_s = 0.0;
  int num_envs = 0;
  double created_s = 0.0, last_used_s = 0.0;  // Seconds since the Unix epoch.
  int64_t steps = 0;                          // Step calls so far.
  double reference_lap_time_s = 0.0;          // The reference's total time.
  double track_length_m = 0.0;
  std::string surface;                 // The plant's surface (a catalogue name).
  std::string description;             // SessionSpec::description.
  std::string principal;               // SessionSpec::principal.
  std::shared_ptr<const Track> track;  // The envs' track.
};

// Thread-safe: calls on different sessions run concurrently; calls on one session take turns.
class SessionManager {
 public:
  explicit SessionManager(const SessionLimits& limits);
  ~SessionManager();
  SessionManager(const SessionManager&) = delete;
  SessionManager& operator=(const SessionManager&) = delete;

  // RESOURCE_EXHAUSTED when max_sessions are open, or max_sessions_per_principal of the spec's
  // principal; INVALID_ARGUMENT for num_envs out of range or
  // an env that cannot be built.
  StatusOr<SessionInfo> Create(const SessionSpec& spec, double now_s);
  // Resets the listed envs (all when empty; each at most once); env k of the list with seed + k
  // when given, else with its own next seed, starting where options.start says. With a new
  // reference or surface, first rebuilds every env on it (VectorEnv::Rebuild): the list must
  // then be empty or hold every env, and the session's surface, reference lap time and
  // description follow. Writes their observations, row-major, and each one's StepInfo at the
  // start. INVALID_ARGUMENT naming the field ("env_indices[k]", "start_s_m", "reference",
  // "surface", ...); on error no env is reset or rebuilt.
  Status Reset(const std::string& id, const std::vector<int>& env_indices,
               std::optional<uint64_t> seed, const SessionResetOptions& options, double now_s,
               std::vector<double>* observations, int* obs_dim, std::vector<StepInfo>* infos);
  // Steps every env with actions [num_envs][2] (VectorEnv::Step), but resets those in
  // `reset_envs` instead (next-step autoreset). Every action is validated before any env moves:
  // INVALID_ARGUMENT naming actions[i] (env, element and range). FAILED_PRECONDITION for an env
  // that was never reset or whose episode ended (without auto_reset) and is not in reset_envs.
  Status Step(const std::string& id, const double* actions, size_t count,
              const std::vector<int>& reset_envs, double now_s, StepBatch* out);
  Status Close(const std::string& id);
  // The open session `id` (NOT_FOUND otherwise), without marking it used.
  StatusOr<SessionInfo> Get(const std::string& id) const;
  // The principal that created the open session `id` (NOT_FOUND otherwise).
  StatusOr<std::string> OwnerOf(const std::string& id) const;
  // Open sessions with ids after `after_id` (empty: from the first), by id, at most `limit`.
  std::vector<SessionInfo> List(const std::string& after_id, int limit) const;
  // Closes sessions idle for longer than the timeout; returns how many.
  int ExpireIdle(double now_s);
  int open() const;
  const SessionLimits& limits() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SERVER_SESSIONS_H_

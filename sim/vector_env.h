// VectorEnv: N drift environments (sim/env.h) of one track, reference and config, reset and
// stepped together by one call, EnvPool style. Env i draws its first episode from seed + i and
// each later one from its previous seed + N, so every env follows its own reproducible sequence.
// A step validates the whole batch of actions before any env moves, optionally resets ended
// episodes at once (auto-reset, reporting their final observations), and, given a ParallelFor,
// steps a large batch on its threads; each env writes only its own slots, so the result is
// bit-identical to stepping the envs one after the other.
#ifndef DRIFTLAB_SIM_VECTOR_ENV_H_
#define DRIFTLAB_SIM_VECTOR_ENV_H_

#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

#include "base/parallel.h"
#include "base/status.h"
#include "sim/env.h"

namespace driftlab {

struct VectorEnvConfig {
  std::shared_ptr<const Track> track;
  std::shared_ptr<const Reference> reference;
  EnvConfig env;            // Every env's config.
  int num_envs = 1;         // N >= 1.
  uint64_t seed = 1;        // Env i's first episode uses seed + i.
  bool auto_reset = false;  // Reset an env in the step that ends its episode.

  // INVALID_ARGUMENT naming the field: no track or reference, num_envs < 1.
  Status IsValid() const;
};

// One Step of every env. Per-env arrays have num_envs entries; observations are row-major
// [num_envs][obs_dim].
struct StepBatch {
  int obs_dim = 0;
  std::vector<double> observations;  // After the step; with auto-reset, the new episode's first.
  std::vector<double> rewards, lap_time_s, progress_m, speed_mps, sideslip_rad, time_s;
  std::vector<double> x_m, y_m, yaw_rad;  // The car's pose after the step (track frame).
  // Each env's RewardParts (sim/reward.h), row-major [num_envs][kRewardParts].
  std::vector<double> reward_parts;
  std::vector<uint8_t> terminated, truncated;  // 0 or 1.
  std::vector<EndReason> end_reasons;
  // With auto_reset: the last observation of each env whose episode ended in this step, in env
  // order, row-major [ended][obs_dim]; empty otherwise.
  std::vector<double> final_observations;
};

class VectorEnv {
 public:
  // Builds the envs (INVALID_ARGUMENT for an invalid config or an env that cannot be built).
  // `pool`, when not null, steps large batches; it must outlive the VectorEnv and may serve
  // several (their steps take turns). Every env starts with no episode: call Reset first.
  static StatusOr<std::unique_ptr<VectorEnv>> Create(const VectorEnvConfig& config,
                                                     ParallelFor* pool = nullptr);
  ~VectorEnv();
  VectorEnv(const VectorEnv&) = delete;
  VectorEnv& operator=(const VectorEnv&) = delete;

  int num_envs() const;
  const BoxSpec& observation_spec() const;
  const BoxSpec& action_spec() const;
  const EnvConfig& env_config() const;
  // Env i, for inspection.
  const DriftEnv& env(int i) const;

  // Resets the listed envs (all when empty; each at most once): env_indices[k] with seed + k when
  // `seed` is given, else with its own next seed; a later reset without a seed continues from
  // there. Writes their first observations, row-major in list order. INVALID_ARGUMENT naming
  // env_indices[k] for an index out of range or listed twice; then no env is reset.
  Status Reset(const std::vector<int>& env_indices, std::optional<uint64_t> seed,
               std::vector<double>* observations);
  // The same, each listed env starting where `start` says (INVALID_ARGUMENT from
  // EpisodeStart::IsValid, then no env is reset), and, when `infos` is not null, each one's
  // StepInfo at the start (in list order).
  Status Reset(const std::vector<int>& env_indices, std::optional<uint64_t> seed,
               const EpisodeStart& start, std::vector<double>* observations,
               std::vector<StepInfo>* infos);
  // Rebuilds every env on `reference` with `env` (the observation and action specs must stay
  // those of the current envs); each env keeps its seed sequence and has no episode until its
  // next Reset. On error (DriftEnv::Create's) the envs are unchanged.
  Status Rebuild(std::shared_ptr<const Reference> reference, const EnvConfig& env);
  // Steps every env with `actions`, row-major [num_envs][2]. Every action is validated before
  // any env moves: INVALID_ARGUMENT for a wrong count, or naming actions[i] (its env, element
  // and allowed range) for a NaN or out-of-range value; FAILED_PRECONDITION for an env that was
  // never reset or whose episode ended (without auto_reset). On error no env has moved and
  // `out` is unchanged.
  Status Step(const double* actions, size_t count, StepBatch* out);
  // The same, but the envs in `reset_envs` (each at most once) are reset, with their own next
  // seed, instead of stepped: their actions are ignored (not validated), their observation is
  // the new episode's first, with reward and reward parts 0, not terminated or truncated, end
  // reason kNone and the start's progress, time and pose (Gymnasium 1.0's next-step autoreset).
  // INVALID_ARGUMENT naming reset_env_indices[k] for an index out of range or listed twice.
  Status Step(const double* actions, size_t count, const std::vector<int>& reset_envs,
              StepBatch* out);

 private:
  struct Impl;
  explicit VectorEnv(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_SIM_VECTOR_ENV_H_

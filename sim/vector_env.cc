#include "sim/vector_env.h"

#include <algorithm>
#include <sstream>
#include <string>
#include <utility>

namespace driftlab {

namespace {
// Envs per chunk of a parallel batch: an env step is ~5 us, a hand-off ~1 us.
constexpr size_t kEnvsPerChunk = 16;
// INVALID_ARGUMENT naming <field>[k] for an index of `list` out of [0, n) or listed twice.
Status CheckIndices(const std::vector<int>& list, int n, const std::string& field) {
  if (list.empty()) return Status::Ok();
  std::vector<uint8_t> seen(n, 0);
  for (size_t k = 0; k < list.size(); ++k) {
    const std::string name = field + "[" + std::to_string(k) + "]";
    if (list[k] >= 0 && list[k] < n && seen[list[k]]++) {
      return Status::InvalidArgument(name + " = " + std::to_string(list[k]) + " is listed twice")
          .WithField(name);
    }
    if (list[k] < 0 || list[k] >= n) {
      return Status::InvalidArgument(name + " = " + std::to_string(list[k]) +
                                     " is out of range [0, " + std::to_string(n - 1) + "]")
          .WithField(name);
    }
  }
  return Status::Ok();
}

}  // namespace

Status VectorEnvConfig::IsValid() const {
  if (!track) return Status::InvalidArgument("track is not set");
  if (!reference) return Status::InvalidArgument("reference is not set");
  if (num_envs < 1) {
    return Status::InvalidArgument("num_envs = " + std::to_string(num_envs) +
                                   " is out of range [1, inf)");
  }
  return Status::Ok();
}

struct VectorEnv::Impl {
  std::shared_ptr<const Track> track;
  std::vector<std::unique_ptr<DriftEnv>> envs;
  ParallelFor* pool = nullptr;
  bool auto_reset = false;
  std::vector<uint8_t> ready;       // Per env: reset and not ended.
  std::vector<uint64_t> next_seed;  // Per env: the seed of its next reset without a seed.
  // Per env, reused across steps.
  std::vector<StepResult> results;
  std::vector<std::vector<double>> reset_obs;
  std::vector<uint8_t> reset;    // Auto-reset in this step.
  std::vector<uint8_t> restart;  // Reset instead of stepped in this step (reset_envs).
  std::vector<StepInfo> restart_info;
};

VectorEnv::VectorEnv(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
VectorEnv::~VectorEnv() = default;

StatusOr<std::unique_ptr<VectorEnv>> VectorEnv::Create(const VectorEnvConfig& config,
                                                       ParallelFor* pool) {
  if (Status s = config.IsValid(); !s.ok()) return s;
  auto impl = std::make_unique<Impl>();
  for (int i = 0; i < config.num_envs; ++i) {
    StatusOr<std::unique_ptr<DriftEnv>> env =
        DriftEnv::Create(config.track, config.reference, config.env);
    if (!env.ok()) return env.status();
    impl->envs.push_back(std::move(env).value());
    impl->next_seed.push_back(config.seed + static_cast<uint64_t>(i));
  }
  impl->track = config.track;
  impl->pool = pool;
  impl->auto_reset = config.auto_reset;
  impl->ready.assign(config.num_envs, 0);
  return std::unique_ptr<VectorEnv>(new VectorEnv(std::move(impl)));
}

int VectorEnv::num_envs() const { return static_cast<int>(impl_->envs.size()); }
const BoxSpec& VectorEnv::observation_spec() const { return impl_->envs[0]->observation_spec(); }
const BoxSpec& VectorEnv::action_spec() const { return impl_->envs[0]->action_spec(); }
const EnvConfig& VectorEnv::env_config() const { return impl_->envs[0]->config(); }
const DriftEnv& VectorEnv::env(int i) const { return *impl_->envs.at(i); }

Status VectorEnv::Reset(const std::vector<int>& env_indices, std::optional<uint64_t> seed,
                        std::vector<double>* observations) {
  return Reset(env_indices, seed, EpisodeStart(), observations, nullptr);
}

Status VectorEnv::Reset(const std::vector<int>& env_indices, std::optional<uint64_t> seed,
                        const EpisodeStart& start, std::vector<double>* observations,
                        std::vector<StepInfo>* infos) {
  Impl& s = *impl_;
  const int n = num_envs();
  std::vector<int> list = env_indices;
  if (list.empty()) {
    for (int i = 0; i < n; ++i) list.push_back(i);
  }
  if (static_cast<int>(list.size()) > n) {
    return Status::InvalidArgument("env_indices has " + std::to_string(list.size()) +
                                   " entries; the session has " + std::to_string(n) + " envs")
        .WithField("env_indices");
  }
  if (Status st = CheckIndices(list, n, "env_indices"); !st.ok()) return st;
  if (Status st = start.IsValid(s.envs[0]->track(), s.envs[0]->reference()); !st.ok()) return st;
  const size_t obs_dim = static_cast<size_t>(observation_spec().size());
  observations->clear();
  observations->reserve(list.size() * obs_dim);
  if (infos) infos->resize(list.size());
  std::vector<double> obs;
  for (size_t k = 0; k < list.size(); ++k) {
    const int i = list[k];
    if (seed) s.next_seed[i] = *seed + k;
    s.envs[i]->Reset(s.next_seed[i], start, &obs, infos ? &(*infos)[k] : nullptr);
    // The next reset of this env without a seed continues its own sequence.
    s.next_seed[i] += static_cast<uint64_t>(n);
    s.ready[i] = 1;
    observations->insert(observations->end(), obs.begin(), obs.end());
  }
  return Status::Ok();
}

Status VectorEnv::Rebuild(std::shared_ptr<const Reference> reference, const EnvConfig& env) {
  Impl& s = *impl_;
  std::vector<std::unique_ptr<DriftEnv>> envs;
  envs.reserve(s.envs.size());
  std::shared_ptr<const Track> track = s.track;
  for (size_t i = 0; i < s.envs.size(); ++i) {
    StatusOr<std::unique_ptr<DriftEnv>> e = DriftEnv::Create(track, reference, env);
    if (!e.ok()) return e.status();
    envs.push_back(std::move(e).value());
  }
  if (envs[0]->observation_spec().names != observation_spec().names ||
      envs[0]->action_spec().low != action_spec().low ||
      envs[0]->action_spec().high != action_spec().high) {
    return Status::InvalidArgument("a rebuilt env must keep the observation and action specs");
  }
  s.envs = std::move(envs);
  s.ready.assign(s.envs.size(), 0);
  return Status::Ok();
}

Status VectorEnv::Step(const double* actions, size_t count, StepBatch* out) {
  return Step(actions, count, {}, out);
}

Status VectorEnv::Step(const double* actions, size_t count, const std::vector<int>& reset_envs,
                       StepBatch* out) {
  Impl& s = *impl_;
  const size_t n = s.envs.size();
  if (Status st = CheckIndices(reset_envs, static_cast<int>(n), "reset_env_indices"); !st.ok())
    return st;
  s.restart.assign(n, 0);
  for (int i : reset_envs) s.restart[i] = 1;
  const BoxSpec& spec = action_spec();
  const size_t dim = static_cast<size_t>(spec.size());
  if (count != n * dim) {
    return Status::InvalidArgument("actions has " + std::to_string(count) +
                                   " values; this session needs " + std::to_string(n * dim) + " (" +
                                   std::to_string(n) + " envs x " + std::to_string(dim) + ")")
        .WithField("actions");
  }
  // Validate the whole batch first (NaN fails both comparisons), so an error moves no env.
  for (size_t i = 0; i < count; ++i) {
    const size_t e = i / dim, k = i % dim;
    if (s.restart[e]) continue;  // Ignored.
    const double a = actions[i];
    if (!spec.Accepts(static_cast<int>(k), a)) {
      std::ostringstream os;
      os << "actions[" << i << "] (env " << e << " " << spec.names[k]
         << ") = " << spec.OutsideMessage(static_cast<int>(k), a);
      return Status::InvalidArgument(os.str()).WithField("actions[" + std::to_string(i) + "]");
    }
  }
  for (size_t e = 0; e < n; ++e) {
    if (!s.ready[e] && !s.restart[e]) {
      return Status::FailedPrecondition("env " + std::to_string(e) +
                                        " has no running episode (never reset, or it ended); "
                                        "call Reset");
    }
  }
  const size_t obs_dim = static_cast<size_t>(observation_spec().size());
  out->obs_dim = static_cast<int>(obs_dim);
  out->observations.resize(n * obs_dim);
  for (std::vector<double>* v :
       {&out->rewards, &out->lap_time_s, &out->progress_m, &out->speed_mps, &out->sideslip_rad,
        &out->time_s, &out->x_m, &out->y_m, &out->yaw_rad}) {
    v->resize(n);
  }
  out->reward_parts.resize(n * kRewardParts);
  out->terminated.resize(n);
  out->truncated.resize(n);
  out->end_reasons.resize(n);
  out->final_observations.clear();
  s.results.resize(n);
  s.reset_obs.resize(n);
  s.reset.assign(n, 0);
  // Each env writes only its own slots, so the batch steps in parallel and stays deterministic.
  s.restart_info.resize(n);
  auto step_one = [&](size_t e) {
    DriftEnv& env = *s.envs[e];
    StepResult& r = s.results[e];
    if (s.restart[e]) {
      const StepInfo& info = s.restart_info[e];
      env.Reset(s.next_seed[e], &s.reset_obs[e], &s.restart_info[e]);
      s.next_seed[e] += n;
      s.ready[e] = 1;
      out->rewards[e] = 0.0;
      out->terminated[e] = 0;
      out->truncated[e] = 0;
      out->end_reasons[e] = EndReason::kNone;
      out->lap_time_s[e] = 0.0;
      out->progress_m[e] = info.progress_m;
      out->speed_mps[e] = info.speed_mps;
      out->sideslip_rad[e] = info.sideslip_rad;
      out->time_s[e] = info.time_s;
      out->x_m[e] = info.x_m;
      out->y_m[e] = info.y_m;
      out->yaw_rad[e] = info.yaw_rad;
      std::fill_n(out->reward_parts.data() + e * kRewardParts, kRewardParts, 0.0);
      std::copy(s.reset_obs[e].begin(), s.reset_obs[e].end(),
                out->observations.begin() + e * obs_dim);
      return;
    }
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
    out->x_m[e] = r.info.x_m;
    out->y_m[e] = r.info.y_m;
    out->yaw_rad[e] = r.info.yaw_rad;
    RewardParts(env.config().reward, r.info.reward, out->reward_parts.data() + e * kRewardParts);
    const std::vector<double>* next = &r.observation;
    if (r.terminated || r.truncated) {
      if (s.auto_reset) {
        env.Reset(s.next_seed[e], &s.reset_obs[e]);
        s.next_seed[e] += n;
        next = &s.reset_obs[e];
        s.reset[e] = 1;
      } else {
        s.ready[e] = 0;
      }
    }
    std::copy(next->begin(), next->end(), out->observations.begin() + e * obs_dim);
  };
  if (s.pool != nullptr) {
    s.pool->Run(n, kEnvsPerChunk, step_one);
  } else {
    for (size_t e = 0; e < n; ++e) step_one(e);
  }
  for (size_t e = 0; e < n; ++e) {
    if (s.reset[e]) {
      const std::vector<double>& last = s.results[e].observation;
      out->final_observations.insert(out->final_observations.end(), last.begin(), last.end());
    }
  }
  return Status::Ok();
}

}  // namespace driftlab

#include "trainer/replay_buffer.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace driftlab {

ReplayBuffer::ReplayBuffer(int capacity, int obs_dim, int action_dim)
    : capacity_(capacity), obs_dim_(obs_dim), action_dim_(action_dim) {
  DRIFTLAB_CHECK(capacity > 0 && obs_dim > 0 && action_dim > 0);
  obs_.resize(static_cast<size_t>(capacity) * obs_dim);
  next_obs_.resize(obs_.size());
  action_.resize(static_cast<size_t>(capacity) * action_dim);
  reward_.resize(capacity);
  terminated_.resize(capacity);
}

Status ReplayBuffer::Add(const std::vector<double>& obs, const double* action, double reward,
                         const std::vector<double>& next_obs, bool terminated) {
  if (static_cast<int>(obs.size()) != obs_dim_ || static_cast<int>(next_obs.size()) != obs_dim_) {
    return Status::InvalidArgument("replay buffer: observation has " +
                                   std::to_string(obs.size()) + " values, expected " +
                                   std::to_string(obs_dim_));
  }
  auto finite = [](double v) { return std::isfinite(v); };
  for (int i = 0; i < obs_dim_; ++i) {
    if (!finite(obs[i]) || !finite(next_obs[i])) {
      return Status::InvalidArgument("replay buffer: non-finite observation value at index " +
                                     std::to_string(i));
    }
  }
  for (int i = 0; i < action_dim_; ++i) {
    if (!finite(action[i])) return Status::InvalidArgument("replay buffer: non-finite action");
  }
  if (!finite(reward)) return Status::InvalidArgument("replay buffer: non-finite reward");
  const size_t o = static_cast<size_t>(next_) * obs_dim_;
  for (int i = 0; i < obs_dim_; ++i) {
    obs_[o + i] = static_cast<float>(obs[i]);
    next_obs_[o + i] = static_cast<float>(next_obs[i]);
  }
  for (int i = 0; i < action_dim_; ++i) {
    action_[static_cast<size_t>(next_) * action_dim_ + i] = static_cast<float>(action[i]);
  }
  reward_[next_] = static_cast<float>(reward);
  terminated_[next_] = terminated ? 1.0f : 0.0f;
  next_ = (next_ + 1) % capacity_;
  if (size_ < capacity_) ++size_;
  ++total_added_;
  return Status::Ok();
}

void ReplayBuffer::Sample(int batch, Rng* rng, TransitionBatch* out) const {
  DRIFTLAB_CHECK(size_ > 0 && batch > 0);
  out->size = batch;
  out->obs.resize(static_cast<size_t>(batch) * obs_dim_);
  out->next_obs.resize(out->obs.size());
  out->action.resize(static_cast<size_t>(batch) * action_dim_);
  out->reward.resize(batch);
  out->terminated.resize(batch);
  for (int b = 0; b < batch; ++b) {
    const int i = static_cast<int>(rng->NextU64() % static_cast<uint64_t>(size_));
    std::copy_n(&obs_[static_cast<size_t>(i) * obs_dim_], obs_dim_,
                &out->obs[static_cast<size_t>(b) * obs_dim_]);
    std::copy_n(&next_obs_[static_cast<size_t>(i) * obs_dim_], obs_dim_,
                &out->next_obs[static_cast<size_t>(b) * obs_dim_]);
    std::copy_n(&action_[static_cast<size_t>(i) * action_dim_], action_dim_,
                &out->action[static_cast<size_t>(b) * action_dim_]);
    out->reward[b] = reward_[i];
    out->terminated[b] = terminated_[i];
  }
}

}  // namespace driftlab

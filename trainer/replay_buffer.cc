#include "trainer/replay_buffer.h"

#include <algorithm>
#include <cmath>
#include <fstream>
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
    return Status::InvalidArgument("replay buffer: observation has " + std::to_string(obs.size()) +
                                   " values, expected " + std::to_string(obs_dim_));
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

namespace {
constexpr uint64_t kBufferMagic = 0x44524c4252554631ULL;  // "DRLBRUF1"
}  // namespace

Status ReplayBuffer::Save(const std::string& path) const {
  std::ofstream out(path, std::ios::binary);
  const int64_t header[6] = {
      static_cast<int64_t>(kBufferMagic), capacity_, obs_dim_, action_dim_, size_, next_};
  out.write(reinterpret_cast<const char*>(header), sizeof header);
  out.write(reinterpret_cast<const char*>(&total_added_), sizeof total_added_);
  // Rows [0, size) hold data (the ring fills from 0): only those are written.
  const std::pair<const std::vector<float>*, int> arrays[] = {{&obs_, obs_dim_},
                                                              {&action_, action_dim_},
                                                              {&reward_, 1},
                                                              {&next_obs_, obs_dim_},
                                                              {&terminated_, 1}};
  for (const auto& [v, width] : arrays) {
    out.write(reinterpret_cast<const char*>(v->data()),
              static_cast<std::streamsize>(static_cast<size_t>(size_) * width * sizeof(float)));
  }
  if (!out) return Status::Internal(path + ": cannot write the replay buffer");
  return Status::Ok();
}

Status ReplayBuffer::Load(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return Status::NotFound(path + ": cannot open the replay buffer snapshot");
  int64_t header[6];
  in.read(reinterpret_cast<char*>(header), sizeof header);
  if (!in || header[0] != static_cast<int64_t>(kBufferMagic)) {
    return Status::InvalidArgument(path + ": not a driftlab replay buffer snapshot");
  }
  if (header[1] != capacity_ || header[2] != obs_dim_ || header[3] != action_dim_) {
    return Status::InvalidArgument(path + ": snapshot of a buffer with capacity " +
                                   std::to_string(header[1]) + " and sizes " +
                                   std::to_string(header[2]) + "/" + std::to_string(header[3]) +
                                   "; this one has " + std::to_string(capacity_) + " and " +
                                   std::to_string(obs_dim_) + "/" + std::to_string(action_dim_));
  }
  // The ring fills from slot 0: until full, the next slot is the size.
  if (header[4] < 0 || header[4] > capacity_ || header[5] < 0 || header[5] >= capacity_ ||
      (header[4] < capacity_ && header[5] != header[4])) {
    return Status::InvalidArgument(path + ": corrupt replay buffer snapshot header");
  }
  int64_t total = 0;
  in.read(reinterpret_cast<char*>(&total), sizeof total);
  const int rows = static_cast<int>(header[4]);
  const std::pair<std::vector<float>*, int> arrays[] = {{&obs_, obs_dim_},
                                                        {&action_, action_dim_},
                                                        {&reward_, 1},
                                                        {&next_obs_, obs_dim_},
                                                        {&terminated_, 1}};
  for (const auto& [v, width] : arrays) {
    in.read(reinterpret_cast<char*>(v->data()),
            static_cast<std::streamsize>(static_cast<size_t>(rows) * width * sizeof(float)));
  }
  if (!in) return Status::InvalidArgument(path + ": truncated replay buffer snapshot");
  total_added_ = total;
  size_ = rows;
  next_ = static_cast<int>(header[5]);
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

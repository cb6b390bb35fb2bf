// ReplayBuffer: fixed-capacity ring of transitions for off-policy learning (SAC). Plain C++ (no
// Torch): the trainer copies sampled batches into tensors. Terminated and truncated are kept
// apart: only `terminated` stops bootstrapping; a truncated step still bootstraps from next_obs.
#ifndef DRIFTLAB_TRAINER_REPLAY_BUFFER_H_
#define DRIFTLAB_TRAINER_REPLAY_BUFFER_H_

#include <cstdint>
#include <string>
#include <vector>

#include "base/random.h"
#include "base/status.h"

namespace driftlab {

// A sampled batch, row-major: obs[i * obs_dim + j].
struct TransitionBatch {
  int size = 0;
  std::vector<float> obs, action, reward, next_obs, terminated;
};

class ReplayBuffer {
 public:
  ReplayBuffer(int capacity, int obs_dim, int action_dim);

  // Appends one transition, overwriting the oldest when full. Fails on wrong sizes or non-finite
  // values (nothing is written then).
  Status Add(const std::vector<double>& obs, const double* action, double reward,
             const std::vector<double>& next_obs, bool terminated);

  // Samples `batch` transitions uniformly, with replacement, from the filled slots only.
  // Precondition: size() > 0.
  void Sample(int batch, Rng* rng, TransitionBatch* out) const;

  // Binary snapshot of the whole buffer (contents and ring position), for resumable training.
  Status Save(const std::string& path) const;
  // Restores a snapshot taken from a buffer of the same capacity and sizes.
  Status Load(const std::string& path);

  int size() const { return size_; }
  int capacity() const { return capacity_; }
  int obs_dim() const { return obs_dim_; }
  int action_dim() const { return action_dim_; }
  int64_t total_added() const { return total_added_; }

 private:
  int capacity_, obs_dim_, action_dim_;
  int size_ = 0, next_ = 0;
  int64_t total_added_ = 0;
  std::vector<float> obs_, action_, reward_, next_obs_, terminated_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_REPLAY_BUFFER_H_

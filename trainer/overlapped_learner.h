// OverlappedLearner: SAC updates on a learner thread while the calling (actor) thread collects
// env steps, held to the sequential loop's update-to-data ratio by a RateLimiter
// (docs/trainer.md, "Overlapped training"). The actor acts through a SacPolicy that receives the
// learner's weights after every actor update. Used by Trainer (TrainerConfig::overlap).
//
// Actor-thread protocol per step: AwaitInsert(), act with policy(), step the env, Add(). At an
// episode's end Drain(): afterwards the learner is idle until the next Add, so the agent, the
// buffer and the generators may be read (evaluation laps, checkpoints).
#ifndef DRIFTLAB_TRAINER_OVERLAPPED_LEARNER_H_
#define DRIFTLAB_TRAINER_OVERLAPPED_LEARNER_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "base/random.h"
#include "base/status.h"
#include "trainer/rate_limiter.h"
#include "trainer/replay_buffer.h"
#include "trainer/sac.h"

namespace driftlab {

struct OverlapConfig {
  int batch_size = 128;
  int updates_per_step = 1;  // Updates per inserted step once warm (the UTD ratio).
  int64_t min_inserts = 1;   // Updates start after this many steps (warm-up, a full batch).
  int64_t max_lag = 2;       // Updates the learner may trail the schedule by (>= updates_per_step).
  int64_t steps_done = 0;    // Steps already collected (a resumed run owes nothing for them).
  uint64_t policy_seed = 1;  // The policy copy's sampling noise.
};

class OverlappedLearner {
 public:
  // Starts the learner thread. `agent`, `buffer` and `rng` (batch sampling) stay owned by the
  // caller and must outlive this object; between Drain() and the next Add() the caller may use
  // them. `on_update(critic_updates, info)` runs on the learner thread after each update.
  OverlappedLearner(SacAgent* agent, ReplayBuffer* buffer, Rng* rng, const OverlapConfig& config,
                    std::function<void(int64_t, const SacUpdateInfo&)> on_update = {});
  // Stops the learner (updates still owed are not done) and joins it.
  ~OverlappedLearner();

  // Blocks until the next step may be collected (the learner is within max_lag updates).
  void AwaitInsert() { limiter_.AwaitInsert(); }
  // The acting policy (the learner's latest published weights).
  SacPolicy& policy() { return *policy_; }
  // Appends a transition (as ReplayBuffer::Add) and lets the learner owe its updates.
  Status Add(const std::vector<double>& obs, const double* action, double reward,
             const std::vector<double>& next_obs, bool terminated);
  // Blocks until every owed update is done; the learner then waits for the next Add.
  void Drain();
  int64_t steps() const { return limiter_.inserts(); }

 private:
  void Learn();

  SacAgent* agent_;
  ReplayBuffer* buffer_;
  Rng* rng_;
  OverlapConfig config_;
  std::function<void(int64_t, const SacUpdateInfo&)> on_update_;
  RateLimiter limiter_;
  std::unique_ptr<SacPolicy> policy_;
  std::mutex buffer_mu_;
  std::thread learner_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_OVERLAPPED_LEARNER_H_

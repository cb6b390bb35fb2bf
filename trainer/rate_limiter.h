// RateLimiter: holds an actor thread (inserting env steps) and a learner thread (sampling
// updates) to a fixed update-to-data ratio, as Reverb's SampleToInsertRatio limiter does, so that
// overlapped training performs the same updates, at the same points of data collection within a
// small slack, as the sequential loop (docs/trainer.md, "Overlapped training").
//
// After n inserted steps the sequential loop has done Target(n) updates: none before
// `min_inserts`, then `updates_per_insert` per step. The learner may start update k + 1 only
// when k + 1 <= Target(n); the actor may insert step n + 1 only when the learner has done at
// least Target(n + 1) - max_lag updates (its last max_lag updates may still be running).
#ifndef DRIFTLAB_TRAINER_RATE_LIMITER_H_
#define DRIFTLAB_TRAINER_RATE_LIMITER_H_

#include <condition_variable>
#include <cstdint>
#include <mutex>

namespace driftlab {

class RateLimiter {
 public:
  // updates_per_insert >= 0, min_inserts >= 1, max_lag >= max(1, updates_per_insert) (in
  // updates; a smaller lag would hold the actor for updates the learner may not start yet).
  RateLimiter(int updates_per_insert, int64_t min_inserts, int64_t max_lag, int64_t inserts = 0,
              int64_t updates = 0);

  // Updates the sequential loop has done after n inserts.
  int64_t Target(int64_t n) const;

  // Actor: blocks until step inserts() + 1 may be inserted (or Close); returns false when closed.
  bool AwaitInsert();
  void Inserted();
  // Actor: blocks until the learner has done every update owed (or Close). With the learner
  // idle afterwards, this is where a consistent checkpoint can be taken.
  bool AwaitDrained();

  // Learner: blocks until one more update is owed (or Close); returns false when closed.
  bool AwaitUpdate();
  void Updated();

  // Releases every waiter; every Await returns false from then on.
  void Close();

  int64_t inserts() const;
  int64_t updates() const;

 private:
  const int updates_per_insert_;
  const int64_t min_inserts_, max_lag_;
  mutable std::mutex mu_;
  std::condition_variable actor_cv_, learner_cv_;
  int64_t inserts_, updates_;
  bool closed_ = false;
};

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_RATE_LIMITER_H_

#include "trainer/overlapped_learner.h"

#include <algorithm>

namespace driftlab {
namespace {

int64_t DoneBefore(const OverlapConfig& c) {
  return c.steps_done < c.min_inserts ? 0 : (c.steps_done - c.min_inserts + 1) * c.updates_per_step;
}

}  // namespace

OverlappedLearner::OverlappedLearner(SacAgent* agent, ReplayBuffer* buffer, Rng* rng,
                                     const OverlapConfig& config,
                                     std::function<void(int64_t, const SacUpdateInfo&)> on_update)
    : agent_(agent),
      buffer_(buffer),
      rng_(rng),
      config_(config),
      on_update_(std::move(on_update)),
      // A lag below one step's updates would hold the actor for updates whose data it has not
      // collected yet: the lag is at least updates_per_step.
      limiter_(config.updates_per_step, std::max<int64_t>(1, config.min_inserts),
               std::max<int64_t>({1, config.max_lag, config.updates_per_step}), config.steps_done,
               DoneBefore(config)),
      policy_(agent->MakePolicy(config.policy_seed)) {
  learner_ = std::thread([this] { Learn(); });
}

OverlappedLearner::~OverlappedLearner() {
  limiter_.Close();
  learner_.join();
}

void OverlappedLearner::Learn() {
  TransitionBatch batch;
  while (limiter_.AwaitUpdate()) {
    {
      std::lock_guard<std::mutex> lock(buffer_mu_);
      buffer_->Sample(config_.batch_size, rng_, &batch);
    }
    const SacUpdateInfo info = agent_->Update(batch);
    // The actor's weights change only in an actor update: publish those.
    if (info.actor_updated) agent_->PublishPolicy(policy_.get());
    if (on_update_) on_update_(agent_->critic_updates(), info);
    limiter_.Updated();
  }
}

Status OverlappedLearner::Add(const std::vector<double>& obs, const double* action, double reward,
                              const std::vector<double>& next_obs, bool terminated) {
  {
    std::lock_guard<std::mutex> lock(buffer_mu_);
    if (Status s = buffer_->Add(obs, action, reward, next_obs, terminated); !s.ok()) return s;
  }
  limiter_.Inserted();
  return Status::Ok();
}

void OverlappedLearner::Drain() { limiter_.AwaitDrained(); }

}  // namespace driftlab

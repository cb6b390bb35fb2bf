// Soft Actor-Critic (paper Sec. 4.5; Haarnoja et al. 2018) behind a Torch-free header:
// tanh-squashed Gaussian actor, twin critics with Polyak-averaged targets, automatic entropy
// tuning, an actor update every `actor_update_interval` critic updates (the paper's 1:5). The
// update reads top to bottom in sac.cc (CleanRL's sac_continuous_action.py), with its gradients
// written out by hand over trainer/mlp.h; LibTorch holds the networks for checkpoints, draws the
// sampling noise, and is the autograd reference the update is tested against
// (trainer/sac_autograd_reference.h).
#ifndef DRIFTLAB_TRAINER_SAC_H_
#define DRIFTLAB_TRAINER_SAC_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "trainer/replay_buffer.h"

namespace driftlab {

// Every SAC hyperparameter. Defaults from the paper's Table 3 where it gives one.
struct SacConfig {
  int hidden_units = 256;  // Width of each hidden layer (actor and critics). Not in the paper.
  int hidden_layers = 2;   // Not in the paper; CleanRL's 256-256.
  int batch_size = 128;    // Table 3.
  int buffer_capacity = 300000;   // Table 3.
  double gamma = 0.995;           // Table 3 discount factor.
  int actor_update_interval = 5;  // Table 3: actor : critic = 1 : 5.
  double tau = 0.005;             // Table 3 target network update parameter.
  double actor_lr = 1e-4;         // Table 3.
  double critic_lr = 1e-3;        // Table 3.
  double alpha_lr = 1e-4;         // Entropy temperature learning rate (not in the paper).
  double initial_alpha = 0.2;     // Starting temperature (not in the paper).
  bool auto_entropy = true;       // Tune alpha towards target_entropy.
  double target_entropy = 0.0;    // 0 = automatic: -|A| (the action dimension).
  double log_std_min = -5.0;      // Actor log-std range (tanh-rescaled).
  double log_std_max = 2.0;
  uint64_t seed = 1;      // Network initialisation and action sampling.
  int torch_threads = 1;  // Intra-op threads (docs/benchmarks.md).
  // OpenBLAS threads (when OpenBLAS is the system BLAS); 0 = one per core, OpenBLAS's own
  // default. More than one makes a lone update faster but spins through training, doubling the
  // CPU used for the same wall time (docs/benchmarks.md).
  int blas_threads = 1;
  // Threads one update runs on (1 or 2; docs/trainer.md, "The fast update"). The update is split
  // into the same pieces whatever the count (the two critics, halves of the batch), so the
  // result is bit-identical for 1 and 2; 2 puts both cores of a 2-core machine to work.
  int update_threads = 2;
  // Observations are divided by these (one per value, positive) before they reach the networks,
  // so that inputs in raw units (metres, up to ~30 ahead) arrive at O(1). Empty: no scaling.
  // Fixed (not running statistics), so that a checkpoint carries them and evaluation needs
  // nothing else. Not in the paper.
  std::vector<double> observation_scale;

  Status IsValid() const;
};

// What one update did.
struct SacUpdateInfo {
  double critic_loss = 0.0;  // Sum of both critics' MSE.
  double q_mean = 0.0;       // Mean Q1 on the batch.
  bool actor_updated = false;
  double actor_loss = 0.0;  // Last actor update's loss.
  double alpha = 0.0;
  double alpha_loss = 0.0;
  double entropy = 0.0;  // -mean log pi of the batch's sampled actions (last actor update).
};

class SacPolicy;

class SacAgent {
 public:
  // Networks for `obs_dim` inputs and actions bounded by [action_low, action_high] per element.
  static StatusOr<std::unique_ptr<SacAgent>> Create(int obs_dim,
                                                    const std::vector<double>& action_low,
                                                    const std::vector<double>& action_high,
                                                    const SacConfig& config);
  ~SacAgent();

  // An action for `obs` (exactly obs_dim() values; a programmer error otherwise) within the
  // bounds: sampled from the policy, or its mean when `deterministic`.
  void Act(const std::vector<double>& obs, bool deterministic, double* action);
  // One critic update (and the actor, alpha every actor_update_interval-th call).
  SacUpdateInfo Update(const TransitionBatch& batch);

  // A copy of the policy for acting on another thread while this agent updates (the overlapped
  // trainer), with its own sampling noise (seeded by `seed`) and the actor's current weights.
  // It must not outlive the agent.
  std::unique_ptr<SacPolicy> MakePolicy(uint64_t seed) const;
  // Hands the actor's current weights to `policy`; its next Act uses them. Call it from the
  // thread that updates; it may run while another thread is in policy->Act.
  void PublishPolicy(SacPolicy* policy) const;

  int64_t critic_updates() const;
  int obs_dim() const;
  double alpha() const;
  const SacConfig& config() const;

  // Writes a checkpoint: actor, critics, targets, optimisers, alpha, the update counter and the
  // sampling generator's state, so that Load then continues the run exactly.
  Status Save(const std::string& path) const;
  // Restores a checkpoint written by Save for the same observation and action sizes; names the
  // file and the mismatch otherwise.
  Status Load(const std::string& path);
  // Creates an agent with the architecture stored in a checkpoint and loads it (for evaluation).
  static StatusOr<std::unique_ptr<SacAgent>> FromCheckpoint(const std::string& path,
                                                            const std::vector<double>& action_low,
                                                            const std::vector<double>& action_high);

 private:
  friend class SacPolicy;
  struct Impl;
  explicit SacAgent(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// See SacAgent::MakePolicy.
class SacPolicy {
 public:
  ~SacPolicy();
  // As SacAgent::Act, with the weights last published.
  void Act(const std::vector<double>& obs, bool deterministic, double* action);

 private:
  friend class SacAgent;
  struct Impl;
  explicit SacPolicy(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// Log-density of a = low + (tanh(u) + 1) / 2 (high - low) for u ~ N(mean, exp(log_std)^2),
// per sample, summed over the action dimensions, with the numerically stable form
// log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)). `u` holds the pre-squash samples; all
// three are row-major [n, dim]. The same function the actor uses (exposed for tests).
std::vector<double> SquashedGaussianLogProb(const std::vector<double>& mean,
                                            const std::vector<double>& log_std,
                                            const std::vector<double>& u, int dim,
                                            const std::vector<double>& action_scale);

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_SAC_H_

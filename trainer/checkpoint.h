// Checkpoints on disk: writing a trainer's checkpoint so that a kill never leaves half of one,
// and finding a policy's checkpoint and preset from what a user names.
#ifndef DRIFTLAB_TRAINER_CHECKPOINT_H_
#define DRIFTLAB_TRAINER_CHECKPOINT_H_

#include <cstdint>
#include <string>

#include "base/status.h"

namespace driftlab {

class Trainer;  // trainer/trainer.h

// Writes the trainer's checkpoint to DIR/checkpoint atomically (via DIR/checkpoint.tmp and a
// rename), so that a kill at any moment leaves a whole checkpoint. INTERNAL naming the directory
// when it cannot be created or replaced; the trainer's own error when saving fails.
Status SaveCheckpointAtomically(const Trainer& trainer, const std::string& dir,
                                const std::string& name = "checkpoint");

// Writes the trainer's policy alone (Trainer::SavePolicy) to DIR/best atomically: the best
// evaluation's policy, which evaluations of the run use by default.
Status SaveBestPolicyAtomically(const Trainer& trainer, const std::string& dir);

// Which of a run's policies a run directory names: the best evaluation's (DIR/best, when the run
// has one) or the latest (DIR/checkpoint).
enum class PolicyChoice { kBest, kFinal };

// Resolves a policy given as a run directory, its checkpoint (or best) directory or the .pt file
// to the .pt path, and reads the run's preset and settings from its trainer.txt (empty when
// unknown).
struct PolicyLocation {
  std::string checkpoint_pt;
  std::string checkpoint = "final";  // "best" when a run directory resolved to DIR/best.
  std::string preset;
  std::string settings;            // The run's training settings ("name=value,..."), if any.
  std::string surface = "tarmac";  // The surface it was trained on.
};
PolicyLocation LocatePolicy(const std::string& policy, PolicyChoice choice = PolicyChoice::kBest);

// A checkpoint's counters (DIR/trainer.txt, as Trainer::SaveCheckpoint writes it), read without
// loading the agent or the buffer. INVALID_ARGUMENT naming the file when it is missing or not a
// trainer checkpoint.
struct CheckpointCounters {
  int episodes_done = 0;
  int64_t env_steps = 0;
  double train_time_s = 0.0;  // Training wall time; 0 in checkpoints from before budgets.
};
StatusOr<CheckpointCounters> ReadCheckpointCounters(const std::string& dir);

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_CHECKPOINT_H_

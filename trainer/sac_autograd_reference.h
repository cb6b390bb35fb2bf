// The SAC update as LibTorch autograd computes it: the update trainer/sac.cc ran before its
// gradients were written out by hand, kept as the independent reference the fast update is tested
// against (trainer/sac_test.cc). Test-only (linked into the SAC test, not the library).
#ifndef DRIFTLAB_TRAINER_SAC_AUTOGRAD_REFERENCE_H_
#define DRIFTLAB_TRAINER_SAC_AUTOGRAD_REFERENCE_H_

#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "trainer/replay_buffer.h"
#include "trainer/sac.h"

namespace driftlab {

class SacAutogradReference {
 public:
  // Starts from the checkpoint of an agent that has not updated yet (fresh optimisers), with
  // the config and bounds it was created with: the same weights and the same sampling noise.
  static StatusOr<std::unique_ptr<SacAutogradReference>> FromFreshCheckpoint(
      const std::string& path, int obs_dim, const std::vector<double>& low,
      const std::vector<double>& high, const SacConfig& config);
  ~SacAutogradReference();

  SacUpdateInfo Update(const TransitionBatch& batch);
  // The largest |difference| between this reference's parameters (five networks and log alpha)
  // and those of a checkpoint written by SacAgent::Save.
  StatusOr<double> MaxParameterDifference(const std::string& path) const;

 private:
  struct Impl;
  explicit SacAutogradReference(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_SAC_AUTOGRAD_REFERENCE_H_

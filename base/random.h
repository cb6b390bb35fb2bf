// A small, portable, seeded random generator (SplitMix64): the same numbers on every platform
// and standard library, so that a seed reproduces an episode exactly.
#ifndef DRIFTLAB_BASE_RANDOM_H_
#define DRIFTLAB_BASE_RANDOM_H_

#include <cstdint>

namespace driftlab {

class Rng {
 public:
  explicit Rng(uint64_t seed) : state_(seed) {}
  uint64_t NextU64() {
    uint64_t z = (state_ += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
  }
  // Uniform in [0, 1).
  double Uniform() { return static_cast<double>(NextU64() >> 11) * 0x1.0p-53; }
  // Uniform in [lo, hi).
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  // The whole state: Rng(state()) continues this generator's sequence exactly.
  uint64_t state() const { return state_; }

 private:
  uint64_t state_;
};

}  // namespace driftlab

#endif  // DRIFTLAB_BASE_RANDOM_H_

// Which kernels the system BLAS serves the SAC update with. OpenBLAS (DYNAMIC_ARCH) picks them
// for the CPU at start-up unless OPENBLAS_CORETYPE names a core; on this project's AVX-512
// machines its own choice (Cooperlake) runs the update ~1.5x faster than Haswell's AVX2 kernels,
// which the development machines' environment forces (docs/benchmarks.md).
#ifndef DRIFTLAB_TRAINER_BLAS_H_
#define DRIFTLAB_TRAINER_BLAS_H_

#include <string>

namespace driftlab {

// The OpenBLAS core in use ("Cooperlake", "SkylakeX", "Haswell", ...), or "" when the BLAS is
// not OpenBLAS.
std::string BlasCoreName();

// A one-line hint when OPENBLAS_CORETYPE holds OpenBLAS to AVX2 kernels on a CPU with AVX-512
// (F, CD, DQ, BW, VL), saying how to get the faster ones; "" otherwise.
std::string BlasKernelHint();

}  // namespace driftlab

#endif  // DRIFTLAB_TRAINER_BLAS_H_

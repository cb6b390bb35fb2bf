#include "trainer/blas.h"

#include <cstdlib>

// OpenBLAS's own symbol, weak: absent when another BLAS serves the process.
extern "C" char* openblas_get_corename() __attribute__((weak));

namespace driftlab {

std::string BlasCoreName() {
  return openblas_get_corename != nullptr ? std::string(openblas_get_corename()) : std::string();
}

std::string BlasKernelHint() {
  const std::string core = BlasCoreName();
  const char* forced = std::getenv("OPENBLAS_CORETYPE");
  if (core.empty() || forced == nullptr || (core != "Haswell" && core != "Zen")) return "";
  __builtin_cpu_init();
  const bool avx512 = __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512cd") &&
                      __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx512bw") &&
                      __builtin_cpu_supports("avx512vl");
  if (!avx512) return "";
  return "note: OPENBLAS_CORETYPE=" + std::string(forced) + " holds OpenBLAS to its " + core +
         " (AVX2) kernels on a CPU with AVX-512; unset it for ~1.5x faster SAC updates "
         "(docs/benchmarks.md)";
}

}  // namespace driftlab

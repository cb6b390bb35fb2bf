#!/usr/bin/python3
"""GFLOP/s of the SAC update's matrix products on one core, through torch.mm (the system BLAS).

    /usr/bin/python3 tools/blas_gemm_rates.py
    OPENBLAS_CORETYPE=Haswell /usr/bin/python3 tools/blas_gemm_rates.py   # a chosen kernel set

Prints the OpenBLAS build and core in use, then one line per shape (m x k times k x n): a
critic's hidden layer forward (128 x 256 x 256), its first layer (128 x 40 x 256), a weight
gradient (256 x 128 x 256) and the output layer (128 x 256 x 1). Needs python3-torch.
"""
import ctypes
import time

import torch


def main():
    torch.set_num_threads(1)
    try:
        blas = ctypes.CDLL("libblas.so.3")
        blas.openblas_get_config.restype = ctypes.c_char_p
        blas.openblas_get_corename.restype = ctypes.c_char_p
        blas.openblas_set_num_threads(1)
        print("OpenBLAS:", blas.openblas_get_config().decode(), "| core:",
              blas.openblas_get_corename().decode())
    except (OSError, AttributeError):
        print("the system BLAS is not OpenBLAS")
    for m, k, n in [(128, 256, 256), (128, 40, 256), (256, 128, 256), (128, 256, 1)]:
        a, b, c = torch.randn(m, k), torch.randn(k, n), torch.empty(m, n)
        for _ in range(50):
            torch.mm(a, b, out=c)
        reps = 2000
        start = time.perf_counter()
        for _ in range(reps):
            torch.mm(a, b, out=c)
        dt = (time.perf_counter() - start) / reps
        print(f"{m} x {k} x {n}: {dt * 1e6:.1f} us, {2 * m * k * n / dt / 1e9:.1f} GFLOP/s")


if __name__ == "__main__":
    main()

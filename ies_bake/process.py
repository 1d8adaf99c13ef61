"""Process-wide settings that only a program of its own may make: the ``ies-bake`` command calls
:func:`tune_cli_process` first thing. A library must not change its host process's allocator or
thread pools, so ``import ies_bake`` and :func:`ies_bake.bake` never do; an application that
embeds the bake can make the same setting itself (README, "Benchmarks").

Measured on the benchmark room's ``ies-bake bake`` (``benchmarks/run.py --sections process``):

* **OpenBLAS runs on one thread.** A few host steps multiply (n, 3) arrays by 3 x 3 matrices; with
  its default pool OpenBLAS starts a thread a core for them, and those threads spin after each call,
  taking the cores from Embree's tracers and PoCL's kernels, which already use every core. Set only
  where the user has not set ``OPENBLAS_NUM_THREADS`` (or ``OMP_NUM_THREADS``) and only before numpy
  is first imported (the setting is read when OpenBLAS loads). A/B, medians of 10 processes:
  process CPU 1.87 -> 1.77 s, wall within the noise.
* Not done: keeping freed memory in glibc's heap (mallopt M_MMAP_THRESHOLD / M_TRIM_THRESHOLD)
  cut the bake's page faults by ~30 % but made the process slower on the benchmark VM: numpy's
  large arrays, when mapped on their own, get transparent huge pages, heap memory does not.
"""
from __future__ import annotations

import os
import sys


def single_thread_blas() -> bool:
    """One OpenBLAS thread unless the user said otherwise; True where it was set here (only
    possible before numpy's first import)."""
    if "numpy" in sys.modules or "OPENBLAS_NUM_THREADS" in os.environ or "OMP_NUM_THREADS" in os.environ:
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    return True


def tune_cli_process() -> None:
    """The settings above, for the ``ies-bake`` process."""
    single_thread_blas()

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
* **No transparent huge pages for numpy's arrays.** numpy asks the kernel for huge pages
  (``madvise(MADV_HUGEPAGE)``) on every large array. Where THP is in "madvise" mode, each first
  touch of such an array then faults in, zeroes and may compact memory 2 MiB at a time: on the
  benchmark VM 100 MB of fresh arrays took 0.38-0.45 s with the advice and 0.05 s without it. A bake
  allocates and frees its tile buffers and previews as it goes, so it pays this again and again
  for little TLB gain (it streams through its arrays once). Set ``NUMPY_MADVISE_HUGEPAGE=0``
  (numpy's own switch, read when numpy is first imported) unless the user set it. Measured, the
  room's ``ies-bake bake``, three interleaved pairs: 1.68 / 1.68 / 1.38 s -> 1.29 / 1.26 / 1.28 s wall,
  system time 0.79 -> 0.27 s; medians of 6 with 3 s idle before each process (a user's single
  run) 1.67 -> 1.23 s, back to back 1.17 -> 1.15 s (the guest had not yet handed the last
  process's memory back to the host); the 80k-triangle warm bake in one process 1.47 -> 1.32 s.
* **The process ends without tearing the interpreter down.** Once :func:`ies_bake.cli.main` has
  returned, every output is written, fsynced and renamed into place, and every temporary folder,
  worker pool and cluster is closed; what is left is the interpreter's finalization (freeing every
  module, the OpenCL context and the Embree scene one object at a time), 0.05-0.08 s of the room's
  process. :func:`exit_now` runs the ``atexit`` handlers (weakref finalizers, thread pools'
  joins, logging's flush), flushes stdout and stderr, and ends the process with the exit code.
  Measured, three pairs: 0.07-0.08 s from ``main``'s return to the process's end -> 0.02 s.
* Not done: keeping freed memory in glibc's heap (``MALLOC_MMAP_THRESHOLD_`` /
  ``MALLOC_TRIM_THRESHOLD_``, which only take effect from the process's start) cuts the page faults
  by another third, but with 3 s idle before each process the room took 1.265-1.452 s against
  1.268 s plain (medians of 6, three settings), for 30 MB more resident memory; with huge pages on
  it was slower.
"""
from __future__ import annotations

import os
import sys


def _default_before_numpy(name: str, value: str, *also: str) -> bool:
    """Set the environment variable ``name`` to ``value`` unless the user set it (or one of
    ``also``, which overrides it) or numpy is already imported (it reads these when it loads);
    True where it was set here."""
    if "numpy" in sys.modules or any(k in os.environ for k in (name, *also)):
        return False
    os.environ[name] = value
    return True


def single_thread_blas() -> bool:
    """One OpenBLAS thread unless the user said otherwise (``OPENBLAS_NUM_THREADS`` or
    ``OMP_NUM_THREADS``); True where it was set here (only possible before numpy's first import)."""
    return _default_before_numpy("OPENBLAS_NUM_THREADS", "1", "OMP_NUM_THREADS")


def no_numpy_hugepages() -> bool:
    """numpy's arrays on ordinary pages unless the user said otherwise; True where it was set here
    (only possible before numpy's first import). A value of the user's that numpy cannot read (it
    takes an integer, and fails to import otherwise) is a BakeError naming the variable."""
    value = os.environ.get("NUMPY_MADVISE_HUGEPAGE")
    if value is not None:
        try:
            int(value)
        except ValueError:
            from .errors import BakeError

            raise BakeError(None, "NUMPY_MADVISE_HUGEPAGE", f"must be an integer, numpy's huge-page switch "
                            f"(0 off, 1 on), got {value!r}") from None
    return _default_before_numpy("NUMPY_MADVISE_HUGEPAGE", "0")


def exit_now(code: int) -> None:
    """End the ``ies-bake`` process with ``code`` after its ``atexit`` handlers, without the
    interpreter's teardown (above). Only for the process's last step: nothing may still be in
    flight (every file is closed by then, each through an atomic rename)."""
    import atexit

    atexit._run_exitfuncs()     # not public API, but the one way to run what exit would run
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):      # a closed pipe or stream: nothing more can reach it
            pass
    os._exit(int(code))


def tune_cli_process() -> None:
    """The settings above, for the ``ies-bake`` process (and, through its environment, the worker
    processes of ``--workers``)."""
    single_thread_blas()
    no_numpy_hugepages()

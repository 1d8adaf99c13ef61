"""Per-stage wall and CPU seconds of a bake."""
from __future__ import annotations

from contextlib import contextmanager
import time


class Stages:
    """Wall time and process CPU time (every thread, OpenCL's included) per stage, seconds: CPU
    over wall is the number of cores a stage kept busy."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
            self.cpu_seconds[name] = self.cpu_seconds.get(name, 0.0) + time.process_time() - c0

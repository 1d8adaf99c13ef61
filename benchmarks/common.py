"""What every benchmark section shares: run sizes (:class:`Mode`), small statistics and process
helpers, child processes answering one tagged JSON line, and the provenance of a run.

Nothing here measures anything; the sections (``sections/*.py``) do.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from ies_bake.jsonutil import json_default  # the one JSON encoding, re-exported for run.py


HERE = Path(__file__).resolve().parent
REPO = HERE.parent
#: The harness entry point; child processes run it with hidden flags (``--point``, ``--probe``).
RUN_PY = HERE / "run.py"

SCHEMA_VERSION = 1
#: Prefix of the one stdout line a child process answers with (anything else it prints is ignored).
RESULT_TAG = "IES_BAKE_BENCH_RESULT "
#: The bake's stage names, in report.json order (``seconds`` holds these, ``total`` and ``write``).
STAGES = ("load", "profiles", "kernel_build", "bvh_build", "rasterise", "tiles", "exact_cull", "inside",
          "contribution", "cull", "shadow_rays", "trace", "accumulate", "dilate")


@dataclass(frozen=True)
class Mode:
    """Sizes of one harness run.

    repeats : timed repeats (after one warm-up) of the section 1/3 bakes, raw traces and kernels
    shadow_* : the benchmark room of sections 1 and 3: triangles, lights, lightmap side (texels),
        BakeSettings.samples (S x S sub-samples per texel)
    kernel_* : section 2 inputs: samples, lights, octahedral profile grid R
    demo_repeats : cold + warm `ies-bake demo` pairs (and kernel-build probe pairs)
    scaling_base : the settings every scaling point starts from; points bake at ``samples`` = 1
        (one sample per texel) so that the 4096^2 point fits the run, every other setting is the
        BakeSettings default
    scaling : curve -> (parameter varied, values, overrides of scaling_base)
    point_timeout_s : wall-clock limit of one scaling point's process
    point_repeats, point_repeat_below_s : a point bakes point_repeats times (median), only once if
        one bake takes longer than point_repeat_below_s seconds
    process_resolution, process_repeats : the ``process`` section's room (lightmap side, timed
        ``ies-bake bake`` processes after one untimed warm-up)
    process_idle_s : seconds idle before each timed room process (see sections/process.py)
    process_numpy_resolution : the small room both devices bake for the numpy-twin ratio
    indirect_* : the ``indirect`` section's room (lightmap side, triangles), its error curve
        (``indirect_rays`` values), the reference run's ray count and the K whose gather rays are
        timed against raw Embree
    distributed_* : the ``distributed`` section's room (lightmap side, triangles, lights)
    groups_resolution : the ``groups`` section's demo room lightmap side
    """

    name: str
    repeats: int
    shadow_triangles: int
    shadow_lights: int
    shadow_resolution: int
    shadow_samples: int
    kernel_samples: int
    kernel_lights: int
    kernel_profile_resolution: int
    demo_repeats: int
    scaling_base: dict
    scaling: dict
    point_timeout_s: float
    point_repeats: int = 3
    point_repeat_below_s: float = 20.0
    process_resolution: int = 1024
    process_repeats: int = 5
    process_numpy_resolution: int = 256
    process_idle_s: float = 3.0
    indirect_resolution: int = 512
    indirect_triangles: int = 60_000
    indirect_rays: tuple = (64, 128, 256, 512, 1024, 2048)
    indirect_reference_rays: int = 4096
    indirect_rate_rays: int = 256
    distributed_resolution: int = 2048
    distributed_triangles: int = 2_448
    distributed_lights: int = 8
    groups_resolution: int = 128


_BASE = {"triangles": 80_000, "lights": 8, "resolution": 512, "samples": 1, "tile_size": 262144}

MODES = {
    "full": Mode(
        "full", repeats=5, shadow_triangles=80_000, shadow_lights=32, shadow_resolution=1024, shadow_samples=2,
        kernel_samples=65536, kernel_lights=32, kernel_profile_resolution=256, demo_repeats=3,
        scaling_base=_BASE,
        scaling={"lightmap_size": ("resolution", [256, 512, 1024, 2048, 4096], {"lights": 32}),
                 "lights": ("lights", [1, 4, 16, 64, 256], {}),
                 "triangles": ("triangles", [1_000, 10_000, 100_000, 1_000_000], {}),
                 "tile_size": ("tile_size", [4096, 16384, 65536, 262144, 1048576], {"resolution": 1024})},
        point_timeout_s=900.0),
    "quick": Mode(
        "quick", repeats=5, shadow_triangles=80_000, shadow_lights=32, shadow_resolution=512, shadow_samples=2,
        kernel_samples=65536, kernel_lights=32, kernel_profile_resolution=256, demo_repeats=1,
        scaling_base=_BASE,
        scaling={"lightmap_size": ("resolution", [256, 1024, 4096], {"lights": 32}),
                 "lights": ("lights", [1, 8, 32], {}),
                 "triangles": ("triangles", [1_000, 100_000], {}),
                 "tile_size": ("tile_size", [65536, 262144], {})},
        point_timeout_s=300.0, indirect_rays=(128, 256, 512, 1024), indirect_reference_rays=2048,
        distributed_resolution=1024),
    "smoke": Mode(
        "smoke", repeats=1, shadow_triangles=2_000, shadow_lights=2, shadow_resolution=48, shadow_samples=1,
        kernel_samples=4096, kernel_lights=4, kernel_profile_resolution=64, demo_repeats=1,
        scaling_base={"triangles": 1_000, "lights": 2, "resolution": 32, "samples": 1, "tile_size": 1024},
        scaling={"lightmap_size": ("resolution", [32, 48], {}),
                 "lights": ("lights", [1, 3], {}),
                 "triangles": ("triangles", [1_000, 2_000], {}),
                 "tile_size": ("tile_size", [256, 1024], {})},
        point_timeout_s=120.0, point_repeats=1, point_repeat_below_s=0.0,
        process_resolution=64, process_repeats=1, process_numpy_resolution=32, process_idle_s=0.0,
        indirect_resolution=32, indirect_triangles=2_000, indirect_rays=(16, 32), indirect_reference_rays=64,
        indirect_rate_rays=16, distributed_resolution=64, distributed_triangles=1_000, distributed_lights=2,
        groups_resolution=24),
}


# ------------------------------------------------------------------------------------------------
# small helpers

def median(xs) -> float:
    return float(statistics.median(list(xs)))


def core_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, MiB.

    Linux: VmHWM of /proc/self/status, the high-water mark of this address space. Not ru_maxrss:
    Linux carries a process's ru_maxrss across fork + exec, so a child started by a large parent
    would report the parent's size. Elsewhere ru_maxrss (bytes on macOS, KiB otherwise)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 2**20 if sys.platform == "darwin" else rss / 1024.0


def child_env(pocl_cache: str | None = None, program_cache: str | None = None) -> dict:
    """This process's environment for a child: the checkout first on PYTHONPATH; ``pocl_cache``
    as POCL_CACHE_DIR and ``program_cache`` as IES_BAKE_CACHE_DIR (ies_bake's binary cache of
    built programs) where given. Children bake cold (ies_bake.reuse's disk cache off) unless the
    caller's environment sets IES_BAKE_GEOMETRY_CACHE."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env.setdefault("IES_BAKE_GEOMETRY_CACHE", "0")
    if pocl_cache is not None:
        env["POCL_CACHE_DIR"] = pocl_cache
    if program_cache is not None:
        env["IES_BAKE_CACHE_DIR"] = program_cache
    return env


def run_child(args: list[str], *, timeout: float, env: dict | None = None) -> tuple[dict, float]:
    """Run ``run.py ARGS`` in a new interpreter; returns (its tagged JSON answer, wall seconds)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(RUN_PY), *args], capture_output=True,
                          text=True, timeout=timeout, env=env or child_env(), cwd=str(REPO))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"child {args[:1]} exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG):]), wall
    raise RuntimeError(f"child {args[:1]} printed no result: {proc.stdout[-500:]} {proc.stderr[-1500:]}")


def answer(obj: dict) -> None:
    print(RESULT_TAG + json.dumps(obj, default=json_default), flush=True)


def atomic_write(path: Path, data: bytes) -> None:
    """``data`` to ``path`` atomically, fsynced: the package's one writer."""
    from ies_bake import atomic

    atomic.write_bytes(path, data)


def bake_settings(**kw):
    from ies_bake import BakeSettings

    return BakeSettings(previews=False, **kw)


# ------------------------------------------------------------------------------------------------
# provenance

def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(dist: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _git(*args) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=str(REPO), capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def stage_medians(reports: list[dict]) -> dict:
    """Per-stage median seconds over bake reports (a stage missing from a report counts 0)."""
    keys = sorted({k for r in reports for k in r["seconds"]})
    return {k: median(r["seconds"].get(k, 0.0) for r in reports) for k in keys}


def provenance(mode: Mode) -> dict:
    import ies_bake
    from ies_bake.device.runner import Runner

    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "date_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "mode": mode.name,
        "argv": sys.argv[1:],
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cores_available": core_count(),
        "os": platform.platform(),
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "opencl": Runner().description,
        "packages": {d: _version(d) for d in ("numpy", "pyopencl", "pocl-binary-distribution", "embreex",
                                              "OpenEXR", "trimesh", "matplotlib")},
        "ies_bake_version": ies_bake.__version__,
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "load_average_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        # the process settings of ies_bake.process (run.py makes the CLI's own), and the kernel's
        # transparent huge page mode, which decides what the huge-page setting is worth
        "process_environment": {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                               "NUMPY_MADVISE_HUGEPAGE")},
        "transparent_hugepage": _read_text("/sys/kernel/mm/transparent_hugepage/enabled"),
    }


def _read_text(path: str) -> str | None:
    try:
        return Path(path).read_text().strip()
    except OSError:
        return None


def cli_command(*args: str) -> list[str]:
    """``ies-bake ARGS``: the console script beside this interpreter when installed, else
    ``python -m ies_bake.cli ARGS``."""
    exe = Path(sys.executable).parent / ("ies-bake.exe" if os.name == "nt" else "ies-bake")
    if exe.is_file() and os.access(exe, os.X_OK):
        return [str(exe), *args]
    return [sys.executable, "-m", "ies_bake.cli", *args]

#!/usr/bin/env python
"""ies_bake benchmark harness: the bake against baselines measured in the same run.

    python benchmarks/run.py [--quick | --smoke] [--json OUT.json] [--plot OUT.png] [--markdown [OUT.md]]

Sections (see benchmarks/README.md for what each number means):

1. shadow   -- bake a procedural furnished room, record the exact shadow rays the bake traces
               (every ``EmbreeVisibility.occluded_shifted`` call, during the untimed warm-up bake), trace
               the same rays raw with embreex, one contiguous chunk per core, one thread per core:
               the ceiling. shadow_vs_embree_ratio = bake shadow-stage rate / raw rate.
2. kernel   -- the OpenCL ``contribution`` kernel (profiling-event time) vs
               ``reference.NumpyBackend.contribution`` on the same samples and lights; kernel build
               cold (fresh empty POCL_CACHE_DIR) and cached, each in a new process.
3. end_to_end -- pairs / s and samples / s of the timed bakes of section 1, per-stage times.
4. scaling  -- lightmap size, light count, triangle count, tile size; one subprocess per point,
               so peak RSS is that point's own.
5. demo     -- culling on the built-in demo scene, ``ies-bake demo`` wall time cold and warm.

Machines here are noisy shared boxes: ratios against baselines from the same run are the primary
figures; absolute numbers come with the machine named in "provenance". Every timed figure is the
median of repeats after an untimed warm-up.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
if str(REPO) not in sys.path:  # a source checkout: ies_bake need not be installed
    sys.path.insert(0, str(REPO))


def _load_scenes():
    # Loaded by path under a private name: a bare ``import scenes`` (or a namespace ``benchmarks``)
    # could pick up an unrelated installed module of the same name.
    name = "ies_bake_benchmark_scenes"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, HERE / "scenes.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


scenes = _load_scenes()

SCHEMA_VERSION = 1
#: Prefix of the one stdout line a child process answers with (anything else it prints is ignored).
RESULT_TAG = "IES_BAKE_BENCH_RESULT "
#: Stages whose sum is the bake's shadow stage: culling zero pairs, building rays, tracing them
#: (the tracing threads also zero the occluded pairs) -- everything between the contribution and
#: the accumulation.
SHADOW_STAGES = ("cull", "shadow_rays", "trace")
STAGES = ("load", "profiles", "kernel_build", "bvh_build", "rasterise", "tiles", "inside", "contribution",
          "cull", "shadow_rays", "trace", "accumulate", "dilate")
#: The issue's memory limit for the 4096^2, 32-light bake: 4 GB = 4e9 bytes, in MiB.
RSS_LIMIT_MIB = 4e9 / 2**20

#: name -> (operator, target, what it compares). ">=": measured must reach it; "<": stay under.
TARGETS = {
    "shadow_vs_embree_ratio": (">=", 0.8, "bake shadow-stage rays/s over raw Embree rays/s, same rays, same threads"),
    "end_to_end_vs_embree_ratio": (">=", 0.7, "whole-bake texel-light pairs/s over raw Embree rays/s"),
    "kernel_vs_numpy_speedup": (">=", 20.0, "numpy contribution seconds over OpenCL kernel event seconds"),
    "demo_cold_seconds": ("<", 10.0, "`ies-bake demo` wall time, new process, empty PoCL cache"),
    "demo_warm_seconds": ("<", 3.0, "`ies-bake demo` wall time, new process, warm PoCL cache"),
    "peak_rss_4096_32_mib": ("<", RSS_LIMIT_MIB, "peak RSS of the 4096^2-texel, 32-light bake process (4 GB)"),
}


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
        point_timeout_s=300.0),
    "smoke": Mode(
        "smoke", repeats=1, shadow_triangles=2_000, shadow_lights=2, shadow_resolution=48, shadow_samples=1,
        kernel_samples=4096, kernel_lights=4, kernel_profile_resolution=64, demo_repeats=1,
        scaling_base={"triangles": 1_000, "lights": 2, "resolution": 32, "samples": 1, "tile_size": 1024},
        scaling={"lightmap_size": ("resolution", [32, 48], {}),
                 "lights": ("lights", [1, 3], {}),
                 "triangles": ("triangles", [1_000, 2_000], {}),
                 "tile_size": ("tile_size", [256, 1024], {})},
        point_timeout_s=120.0, point_repeats=1, point_repeat_below_s=0.0),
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


def child_env(pocl_cache: str | None = None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    if pocl_cache is not None:
        env["POCL_CACHE_DIR"] = pocl_cache
    return env


def run_child(args: list[str], *, timeout: float, env: dict | None = None) -> tuple[dict, float]:
    """Run ``run.py ARGS`` in a new interpreter; returns (its tagged JSON answer, wall seconds)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), *args], capture_output=True,
                          text=True, timeout=timeout, env=env or child_env(), cwd=str(REPO))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"child {args[:1]} exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith(RESULT_TAG):
            return json.loads(line[len(RESULT_TAG):]), wall
    raise RuntimeError(f"child {args[:1]} printed no result: {proc.stdout[-500:]} {proc.stderr[-1500:]}")


def answer(obj: dict) -> None:
    print(RESULT_TAG + json.dumps(obj, default=_json_default), flush=True)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_write(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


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
    }


# ------------------------------------------------------------------------------------------------
# 1 + 3: shadow stage vs the Embree ceiling, end to end

@contextmanager
def recording(cls, name: str, calls: list):
    """Wrap method ``name`` of ``cls`` so every call appends (args as numpy copies, result copy) to
    ``calls``; the class is restored exactly on exit (the wrapper may shadow an inherited method)."""
    had = name in cls.__dict__
    own = cls.__dict__.get(name)
    method = getattr(cls, name)

    def wrapper(self, *args, **kwargs):
        out = method(self, *args, **kwargs)
        calls.append((tuple(np.array(a) for a in args), np.array(out)))
        return out

    setattr(cls, name, wrapper)
    try:
        yield calls
    finally:
        if had:
            setattr(cls, name, own)
        else:
            delattr(cls, name)




def _stage_medians(reports: list[dict]) -> dict:
    keys = sorted({k for r in reports for k in r["seconds"]})
    return {k: median(r["seconds"].get(k, 0.0) for r in reports) for k in keys}


class RawEmbree:
    """The ceiling: bare embreex on the rays the bake traced. The same float32 scene-frame
    triangles as the bake's EmbreeVisibility (so the rounding matches); rays converted once,
    untimed; each trace splits the rays into one contiguous chunk per thread."""

    def __init__(self, scene, occluded_calls: list, closest_calls: list):
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh
        from ies_bake.visibility import scene_triangles

        tris = scene_triangles(scene)
        self.triangles = int(tris.shape[0])
        self.scene = rtcs.EmbreeScene()
        TriangleMesh(self.scene, np.ascontiguousarray(tris.astype(np.float32)))

        def origins(calls):   # the kernels wrote them, float32 in the scene frame
            o = np.concatenate([c[0][0] for c in calls]) if calls else np.zeros((0, 3))
            return np.ascontiguousarray(o, dtype=np.float32)

        def directions(calls):
            d = np.concatenate([c[0][1] for c in calls]) if calls else np.zeros((0, 3))
            return np.ascontiguousarray(d, dtype=np.float32)

        self.occ = (origins(occluded_calls), directions(occluded_calls),
                    np.ascontiguousarray(np.concatenate([c[0][2] for c in occluded_calls]), dtype=np.float32)
                    if occluded_calls else np.zeros(0, np.float32))
        self.occ_expected = (np.concatenate([c[1] for c in occluded_calls]) if occluded_calls
                             else np.zeros(0, bool))
        self.isect = (origins(closest_calls), directions(closest_calls))
        self.isect_expected = (np.concatenate([c[1] for c in closest_calls]) if closest_calls
                               else np.zeros(0, np.int64))
        z = np.zeros((1, 3), np.float32)   # BVH commit happens on the first query: do it untimed
        self.scene.run(z, np.float32([[0, 0, 1]]), dists=np.zeros(1, np.float32), query="OCCLUDED")

    def _trace(self, arrays, query: str, threads: int, pool):
        """(wall seconds, CPU seconds of this process, results) for one pass over ``arrays``."""
        n = arrays[0].shape[0]
        bounds = np.linspace(0, n, threads + 1).astype(np.int64)
        chunks = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        run = self.scene.run
        if query == "OCCLUDED":
            o, d, t = arrays
            work = lambda s: run(o[s], d[s], dists=t[s], query="OCCLUDED")   # noqa: E731
        else:
            o, d = arrays
            work = lambda s: run(o[s], d[s], query="INTERSECT")   # noqa: E731
        c0, t0 = time.process_time(), time.perf_counter()
        if n == 0:
            res = []
        elif threads == 1:
            res = [work(chunks[0])]
        else:
            res = list(pool.map(work, chunks))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        return wall, cpu, (np.concatenate(res) if res else np.zeros(0, np.int32))

    def occluded(self, threads: int, pool):
        return self._trace(self.occ, "OCCLUDED", threads, pool)

    def intersect(self, threads: int, pool):
        return self._trace(self.isect, "INTERSECT", threads, pool)


def bench_shadow(mode: Mode, threads: int) -> tuple[dict, dict, dict]:
    """Sections 1 and 3 from the same bakes: (shadow, inside, end_to_end). Bake repeats and raw
    traces are interleaved so that load from other processes hits both alike."""
    from ies_bake import bake
    from ies_bake.visibility import EmbreeVisibility

    t0 = time.perf_counter()
    scene = scenes.benchmark_scene(mode.shadow_triangles, mode.shadow_lights)
    build_s = time.perf_counter() - t0
    settings = bake_settings(resolution=mode.shadow_resolution, samples=mode.shadow_samples, threads=threads)
    occ_calls: list = []
    closest_calls: list = []
    # the warm-up bake (untimed) records every ray the bake traces
    with recording(EmbreeVisibility, "occluded_shifted", occ_calls), \
            recording(EmbreeVisibility, "_closest_shifted", closest_calls):
        warm = bake(scene, settings, progress=False).report
    raw = RawEmbree(scene, occ_calls, closest_calls)
    if raw.occ[0].shape[0] != warm["rays"] or raw.isect[0].shape[0] != warm["inside_rays"]:
        raise RuntimeError(f"recorded {raw.occ[0].shape[0]} shadow / {raw.isect[0].shape[0]} inside rays, "
                           f"the bake reports {warm['rays']} / {warm['inside_rays']}")
    n_calls = (len(occ_calls), len(closest_calls))
    del occ_calls, closest_calls
    reports, occ, isect, occ1 = [], [], [], []
    with ThreadPoolExecutor(max_workers=threads) as pool:
        _, _, res_occ = raw.occluded(threads, pool)            # warm-up
        _, _, res_isect = raw.intersect(threads, pool)
        for _ in range(mode.repeats):
            r = bake(scene, settings, progress=False).report
            if (r["pairs"], r["rays"], r["pairs_culled"], r["inside_rays"]) != (
                    warm["pairs"], warm["rays"], warm["pairs_culled"], warm["inside_rays"]):
                raise RuntimeError("bake repeats did different work: the bake is meant to be deterministic")
            reports.append(r)
            occ.append(raw.occluded(threads, pool)[:2])
            isect.append(raw.intersect(threads, pool)[:2])
        for _ in range(max(1, min(2, mode.repeats))):
            occ1.append(raw.occluded(1, pool)[:2])

    stages = _stage_medians(reports)
    rays, inside_rays = warm["rays"], warm["inside_rays"]
    raw_s = median(w for w, _ in occ)
    raw1_s = median(w for w, _ in occ1)
    raw_rate = rays / raw_s
    shadow_secs = [sum(r["seconds"].get(k, 0.0) for k in SHADOW_STAGES) for r in reports]
    shadow_s = median(shadow_secs)
    scene_info = {"triangles": scenes.triangle_count(scene), "lights": len(scene.lights),
                  "resolution": mode.shadow_resolution, "samples_per_texel": mode.shadow_samples ** 2,
                  "scene_build_seconds": build_s, "threads": threads}
    shadow = {
        "scene": scene_info,
        "rays": rays,
        "occluded_calls": n_calls[0],
        "bake_shadow_seconds": shadow_s,
        "bake_shadow_seconds_repeats": shadow_secs,
        "bake_shadow_stages": {k: stages.get(k, 0.0) for k in SHADOW_STAGES},
        "bake_shadow_rays_per_second": rays / shadow_s,
        "bake_trace_only_rays_per_second": rays / stages["trace"] if stages.get("trace") else None,
        "raw_embree": {
            "rays": int(raw.occ[0].shape[0]), "threads": threads, "triangles": raw.triangles,
            "seconds": raw_s, "seconds_repeats": [w for w, _ in occ],
            "cpu_utilisation": median(c / w for w, c in occ),
            "rays_per_second": raw_rate,
            "single_thread_seconds": raw1_s, "single_thread_rays_per_second": rays / raw1_s,
            "occluded": int(np.count_nonzero(res_occ == 0)),
            "mismatched_vs_bake": int(np.count_nonzero((res_occ == 0) != raw.occ_expected)),
        },
        "shadow_vs_embree_ratio": (rays / shadow_s) / raw_rate,
    }
    in_s = stages.get("inside", 0.0)
    isect_s = median(w for w, _ in isect)
    inside = {
        "rays": inside_rays, "closest_calls": n_calls[1],
        "bake_inside_seconds": in_s,
        "bake_inside_rays_per_second": inside_rays / in_s if in_s else None,
        "raw_intersect_seconds": isect_s,
        "raw_intersect_rays_per_second": inside_rays / isect_s if isect_s else None,
        "raw_intersect_cpu_utilisation": median(c / w for w, c in isect) if isect_s else None,
        "mismatched_vs_bake": int(np.count_nonzero(res_isect != raw.isect_expected)),
        "inside_vs_embree_ratio": (isect_s / in_s) if in_s and isect_s else None,
    }
    totals = [r["seconds"]["total"] for r in reports]
    total = median(totals)
    end_to_end = {
        "scene": scene_info,
        "pairs": warm["pairs"], "pairs_culled": warm["pairs_culled"], "rays": rays,
        "inside_rays": inside_rays, "samples": warm["samples"],
        "invalid_samples": warm["invalid_samples"], "tiles": warm["tiles"],
        "seconds_total": total,
        "seconds_total_repeats": totals,
        "stages": {k: stages.get(k, 0.0) for k in STAGES},
        "kernel_seconds": {k: median(r["kernel_seconds"].get(k, 0.0) for r in reports)
                           for k in sorted({k for r in reports for k in r["kernel_seconds"]})},
        "pairs_per_second": warm["pairs"] / total,
        "samples_per_second": warm["samples"] / total,
        "end_to_end_vs_embree_ratio": (warm["pairs"] / total) / raw_rate,
    }
    return shadow, inside, end_to_end


# ------------------------------------------------------------------------------------------------
# 2: irradiance kernel vs numpy, kernel build cold / cached

def kernel_inputs(n_samples: int, n_lights: int, resolution: int, layout: str = "tile"):
    """A LightsPack of ``n_lights`` room lights (demo profiles, octahedral grid R = ``resolution``)
    and ``n_samples`` texel samples of the benchmark room: ``layout`` "tile" takes a contiguous run
    of the atlas's samples in texel order (from its middle), as a bake's tiles are; "strided"
    spreads them evenly over the whole atlas (neighbouring samples far apart, so the profile
    lookups scatter: a pessimistic diagnostic)."""
    from ies_bake.device.pack import pack_lights
    from ies_bake.raster import rasterize

    scene = scenes.benchmark_scene(20_000, n_lights)
    grids: dict = {}

    def grid_for(light):
        if id(light.profile) not in grids:
            grids[id(light.profile)] = light.profile.to_grid(resolution)
        return grids[id(light.profile)]

    pack = pack_lights(scene.lights, grid_for)
    inst = scene.instances[0]
    side = 64
    while True:
        tex = rasterize(inst, side, side, 1)
        if tex.positions.shape[0] >= 2 * n_samples:
            break
        side *= 2
    k = tex.positions.shape[0]
    if layout == "tile":
        pick = np.arange((k - n_samples) // 2, (k - n_samples) // 2 + n_samples)
    else:
        pick = np.linspace(0, k - 1, n_samples).astype(np.int64)
    return pack, tex.positions[pick], tex.normals[pick], tex.geo_normals[pick]


def _time_kernel(mode: Mode, layout: str) -> dict:
    from ies_bake.device.opencl import OpenCLBackend
    from ies_bake.device.numpy_twin import NumpyBackend

    pack, pos, nrm, geo = kernel_inputs(mode.kernel_samples, mode.kernel_lights, mode.kernel_profile_resolution,
                                        layout)
    cl = OpenCLBackend(pack)
    cl.load_samples(pos, nrm, geo)
    ref = cl.contribution()                 # warm-up: PoCL generates the work-group code on first launch
    nb = NumpyBackend(pack)
    nb.load_samples(pos, nrm, geo)
    expect = nb.contribution()              # warm-up
    times = cl.runner.times.kernel_seconds
    ksecs, walls, nsecs = [], [], []
    # interleaved, so load from elsewhere hits both alike; at least 7 repeats, since one kernel
    # launch is ~10 ms and a single preempted repeat would move a median of 3
    for _ in range(max(7 if mode.name != "smoke" else 1, mode.repeats)):
        # three back-to-back launches per repeat, their median kept: a lone launch right after
        # the numpy pass (hundreds of MB of temporaries) starts with cold caches and sleeping
        # PoCL threads and measured ~1.6x slower than the launches a bake makes tile after tile
        per, per_wall = [], []
        for _ in range(3):
            before = times.get("contribution", 0.0)
            t0 = time.perf_counter()
            cl.contribution()
            per_wall.append(time.perf_counter() - t0)
            per.append(times["contribution"] - before)
        walls.append(median(per_wall))
        ksecs.append(median(per))
        t0 = time.perf_counter()
        nb.contribution()
        nsecs.append(time.perf_counter() - t0)
    peak = float(np.max(expect)) if expect.size else 0.0
    k, n = median(ksecs), median(nsecs)
    return {
        "layout": layout,
        "samples": int(pos.shape[0]), "lights": pack.count, "profile_resolution": mode.kernel_profile_resolution,
        "pairs": int(pos.shape[0]) * pack.count,
        "kernel_seconds": k, "kernel_seconds_repeats": ksecs,
        "kernel_call_wall_seconds": median(walls),
        "numpy_seconds": n, "numpy_seconds_repeats": nsecs,
        "kernel_pairs_per_second": pos.shape[0] * pack.count / k,
        "numpy_pairs_per_second": pos.shape[0] * pack.count / n,
        "kernel_vs_numpy_speedup": n / k,
        "max_abs_diff_over_peak": float(np.max(np.abs(ref.astype(np.float64) - expect)) / peak) if peak > 0 else 0.0,
        "peak_lux": peak,
    }


def bench_kernel(mode: Mode) -> dict:
    """Section 2 on a tile-like contiguous run of samples (the headline), plus the same on a
    strided subset under ``strided``."""
    out = _time_kernel(mode, "tile")
    out["strided"] = _time_kernel(mode, "strided")
    return out


def probe_build() -> dict:
    """(Child) OpenCL program build plus the first launch of each kernel on tiny inputs: PoCL
    generates the machine code per kernel and work-group size at the first enqueue."""
    t0 = time.perf_counter()
    from ies_bake.photometry import isotropic_profile
    from ies_bake.device.opencl import OpenCLBackend
    from ies_bake.device.pack import pack_lights
    from ies_bake.device.runner import Runner

    lights = scenes.room_lights(1, [isotropic_profile(100.0)])
    pack = pack_lights(lights, lambda l: l.profile.to_grid(16))
    t_import = time.perf_counter() - t0
    t1 = time.perf_counter()
    runner = Runner()
    t_program = time.perf_counter() - t1
    be = OpenCLBackend(pack, runner=runner)
    rng = np.random.default_rng(0)
    pos = rng.uniform(-1, 1, (64, 3)).astype(np.float32)
    nrm = np.tile(np.float32([0, 1, 0]), (64, 1))
    first = {}
    t2 = time.perf_counter()
    be.load_samples(pos, nrm, nrm)
    c = be.contribution()
    first["contribution"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    be.shadow_rays(np.arange(64, dtype=np.int32), 1e-4)
    first["shadow_rays"] = time.perf_counter() - t3
    t4 = time.perf_counter()
    be.accumulate(np.arange(65, dtype=np.int32), np.ones(64, bool), c)
    first["accumulate"] = time.perf_counter() - t4
    return {"import_seconds": t_import, "program_build_seconds": runner.times.build_seconds,
            "runner_seconds": t_program, "first_launch_seconds": first,
            "build_seconds": runner.times.build_seconds + sum(first.values())}


def bench_build(mode: Mode) -> dict:
    cold, cached = [], []
    for _ in range(mode.demo_repeats):
        with tempfile.TemporaryDirectory(prefix="ies_bake_pocl_") as cache:
            env = child_env(cache)
            a, wa = run_child(["--probe", "build"], timeout=300, env=env)
            b, wb = run_child(["--probe", "build"], timeout=300, env=env)
        cold.append({**a, "process_seconds": wa})
        cached.append({**b, "process_seconds": wb})
    return {
        "cold": cold, "cached": cached,
        "cold_seconds": median(c["build_seconds"] for c in cold),
        "cached_seconds": median(c["build_seconds"] for c in cached),
    }


# ------------------------------------------------------------------------------------------------
# 5: the demo scene

def demo_command(out_dir: str) -> list[str]:
    """``ies-bake demo -o OUT``: the console script beside this interpreter when installed, else
    ``python -m ies_bake.cli``."""
    exe = Path(sys.executable).parent / ("ies-bake.exe" if os.name == "nt" else "ies-bake")
    if exe.is_file() and os.access(exe, os.X_OK):
        return [str(exe), "demo", "-o", out_dir]
    return [sys.executable, "-m", "ies_bake.cli", "demo", "-o", out_dir]


def _demo_run(cache: str, work: Path, tag: str) -> dict:
    out = work / tag
    cmd = demo_command(str(out))
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=child_env(cache), cwd=str(work))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    rep = json.loads((out / "report.json").read_text())
    keep = ("pairs", "pairs_culled", "rays", "inside_rays", "samples", "lights_culled")
    return {"wall_seconds": wall, "stages": rep["seconds"], "kernel_seconds": rep.get("kernel_seconds", {}),
            **{k: rep[k] for k in keep}}


def bench_demo(mode: Mode) -> dict:
    """``ies-bake demo`` (which builds the demo scene into its output folder and bakes it with the
    demo's settings) in new processes; culling figures from the report.json it writes."""
    cold, warm = [], []
    with tempfile.TemporaryDirectory(prefix="ies_bake_demo_runs_") as work:
        for i in range(mode.demo_repeats):
            cache = os.path.join(work, f"pocl_{i}")
            os.mkdir(cache)
            cold.append(_demo_run(cache, Path(work), f"cold_{i}"))
            warm.append(_demo_run(cache, Path(work), f"warm_{i}"))
    rep = warm[-1]
    if any((r["pairs"], r["pairs_culled"], r["rays"]) != (rep["pairs"], rep["pairs_culled"], rep["rays"])
           for r in cold + warm):
        raise RuntimeError("demo runs did different work: the bake is meant to be deterministic")
    culling = {"pairs": rep["pairs"], "pairs_culled": rep["pairs_culled"], "rays": rep["rays"],
               "culled_fraction": rep["pairs_culled"] / rep["pairs"] if rep["pairs"] else 0.0,
               "lights_culled": rep["lights_culled"], "samples": rep["samples"]}
    return {"command": demo_command("OUT"), "culling": culling, "cold": cold, "warm": warm,
            "cold_seconds": median(c["wall_seconds"] for c in cold),
            "warm_seconds": median(c["wall_seconds"] for c in warm)}


# ------------------------------------------------------------------------------------------------
# 4: scaling, one subprocess per point

def run_point(spec: dict) -> dict:
    """(Child) build the point's scene, warm up on a 16^2 bake of it, then bake it ``repeats``
    times (only once if a bake takes longer than ``repeat_below_s``)."""
    from ies_bake import bake

    t0 = time.perf_counter()
    scene = scenes.benchmark_scene(spec["triangles"], spec["lights"])
    scene_s = time.perf_counter() - t0
    settings = bake_settings(resolution=spec["resolution"], samples=spec["samples"], tile_size=spec["tile_size"])
    bake(scene, replace(settings, resolution=16), progress=False)
    rss_before = peak_rss_mib()
    reports = []
    for _ in range(spec["repeats"]):
        reports.append(bake(scene, settings, progress=False).report)  # result arrays freed each time
        if reports[0]["seconds"]["total"] > spec["repeat_below_s"]:
            break
    r = reports[0]
    return {
        "triangles_actual": scenes.triangle_count(scene), "scene_build_seconds": scene_s,
        "pairs": r["pairs"], "pairs_culled": r["pairs_culled"], "rays": r["rays"], "samples": r["samples"],
        "inside_rays": r["inside_rays"], "tiles": r["tiles"],
        "seconds": median(x["seconds"]["total"] for x in reports),
        "stages": _stage_medians(reports), "repeats_done": len(reports),
        "peak_rss_mib": peak_rss_mib(), "peak_rss_before_bake_mib": rss_before,
    }


def bench_scaling(mode: Mode, log) -> dict:
    curves = {}
    for curve, (param, values, fixed) in mode.scaling.items():
        points = []
        for x in values:
            spec = {**mode.scaling_base, **fixed, param: x, "repeats": mode.point_repeats,
                    "repeat_below_s": mode.point_repeat_below_s}
            try:
                res, wall = run_child(["--point", json.dumps(spec)], timeout=mode.point_timeout_s)
                point = {"x": x, "settings": spec, **res, "process_seconds": wall}
                log(f"  {curve:<14} {param + '=' + str(x):<22} {res['seconds']:8.2f} s  {res['peak_rss_mib']:8.1f} MiB")
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                point = {"x": x, "settings": spec, "error": str(exc)[-2000:]}
                log(f"  {curve:<14} {param + '=' + str(x):<22} FAILED: {str(exc)[-200:]}")
            points.append(point)
        curves[curve] = {"parameter": param, "fixed": {**mode.scaling_base, **fixed}, "points": points}
    return curves


# ------------------------------------------------------------------------------------------------
# summary, table, markdown, plot

def _point(scaling: dict, curve: str, x) -> dict | None:
    for p in scaling.get(curve, {}).get("points", []):
        if p["x"] == x and "error" not in p:
            return p
    return None


def summarise(res: dict) -> dict:
    sh, e2e, k, demo, build = res["shadow"], res["end_to_end"], res["kernel"], res["demo"], res["build"]
    raw = sh["raw_embree"]["rays_per_second"]
    p4096 = _point(res["scaling"], "lightmap_size", 4096)
    s = {
        "raw_embree_rays_per_second": raw,
        "raw_embree_cpu_utilisation": sh["raw_embree"]["cpu_utilisation"],
        "bake_shadow_rays_per_second": sh["bake_shadow_rays_per_second"],
        "shadow_vs_embree_ratio": sh["bake_shadow_rays_per_second"] / raw,
        "pairs_per_second": e2e["pairs_per_second"],
        "samples_per_second": e2e["samples_per_second"],
        "end_to_end_vs_embree_ratio": e2e["pairs_per_second"] / raw,
        "inside_vs_embree_ratio": res["inside"]["inside_vs_embree_ratio"],
        "kernel_vs_numpy_speedup": k["numpy_seconds"] / k["kernel_seconds"],
        "kernel_build_cold_seconds": build["cold_seconds"],
        "kernel_build_cached_seconds": build["cached_seconds"],
        "rays_saved_by_culling": demo["culling"]["pairs_culled"],
        "rays_saved_by_culling_fraction": demo["culling"]["culled_fraction"],
        "demo_cold_seconds": demo["cold_seconds"],
        "demo_warm_seconds": demo["warm_seconds"],
        "peak_rss_4096_32_mib": p4096["peak_rss_mib"] if p4096 else None,
    }
    targets = {}
    for name, (op, target, meaning) in TARGETS.items():
        v = s[name]
        met = None if v is None else (v >= target if op == ">=" else v < target)
        targets[name] = {"op": op, "target": target, "measured": v, "met": met, "meaning": meaning}
    s["targets"] = targets
    return s


def _fmt(v, unit="") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        a = abs(v)
        txt = f"{v:.3g}" if a < 100 else (f"{v:,.0f}" if a < 1e6 else f"{v / 1e6:.2f}M")
        return txt + unit
    return f"{v:,}{unit}" if isinstance(v, int) else f"{v}{unit}"


SUMMARY_ROWS = [
    ("raw_embree_rays_per_second", "raw Embree occlusion rays/s (ceiling)", "/s"),
    ("raw_embree_cpu_utilisation", "  cores busy during raw trace (ideal: all)", ""),
    ("bake_shadow_rays_per_second", "bake shadow stage rays/s", "/s"),
    ("shadow_vs_embree_ratio", "shadow stage / raw Embree", "x"),
    ("pairs_per_second", "end-to-end texel-light pairs/s", "/s"),
    ("samples_per_second", "end-to-end samples/s", "/s"),
    ("end_to_end_vs_embree_ratio", "end-to-end pairs/s / raw Embree rays/s", "x"),
    ("inside_vs_embree_ratio", "inside stage / raw Embree closest-hit", "x"),
    ("kernel_vs_numpy_speedup", "contribution kernel vs numpy", "x"),
    ("kernel_build_cold_seconds", "kernel build, empty PoCL cache", " s"),
    ("kernel_build_cached_seconds", "kernel build, warm PoCL cache", " s"),
    ("rays_saved_by_culling", "demo: rays not traced (culled pairs)", ""),
    ("rays_saved_by_culling_fraction", "demo: culled fraction of pairs", ""),
    ("demo_cold_seconds", "`ies-bake demo`, cold", " s"),
    ("demo_warm_seconds", "`ies-bake demo`, warm", " s"),
    ("peak_rss_4096_32_mib", "peak RSS, 4096^2 x 32 lights", " MiB"),
]


def _target_text(name: str, summary: dict) -> tuple[str, str]:
    t = summary["targets"].get(name)
    if t is None:
        return "", ""
    return f"{t['op']} {_fmt(float(t['target']))}", {True: "yes", False: "NO", None: "n/a"}[t["met"]]


def _machine(prov: dict) -> str:
    cl = prov["opencl"]
    return (f"{prov['cpu_model']}, {prov['cores_available']} cores, {prov['os']}, {prov['python']}, "
            f"OpenCL {cl['platform']} {cl['driver']} on {cl['device']}")


def format_table(res: dict) -> str:
    s, prov, e2e = res["summary"], res["provenance"], res["end_to_end"]
    lines = [f"ies_bake benchmarks ({prov['mode']}) on {_machine(prov)}",
             f"  commit {prov['git_commit'] or 'n/a'}{' (dirty)' if prov['git_dirty'] else ''}, {prov['date_utc']}, "
             f"load average {prov['load_average_start']} -> {prov.get('load_average_end')}", ""]
    lines.append(f"  {'figure':<44} {'measured':>12} {'target':>10} {'met':>4}")
    for key, label, unit in SUMMARY_ROWS:
        tgt, met = _target_text(key, s)
        lines.append(f"  {label:<44} {_fmt(s[key], unit):>12} {tgt:>10} {met:>4}")
    sc = e2e["scene"]
    lines += ["", f"  end-to-end bake: {sc['triangles']:,} triangles, {sc['lights']} lights, "
                  f"{sc['resolution']}^2 texels x {sc['samples_per_texel']} samples, {e2e['pairs']:,} pairs, "
                  f"{e2e['rays']:,} shadow rays, {e2e['inside_rays']:,} inside rays; median of "
                  f"{len(e2e['seconds_total_repeats'])}: {e2e['seconds_total']:.2f} s"]
    for k in STAGES:
        v = e2e["stages"].get(k, 0.0)
        lines.append(f"    {k:<14} {v:8.3f} s  {100 * v / e2e['seconds_total']:5.1f} %")
    lines += ["", "  scaling (seconds = bake total, median; RSS = peak of the point's process):"]
    for curve, c in res["scaling"].items():
        cells = []
        for p in c["points"]:
            cells.append(f"{p['x']}: FAILED" if "error" in p else f"{p['x']}: {p['seconds']:.2f} s/{p['peak_rss_mib']:.0f} MiB")
        lines.append(f"    {curve:<14} " + ", ".join(cells))
    return "\n".join(lines)


def format_markdown(res: dict) -> str:
    s, prov, e2e = res["summary"], res["provenance"], res["end_to_end"]
    out = [f"Measured on {_machine(prov)}; `benchmarks/run.py --{prov['mode']}` "
           f"({prov['date_utc']}, commit {(prov['git_commit'] or 'n/a')[:10]}).", "",
           "| figure | measured | target | met |", "|---|---:|---:|:---:|"]
    for key, label, unit in SUMMARY_ROWS:
        tgt, met = _target_text(key, s)
        out.append(f"| {label} | {_fmt(s[key], unit)} | {tgt} | {met} |")
    out += ["", f"End-to-end stages ({e2e['pairs']:,} pairs, {e2e['seconds_total']:.2f} s total):", "",
            "| stage | seconds | share |", "|---|---:|---:|"]
    for k in STAGES:
        v = e2e["stages"].get(k, 0.0)
        out.append(f"| {k} | {v:.3f} | {100 * v / e2e['seconds_total']:.1f} % |")
    return "\n".join(out)


BAR_LABELS = {
    "shadow_vs_embree_ratio": "shadow /\nraw Embree",
    "end_to_end_vs_embree_ratio": "end-to-end /\nraw Embree",
    "kernel_vs_numpy_speedup": "kernel /\nnumpy",
    "demo_cold_seconds": "demo cold\n(s)",
    "demo_warm_seconds": "demo warm\n(s)",
    "peak_rss_4096_32_mib": "RSS 4096^2\n(MiB)",
}


def _short(x, curve: str) -> str:
    """Tick label: tile sizes in Ki/Mi samples, triangle counts in k/M, the rest as is."""
    x = int(x)
    units = {"tile_size": ((2**20, "Mi"), (1024, "Ki")), "triangles": ((10**6, "M"), (1000, "k"))}
    for div, suffix in units.get(curve, ()):
        if x >= div:
            return f"{x / div:.3g}{suffix}"
    return str(x)


def plot(res: dict, path) -> None:
    """One panel per scaling curve (seconds and peak RSS on a twin axis, log x), the summary
    ratios against their targets, and the end-to-end stage breakdown."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    fig = Figure(figsize=(16, 9), layout="constrained")
    axes = fig.subplots(2, 3).ravel()
    labels = {"lightmap_size": "lightmap side (texels)", "lights": "lights", "triangles": "triangles",
              "tile_size": "tile size (samples)"}
    for ax, (curve, c) in zip(axes, res["scaling"].items()):
        pts = [p for p in c["points"] if "error" not in p]
        xs = [p["triangles_actual"] if curve == "triangles" else p["x"] for p in pts]
        ax.plot(xs, [p["seconds"] for p in pts], "o-", color="tab:blue", label="bake seconds")
        ax.set_xscale("log")
        ax.set_xticks(xs, [_short(x, curve) for x in xs])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(labels.get(curve, curve))
        ax.set_ylabel("seconds", color="tab:blue")
        twin = ax.twinx()
        twin.plot(xs, [p["peak_rss_mib"] for p in pts], "s--", color="tab:red", label="peak RSS")
        twin.set_ylabel("peak RSS (MiB)", color="tab:red")
        ax.set_ylim(bottom=0)
        twin.set_ylim(bottom=0)
        if curve == "lightmap_size" and pts and max(p["peak_rss_mib"] for p in pts) > 0.25 * RSS_LIMIT_MIB:
            twin.axhline(RSS_LIMIT_MIB, color="tab:red", lw=0.8, ls=":", label="4 GB limit")
        fixed = ", ".join(f"{k}={v}" for k, v in c["fixed"].items() if k != c["parameter"])
        ax.set_title(f"{curve} ({fixed})", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    ax = axes[4]
    names, heights, texts, colours = [], [], [], []
    for name, t in res["summary"]["targets"].items():
        if t["measured"] is None:
            continue
        # bar height = fraction of the target reached, so 1 is the line to clear for every kind
        frac = t["measured"] / t["target"] if t["op"] == ">=" else t["target"] / max(t["measured"], 1e-12)
        names.append(BAR_LABELS.get(name, name))
        heights.append(frac)
        texts.append(f"{t['measured']:.3g}\n({t['op']} {t['target']:.3g})")
        colours.append("tab:green" if t["met"] else "tab:orange")
    bars = ax.bar(range(len(names)), heights, color=colours)
    for b, txt in zip(bars, texts):
        ax.annotate(txt, (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", va="bottom", fontsize=7)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_ylim(0, 1.3 * max(heights + [1.0]))
    ax.set_xticks(range(len(names)), names, fontsize=7)
    ax.set_ylabel("measured / target (time and memory: target / measured)")
    ax.set_title("summary against targets (>= 1 met)", fontsize=9)
    ax = axes[5]
    st = res["end_to_end"]["stages"]
    keys = [k for k in STAGES if st.get(k, 0.0) > 0]
    ax.barh(keys, [st[k] for k in keys], color="tab:purple")
    ax.invert_yaxis()
    ax.set_xlabel("seconds (median)")
    ax.set_title(f"end-to-end stages, {res['end_to_end']['seconds_total']:.2f} s total", fontsize=9)
    fig.suptitle(f"ies_bake benchmarks ({res['provenance']['mode']}): {_machine(res['provenance'])}", fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", dpi=110)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# ------------------------------------------------------------------------------------------------

def run_all(mode: Mode, *, threads: int | None = None, log=print) -> dict:
    threads = threads or core_count()
    t0 = time.perf_counter()
    res = {"schema_version": SCHEMA_VERSION}
    res["provenance"] = provenance(mode)
    log(f"[1/5] shadow stage vs raw Embree + end to end ({mode.name})")
    res["shadow"], res["inside"], res["end_to_end"] = bench_shadow(mode, threads)
    log("[2/5] contribution kernel vs numpy")
    res["kernel"] = bench_kernel(mode)
    log("[3/5] kernel build cold / cached (subprocesses)")
    res["build"] = bench_build(mode)
    log("[4/5] demo scene: culling, `ies-bake demo` cold / warm")
    res["demo"] = bench_demo(mode)
    log("[5/5] scaling (one subprocess per point)")
    res["scaling"] = bench_scaling(mode, log)
    res["provenance"]["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    res["provenance"]["harness_seconds"] = time.perf_counter() - t0
    res["summary"] = summarise(res)
    return res


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="ies_bake benchmarks (see benchmarks/README.md)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a subset of sizes (a few minutes on 2 cores)")
    size.add_argument("--smoke", action="store_true", help="tiniest sizes, 1 repeat (for the test suite)")
    p.add_argument("--json", metavar="OUT.json", help="write every figure with provenance as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="write the scaling curves and summary as a PNG")
    p.add_argument("--markdown", nargs="?", const="-", metavar="OUT.md",
                   help="print (or write to OUT.md) a Markdown table for the README")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="threads for the bake's Embree tracing and the raw ceiling (default: every core)")
    p.add_argument("--point", help=argparse.SUPPRESS)   # child: one scaling point (JSON spec)
    p.add_argument("--probe", choices=("build",), help=argparse.SUPPRESS)   # child: kernel build
    return p


def main(argv: list[str] | None = None) -> dict | None:
    args = build_parser().parse_args(argv)
    if args.point is not None:
        answer(run_point(json.loads(args.point)))
        return None
    if args.probe == "build":
        answer(probe_build())
        return None
    mode = MODES["smoke" if args.smoke else "quick" if args.quick else "full"]
    res = run_all(mode, threads=args.threads, log=lambda m: print(m, file=sys.stderr, flush=True))
    if args.json:
        atomic_write(Path(args.json), (json.dumps(res, indent=2, default=_json_default) + "\n").encode())
    if args.plot:
        plot(res, args.plot)
    print(format_table(res))
    if args.markdown:
        md = format_markdown(res)
        if args.markdown == "-":
            print()
            print(md)
        else:
            atomic_write(Path(args.markdown), (md + "\n").encode())
    return res


if __name__ == "__main__":
    main()

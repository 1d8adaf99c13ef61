"""Sections ``kernel`` and ``build``: the OpenCL ``contribution`` kernel against its numpy twin on
the same inputs, and what building the kernels costs a new process -- cold (empty PoCL cache and
empty ies_bake program cache), with PoCL's cache warm, and from ies_bake's binary cache alone.
"""
from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from .. import scenes
from ..common import Mode, child_env, median, run_child

NAME = "kernel"
TITLE = "contribution kernel vs numpy, kernel build cold / cached / binary cache (subprocesses)"
KEYS = ("kernel", "build")
TARGETS = {
    "kernel_vs_numpy_speedup": (">=", 20.0, "numpy contribution seconds over OpenCL kernel event seconds"),
}
SUMMARY_ROWS = [
    ("kernel_vs_numpy_speedup", "contribution kernel vs numpy", "x"),
    ("kernel_build_cold_seconds", "kernel build, empty PoCL cache", " s"),
    ("kernel_build_cached_seconds", "kernel build, warm PoCL cache", " s"),
    ("kernel_build_binary_cache_seconds", "kernel build, empty PoCL cache, ies_bake binary cache", " s"),
]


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


def probe_build(store: bool = False) -> dict:
    """(Child) OpenCL program build plus the first launch of each kernel on tiny inputs: PoCL
    generates the machine code per kernel and work-group size at the first enqueue. ``program``
    says whether the program came from ies_bake's binary cache or was compiled from source; with
    ``store`` the launched program is then kept in that cache (``store_seconds``, not part of
    ``build_seconds``)."""
    t0 = time.perf_counter()
    from ies_bake.photometry import isotropic_profile
    from ies_bake.device import program_cache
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
    out = {"import_seconds": t_import, "program_build_seconds": runner.times.build_seconds,
           "runner_seconds": t_program, "first_launch_seconds": first,
           "build_seconds": runner.times.build_seconds + sum(first.values()),
           "program": runner.program_origin}
    if store:
        t5 = time.perf_counter()
        out["stored"] = program_cache.store_program(runner) is not None
        out["store_seconds"] = time.perf_counter() - t5
    return out


#: Child-process probes of this section: ``run.py --probe NAME`` answers NAME's result.
PROBES = {"build": probe_build, "build_store": lambda: probe_build(store=True)}


def bench_build(mode: Mode) -> dict:
    """Per repeat, each in a new process: ``cold`` (empty POCL_CACHE_DIR, empty IES_BAKE_CACHE_DIR;
    it then stores the program binary), ``cached`` (PoCL's cache as the cold run left it, an empty
    ies_bake cache: a source build PoCL answers from its cache) and ``binary_cache`` (a fresh empty
    PoCL cache, the ies_bake cache the cold run filled)."""
    cold, cached, binary = [], [], []
    for _ in range(mode.demo_repeats):
        with tempfile.TemporaryDirectory(prefix="ies_bake_build_") as work:
            d = {k: os.path.join(work, k) for k in ("pocl_a", "pocl_b", "prog", "prog_empty")}
            for p in d.values():
                os.mkdir(p)
            a, wa = run_child(["--probe", "build_store"], timeout=300, env=child_env(d["pocl_a"], d["prog"]))
            b, wb = run_child(["--probe", "build"], timeout=300, env=child_env(d["pocl_a"], d["prog_empty"]))
            c, wc = run_child(["--probe", "build"], timeout=300, env=child_env(d["pocl_b"], d["prog"]))
        cold.append({**a, "process_seconds": wa})
        cached.append({**b, "process_seconds": wb})
        binary.append({**c, "process_seconds": wc})
    return {
        "cold": cold, "cached": cached, "binary_cache": binary,
        "cold_seconds": median(c["build_seconds"] for c in cold),
        "cached_seconds": median(c["build_seconds"] for c in cached),
        "binary_cache_seconds": median(c["build_seconds"] for c in binary),
        "store_seconds": median(c["store_seconds"] for c in cold),
    }


def run(mode, ctx) -> dict:
    out = {"kernel": bench_kernel(mode)}
    ctx.log("       kernel build cold / cached / binary cache (subprocesses)")
    out["build"] = bench_build(mode)
    return out


def summary(res: dict) -> dict:
    k, build = res["kernel"], res["build"]
    return {
        "kernel_vs_numpy_speedup": k["numpy_seconds"] / k["kernel_seconds"],
        "kernel_build_cold_seconds": build["cold_seconds"],
        "kernel_build_cached_seconds": build["cached_seconds"],
        "kernel_build_binary_cache_seconds": build["binary_cache_seconds"],
    }

#!/usr/bin/env python
"""Bounced-light benchmark (a separate entry, printed as JSON; the harness may import ``run``).

    python benchmarks/indirect.py [--quick] [--json OUT.json]

1. gather_vs_embree_ratio: the bake's gather rays/s (rays over the ``gather_points`` stage: every
   gather call, i.e. ray generation, tracing, hit lookup and accumulation, pipelined) over raw
   embreex closest-hit rays/s on the very same rays (recorded in an extra, untimed bake: the bake
   is deterministic), one contiguous chunk per thread, same threads; medians of ``rate_repeats``
   timed bakes and raw traces, interleaved. ``gather_upsample_vs_embree_ratio`` is the older,
   wider figure: rays over the ``gather`` + ``upsample`` stages, which adds the host's
   interpolation of the coarse gather to the full lightmap (not part of the gather).
2. indirect_seconds_to_1pct / _to_half_pct: the 8-light benchmark room (benchmarks/scenes.py) at
   512^2, bounces 3, albedos floor 0.3, walls 0.7, ceiling 0.8, boxes 0.5; bake wall time of the
   smallest ``indirect_rays`` whose mean relative error of the total lightmap over covered texels,
   against a high-ray run of itself (K = 4096; 2048 with --quick), is under 1 % (0.5 %). The room is one mesh, so the
   albedos are set per sample by a ``surface_maps`` stand-in chosen by position and normal (this
   file only; with the materials branch the room would carry glTF materials instead).
Anchor: Blender Cycles 5.0.1 takes ~21 min for 1 % (0.55 / sqrt(spp) at 0.41 s/spp) on 2 cores.
"""
from __future__ import annotations

import argparse
from concurrent.futures import ThreadPoolExecutor
import importlib.util
import json
import os
from pathlib import Path
import sys
import time

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

from ies_bake import BakeSettings, bake  # noqa: E402
from ies_bake.indirect import gather  # noqa: E402
from ies_bake.scene import materials  # noqa: E402
from ies_bake.visibility import EmbreeVisibility  # noqa: E402


def _scenes():
    spec = importlib.util.spec_from_file_location("ies_bake_benchmark_scenes", HERE / "scenes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


scenes = _scenes()
ALBEDO = {"floor": 0.3, "walls": 0.7, "ceiling": 0.8, "boxes": 0.5}


def room_albedo(scene, index, texels, *, default_albedo=0.5, albedo=None):
    """Per-sample albedo of the benchmark room by surface: floor (y = 0, facing up), ceiling
    (y = ROOM[1], facing down), walls (on the shell, facing in), boxes (everything else)."""
    X, Y, Z = scenes.ROOM
    p, n = texels.positions, texels.geo_normals
    tol = 1e-3
    rho = np.full(len(texels), ALBEDO["boxes"], np.float32)
    wall = ((np.abs(np.abs(p[:, 0]) - X / 2) < tol) & (np.abs(n[:, 0]) > 0.99)) | \
           ((np.abs(np.abs(p[:, 2]) - Z / 2) < tol) & (np.abs(n[:, 2]) > 0.99))
    rho[wall] = ALBEDO["walls"]
    rho[(np.abs(p[:, 1]) < tol) & (n[:, 1] > 0.99)] = ALBEDO["floor"]
    rho[(np.abs(p[:, 1] - Y) < tol) & (n[:, 1] < -0.99)] = ALBEDO["ceiling"]
    return np.repeat(rho[:, None], 3, axis=1), np.zeros((len(texels), 3), np.float32)


def _bake(scene, K, threads, record=None, resolution=512):
    s = BakeSettings(resolution=resolution, samples=2, previews=False, bounces=3, indirect_rays=K, threads=threads)
    orig, orig_backend = EmbreeVisibility.closest_shifted, gather.bounce_backend
    if record is not None:
        def rec(self, o, d):
            prim = orig(self, o, d)
            if record.get("on") and o.shape[0]:
                record["rays"].append((np.ascontiguousarray(o), np.ascontiguousarray(d)))
            return prim

        def backend(*args):              # the gathers start here: record from now on (not the
            record["on"] = True          # direct pass's buried-sample rays)
            return orig_backend(*args)
        EmbreeVisibility.closest_shifted = rec
        gather.bounce_backend = backend
    try:
        t0 = time.perf_counter()
        res = bake(scene, s)
        return res, time.perf_counter() - t0
    finally:
        EmbreeVisibility.closest_shifted = orig
        gather.bounce_backend = orig_backend


def recorded_rays(scene, K, threads, resolution) -> tuple[np.ndarray, np.ndarray]:
    """Every gather ray of one bake at ``K`` rays a point, in trace order: (origins, directions),
    (n, 3) float32 contiguous, as the tracer saw them."""
    rec = {"on": False, "rays": []}
    _bake(scene, K, threads, record=rec, resolution=resolution)
    o = np.concatenate([r[0] for r in rec["rays"]])
    d = np.concatenate([r[1] for r in rec["rays"]])
    return o, d


def raw_closest(vis, o, d, threads) -> float:
    """Raw embreex INTERSECT rays/s on rays (o, d), one contiguous chunk per thread."""
    sc = vis._scene          # noqa: SLF001 -- the benchmark measures the bare tracer on purpose
    n = o.shape[0]
    step = -(-n // threads)
    parts = [(o[i:i + step], d[i:i + step]) for i in range(0, n, step)]
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(lambda p: sc.run(p[0][:1000], p[1][:1000], query="INTERSECT"), parts))   # warm
        t0 = time.perf_counter()
        list(pool.map(lambda p: sc.run(p[0], p[1], query="INTERSECT"), parts))
        dt = time.perf_counter() - t0
    return n / dt


def _rate(scene, K, threads, resolution, repeats, first) -> dict:
    """The gather against raw Embree on its own rays: medians over ``repeats`` (timed bake, raw
    trace) pairs, the curve's bake ``first`` being the first bake."""
    o, d = recorded_rays(scene, K, threads, resolution)
    vis = EmbreeVisibility(scene, threads=threads)
    try:
        reps = []
        for r in range(max(1, repeats)):
            res = first if r == 0 else _bake(scene, K, threads, resolution=resolution)[0]
            sec = res.report["seconds"]
            if res.report["gather_rays"] != o.shape[0]:
                raise RuntimeError(f"recorded {o.shape[0]} rays, the bake traced {res.report['gather_rays']}")
            reps.append((o.shape[0] / sec["gather_points"], o.shape[0] / (sec["gather"] + sec["upsample"]),
                         raw_closest(vis, o, d, threads)))
    finally:
        vis.close()
    g, gu, raw = (float(np.median([x[i] for x in reps])) for i in range(3))
    return {"gather_rays_per_s": g, "gather_upsample_rays_per_s": gu, "raw_embree_closest_rays_per_s": raw,
            "gather_vs_embree_ratio": float(np.median([x[0] / x[2] for x in reps])),
            "gather_upsample_vs_embree_ratio": float(np.median([x[1] / x[2] for x in reps])),
            "rate_repeats": [{"gather_rays_per_s": a, "gather_upsample_rays_per_s": b, "raw_rays_per_s": c}
                             for a, b, c in reps]}


def run(quick: bool = False, threads: int | None = None, *, resolution: int = 512, triangles: int = 60_000,
        rays=None, reference_rays: int | None = None, rate_rays: int = 256, rate_repeats: int = 3) -> dict:
    """The measurements above as a dict. ``rays``: the error curve's ``indirect_rays`` values;
    ``reference_rays``: the reference run's; ``rate_rays``: the run whose gather is timed against
    raw Embree, ``rate_repeats`` times (defaults: the full curve, or the shorter ``quick`` one)."""
    threads = threads or len(os.sched_getaffinity(0))
    scene = scenes.benchmark_scene(triangles=triangles, lights=8)
    saved = materials.surface_maps
    materials.surface_maps = room_albedo
    try:
        out = {"threads": threads, "resolution": resolution, "bounces": 3, "albedo": ALBEDO,
               "indirect_scale": BakeSettings().indirect_scale}
        ref_k = reference_rays or (2048 if quick else 4096)
        _bake(scene, 16, threads, resolution=resolution)    # warm-up (kernel build, caches), untimed
        ref, ref_s = _bake(scene, ref_k, threads, resolution=resolution)
        tot_ref = ref.instances[0].irradiance.mean(axis=2)
        cov = ref.instances[0].coverage > 0
        out["reference"] = {"indirect_rays": ref_k, "seconds": ref_s,
                            "indirect_share": ref.instances[0].stats["indirect_share"]}
        curve = []
        curve_rays = rays or ([128, 256, 512, 1024] if quick else [64, 128, 256, 512, 1024, 2048])
        for K in sorted(set(curve_rays) | {rate_rays}):
            res, secs = _bake(scene, K, threads, resolution=resolution)
            tot = res.instances[0].irradiance.mean(axis=2)
            err = float(np.mean(np.abs(tot[cov] - tot_ref[cov]) / np.maximum(tot_ref[cov], 1e-9)))
            rep = res.report
            point = {"indirect_rays": K, "seconds": secs, "mean_rel_error": err,
                     "error_estimate": res.instances[0].stats["indirect_error_rms_rel"],
                     "gather_rays": rep["gather_rays"], "gather_seconds": rep["seconds"]["gather_points"],
                     "gather_upsample_seconds": rep["seconds"]["gather"] + rep["seconds"]["upsample"],
                     "stages": rep["seconds"]}
            curve.append(point)
            if K == rate_rays:
                out.update(_rate(scene, K, threads, resolution, rate_repeats, res))
        out["curve"] = curve
        for name, lim in (("indirect_seconds_to_1pct", 0.01), ("indirect_seconds_to_half_pct", 0.005)):
            ok = [p for p in curve if p["mean_rel_error"] < lim]
            out[name] = min(p["seconds"] for p in ok) if ok else None
        return out
    finally:
        materials.surface_maps = saved


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reference K = 2048 and a shorter curve")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    res = run(args.quick, args.threads)
    text = json.dumps(res, indent=2)
    if args.json:
        Path(args.json).write_text(text)
    print(text)


if __name__ == "__main__":
    main()

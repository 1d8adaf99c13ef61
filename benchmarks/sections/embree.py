"""Sections ``shadow``, ``inside`` and ``end_to_end``: the bake's shadow stage and its buried-sample
test against the Embree ceiling on the exact rays the bake traced, and the whole bake's rates.

The harness bakes the benchmark room once untimed while recording every ray the bake traces
(``EmbreeVisibility.occluded_shifted`` and ``_closest_shifted``), traces the same rays raw with
embreex (one contiguous chunk per core, one thread per core: the ceiling), then interleaves timed
bakes with timed raw traces so that load from other processes hits both alike.
"""
from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np

from .. import scenes
from ..common import STAGES, Mode, bake_settings, median, stage_medians

NAME = "shadow"
TITLE = "shadow stage vs raw Embree + end to end"
#: Result keys this section fills.
KEYS = ("shadow", "inside", "end_to_end")
#: Stages whose sum is the bake's shadow stage: culling zero pairs, building rays, tracing them
#: (the tracing threads also zero the occluded pairs) -- everything between the contribution and
#: the accumulation.
SHADOW_STAGES = ("cull", "shadow_rays", "trace")
#: name -> (operator, target, what it compares). ">=": measured must reach it; "<": stay under.
TARGETS = {
    "shadow_vs_embree_ratio": (">=", 0.9, "bake shadow-stage rays/s over raw Embree rays/s, same rays, same threads"),
    "end_to_end_vs_embree_ratio": (">=", 0.8, "whole-bake texel-light pairs/s over raw Embree rays/s"),
}
#: (summary key, label, unit) rows of the table, in order.
SUMMARY_ROWS = [
    ("raw_embree_rays_per_second", "raw Embree occlusion rays/s (ceiling)", "/s"),
    ("raw_embree_cpu_utilisation", "  cores busy during raw trace (ideal: all)", ""),
    ("bake_shadow_rays_per_second", "bake shadow stage rays/s", "/s"),
    ("shadow_vs_embree_ratio", "shadow stage / raw Embree", "x"),
    ("shadow_vs_embree_ratio_min", "  lowest of the repeats", "x"),
    ("shadow_vs_embree_ratio_max", "  highest of the repeats", "x"),
    ("shadow_vs_embree_cpu_ratio", "  in CPU seconds (every thread)", "x"),
    ("pairs_per_second", "end-to-end texel-light pairs/s", "/s"),
    ("samples_per_second", "end-to-end samples/s", "/s"),
    ("end_to_end_vs_embree_ratio", "end-to-end pairs/s / raw Embree rays/s", "x"),
    ("end_to_end_vs_embree_ratio_min", "  lowest of the repeats", "x"),
    ("end_to_end_vs_embree_ratio_max", "  highest of the repeats", "x"),
    ("end_to_end_vs_embree_cpu_ratio", "  in CPU seconds (every thread)", "x"),
    ("rays_saved_by_exact_culling", "rays saved by exact culling", ""),
    ("exact_culling_speedup", "bake time, exact culling off / on", "x"),
    ("rebake_speedup", "re-bake of the same geometry (kept geometry pass), speedup", "x"),
    ("inside_vs_embree_ratio", "inside stage / raw Embree closest-hit", "x"),
]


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
    reports, occ, isect, occ1, reference = [], [], [], [], []
    # the reference path (every ray traced), interleaved with the bakes it is compared with
    ref_settings = dataclasses.replace(settings, exact_culling=False)
    bake(scene, ref_settings, progress=False)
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
            reference.append(bake(scene, ref_settings, progress=False).report)
        for _ in range(max(1, min(2, mode.repeats))):
            occ1.append(raw.occluded(1, pool)[:2])
    rebake = _rebakes(scene, settings, mode.repeats, warm)

    stages = stage_medians(reports)
    rays, inside_rays = warm["rays"], warm["inside_rays"]
    raw_s = median(w for w, _ in occ)
    raw1_s = median(w for w, _ in occ1)
    raw_rate = rays / raw_s
    shadow_secs = [sum(r["seconds"].get(k, 0.0) for k in SHADOW_STAGES) for r in reports]
    shadow_s = median(shadow_secs)
    # each repeat's ratio against the raw trace run right after it: their spread is the noise
    shadow_ratios = [w / s for s, (w, _) in zip(shadow_secs, occ)]
    # the same in CPU seconds (every thread of the process: Embree's, PoCL's, the helper's), which
    # other processes on the machine move far less than wall time
    shadow_cpu = median(sum(r["cpu_seconds"].get(k, 0.0) for k in SHADOW_STAGES) for r in reports)
    raw_cpu = median(c for _, c in occ)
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
        "shadow_vs_embree_ratio_repeats": shadow_ratios,
        "bake_shadow_cpu_seconds": shadow_cpu,
        "raw_embree_cpu_seconds": raw_cpu,
        "shadow_vs_embree_cpu_ratio": raw_cpu / shadow_cpu if shadow_cpu else None,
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
    total_cpu = median(r["cpu_seconds"]["total"] for r in reports)
    ref_totals = [r["seconds"]["total"] for r in reference]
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
        "end_to_end_vs_embree_ratio_repeats": [(warm["pairs"] / t) / (rays / w) for t, (w, _) in zip(totals, occ)],
        "seconds_total_cpu": total_cpu,
        "end_to_end_vs_embree_cpu_ratio": (warm["pairs"] / total_cpu) / (rays / raw_cpu),
        "rays_saved_by_exact_culling": warm["rays_saved_by_exact_culling"],
        "inside_samples_skipped": warm["inside_samples_skipped"],
        "exact_cull_seconds": stages.get("exact_cull", 0.0),
        # the same bake with every ray traced (exact_culling=False), interleaved: bit-identical
        # lightmaps, more rays
        "reference": {"rays": reference[0]["rays"], "inside_rays": reference[0]["inside_rays"],
                      "seconds_total": median(ref_totals), "seconds_total_repeats": ref_totals,
                      "stages": {k: v for k, v in stage_medians(reference).items() if k in STAGES}},
        "exact_culling_speedup": median(ref_totals) / total,
        "rebake": {**rebake, "speedup": total / rebake["seconds_total"]},
    }
    return shadow, inside, end_to_end


def _rebakes(scene, settings, repeats: int, warm: dict) -> dict:
    """Re-bakes of the same geometry with the geometry pass kept (ies_bake.reuse), as a designer
    re-baking after editing lights, in one process: one priming bake, then ``repeats`` timed."""
    import os

    from ies_bake import bake, reuse

    # in memory only: the disk cache would make the priming bake warm from an earlier run, and
    # this harness does not write into the user's cache
    disk = os.environ.get(reuse.DISK_ENV)
    os.environ[reuse.DISK_ENV] = "0"
    was = reuse.set_enabled(True)
    try:
        reuse.clear()
        bake(scene, settings, progress=False)
        reports = [bake(scene, settings, progress=False).report for _ in range(max(1, repeats))]
    finally:
        reuse.set_enabled(was)
        if disk is None:
            os.environ.pop(reuse.DISK_ENV, None)
        else:
            os.environ[reuse.DISK_ENV] = disk
    for r in reports:
        if r["rays"] != warm["rays"] or r["inside_samples_reused"] != warm["samples"] or r["inside_rays"] != 0:
            raise RuntimeError("a re-bake did not reuse the whole geometry pass, or traced other shadow rays")
    totals = [r["seconds"]["total"] for r in reports]
    return {"seconds_total": median(totals), "seconds_total_repeats": totals,
            "inside_samples_reused": reports[0]["inside_samples_reused"],
            "stages": {k: v for k, v in stage_medians(reports).items() if k in STAGES}}



def run(mode, ctx) -> dict:
    shadow, inside, end_to_end = bench_shadow(mode, ctx.threads)
    return {"shadow": shadow, "inside": inside, "end_to_end": end_to_end}


def summary(res: dict) -> dict:
    sh, e2e = res["shadow"], res["end_to_end"]
    raw = sh["raw_embree"]["rays_per_second"]
    return {
        "raw_embree_rays_per_second": raw,
        "raw_embree_cpu_utilisation": sh["raw_embree"]["cpu_utilisation"],
        "bake_shadow_rays_per_second": sh["bake_shadow_rays_per_second"],
        "shadow_vs_embree_ratio": sh["bake_shadow_rays_per_second"] / raw,
        "pairs_per_second": e2e["pairs_per_second"],
        "samples_per_second": e2e["samples_per_second"],
        "end_to_end_vs_embree_ratio": e2e["pairs_per_second"] / raw,
        "inside_vs_embree_ratio": res["inside"]["inside_vs_embree_ratio"],
        "shadow_vs_embree_ratio_min": min(sh["shadow_vs_embree_ratio_repeats"]),
        "shadow_vs_embree_ratio_max": max(sh["shadow_vs_embree_ratio_repeats"]),
        "end_to_end_vs_embree_ratio_min": min(e2e["end_to_end_vs_embree_ratio_repeats"]),
        "end_to_end_vs_embree_ratio_max": max(e2e["end_to_end_vs_embree_ratio_repeats"]),
        "shadow_vs_embree_cpu_ratio": sh["shadow_vs_embree_cpu_ratio"],
        "end_to_end_vs_embree_cpu_ratio": e2e["end_to_end_vs_embree_cpu_ratio"],
        "rays_saved_by_exact_culling": e2e["rays_saved_by_exact_culling"],
        "exact_culling_speedup": e2e["exact_culling_speedup"],
        "rebake_speedup": e2e["rebake"]["speedup"],
    }


def table_lines(res: dict) -> list[str]:
    """The end-to-end stage breakdown for the plain-text table."""
    e2e = res["end_to_end"]
    sc = e2e["scene"]
    lines = [f"  end-to-end bake: {sc['triangles']:,} triangles, {sc['lights']} lights, "
             f"{sc['resolution']}^2 texels x {sc['samples_per_texel']} samples, {e2e['pairs']:,} pairs, "
             f"{e2e['rays']:,} shadow rays ({e2e['rays_saved_by_exact_culling']:,} saved by exact culling), "
             f"{e2e['inside_rays']:,} inside rays; median of "
             f"{len(e2e['seconds_total_repeats'])}: {e2e['seconds_total']:.2f} s "
             f"(every ray traced: {e2e['reference']['seconds_total']:.2f} s)"]
    for k in STAGES:
        v = e2e["stages"].get(k, 0.0)
        lines.append(f"    {k:<14} {v:8.3f} s  {100 * v / e2e['seconds_total']:5.1f} %")
    return lines


def markdown_lines(res: dict) -> list[str]:
    e2e = res["end_to_end"]
    out = [f"End-to-end stages ({e2e['pairs']:,} pairs, {e2e['rays']:,} shadow rays and "
           f"{e2e['rays_saved_by_exact_culling']:,} saved by exact culling, {e2e['seconds_total']:.2f} s total; "
           f"{e2e['reference']['seconds_total']:.2f} s with every ray traced):", "",
           "| stage | seconds | share |", "|---|---:|---:|"]
    for k in STAGES:
        v = e2e["stages"].get(k, 0.0)
        out.append(f"| {k} | {v:.3f} | {100 * v / e2e['seconds_total']:.1f} % |")
    return out

"""Section ``scaling``: lightmap size, light count, triangle count and tile size, one subprocess per
point so that each point's peak RSS is its own (the 4096^2, 32-light point carries the memory
target)."""
from __future__ import annotations

import json
import subprocess
import time
from dataclasses import replace

from .. import scenes
from ..common import Mode, bake_settings, median, peak_rss_mib, run_child, stage_medians

NAME = "scaling"
TITLE = "scaling (one subprocess per point)"
KEYS = ("scaling",)
#: The issue's memory limit for the 4096^2, 32-light bake: 4 GB = 4e9 bytes, in MiB.
RSS_LIMIT_MIB = 4e9 / 2**20
TARGETS = {
    "peak_rss_4096_32_mib": ("<", RSS_LIMIT_MIB, "peak RSS of the 4096^2-texel, 32-light bake process (4 GB)"),
}
SUMMARY_ROWS = [
    ("peak_rss_4096_32_mib", "peak RSS, 4096^2 x 32 lights", " MiB"),
]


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
        "rays_saved_by_exact_culling": r["rays_saved_by_exact_culling"],
        "seconds": median(x["seconds"]["total"] for x in reports),
        "stages": stage_medians(reports), "repeats_done": len(reports),
        "peak_rss_mib": peak_rss_mib(), "peak_rss_before_bake_mib": rss_before,
    }


def bench_scaling(mode: Mode, log) -> dict:
    """Every curve of ``mode.scaling``: {curve: {"parameter", "fixed", "points"}}; a failed point
    keeps its "error" text instead of figures."""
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



def point(scaling: dict, curve: str, x) -> dict | None:
    """The successful point ``x`` of ``curve``, if measured."""
    for p in scaling.get(curve, {}).get("points", []):
        if p["x"] == x and "error" not in p:
            return p
    return None


def run(mode, ctx) -> dict:
    return {"scaling": bench_scaling(mode, ctx.log)}


def summary(res: dict) -> dict:
    p4096 = point(res["scaling"], "lightmap_size", 4096)
    return {"peak_rss_4096_32_mib": p4096["peak_rss_mib"] if p4096 else None}


def table_lines(res: dict) -> list[str]:
    lines = ["  scaling (seconds = bake total, median; RSS = peak of the point's process):"]
    for curve, c in res["scaling"].items():
        cells = []
        for p in c["points"]:
            cells.append(f"{p['x']}: FAILED" if "error" in p else f"{p['x']}: {p['seconds']:.2f} s/{p['peak_rss_mib']:.0f} MiB")
        lines.append(f"    {curve:<14} " + ", ".join(cells))
    return lines

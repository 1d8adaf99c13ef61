"""Section ``groups``: what light groups cost. The demo room (7 luminaires) is baked in this
process without groups and with ``--light-groups by-node`` (7 groups), interleaved A, B, A, B, ...
after one untimed warm-up of each, direct only and with 2 bounces; the figures are the medians'
ratios (grouped / plain, 1 = free) and the stages that grow: ``accumulate`` (the per-group
accumulation kernel on top of the total's), ``dilate`` + ``stats`` (one more dilation of 3 G
channels and G area statistics per instance), and with bounces ``gather`` + ``indirect_maps`` +
``upsample`` (the group radiosity atlases, stacked with the total's and read by one lookup pass
that finds each traced hit's record and taps once, G upsamplings; the rays are traced once). ``relight_seconds``: one :func:`ies_bake.relight` of the grouped result.
Every grouped bake's total is checked bit for bit against the plain bake's.
"""
from __future__ import annotations

from dataclasses import replace
import tempfile
import time
from pathlib import Path

import numpy as np

from ..common import median

NAME = "groups"
TITLE = "light groups: grouped (7, by node) over plain bake, direct and 2 bounces"
KEYS = ("groups",)
TARGETS = {}
SUMMARY_ROWS = [
    ("groups_direct_ratio", "7 light groups / none, direct bake", "x"),
    ("groups_bounces_ratio", "7 light groups / none, 2 bounces", "x"),
    ("groups_relight_seconds", "relight() of the grouped bake", " s"),
]
GROWING = ("accumulate", "dilate", "stats", "gather", "gather_trace", "indirect_maps", "upsample")


def _case(path, settings, repeats: int) -> dict:
    from ies_bake import bake, relight

    grouped = replace(settings, light_groups="by-node")
    for s in (settings, grouped):                 # warm-up: kernels built, caches filled
        bake(path, s, progress=False)
    times = {"plain": [], "grouped": []}
    stages = {"plain": [], "grouped": []}
    result = None
    for _ in range(repeats):
        for tag, s in (("plain", settings), ("grouped", grouped)):
            t0 = time.perf_counter()
            r = bake(path, s, progress=False)
            times[tag].append(time.perf_counter() - t0)
            stages[tag].append(r.report["seconds"])
            if tag == "plain":
                plain = r
            else:
                result = r
                if any(not np.array_equal(a.irradiance, b.irradiance) for a, b in zip(plain.instances, r.instances)):
                    raise RuntimeError("the grouped bake's total differs from the plain bake's")
    t0 = time.perf_counter()
    relight(result, {result.report["light_groups"][0]["name"]: 0.5})
    relight_s = time.perf_counter() - t0
    med = {k: median(v) for k, v in times.items()}
    return {"groups": len(result.report["light_groups"]), "seconds": med, "repeats": times,
            "ratio": med["grouped"] / med["plain"], "relight_seconds": relight_s,
            "stages": {tag: {k: median(st.get(k, 0.0) for st in stages[tag]) for k in GROWING}
                       for tag in stages}}


def run(mode, ctx) -> dict:
    from ies_bake import BakeSettings
    from ies_bake.demo.room import build_demo_scene

    ctx.log(TITLE)
    res = mode.groups_resolution
    repeats = max(1, mode.repeats)
    with tempfile.TemporaryDirectory(prefix="ies_bake_groups_") as work:
        path = str(build_demo_scene(Path(work) / "room.glb"))
        base = BakeSettings(resolution=res, samples=2, previews=False, viewer=False, report_html=False,
                            threads=ctx.threads)
        out = {"resolution": res, "lights": 7,
               "direct": _case(path, base, repeats),
               "bounces": _case(path, replace(base, bounces=2, indirect_rays=64), repeats)}
    return {"groups": out}


def summary(res) -> dict:
    g = res.get("groups") or {}
    return {"groups_direct_ratio": (g.get("direct") or {}).get("ratio"),
            "groups_bounces_ratio": (g.get("bounces") or {}).get("ratio"),
            "groups_relight_seconds": (g.get("bounces") or {}).get("relight_seconds")}


def table_lines(res: dict) -> list[str]:
    g = res["groups"]
    lines = [f"  light groups: demo room {g['resolution']}^2 per instance, {g['lights']} lights, 7 groups by node"]
    for case in ("direct", "bounces"):
        c = g[case]
        grow = ", ".join(f"{k} {c['stages']['plain'][k]:.3f}->{c['stages']['grouped'][k]:.3f}"
                         for k in GROWING if c["stages"]["grouped"][k] or c["stages"]["plain"][k])
        lines.append(f"    {case:<8} {c['seconds']['plain']:.3f} s -> {c['seconds']['grouped']:.3f} s "
                     f"({c['ratio']:.2f}x); stages s: {grow}")
    return lines

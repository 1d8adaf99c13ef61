"""Bounced light: the gather against raw Embree closest-hit rays, and the seconds to 1 % / 0.5 %
mean error on the 8-light room (``benchmarks/indirect.py`` does the measuring)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

NAME = "indirect"
TITLE = "bounced light: gather vs raw Embree closest hit, seconds to 1 % / 0.5 % error"
KEYS = ("indirect",)
#: Blender Cycles 5.0.1 on the same room and 2 cores: 1 % in ~21 min, 0.5 % in ~80 min (issue 11).
TARGETS = {
    "gather_vs_embree_ratio": (">=", 0.7, "the gather's rays/s (generation, trace, lookup, accumulation: the "
                                          "gather_points stage) over raw embreex closest-hit rays/s on the "
                                          "same rays and threads"),
    "indirect_seconds_to_1pct": ("<", 60.0, "bake wall time to 1 % mean error of the total, bounces 3 "
                                            "(Cycles: ~21 min)"),
    "indirect_seconds_to_half_pct": ("<", 180.0, "the same to 0.5 % (Cycles: ~80 min)"),
}
SUMMARY_ROWS = [
    ("gather_vs_embree_ratio", "gather rays/s / raw Embree closest-hit rays/s", "x"),
    ("gather_rays_per_s", "gather rays/s", " rays/s"),
    ("gather_upsample_vs_embree_ratio", "  the same over gather + upsample (adds the host's interpolation)", "x"),
    ("indirect_seconds_to_1pct", "bounces 3: seconds to 1 % mean error", " s"),
    ("indirect_seconds_to_half_pct", "bounces 3: seconds to 0.5 % mean error", " s"),
]


def _module():
    spec = importlib.util.spec_from_file_location("ies_bake_benchmark_indirect",
                                                  Path(__file__).resolve().parents[1] / "indirect.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run(mode, ctx) -> dict:
    ctx.log(TITLE)
    res = _module().run(quick=mode.name != "full", threads=ctx.threads, resolution=mode.indirect_resolution,
                        triangles=mode.indirect_triangles, rays=list(mode.indirect_rays),
                        reference_rays=mode.indirect_reference_rays, rate_rays=mode.indirect_rate_rays)
    return {"indirect": res}


def summary(res) -> dict:
    r = res.get("indirect") or {}
    return {key: r.get(key) for key, _, _ in SUMMARY_ROWS}

"""Relighting: a baked set of light groups recombined with a factor per group, without baking again.

Every group's share of a lightmap is linear in its lights' strengths, bounces included (each
bounce gathers the group's own radiosity over the same rays), so scaling a group's lights by f
scales its layer by f, and

    E'(p) = sum_g f_g E_g(p)        [lux]

is the lightmap a bake with those multipliers would give, to float32 rounding (the sum is taken
in float64 and rounded once). Groups partition the lights (ies_bake.scene.groups), so all factors
1 give the baked total to rounding, and factors 0 give exactly 0.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import BakeError
from .exr import read_exr

REPORT = "report.json"


def group_names(report: dict, where=None) -> list[str]:
    """The light group names a bake's report lists (``light_groups``: dicts with ``name``, or names)."""
    groups = report.get("light_groups") if isinstance(report, dict) else None
    if not groups:
        raise BakeError(where, "light_groups", "the bake has no light groups to relight; bake with "
                        "extras.light_group on the light nodes or --light-groups by-profile|by-node")
    return [g["name"] if isinstance(g, dict) else str(g) for g in groups]


def _factors(names: list[str], factors, where) -> dict[str, float]:
    if not isinstance(factors, dict):
        raise BakeError(where, "factors", f"must be a dict of group name -> factor, got {type(factors).__name__}")
    out = {n: 1.0 for n in names}
    for name, f in factors.items():
        if name not in out:
            raise BakeError(where, "factors", f"unknown light group {name!r}; the bake has {', '.join(names)}")
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not (math.isfinite(f) and f >= 0):
            raise BakeError(where, "factors", f"factor of {name!r} must be a finite number >= 0, got {f!r}")
        out[name] = float(f)
    return out


def combine(layers: dict, factors: dict[str, float], where=None) -> np.ndarray:
    """sum_g factors[g] * layers[``group.<g>``]: (H, W, 3) float32 lux, summed in float64."""
    total = None
    for name, f in factors.items():
        layer = layers.get(f"group.{name}")
        if layer is None:
            raise BakeError(where, "layers", f"no layer group.{name} (the report lists light group {name!r})")
        part = np.asarray(layer, np.float64) * f
        total = part if total is None else total + part
    with np.errstate(over="ignore", invalid="ignore"):
        out = total.astype(np.float32)
    if not np.isfinite(out).all():      # a finite factor so large that the lux leave float32
        raise BakeError(where, "factors", f"the relit lightmap exceeds float32's range "
                        f"(largest factor {max(factors.values()):g}); use smaller factors")
    return out


def relight(result_or_outdir, factors: dict) -> dict:
    """Recombine a bake's light groups with ``factors`` {group name: factor >= 0}; groups not named
    keep factor 1.

    result_or_outdir : a :class:`~ies_bake.bake.BakeResult` holding its lightmaps, or an output
        folder (its ``report.json`` and EXRs, which hold the layers ``group.<name>.R/G/B``; a bake
        written with ``--half`` relights at half precision).
    Returns {instance name: (H, W, 3) float32 lux}, in the bake's instance order. Raises BakeError
    for a bake without groups, an unknown group name, a bad factor or a missing layer.
    """
    if isinstance(result_or_outdir, (str, Path)):
        out = Path(result_or_outdir)
        path = out / REPORT
        try:
            report = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise BakeError(path, None, "not found: relight needs a bake output folder") from None
        except (OSError, ValueError) as e:
            raise BakeError(path, None, f"not a readable report ({e})") from None
        f = _factors(group_names(report, path), factors, path)
        res = {}
        for k, inst in enumerate(report.get("instances") or []):
            exr = inst.get("exr") if isinstance(inst, dict) else None
            if not isinstance(exr, str) or Path(exr).name != exr:
                raise BakeError(path, f"/instances/{k}/exr", f"must be a file name in {out}, got {exr!r}")
            res[str(inst.get("name"))] = combine(read_exr(out / exr).layers, f, out / exr)
        return res
    report = getattr(result_or_outdir, "report", None)
    f = _factors(group_names(report), factors, None)
    res = {}
    for r in result_or_outdir.instances:
        if r.irradiance is None:
            raise BakeError(None, r.name, "the lightmap was written and dropped during the bake; relight its output folder")
        res[r.name] = combine(r.layers, f, r.name)
    return res

"""report.json: what a bake did (counts, timings, per-instance and per-light figures)."""
from __future__ import annotations

import time

import numpy as np

from .. import __version__
from ..photometry.sanity import profile_warnings


def lux_stats(img: np.ndarray, cov: np.ndarray) -> dict:
    """Texel statistics of a lightmap: texels_covered, lux_min / lux_mean / lux_max over covered
    texels, photopic lux (ies_bake.analysis.stats.illuminance; the bake reports the area-weighted
    figures of analysis.stats.surface_stats, which include these)."""
    from ..analysis.stats import illuminance

    covered = cov > 0
    if not covered.any():
        return {"texels_covered": 0, "lux_min": 0.0, "lux_mean": 0.0, "lux_max": 0.0}
    lux = illuminance(img[covered])
    return {
        "texels_covered": int(covered.sum()),
        "lux_min": float(lux.min()),
        "lux_mean": float(lux.mean()),
        "lux_max": float(lux.max()),
    }


def light_entries(scene, pack) -> list:
    """The report's ``lights`` list (also stored in every EXR header): name, node, multiplier,
    colour, position (m), profile and emitted flux (lm) and whether it was culled (never packed)."""
    packed = set(int(i) for i in pack.source_index)
    origin = np.asarray(getattr(scene, "origin", np.zeros(3)), np.float64)
    lights = []
    for i, l in enumerate(scene.lights):
        flux = float(l.profile.total_flux())
        lights.append({
            "name": l.name, "node": int(l.node), "multiplier": float(l.multiplier),
            "color": [float(c) for c in l.color], "position": [float(x) for x in origin + l.position],
            "profile_flux_lm": flux,
            "emitted_flux_lm": flux * float(l.multiplier) * float(np.mean(l.color)),
            "culled": i not in packed,
        })
    return lights


def instance_entries(results) -> list:
    """The report's ``instances`` list: name, node, EXR name, size and the per-instance stats."""
    return [{"name": r.name, "node": int(r.node), "exr": f"{r.name}.exr", "width": r.width,
             "height": r.height, **r.stats} for r in results]


def bake_report(scene, settings, pack, results, totals, shadow_bias, backend, kernel_times, reused, stages,
                t_start, c_start) -> dict:
    """The report dict of a finished bake (timings up to now). Light positions are world metres
    (the scene frame's float64 origin added back); ``shadow_bias_m`` is the user's fixed shadow
    bias, or None where every ray was offset by its own error bound."""
    origin = np.asarray(getattr(scene, "origin", np.zeros(3)), np.float64)
    lights = light_entries(scene, pack)
    report = {
        "tool": "ies_bake", "version": __version__,
        "scene": scene.path,
        "scene_origin_m": [float(x) for x in origin],
        "instances": instance_entries(results),
        "lights": lights,
        "lights_culled": len(scene.lights) - pack.count,
        "pairs": totals["pairs"], "pairs_culled": totals["pairs_culled"],
        "rays": totals["rays"], "inside_rays": totals["inside_rays"],
        "rays_saved_by_exact_culling": totals.get("rays_saved_by_exact_culling", 0),
        "inside_samples_skipped": totals.get("inside_samples_skipped", 0),
        "inside_samples_reused": totals.get("inside_samples_reused", 0),
        "samples": totals["samples"], "invalid_samples": totals["invalid_samples"],
        "tiles": totals["tiles"], "shadow_bias_m": shadow_bias,
        "device": {**backend.description, "program_reused": bool(reused)},
        "kernel_seconds": kernel_times,
        "seconds": {**stages.seconds, "total": time.perf_counter() - t_start},
        "cpu_seconds": {**stages.cpu_seconds, "total": time.process_time() - c_start},
        "settings": settings.to_dict(),
        "uv_set": int(scene.uv_set),
        "warnings": list(getattr(scene, "warnings", [])),
    }
    if settings.uv_set != scene.uv_set:
        report["warnings"].append(f"settings.uv_set={settings.uv_set} does not apply: the scene was loaded with "
                                  f"TEXCOORD_{scene.uv_set}, which is what was baked and what the outputs name")
    # Physically impossible profiles (varying poles, stated lumens off the integral): once per
    # distinct profile, however many lights share it. Parse warnings came in scene.warnings.
    for k, prof in enumerate(getattr(scene, "profiles", [])):
        label = prof.path or f"profile {k}"
        report["warnings"].extend(f"IES profile {label!r}: {w}" for w in profile_warnings(prof))
    if not scene.lights:
        report["warnings"].append("the scene has no lights: every lightmap is zero")
    overlaps = [r.name for r in results if r.stats["overlap_samples"]]
    if overlaps:
        report["warnings"].append("overlapping lightmap UVs in: " + ", ".join(overlaps))
    return report

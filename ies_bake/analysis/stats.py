"""Per-surface illuminance statistics weighted by world area, and the one meaning of "lux".

Lux of coloured light. A lightmap holds R, G, B irradiance, each in lux for a white light. The one
illuminance figure ies_bake reports for a texel or grid point (statistics, the false-colour
previews, grids, report.html) is the photopic one: the luminance weights of linear Rec.709,

    E = 0.2126 R + 0.7152 G + 0.0722 B        [lux]

which is what a lux meter reads under that light (a white light gives E = R = G = B).

Area weighting. A texel's lux is the mean over its valid samples (points of its covered part);
its weight is the exact world area of that part (m^2): each triangle's UV image intersected with the
texel square, times the triangle's world / UV area ratio (:func:`texel_areas`). So lux_avg is
the surface integral of E over the area, to the accuracy of each texel's sample mean, not the
mean over texels, which moves with the resolution (partly covered rim texels and densely mapped
charts count as much as whole texels elsewhere). Texels whose samples are all buried (the
bake's inside test) weigh 0; a texel only partly buried keeps its whole area.
"""
from __future__ import annotations

import numpy as np

from .areas import texel_areas, triangle_ratios    # the weights, re-exported with the statistics

__all__ = ["LUMA", "illuminance", "luma", "area_stats", "surface_stats", "texel_areas", "triangle_ratios"]

#: Rec.709 luminance weights of linear R, G, B: E = LUMA . rgb (lux).
LUMA = np.array([0.2126, 0.7152, 0.0722])


def illuminance(rgb: np.ndarray) -> np.ndarray:
    """Photopic illuminance, lux, of (..., 3) linear RGB lux: float64 (...,)."""
    return luma(rgb, np.float64)


def luma(rgb: np.ndarray, dtype=np.float64) -> np.ndarray:
    """LUMA . rgb of (..., 3) ``rgb`` in ``dtype``, as three multiply-adds per element: a matrix
    product would go to BLAS, whose thread pool then competes with the bake's threads for the
    cores (and starting it costs more than a million-texel map's whole sum)."""
    a = np.asarray(rgb)
    w = LUMA.astype(dtype)
    y = np.multiply(a[..., 0], w[0], dtype=dtype)
    y += np.multiply(a[..., 1], w[1], dtype=dtype)
    y += np.multiply(a[..., 2], w[2], dtype=dtype)
    return y


def area_stats(rgb: np.ndarray, coverage: np.ndarray, area: np.ndarray) -> dict:
    """Statistics of a lightmap ``rgb`` (H, W, 3) lux with ``coverage`` (H, W) and texel world
    areas ``area`` (H, W or H W) m^2. Every lux figure is photopic (:func:`illuminance`):

    texels_covered, lux_min / lux_max (over covered texels), lux_mean (the plain mean over covered
    texels, kept for comparison: it depends on the resolution), lux_avg (the world-area-weighted
    mean, the surface's average illuminance), u0 = lux_min / lux_avg (EN 12464-1 uniformity),
    area_m2 (the world area the covered texels stand for)."""
    cov = np.asarray(coverage).reshape(-1)
    covered = cov > 0
    if not covered.any():
        return {"texels_covered": 0, "lux_min": 0.0, "lux_mean": 0.0, "lux_max": 0.0,
                "lux_avg": 0.0, "u0": 0.0, "area_m2": 0.0}
    lux = illuminance(np.asarray(rgb).reshape(-1, 3)[covered])
    a = np.asarray(area, np.float64).reshape(-1)[covered]
    total = float(a.sum())
    avg = float((lux * a).sum() / total) if total > 0 else float(lux.mean())
    lo = float(lux.min())
    return {
        "texels_covered": int(covered.sum()),
        "lux_min": lo,
        "lux_mean": float(lux.mean()),
        "lux_max": float(lux.max()),
        "lux_avg": avg,
        "u0": lo / avg if avg > 0 else 0.0,
        "area_m2": total,
    }


def surface_stats(inst, rgb: np.ndarray, coverage: np.ndarray) -> dict:
    """:func:`area_stats` of instance ``inst``'s lightmap ``rgb`` (H, W, 3) lux with ``coverage``
    (H, W), weighted by :func:`texel_areas`."""
    H, W = np.asarray(coverage).shape
    return area_stats(rgb, coverage, texel_areas(inst, W, H, coverage))

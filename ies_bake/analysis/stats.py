"""Per-surface illuminance statistics weighted by world area, and the one meaning of "lux".

Lux of coloured light. A lightmap holds R, G, B irradiance, each in lux for a white light. The one
illuminance figure ies_bake reports for a texel or grid point (statistics, the false-colour
previews, grids, report.html) is the photopic one: the luminance weights of linear Rec.709,

    E = 0.2126 R + 0.7152 G + 0.0722 B        [lux]

which is what a lux meter reads under that light (a white light gives E = R = G = B).

Area weighting. A texel's lux is the mean over its valid samples (points of its covered part);
its weight is the exact world area of that part (m^2): each triangle's UV image clipped to the
texel square, times the triangle's world / UV area ratio (:func:`texel_areas`). So lux_avg is
the surface integral of E over the area, to the accuracy of each texel's sample mean, not the
mean over texels, which moves with the resolution (partly covered rim texels and densely mapped
charts count as much as whole texels elsewhere). Texels whose samples are all buried (the
bake's inside test) weigh 0; a texel only partly buried keeps its whole area.
"""
from __future__ import annotations

import numpy as np

#: Rec.709 luminance weights of linear R, G, B: E = LUMA . rgb (lux).
LUMA = np.array([0.2126, 0.7152, 0.0722])


def illuminance(rgb: np.ndarray) -> np.ndarray:
    """Photopic illuminance, lux, of (..., 3) linear RGB lux: float64 (...,)."""
    return np.asarray(rgb, np.float64) @ LUMA


def triangle_ratios(inst) -> np.ndarray:
    """(m,) float64 world area / UV area of each triangle of ``inst`` (m^2 per UV unit^2; 0 where
    the UV triangle is degenerate)."""
    p = np.asarray(inst.positions, np.float64)[inst.triangles]
    uv = np.asarray(inst.uvs, np.float64)[inst.triangles]
    world = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uva = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return np.divide(world, uva, out=np.zeros_like(world), where=uva > 0)


def _clip(poly: np.ndarray, count: np.ndarray, axis: int, limit: np.ndarray, keep_below: bool):
    """Sutherland-Hodgman clip of P convex polygons (P, M, 2) with ``count`` (P,) vertices against
    coordinate ``axis`` <= ``limit`` (P,) (or >= with keep_below False): (P, 2M, 2), counts."""
    P, M, _ = poly.shape
    i = np.arange(M)
    nxt = np.where(i[None, :] + 1 < count[:, None], i[None, :] + 1, 0)
    a = poly
    b = np.take_along_axis(poly, nxt[:, :, None], axis=1)
    sa = a[:, :, axis] - limit[:, None]
    sb = b[:, :, axis] - limit[:, None]
    if not keep_below:
        sa, sb = -sa, -sb
    live = i[None, :] < count[:, None]
    ina, inb = sa <= 0, sb <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ina != inb, sa / (sa - sb), 0.0)
    cross = a + t[:, :, None] * (b - a)
    out = np.stack([a, cross], axis=2).reshape(P, 2 * M, 2)
    keep = np.stack([live & ina, live & (ina != inb)], axis=2).reshape(P, 2 * M)
    order = np.argsort(~keep, axis=1, kind="stable")
    return np.take_along_axis(out, order[:, :, None], axis=1), keep.sum(axis=1)


def _polygon_areas(poly: np.ndarray, count: np.ndarray) -> np.ndarray:
    M = poly.shape[1]
    i = np.arange(M)
    nxt = np.where(i[None, :] + 1 < count[:, None], i[None, :] + 1, 0)
    b = np.take_along_axis(poly, nxt[:, :, None], axis=1)
    cross = poly[:, :, 0] * b[:, :, 1] - poly[:, :, 1] * b[:, :, 0]
    return 0.5 * np.abs(np.where(i[None, :] < count[:, None], cross, 0.0).sum(axis=1))


def texel_areas(inst, width: int, height: int, coverage: np.ndarray | None = None, rows=None) -> np.ndarray:
    """(H, W) float64 world area, m^2, of each texel's part of the instance: every triangle's UV
    image clipped exactly to each texel square it touches (float64 polygon clipping), times its
    world / UV area ratio. Texels with ``coverage`` (H, W) 0 (every sample buried, or none) get 0.

    rows : (R0, R1) for only texel rows R0..R1-1, as (R1 - R0, W), bit-identical to those rows
           of the whole map (the same pairs summed in the same order and chunks), so that row
           bands computed apart (ies_bake.distributed) join into the whole map's areas."""
    n = width * height
    R0, R1 = (0, height) if rows is None else (int(rows[0]), int(rows[1]))
    area = np.zeros((R1 - R0) * width)
    uv = np.asarray(inst.uvs, np.float64)[np.asarray(inst.triangles).astype(np.int64)]
    ratio = triangle_ratios(inst)
    xy = uv * np.array([width, height], np.float64)         # texel units
    c0 = np.clip(np.floor(xy[:, :, 0].min(axis=1)), 0, width - 1).astype(np.int64)
    c1 = np.clip(np.ceil(xy[:, :, 0].max(axis=1)), 1, width).astype(np.int64)
    r0 = np.clip(np.floor(xy[:, :, 1].min(axis=1)), 0, height - 1).astype(np.int64)
    r1 = np.clip(np.ceil(xy[:, :, 1].max(axis=1)), 1, height).astype(np.int64)
    ok = (ratio > 0) & (c1 > c0) & (r1 > r0)
    tris = np.flatnonzero(ok)
    per = (c1 - c0)[tris] * (r1 - r0)[tris]
    ends = np.cumsum(per)
    a = 0
    while a < tris.shape[0]:
        # triangles whose (triangle, texel) pairs fit a chunk of about 2^18
        base = ends[a - 1] if a else 0
        b = max(a + 1, int(np.searchsorted(ends, base + (1 << 18), side="right")))
        t = tris[a:b]
        cnt = per[a:b]
        t_r0 = r0[t]
        if rows is not None:      # each triangle's pairs in rows R0..R1-1: a run of its row-major pairs
            keep = (r1[t] > R0) & (t_r0 < R1)
            t, t_r0 = t[keep], np.maximum(t_r0[keep], R0)
            cnt = (c1 - c0)[t] * (np.minimum(r1[t], R1) - t_r0)
            if not t.size:
                a = b
                continue
        tri = np.repeat(t, cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w = (c1 - c0)[tri]
        col, row = c0[tri] + k % w, np.repeat(t_r0, cnt) + k // w
        # Most pairs need no clipping: the texel square lies inside the triangle (all four corners
        # on the inner side of every edge: the whole texel) or outside one edge (nothing).
        # Only the rest, along the triangles' edges, are clipped.
        v = xy[tri]                                              # (p, 3, 2)
        orient = np.sign((v[:, 1, 0] - v[:, 0, 0]) * (v[:, 2, 1] - v[:, 0, 1])
                         - (v[:, 1, 1] - v[:, 0, 1]) * (v[:, 2, 0] - v[:, 0, 0]))
        inside_all = np.ones(tri.shape[0], bool)
        outside_any = np.zeros(tri.shape[0], bool)
        for e in range(3):
            pa, pb = v[:, e], v[:, (e + 1) % 3]
            ex, ey = pb[:, 0] - pa[:, 0], pb[:, 1] - pa[:, 1]
            side = []
            for dx in (0.0, 1.0):
                for dy in (0.0, 1.0):
                    side.append(orient * (ex * (row + dy - pa[:, 1]) - ey * (col + dx - pa[:, 0])))
            side = np.stack(side)
            inside_all &= (side > 0).all(axis=0)
            outside_any |= (side <= 0).all(axis=0)
        part = np.where(inside_all, 1.0, 0.0)
        edge = np.flatnonzero(~inside_all & ~outside_any)
        if edge.size:
            poly = v[edge].copy()
            count = np.full(edge.size, 3)
            ce, re = col[edge].astype(np.float64), row[edge].astype(np.float64)
            for axis, lim, below in ((0, ce + 1.0, True), (0, ce, False), (1, re + 1.0, True), (1, re, False)):
                poly, count = _clip(poly, count, axis, lim, below)
            part[edge] = _polygon_areas(poly, count)
        # UV units^2 x m^2 per UV unit^2
        area += np.bincount((row - R0) * width + col, part / n * ratio[tri], area.shape[0])
        a = b
    if coverage is not None:
        area[np.asarray(coverage).reshape(-1)[R0 * width:R1 * width] <= 0] = 0.0
    return area.reshape(R1 - R0, width)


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

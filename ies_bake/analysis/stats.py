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


def _square_overlap(v: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """(e,) area, texel units^2, of triangle ``v`` (e, 3, 2) (texel units) within the texel square
    [col, col + 1] x [row, row + 1]: Green's theorem on the clamped boundary. Each edge adds the
    signed integral of clamp(y, 0, 1) over its x-range clamped to [0, 1] (in the square's frame);
    for any simple polygon the sum is +-(the area of the polygon inside the square). Closed form
    per edge (the part below the square adds 0, above it its width, inside it a trapezoid), a fixed
    3-term sum per pair: no clipping, no vertex compaction, and no dependence on batch or order."""
    x = v[:, :, 0] - col[:, None]
    y = v[:, :, 1] - row[:, None]
    xb, yb = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    dx = xb - x
    u = np.clip(np.minimum(x, xb), 0.0, 1.0)
    w1 = np.clip(np.maximum(x, xb), 0.0, 1.0)
    w = w1 - u                                   # the edge's width over the square (0 if vertical)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(dx != 0, (yb - y) / dx, 0.0)
        p = y + s * (u - x)                      # y at the ends of that width
        dq = y + s * (w1 - x) - p
        t0, t1 = np.clip(-p / dq, 0.0, 1.0), np.clip((1.0 - p) / dq, 0.0, 1.0)
    flat = dq == 0
    lo = np.where(flat, 0.0, np.minimum(t0, t1))     # the run of the width where 0 <= y <= 1
    hi = np.where(flat, 1.0, np.maximum(t0, t1))
    q = p + dq
    mid = 0.5 * (np.clip(p + lo * dq, 0.0, 1.0) + np.clip(p + hi * dq, 0.0, 1.0))
    val = w * (lo * (p > 1.0) + (1.0 - hi) * (q > 1.0) + (hi - lo) * mid)
    val = np.where(flat, w * np.clip(p, 0.0, 1.0), val)
    return np.abs((np.sign(dx) * val).sum(axis=1))


#: Bits of :func:`_corner_codes`: edge e's function > 0 at the corner (bit e), <= 0 (bit 3 + e).
_INSIDE_ALL = 0b000111
_OUTSIDE_ANY = 0b111000


def _grid(t, r0, c0, rows, cols):
    """The points of a ``rows`` x ``cols`` grid ((m,) int64 each, from (r0, c0)) of each triangle of
    ``t`` (T,), row by row, triangle after triangle: (triangle, row) of each grid row (the "row
    entries"), then (row entry, column) of each point."""
    rr = rows[t]
    tri_r = np.repeat(t, rr)
    row = r0[tri_r] + np.arange(tri_r.shape[0]) - np.repeat(np.cumsum(rr) - rr, rr)
    w = cols[tri_r]
    entry = np.repeat(np.arange(tri_r.shape[0]), w)
    col = c0[np.repeat(tri_r, w)] + np.arange(entry.shape[0]) - np.repeat(np.cumsum(w) - w, w)
    return tri_r, row, entry, col


def _corner_codes(t, xy, orient, c0, r0, rows, cols) -> np.ndarray:
    """For triangles ``t`` (T,), every corner (X, Y) of their texel boxes (``rows`` x ``cols`` (m,)
    corners from (c0, r0)), row by row, triangle after triangle: uint8 codes, bit e set where the
    triangle's edge e has orient * (ex (Y - ay) - ey (X - ax)) > 0, bit 3 + e where it is <= 0
    (neither for NaN). The arithmetic is the per-texel test's (integer corners, float64); each
    product depends on one coordinate only, so it is formed once per grid row or column."""
    tri_r, Y, entry, X = _grid(t, r0, c0, rows, cols)
    tri = tri_r[entry]
    cc = cols[t]
    tri_c = np.repeat(t, cc)
    Xc = c0[tri_c] + np.arange(tri_c.shape[0]) - np.repeat(np.cumsum(cc) - cc, cc)
    col_entry = np.repeat(np.cumsum(cc) - cc, rows[t])[entry] + (X - c0[tri])
    o = orient[tri]
    code = np.zeros(tri.shape[0], np.uint8)
    for e in range(3):
        pa, pb = xy[:, e], xy[:, (e + 1) % 3]
        ex, ey = pb[:, 0] - pa[:, 0], pb[:, 1] - pa[:, 1]
        y_term = ex[tri_r] * (Y + 0.0 - pa[tri_r, 1])         # per grid row
        x_term = ey[tri_c] * (Xc + 0.0 - pa[tri_c, 0])        # per grid column
        side = o * (y_term[entry] - x_term[col_entry])
        code |= (side > 0).astype(np.uint8) << e
        code |= (side <= 0).astype(np.uint8) << (3 + e)
    return code


def texel_areas(inst, width: int, height: int, coverage: np.ndarray | None = None, rows=None) -> np.ndarray:
    """(H, W) float64 world area, m^2, of each texel's part of the instance: every triangle's UV
    image intersected exactly with each texel square it touches (float64, :func:`_square_overlap`), times its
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
    corners = (c1 - c0 + 1) * (r1 - r0 + 1)
    orient = np.sign((xy[:, 1, 0] - xy[:, 0, 0]) * (xy[:, 2, 1] - xy[:, 0, 1])
                     - (xy[:, 1, 1] - xy[:, 0, 1]) * (xy[:, 2, 0] - xy[:, 0, 0]))
    a = 0
    while a < tris.shape[0]:
        # triangles whose (triangle, texel) pairs fit a chunk of about 2^18
        base = ends[a - 1] if a else 0
        b = max(a + 1, int(np.searchsorted(ends, base + (1 << 18), side="right")))
        t = tris[a:b]
        cnt = per[a:b]
        if rows is not None:      # only triangles whose boxes meet rows R0..R1-1; their pairs keep their order
            keep = (r1[t] > R0) & (r0[t] < R1)
            t, cnt = t[keep], cnt[keep]
            if not t.size:
                a = b
                continue
        tri_r, row, entry, col = _grid(t, r0, c0, r1 - r0, c1 - c0)
        tri, row = tri_r[entry], row[entry]
        # Most pairs need no clipping: the texel square lies inside the triangle (all four corners
        # on the inner side of every edge: the whole texel) or outside one edge (nothing).
        # Only the rest, along the triangles' edges, need the exact overlap (_square_overlap). Neighbouring texels share
        # corners, so the edge functions are evaluated once per corner of each triangle's box.
        code = _corner_codes(t, xy, orient, c0, r0, r1 - r0 + 1, c1 - c0 + 1)
        stride = (c1 - c0 + 1)[tri]
        first = np.repeat(np.cumsum(corners[t]) - corners[t], cnt) + (row - r0[tri]) * stride + (col - c0[tri])
        if rows is not None:
            sel = (row >= R0) & (row < R1)
            tri, row, col, first, stride = tri[sel], row[sel], col[sel], first[sel], stride[sel]
        both = code[first] & code[first + 1] & code[first + stride] & code[first + stride + 1]
        inside_all = (both & _INSIDE_ALL) == _INSIDE_ALL
        outside_any = (both & _OUTSIDE_ANY) != 0
        part = np.where(inside_all, 1.0, 0.0)
        edge = np.flatnonzero(~inside_all & ~outside_any)
        if edge.size:
            part[edge] = _square_overlap(xy[tri[edge]], col[edge].astype(np.float64), row[edge].astype(np.float64))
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

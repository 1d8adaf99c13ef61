"""Texel world areas: each texel's exact share of the instance's surface, m^2 (the weights of
:mod:`.stats`).

Frame: texel units, x = u * W, y = v * H (texel (row, col) is the square [col, col + 1] x
[row, row + 1]); world areas from each triangle's world / UV area ratio.

A triangle is walked one texel row (a strip y in [r, r + 1]) at a time. Within a strip the
texels whose whole square lies inside the triangle form one run of columns, bounded by the
triangle's cross-sections at the strip's two edges (a triangle is convex: a square is inside when
its four corners are): they get their whole area, written per run rather than tested per texel.
Only the texels left over in the strip's x-extent, along the triangle's edges, get the exact
overlap of :func:`square_overlap`. Work is per (triangle, row) pair plus per edge texel, not per
texel of each triangle's bounding box.
"""
from __future__ import annotations

import numpy as np

#: texel units: a run of whole texels stays this far inside the cross-sections, so that a square
#: rounding could put across an edge is measured exactly rather than taken as whole (coordinates
#: are at most 32768 texels, where float64 rounding is ~1e-11)
_INNER_MARGIN = 1e-7
#: (triangle, row) pairs handled at once, and texels of their rows' extents (bounded by each
#: triangle's box): these bound the working set (~40 bytes a texel), whatever the triangle sizes
_PAIR_CHUNK = 1 << 15
_TEXEL_CHUNK = 1 << 18


def triangle_ratios(inst) -> np.ndarray:
    """(m,) float64 world area / UV area of each triangle of ``inst`` (m^2 per UV unit^2; 0 where
    the UV triangle is degenerate)."""
    p = np.asarray(inst.positions, np.float64)[inst.triangles]
    uv = np.asarray(inst.uvs, np.float64)[inst.triangles]
    world = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uva = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return np.divide(world, uva, out=np.zeros_like(world), where=uva > 0)


def _edge_term(x, y, xb, yb):
    """(e,) signed integral of clamp(y, 0, 1) dx along the edges (x, y) -> (xb, yb), each clamped
    to the unit square's x-range [0, 1] (the square's frame): see :func:`square_overlap`."""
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
    return np.sign(dx) * val


def square_overlap(v: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """(e,) area, texel units^2, of triangle ``v`` (e, 3, 2) (texel units) within the texel square
    [col, col + 1] x [row, row + 1]: Green's theorem on the clamped boundary. Each edge adds the
    signed integral of clamp(y, 0, 1) over its x-range clamped to [0, 1] (in the square's frame);
    for any simple polygon the sum is +-(the area of the polygon inside the square). Closed form
    per edge (the part below the square adds 0, above it its width, inside it a trapezoid), a fixed
    3-term sum per pair: no clipping, no vertex compaction, and no dependence on batch or order.
    One edge at a time over contiguous (e,) columns: the same arithmetic per element as over
    (e, 3) arrays (the sum in the order numpy's axis sum takes), ~20 % faster."""
    x = v[:, :, 0] - col[:, None]
    y = v[:, :, 1] - row[:, None]
    xs = [np.ascontiguousarray(x[:, i]) for i in range(3)]
    ys = [np.ascontiguousarray(y[:, i]) for i in range(3)]
    t = [_edge_term(xs[i], ys[i], xs[(i + 1) % 3], ys[(i + 1) % 3]) for i in range(3)]
    return np.abs((t[0] + t[1]) + t[2])


def _cross_section(v: np.ndarray, y: np.ndarray):
    """(lo, hi) x-interval of triangles ``v`` (P, 3, 2) on the horizontal lines ``y`` (P,): +inf,
    -inf where a line misses its triangle. Only edges that cross the line strictly between their
    end heights, or end on it, count; a horizontal edge on the line adds its end points."""
    lo = np.full(y.shape, np.inf)
    hi = np.full(y.shape, -np.inf)
    for e in range(3):
        a, b = v[:, e], v[:, (e + 1) % 3]
        ya, yb = a[:, 1], b[:, 1]
        dy = yb - ya
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.clip((y - ya) / dy, 0.0, 1.0)
        x = a[:, 0] + t * (b[:, 0] - a[:, 0])
        hit = (np.minimum(ya, yb) <= y) & (y <= np.maximum(ya, yb)) & (dy != 0)
        np.minimum(lo, np.where(hit, x, np.inf), out=lo)
        np.maximum(hi, np.where(hit, x, -np.inf), out=hi)
        flat = (dy == 0) & (ya == y)
        if flat.any():
            np.minimum(lo, np.where(flat, np.minimum(a[:, 0], b[:, 0]), np.inf), out=lo)
            np.maximum(hi, np.where(flat, np.maximum(a[:, 0], b[:, 0]), -np.inf), out=hi)
    return lo, hi


def _strip_extent(v: np.ndarray, r: np.ndarray, low: tuple, high: tuple):
    """(lo, hi) x-extent of triangles ``v`` (P, 3, 2) within the strips r <= y <= r + 1, from
    their cross-sections ``low`` at y = r and ``high`` at y = r + 1 (:func:`_cross_section`) and
    every vertex inside the strip (a convex polygon's extreme points in x are among these)."""
    lo, hi = np.minimum(low[0], high[0]), np.maximum(low[1], high[1])
    for k in range(3):
        x, y = v[:, k, 0], v[:, k, 1]
        inside = (y >= r) & (y <= r + 1.0)
        np.minimum(lo, np.where(inside, x, np.inf), out=lo)
        np.maximum(hi, np.where(inside, x, -np.inf), out=hi)
    return lo, hi


def _runs(start: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(run of each element, start[run] + its place in the run) for runs of ``count`` elements."""
    run = np.repeat(np.arange(start.shape[0]), count)
    first = np.cumsum(count) - count
    return run, start[run] + (np.arange(run.shape[0]) - first[run])


def texel_areas(inst, width: int, height: int, coverage: np.ndarray | None = None, rows=None) -> np.ndarray:
    """(H, W) float64 world area, m^2, of each texel's part of the instance: every triangle's UV
    image intersected exactly with each texel square it touches, times its world / UV area ratio.
    Texels with ``coverage`` (H, W) 0 (every sample buried, or none) get 0. Parts of the UV image
    outside [0, 1]^2 count for no texel.

    rows : (R0, R1) for only texel rows R0..R1-1, as (R1 - R0, W), bit-identical to those rows
           of the whole map: each texel's terms are the same, added in the same order (triangle,
           then row, whole runs before edge texels within a chunk of pairs), so that row bands
           computed apart (ies_bake.distributed) join into the whole map's areas."""
    n = width * height
    R0, R1 = (0, height) if rows is None else (int(rows[0]), int(rows[1]))
    area = np.zeros((R1 - R0) * width)
    uv = np.asarray(inst.uvs, np.float64)[np.asarray(inst.triangles).astype(np.int64)]
    ratio = triangle_ratios(inst)
    xy = uv * np.array([width, height], np.float64)         # texel units
    r0 = np.clip(np.floor(xy[:, :, 1].min(axis=1)), 0, height - 1).astype(np.int64)
    r1 = np.clip(np.ceil(xy[:, :, 1].max(axis=1)), 1, height).astype(np.int64)
    xmin, xmax = xy[:, :, 0].min(axis=1), xy[:, :, 0].max(axis=1)
    ok = (ratio > 0) & (r1 > r0) & (xmax > 0) & (xmin < width) & (xmax > xmin)
    tris = np.flatnonzero(ok)
    # every (triangle, row) pair, triangle after triangle, in chunks fixed by the triangles alone
    # (not by ``rows``), so that a band's texels see the same sums as the whole map's
    at, row_all = _runs(r0[tris], (r1 - r0)[tris])
    tri_all = tris[at]
    box_cols = (np.clip(np.ceil(xmax[tris]), 0, width) - np.clip(np.floor(xmin[tris]), 0, width)).astype(np.int64)
    ends = np.cumsum(box_cols[at] + 1)                   # texels a pair can touch, running total
    a = 0
    while a < tri_all.shape[0]:
        base = int(ends[a - 1]) if a else 0
        b = min(a + _PAIR_CHUNK, max(a + 1, int(np.searchsorted(ends, base + _TEXEL_CHUNK, side="right"))))
        tri, row = tri_all[a:b], row_all[a:b]
        a = b
        if rows is not None:
            keep = (row >= R0) & (row < R1)
            tri, row = tri[keep], row[keep]
            if not tri.size:
                continue
        v = xy[tri]
        y = row.astype(np.float64)
        l0, h0 = _cross_section(v, y)
        l1, h1 = _cross_section(v, y + 1.0)
        lo, hi = _strip_extent(v, y, (l0, h0), (l1, h1))
        c_lo = np.clip(np.floor(lo), 0, width).astype(np.int64)
        c_hi = np.clip(np.ceil(hi), 0, width).astype(np.int64)
        c_hi = np.maximum(c_hi, c_lo)               # a strip the triangle misses: no texels
        # whole texels: inside both cross-sections (with a margin), within the extent
        # (a line that misses the triangle gives +-inf, which the clip turns into an empty run)
        i_lo = np.clip(np.ceil(np.maximum(l0, l1) + _INNER_MARGIN), c_lo, c_hi).astype(np.int64)
        i_hi = np.clip(np.floor(np.minimum(h0, h1) - _INNER_MARGIN), c_lo, c_hi).astype(np.int64)
        empty = i_hi <= i_lo
        i_lo = np.where(empty, c_hi, i_lo)            # no whole run: every texel is an edge texel
        i_hi = np.where(empty, c_hi, i_hi)
        weight = ratio[tri] / n                      # m^2 of one whole texel of this triangle
        # whole runs
        p, col = _runs(i_lo, i_hi - i_lo)
        idx = [(row[p] - R0) * width + col]
        val = [weight[p]]
        # edge texels: the extent's columns left and right of the run
        for s, c in ((c_lo, i_lo - c_lo), (i_hi, c_hi - i_hi)):
            p, col = _runs(s, c)
            if p.size:
                part = square_overlap(v[p], col.astype(np.float64), y[p])
                idx.append((row[p] - R0) * width + col)
                val.append(part * weight[p])
        area += np.bincount(np.concatenate(idx), np.concatenate(val), area.shape[0])
    if coverage is not None:
        area[np.asarray(coverage).reshape(-1)[R0 * width:R1 * width] <= 0] = 0.0
    return area.reshape(R1 - R0, width)

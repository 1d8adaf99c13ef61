"""Conservative samples: texels a triangle overlaps with no point sample in them."""
from __future__ import annotations

import numpy as np

from .setup import CLIP_CHUNK, MIN_AREA, NEXT, SUBPIXEL, chunk_ranges, expand_counts

# --------------------------------------------------------------------------------------------
# conservative samples


def conservative_samples(prep, width, S, b0, b1, free, sel, t_r0, t_r1, t_c0, t_c1):
    """Conservative samples of band rows b0..b1-1; ``free`` (nb, W) bool marks texels without
    point samples, ``sel`` (s,) int64 the prepared triangles whose bbox meets the band, t_* their
    texel ranges. Returns (prepared tri (c,) int64, pixel (c,) int64 full-lightmap index,
    barycentrics (c, 3) float64, weight (c,) float64), sorted by pixel."""
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))
    if sel.size == 0 or not free.any():
        return empty
    nb = b1 - b0
    ra = np.maximum(t_r0[sel], b0) - b0                   # band-local texel rows
    rb = np.minimum(t_r1[sel], b1 - 1) - b0
    ca = np.maximum(t_c0[sel], 0)
    cb = np.minimum(t_c1[sel], width - 1)
    # Cheap filters first: does the triangle's bbox, then the bbox column range of each of its
    # rows, hold any free texel? (Free-texel counts per row prefix, and per rectangle from a
    # summed-area table; most triangles of a tessellated chart fail the first test.)
    sat = np.zeros((nb + 1, width + 1), dtype=np.int32)
    cum = sat[1:, 1:]
    np.cumsum(free, axis=1, dtype=np.int32, out=cum)
    cum = sat[1:].copy()                                  # (nb, W + 1) row prefix counts
    if width >= 256:    # few long rows: accumulating row by row beats numpy's scalar cumsum
        for r in range(1, nb):
            sat[r + 1] += sat[r]
    else:
        np.cumsum(sat[1:], axis=0, dtype=np.int32, out=sat[1:])
    W1 = width + 1
    flat_sat = sat.ravel()
    top, bottom = ra * W1, (rb + 1) * W1                  # flat indices (2-D fancy indexing is slow)
    n_free = ((flat_sat[bottom + cb + 1] - flat_sat[top + cb + 1])
              - (flat_sat[bottom + ca] - flat_sat[top + ca]))
    hit = np.nonzero(n_free > 0)[0]
    if hit.size == 0:
        return empty
    sel, ra, rb, ca, cb = sel[hit], ra[hit], rb[hit], ca[hit], cb[hit]
    pt, local = expand_counts(rb - ra + 1)
    ptri = sel[pt]
    prow = ra[pt] + local
    flat_cum = cum.ravel()
    keep = np.nonzero(flat_cum[prow * W1 + cb[pt] + 1] - flat_cum[prow * W1 + ca[pt]] > 0)[0]
    ptri, prow = ptri[keep], prow[keep]
    if ptri.size == 0:
        return empty
    step = float(SUBPIXEL * S)
    X = prep.fx[:, ptri].T / step                         # (n, 3) texel units, x right = u * W
    Y = prep.fy[:, ptri].T / step                         # y down = v * H
    xlo, xhi = _strip_extent(X, Y, (prow + b0).astype(np.float64))
    ok = np.isfinite(xlo)
    c0 = np.maximum(np.floor(np.where(ok, xlo, 0.0)), 0).astype(np.int64)
    c1 = np.minimum(np.ceil(np.where(ok, xhi, 0.0)) - 1, width - 1).astype(np.int64)
    # Free texels of row r, columns c0..c1 are a contiguous run of the sorted free-texel list,
    # found from the free counts of the rows above and the row prefix counts.
    ufl = np.flatnonzero(free)
    above = np.zeros(nb, np.int64)
    np.cumsum(cum[:-1, -1], out=above[1:])
    c0c = np.clip(c0, 0, width)                           # columns of invalid pairs are ignored
    c1c = np.clip(c1 + 1, 0, width)
    first = above[prow] + flat_cum[prow * W1 + c0c]
    last = above[prow] + flat_cum[prow * W1 + c1c]
    n = np.where(ok & (c1 >= c0), last - first, 0)
    tri_l, pix_l, lam_l, area_l = [], [], [], []
    for k0, k1 in chunk_ranges(n, CLIP_CHUNK):
        k, loc = expand_counts(n[k0:k1])
        k += k0
        f = ufl[first[k] + loc]
        row, col = np.divmod(f, width)
        Xl = X[k] - col[:, None]
        Yl = Y[k] - (row + b0)[:, None]
        area, cx, cy = _clip_moments(Xl, Yl)
        touch = np.nonzero(area > MIN_AREA)[0]
        if touch.size == 0:
            continue
        lam_l.append(_float_barycentrics(Xl[touch], Yl[touch], cx[touch], cy[touch]))
        tri_l.append(ptri[k[touch]])
        pix_l.append(f[touch] + b0 * width)
        area_l.append(area[touch])
    if not tri_l:
        return empty
    tri = np.concatenate(tri_l)
    pix = np.concatenate(pix_l)
    lam = np.concatenate(lam_l)
    area = np.concatenate(area_l)
    # Per texel: the triangle covering most of it wins (lowest index on ties); weight = total,
    # summed in that order. (pix, tri) pairs are unique, so three stable sorts give exactly
    # np.lexsort((tri, -area, pix)), much faster.
    order = np.argsort(prep.tri[tri], kind="stable")
    order = order[np.argsort(-area[order], kind="stable")]
    order = order[np.argsort(pix[order], kind="stable")]
    tri, pix, lam, area = tri[order], pix[order], lam[order], area[order]
    head = np.ones(pix.shape[0], dtype=bool)
    head[1:] = pix[1:] != pix[:-1]
    starts = np.nonzero(head)[0]
    total = np.add.reduceat(area, starts)
    return tri[starts], pix[starts], lam[starts], np.minimum(total, 1.0)


def _strip_extent(X, Y, r):
    """x-extent of each triangle (X, Y: (n, 3) float64 texel units) within the strip
    r <= y <= r + 1 (r: (n,) float64); (inf, -inf) where the triangle misses the strip.
    All three edges at once; only the (exact) min / max over edges is order-free."""
    nxt = NEXT[3]
    qx, qy = X[:, nxt], Y[:, nxt]
    rr = r[:, None]
    dy = qy - Y
    with np.errstate(divide="ignore", invalid="ignore"):
        s_a = (rr - Y) / dy
        s_b = (rr + 1 - Y) / dy
    s0 = np.clip(np.minimum(s_a, s_b), 0.0, 1.0)
    s1 = np.clip(np.maximum(s_a, s_b), 0.0, 1.0)
    flat = dy == 0
    s0 = np.where(flat, 0.0, s0)
    s1 = np.where(flat, 1.0, s1)
    hit = (np.maximum(Y, qy) >= rr) & (np.minimum(Y, qy) <= rr + 1)
    dx = qx - X
    xa = X + s0 * dx
    xb = X + s1 * dx
    xlo = np.where(hit, np.minimum(xa, xb), np.inf).min(axis=1)
    xhi = np.where(hit, np.maximum(xa, xb), -np.inf).max(axis=1)
    return xlo, xhi


def _nan_to_unit(s):
    """np.nan_to_num(s, nan=0, posinf=1, neginf=0) in place."""
    bad = ~np.isfinite(s)
    if bad.any():
        np.copyto(s, s > 0, where=bad)                   # NaN and -inf -> 0, +inf -> 1
    return s


def _clamp_path(Pa, Pb):
    """Clamp a closed polygon path into 0 <= Pa <= 1, inserting the points where each edge
    crosses 0 and 1 (3 points per edge). Pa (clamped coordinate), Pb (the other): (V, n) float64,
    vertex-major. Points outside are projected onto the boundary line; the projected pieces are
    collinear, so the path's winding number (hence its area and moments) equals that of
    polygon ∩ slab. Returns (Pa, Pb), each (3V, n)."""
    V, n = Pa.shape
    nxt = NEXT[V]
    da = Pa[nxt] - Pa
    db = Pb[nxt] - Pb
    s = np.empty((2, V, n))                              # where each edge crosses 0 and 1
    with np.errstate(divide="ignore", invalid="ignore"):
        np.subtract(0.0, Pa, out=s[0])
        np.subtract(1.0, Pa, out=s[1])
        s /= da
    _nan_to_unit(s)
    t = np.empty((V, 3, n))                              # ascending along the edge
    t[:, 0] = 0.0
    np.minimum(s[0], s[1], out=t[:, 1])
    np.maximum(s[0], s[1], out=t[:, 2])
    np.clip(t[:, 1:], 0.0, 1.0, out=t[:, 1:])
    oa = t * da[:, None]
    oa += Pa[:, None]
    ob = t * db[:, None]
    ob += Pb[:, None]
    np.clip(oa, 0.0, 1.0, out=oa)
    return oa.reshape(3 * V, n), ob.reshape(3 * V, n)


def _clip_moments(X, Y):
    """Area and centroid of triangle (X, Y: (n, 3) texel-local coords) ∩ unit square.
    Returns (area (n,), cx (n,), cy (n,)); the centroid is NaN where the area is 0."""
    x, y = _clamp_path(np.ascontiguousarray(X.T), np.ascontiguousarray(Y.T))
    y, x = _clamp_path(y, x)                             # (27, n)
    nxt = NEXT[x.shape[0]]
    xn, yn = x[nxt], y[nxt]
    cr = x * yn
    cr -= xn * y
    xn += x
    xn *= cr
    yn += y
    yn *= cr
    # Sums run along contiguous rows of 27 terms (numpy's pairwise order for that length).
    a2 = cr.T.copy().sum(axis=1)                         # positive: the UV image is oriented
    mx = xn.T.copy().sum(axis=1)
    my = yn.T.copy().sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = mx / (3.0 * a2)
        cy = my / (3.0 * a2)
    return 0.5 * np.abs(a2), cx, cy


def _float_barycentrics(X, Y, px, py):
    """Barycentrics (n, 3) of points (px, py) in triangles (X, Y), clamped into the triangle."""
    def edge(i, j):
        return (X[:, j] - X[:, i]) * (py - Y[:, i]) - (Y[:, j] - Y[:, i]) * (px - X[:, i])
    lam = np.stack([edge(1, 2), edge(2, 0), edge(0, 1)], axis=1)
    lam = np.maximum(lam, 0.0)                           # centroid rounding: stay inside
    s = lam.sum(axis=1, keepdims=True)
    return np.divide(lam, s, out=np.full_like(lam, 1.0 / 3.0), where=s > 0)

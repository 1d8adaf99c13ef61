"""UV-space rasterisation of one mesh instance into lightmap texel samples.

Texel (row r, column c) of an H x W lightmap covers u in [c/W, (c+1)/W], v in [r/H, (r+1)/H]
(glTF UV, v down, row 0 = top). With ``samples = S`` every texel holds S x S stratified sub-sample
points at ((c + (a + 0.5)/S)/W, (r + (b + 0.5)/S)/H), a, b in 0..S-1; S = 1 is the texel centre.

Point samples
    A sub-sample point inside a triangle's UV image becomes a sample with weight 1/S^2. The inside
    test is exact: UVs are snapped to a fixed-point grid of 2^-8 sub-sample spacing and edge
    functions are evaluated in int64, so a point on an edge shared by two triangles belongs to
    exactly one of them (half-open rule: an edge owns its points when it runs towards +v, or along
    -u when horizontal; a fan vertex is owned by exactly one triangle). Where UV charts overlap, the
    lowest triangle index wins and the point is counted in ``overlap_samples``.

Conservative samples
    A texel that the UV image of some triangle overlaps with positive area but that holds no point
    sample at all (thin slivers along chart borders) gets ONE sample, so chart edges don't go black:
    it belongs to the triangle covering the largest part of the texel (lowest index on ties), sits at
    the centroid of that triangle's part of the texel square (a point inside both the triangle and
    the texel), and weighs the exact covered fraction of the texel, summed over every triangle that
    touches it and clipped to 1 (areas by exact polygon clipping; slivers under 1e-12 of a texel are
    ignored). Its sub-sample index is 0.

Positions and normals interpolate the snapped UV triangle (UV error at most 2^-9 of a sub-sample
spacing), in float64, stored as float32.

Memory
    Work proceeds in bands of texel rows holding at most ``_BAND_POINTS`` (2^19) sub-sample points;
    a band's temporaries (dense owner image, span lists, per-sample float64 fields) stay around
    50-100 MB whatever the lightmap size. The returned :class:`Texels` costs 48 bytes per sample,
    allocated once at an upper bound (rows x W x (S^2 + 1) samples of address space, only the used
    part resident). For big lightmaps call :func:`rasterize` once per tile of :func:`row_tiles`
    with ``rows=(r0, r1)``: the samples of a tile are exactly the full raster's samples restricted
    to those rows (same order, same values), and ``overlap_samples`` of the tiles add up to the
    full raster's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import BakeError

# Fixed-point resolution: 2^8 steps per sub-sample spacing. Points on shared edges are resolved
# exactly because every edge function is an exact int64 product of snapped coordinates.
_SUBPIXEL_BITS = 8
_SUBPIXEL = 1 << _SUBPIXEL_BITS
# Snapped coordinates must stay below 2^29 in magnitude so that edge functions (< 2^61) fit int64.
_FIXED_LIMIT = 1 << 29
# Sub-sample points per internal band (bounds temporaries, see module docstring). Small enough
# that per-band arrays stay under glibc's mmap threshold and reuse heap pages between bands.
_BAND_POINTS = 1 << 19
# Samples generated per vectorised chunk inside a band.
_CHUNK = 1 << 21
# Texel fraction below which a triangle is not considered to touch a texel (float64 clipping noise).
_MIN_AREA = 1e-12
_NO_OWNER = np.iinfo(np.int32).max
# Largest output (samples) allocated up front at its upper bound (1.6 GB of address space).
_PREALLOC_MAX = 1 << 25


@dataclass
class Texels:
    """Samples of one instance's lightmap, sorted by pixel, then by sub-sample index.

    width, height : int
        Lightmap size in texels.
    positions : (k, 3) float32, metres, world
    normals : (k, 3) float32, unit interpolated shading normals, world
    geo_normals : (k, 3) float32, unit geometric (face) normals, world, from the counter-clockwise
        winding of the world triangle
    pixel : (k,) int32, flat texel index row * width + col
    weight : (k,) float32, coverage this sample adds to its texel when valid (1/S^2 for point
        samples, the covered fraction for conservative samples)
    triangle : (k,) int32, triangle index within the instance
    overlap_samples : int, sub-sample points covered by 2+ triangles (overlapping UV charts)
    """

    width: int
    height: int
    positions: np.ndarray
    normals: np.ndarray
    geo_normals: np.ndarray
    pixel: np.ndarray
    weight: np.ndarray
    triangle: np.ndarray
    overlap_samples: int

    def __len__(self) -> int:
        return int(self.pixel.shape[0])


def row_tiles(width: int, height: int, samples: int = 1, max_points: int = 1 << 22):
    """Split texel rows into tiles ``[(r0, r1), ...]`` holding at most ``max_points`` sub-sample
    points each (at least one row per tile), for bounded-memory use of ``rasterize(..., rows=)``."""
    per_row = max(1, width * samples * samples)
    step = max(1, int(max_points) // per_row)
    return [(r0, min(height, r0 + step)) for r0 in range(0, height, step)]


def coverage_image(texels: Texels, valid: np.ndarray | None = None) -> np.ndarray:
    """Coverage per texel: sum of the weights of valid samples, clipped to [0, 1].

    valid : (k,) bool or None (all samples valid). Returns (height, width) float32.
    """
    w = texels.weight.astype(np.float64)
    pix = texels.pixel
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != pix.shape:
            raise ValueError(f"valid has shape {valid.shape}, expected {pix.shape}")
        w, pix = w[valid], pix[valid]
    cov = np.bincount(pix, weights=w, minlength=texels.width * texels.height)
    return np.clip(cov, 0.0, 1.0).astype(np.float32).reshape(texels.height, texels.width)


# --------------------------------------------------------------------------------------------
# preparation


@dataclass
class _Prepared:
    # Per-vertex / per-edge arrays are stored (3, m) so each row is a contiguous gather source.
    tri: np.ndarray        # (m,) int64 original triangle index (ascending)
    idx: np.ndarray        # (3, m) int64 vertex indices, reordered so the UV image is positive
    fx: np.ndarray         # (3, m) int64 snapped sub-sample-space x (u * W * S * 256)
    fy: np.ndarray         # (3, m) int64 snapped y
    area2: np.ndarray      # (m,) float64 twice the snapped UV area (> 0, an exact integer)
    ea: np.ndarray         # (3, m) int64 edge coefficient of ix, edge e = v_e -> v_{e+1}
    eb: np.ndarray         # (3, m) int64 edge coefficient of iy
    ec: np.ndarray         # (3, m) int64 edge constant, tie-rule bias included
    own: np.ndarray        # (3, m) int64 1 where the edge owns its points
    geo: np.ndarray        # (3, m) float64 unit world face normal (zeros if degenerate)


def _fail(instance, reason: str):
    name = getattr(instance, "name", None)
    raise BakeError(None, f"instance {name!r}", reason)


def _prepare(instance, width: int, height: int, S: int) -> _Prepared:
    uv = np.asarray(instance.uvs, dtype=np.float64)
    pos = np.asarray(instance.positions, dtype=np.float64)
    nrm = np.asarray(instance.normals)
    tris = np.asarray(instance.triangles)
    n = pos.shape[0] if pos.ndim == 2 else -1
    if pos.ndim != 2 or pos.shape[1] != 3:
        _fail(instance, f"positions must be (n, 3), got {pos.shape}")
    if uv.shape != (n, 2):
        _fail(instance, f"lightmap UVs must be ({n}, 2), got {uv.shape}")
    if nrm.shape != (n, 3):
        _fail(instance, f"normals must be ({n}, 3), got {nrm.shape}")
    if tris.ndim != 2 or tris.shape[1] != 3:
        _fail(instance, f"triangles must be (m, 3), got {tris.shape}")
    tris = tris.astype(np.int64)
    if tris.size and (tris.min() < 0 or tris.max() >= n):
        _fail(instance, f"triangle indices must lie in 0..{n - 1}")

    scale_x = float(width) * S * _SUBPIXEL
    scale_y = float(height) * S * _SUBPIXEL
    tri_uv = uv[tris]                                   # (m, 3, 2)
    if not np.isfinite(tri_uv).all():
        _fail(instance, "lightmap UVs contain NaN or infinity")
    x = tri_uv[..., 0] * scale_x
    y = tri_uv[..., 1] * scale_y
    if x.size and max(np.abs(x).max(), np.abs(y).max()) >= _FIXED_LIMIT:
        lim = _FIXED_LIMIT / max(scale_x, scale_y)
        _fail(instance, f"lightmap UVs must lie within +-{lim:g} at this lightmap size and sample count")
    fx = np.rint(x).astype(np.int64)
    fy = np.rint(y).astype(np.int64)
    area2 = (fx[:, 1] - fx[:, 0]) * (fy[:, 2] - fy[:, 0]) - (fy[:, 1] - fy[:, 0]) * (fx[:, 2] - fx[:, 0])

    keep = np.nonzero(area2 != 0)[0]                    # degenerate UV triangles are skipped
    idx = tris[keep].copy()
    fx, fy, area2 = fx[keep], fy[keep], area2[keep]
    neg = area2 < 0                                     # mirrored UV image: swap v1, v2
    for arr in (idx, fx, fy):
        arr[neg, 1], arr[neg, 2] = arr[neg, 2].copy(), arr[neg, 1].copy()
    area2 = np.abs(area2)

    # Edge e runs v_e -> v_{e+1}; E_e(p) = (Qx-Px)(py-Py) - (Qy-Py)(px-Px) > 0 inside.
    px, py = fx, fy
    qx, qy = np.roll(fx, -1, axis=1), np.roll(fy, -1, axis=1)
    dx, dy = qx - px, qy - py
    own = ((dy > 0) | ((dy == 0) & (dx < 0))).astype(np.int64)
    A = -dy
    B = dx
    C = dy * px - dx * py
    half = _SUBPIXEL // 2
    # sample (ix, iy) sits at fixed (256 ix + 128, 256 iy + 128); the bias makes E >= 0 pass on
    # owned edges and E >= 1 elsewhere, as one strict test "> 0".
    ea = A * _SUBPIXEL
    eb = B * _SUBPIXEL
    ec = (A + B) * half + C + own

    # Face normals from the world triangle in its original (CCW = front) winding.
    w = pos[tris[keep]]
    g = np.cross(w[:, 1] - w[:, 0], w[:, 2] - w[:, 0])
    gl = np.linalg.norm(g, axis=1, keepdims=True)
    geo = np.divide(g, gl, out=np.zeros_like(g), where=gl > 0)
    soa = [np.ascontiguousarray(a.T) for a in (idx, fx, fy, ea, eb, ec, own, geo)]
    idx, fx, fy, ea, eb, ec, own, geo = soa
    return _Prepared(keep.astype(np.int64), idx, fx, fy, area2.astype(np.float64), ea, eb, ec, own, geo)


# --------------------------------------------------------------------------------------------
# public entry point


class Rasterizer:
    """One instance prepared for a ``height`` x ``width`` lightmap with ``samples`` x ``samples``
    sub-samples per texel: the per-triangle setup (snapping, edge functions, face normals, ranges)
    is done once, and :meth:`rows` rasterises any band of texel rows from it. The bake walks a
    lightmap band by band, so preparing per band would redo this work hundreds of times."""

    def __init__(self, instance, width: int, height: int, samples: int = 1):
        width, height, S = int(width), int(height), int(samples)
        if not (1 <= width <= 32768 and 1 <= height <= 32768 and width * height < 2**31):
            raise BakeError(None, "lightmap size",
                            f"must be in 1..32768 texels with fewer than 2^31 texels, got {width} x {height}")
        if not (1 <= S <= 16):
            raise BakeError(None, "--samples", f"must be in 1..16, got {S}")
        self.width, self.height, self.samples = width, height, S
        self.prep = prep = _prepare(instance, width, height, S)
        self.pos = np.ascontiguousarray(np.asarray(instance.positions, dtype=np.float64).T)
        self.nrm = np.ascontiguousarray(np.asarray(instance.normals, dtype=np.float64).T)

        # Per-triangle ranges: sub-sample rows/cols with a point inside the bbox, texel rows touched.
        step = _SUBPIXEL * S
        xmin, xmax = prep.fx.min(axis=0), prep.fx.max(axis=0)
        ymin, ymax = prep.fy.min(axis=0), prep.fy.max(axis=0)
        half = _SUBPIXEL // 2
        s_iy0 = -((half - ymin) // _SUBPIXEL)               # ceil((ymin - 128) / 256)
        s_iy1 = (ymax - half) // _SUBPIXEL
        s_ix0 = -((half - xmin) // _SUBPIXEL)
        s_ix1 = (xmax - half) // _SUBPIXEL
        t_r0 = ymin // step                                  # texel rows whose strip the bbox overlaps
        t_r1 = -((-ymax) // step) - 1
        t_c0 = xmin // step
        t_c1 = -((-xmax) // step) - 1
        WS = width * S
        s_ok = (s_ix1 >= 0) & (s_ix0 <= WS - 1) & (s_ix0 <= s_ix1)
        t_ok = (t_c1 >= 0) & (t_c0 <= width - 1)
        self._srange = (s_iy0, s_iy1, s_ix0, s_ix1, s_ok)
        self._trange = (t_r0, t_r1, t_c0, t_c1, t_ok)

    def rows(self, r0: int, r1: int) -> Texels:
        """Samples of texel rows r0..r1-1: exactly the full raster's samples restricted to those
        rows (same order, same values); pixel indices refer to the full lightmap."""
        width, height, S, prep = self.width, self.height, self.samples, self.prep
        r0, r1 = int(r0), int(r1)
        if not (0 <= r0 <= r1 <= height):
            raise ValueError(f"rows {(r0, r1)} must satisfy 0 <= r0 <= r1 <= {height}")
        band_rows = max(1, _BAND_POINTS // (width * S * S))
        # Output columns are allocated once at an upper bound (one sample per sub-sample point plus
        # one conservative sample per texel) and filled band by band: np.empty only reserves
        # address space, so just the pages written become resident and no concatenation copies
        # the result a second time (fresh pages are expensive). Past _PREALLOC_MAX samples the
        # bound would be wasteful address space, so bands are concatenated instead.
        cap = (r1 - r0) * width * (S * S + 1)
        prealloc = cap <= _PREALLOC_MAX
        if prealloc:
            cols = [np.empty((cap, 3), np.float32) for _ in range(3)]
            cols += [np.empty(cap, np.int32), np.empty(cap, np.float32), np.empty(cap, np.int32)]
        parts = []
        k = 0
        overlap = 0
        for b0 in range(r0, r1, band_rows):
            b1 = min(r1, b0 + band_rows)
            out, ov = _band(prep, self.pos, self.nrm, width, S, b0, b1, self._srange, self._trange)
            overlap += ov
            if out is None:
                continue
            if prealloc:
                n = out[0].shape[0]
                for dst, src in zip(cols, out):
                    dst[k:k + n] = src
                k += n
            else:
                parts.append(out)
        if prealloc:
            cols = [c[:k] for c in cols]
        else:
            empty = _finish([np.zeros(0)] * 3, [np.zeros(0)] * 3, [np.zeros(0)] * 3,
                            np.zeros(0, np.int32), np.zeros(0), np.zeros(0, np.int32))
            cols = [np.concatenate([p[i] for p in parts] + [empty[i]]) for i in range(6)]
        return Texels(width, height, *cols, overlap_samples=int(overlap))


def rasterize(instance, width: int, height: int, samples: int = 1, *,
              rows: tuple[int, int] | None = None) -> Texels:
    """Rasterise ``instance`` (uses ``positions``, ``normals``, ``uvs``, ``triangles``, ``name``)
    into a ``height`` x ``width`` lightmap with ``samples`` x ``samples`` sub-samples per texel.

    rows : (r0, r1) or None
        Rasterise only texel rows r0..r1-1 (the full raster's samples restricted to those rows).
        To walk a big lightmap band by band, prepare once with :class:`Rasterizer` instead.
    Returns :class:`Texels` (pixel indices refer to the full lightmap).
    """
    r = Rasterizer(instance, width, height, samples)
    return r.rows(*((0, r.height) if rows is None else rows))


# --------------------------------------------------------------------------------------------
# one band of texel rows


def _expand(counts: np.ndarray):
    """For counts (n,) int64: (owner index per item, running index within its owner)."""
    counts = np.maximum(counts, 0)
    total = int(counts.sum())
    owner = np.repeat(np.arange(counts.shape[0]), counts)
    starts = np.cumsum(counts) - counts
    local = np.arange(total, dtype=np.int64) - starts[owner]
    return owner, local


def _chunks(counts: np.ndarray, limit: int):
    """Consecutive index ranges of ``counts`` whose sums stay near ``limit`` (>= one item each)."""
    csum = np.cumsum(counts)
    start, base = 0, 0
    n = counts.shape[0]
    while start < n:
        stop = int(np.searchsorted(csum, base + limit, side="right"))
        stop = max(stop, start + 1)
        yield start, stop
        base = int(csum[stop - 1])
        start = stop


def _band(prep, pos, nrm, width, S, b0, b1, srange, trange):
    s_iy0, s_iy1, s_ix0, s_ix1, s_ok = srange
    t_r0, t_r1, t_c0, t_c1, t_ok = trange
    WS = width * S
    nb = b1 - b0
    iy_lo, iy_hi = b0 * S, b1 * S - 1
    npts = nb * S * WS

    # ---- point samples: exact scanline spans per (triangle, sub-sample row) pair ----
    # The owner image stores the pair id; pairs are generated in triangle order and a point lies
    # on one row, so the smallest pair id at a point is the lowest-index covering triangle.
    sel = np.nonzero(s_ok & (s_iy1 >= iy_lo) & (s_iy0 <= iy_hi))[0]
    owner = np.full(npts, _NO_OWNER, dtype=np.int32)
    n_hits = 0
    ptri = piy = lo = ns = np.zeros(0, np.int64)
    if sel.size:
        ya = np.maximum(s_iy0[sel], iy_lo)
        yb = np.minimum(s_iy1[sel], iy_hi)
        pt, local = _expand(yb - ya + 1)
        ptri = sel[pt]                                   # prepared-triangle index per pair
        piy = ya[pt] + local
        lo, hi = _spans(prep, ptri, piy, WS)
        ns = np.maximum(hi - lo + 1, 0)
        live = np.nonzero(ns)[0]
        ptri, piy, lo, ns = ptri[live], piy[live], lo[live], ns[live]
        for c0, c1 in _chunks(ns, _CHUNK):
            k, key = _span_keys(ns, lo, piy, c0, c1, iy_lo, WS)
            np.minimum.at(owner, key, k.astype(np.int32))
            n_hits += key.shape[0]

    if S > 1:   # (band row, b, col, a) -> (band row, col, b, a): pixel-major, sub-sample-minor
        owner = np.ascontiguousarray(owner.reshape(nb, S, width, S).transpose(0, 2, 1, 3)).ravel()
    flat = np.flatnonzero(owner != _NO_OWNER)
    pair = owner[flat].astype(np.int64)
    del owner
    overlap = 0
    if n_hits > flat.shape[0]:  # some point was hit twice: count overlapped points exactly
        count = np.zeros(npts, dtype=np.int32)
        for c0, c1 in _chunks(ns, _CHUNK):
            count += np.bincount(_span_keys(ns, lo, piy, c0, c1, iy_lo, WS)[1],
                                 minlength=npts).astype(np.int32)
        overlap = int(np.count_nonzero(count >= 2))
        del count
    pix_local, sub = np.divmod(flat, S * S)
    has = np.zeros(nb * width, dtype=bool)
    has[pix_local] = True
    ixl = (pix_local % width) * S + sub % S - lo[pair]  # position along the pair's span
    pts = _span_interpolate(prep, pos, nrm, ptri, piy, lo, pair, ixl,
                            b0 * width + pix_local, np.full(pair.shape[0], 1.0 / (S * S)))
    del flat, pair, pix_local, sub, ixl

    # ---- conservative samples for touched texels without any point sample ----
    c_tri, c_pixel, c_lam, c_weight = _conservative(prep, width, S, b0, b1, ~has.reshape(nb, width),
                                                    t_r0, t_r1, t_c0, t_c1, t_ok)
    if c_tri.size == 0:
        return (pts if pts[0].shape[0] else None), overlap
    cons = _interpolate(prep, pos, nrm, c_tri, c_pixel, c_lam, c_weight)
    # Both lists are pixel-sorted and conservative texels hold no point sample: merge by insertion.
    n_pt, n_c = pts[3].shape[0], cons[3].shape[0]
    at = np.searchsorted(pts[3], cons[3]) + np.arange(n_c)
    is_c = np.zeros(n_pt + n_c, dtype=bool)
    is_c[at] = True
    merged = []
    for a, b in zip(pts, cons):
        m = np.empty((n_pt + n_c,) + a.shape[1:], dtype=a.dtype)
        m[at] = b
        m[~is_c] = a
        merged.append(m)
    return merged, overlap


def _span_keys(ns, lo, piy, c0, c1, iy_lo, WS):
    """Pair index (int64) and band-local sub-sample key of every point of pairs c0..c1-1."""
    k, loc = _expand(ns[c0:c1])
    k += c0
    return k, (piy[k] - iy_lo) * WS + lo[k] + loc


def _spans(prep, ptri, piy, WS):
    """Inclusive column range [lo, hi] of sub-sample points inside triangle ``ptri`` on row
    ``piy`` (int64 arrays), from the exact integer half-plane constraints a*ix > -(b*iy + c)."""
    big = np.int64(1) << 40
    lo = np.zeros(ptri.shape[0], dtype=np.int64)
    hi = np.full(ptri.shape[0], WS - 1, dtype=np.int64)
    for e in range(3):
        a = prep.ea[e][ptri]
        R = -(prep.eb[e][ptri] * piy + prep.ec[e][ptri])
        zero = a == 0
        q = R // np.where(zero, 1, np.abs(a))
        lo = np.where(a > 0, np.maximum(lo, q + 1), lo)
        hi = np.where(a < 0, np.minimum(hi, -q - 1), hi)
        # a == 0: the edge is horizontal in this frame; the whole row passes iff R < 0
        lo = np.where(zero & (R >= 0), big, lo)
    return lo, hi


def _conservative(prep, width, S, b0, b1, free, t_r0, t_r1, t_c0, t_c1, t_ok):
    """Conservative samples of band rows b0..b1-1; ``free`` (nb, W) bool marks texels without
    point samples. Returns (prepared tri, pixel, barycentrics, weight)."""
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))
    sel = np.nonzero(t_ok & (t_r1 >= b0) & (t_r0 <= b1 - 1))[0]
    if sel.size == 0 or not free.any():
        return empty
    nb = b1 - b0
    ra = np.maximum(t_r0[sel], b0)
    rb = np.minimum(t_r1[sel], b1 - 1)
    pt, local = _expand(rb - ra + 1)
    ptri = sel[pt]
    prow = ra[pt] + local - b0                            # band-local texel row
    # Cheap filter first: does the bbox column range of the pair hold any free texel?
    cum = np.zeros((nb, width + 1), dtype=np.int32)
    np.cumsum(free, axis=1, out=cum[:, 1:])
    ca = np.maximum(t_c0[ptri], 0)
    cb = np.minimum(t_c1[ptri], width - 1)
    keep = np.nonzero(cum[prow, cb + 1] - cum[prow, ca] > 0)[0]
    ptri, prow = ptri[keep], prow[keep]
    if ptri.size == 0:
        return empty
    step = float(_SUBPIXEL * S)
    X = prep.fx[:, ptri].T / step                         # (n, 3) texel units, x right = u * W
    Y = prep.fy[:, ptri].T / step                         # y down = v * H
    xlo, xhi = _strip_extent(X, Y, (prow + b0).astype(np.float64))
    ok = np.isfinite(xlo)
    c0 = np.maximum(np.floor(np.where(ok, xlo, 0.0)), 0).astype(np.int64)
    c1 = np.minimum(np.ceil(np.where(ok, xhi, 0.0)) - 1, width - 1).astype(np.int64)
    # Free texels of row r, columns c0..c1 are a contiguous run of the sorted free-texel list.
    ufl = np.flatnonzero(free)
    first = np.searchsorted(ufl, prow * width + c0)
    last = np.searchsorted(ufl, prow * width + c1, side="right")
    n = np.where(ok & (c1 >= c0), last - first, 0)
    tri_l, pix_l, lam_l, area_l = [], [], [], []
    for k0, k1 in _chunks(n, _CHUNK // 8):
        k, loc = _expand(n[k0:k1])
        k += k0
        f = ufl[first[k] + loc]
        row, col = np.divmod(f, width)
        Xl = X[k] - col[:, None]
        Yl = Y[k] - (row + b0)[:, None]
        area, cx, cy = _clip_moments(Xl, Yl)
        touch = np.nonzero(area > _MIN_AREA)[0]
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
    # Per texel: the triangle covering most of it wins (lowest index on ties); weight = total.
    order = np.lexsort((tri, -area, pix))
    tri, pix, lam, area = tri[order], pix[order], lam[order], area[order]
    head = np.ones(pix.shape[0], dtype=bool)
    head[1:] = pix[1:] != pix[:-1]
    starts = np.nonzero(head)[0]
    total = np.add.reduceat(area, starts)
    return tri[starts], pix[starts], lam[starts], np.minimum(total, 1.0)


def _strip_extent(X, Y, r):
    """x-extent of each triangle (X, Y: (n, 3) float64 texel units) within the strip
    r <= y <= r + 1; (inf, -inf) where the triangle misses the strip."""
    xlo = np.full(r.shape[0], np.inf)
    xhi = np.full(r.shape[0], -np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for e in range(3):
            px, py = X[:, e], Y[:, e]
            qx, qy = X[:, (e + 1) % 3], Y[:, (e + 1) % 3]
            dy = qy - py
            s_a = (r - py) / dy
            s_b = (r + 1 - py) / dy
            s0 = np.clip(np.minimum(s_a, s_b), 0.0, 1.0)
            s1 = np.clip(np.maximum(s_a, s_b), 0.0, 1.0)
            flat = dy == 0
            s0 = np.where(flat, 0.0, s0)
            s1 = np.where(flat, 1.0, s1)
            hit = (np.maximum(py, qy) >= r) & (np.minimum(py, qy) <= r + 1)
            xa = px + s0 * (qx - px)
            xb = px + s1 * (qx - px)
            xlo = np.where(hit, np.minimum(xlo, np.minimum(xa, xb)), xlo)
            xhi = np.where(hit, np.maximum(xhi, np.maximum(xa, xb)), xhi)
    return xlo, xhi


def _clamp_path(P, axis):
    """Clamp a closed polygon path (n, V, 2) into 0 <= coord[axis] <= 1, inserting the points where
    each edge crosses 0 and 1 (3 points per edge). Points outside are projected onto the boundary
    line; the projected pieces are collinear, so the path's winding number (hence its area and
    moments) equals that of polygon ∩ slab."""
    Q = np.roll(P, -1, axis=1)
    d = Q - P
    with np.errstate(divide="ignore", invalid="ignore"):
        s_0 = (0.0 - P[..., axis]) / d[..., axis]
        s_1 = (1.0 - P[..., axis]) / d[..., axis]
    s_0 = np.nan_to_num(s_0, nan=0.0, posinf=1.0, neginf=0.0)
    s_1 = np.nan_to_num(s_1, nan=0.0, posinf=1.0, neginf=0.0)
    s = np.stack([np.zeros_like(s_0),
                  np.clip(np.minimum(s_0, s_1), 0.0, 1.0),
                  np.clip(np.maximum(s_0, s_1), 0.0, 1.0)], axis=2)        # (n, V, 3) ascending
    pts = P[:, :, None, :] + s[..., None] * d[:, :, None, :]              # (n, V, 3, 2)
    pts[..., axis] = np.clip(pts[..., axis], 0.0, 1.0)
    return pts.reshape(P.shape[0], 3 * P.shape[1], 2)


def _clip_moments(X, Y):
    """Area and centroid of triangle (X, Y: (n, 3) texel-local coords) ∩ unit square.
    Returns (area (n,), cx (n,), cy (n,)); the centroid is NaN where the area is 0."""
    P = np.stack([X, Y], axis=2)
    P = _clamp_path(_clamp_path(P, 0), 1)               # (n, 27, 2)
    x, y = P[..., 0], P[..., 1]
    xn, yn = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    cr = x * yn - xn * y
    a2 = cr.sum(axis=1)                                  # positive: the UV image is oriented
    mx = ((x + xn) * cr).sum(axis=1)
    my = ((y + yn) * cr).sum(axis=1)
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


def _span_interpolate(prep, pos, nrm, ptri, piy, lo, pair, ixl, pixel, weight):
    """Point samples: along a (triangle, row) span the barycentrics, hence the interpolated
    position and normal, are affine in the column, so each pair gets value-at-span-start B and
    per-column gradient G once (exact int64 edge functions / twice the area) and each sample costs
    one multiply-add per component. pair : (k,) index into the pair arrays, ixl : (k,) columns
    from the span start."""
    a2 = prep.area2[ptri]
    alpha, beta, verts = [None] * 3, [None] * 3, [None] * 3
    for e in range(3):
        v = (e + 2) % 3                                  # edge v_e -> v_{e+1} is opposite v_{e+2}
        ea = prep.ea[e][ptri]
        alpha[v] = ea / a2
        beta[v] = (ea * lo + prep.eb[e][ptri] * piy + (prep.ec[e][ptri] - prep.own[e][ptri])) / a2
        verts[v] = prep.idx[v][ptri]
    x = ixl.astype(np.float64)

    def field(src):
        vals = [src[verts[v]] for v in range(3)]
        G = alpha[0] * vals[0] + alpha[1] * vals[1] + alpha[2] * vals[2]
        B = beta[0] * vals[0] + beta[1] * vals[1] + beta[2] * vals[2]
        return B[pair] + G[pair] * x

    p = [field(pos[c]) for c in range(3)]
    n = [field(nrm[c]) for c in range(3)]
    g = [prep.geo[c][ptri][pair] for c in range(3)]
    return _finish(p, n, g, pixel, weight, prep.tri[ptri][pair])


def _interpolate(prep, pos, nrm, t, pixel, lam, weight):
    """Samples from barycentrics lam (k, 3) in prepared triangles t; pos, nrm : (3, n) float64."""
    i = [prep.idx[j][t] for j in range(3)]
    l = [np.ascontiguousarray(lam[:, j]) for j in range(3)]
    p = [pos[c][i[0]] * l[0] + pos[c][i[1]] * l[1] + pos[c][i[2]] * l[2] for c in range(3)]
    n = [nrm[c][i[0]] * l[0] + nrm[c][i[1]] * l[1] + nrm[c][i[2]] * l[2] for c in range(3)]
    g = [prep.geo[c][t] for c in range(3)]
    return _finish(p, n, g, pixel, weight, prep.tri[t])


def _finish(p, n, g, pixel, weight, tri):
    """Per-component lists p, n, g of (k,) float64 -> the Texels columns (float32 (k, 3), ...)."""
    k = pixel.shape[0]
    P = np.empty((k, 3), np.float32)
    N = np.empty((k, 3), np.float32)
    Gn = np.empty((k, 3), np.float32)
    nl = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    n_ok = nl > 1e-12
    inv = 1.0 / np.where(n_ok, nl, 1.0)
    for c in range(3):
        P[:, c] = p[c]
        N[:, c] = n[c] * inv
        Gn[:, c] = g[c]
    # Opposite vertex normals can cancel: use the face normal there; a zero-area world triangle
    # has no face normal: use the shading normal.
    if not n_ok.all():
        N[~n_ok] = Gn[~n_ok]
    g_bad = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]) < 0.25
    if g_bad.any():
        Gn[g_bad] = N[g_bad]
    return [P, N, Gn, pixel.astype(np.int32), weight.astype(np.float32), tri.astype(np.int32)]

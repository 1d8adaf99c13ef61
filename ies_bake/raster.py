"""UV-space rasterisation of one mesh instance into lightmap texel samples.

Texel (row r, column c) of an H x W lightmap covers u in [c/W, (c+1)/W], v in [r/H, (r+1)/H]
(glTF UV, v down, row 0 = top). With ``samples = S`` every texel holds S x S stratified sub-sample
points at ((c + (a + 0.5)/S)/W, (r + (b + 0.5)/S)/H), a, b in 0..S-1; S = 1 is the texel centre.

Point samples
    A sub-sample point inside a triangle's UV image becomes a sample with weight 1/S^2. The inside
    test is exact: UVs are snapped to a fixed-point grid of 2^-8 sub-sample spacing and edge
    functions are evaluated exactly (int64, or float64 where every intermediate is an integer
    below 2^53, which is then exact too), so a point on an edge shared by two triangles belongs to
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
    :class:`Rasterizer` keeps about 300 bytes per triangle (snapped corners, edge functions,
    interpolation gradients, ranges, in spatial order) plus 48 per vertex. Work proceeds in bands
    of texel rows holding at most ``_BAND_POINTS`` (2^19) sub-sample points; a band's temporaries
    (span lists, per-sample fields) stay around 20-40 MB whatever the lightmap size; between
    bands the Rasterizer keeps its scratch: two per-point lookup maps and the owner image (13
    bytes per point of a band) and 40 bytes of float64 per sample of a band. The returned
    :class:`Texels` costs 48 bytes per sample, allocated once at an upper bound (rows x W x S^2
    samples of address space, only the used part resident). For big lightmaps call
    :func:`rasterize` once per tile of :func:`row_tiles` with ``rows=(r0, r1)``: the samples of a
    tile are exactly the full raster's samples restricted to those rows (same order, same values),
    and ``overlap_samples`` of the tiles add up to the full raster's.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import BakeError

# Fixed-point resolution: 2^8 steps per sub-sample spacing. Points on shared edges are resolved
# exactly because every edge function is an exact integer combination of snapped coordinates.
_SUBPIXEL_BITS = 8
_SUBPIXEL = 1 << _SUBPIXEL_BITS
# Snapped coordinates must stay below 2^29 in magnitude so that edge functions (< 2^61) fit int64.
_FIXED_LIMIT = 1 << 29
# Edge-function terms below this bound are integers that float64 holds exactly, so spans and
# barycentrics can be computed in float64 (faster than int64 division) with identical results.
_EXACT_FLOAT = 2.0 ** 52
# Offset that takes an edge out of a span bound: far beyond any column (|floor(R/|a|)| < 2^52).
_FAR = 2.0 ** 60
# Sub-sample points per internal band (bounds temporaries, see module docstring). Small enough
# that per-band arrays stay under glibc's mmap threshold and reuse heap pages between bands.
_BAND_POINTS = 1 << 19
# Samples generated per vectorised chunk inside a band.
_CHUNK = 1 << 21
# (triangle, texel) candidates clipped per vectorised chunk (keeps the 27-point paths in cache).
_CLIP_CHUNK = 1 << 10
# Texel fraction below which a triangle is not considered to touch a texel (float64 clipping noise).
_MIN_AREA = 1e-12
_NO_OWNER = np.iinfo(np.int32).max
# Triangle sort key (int64): height class (bit length of max fy - min fy) << 58 | texel row of
# the biased min fy << 31 | biased min fx. Coordinates are biased by 2^30 to make them positive.
_KEY_CLASS = 58
_KEY_ROW = 31
_KEY_OFFSET = 1 << 30
# Triangles per chunk of the preparation passes (keeps their temporaries small).
_PREP_CHUNK = 1 << 13
# Largest output (samples) allocated up front at its upper bound (1.6 GB of address space).
_PREALLOC_MAX = 1 << 25
# Index of the next vertex along a closed path of 3, 9 or 27 points (conservative clipping).
_NEXT = {V: np.roll(np.arange(V), -1) for V in (3, 9, 27)}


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
    """Per-triangle tables of one instance for one lightmap size and sample count.

    Triangles whose snapped UV image has zero area are dropped; the remaining m are stored in
    spatial order (ascending ``key``), not in index order. Per-vertex / per-edge tables are
    (3, m) and C-contiguous, so each row is a contiguous gather source; edge e runs
    v_e -> v_{e+1} and its edge function is E_e(ix, iy) = ea*ix + eb*iy + ec, > 0 inside (tie-rule
    bias included). Exactly one of the float / int edge-table sets is present."""
    tri: np.ndarray        # (m,) int64 original triangle index
    key: np.ndarray        # (m,) int64 ascending: height class, texel row of min fy, min fx
    idx: np.ndarray        # (3, m) int64 vertex indices, reordered so the UV image is positive
    fx: np.ndarray         # (3, m) int32 snapped sub-sample-space x (u * W * S * 256)
    fy: np.ndarray         # (3, m) int32 snapped y
    area2: np.ndarray      # (m,) float64 twice the snapped UV area (> 0, an exact integer)
    geo: np.ndarray        # (m, 3) float32 unit world face normal (zeros if degenerate)
    geo_bad: np.ndarray    # (m,) bool: squared float64 face normal < 1/4 (degenerate world triangle)
    grad: np.ndarray       # (6, m) float64 d(position xyz, normal xyz) / d(sub-sample column)
    srange: np.ndarray     # (2, m) int32 first / last sub-sample row with a point in the bbox
    s_ok: np.ndarray       # (m,) bool: the bbox holds sub-sample points of the map
    trange: np.ndarray     # (4, m) int32 first / last texel row, first / last texel column touched
    t_ok: np.ndarray       # (m,) bool: the bbox overlaps the map's columns
    fields: list           # six (n,) float64 per-vertex fields: position xyz (metres, world), normal xyz
    float_edges: bool      # float64 tables below are exact (every term an integer < 2^52)
    eaf: np.ndarray | None = None    # (3, m) float64 ea
    absa: np.ndarray | None = None   # (3, m) float64 |ea|, 1 where ea == 0
    nebf: np.ndarray | None = None   # (3, m) float64 -eb
    necf: np.ndarray | None = None   # (3, m) float64 -ec
    own: np.ndarray | None = None    # (3, m) bool where the edge owns its points (int64 0/1 on the int path)
    off_lo: np.ndarray | None = None  # (3, m) float64 0 where ea > 0 (bounds the span's start), else -2^60
    off_hi: np.ndarray | None = None  # (3, m) float64 0 where ea < 0 (bounds the span's end), else +2^60
    ea: np.ndarray | None = None     # (3, m) int64 (when the float tables would not be exact)
    eb: np.ndarray | None = None
    ec: np.ndarray | None = None


def _fail(instance, reason: str):
    name = getattr(instance, "name", None)
    raise BakeError(None, f"instance {name!r}", reason)


def _edge_terms(fx, fy):
    """Edge functions of triangles fx, fy (3, c) int64 snapped corners: (ea, eb, ec, own), each
    (3, c) int64. E_e(p) = (Qx-Px)(py-Py) - (Qy-Py)(px-Px) > 0 inside, edge e = P -> Q."""
    nxt = [1, 2, 0]
    dx, dy = fx[nxt] - fx, fy[nxt] - fy
    own = ((dy > 0) | ((dy == 0) & (dx < 0))).astype(np.int64)
    A = -dy
    B = dx
    C = dy * fx - dx * fy
    # sample (ix, iy) sits at fixed (256 ix + 128, 256 iy + 128); the bias makes E >= 0 pass on
    # owned edges and E >= 1 elsewhere, as one strict test "> 0".
    ec = (A + B) * (_SUBPIXEL // 2) + C + own
    return A * _SUBPIXEL, B * _SUBPIXEL, ec, own


def _edge_terms_float(fx, fy, ea, eb, ec, own):
    """:func:`_edge_terms` in float64 for fx, fy (3, c) float64 holding integers, written into
    ea, eb, ec (3, c) float64 and own (3, c) bool; exact when every term is an integer below 2^53."""
    nxt = [1, 2, 0]
    dx, dy = fx[nxt] - fx, fy[nxt] - fy
    np.multiply(dy, -_SUBPIXEL, out=ea)
    np.multiply(dx, _SUBPIXEL, out=eb)
    np.logical_or(dy > 0, (dy == 0) & (dx < 0), out=own)
    C = dy * fx
    C -= dx * fy
    np.subtract(dx, dy, out=ec)                          # A + B
    ec *= _SUBPIXEL // 2
    ec += C
    ec += own


def _prepare(instance, width: int, height: int, S: int) -> _Prepared:
    """Validate ``instance`` and build its :class:`_Prepared` tables. Work runs in chunks of
    ``_PREP_CHUNK`` triangles so that temporaries stay small (fresh pages are expensive); only the
    final tables are allocated at full size."""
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
    if tris.dtype.kind not in "iu":
        tris = tris.astype(np.int64)
    if tris.size and (int(tris.min()) < 0 or int(tris.max()) >= n):
        _fail(instance, f"triangle indices must lie in 0..{n - 1}")
    m = tris.shape[0]
    u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])
    scale_x = float(width) * S * _SUBPIXEL
    scale_y = float(height) * S * _SUBPIXEL

    tri_corner = np.ascontiguousarray(tris.T, dtype=np.int64)    # (3, m) original winding

    # Pass 1 (index order): check the UVs, snap them, find degenerate triangles, sort key.
    key = np.empty(m, np.int64)
    fx_all, fy_all = np.empty((3, m), np.int32), np.empty((3, m), np.int32)
    step = _SUBPIXEL * S
    alive = np.empty(m, bool)
    too_big = False
    big = 0.0                                            # max |snapped coordinate|
    for a in range(0, m, _PREP_CHUNK):
        c = tri_corner[:, a:a + _PREP_CHUNK]
        x, y = np.take(u, c), np.take(v, c)
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            _fail(instance, "lightmap UVs contain NaN or infinity")
        x *= scale_x
        y *= scale_y
        big = max(big, np.abs(x).max(), np.abs(y).max())
        if too_big or big >= _FIXED_LIMIT:
            too_big = True                   # reported once every UV is known to be finite
            continue
        fx, fy = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
        fx_all[:, a:a + _PREP_CHUNK], fy_all[:, a:a + _PREP_CHUNK] = fx, fy
        area2 = (fx[1] - fx[0]) * (fy[2] - fy[0]) - (fy[1] - fy[0]) * (fx[2] - fx[0])
        alive[a:a + _PREP_CHUNK] = area2 != 0           # degenerate UV triangles are skipped
        ymin = np.minimum(np.minimum(fy[0], fy[1]), fy[2])
        h = np.maximum(np.maximum(fy[0], fy[1]), fy[2]) - ymin
        xmin = np.minimum(np.minimum(fx[0], fx[1]), fx[2])
        key[a:a + _PREP_CHUNK] = ((np.frexp(h.astype(np.float64))[1].astype(np.int64) << _KEY_CLASS)
                                  | (((ymin + _KEY_OFFSET) // step) << _KEY_ROW) | (xmin + _KEY_OFFSET))
    if too_big:
        lim = _FIXED_LIMIT / max(scale_x, scale_y)
        _fail(instance, f"lightmap UVs must lie within +-{lim:g} at this lightmap size and sample count")

    # Spatial order: triangles sorted by (height class, texel row of the top, left x), so the
    # triangles of a band of rows are a few contiguous runs of every table, found by binary search
    # (Rasterizer._window), and the pixel-ordered samples of a band visit the tables nearly
    # sequentially (cache-friendly gathers). ``tri`` keeps the original index, which decides
    # overlaps and ties.
    keep = np.nonzero(alive)[0]
    key = key[keep]
    order = np.argsort(key)
    keep, key = keep[order], key[order]
    m = keep.shape[0]
    fxt, fyt = np.take(fx_all, keep, axis=1), np.take(fy_all, keep, axis=1)
    del fx_all, fy_all
    # Edge-function terms are bounded by the largest coordinate M (|d| <= 2M, |C| <= 4M^2): when
    # the bound is below 2^52 every table is exact in float64 and no per-triangle check is needed.
    M = int(np.ceil(big)) + 1
    WS, HS = width * S, height * S
    exact_all = 512 * M * (WS + HS + 3) + 4 * M * M + 3 < _EXACT_FLOAT

    # Pass 2 (spatial order): every table, written chunk by chunk.
    def table(rows, dtype):
        return np.empty((rows, m), dtype)
    idx = table(3, np.int64)
    area2t, geo, geo_bad = np.empty(m), np.empty((m, 3), np.float32), np.empty(m, bool)
    grad, srange, s_ok = table(6, np.float64), table(2, np.int32), np.empty(m, bool)
    trange, t_ok = table(4, np.int32), np.empty(m, bool)
    eaf, absa, nebf, necf, off_lo, off_hi = (table(3, np.float64) for _ in range(6))
    own_t = table(3, bool)
    fields = [np.ascontiguousarray(a[:, c], dtype=np.float64) for a in (pos, nrm) for c in range(3)]
    pc = fields[:3]
    half = _SUBPIXEL // 2
    exact = True
    for a in range(0, m, _PREP_CHUNK):
        sl = slice(a, a + _PREP_CHUNK)
        corner = np.take(tri_corner, keep[sl], axis=1)
        fx, fy = fxt[:, sl].astype(np.int64), fyt[:, sl].astype(np.int64)
        area2 = (fx[1] - fx[0]) * (fy[2] - fy[0]) - (fy[1] - fy[0]) * (fx[2] - fx[0])
        ix = corner
        neg = area2 < 0                                  # mirrored UV image: swap v1, v2
        if neg.any():
            ix, fx, fy = (np.stack([arr[0], np.where(neg, arr[2], arr[1]), np.where(neg, arr[1], arr[2])])
                          for arr in (corner, fx, fy))
        a2 = np.abs(area2).astype(np.float64)
        if neg.any():
            fxt[:, sl], fyt[:, sl] = fx, fy
        idx[:, sl], area2t[sl] = ix, a2
        if exact_all:   # every term below 2^52: compute the float tables directly
            ea, eb, ec = eaf[:, sl], nebf[:, sl], necf[:, sl]
            _edge_terms_float(fx.astype(np.float64), fy.astype(np.float64), ea, eb, ec, own_t[:, sl])
            np.negative(eb, out=eb)
            np.negative(ec, out=ec)
        else:
            ea, eb, ec, own = _edge_terms(fx, fy)
            bound = np.abs(ea) * (WS + 1) + np.abs(eb) * (HS + 1) + np.abs(ec) + 2
            exact = exact and bool(bound.max() < _EXACT_FLOAT)
            eaf[:, sl], nebf[:, sl], necf[:, sl], own_t[:, sl] = ea, -eb, -ec, own
        np.add(np.abs(ea), ea == 0, out=absa[:, sl], casting="unsafe")
        np.multiply(ea <= 0, -_FAR, out=off_lo[:, sl])
        np.multiply(ea >= 0, _FAR, out=off_hi[:, sl])

        # Face normal from the world triangle in its original (CCW = front) winding; the same
        # operations as np.cross and np.linalg.norm, one component at a time.
        w = [[np.take(p, corner[j], mode="clip") for p in pc] for j in range(3)]
        d1 = [w[1][c] - w[0][c] for c in range(3)]
        d2 = [w[2][c] - w[0][c] for c in range(3)]
        g = [d1[1] * d2[2] - d1[2] * d2[1], d1[2] * d2[0] - d1[0] * d2[2], d1[0] * d2[1] - d1[1] * d2[0]]
        gl = g[0] * g[0]
        gl += g[1] * g[1]
        gl += g[2] * g[2]
        np.sqrt(gl, out=gl)
        ok = gl > 0
        gl[~ok] = 1.0
        g = [np.where(ok, gc / gl, 0.0) for gc in g]
        for c in range(3):
            geo[sl, c] = g[c]
        geo_bad[sl] = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]) < 0.25

        # Interpolation gradient per field: alpha_v = ea / area2 of the edge opposite v.
        alpha = [ea[(k + 1) % 3] / a2 for k in range(3)]
        tmp = np.empty(a2.shape[0])
        for f, src in enumerate(fields):
            gf = grad[f, sl]
            np.multiply(alpha[0], np.take(src, ix[0], out=tmp, mode="clip"), out=gf)
            gf += np.multiply(alpha[1], np.take(src, ix[1], out=tmp, mode="clip"), out=tmp)
            gf += np.multiply(alpha[2], np.take(src, ix[2], out=tmp, mode="clip"), out=tmp)

        # Ranges: sub-sample rows/cols with a point inside the bbox, texel rows/cols touched.
        xmin = np.minimum(np.minimum(fx[0], fx[1]), fx[2])
        xmax = np.maximum(np.maximum(fx[0], fx[1]), fx[2])
        ymin = np.minimum(np.minimum(fy[0], fy[1]), fy[2])
        ymax = np.maximum(np.maximum(fy[0], fy[1]), fy[2])
        s_iy0 = -((half - ymin) // _SUBPIXEL)           # ceil((ymin - 128) / 256)
        s_iy1 = (ymax - half) // _SUBPIXEL
        s_ix0 = -((half - xmin) // _SUBPIXEL)
        s_ix1 = (xmax - half) // _SUBPIXEL
        # A horizontal edge (ea == 0) only passes rows with eb*iy + ec > 0: a row range, applied
        # here once instead of per (triangle, row) pair.
        for e in range(3):
            flat = np.nonzero(ea[e] == 0)[0]
            if flat.size:
                if exact_all:   # float tables hold -eb, -ec exactly; floor of the quotient is exact
                    b, c = -nebf[e, sl][flat], -necf[e, sl][flat]
                    q = np.floor(-c / np.abs(b)).astype(np.int64)
                else:
                    b, c = eb[e][flat], ec[e][flat]
                    q = (-c) // np.abs(b)
                up = b > 0
                s_iy0[flat] = np.where(up, np.maximum(s_iy0[flat], q + 1), s_iy0[flat])
                s_iy1[flat] = np.where(up, s_iy1[flat], np.minimum(s_iy1[flat], -q - 1))
        srange[0, sl], srange[1, sl] = s_iy0, s_iy1
        s_ok[sl] = (s_ix1 >= 0) & (s_ix0 <= WS - 1) & (s_ix0 <= s_ix1) & (s_iy0 <= s_iy1)
        t_c0, t_c1 = xmin // step, -((-xmax) // step) - 1
        trange[0, sl] = ymin // step                     # texel rows whose strip the bbox overlaps
        trange[1, sl] = -((-ymax) // step) - 1
        trange[2, sl], trange[3, sl] = t_c0, t_c1
        t_ok[sl] = (t_c1 >= 0) & (t_c0 <= width - 1)

    prep = _Prepared(keep.astype(np.int64), key, idx, fxt, fyt, area2t, geo, geo_bad, grad,
                     srange, s_ok, trange, t_ok, fields, exact)
    if exact:
        prep.eaf, prep.absa, prep.nebf, prep.necf, prep.own = eaf, absa, nebf, necf, own_t
        prep.off_lo, prep.off_hi = off_lo, off_hi
    else:   # huge maps: exact int64 edge tables instead (pass 3)
        del eaf, absa, nebf, necf, own_t, off_lo, off_hi
        prep.ea, prep.eb, prep.ec, prep.own = (table(3, np.int64) for _ in range(4))
        for a in range(0, m, _PREP_CHUNK):
            sl = slice(a, a + _PREP_CHUNK)
            terms = _edge_terms(fxt[:, sl].astype(np.int64), fyt[:, sl].astype(np.int64))
            for dst, src in zip((prep.ea, prep.eb, prep.ec, prep.own), terms):
                dst[:, sl] = src
    return prep


# --------------------------------------------------------------------------------------------
# public entry point


class Rasterizer:
    """One instance prepared for a ``height`` x ``width`` lightmap with ``samples`` x ``samples``
    sub-samples per texel: the per-triangle setup (snapping, edge functions, face normals,
    interpolation gradients, ranges) is done once, and :meth:`rows` rasterises any band of texel
    rows from it. The bake walks a lightmap band by band, so preparing per band would redo this
    work hundreds of times. Scratch buffers are reused from band to band, so one Rasterizer must
    not serve two threads at once."""

    def __init__(self, instance, width: int, height: int, samples: int = 1):
        width, height, S = int(width), int(height), int(samples)
        if not (1 <= width <= 32768 and 1 <= height <= 32768 and width * height < 2**31):
            raise BakeError(None, "lightmap size",
                            f"must be in 1..32768 texels with fewer than 2^31 texels, got {width} x {height}")
        if not (1 <= S <= 16):
            raise BakeError(None, "--samples", f"must be in 1..16, got {S}")
        self.width, self.height, self.samples = width, height, S
        self.prep = prep = _prepare(instance, width, height, S)
        cls = prep.key >> _KEY_CLASS                     # height classes present (key is sorted)
        self._classes = cls[np.r_[True, cls[1:] != cls[:-1]]] if cls.size else cls
        self._maps = (0, None, None)
        self._scratch = {}

    def _buffer(self, name: str, shape: tuple, dtype) -> np.ndarray:
        """Scratch array of ``shape`` kept between bands (a view of a cached one at least as big):
        the same pages serve every band instead of fresh ones faulted in for each."""
        size = int(np.prod(shape))
        buf = self._scratch.get(name)
        if buf is None or buf.size < size:
            buf = self._scratch[name] = np.empty(size, dtype)
        return buf[:size].reshape(shape)

    # ---- per-band lookup maps ----

    def _band_maps(self, npts: int):
        """(ix, key) maps for a band of ``npts`` sub-sample points in pixel-major layout
        (band row, col, b, a): ix (npts,) float32 sub-sample column of each point; key (npts,)
        int32 pixel-major position of sub-row-major point iyl * W*S + ix (None for S = 1, where the
        two layouts agree). Cached; a longer map serves shorter bands as a prefix."""
        if self._maps[0] < npts:
            W, S = self.width, self.samples
            row = W * S * S
            nb = -(-npts // row)
            col = np.arange(W, dtype=np.int32)[:, None, None]
            a = np.arange(S, dtype=np.int32)
            ix_row = np.broadcast_to(col * S + a, (W, S, S)).astype(np.float32).ravel()   # (col, b, a)
            ixmap = np.tile(ix_row, nb)
            keymap = None
            if S > 1:   # one texel row in sub-row-major order (b, col, a), then every row
                key_row = (np.arange(S, dtype=np.int32)[:, None, None] * S + col[None, :, :, 0] * (S * S)
                           + a).ravel()
                keymap = (np.arange(nb, dtype=np.int32)[:, None] * row + key_row).ravel()
            self._maps = (nb * row, ixmap, keymap)
        return self._maps[1], self._maps[2]

    def rows(self, r0: int, r1: int) -> Texels:
        """Samples of texel rows r0..r1-1: exactly the full raster's samples restricted to those
        rows (same order, same values); pixel indices refer to the full lightmap."""
        width, height, S = self.width, self.height, self.samples
        r0, r1 = int(r0), int(r1)
        if not (0 <= r0 <= r1 <= height):
            raise ValueError(f"rows {(r0, r1)} must satisfy 0 <= r0 <= r1 <= {height}")
        band_rows = max(1, _BAND_POINTS // (width * S * S))
        # Output columns are allocated once at an upper bound (S^2 samples per texel: a texel
        # holds point samples or one conservative sample) and filled band by band: np.empty only
        # reserves address space, so just the pages written become resident and no concatenation
        # copies the result a second time (fresh pages are expensive). Past _PREALLOC_MAX samples
        # the bound would be wasteful address space, so bands are concatenated instead.
        cap = (r1 - r0) * width * S * S
        prealloc = cap <= _PREALLOC_MAX
        cols = _alloc(cap) if prealloc else None
        parts = []
        k = 0

        def sink(n):
            nonlocal k
            if prealloc:
                k += n
                return [c[k - n:k] for c in cols]
            parts.append(_alloc(n))
            return parts[-1]

        overlap = 0
        for b0 in range(r0, r1, band_rows):
            overlap += self._band(b0, min(r1, b0 + band_rows), sink)
        if prealloc:
            cols = [c[:k] for c in cols]
        else:
            empty = _alloc(0)
            cols = [np.concatenate([p[i] for p in parts] + [empty[i]]) for i in range(6)]
        return Texels(width, height, *cols, overlap_samples=int(overlap))

    # ---- one band of texel rows ----

    def _band(self, b0: int, b1: int, sink) -> int:
        """Rasterise texel rows b0..b1-1 into ``sink(k)`` (which returns the six output columns,
        length k, to fill); returns the band's overlapped point count."""
        width, S, prep = self.width, self.samples, self.prep
        SS = S * S
        nb = b1 - b0
        npts = nb * width * SS
        iy_lo = b0 * S
        ixmap, keymap = self._band_maps(npts)

        # ---- point samples: exact scanline spans per (triangle, sub-sample row) pair ----
        # The owner image (pixel-major: band row, col, b, a) stores the id of the pair covering
        # each point; a point covered twice is resolved below by original triangle index.
        pt, start, ns, lo, betas = self._pairs(iy_lo, b1 * S - 1)
        owner = self._buffer("owner", (npts,), np.int32)
        owner.fill(_NO_OWNER)
        n_hits = 0
        for c0, c1 in _chunks(ns, _CHUNK):
            pid, key = _span_keys(ns, start, c0, c1, keymap)
            np.minimum.at(owner, key, pid)
            n_hits += key.shape[0]
        taken = np.not_equal(owner, _NO_OWNER, out=self._buffer("taken", (npts,), bool))
        overlap = 0
        if n_hits > np.count_nonzero(taken):
            # Some point was hit twice (overlapping charts): pairs are in spatial order, so redo
            # ownership with the original triangle index as priority, and count overlaps exactly.
            prio = (prep.tri[pt] << 32) | np.arange(pt.shape[0], dtype=np.int64)
            best = np.full(npts, np.iinfo(np.int64).max)
            count = np.zeros(npts, dtype=np.int32)
            for c0, c1 in _chunks(ns, _CHUNK):
                pid, key = _span_keys(ns, start, c0, c1, keymap)
                np.minimum.at(best, key, prio[pid])
                count += np.bincount(key, minlength=npts).astype(np.int32)
            overlap = int(np.count_nonzero(count >= 2))
            owner = np.where(taken, best & 0xFFFFFFFF, _NO_OWNER).astype(np.int32)
            del count, best
        free = ~_any_per_texel(taken, SS).reshape(nb, width)

        # ---- conservative samples for touched texels without any point sample ----
        sel = self._select_texel_rows(b0, b1) if free.any() else np.zeros(0, np.int64)
        c_tri, c_pixel, c_lam, c_weight = _conservative(prep, width, S, b0, b1, free, sel, *prep.trange)
        P, C = pt.shape[0], c_tri.shape[0]
        if P + C == 0:
            return overlap
        if C:   # a conservative texel holds no point sample: its sample takes sub-sample slot 0
            slot = (c_pixel - b0 * width) * SS
            owner[slot] = np.arange(P, P + C, dtype=np.int32)
            taken[slot] = True
        flat = np.flatnonzero(taken)
        gid = owner[flat].astype(np.int64)
        del owner, taken

        # ---- per-entry tables (P point pairs, then C conservative samples) ----
        # A sample's fields are B + G * x with x its column offset from the entry's span start;
        # conservative entries use G = -0.0 and a start of 0, so B + (-0.0 * x) is B exactly.
        T = P + C
        Bt = np.empty((6, T))
        Gt = np.empty((6, T))
        start_t = np.empty(T)
        tri_t = np.empty(T, np.int32)
        geo_t = np.empty((T, 3), np.float32)
        w_t = np.empty(T, np.float32)
        bad_t = np.empty(T, bool)
        if P:
            self._pair_fields(pt, betas, Bt[:, :P])
            for f in range(6):
                np.take(prep.grad[f], pt, out=Gt[f, :P], mode="clip")
            start_t[:P] = lo
            tri_t[:P] = prep.tri[pt]
            np.take(prep.geo, pt, axis=0, out=geo_t[:P], mode="clip")
            w_t[:P] = np.float32(1.0 / SS)
            bad_t[:P] = prep.geo_bad[pt]
        if C:
            i = [prep.idx[j][c_tri] for j in range(3)]
            lam = [np.ascontiguousarray(c_lam[:, j]) for j in range(3)]
            for f, src in enumerate(prep.fields):
                Bt[f, P:] = src[i[0]] * lam[0] + src[i[1]] * lam[1] + src[i[2]] * lam[2]
            Gt[:, P:] = -0.0
            start_t[P:] = 0.0
            tri_t[P:] = prep.tri[c_tri]
            geo_t[P:] = prep.geo[c_tri]
            w_t[P:] = c_weight
            bad_t[P:] = prep.geo_bad[c_tri]

        # ---- per-sample fields, written straight into the output ----
        k = flat.shape[0]
        out_p, out_n, out_g, out_pix, out_w, out_tri = sink(k)
        work = self._buffer("work", (5, k), np.float64)
        x, tmp, vals = work[0], work[1], work[2:]
        np.take(start_t, gid, out=x, mode="clip")
        np.subtract(ixmap[flat], x, out=x)                  # float64, exact small integers
        for f in range(6):
            v = tmp if f < 3 else vals[f - 3]
            np.take(Gt[f], gid, out=v, mode="clip")
            v *= x
            v += np.take(Bt[f], gid, mode="clip")
            if f < 3:
                out_p[:, f] = v
        nl = np.multiply(vals[0], vals[0], out=x)
        nl += np.multiply(vals[1], vals[1], out=tmp)
        nl += np.multiply(vals[2], vals[2], out=tmp)
        np.sqrt(nl, out=nl)
        n_ok = nl > 1e-12
        nl[~n_ok] = 1.0
        inv = np.divide(1.0, nl, out=nl)
        for c in range(3):
            vals[c] *= inv
            out_n[:, c] = vals[c]
        del vals, tmp, x, work
        np.take(geo_t, gid, axis=0, out=out_g, mode="clip")
        # Opposite vertex normals can cancel: use the face normal there; a zero-area world triangle
        # has no face normal: use the shading normal.
        if not n_ok.all():
            out_n[~n_ok] = out_g[~n_ok]
        if bad_t.any():
            g_bad = bad_t[gid]
            out_g[g_bad] = out_n[g_bad]
        if SS > 1:
            flat //= SS
        flat += b0 * width
        out_pix[:] = flat
        np.take(w_t, gid, out=out_w, mode="clip")
        np.take(tri_t, gid, out=out_tri, mode="clip")
        return overlap

    def _window(self, lo: int, hi: int) -> np.ndarray:
        """Prepared triangles (ascending) whose min fy lies in the texel rows of [lo - 2^c, hi] for
        their height class c (max fy - min fy < 2^c): a superset of those whose fixed-point y
        extent meets [lo, hi], found by binary search in the sorted keys instead of a scan."""
        c = self._classes
        step = _SUBPIXEL * self.samples
        base = c << _KEY_CLASS
        r0 = np.maximum(lo - (1 << c) + _KEY_OFFSET, 0) // step
        r1 = max(hi + _KEY_OFFSET, -1) // step
        a = np.searchsorted(self.prep.key, base | (r0 << _KEY_ROW))
        b = np.searchsorted(self.prep.key, base | ((r1 + 1) << _KEY_ROW))
        n = np.maximum(b - a, 0)
        idx = np.arange(int(n.sum()), dtype=np.int64)
        idx += np.repeat(a - (np.cumsum(n) - n), n)
        return idx

    def _select(self, iy_lo: int, iy_hi: int) -> np.ndarray:
        """Prepared triangles (ascending) with a sub-sample row in iy_lo..iy_hi inside their bbox."""
        (s_iy0, s_iy1), s_ok = self.prep.srange, self.prep.s_ok
        half = _SUBPIXEL // 2
        cand = self._window(iy_lo * _SUBPIXEL + half, iy_hi * _SUBPIXEL + half)
        return cand[s_ok[cand] & (s_iy1[cand] >= iy_lo) & (s_iy0[cand] <= iy_hi)]

    def _select_texel_rows(self, b0: int, b1: int) -> np.ndarray:
        """Prepared triangles (ascending) whose bbox overlaps the strip of texel rows b0..b1-1."""
        t_r0, t_r1, t_ok = self.prep.trange[0], self.prep.trange[1], self.prep.t_ok
        step = _SUBPIXEL * self.samples
        cand = self._window(b0 * step + 1, b1 * step - 1)
        return cand[t_ok[cand] & (t_r1[cand] >= b0) & (t_r0[cand] <= b1 - 1)]

    def _pairs(self, iy_lo: int, iy_hi: int):
        """Live (triangle, sub-sample row) pairs of sub-rows iy_lo..iy_hi, in spatial order.

        Returns pt (P,) int64 prepared triangle, start (P,) int64 first point of the span in the
        band's sub-row-major layout ((iy - iy_lo) * W*S + column), ns (P,) int64 span length
        (> 0), lo (P,) float64 first column of the span, betas: 3 arrays (P,) float64,
        barycentric of vertex v at the span start (exact edge function / twice the area)."""
        prep = self.prep
        s_iy0, s_iy1 = prep.srange
        sel = self._select(iy_lo, iy_hi)
        ya = np.maximum(s_iy0[sel], iy_lo)
        cnt = np.minimum(s_iy1[sel], iy_hi) - ya + 1
        pt = np.repeat(sel, cnt)
        n = pt.shape[0]
        # sub-sample row of each pair, relative to iy_lo, as float64 (exact)
        iyl = np.arange(n, dtype=np.float64)
        iyl += np.repeat((ya - iy_lo) - (np.cumsum(cnt) - cnt), cnt)
        WS = self.width * self.samples
        if prep.float_edges:
            # All terms are integers below 2^53: products, sums and floor(R / |a|) are exact.
            iyf = iyl + iy_lo
            lo = np.zeros(n)
            hi = np.full(n, WS - 1.0)
            R = []
            c = np.empty(n)
            t = np.empty(n)
            for e in range(3):
                # a*ix > R: ix >= floor(R/a) + 1 where a > 0, ix <= -floor(R/|a|) - 1 where a < 0;
                # the offsets (0 or -+2^60) pick the bound each edge contributes to.
                r = np.take(prep.nebf[e], pt, mode="clip")
                r *= iyf
                r += np.take(prep.necf[e], pt, mode="clip")     # R = -(eb*iy + ec)
                np.divide(r, np.take(prep.absa[e], pt, out=c, mode="clip"), out=c)
                np.floor(c, out=c)
                c += 1.0
                np.maximum(lo, np.add(c, np.take(prep.off_lo[e], pt, out=t, mode="clip"), out=t), out=lo)
                np.minimum(hi, np.subtract(np.take(prep.off_hi[e], pt, out=t, mode="clip"), c, out=t), out=hi)
                R.append(r)
            live = np.nonzero(lo <= hi)[0]
            pt, iyl, lo = pt[live], iyl[live], lo[live]
            ns = hi[live]
            ns -= lo
            ns += 1.0
            a2 = np.take(prep.area2, pt, mode="clip")
            betas = [None] * 3
            for e in range(3):                               # edge e is opposite vertex (e+2)%3
                E = np.take(prep.eaf[e], pt, mode="clip")
                E *= lo
                E -= R[e][live]
                E -= np.take(prep.own[e], pt, mode="clip")   # ea*lo + eb*iy + ec - own
                E /= a2
                betas[(e + 2) % 3] = E
            iyl *= WS
            iyl += lo
            return pt, iyl.astype(np.int64), ns.astype(np.int64), lo, betas
        piy = iyl.astype(np.int64) + iy_lo
        lo = np.zeros(n, dtype=np.int64)
        hi = np.full(n, WS - 1, dtype=np.int64)
        for e in range(3):
            a = prep.ea[e][pt]
            R = -(prep.eb[e][pt] * piy + prep.ec[e][pt])
            q = R // np.where(a == 0, 1, np.abs(a))
            lo = np.where(a > 0, np.maximum(lo, q + 1), lo)
            hi = np.where(a < 0, np.minimum(hi, -q - 1), hi)
        live = np.nonzero(lo <= hi)[0]
        pt, piy, lo, hi = pt[live], piy[live], lo[live], hi[live]
        a2 = prep.area2[pt]
        betas = [None] * 3
        for e in range(3):
            betas[(e + 2) % 3] = (prep.ea[e][pt] * lo + prep.eb[e][pt] * piy
                                  + (prep.ec[e][pt] - prep.own[e][pt])) / a2
        return pt, (piy - iy_lo) * WS + lo, hi - lo + 1, lo.astype(np.float64), betas

    def _pair_fields(self, pt, betas, out):
        """Value of the six fields at each span start: out (6, P) float64 = sum_v beta_v f(v)."""
        verts = [np.take(self.prep.idx[v], pt, mode="clip") for v in range(3)]
        tmp = np.empty(pt.shape[0])
        for f, src in enumerate(self.prep.fields):
            o = out[f]
            np.take(src, verts[0], out=o, mode="clip")
            o *= betas[0]
            np.take(src, verts[1], out=tmp, mode="clip")
            tmp *= betas[1]
            o += tmp
            np.take(src, verts[2], out=tmp, mode="clip")
            tmp *= betas[2]
            o += tmp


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
# helpers


def _alloc(k: int) -> list:
    """Empty Texels columns for k samples: positions, normals, geo normals (k, 3) float32,
    pixel (k,) int32, weight (k,) float32, triangle (k,) int32, each C-contiguous. They share one
    48-byte-per-sample block: a single allocation that the allocator recycles from one band to
    the next instead of six that it may return to the system and fault in again."""
    block = np.empty(48 * k, np.uint8)
    cols = []
    for i, (dtype, shape) in enumerate(((np.float32, (k, 3)),) * 3 + ((np.int32, (k,)), (np.float32, (k,)),
                                                                        (np.int32, (k,)))):
        at = 12 * k * min(i, 3) + 4 * k * max(i - 3, 0)
        cols.append(block[at:at + 4 * int(np.prod(shape))].view(dtype).reshape(shape))
    return cols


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


def _any_per_texel(taken, SS):
    """taken (npts,) bool in pixel-major layout -> (npts / SS,) bool: texel holds a taken point."""
    t = taken.reshape(-1, SS)
    if SS == 1:
        return t[:, 0]
    if SS in (2, 4, 8):                                  # the SS bytes of a texel as one word
        return t.view(np.dtype(f"u{SS}"))[:, 0] != 0
    acc = t[:, 0].copy()
    for j in range(1, SS):
        acc |= t[:, j]
    return acc


def _span_keys(ns, start, c0, c1, keymap):
    """Pair id (int32) and pixel-major owner-image key (int64) of every point of pairs c0..c1-1;
    start (P,) int64 is each span's first point in the sub-row-major layout, keymap maps that
    layout to the pixel-major one (None when they agree)."""
    cnt = ns[c0:c1]
    csum = np.cumsum(cnt)
    key = np.arange(int(csum[-1]), dtype=np.int64)
    key += np.repeat(start[c0:c1] - (csum - cnt), cnt)
    if keymap is not None:
        key = keymap[key].astype(np.int64)
    return np.repeat(np.arange(c0, c1, dtype=np.int32), cnt), key


# --------------------------------------------------------------------------------------------
# conservative samples


def _conservative(prep, width, S, b0, b1, free, sel, t_r0, t_r1, t_c0, t_c1):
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
    pt, local = _expand(rb - ra + 1)
    ptri = sel[pt]
    prow = ra[pt] + local
    flat_cum = cum.ravel()
    keep = np.nonzero(flat_cum[prow * W1 + cb[pt] + 1] - flat_cum[prow * W1 + ca[pt]] > 0)[0]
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
    for k0, k1 in _chunks(n, _CLIP_CHUNK):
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
    nxt = _NEXT[3]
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
    nxt = _NEXT[V]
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
    nxt = _NEXT[x.shape[0]]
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

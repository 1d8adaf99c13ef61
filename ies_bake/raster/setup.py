"""Per-triangle setup: snapping, exact edge functions, interpolation gradients, ranges."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BakeError
from ..scene.geometry import face_normals

# Fixed-point resolution: 2^8 steps per sub-sample spacing. Points on shared edges are resolved
# exactly because every edge function is an exact integer combination of snapped coordinates.
SUBPIXEL_BITS = 8
SUBPIXEL = 1 << SUBPIXEL_BITS
# Snapped coordinates must stay below 2^29 in magnitude so that edge functions (< 2^61) fit int64.
FIXED_LIMIT = 1 << 29
# Edge-function terms below this bound are integers that float64 holds exactly, so spans and
# barycentrics can be computed in float64 (faster than int64 division) with identical results.
EXACT_FLOAT = 2.0 ** 52
# Offset that takes an edge out of a span bound: far beyond any column (|floor(R/|a|)| < 2^52).
FAR = 2.0 ** 60
# Sub-sample points per internal band (bounds temporaries, see module docstring). Small enough
# that per-band arrays stay under glibc's mmap threshold and reuse heap pages between bands.
BAND_POINTS = 1 << 19
# Samples generated per vectorised chunk inside a band.
CHUNK = 1 << 21
# (triangle, texel) candidates clipped per vectorised chunk (keeps the 27-point paths in cache).
CLIP_CHUNK = 1 << 10
# Texel fraction below which a triangle is not considered to touch a texel (float64 clipping noise).
MIN_AREA = 1e-12
NO_OWNER = np.iinfo(np.int32).max
# Triangle sort key (int64): height class (bit length of max fy - min fy) << 58 | texel row of
# the biased min fy << 31 | biased min fx. Coordinates are biased by 2^30 to make them positive.
KEY_CLASS = 58
KEY_ROW = 31
KEY_OFFSET = 1 << 30
# Triangles per chunk of the preparation passes (keeps their temporaries small).
PREP_CHUNK = 1 << 13
# Largest output (samples) allocated up front at its upper bound (1.6 GB of address space).
PREALLOC_MAX = 1 << 25
# Index of the next vertex along a closed path of 3, 9 or 27 points (conservative clipping).
NEXT = {V: np.roll(np.arange(V), -1) for V in (3, 9, 27)}

# --------------------------------------------------------------------------------------------
# preparation


@dataclass
class Prepared:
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
    ec = (A + B) * (SUBPIXEL // 2) + C + own
    return A * SUBPIXEL, B * SUBPIXEL, ec, own


def _edge_terms_float(fx, fy, ea, eb, ec, own):
    """:func:`_edge_terms` in float64 for fx, fy (3, c) float64 holding integers, written into
    ea, eb, ec (3, c) float64 and own (3, c) bool; exact when every term is an integer below 2^53."""
    nxt = [1, 2, 0]
    dx, dy = fx[nxt] - fx, fy[nxt] - fy
    np.multiply(dy, -SUBPIXEL, out=ea)
    np.multiply(dx, SUBPIXEL, out=eb)
    np.logical_or(dy > 0, (dy == 0) & (dx < 0), out=own)
    C = dy * fx
    C -= dx * fy
    np.subtract(dx, dy, out=ec)                          # A + B
    ec *= SUBPIXEL // 2
    ec += C
    ec += own


def prepare(instance, width: int, height: int, S: int) -> Prepared:
    """Validate ``instance`` and build its :class:`Prepared` tables. Work runs in chunks of
    ``PREP_CHUNK`` triangles so that temporaries stay small (fresh pages are expensive); only the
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
    scale_x = float(width) * S * SUBPIXEL
    scale_y = float(height) * S * SUBPIXEL

    tri_corner = np.ascontiguousarray(tris.T, dtype=np.int64)    # (3, m) original winding

    # Pass 1 (index order): check the UVs, snap them, find degenerate triangles, sort key.
    key = np.empty(m, np.int64)
    fx_all, fy_all = np.empty((3, m), np.int32), np.empty((3, m), np.int32)
    step = SUBPIXEL * S
    alive = np.empty(m, bool)
    too_big = False
    big = 0.0                                            # max |snapped coordinate|
    for a in range(0, m, PREP_CHUNK):
        c = tri_corner[:, a:a + PREP_CHUNK]
        x, y = np.take(u, c), np.take(v, c)
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            _fail(instance, "lightmap UVs contain NaN or infinity")
        x *= scale_x
        y *= scale_y
        big = max(big, np.abs(x).max(), np.abs(y).max())
        if too_big or big >= FIXED_LIMIT:
            too_big = True                   # reported once every UV is known to be finite
            continue
        fx, fy = np.rint(x).astype(np.int64), np.rint(y).astype(np.int64)
        fx_all[:, a:a + PREP_CHUNK], fy_all[:, a:a + PREP_CHUNK] = fx, fy
        area2 = (fx[1] - fx[0]) * (fy[2] - fy[0]) - (fy[1] - fy[0]) * (fx[2] - fx[0])
        alive[a:a + PREP_CHUNK] = area2 != 0           # degenerate UV triangles are skipped
        ymin = np.minimum(np.minimum(fy[0], fy[1]), fy[2])
        h = np.maximum(np.maximum(fy[0], fy[1]), fy[2]) - ymin
        xmin = np.minimum(np.minimum(fx[0], fx[1]), fx[2])
        key[a:a + PREP_CHUNK] = ((np.frexp(h.astype(np.float64))[1].astype(np.int64) << KEY_CLASS)
                                  | (((ymin + KEY_OFFSET) // step) << KEY_ROW) | (xmin + KEY_OFFSET))
    if too_big:
        lim = FIXED_LIMIT / max(scale_x, scale_y)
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
    exact_all = 512 * M * (WS + HS + 3) + 4 * M * M + 3 < EXACT_FLOAT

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
    half = SUBPIXEL // 2
    exact = True
    for a in range(0, m, PREP_CHUNK):
        sl = slice(a, a + PREP_CHUNK)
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
            exact = exact and bool(bound.max() < EXACT_FLOAT)
            eaf[:, sl], nebf[:, sl], necf[:, sl], own_t[:, sl] = ea, -eb, -ec, own
        np.add(np.abs(ea), ea == 0, out=absa[:, sl], casting="unsafe")
        np.multiply(ea <= 0, -FAR, out=off_lo[:, sl])
        np.multiply(ea >= 0, FAR, out=off_hi[:, sl])

        # Face normal from the world triangle in its original (CCW = front) winding: the one rule
        # visibility uses too (scene.geometry.face_normals)
        g = face_normals(pos, corner.T)
        geo[sl] = g
        geo_bad[sl] = (g[:, 0] * g[:, 0] + g[:, 1] * g[:, 1] + g[:, 2] * g[:, 2]) < 0.25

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
        s_iy0 = -((half - ymin) // SUBPIXEL)           # ceil((ymin - 128) / 256)
        s_iy1 = (ymax - half) // SUBPIXEL
        s_ix0 = -((half - xmin) // SUBPIXEL)
        s_ix1 = (xmax - half) // SUBPIXEL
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

    prep = Prepared(keep.astype(np.int64), key, idx, fxt, fyt, area2t, geo, geo_bad, grad,
                     srange, s_ok, trange, t_ok, fields, exact)
    if exact:
        prep.eaf, prep.absa, prep.nebf, prep.necf, prep.own = eaf, absa, nebf, necf, own_t
        prep.off_lo, prep.off_hi = off_lo, off_hi
    else:   # huge maps: exact int64 edge tables instead (pass 3)
        del eaf, absa, nebf, necf, own_t, off_lo, off_hi
        prep.ea, prep.eb, prep.ec, prep.own = (table(3, np.int64) for _ in range(4))
        for a in range(0, m, PREP_CHUNK):
            sl = slice(a, a + PREP_CHUNK)
            terms = _edge_terms(fxt[:, sl].astype(np.int64), fyt[:, sl].astype(np.int64))
            for dst, src in zip((prep.ea, prep.eb, prep.ec, prep.own), terms):
                dst[:, sl] = src
    return prep


def expand_counts(counts: np.ndarray):
    """For counts (n,) int64: (owner index per item, running index within its owner)."""
    counts = np.maximum(counts, 0)
    total = int(counts.sum())
    owner = np.repeat(np.arange(counts.shape[0]), counts)
    starts = np.cumsum(counts) - counts
    local = np.arange(total, dtype=np.int64) - starts[owner]
    return owner, local


def chunk_ranges(counts: np.ndarray, limit: int):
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

"""The :class:`Rasterizer`: point samples by exact spans, band by band."""
from __future__ import annotations

import numpy as np

from ..errors import BakeError
from .conservative import conservative_samples
from .setup import (
    BAND_POINTS,
    CHUNK,
    KEY_CLASS,
    KEY_OFFSET,
    KEY_ROW,
    NO_OWNER,
    PREALLOC_MAX,
    SUBPIXEL,
    chunk_ranges,
    prepare,
)
from .texels import Texels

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
        self.prep = prep = prepare(instance, width, height, S)
        cls = prep.key >> KEY_CLASS                     # height classes present (key is sorted)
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
        band_rows = max(1, BAND_POINTS // (width * S * S))
        # Output columns are allocated once at an upper bound (S^2 samples per texel: a texel
        # holds point samples or one conservative sample) and filled band by band: np.empty only
        # reserves address space, so just the pages written become resident and no concatenation
        # copies the result a second time (fresh pages are expensive). Past PREALLOC_MAX samples
        # the bound would be wasteful address space, so bands are concatenated instead.
        cap = (r1 - r0) * width * S * S
        prealloc = cap <= PREALLOC_MAX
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
        owner.fill(NO_OWNER)
        n_hits = 0
        for c0, c1 in chunk_ranges(ns, CHUNK):
            pid, key = _span_keys(ns, start, c0, c1, keymap)
            np.minimum.at(owner, key, pid)
            n_hits += key.shape[0]
        taken = np.not_equal(owner, NO_OWNER, out=self._buffer("taken", (npts,), bool))
        overlap = 0
        if n_hits > np.count_nonzero(taken):
            # Some point was hit twice (overlapping charts): pairs are in spatial order, so redo
            # ownership with the original triangle index as priority, and count overlaps exactly.
            prio = (prep.tri[pt] << 32) | np.arange(pt.shape[0], dtype=np.int64)
            best = np.full(npts, np.iinfo(np.int64).max)
            count = np.zeros(npts, dtype=np.int32)
            for c0, c1 in chunk_ranges(ns, CHUNK):
                pid, key = _span_keys(ns, start, c0, c1, keymap)
                np.minimum.at(best, key, prio[pid])
                count += np.bincount(key, minlength=npts).astype(np.int32)
            overlap = int(np.count_nonzero(count >= 2))
            owner = np.where(taken, best & 0xFFFFFFFF, NO_OWNER).astype(np.int32)
            del count, best
        free = ~_any_per_texel(taken, SS).reshape(nb, width)

        # ---- conservative samples for touched texels without any point sample ----
        sel = self._select_texel_rows(b0, b1) if free.any() else np.zeros(0, np.int64)
        c_tri, c_pixel, c_lam, c_weight = conservative_samples(prep, width, S, b0, b1, free, sel, *prep.trange)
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
        step = SUBPIXEL * self.samples
        base = c << KEY_CLASS
        r0 = np.maximum(lo - (1 << c) + KEY_OFFSET, 0) // step
        r1 = max(hi + KEY_OFFSET, -1) // step
        a = np.searchsorted(self.prep.key, base | (r0 << KEY_ROW))
        b = np.searchsorted(self.prep.key, base | ((r1 + 1) << KEY_ROW))
        n = np.maximum(b - a, 0)
        idx = np.arange(int(n.sum()), dtype=np.int64)
        idx += np.repeat(a - (np.cumsum(n) - n), n)
        return idx

    def _select(self, iy_lo: int, iy_hi: int) -> np.ndarray:
        """Prepared triangles (ascending) with a sub-sample row in iy_lo..iy_hi inside their bbox."""
        (s_iy0, s_iy1), s_ok = self.prep.srange, self.prep.s_ok
        half = SUBPIXEL // 2
        cand = self._window(iy_lo * SUBPIXEL + half, iy_hi * SUBPIXEL + half)
        return cand[s_ok[cand] & (s_iy1[cand] >= iy_lo) & (s_iy0[cand] <= iy_hi)]

    def _select_texel_rows(self, b0: int, b1: int) -> np.ndarray:
        """Prepared triangles (ascending) whose bbox overlaps the strip of texel rows b0..b1-1."""
        t_r0, t_r1, t_ok = self.prep.trange[0], self.prep.trange[1], self.prep.t_ok
        step = SUBPIXEL * self.samples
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



"""Exact culling: blocks of texel samples whose shadow rays, or whose buried-sample rays, provably
cannot hit what would change their answer, so they are never traced.

Two proofs, per *block* (the samples of one tile in one BLOCK x BLOCK square of lightmap texels)
whose samples all lie on axis-aligned surfaces with the same geometric normal +-e_a (float32
exactly; every other block is traced as before):

* **Shadows** (:meth:`ExactCuller.clear_pairs`): for a light strictly in front of the block, no
  shadow ray from the block to the light can hit any triangle, so the (light, block) pairs keep
  their unshadowed contribution without a ray. That is the result tracing would give, so the
  lightmaps stay bit-identical.
* **Buried samples** (:meth:`ExactCuller.inside_skip`): none of the first-pass rays of the inside
  test (visibility.majority_inside) can end on a back face, so the sample has 0 back-face votes
  after the first pass and is outside, exactly as the traced test would decide.

Occluders are the scene's triangles in *groups*: triangles that lie exactly in one axis-aligned
plane x_b = c (their three float32 vertices share that coordinate) with one face normal sign,
split by a coarse 2-D grid of their centroids, each with its in-plane bounding rectangle; every
other triangle goes into a cluster (a coarse 3-D grid cell of centroids) with its bounding box and
the range of its face normals. A group or cluster is *excluded* for a set of rays by one of:

1. **Side (exact).** For a triangle in the plane x_b = c, Embree's Moller-Trumbore test computes
   Ng = cross(e2, e1) from edges whose b components are exactly 0, so Ng's other components are
   exactly 0 and its hit distance T = Ng_b (c - o_b) and denominator Ng_b d_b carry the exact signs
   of (c - o_b) and d_b (a rounded product or difference of non-zero floats keeps its sign). A ray
   whose origin is strictly on one side of c and whose direction has b component strictly away from
   it (or zero) gets T <= 0 and never hits. For shadow rays the direction is away when the light is
   beyond every origin on axis b (x_b - o_b and the normalised direction share their sign); a
   shadow ray towards the plane is excluded when its light stays on the origins' side by
   REACH_MARGIN (the comparison T <= den * tfar is then far from its rounding).
2. **Section (tracer error bound).** The rays' crossing of the plane x_b = c lies in a rectangle
   (the central projection of the origin box from the light, or the origin box swept along a fixed
   direction) that misses the group's rectangle by more than the tracer's error bound
   (visibility.TRACER_ERROR of the scene's magnitude, four times over, plus 1e-6 relative).
3. **Box.** The rays' bounding box (origins and light, or the origin box swept along a direction)
   misses a cluster's box by the same margin; for the inside test a cluster whose face normals all
   point against a direction (dot < -1e-6) cannot collect a back-face vote from it.

The receiver's own surface and its coplanar neighbours are excluded by rule 1 alone: the ray
origins are offset strictly to the front of their plane (visibility.offset_ray_origin moves the
coordinate along +-e_a by a positive distance and leaves the other two exactly unchanged), and the
rays leave towards the front. Nothing else is assumed about which triangle a sample lies on.
"""
from __future__ import annotations

import functools

import numpy as np

from .visibility import POSITION_ERROR, TRACER_ERROR, hemisphere_directions

#: Block edge, texels: the samples of a BLOCK x BLOCK square of one tile's texels share a test.
BLOCK = 32
#: Grid cells per axis of the scene box used to split occluder groups and clusters.
GROUP_CELLS = 2
#: More occluder groups and clusters than this make the per-block test cost more than the rays it
#: can save: exact culling is then off for the bake (the rays are traced, as without it).
MAX_GROUPS = 4096
#: A tile is tested only while (uniform blocks x occluder groups) stays under this many per sample:
#: each (block, group) test costs about what a ray does, a sample has a ray per light to save.
MAX_TESTS_PER_SAMPLE = 0.5
#: A shadow ray heading towards a plane is excluded when its light stays this far (metres,
#: relative to 1 + the scene's size) on the origins' side of it.
REACH_MARGIN = 1e-5
#: (block, group) entries per vectorised pass (bounds the temporaries to a few MB).
_CHUNK = 1 << 16


def _group_bounds(tri, group, n: int):
    """(n, 3) minima and maxima of the points ``tri`` (m, p, 3) by ``group`` (m,) in 0..n-1."""
    lo, hi = np.full((n, 3), np.inf), np.full((n, 3), -np.inf)
    if tri.shape[0] == 0:
        return lo, hi
    order = np.argsort(group, kind="stable")
    g = group[order]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    t = tri[order]
    # the p points' min and max as p - 1 elementwise ufuncs: a reduction over a short middle axis
    # of (m, p, 3) runs ~4x slower (the same values)
    tmin, tmax = t[:, 0], t[:, 0]
    for j in range(1, t.shape[1]):
        tmin, tmax = np.minimum(tmin, t[:, j]), np.maximum(tmax, t[:, j])
    lo[g[starts]] = np.minimum.reduceat(tmin, starts, axis=0)
    hi[g[starts]] = np.maximum.reduceat(tmax, starts, axis=0)
    return lo, hi


class Blocks:
    """The blocks of one tile: ``of`` (k,) int32 block index per sample; per block ``lo``, ``hi``
    (nb, 3) float64 bounds of the ray origins (metres, scene frame; on the normal's axis the
    bound next to the surface is strict: origins lie strictly in front of their samples) and
    ``code`` (nb,) int8 (2 a + (n_a > 0) when every sample's geometric normal is +-e_a exactly,
    else -1).

    positions, geo_normals : (k, 3) float32 (Texels); pixel : (k,) int32 texel indices, sorted;
    magnitudes : (k,) float32 metres (visibility.triangle_magnitudes of each sample's triangle);
    bias : the shadow bias in metres, or 0 (error-bounded offsets)."""

    def __init__(self, positions, geo_normals, pixel, width: int, magnitudes, bias: float):
        p = np.asarray(positions, np.float32)
        g = np.asarray(geo_normals, np.float32)
        k = p.shape[0]
        self.count = 0
        self.of = np.zeros(k, np.int32)
        self.lo = self.hi = np.zeros((0, 3))
        self.code = np.zeros(0, np.int8)
        if k == 0:
            return
        pixel = np.asarray(pixel)
        row = pixel // int(width)
        col = pixel - row * int(width)
        nbc = -(-int(width) // BLOCK)
        key = (row // BLOCK) * nbc + col // BLOCK
        # samples are sorted by pixel, so a block's samples come in runs (one per texel row):
        # every reduction is a reduceat over the runs, then a small ufunc.at over the blocks
        starts = np.flatnonzero(key[1:] != key[:-1]) + 1
        starts = np.concatenate([[0], starts])
        lengths = np.diff(np.concatenate([starts, [k]]))
        ukey, run_of = np.unique(key[starts], return_inverse=True)
        run_of = run_of.reshape(-1)
        nb = self.count = int(ukey.shape[0])
        self.of = np.repeat(run_of.astype(np.int32), lengths)

        def reduce(ufunc, column, init, dtype=np.float64):
            out = np.full(nb, init, dtype)
            ufunc.at(out, run_of, ufunc.reduceat(column, starts).astype(dtype))
            return out

        lo = np.stack([reduce(np.minimum, p[:, j], np.inf) for j in range(3)], axis=1)
        hi = np.stack([reduce(np.maximum, p[:, j], -np.inf) for j in range(3)], axis=1)
        glo = np.stack([reduce(np.minimum, g[:, j], np.inf) for j in range(3)], axis=1)
        ghi = np.stack([reduce(np.maximum, g[:, j], -np.inf) for j in range(3)], axis=1)
        mag = reduce(np.maximum, np.asarray(magnitudes, np.float32), 0.0)
        # every normal of the block is the same +-e_a exactly
        uniform = (glo == ghi).all(axis=1) & (np.abs(glo).sum(axis=1) == 1.0) & ((glo == 0) | (np.abs(glo) == 1)).all(axis=1)
        a = np.argmax(np.abs(glo), axis=1)
        up = glo[np.arange(nb), a] > 0
        self.code = np.where(uniform, 2 * a + up, -1).astype(np.int8)
        # the largest origin offset of the block: visibility.offset_distance of a +-e_a normal is
        # the error bound's own a component, POSITION_ERROR |p_a| + TRACER_ERROR max(mag, |p|),
        # or the shadow bias (the inside test's rays always take the bound); the 1 % and the ulps
        # of |p| cover the float32 rounding of p + d and the one-ulp step away
        reach = np.maximum(np.abs(lo), np.abs(hi)).max(axis=1)
        dmax = np.maximum(POSITION_ERROR * reach + TRACER_ERROR * np.maximum(mag, reach), float(bias or 0.0))
        dmax = dmax * 1.01 + 2.0 ** -21 * (reach + dmax) + 1e-30
        rows = np.flatnonzero(uniform)
        ar = a[rows]
        hi[rows[up[rows]], ar[up[rows]]] += dmax[rows[up[rows]]]
        lo[rows[~up[rows]], ar[~up[rows]]] -= dmax[rows[~up[rows]]]
        self.lo, self.hi = lo, hi


class ExactCuller:
    """The occluder groups of one scene (a :class:`ies_bake.visibility.EmbreeVisibility`'s mesh)
    and the two exact tests. ``enabled`` is False when the scene has more than MAX_GROUPS groups
    and clusters (then every test proves nothing and costs nothing)."""

    def __init__(self, vis):
        pos = np.asarray(vis.positions, np.float64)        # float32 values, scene frame
        idx = np.asarray(vis.indices, np.int64)
        fn = np.asarray(vis.face_normals, np.float64).astype(np.float32)
        self.n_triangles = idx.shape[0]
        v = pos[idx] if idx.size else np.zeros((0, 3, 3))
        # bounds over the vertices the triangles use, each once (the values of v, fewer of them)
        used = np.zeros(pos.shape[0], bool)
        used[idx.reshape(-1)] = True
        pu = pos[used]
        lo_s = pu.min(axis=0) if idx.size else np.zeros(3)
        hi_s = pu.max(axis=0) if idx.size else np.zeros(3)
        self.size = float(np.linalg.norm(hi_s - lo_s))
        magnitude = float(np.abs(pu).max()) if idx.size else 0.0
        #: metres: how close a ray may pass a triangle that Embree may still report hit
        self.margin = 4.0 * TRACER_ERROR * magnitude + 1e-6 * (1.0 + self.size)
        self.reach = REACH_MARGIN * (1.0 + self.size)
        same = (v[:, 0] == v[:, 1]) & (v[:, 1] == v[:, 2])
        aligned = np.full(idx.shape[0], -1, np.int64)
        for b in range(3):
            # the face normal exactly +-e_b: the inside test's vote dot(d, n) is then +-d_b exactly
            ok = (same[:, b] & (same.sum(axis=1) == 1) & (np.abs(fn[:, b]) == 1.0)
                  & (fn[:, (b + 1) % 3] == 0.0) & (fn[:, (b + 2) % 3] == 0.0))
            aligned[ok] = b
        cell = np.maximum((hi_s - lo_s) / GROUP_CELLS, 1e-9)
        cent = (v[:, 0] + v[:, 1] + v[:, 2]) / 3.0      # v.mean(axis=1), the same sums, faster
        ci = np.clip(((cent - lo_s) / cell).astype(np.int64), 0, GROUP_CELLS - 1)
        # groups: (axis b, normal sign, c, 2-D cell of the two other axes)
        g = aligned >= 0
        gb = aligned[g]
        gsign = np.sign(fn[g, gb]).astype(np.int64)
        gc = v[g, 0, gb]
        u_ax, w_ax = (gb + 1) % 3, (gb + 2) % 3
        gi = np.flatnonzero(g)
        # one int64 key per triangle (the plane's rank among the distinct c values, axis, sign,
        # cell) and 1-D uniques: np.unique over rows sorts far slower
        _, c_rank = np.unique(gc, return_inverse=True)
        cells = GROUP_CELLS * GROUP_CELLS
        keys = (((c_rank.reshape(-1).astype(np.int64) * 3 + gb) * 2 + (gsign > 0)) * cells
                + ci[gi, u_ax] * GROUP_CELLS + ci[gi, w_ax])
        _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        inv = inv.reshape(-1)
        ng = first.shape[0]
        self.g_axis = gb[first].astype(np.int64)
        self.g_sign = gsign[first].astype(np.float64)
        self.g_c = gc[first].astype(np.float64)
        self.g_lo, self.g_hi = _group_bounds(v[gi], inv, ng)      # the axis-b components are c itself
        # clusters: every other triangle, by 3-D cell of its centroid
        o = np.flatnonzero(~g)
        ckey = (ci[o, 0] * GROUP_CELLS + ci[o, 1]) * GROUP_CELLS + ci[o, 2]
        _, cinv = np.unique(ckey, return_inverse=True)
        cinv = cinv.reshape(-1)
        nc = int(cinv.max()) + 1 if o.size else 0
        self.c_lo, self.c_hi = _group_bounds(v[o], cinv, nc)
        self.c_nlo, self.c_nhi = _group_bounds(fn[o].astype(np.float64)[:, None, :], cinv, nc)
        self.groups, self.clusters = ng, nc
        self.enabled = 0 < ng + nc <= MAX_GROUPS

    def worth(self, blocks: Blocks) -> bool:
        """Whether testing this tile's blocks is likely to cost less than the rays it can save
        (MAX_TESTS_PER_SAMPLE; decided from counts alone, so bakes stay deterministic)."""
        uniform = int((blocks.code >= 0).sum())
        return (self.enabled and uniform > 0
                and uniform * (self.groups + self.clusters) <= MAX_TESTS_PER_SAMPLE * blocks.of.shape[0])

    # -- shadows --------------------------------------------------------------------------------
    def clear_pairs(self, blocks: Blocks, lights: np.ndarray, parallel=None) -> np.ndarray:
        """(L, nb) bool: True where no shadow ray from the block's samples to light l can hit any
        triangle (so those pairs need no ray). lights : (L, 3) float32 scene-frame positions, as
        the kernels read them; parallel : optional ``parallel(work, n, chunk)`` (the visibility
        object's thread pool) to test the lights on every core."""
        x_all = np.asarray(lights, np.float32).astype(np.float64)[:, :3]
        L, nb = x_all.shape[0], blocks.count
        out = np.zeros((L, nb), bool)
        cand = np.flatnonzero(blocks.code >= 0)
        if not self.worth(blocks) or L == 0:
            return out
        lo, hi, code = blocks.lo[cand], blocks.hi[cand], blocks.code[cand].astype(np.int64)
        a, up = code // 2, code % 2 == 1
        rows = np.arange(cand.size)
        step = max(1, _CHUNK // max(1, self.groups + self.clusters))

        def work(lights_slice):
            for l in range(lights_slice.start, lights_slice.stop):
                x = x_all[l]
                # the light strictly in front of the whole block (every ray leaves on the front)
                ok = np.where(up, x[a] - hi[rows, a], lo[rows, a] - x[a]) > self.reach
                s = np.flatnonzero(ok)
                for i in range(0, s.size, step):
                    j = s[i:i + step]
                    ok[j] = self._shadow_clear(lo[j], hi[j], a[j], up[j], x)
                out[l, cand] = ok

        if parallel is None:
            work(slice(0, L))
        else:
            parallel(work, L, 1)
        return out

    def _shadow_clear(self, lo, hi, a, up, x) -> np.ndarray:
        """(m,) bool for m candidate blocks (origin bounds lo, hi; normal axis a, sign up) and one
        light x (3,) float64: every group and cluster excluded. Cheap tests first; each later
        one only sees the (block, group) pairs the earlier ones left."""
        m = lo.shape[0]
        clear = np.ones(m, bool)
        box_lo, box_hi = np.minimum(lo, x), np.maximum(hi, x)        # the hull's bounding box
        mg = self.margin
        if self.groups:
            # rule 3 on the groups' boxes first (their b extent is c itself): most pairs end here
            near = np.ones((m, self.groups), bool)
            for u in range(3):
                near &= box_hi[:, u:u + 1] >= self.g_lo[None, :, u] - mg
                near &= box_lo[:, u:u + 1] <= self.g_hi[None, :, u] + mg
            bi, gj = np.nonzero(near)
            if bi.size:
                gb = self.g_axis[gj]
                c = self.g_c[gj]
                lob, hib = lo[bi, gb], hi[bi, gb]
                # rule 1; on the normal's own axis the bound next to the surface is strict
                same = gb == a[bi]
                above = (lob > c) | ((lob == c) & same & up[bi])
                below = (hib < c) | ((hib == c) & same & ~up[bi])
                xb = x[gb]
                side = (above & ((xb > hib) | (xb - c > self.reach))) | (below & ((xb < lob) | (c - xb > self.reach)))
                # rule 2 where the rays cross the plane from one side to the other: the central
                # projection of the origin box from the light misses the group's rectangle
                crossing = ~side & ((above & (c - xb > self.reach)) | (below & (xb - c > self.reach)))
                q = np.flatnonzero(crossing)
                if q.size:
                    qb = gb[q]
                    qu, qw = (qb + 1) % 3, (qb + 2) % 3
                    qi = bi[q]
                    xb_q, xu, xw = x[qb], x[qu], x[qw]
                    t_num = c[q] - xb_q
                    # the 8 corners of the origin box: the crossing's u depends on the corner's b
                    # and u coordinates only (w likewise), so 4 values each cover the 8 (each
                    # computed as for its corners, the same operations on the same numbers)
                    ts = [t_num / (bound[qi, qb] - xb_q) for bound in (lo, hi)]
                    plo_u = phi_u = plo_w = phi_w = None
                    for t in ts:
                        for bound in (lo, hi):
                            pu = xu + t * (bound[qi, qu] - xu)
                            pw = xw + t * (bound[qi, qw] - xw)
                            if plo_u is None:
                                plo_u, phi_u, plo_w, phi_w = pu, pu.copy(), pw, pw.copy()
                            else:
                                np.minimum(plo_u, pu, out=plo_u)
                                np.maximum(phi_u, pu, out=phi_u)
                                np.minimum(plo_w, pw, out=plo_w)
                                np.maximum(phi_w, pw, out=phi_w)
                    rq = np.arange(q.size)
                    g_lo, g_hi = self.g_lo[gj[q]], self.g_hi[gj[q]]
                    missed = ((phi_u < g_lo[rq, qu] - mg) | (plo_u > g_hi[rq, qu] + mg)
                              | (phi_w < g_lo[rq, qw] - mg) | (plo_w > g_hi[rq, qw] + mg))
                    side[q[missed]] = True
                clear[bi[~side]] = False
        if self.clusters and clear.any():
            s = np.flatnonzero(clear)
            apart = ((box_hi[s, None, :] < self.c_lo[None] - mg) | (box_lo[s, None, :] > self.c_hi[None] + mg)).any(axis=2)
            clear[s] = apart.all(axis=1)
        return clear

    # -- buried samples -------------------------------------------------------------------------
    @functools.lru_cache(maxsize=64)
    def first_pass_directions(self, code: int, n_rays: int) -> np.ndarray:
        """(ceil(n_rays / 2), 3) float32 world directions of the inside test's first pass for a
        geometric normal +-e_a (``code`` = 2 a + (n_a > 0)): the kernels' frame_to_world
        (Duff et al. 2017), whose coefficients are exactly 0 and +-1 for such a normal."""
        a, sgn = code // 2, (1.0 if code % 2 else -1.0)
        n = np.zeros(3, np.float32)
        n[a] = sgn
        local = hemisphere_directions(n_rays).astype(np.float32)[: (n_rays + 1) // 2]
        nx, ny, nz = n
        sg = np.float32(1.0) if nz >= 0 else np.float32(-1.0)
        aa = np.float32(-1.0) / (sg + nz)
        b = nx * ny * aa
        t = np.array([1.0 + sg * nx * nx * aa, sg * b, -sg * nx], np.float32)
        bt = np.array([b, sg + ny * ny * aa, -ny], np.float32)
        return (local[:, :1] * t + local[:, 1:2] * bt + local[:, 2:3] * n).astype(np.float32)

    def inside_skip(self, blocks: Blocks, n_rays: int, parallel=None) -> np.ndarray:
        """(nb,) bool: True where no first-pass ray of any sample of the block can end on a back
        face, i.e. every sample of the block is outside (visibility.majority_inside). parallel :
        as for :meth:`clear_pairs` (the six normal directions are spread over the threads)."""
        out = np.zeros(blocks.count, bool)
        if not self.worth(blocks) or n_rays < 1:
            return out

        def work(codes):
            for code in range(codes.start, codes.stop):
                sel = np.flatnonzero(blocks.code == code)
                if sel.size:
                    out[sel] = self._code_clear(blocks, sel, code, n_rays)

        if parallel is None:
            work(slice(0, 6))
        else:
            parallel(work, 6, 1)
        return out

    def _code_clear(self, blocks: Blocks, sel, code: int, n_rays: int) -> np.ndarray:
        """inside_skip for the blocks ``sel``, all of normal ``code``."""
        ok = np.ones(sel.size, bool)
        step = max(1, _CHUNK // max(1, self.groups + self.clusters))
        for d in self.first_pass_directions(code, n_rays).astype(np.float64):
            s = np.flatnonzero(ok)
            for i in range(0, s.size, step):
                j = s[i:i + step]
                ok[j] = self._sweep_clear(blocks.lo[sel[j]], blocks.hi[sel[j]], code // 2, code % 2 == 1, d)
        return ok

    def _sweep_clear(self, lo, hi, a: int, up: bool, d) -> np.ndarray:
        """(m,) bool: no ray from the origin boxes (lo, hi) (m, 3) along the direction d (3,)
        (exactly as the kernel builds it) can end on a back face."""
        m = lo.shape[0]
        clear = np.ones(m, bool)
        # only groups that d sees from behind can collect a back-face vote (for the others the
        # test below would pass anyway): the (m, G) passes run over those alone
        toward = np.flatnonzero(self.g_sign * d[self.g_axis] > 0) if self.groups else np.zeros(0, np.int64)
        if toward.size:
            b = self.g_axis[toward]
            c = self.g_c[toward][None, :]
            db = d[b][None, :]
            lob, hib = lo[:, b], hi[:, b]
            strict_lo = (b == a)[None, :] & up
            strict_hi = (b == a)[None, :] & (not up)
            above = (lob > c) | ((lob == c) & strict_lo)
            below = (hib < c) | ((hib == c) & strict_hi)
            away = (db == 0) | (above & (db > 0)) | (below & (db < 0))
            # the swept box's crossing of x_b = c: t in [t0, t1], clamped at 0
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (c - lob) / db, (c - hib) / db
            t0 = np.maximum(np.minimum(ta, tb), 0.0)
            t1 = np.maximum(np.maximum(ta, tb), 0.0)
            missed = np.zeros_like(away)
            g_lo, g_hi = self.g_lo[toward], self.g_hi[toward]
            for u in range(3):
                if not (b != u).any():
                    continue
                du = d[u]
                with np.errstate(invalid="ignore"):     # inf * 0 where d_b = 0: those are `away`
                    lo_u = lo[:, u:u + 1] + np.minimum(t0 * du, t1 * du)
                    hi_u = hi[:, u:u + 1] + np.maximum(t0 * du, t1 * du)
                    margin = self.margin + 1e-6 * t1
                    gap = (hi_u < g_lo[None, :, u] - margin) | (lo_u > g_hi[None, :, u] + margin)
                missed |= gap & (b != u)[None, :]
            clear &= (away | missed).all(axis=1)
        if self.clusters and clear.any():
            s = np.flatnonzero(clear)
            # dot(d, n) over the cluster's normal ranges: can any face be seen from behind?
            dot_hi = np.maximum(d * self.c_nlo, d * self.c_nhi).sum(axis=1)       # (C,)
            facing = dot_hi > -1e-6
            # the box swept along d from t = 0 to infinity against each cluster box (slab test)
            with np.errstate(divide="ignore", invalid="ignore"):
                t_lo = np.zeros((s.size, self.clusters))
                t_hi = np.full((s.size, self.clusters), np.inf)
                hit = np.ones((s.size, self.clusters), bool)
                for u in range(3):
                    blo = self.c_lo[None, :, u] - self.margin - hi[s, u:u + 1]
                    bhi = self.c_hi[None, :, u] + self.margin - lo[s, u:u + 1]
                    if d[u] == 0.0:
                        hit &= (blo <= 0.0) & (bhi >= 0.0)
                    else:
                        ta, tb = blo / d[u], bhi / d[u]
                        t_lo = np.maximum(t_lo, np.minimum(ta, tb))
                        t_hi = np.minimum(t_hi, np.maximum(ta, tb))
                hit &= t_lo <= t_hi
            clear[s] = ~(hit & facing[None, :]).any(axis=1)
        return clear

"""numpy twins of every kernel in ``kernels/irradiance.cl`` (float64 inside, float32 out).

Used by the tests to hold the kernels to stated tolerances and by ``--device numpy``. The maths is
written independently of the kernel source, from the same definitions:

    contribution[l, s] = I_l(light_from_world_l (p_s - x_l)/r) * max(0, n_s . d) / r^2  (0 if not valid)
    cull / block_rays: the positive pairs in light-major order, less those exact culling proved
                unoccluded (clear[l, block_of[s]]), counted per block of PAIR_BLOCK samples of one
                light (limits.cull_groups)
    shadow ray: o = visibility.offset_ray_origin(p, position_error(p, mag), n_g, x - p, bias),
                direction (x - o)/|x - o|, tfar = |x - o| - (bias or visibility.end_offset(x))
    accumulate[t] = sum over valid s in t of sum_l contrib[l, s] * rgb_l, divided by the valid count;
                    coverage = sum of the valid samples' weights
    accumulate_groups[g, t] = accumulate's RGB over the lights of group g only
"""
from __future__ import annotations

import numpy as np

from ..visibility import end_offset, offset_ray_origin, position_error
from .limits import PAIR_BLOCK, cull_groups
from .pack import out_view


class NumpyBackend:
    """Same interface as irradiance.OpenCLBackend."""

    name = "numpy"

    def __init__(self, pack):
        self.pack = pack
        self._k = 0
        self._exact = None
        self.rays_saved = 0

    @property
    def description(self) -> dict:
        return {"backend": "numpy", "numpy": np.__version__}

    def load_samples(self, positions, normals, geo_normals, magnitudes=None) -> None:
        self._pos32 = np.asarray(positions, np.float32)
        self._geo32 = np.asarray(geo_normals, np.float32)
        self._pos = self._pos32.astype(np.float64)
        self._nrm = np.asarray(normals, np.float64)
        self._geo = self._geo32.astype(np.float64)
        self._k = self._pos.shape[0]
        self._mag = np.zeros(self._k, np.float32) if magnitudes is None else np.asarray(magnitudes, np.float32)

    def contribution(self, out=None, valid=None, *, host=True) -> np.ndarray:
        pack, p, n = self.pack, self._pos, self._nrm
        out = out_view(out, (pack.count, self._k))
        self._c = out
        out[...] = 0.0
        for l in range(pack.count):
            d = pack.position[l, :3].astype(np.float64) - p
            r2 = np.einsum("ij,ij->i", d, d)
            ok = r2 > 1e-12
            r = np.sqrt(np.where(ok, r2, 1.0))
            cosn = np.einsum("ij,ij->i", n, d) / r
            ok &= cosn > 0
            if not ok.any():
                continue
            w = -d[ok] / r[ok, None]
            rot = pack.light_from_world[l, :, :3].astype(np.float64)
            wl = w @ rot.T
            cand = pack.profile_grids[l].lookup(wl)
            out[l, ok] = cand * cosn[ok] / r2[ok]
        if valid is not None:
            out[:, ~np.asarray(valid, bool)] = 0.0
        return out

    def _needs_ray(self):
        """(L * k,) bool: positive pairs not proven unoccluded by the last cull's ``exact``."""
        flat = self._c.reshape(-1)
        positive = flat > 0
        if self._exact is None:
            return positive, positive & False
        block_of, clear = self._exact
        proven = np.asarray(clear, bool)[:, np.asarray(block_of, np.int64)].reshape(-1)
        return positive & ~proven, positive & proven

    def cull(self, exact=None):
        self._exact = exact
        need, proven = self._needs_ray()
        self.rays_saved = int(proven.sum())
        L, k = self.pack.count, self._k
        groups = cull_groups(k)
        per = np.zeros((L, groups * PAIR_BLOCK), np.int64)      # each light's samples, padded
        per[:, :k] = need.reshape(L, k)
        self._ends = np.cumsum(per.reshape(L * groups, PAIR_BLOCK).sum(axis=1))
        return self._ends

    def block_rays(self, b0, b1, bias=0.0, out=None):
        need, _ = self._needs_ray()
        groups, k = cull_groups(self._k), self._k
        # block b: light b // groups, samples (b % groups) * PAIR_BLOCK ... (limits.cull_groups);
        # blocks in order are the light-major pairs in order, so [b0, b1) is one run of pairs
        p0 = (b0 // groups) * k + (b0 % groups) * PAIR_BLOCK
        last = b1 - 1
        p1 = (last // groups) * k + min((last % groups + 1) * PAIR_BLOCK, k) if b1 > b0 else p0
        codes = (np.flatnonzero(need[p0:p1]) + p0).astype(np.int32)
        org, dirs, tfar = self.shadow_rays(codes, bias)
        if out is None:
            return codes, org, dirs, tfar
        n = codes.shape[0]
        views = (out_view(out[0], (n, 3)), out_view(out[1], (n, 3)), out_view(out[2], (n,)))
        for v, x in zip(views, (org, dirs, tfar)):
            v[...] = x
        c = out[3].reshape(-1)[:n]
        c[...] = codes
        return (c,) + views

    def close(self):
        """Nothing is mapped: the twin's arrays are its own."""

    def map_contribution(self):
        return self._c.reshape(-1)


    def shadow_rays(self, pairs, bias=0.0, out=None):
        pairs = np.asarray(pairs, np.int64)
        light, sample = np.divmod(pairs, self._k)
        p = self._pos32[sample]
        x = self.pack.position[light, :3]                   # float32, scene frame
        fixed = float(bias) if bias else None
        o = offset_ray_origin(p, position_error(p, self._mag[sample]), self._geo32[sample],
                              (x - p).astype(np.float32), bias=fixed)
        d = x.astype(np.float64) - o
        length = np.linalg.norm(d, axis=1)
        u = d / np.where(length > 0, length, 1.0)[:, None]
        short = end_offset(x).astype(np.float64) if fixed is None else fixed
        rays = (o, u.astype(np.float32), np.maximum(length - short, 0.0).astype(np.float32))
        if out is None:
            return rays
        views = tuple(out_view(buf, r.shape) for buf, r in zip(out, rays))
        for v, r in zip(views, rays):
            v[...] = r
        return views

    def inside(self, vis, n_rays, out=None, skip=None):
        """Buried loaded samples, (k,) bool: ``vis.inside`` itself (the rule's definition)."""
        return vis.inside(self._pos32, self._geo32, n_rays, magnitudes=self._mag, skip=skip)

    def accumulate(self, start, valid, contrib=None, weight=None):
        contrib = self._c if contrib is None else contrib
        return texel_means(contrib, self.pack.rgb, start, valid, weight)

    def accumulate_groups(self, start, valid, members, contrib=None):
        """Twin of ``accumulate_groups``: (G, t, 3) float32, :meth:`accumulate`'s RGB per group of
        ``members`` (group_start (G+1,), group_lights (n,)), the other lights' colour set to 0."""
        contrib = self._c if contrib is None else contrib
        gstart, glights = (np.asarray(a, np.int64) for a in members)
        G, t = gstart.shape[0] - 1, np.asarray(start).shape[0] - 1
        out = np.zeros((G, max(t, 0), 3), np.float32)
        for g in range(G if t > 0 else 0):
            rgb = np.zeros_like(self.pack.rgb)
            sel = glights[gstart[g]:gstart[g + 1]]
            rgb[sel] = self.pack.rgb[sel]
            out[g] = texel_means(contrib, rgb, start, valid)[:, :3]
        return out


def texel_means(contrib, rgb, start, valid, weight=None) -> np.ndarray:
    """(t, 4) float32: per texel (samples start[t]..start[t+1]-1) the mean over valid samples of
    sum_l contrib[l, s] * rgb[l] (lux), and the sum of the valid samples' weights; float64 inside."""
    start = np.asarray(start, np.int64)
    t = start.shape[0] - 1
    out = np.zeros((max(t, 0), 4), np.float32)
    if t <= 0:
        return out
    per_sample = np.asarray(contrib).astype(np.float64).T @ np.asarray(rgb)[:, :3].astype(np.float64)  # (k, 3)
    v = np.asarray(valid, bool)
    per_sample[~v] = 0.0
    csum = np.concatenate([np.zeros((1, 3)), np.cumsum(per_sample, axis=0)])
    ccount = np.concatenate([[0], np.cumsum(v)])
    w = np.ones(v.shape[0]) if weight is None else np.asarray(weight, np.float64)
    cweight = np.concatenate([[0.0], np.cumsum(np.where(v, w, 0.0))])
    sums = csum[start[1:]] - csum[start[:-1]]
    counts = (ccount[start[1:]] - ccount[start[:-1]]).astype(np.float64)
    out[:, :3] = sums / np.where(counts > 0, counts, 1.0)[:, None]
    out[:, 3] = cweight[start[1:]] - cweight[start[:-1]]
    return out

"""Host side of the bounce kernels (``kernels/bounce.cl``): :class:`OpenCLBounce` builds a batch
of gather rays straight into the arrays Embree reads, lets the caller trace them, then looks up and
accumulates the hits on the device. ``bounce_twin.BounceTwin`` is the numpy twin (same interface).
"""
from __future__ import annotations

import numpy as np

from .bounce_twin import scene_magnitudes
from ..errors import BakeError
from .limits import RAY_BATCH
from .runner import Runner


class OpenCLBounce:
    """Gathers on one OpenCL device. sobol : (K/2, 2) uint32 net; lk = log2 K."""

    name = "opencl"

    def __init__(self, runner: Runner, sobol: np.ndarray, lk: int):
        if not 4 <= int(lk) <= 12:      # gather_rays builds 8 rays of one half (K/2 >= 8) at once
            raise ValueError(f"K = 2^{lk} rays a point: the kernels take 16..4096")
        self.runner, self.lk = runner, int(lk)
        self._sobol = runner.to_device(np.ascontiguousarray(sobol, np.uint32))
        self._n_atlas = 1               # the total, then the light groups (set_atlas)
        self._maps: dict = {}           # slot -> mapped host views of its ray buffers
        self._bufs: dict = {}           # slot -> (origin buffer, direction buffer, rays)
        self._extent, self._mag_max = 0.0, float(np.inf)     # until set_scene

    def set_scene(self, tri: np.ndarray, tri_map: np.ndarray, maps: np.ndarray) -> None:
        """tri (F, 16) float32, tri_map (F,) int32, maps (M, 4) int32: uploaded once per bake.
        The map index goes into word 15 of each record (``gather_hits`` reads it there: one
        64-byte line a hit instead of a second random read)."""
        r = self.runner
        rec = np.array(tri, np.float32, order="C", copy=True)
        rec[:, 15] = np.ascontiguousarray(tri_map, np.int32).view(np.float32)
        self._tri, self._mapinfo = r.to_device(rec), r.to_device(np.ascontiguousarray(maps, np.int32))
        self._extent, self._mag_max = scene_magnitudes(tri)   # bound each point's ray offset

    def set_atlas(self, atlas: np.ndarray, groups=()) -> None:
        """atlas (texels, 4) float32 radiosity, lm/m^2: uploaded once per bounce. groups: one more
        atlas of the same layout per light group, looked up by :meth:`gather_groups`. All of them
        go up stacked, (texels, 4 (1 + G)) (``gather_hits`` reads one texel's atlases from the
        same cache lines)."""
        self._release()
        self._atlas = None          # the old one goes before the new one is allocated
        need = 16 * (1 + len(groups)) * int(np.asarray(atlas).shape[0])
        cap = int(self.runner.device.max_mem_alloc_size)
        if need > cap:              # one buffer now: refuse cleanly before OpenCL does
            raise BakeError(None, "--light-groups", f"the stacked radiosity atlases need {need / 2**30:.2f} GiB "
                            f"(16 bytes a texel, {1 + len(groups)} atlases), over this device's largest buffer "
                            f"({cap / 2**30:.2f} GiB); lower the lightmap sizes or use fewer light groups")
        self._n_atlas = 1 + len(groups)
        if groups:
            stacked = np.stack([np.asarray(a, np.float32) for a in (atlas, *groups)], axis=1)
            stacked = stacked.reshape(stacked.shape[0], -1)
        else:                       # the total alone: no stacking copy
            stacked = np.ascontiguousarray(atlas, np.float32)
        self._atlas = self.runner.to_device(stacked)

    def _soa(self, name: str, a: np.ndarray):
        r = self.runner
        return r.upload(name, np.ascontiguousarray(np.asarray(a, np.float32).T))

    def gather(self, pos, geo, key, bounce: int, eps: float, shift, trace, *, groups: bool = False) -> np.ndarray:
        """The mean over K rays per point: pos/geo (n, 3) float32 (metres, unit), key (n,) uint32,
        eps the origin offset in metres (0: each point's own error bound), shift (3,) the tracer's
        centre, trace(org, dir) -> (n K,) int32 closest hits. Returns (n, 8) float32 as
        ``gather_accumulate`` writes it, or with ``groups`` (1 + G, n, 8): the total atlas and then
        every group atlas of :meth:`set_atlas`, looked up on the same hits (the rays are traced
        once). One batch, start to end: the unpipelined order (indirect.pipeline overlaps
        :meth:`rays`, the trace and :meth:`lookup`)."""
        n = int(pos.shape[0])
        if n == 0:
            return np.empty(((self._n_atlas, 0, 8) if groups else (0, 8)), np.float32)
        org, dirs = self.rays(0, pos, geo, key, bounce, eps, shift)
        return self.lookup(0, trace(org, dirs), n, groups=groups)

    def gather_groups(self, pos, geo, key, bounce: int, eps: float, shift, trace) -> np.ndarray:
        """:meth:`gather` with ``groups``: (1 + G, n, 8) float32, the total first."""
        return self.gather(pos, geo, key, bounce, eps, shift, trace, groups=True)

    def rays(self, slot: int, pos, geo, key, bounce: int, eps: float, shift):
        """Build the n K gather rays of points (pos, geo, key) into ray slot ``slot`` (0 or 1: two
        slots, so one batch is traced while the next is built) and map them for the host.
        Returns (origins, directions), (n K, 3) float32 views of (3, n K) structure-of-arrays
        memory the tracer may read until :meth:`lookup` of the same slot."""
        r, cl, lk = self.runner, self.runner.cl, self.lk
        n = int(pos.shape[0])
        nr = n << lk
        self._release(slot)
        org = r.host_array(f"gather_org{slot}", 3 * nr, np.float32)
        dirs = r.host_array(f"gather_dir{slot}", 3 * nr, np.float32)
        bo, bd = r.host_buffer(org), r.host_buffer(dirs)
        self._bufs[slot] = (bo, bd, nr)
        sh = np.zeros(4, np.float32)
        sh[:3] = shift
        r.launch("gather_rays", nr >> 3, np.int32(nr), np.int32(lk), np.uint32(bounce), np.float32(eps),
                 np.float32(self._extent), np.float32(self._mag_max), sh,
                 self._soa("gather_pos", pos), self._soa("gather_geo", geo),
                 r.upload("gather_key", np.ascontiguousarray(key, np.uint32)), self._sobol, bo, bd)
        views = []
        for buf in (bo, bd):
            arr, _ = cl.enqueue_map_buffer(r.queue, buf, cl.map_flags.READ, 0, (3, nr), np.float32,
                                           is_blocking=True)
            self._maps.setdefault(slot, []).append(arr)
            views.append(arr.T)
        return views[0], views[1]

    def lookup(self, slot: int, prim, n: int, *, groups: bool = False) -> np.ndarray:
        """Look up and accumulate the closest hits ``prim`` ((n K,) int, -1 = miss) of the rays in
        ``slot``: (n, 8) float32 as ``gather_accumulate`` writes it (with ``groups`` (1 + G, n, 8),
        see :meth:`gather`). Hands the slot back."""
        r = self.runner
        if n == 0:
            return np.empty(((self._n_atlas, 0, 8) if groups else (0, 8)), np.float32)
        self._release(slot)
        bo, bd, nr = self._bufs[slot]
        prim_buf = r.upload("gather_prim", np.ascontiguousarray(prim, np.int32))
        na = self._n_atlas if groups else 1
        out = np.empty((na, n, 8), np.float32)
        # light is linear: every atlas is looked up on the same hits, each hit's record and taps
        # found once for all of them; the (na, 4, rays) hit records stay within one batch's size
        step = max(1, (RAY_BATCH // na) >> self.lk)
        hits = r.scratch("gather_hits", 16 * na * (min(n, step) << self.lk))
        for p0 in range(0, n, step):
            p1 = min(n, p0 + step)
            m = (p1 - p0) << self.lk
            res = r.scratch("gather_out", 32 * na * (p1 - p0))
            r.launch("gather_hits", m, np.int32(nr), np.int32(p0 << self.lk), np.int32(m), np.int32(self._n_atlas),
                     np.int32(na), prim_buf, bo, bd, self._tri, self._mapinfo, self._atlas, hits)
            r.launch("gather_accumulate", p1 - p0, np.int32(p1 - p0), np.int32(self.lk), hits, res, rows=na)
            if p0 == 0 and p1 == n:
                r.read(res, out)
            else:
                out[:, p0:p1] = r.read(res, np.empty((na, p1 - p0, 8), np.float32))
        return out if groups else out[0]

    def _release(self, slot: int | None = None) -> None:
        for s in ([slot] if slot is not None else list(self._maps)):
            for arr in self._maps.pop(s, []):
                arr.base.release(self.runner.queue)

    def close(self) -> None:
        """Hand the mapped ray arrays back and drop the atlas (the runner outlives this)."""
        self._release()
        self._atlas = None

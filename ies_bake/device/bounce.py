"""Host side of the bounce kernels (``kernels/bounce.cl``): :class:`OpenCLBounce` builds a batch
of gather rays straight into the arrays Embree reads, lets the caller trace them, then looks up and
accumulates the hits on the device. ``bounce_twin.BounceTwin`` is the numpy twin (same interface).
"""
from __future__ import annotations

import numpy as np

from .runner import Runner


class OpenCLBounce:
    """Gathers on one OpenCL device. sobol : (K/2, 2) uint32 net; lk = log2 K."""

    name = "opencl"

    def __init__(self, runner: Runner, sobol: np.ndarray, lk: int):
        self.runner, self.lk = runner, int(lk)
        self._sobol = runner.to_device(np.ascontiguousarray(sobol, np.uint32))
        self._maps: list = []
        self._groups: list = []

    def set_scene(self, tri: np.ndarray, tri_map: np.ndarray, maps: np.ndarray) -> None:
        """tri (F, 16) float32, tri_map (F,) int32, maps (M, 4) int32: uploaded once per bake."""
        r = self.runner
        self._tri, self._tri_map, self._mapinfo = (r.to_device(np.ascontiguousarray(a)) for a in
                                                    (tri, tri_map, maps))

    def set_atlas(self, atlas: np.ndarray, groups=()) -> None:
        """atlas (texels, 4) float32 radiosity, lm/m^2: uploaded once per bounce. groups: one more
        atlas of the same layout per light group, looked up by :meth:`gather_groups`."""
        self._release()
        self._atlas = None          # the old ones go before the new ones are allocated
        self._groups = []
        self._atlas = self.runner.to_device(np.ascontiguousarray(atlas, np.float32))
        self._groups = [self.runner.to_device(np.ascontiguousarray(a, np.float32)) for a in groups]

    def _soa(self, name: str, a: np.ndarray):
        r = self.runner
        return r.upload(name, np.ascontiguousarray(np.asarray(a, np.float32).T))

    def gather(self, pos, geo, key, bounce: int, eps: float, shift, trace) -> np.ndarray:
        """The mean over K rays per point: pos/geo (n, 3) float32 (metres, unit), key (n,) uint32,
        eps metres, shift (3,) the tracer's centre, trace(org, dir) -> (n K,) int32 closest hits.
        Returns (n, 8) float32 as ``gather_accumulate`` writes it."""
        return self.gather_groups(pos, geo, key, bounce, eps, shift, trace, groups=False)[0]

    def gather_groups(self, pos, geo, key, bounce: int, eps: float, shift, trace, *, groups: bool = True) -> np.ndarray:
        """:meth:`gather` for the total atlas and then every group atlas of :meth:`set_atlas`, over
        the same rays, traced once: (1 + G, n, 8) float32 (the total first; G = 0 if not ``groups``)."""
        r, cl, lk = self.runner, self.runner.cl, self.lk
        n = int(pos.shape[0])
        nr = n << lk
        atlases = [self._atlas] + (list(self._groups) if groups else [])
        out = np.empty((len(atlases), n, 8), np.float32)
        if n == 0:
            return out
        self._release()
        org = r.host_array("gather_org", 3 * nr, np.float32)
        dirs = r.host_array("gather_dir", 3 * nr, np.float32)
        bo, bd = r.host_buffer(org), r.host_buffer(dirs)
        sh = np.zeros(4, np.float32)
        sh[:3] = shift
        r.launch("gather_rays", nr, np.int32(nr), np.int32(lk), np.uint32(bounce), np.float32(eps), sh,
                 self._soa("gather_pos", pos), self._soa("gather_geo", geo),
                 r.upload("gather_key", np.ascontiguousarray(key, np.uint32)), self._sobol, bo, bd)
        views = []
        for buf in (bo, bd):
            arr, _ = cl.enqueue_map_buffer(r.queue, buf, cl.map_flags.READ, 0, (3, nr), np.float32,
                                           is_blocking=True)
            self._maps.append(arr)
            views.append(arr.T)
        prim = trace(*views)
        self._release()
        hits = r.scratch("gather_hits", 16 * nr)
        prim_buf = r.upload("gather_prim", np.ascontiguousarray(prim, np.int32))
        res = r.scratch("gather_out", out[0].nbytes)
        for g, atlas in enumerate(atlases):      # light is linear: each group's lookups on the same hits
            r.launch("gather_hits", nr, np.int32(nr), prim_buf, bo, bd, self._tri, self._tri_map, self._mapinfo,
                     atlas, hits)
            r.launch("gather_accumulate", n, np.int32(n), np.int32(lk), hits, res)
            r.read(res, out[g])
        return out

    def _release(self) -> None:
        for arr in self._maps:
            arr.base.release(self.runner.queue)
        self._maps = []

    def close(self) -> None:
        """Hand the mapped ray arrays back and drop the atlas (the runner outlives this)."""
        self._release()
        self._atlas = None
        self._groups = []

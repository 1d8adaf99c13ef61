"""Maps scene lights and texel samples to kernel buffers and calls the OpenCL kernels.

The kernels (``kernels/irradiance.cl``), in the order of the per-tile pipeline in bake.py:

    inside_rays, inside_votes   the buried-sample test's rays and back-face votes (Embree traces)
    contribution   (L, k) unshadowed lux per unit multiplier: I(w) max(0, n.d) / r^2
    pair_flags, count_flags, compact_flags  culling: each pair marked once (positive, and whether
                   ies_bake.culling proved it unoccluded), the rays needed per block, then the
                   codes of the pairs that need one, in order
    shadow_rays    origins / directions / tfar for the (light, sample) pairs that survived culling
    accumulate     per-texel mean over valid samples of sum_l contrib * multiplier * colour
    accumulate_groups  the same per light group (ies_bake.scene.groups), lights of the group only

``reference.NumpyBackend`` is the numpy twin with the same interface (``--device numpy``).
"""
from __future__ import annotations

import numpy as np

from ..visibility import hemisphere_directions, majority_inside
from .limits import PAIR_BLOCK, RAY_BATCH, cull_groups
from .pack import LightsPack, f4, out_view
from .runner import Runner


class OpenCLBackend:
    """Runs the kernels on one OpenCL device. Stateful per tile: ``load_samples`` uploads a
    tile's samples once for every kernel, and the last contribution stays on the device."""

    name = "opencl"

    def __init__(self, pack: LightsPack, device: str = "auto", runner: Runner | None = None):
        self.runner = runner or Runner(device)
        self.pack = pack
        r = self.runner
        self._light_pos = r.to_device(pack.position)
        self._light_rot = r.to_device(pack.light_from_world.reshape(-1, 4))
        self._light_grid = r.to_device(np.stack([pack.grid_offset, pack.grid_resolution], 1).astype(np.int32))
        self._grids = r.to_device(pack.grids)
        self._rgb = r.to_device(pack.rgb)
        self._k = 0
        # zero-copy state: the ray arrays mapped for the host until the next kernel writes them,
        # and the mapped contribution (array, buffer) held until a kernel uses it
        self._maps: list = []
        self._contrib = None
        self._cbuf = None                # device buffer of the last contribution
        self._ends = np.zeros(0, np.int64)
        self._base = None
        self._flags = None               # (L * k) uchar marks of the last cull (pair_flags)
        self.rays_saved = 0              # positive pairs of the last cull proven unoccluded
        # inside test: the hemisphere direction set (n_rays, buffer) and the face normals of the
        # visibility object last used (vis, buffer), uploaded once
        self._inside_dirs = None
        self._faces = None

    @property
    def description(self) -> dict:
        return {"backend": "opencl", **self.runner.description}

    def load_samples(self, positions: np.ndarray, normals: np.ndarray, geo_normals: np.ndarray,
                     magnitudes: np.ndarray | None = None) -> None:
        """positions, normals, geo_normals : (k, 3) float32, metres / unit, scene frame;
        magnitudes : (k,) float32 metres, the largest coordinate magnitude of each sample's
        triangle corners (visibility.triangle_magnitudes), which the ray offsets' error bound
        needs; None: zeros, i.e. triangles no larger than their samples' own coordinates."""
        self._k = k = int(positions.shape[0])
        self._pos, self._nrm, self._geo = (self._samples_soa(name, a, k) for name, a in
                                           (("pos", positions), ("nrm", normals), ("geo", geo_normals)))
        mag = np.zeros(k, np.float32) if magnitudes is None else np.asarray(magnitudes, np.float32)
        if mag.shape != (k,):
            raise ValueError(f"magnitudes must be ({k},), got {mag.shape}")
        self._mag = self.runner.upload("samples_mag", mag)

    def _samples_soa(self, name: str, a: np.ndarray, k: int):
        """A device buffer holding ``a`` (k, 3) as (3, k) float32: host memory the kernels read in
        place (CL_MEM_USE_HOST_PTR), kept per ``name`` and grown as needed, filled through a map
        so no upload copies it a second time."""
        cl, r = self.runner.cl, self.runner
        buf = self._host_buffer(r.host_array(f"samples_{name}", max(3 * k, 3), np.float32))
        if k:
            view, _ = cl.enqueue_map_buffer(r.queue, buf, cl.map_flags.WRITE_INVALIDATE_REGION, 0, (3, k),
                                            np.float32, is_blocking=True)
            view[...] = np.asarray(a).T
            view.base.release(r.queue)
        return buf

    def contribution(self, out: np.ndarray | None = None, valid: np.ndarray | None = None, *,
                     host: bool = True) -> np.ndarray | None:
        """(L, k) float32 lux per unit multiplier, unshadowed, for the loaded samples; 0 for
        samples with ``valid`` (k,) bool False. ``out``: an optional C-contiguous float32 array of
        at least L * k elements to fill (a view is returned). The result stays on the device for
        :meth:`cull`, :meth:`block_rays`, :meth:`map_contribution` and :meth:`accumulate`; with
        ``host=False`` it is only there (nothing is returned or copied)."""
        r, k, L = self.runner, self._k, self.pack.count
        res = out_view(out, (L, k)) if host else None
        self._release_contrib()
        self._cbuf = None
        if L == 0 or k == 0:
            return res
        ok = np.ones(k, bool) if valid is None else np.ascontiguousarray(valid, dtype=bool)
        if not host:      # host memory the device works in place, for map_contribution
            buf = self._host_buffer(r.host_array("contrib", L * k, np.float32))
        elif out is None:
            buf = r.scratch("contrib", 4 * L * k)
        else:
            buf = self._host_buffer(out)
        r.launch("contribution", k, np.int32(k), np.int32(L), self._pos, self._nrm, self._light_pos,
                 self._light_rot, self._light_grid, self._grids, r.upload("valid", ok.view(np.uint8)), buf,
                 rows=L)
        self._cbuf = buf
        if not host:
            return None
        if out is None:
            return r.read(buf, res)
        # written in place into ``out``, and mapped for the host until the next kernel uses it
        cl = r.cl
        arr, _ = cl.enqueue_map_buffer(r.queue, buf, cl.map_flags.READ | cl.map_flags.WRITE, 0, (L, k),
                                       np.float32, is_blocking=True)
        self._contrib = (arr, buf)
        return arr

    def map_contribution(self) -> np.ndarray:
        """The last contribution as a writable host view, (L * k,) float32 light-major, valid until
        the next kernel runs (every method that launches one takes it back): the bake zeroes
        occluded pairs through it from the tracing threads. Requires ``contribution(host=False)``
        or ``out=`` (host memory); a scratch result is copied to the host instead."""
        r, n = self.runner, self._k * self.pack.count
        if self._contrib is not None:
            return self._contrib[0].reshape(-1)
        if self._cbuf is None or n == 0:
            return np.zeros(0, np.float32)
        cl = r.cl
        arr, _ = cl.enqueue_map_buffer(r.queue, self._cbuf, cl.map_flags.READ | cl.map_flags.WRITE, 0, (n,),
                                       np.float32, is_blocking=True)
        self._contrib = (arr, self._cbuf)
        return arr

    def cull(self, exact=None) -> np.ndarray:
        """Pairs of the last contribution that need a shadow ray, per culling block (the pairs of
        :data:`PAIR_BLOCK` consecutive samples with one light, :func:`cull_groups`), counted on the
        device: returns their running total (nb,) int64, i.e. ends[b] = shadow rays of blocks
        0..b; the rays of blocks [b0, b1) are then built by :meth:`block_rays` in pair order.
        Culled pairs (zero contribution: back-facing, zero candela, invalid sample) never get a
        ray, nor do the positive pairs that exact culling proved unoccluded: ``exact`` =
        (block_of (k,) int32, clear (L, nb) bool) from ies_bake.culling, or None; their count is
        left in :attr:`rays_saved`. Each pair is marked once (pair_flags); counting and
        compacting read the one-byte marks, not the contribution, so the contribution may stay
        mapped for the host from here on (:meth:`map_contribution`)."""
        r = self.runner
        k, L = self._k, self.pack.count
        groups = cull_groups(k)
        nb = L * groups
        self._release_contrib()                  # pair_flags reads it
        self.rays_saved = 0
        if nb == 0 or self._cbuf is None:
            self._ends = np.zeros(0, np.int64)
            return self._ends
        if exact is None:          # one code path: every sample in block 0, nothing proven
            block_of, clear = np.zeros(k, np.int32), np.zeros((L, 1), np.int32)
        else:
            block_of, clear = np.asarray(exact[0], np.int32), np.asarray(exact[1]).astype(np.int32)
        self._flags = r.scratch("cull_flags", L * k)
        r.launch("pair_flags", k, np.int32(k), np.int32(clear.shape[1]), self._cbuf,
                 r.upload("cull_block_of", block_of), r.upload("cull_clear", clear), self._flags, rows=L)
        counts = np.empty(nb, np.int32)
        saved = np.empty(nb, np.int32)
        cbuf = r.scratch("counts", counts.nbytes)
        sbuf = r.scratch("saved", saved.nbytes)
        r.launch("count_flags", nb, np.int32(nb), np.int32(groups), np.int32(PAIR_BLOCK), np.int32(k),
                 self._flags, cbuf, sbuf)
        r.read(cbuf, counts)
        if exact is not None:
            r.read(sbuf, saved)
            self.rays_saved = int(saved.sum(dtype=np.int64))
        ends = np.cumsum(counts, dtype=np.int64)
        self._base = r.upload("ray_base", (ends - counts).astype(np.int32))
        self._ends = ends
        return ends

    def block_rays(self, b0: int, b1: int, bias: float = 0.0, out=None):
        """Shadow rays of the positive pairs in blocks [b0, b1) (after :meth:`cull`), in pair order.
        Returns (codes (n,) int32 pair indices light * k + sample, origins (n, 3), unit directions
        (n, 3), tfar (n,)) as :meth:`shadow_rays` builds them (``bias`` as there). ``out``: optional (origins,
        directions, tfar, codes) arrays with room for n rays, filled and returned as views
        (default: the runner's own ray arrays). The views are valid until the next kernel call.
        Neither kernel reads the contribution, so a mapping of it (:meth:`map_contribution`)
        stays valid across the batches of a tile."""
        r, k = self.runner, self._k
        ends = self._ends
        first = int(ends[b0 - 1]) if b0 > 0 else 0
        n = int(ends[b1 - 1]) - first if b1 > b0 else 0
        self._release_maps()
        if n == 0:
            z = np.zeros((0, 3), np.float32)
            return np.zeros(0, np.int32), z, z.copy(), np.zeros(0, np.float32)
        if out is None:     # the runner's ray arrays: the returned views must outlive this call
            out = (r.host_array("ray_org", 3 * n, np.float32), r.host_array("ray_dir", 3 * n, np.float32),
                   r.host_array("ray_tfar", n, np.float32), r.host_array("ray_code", n, np.int32))
        bufs = [self._host_buffer(a) for a in out]
        r.launch("compact_flags", b1 - b0, np.int32(b0), np.int32(b1 - b0), np.int32(cull_groups(k)),
                 np.int32(PAIR_BLOCK), np.int32(k), np.int32(first), self._flags, self._base, bufs[3])
        r.launch("shadow_rays", n, np.int32(n), np.int32(k), np.float32(bias or 0.0), bufs[3], self._pos,
                 self._geo, self._mag, self._light_pos, *bufs[:3])
        org, dirs, tfar, codes = self._map_rays(bufs, n, 2, dtypes=(np.float32,) * 3 + (np.int32,))
        return codes, org, dirs, tfar

    def _release_contrib(self):
        held = self._contrib
        if held is not None:
            held[0].base.release(self.runner.queue)
            self._contrib = None
        return held

    def shadow_rays(self, pairs: np.ndarray, bias: float = 0.0, out=None):
        """pairs : (n,) int32 light-major codes light * k + sample. Returns origins (n, 3), unit
        directions (n, 3) and tfar (n,), float32, metres, scene frame. bias : the shadow bias, a
        fixed origin offset (and tfar shortening) in metres, or 0 / None for each ray's own error
        bound (visibility.offset_ray_origin, end_offset). ``out``: optional (origins, directions, tfar) float32 arrays with room for n rays,
        filled and returned as views. The vectors are (n, 3) views of (3, n) structure-of-arrays
        memory (not C-contiguous; numpy and embreex take any strides)."""
        r, n = self.runner, int(pairs.shape[0])
        org = out_view(None if out is None else out[0], (n, 3))
        dirs = out_view(None if out is None else out[1], (n, 3))
        tfar = out_view(None if out is None else out[2], (n,))
        self._release_maps()
        if n == 0:
            return org, dirs, tfar
        if out is not None:
            # the kernel writes straight into the caller's arrays (CL_MEM_USE_HOST_PTR; on a CPU
            # device no copy at all), which stay mapped for the host until the next call
            bufs = [self._host_buffer(a) for a in out[:3]]
        else:
            bufs = [r.scratch("org", org.nbytes), r.scratch("dir", dirs.nbytes), r.scratch("tfar", tfar.nbytes)]
        r.launch("shadow_rays", n, np.int32(n), np.int32(self._k), np.float32(bias or 0.0),
                 r.upload("pairs", pairs.astype(np.int32, copy=False)), self._pos, self._geo, self._mag,
                 self._light_pos, *bufs)
        if out is None:
            org3, dirs3 = np.empty((3, n), np.float32), np.empty((3, n), np.float32)
            return r.read(bufs[0], org3).T, r.read(bufs[1], dirs3).T, r.read(bufs[2], tfar)
        return self._map_rays(bufs, n, 2)

    def inside(self, vis, n_rays: int, out=None, skip=None) -> np.ndarray:
        """Which loaded samples are buried in geometry, (k,) bool: the rule and direction set of
        ``vis.inside`` (visibility.py, the numpy twin), with rays built and back-face votes
        counted in kernels and only the tracing left to ``vis`` (Embree closest hit).

        vis : an EmbreeVisibility / BruteForceVisibility of the scene (origins are offset by each
        sample's own error bound, the inside offset, as ``vis.inside`` does); out : optional (origins, directions) float32 arrays of
        (c, 3) rays each to build rays into (zero-copy), as for :meth:`shadow_rays`; skip :
        optional (k,) bool, samples proven outside (visibility.majority_inside).
        """
        r, k, n_rays = self.runner, self._k, int(n_rays)
        if n_rays < 1:
            raise ValueError(f"n_rays must be >= 1, got {n_rays}")
        if k == 0 or vis.n_triangles == 0:
            return np.zeros(k, bool)
        if self._inside_dirs is None or self._inside_dirs[0] != n_rays:
            self._inside_dirs = (n_rays, r.to_device(f4(hemisphere_directions(n_rays).astype(np.float32))))
        if self._faces is None or self._faces[0] is not vis:
            self._faces = (vis, r.to_device(f4(vis.face_normals.astype(np.float32))))
        local, faces = self._inside_dirs[1], self._faces[1]
        if out is None:
            out = (r.host_array("ray_org", RAY_BATCH * 3, np.float32), r.host_array("ray_dir", RAY_BATCH * 3, np.float32))
        capacity = min(a.size // 3 for a in out[:2])

        def back_hits(idx, j0, j1):
            m = j1 - j0
            counts = np.empty(idx.shape[0], np.int32)
            step = max(1, capacity // m)
            for a in range(0, idx.shape[0], step):
                sel = idx[a:a + step]
                n_sel = sel.shape[0]
                self._release_maps()
                bufs = [self._host_buffer(arr) for arr in out[:2]]
                r.launch("inside_rays", n_sel, np.int32(n_sel), np.int32(m), np.int32(k), np.int32(j0),
                         r.upload("inside_sel", sel.astype(np.int32)), self._pos, self._geo, self._mag, local,
                         *bufs, rows=m)
                org, dirs = self._map_rays(bufs, m * n_sel, 2)
                prim = vis.closest_shifted(org, dirs)
                votes = r.scratch("inside_votes", 4 * n_sel)
                r.launch("inside_votes", n_sel, np.int32(n_sel), np.int32(m),
                         r.upload("inside_prim", prim.astype(np.int32, copy=False)), bufs[1], faces, votes)
                r.read(votes, counts[a:a + n_sel])
            return counts

        return majority_inside(k, n_rays, back_hits, skip)

    def _map_rays(self, bufs, n: int, vectors: int, dtypes=None) -> tuple:
        """Map ray buffers for the host (read) until the next kernel writes them: the first
        ``vectors`` hold (3, n) structure-of-arrays vectors, returned as (n, 3) views, the rest
        (n,) scalars (float32 unless ``dtypes`` says otherwise)."""
        cl, r = self.runner.cl, self.runner
        mapped, views = [], []
        for b, buf in enumerate(bufs):
            shape = (3, n) if b < vectors else (n,)
            dtype = np.float32 if dtypes is None else dtypes[b]
            arr, _ = cl.enqueue_map_buffer(r.queue, buf, cl.map_flags.READ, 0, shape, dtype,
                                           is_blocking=True)
            mapped.append(arr)
            views.append(arr.T if b < vectors else arr)
        self._maps = mapped
        return tuple(views)

    def _host_buffer(self, array: np.ndarray):
        """A device buffer over ``array``'s memory (see Runner.host_buffer)."""
        return self.runner.host_buffer(array)

    def _release_maps(self) -> None:
        for arr in self._maps:
            arr.base.release(self.runner.queue)
        self._maps = []

    def close(self) -> None:
        """Hand every host mapping back (a pooled runner's buffers outlive this backend)."""
        self._release_maps()
        self._release_contrib()

    def accumulate(self, start: np.ndarray, valid: np.ndarray, contrib: np.ndarray | None = None,
                   weight: np.ndarray | None = None) -> np.ndarray:
        """start : (t+1,) int32 sample offsets per texel; valid : (k,) bool; contrib : (L, k)
        float32 with occluded pairs zeroed, or None for the device's own (the last contribution
        with the occluded pairs zeroed through map_contribution); weight : (k,) float32 covered texel fraction per sample (None: 1).
        Returns (t, 4) float32: RGB lux (mean over valid samples), sum of valid weights."""
        r = self.runner
        t = int(start.shape[0]) - 1
        out = np.empty((t, 4), np.float32)
        if t <= 0:
            return out
        buf = r.scratch("texels", out.nbytes)
        held = self._contrib
        if contrib is None:
            self._release_contrib()
            contrib_buf = self._cbuf
        elif held is not None and contrib is held[0]:
            self._release_contrib()      # unmapping makes the host's edits visible to the device
            contrib_buf = held[1]
        else:
            contrib_buf = r.upload("contrib_in", contrib)
        w = np.ones(self._k, np.float32) if weight is None else np.asarray(weight, np.float32)
        r.launch("accumulate", t, np.int32(t), np.int32(self._k), np.int32(self.pack.count),
                 r.upload("start", start.astype(np.int32, copy=False)),
                 r.upload("valid", np.ascontiguousarray(valid, dtype=bool).view(np.uint8)),
                 r.upload("weight", w), contrib_buf, self._rgb, buf)
        return r.read(buf, out)

    def accumulate_groups(self, start: np.ndarray, valid: np.ndarray, members,
                          contrib: np.ndarray | None = None) -> np.ndarray:
        """Per light group, :meth:`accumulate`'s RGB over the group's lights only. start, valid,
        contrib : as for accumulate (None: the device's own contribution, occluded pairs zeroed);
        members : (group_start (G+1,) int32, group_lights (n,) int32),
        :meth:`ies_bake.scene.groups.LightGroups.members`. Returns (G, t, 3) float32 lux."""
        r = self.runner
        gstart, glights = members
        G, t = int(gstart.shape[0]) - 1, int(start.shape[0]) - 1
        out = np.zeros((G, max(t, 0), 4), np.float32)
        if t <= 0 or G <= 0 or (contrib is None and self._cbuf is None):
            return out[..., :3]
        if contrib is None:
            self._release_contrib()       # unmapped: the host's zeroed pairs are the device's
            contrib_buf = self._cbuf
        else:
            contrib_buf = r.upload("contrib_in", np.ascontiguousarray(contrib, np.float32))
        buf = r.scratch("group_texels", out.nbytes)
        r.launch("accumulate_groups", t, np.int32(t), np.int32(self._k),
                 r.upload("start", start.astype(np.int32, copy=False)),
                 r.upload("valid", np.ascontiguousarray(valid, dtype=bool).view(np.uint8)),
                 contrib_buf, self._rgb, r.upload("group_start", np.ascontiguousarray(gstart, np.int32)),
                 r.upload("group_lights", np.ascontiguousarray(glights, np.int32)), buf, rows=G)
        return r.read(buf, out)[..., :3]

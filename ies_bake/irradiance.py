"""Maps scene lights and texel samples to kernel buffers and calls the OpenCL kernels.

Three kernels (``kernels/irradiance.cl``), one per stage of the per-tile pipeline in bake.py:

    contribution   (L, k) unshadowed lux per unit multiplier: I(w) max(0, n.d) / r^2
    shadow_rays    origins / directions / tfar for the (light, sample) pairs that survived culling
    accumulate     per-texel mean over valid samples of sum_l contrib * multiplier * colour

``reference.NumpyBackend`` is the numpy twin with the same interface (``--device numpy``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .runner import Runner


@dataclass
class LightsPack:
    """The lights of a bake as flat float32 arrays (only lights that can emit).

    position : (L, 4) float32, metres, world (w = 0)
    light_from_world : (L, 3, 4) float32, rows of the rotation taking world vectors to light frame
    grid_offset, grid_resolution : (L,) int32 into ``grids`` / the octahedral size R
    grids : (G,) float32 candela, every distinct profile's ProfileGrid.values flattened once
    rgb : (L, 4) float32, multiplier * colour (w = 0)
    source_index : (L,) int, index of each packed light in Scene.lights
    profile_grids : list of ProfileGrid, one per packed light (shared objects), for the numpy twin
    """

    position: np.ndarray
    light_from_world: np.ndarray
    grid_offset: np.ndarray
    grid_resolution: np.ndarray
    grids: np.ndarray
    rgb: np.ndarray
    source_index: np.ndarray
    profile_grids: list

    @property
    def count(self) -> int:
        return int(self.position.shape[0])


def pack_lights(lights, grid_for) -> LightsPack:
    """Pack the lights that can contribute. ``grid_for(light)`` returns its ProfileGrid; grids of
    lights sharing a profile (same object) are stored once."""
    keep = [i for i, l in enumerate(lights) if l.multiplier > 0 and float(np.max(l.color)) > 0]
    offsets: dict[int, int] = {}
    chunks, total = [], 0
    pos = np.zeros((len(keep), 4), np.float32)
    rot = np.zeros((len(keep), 3, 4), np.float32)
    goff = np.zeros(len(keep), np.int32)
    gres = np.zeros(len(keep), np.int32)
    rgb = np.zeros((len(keep), 4), np.float32)
    grids_per_light = []
    for n, i in enumerate(keep):
        light = lights[i]
        grid = grid_for(light)
        if id(grid) not in offsets:
            offsets[id(grid)] = total
            flat = np.ascontiguousarray(grid.values, dtype=np.float32).ravel()
            chunks.append(flat)
            total += flat.size
        pos[n, :3] = light.position
        rot[n, :, :3] = np.asarray(light.world_from_light, np.float64).T  # orthonormal: inverse = T
        goff[n] = offsets[id(grid)]
        gres[n] = grid.resolution
        rgb[n, :3] = light.multiplier * np.clip(np.asarray(light.color, np.float64), 0.0, 1.0)
        grids_per_light.append(grid)
    if total >= 2**31:
        raise ValueError("profile grids exceed 2^31 floats; lower profile_resolution")
    grids = np.concatenate(chunks) if chunks else np.zeros(1, np.float32)
    return LightsPack(pos, rot, goff, gres, grids, rgb, np.asarray(keep, np.int64), grids_per_light)


def _f4(a: np.ndarray) -> np.ndarray:
    """(k, 3) -> (k, 4) float32: OpenCL float4 is 16 bytes, a numpy (k, 3) row is 12."""
    out = np.zeros((a.shape[0], 4), np.float32)
    out[:, :3] = a
    return out


class OpenCLBackend:
    """Runs the three kernels on one OpenCL device. Stateful per tile: ``load_samples`` uploads a
    tile's samples once for both ``contribution`` and ``shadow_rays``."""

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
        # zero-copy state: device buffers over caller arrays (by id, kept with the array), the ray
        # arrays mapped for the host until the next shadow_rays call, and the mapped contribution
        # (array, buffer) held until accumulate hands it back to the device
        self._host_buffers: dict[int, tuple] = {}
        self._maps: list = []
        self._contrib = None

    @property
    def description(self) -> dict:
        return {"backend": "opencl", **self.runner.description}

    def load_samples(self, positions: np.ndarray, normals: np.ndarray, geo_normals: np.ndarray) -> None:
        """positions, normals, geo_normals : (k, 3) float32, metres / unit, world."""
        r = self.runner
        self._k = int(positions.shape[0])
        self._pos = r.upload("pos", _f4(positions))
        self._nrm = r.upload("nrm", _f4(normals))
        self._geo = r.upload("geo", _f4(geo_normals))

    def contribution(self, out: np.ndarray | None = None) -> np.ndarray:
        """(L, k) float32 lux per unit multiplier, unshadowed, for the loaded samples. ``out``: an
        optional C-contiguous float32 array of at least L * k elements to fill (a view is returned)."""
        r, k, L = self.runner, self._k, self.pack.count
        res = _out_view(out, (L, k))
        self._release_contrib()
        if L == 0 or k == 0:
            return res
        buf = r.scratch("contrib", res.nbytes) if out is None else self._host_buffer(out)
        r.launch("contribution", k, np.int32(k), np.int32(L), self._pos, self._nrm,
                 self._light_pos, self._light_rot, self._light_grid, self._grids, buf, rows=L)
        if out is None:
            return r.read(buf, res)
        # written in place into ``out``; mapped for the host (read and write: the bake zeroes the
        # occluded pairs) until accumulate() hands the same memory back to the device
        cl = r.cl
        arr, _ = cl.enqueue_map_buffer(r.queue, buf, cl.map_flags.READ | cl.map_flags.WRITE, 0, (L, k),
                                       np.float32, is_blocking=True)
        self._contrib = (arr, buf)
        return arr

    def _release_contrib(self):
        held = self._contrib
        if held is not None:
            held[0].base.release(self.runner.queue)
            self._contrib = None
        return held

    def shadow_rays(self, pairs: np.ndarray, eps: float, out=None, shift=None):
        """pairs : (n,) int32 light-major codes light * k + sample. Returns origins (n, 3), unit
        directions (n, 3) and tfar (n,), float32, metres, world (origins minus ``shift`` (3,) when
        given). ``out``: optional (origins, directions, tfar) arrays with room for n rays, filled
        and returned as views."""
        r, n = self.runner, int(pairs.shape[0])
        org = _out_view(None if out is None else out[0], (n, 3))
        dirs = _out_view(None if out is None else out[1], (n, 3))
        tfar = _out_view(None if out is None else out[2], (n,))
        self._release_maps()
        if n == 0:
            return org, dirs, tfar
        if out is not None:
            # the kernel writes straight into the caller's arrays (CL_MEM_USE_HOST_PTR; on a CPU
            # device no copy at all), which stay mapped for the host until the next call
            bufs = [self._host_buffer(a) for a in out]
        else:
            bufs = [r.scratch("org", org.nbytes), r.scratch("dir", dirs.nbytes), r.scratch("tfar", tfar.nbytes)]
        sh = np.zeros(4, np.float32)
        if shift is not None:
            sh[:3] = shift
        r.launch("shadow_rays", n, np.int32(n), np.int32(self._k), np.float32(eps), sh,
                 r.upload("pairs", pairs.astype(np.int32, copy=False)), self._pos, self._geo,
                 self._light_pos, *bufs)
        if out is None:
            return r.read(bufs[0], org), r.read(bufs[1], dirs), r.read(bufs[2], tfar)
        cl = r.cl
        mapped = []
        for buf, shape in zip(bufs, ((n, 3), (n, 3), (n,))):
            arr, _ = cl.enqueue_map_buffer(r.queue, buf, cl.map_flags.READ, 0, shape, np.float32,
                                           is_blocking=True)
            mapped.append(arr)
        self._maps = mapped
        return tuple(mapped)

    def _host_buffer(self, array: np.ndarray):
        """A device buffer over ``array``'s memory (kept with the array, so its id stays unique)."""
        cache = self._host_buffers
        hit = cache.get(id(array))
        if hit is None or hit[0] is not array:
            cl = self.runner.cl
            buf = cl.Buffer(self.runner.context, cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR, hostbuf=array)
            hit = cache[id(array)] = (array, buf)
        return hit[1]

    def _release_maps(self) -> None:
        for arr in self._maps:
            arr.base.release(self.runner.queue)
        self._maps = []

    def accumulate(self, start: np.ndarray, valid: np.ndarray, contrib: np.ndarray) -> np.ndarray:
        """start : (t+1,) int32 sample offsets per texel; valid : (k,) bool; contrib : (L, k)
        float32 with occluded pairs zeroed. Returns (t, 4) float32: RGB lux, valid-sample count."""
        r = self.runner
        t = int(start.shape[0]) - 1
        out = np.empty((t, 4), np.float32)
        if t <= 0:
            return out
        buf = r.scratch("texels", out.nbytes)
        held = self._contrib
        if held is not None and contrib is held[0]:
            self._release_contrib()      # unmapping makes the host's edits visible to the device
            contrib_buf = held[1]
        else:
            contrib_buf = r.upload("contrib_in", contrib)
        r.launch("accumulate", t, np.int32(t), np.int32(self._k), np.int32(self.pack.count),
                 r.upload("start", start.astype(np.int32, copy=False)),
                 r.upload("valid", valid.astype(np.uint8)), contrib_buf, self._rgb, buf)
        return r.read(buf, out)


def _out_view(out: np.ndarray | None, shape: tuple) -> np.ndarray:
    """A C-contiguous float32 array of ``shape``: a view of ``out``'s first elements, or new."""
    size = int(np.prod(shape))
    if out is None:
        return np.empty(shape, np.float32)
    if out.dtype != np.float32 or not out.flags.c_contiguous or out.size < size:
        raise ValueError(f"out must be C-contiguous float32 with >= {size} elements")
    return out.reshape(-1)[:size].reshape(shape)


def make_backend(pack: LightsPack, device: str = "auto"):
    """``device == "numpy"`` gives the numpy twin, anything else an OpenCL device selector."""
    if device == "numpy":
        from .reference import NumpyBackend

        return NumpyBackend(pack)
    return OpenCLBackend(pack, device)

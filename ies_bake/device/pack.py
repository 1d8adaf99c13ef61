"""Scene lights -> flat float32 arrays for the kernels (:class:`LightsPack`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BakeError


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
            size = int(np.size(grid.values))
            if total + size >= 2**31:       # checked before copying: the offsets are int32
                raise BakeError(None, "--profile-resolution", f"the profile grids need more than 2^31 floats "
                                f"({len(offsets) + 1} distinct grids), more than the kernels address; "
                                "lower --profile-resolution")
            offsets[id(grid)] = total
            chunks.append(np.ascontiguousarray(grid.values, dtype=np.float32).ravel())
            total += size
        pos[n, :3] = light.position
        rot[n, :, :3] = np.asarray(light.world_from_light, np.float64).T  # orthonormal: inverse = T
        goff[n] = offsets[id(grid)]
        gres[n] = grid.resolution
        rgb[n, :3] = light.multiplier * np.clip(np.asarray(light.color, np.float64), 0.0, 1.0)
        grids_per_light.append(grid)
    grids = np.concatenate(chunks) if chunks else np.zeros(1, np.float32)
    return LightsPack(pos, rot, goff, gres, grids, rgb, np.asarray(keep, np.int64), grids_per_light)


def f4(a: np.ndarray) -> np.ndarray:
    """(k, 3) -> (k, 4) float32: OpenCL float4 is 16 bytes, a numpy (k, 3) row is 12."""
    out = np.zeros((a.shape[0], 4), np.float32)
    out[:, :3] = a
    return out


def out_view(out: np.ndarray | None, shape: tuple) -> np.ndarray:
    """A C-contiguous float32 array of ``shape``: a view of ``out``'s first elements, or new."""
    size = int(np.prod(shape))
    if out is None:
        return np.empty(shape, np.float32)
    if out.dtype != np.float32 or not out.flags.c_contiguous or out.size < size:
        raise ValueError(f"out must be C-contiguous float32 with >= {size} elements")
    return out.reshape(-1)[:size].reshape(shape)

"""The kernel-ready octahedral resampling of a profile (:class:`ProfileGrid`)."""
from __future__ import annotations

from dataclasses import dataclass
import functools

import numpy as np

from .frames import as_directions, photometric_from_light


# ----------------------------------------------------------------------------------------------
# Octahedral grid (kernel-ready form)
# ----------------------------------------------------------------------------------------------
def octahedral_from_direction(directions) -> np.ndarray:
    """Octahedral map coordinates of light-frame directions.

    directions : (n, 3) float, any non-zero length (zero reads as -Z).
    Returns (n, 2) float64 uv in [-1, 1]^2; the centre (0, 0) is -Z (nadir), the corners +Z.
    s = d / (|x|+|y|+|z|); lower hemisphere (s.z <= 0): uv = (s.x, s.y); upper: folded outwards,
    uv = ((1-|s.y|) sgn s.x, (1-|s.x|) sgn s.y) with sgn(0) = +1.
    """
    d = as_directions(directions)
    l1 = np.abs(d).sum(axis=1)
    l1 = np.where(l1 > 0.0, l1, 1.0)
    s = d / l1[:, None]
    sx, sy, sz = s[:, 0], s[:, 1], s[:, 2]
    sgx = np.where(sx >= 0.0, 1.0, -1.0)
    sgy = np.where(sy >= 0.0, 1.0, -1.0)
    upper = sz > 0.0
    u = np.where(upper, (1.0 - np.abs(sy)) * sgx, sx)
    v = np.where(upper, (1.0 - np.abs(sx)) * sgy, sy)
    return np.stack([u, v], axis=1)


def direction_from_octahedral(uv) -> np.ndarray:
    """Unit light-frame directions of octahedral coordinates (inverse of the above).

    uv : (n, 2) float in [-1, 1]^2. Returns (n, 3) float64 unit vectors.
    """
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must have shape (n, 2), got {uv.shape}")
    u, v = uv[:, 0], uv[:, 1]
    z = np.abs(u) + np.abs(v) - 1.0
    sgu = np.where(u >= 0.0, 1.0, -1.0)
    sgv = np.where(v >= 0.0, 1.0, -1.0)
    upper = z > 0.0
    x = np.where(upper, (1.0 - np.abs(v)) * sgu, u)
    y = np.where(upper, (1.0 - np.abs(u)) * sgv, v)
    d = np.stack([x, y, z], axis=1)
    return d / np.linalg.norm(d, axis=1)[:, None]


@functools.lru_cache(maxsize=8)
def grid_angles(r: int, photometric_type: str) -> tuple[np.ndarray, np.ndarray]:
    """Photometric angles (vertical, horizontal), each ((r+1)^2,) float64 degrees, read-only, of
    the nodes u_i = -1 + 2 i / r (i = 0..r) of an octahedral grid of r x r cells, row-major (row =
    v). The same for every profile of a type, so a bake with many profiles computes them once."""
    nodes = -1.0 + np.arange(r + 1) * (2.0 / r)
    uu, vv = np.meshgrid(nodes, nodes)  # row index = v, column index = u
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    vert, horiz = photometric_from_light(direction_from_octahedral(uv), photometric_type)
    vert.flags.writeable = False
    horiz.flags.writeable = False
    return vert, horiz


@dataclass(frozen=True)
class ProfileGrid:
    """A profile resampled once on the host: octahedral map of the light-frame sphere.

    values : (R+1, R+1) float32, candela with scale applied; row index = v, column index = u;
        values[j, i] is the intensity at the node (u_i, v_j), u_i = -1 + 2 i / R.
    resolution : int, R (cells per side).

    Why nodes, not cell centres: the octahedral map is L1, so along the photometric planes
    through the axis (u = 0, v = 0: the light frame's x = 0 and y = 0 planes) a profile is a
    function of |u| or |v|, with a kink there. Cell centres put those lines between two taps, and
    bilinear interpolation across the kink is wrong to first order (a cos^5 beam read 1.9 % low at
    45 degrees with R = 256); with nodes on the lines (R even) every tap pair lies on one side and
    the error is second order. The square's edges are nodes too, so no border cells are needed.
    """

    values: np.ndarray
    resolution: int

    def __post_init__(self):
        r = self.resolution
        if self.values.shape != (r + 1, r + 1) or self.values.dtype != np.float32:
            raise ValueError(f"ProfileGrid values must be ({r + 1}, {r + 1}) float32, got "
                             f"{self.values.shape} {self.values.dtype}")

    def lookup(self, directions) -> np.ndarray:
        """Bilinear lookup -- the numpy twin of the kernel's.

        directions : (n, 3) float, light frame. Returns (n,) float64 candela.
        fx = (u+1) R/2 in [0, R]; i0 = min(floor(fx), R-1); taps values[j0:j0+2, i0:i0+2].
        """
        uv = octahedral_from_direction(directions)
        r = self.resolution
        fx = np.clip((uv[:, 0] + 1.0) * (0.5 * r), 0.0, r)
        fy = np.clip((uv[:, 1] + 1.0) * (0.5 * r), 0.0, r)
        i0 = np.minimum(np.floor(fx).astype(np.int64), r - 1)
        j0 = np.minimum(np.floor(fy).astype(np.int64), r - 1)
        tx = fx - i0
        ty = fy - j0
        val = self.values.astype(np.float64)
        top = val[j0, i0] + tx * (val[j0, i0 + 1] - val[j0, i0])
        bot = val[j0 + 1, i0] + tx * (val[j0 + 1, i0 + 1] - val[j0 + 1, i0])
        return top + ty * (bot - top)

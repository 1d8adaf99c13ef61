"""numpy twins of the bounce kernels (``kernels/bounce.cl``), float32 like the kernels, and
:class:`BounceTwin`, the gather backend of ``--device numpy`` with the interface of
:class:`ies_bake.device.bounce.OpenCLBounce`. tests/test_bounce_kernels.py holds them together."""
from __future__ import annotations

import numpy as np

from ..indirect.qmc import mix32
from ..visibility import offset_ray_origin, position_error

_F = np.float32


def scene_magnitudes(tri) -> tuple[float, float]:
    """(extent, mag_max) of the gather triangles ``tri`` (F, 16) (layout of ``gather_hits``),
    float32 metres, scene frame: the longest edge (largest coordinate difference of two corners)
    and the largest coordinate magnitude of any corner. A point on a triangle has corners no
    larger than its own magnitude plus ``extent``, and none larger than ``mag_max``."""
    t = np.asarray(tri, np.float32)
    if t.shape[0] == 0:
        return 0.0, 0.0
    v0, e1, e2 = t[:, 0:3], t[:, 4:7], t[:, 8:11]
    extent = max(float(np.abs(e1).max()), float(np.abs(e2).max()), float(np.abs(e2 - e1).max()))
    mag = max(float(np.abs(v0).max()), float(np.abs(v0 + e1).max()), float(np.abs(v0 + e2).max()))
    return float(np.float32(extent)), float(np.float32(mag))


def gather_origin(p: np.ndarray, n: np.ndarray, eps: float, extent: float = 0.0,
                  mag_max: float = np.inf) -> np.ndarray:
    """Gather-ray origins, (n, 3) float32 metres: points off their surface along their unit
    geometric normals by their own error bound (visibility.offset_ray_origin with
    position_error, at the magnitude min(max_c |p_c| + extent, mag_max) bounding the corners of
    the point's triangle), or by ``eps`` metres when eps > 0 (twin of the kernel's
    ``ib_gather_origin``, the one place the offset is made)."""
    p, n = np.asarray(p, np.float32), np.asarray(n, np.float32)
    m = np.minimum(np.abs(p).max(axis=1) + _F(extent), _F(mag_max)) if p.size else np.zeros(0, _F)
    return offset_ray_origin(p, position_error(p, m), n, bias=float(eps) if eps > 0 else None)


def gather_rays(pos, geo, key, sobol, lk: int, bounce: int, eps: float, shift, extent: float = 0.0,
                mag_max: float = np.inf):
    """Twin of ``gather_rays``: origins (n K, 3) relative to ``shift`` and unit directions
    (n K, 3), float32, point-major (ray q = i K + j). pos/geo (n, 3) float32, key (n,) uint32,
    sobol (K/2, 2) uint32; eps, extent, mag_max as for :func:`gather_origin`."""
    pos, geo = np.asarray(pos, np.float32), np.asarray(geo, np.float32)
    K = 1 << lk
    j = np.arange(K)
    h = (j >> (lk - 1)).astype(np.uint32)
    s = j & ((K >> 1) - 1)
    with np.errstate(over="ignore"):
        salt = mix32(np.uint32(2) * np.uint32(bounce) + h + np.uint32(0x9E3779B9))     # (K,)
    seed = mix32(np.asarray(key, np.uint32)[:, None] ^ salt[None, :])                 # (n, K)
    sy = mix32(seed ^ np.uint32(0x68E31DA4))
    u1 = ((sobol[s, 0][None, :] ^ seed) >> np.uint32(8)).astype(_F) * _F(2.0 ** -24) + _F(2.0 ** -25)
    u2 = ((sobol[s, 1][None, :] ^ sy) >> np.uint32(8)).astype(_F) * _F(2.0 ** -24) + _F(2.0 ** -25)
    r = np.sqrt(u1)
    phi = _F(2.0 * np.pi) * u2
    lx, ly = r * np.cos(phi), r * np.sin(phi)
    lz = np.sqrt(np.maximum(_F(0), _F(1) - u1))
    nx, ny, nz = (geo[:, c:c + 1] for c in range(3))
    sg = np.where(nz >= 0, _F(1), _F(-1))
    a = _F(-1) / (sg + nz)
    b = nx * ny * a
    t = (_F(1) + sg * nx * nx * a, sg * b, -sg * nx)
    bt = (b, sg + ny * ny * a, -ny)
    n3 = (nx, ny, nz)
    d = np.stack([t[c] * lx + bt[c] * ly + n3[c] * lz for c in range(3)], axis=-1).reshape(-1, 3)
    o = gather_origin(pos, geo, eps, extent, mag_max) - np.asarray(shift, np.float32)[:3]
    return np.repeat(o, K, axis=0).astype(np.float32), d.astype(np.float32)


def gather_hits(prim, org, dirs, tri, tri_map, maps, atlas) -> np.ndarray:
    """Twin of ``gather_hits``: (n, 4) float32 radiosity R, G, B seen by each ray (0 for misses,
    back faces and edge-on hits) and 1 for back-face hits. Layouts as in the kernel."""
    prim = np.asarray(prim, np.int64)
    n = prim.shape[0]
    out = np.zeros((n, 4), np.float32)
    hit = np.flatnonzero(prim >= 0)
    if hit.size == 0:
        return out
    f = prim[hit]
    t = np.asarray(tri, np.float32)[f]
    d = np.asarray(dirs, np.float32)[hit]
    o = np.asarray(org, np.float32)[hit]
    e1, e2 = t[:, 4:7], t[:, 8:11]
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    front = det > 0
    out[hit, 3] = (det < 0).astype(np.float32)
    inv = np.divide(_F(1), det, out=np.zeros_like(det), where=front)
    s = o - t[:, 0:3]
    b1 = np.clip(np.einsum("ij,ij->i", s, p) * inv, 0, 1)
    b2 = np.clip(np.einsum("ij,ij->i", d, np.cross(s, e1)) * inv, 0, 1)
    tot = b1 + b2
    over = tot > 1
    b1 = np.where(over, b1 / np.where(over, tot, 1), b1)
    b2 = np.where(over, b2 / np.where(over, tot, 1), b2)
    u = t[:, 3] + b1 * (t[:, 11] - t[:, 3]) + b2 * (t[:, 13] - t[:, 3])
    v = t[:, 7] + b1 * (t[:, 12] - t[:, 7]) + b2 * (t[:, 14] - t[:, 7])
    m = np.asarray(tri_map, np.int64)[f]
    mp = np.asarray(maps, np.int64)
    off, W, H = mp[m, 0], mp[m, 1], mp[m, 2]
    x = np.clip(u * W.astype(_F) - _F(0.5), 0, (W - 1).astype(_F))
    y = np.clip(v * H.astype(_F) - _F(0.5), 0, (H - 1).astype(_F))
    x0, y0 = x.astype(np.int64), y.astype(np.int64)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = (x - x0).astype(_F), (y - y0).astype(_F)
    A = np.asarray(atlas, np.float32)
    rgb = ((1 - fx) * (1 - fy))[:, None] * A[off + y0 * W + x0, :3] \
        + (fx * (1 - fy))[:, None] * A[off + y0 * W + x1, :3] \
        + ((1 - fx) * fy)[:, None] * A[off + y1 * W + x0, :3] \
        + (fx * fy)[:, None] * A[off + y1 * W + x1, :3]
    out[hit, :3] = np.where(front[:, None], rgb, 0)
    return out


def gather_accumulate(hits, lk: int) -> np.ndarray:
    """Twin of ``gather_accumulate``: hits (n K, 4) -> (n, 8) float32 (mean RGB lux, back-face
    share, half-difference RGB, 0)."""
    K = 1 << lk
    h = np.asarray(hits, np.float64).reshape(-1, K, 4)
    a, b = h[:, :K // 2].sum(axis=1), h[:, K // 2:].sum(axis=1)
    out = np.zeros((h.shape[0], 8), np.float32)
    out[:, :3] = (a[:, :3] + b[:, :3]) / K
    out[:, 3] = (a[:, 3] + b[:, 3]) / K
    out[:, 4:7] = 0.5 * (a[:, :3] - b[:, :3]) / (K // 2)
    return out


def gather_lookup(prim, org, dirs, tri, tri_map, maps, atlases, lk: int) -> np.ndarray:
    """Twin of ``gather_hits`` on stacked atlases followed by ``gather_accumulate`` (2-D, a row
    an atlas): (A, n, 8) float32, :func:`gather_accumulate` of :func:`gather_hits` for each of
    the A atlases ``atlases`` (each (texels, 4)) on the same hits (the kernel finds each hit's
    taps once for all of them; the values are the same)."""
    return np.stack([gather_accumulate(gather_hits(prim, org, dirs, tri, tri_map, maps, a), lk)
                     for a in atlases])


class BounceTwin:
    """The gather backend in numpy (``--device numpy``); see OpenCLBounce for the interface."""

    name = "numpy"

    def __init__(self, sobol: np.ndarray, lk: int):
        self.sobol, self.lk = np.asarray(sobol, np.uint32), int(lk)
        self._slots: dict = {}          # slot -> (origins, directions) awaiting their lookup
        self.extent, self.mag_max = 0.0, float(np.inf)       # until set_scene

    def set_scene(self, tri, tri_map, maps) -> None:
        self.tri, self.tri_map, self.maps = tri, tri_map, maps
        self.groups = []
        self.extent, self.mag_max = scene_magnitudes(tri)

    def set_atlas(self, atlas, groups=()) -> None:
        self.atlas, self.groups = atlas, list(groups)

    def gather(self, pos, geo, key, bounce: int, eps: float, shift, trace, *, groups: bool = False) -> np.ndarray:
        org, dirs = self.rays(0, pos, geo, key, bounce, eps, shift)
        return self.lookup(0, trace(org, dirs), int(np.asarray(pos).shape[0]), groups=groups)

    def gather_groups(self, pos, geo, key, bounce: int, eps: float, shift, trace):
        return self.gather(pos, geo, key, bounce, eps, shift, trace, groups=True)

    def rays(self, slot: int, pos, geo, key, bounce: int, eps: float, shift):
        org, dirs = gather_rays(pos, geo, key, self.sobol, self.lk, bounce, eps, shift, self.extent,
                                self.mag_max)
        self._slots[slot] = (org, dirs)
        return org, dirs

    def lookup(self, slot: int, prim, n: int, *, groups: bool = False) -> np.ndarray:
        atlases = [self.atlas] + (self.groups if groups else [])
        if n == 0:
            return np.empty(((len(atlases), 0, 8) if groups else (0, 8)), np.float32)
        org, dirs = self._slots.pop(slot)
        out = gather_lookup(prim, org, dirs, self.tri, self.tri_map, self.maps, atlases, self.lk)
        return out if groups else out[0]

    def close(self) -> None:
        pass

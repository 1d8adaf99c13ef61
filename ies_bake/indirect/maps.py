"""Per-texel records of the bounce stage: surface maps of the full lightmap, coarse gather points,
radiosity maps and their atlas, and the upsampling from the coarse gather to the full map."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import BakeError
from ..raster import Rasterizer

#: Sub-sample points rasterised per band while the surface maps are built (bounds temporaries).
_BAND_POINTS = 1 << 20
#: Largest radiosity atlas the gather uploads: (texels, 4) float32 = 16 bytes a texel, so 2 GiB
#: holds eight 4096^2 lightmaps.
ATLAS_BUDGET_BYTES = 2 << 30
#: Upsampling taps: a coarse gather point serves a full-resolution texel only if it lies on the
#: same surface: normals within ~25 degrees, off the texel's plane by at most a fifth of the
#: distance (a curved surface's sagitta is far less), and within this many coarse spacings.
TAP_COS, TAP_SLOPE, TAP_REACH = 0.9, 0.2, 3.0


@dataclass
class SurfaceMaps:
    """One instance's full-resolution lightmap for the bounces (H x W texels, flat index r W + c).

    idx : (n,) int64 texels holding samples; pos : (n, 3) float32 weighted mean sample position,
    metres, world; geo : (n, 3) float32 unit geometric normal of the texel's first sample
    albedo : (H W, 3) float32 weighted mean albedo of the texel's samples (0 where none)
    emission : (H W, 3) float32 weighted mean emitted radiance, nits, or None when all zero
    area : (H W,) float32 world area of the texel's covered part, m^2
    metres_per_texel : float, sqrt(world area / (UV area x W x H))
    """

    width: int
    height: int
    idx: np.ndarray
    pos: np.ndarray
    geo: np.ndarray
    albedo: np.ndarray
    emission: np.ndarray | None
    area: np.ndarray
    metres_per_texel: float


def _ratios(inst) -> tuple[np.ndarray, float]:
    """Per triangle world area / UV area (m^2 per UV unit^2, 0 for degenerate UVs); the instance's
    overall ratio."""
    p = inst.positions.astype(np.float64)[inst.triangles]
    uv = inst.uvs.astype(np.float64)[inst.triangles]
    world = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uva = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    r = np.divide(world, uva, out=np.zeros_like(world), where=uva > 0)
    return r, float(world.sum() / max(uva.sum(), 1e-300))


def _check(values: np.ndarray, inst, what: str, upper: float | None) -> None:
    bad = ~np.isfinite(values) | (values < 0) | ((values > upper) if upper is not None else False)
    if bad.any():
        v = values[bad][0]
        rng = "[0, 1]" if upper is not None else ">= 0"
        raise BakeError(None, f"/nodes/{inst.node}", f"instance {inst.name!r}: {what} must be {rng}, got {v}")


def surface_maps_of(scene, index: int, W: int, H: int, settings, surface_maps) -> SurfaceMaps:
    """Rasterise instance ``index`` at W x H with the bake's S x S samples and average
    ``surface_maps`` (ies_bake.scene.materials) per texel with the samples' weights."""
    inst = scene.instances[index]
    S = settings.samples
    rast = Rasterizer(inst, W, H, S)
    ratio, overall = _ratios(inst)
    n = W * H
    wsum = np.zeros(n)
    acc = np.zeros((n, 9))               # weighted albedo, emission, position
    geo = np.zeros((n, 3), np.float32)
    area = np.zeros(n)
    rows = max(1, _BAND_POINTS // (W * S * S))
    emissive = False
    for r0 in range(0, H, rows):
        tex = rast.rows(r0, min(H, r0 + rows))
        if len(tex) == 0:
            continue
        alb, emi = surface_maps(scene, index, tex, default_albedo=settings.default_albedo, albedo=settings.albedo)
        alb, emi = np.asarray(alb, np.float32), np.asarray(emi, np.float32)
        _check(alb, inst, "albedo", 1.0)
        _check(emi, inst, "emission (nits)", None)
        emissive = emissive or bool(emi.any())
        w = tex.weight.astype(np.float64)
        pix = tex.pixel.astype(np.int64)
        wsum += np.bincount(pix, w, n)
        vals = np.concatenate([alb, emi, tex.positions], axis=1).astype(np.float64) * w[:, None]
        for c in range(9):
            acc[:, c] += np.bincount(pix, vals[:, c], n)
        first = np.flatnonzero(np.r_[True, pix[1:] != pix[:-1]])
        geo[pix[first]] = tex.geo_normals[first]
        area += np.bincount(pix, w * ratio[tex.triangle] / n, n)
    idx = np.flatnonzero(wsum > 0)
    mean = np.zeros((n, 9), np.float32)
    mean[idx] = acc[idx] / wsum[idx, None]
    return SurfaceMaps(W, H, idx, mean[idx, 6:9].copy(), geo[idx], mean[:, 0:3].copy(),
                       mean[:, 3:6].copy() if emissive else None, area.astype(np.float32),
                       float(np.sqrt(overall / n)))


@dataclass
class GatherPoints:
    """Gather points of one instance: one per covered texel of a w x h lightmap (its texel-centre
    sample, or the conservative sample of a sliver). pix (n,) int64 flat coarse index; pos, geo
    (n, 3) float32 metres / unit geometric normal."""

    width: int
    height: int
    pix: np.ndarray
    pos: np.ndarray
    geo: np.ndarray


def gather_points(inst, w: int, h: int) -> GatherPoints:
    rast = Rasterizer(inst, w, h, 1)
    parts = []
    rows = max(1, _BAND_POINTS // w)
    for r0 in range(0, h, rows):
        tex = rast.rows(r0, min(h, r0 + rows))
        first = np.flatnonzero(np.r_[True, tex.pixel[1:] != tex.pixel[:-1]]) if len(tex) else np.zeros(0, int)
        parts.append((tex.pixel[first].astype(np.int64), tex.positions[first], tex.geo_normals[first]))
    pix = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
    pos = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, 3), np.float32)
    geo = np.concatenate([p[2] for p in parts]) if parts else np.zeros((0, 3), np.float32)
    return GatherPoints(w, h, pix, pos, geo)


def upsample_weights(fine: SurfaceMaps, pts: GatherPoints, usable: np.ndarray, texels: np.ndarray):
    """Bilinear weights in UV from the coarse gather points to the full-resolution ``texels``
    (m,) (flat indices, each in fine.idx), keeping only taps on the texel's own surface (see TAP_*).

    Returns (taps (m, 4) int64 into pts (-1: none), weights (m, 4) float32: the bilinear weights,
    summing to 1, or all 0 where a tap of positive weight was rejected: such texels are gathered
    directly)."""
    W, H, w, h = fine.width, fine.height, pts.width, pts.height
    where = np.full(w * h, -1, np.int64)
    where[pts.pix[usable]] = np.flatnonzero(usable)
    row = np.searchsorted(fine.idx, texels)
    fp, fg = fine.pos[row].astype(np.float64), fine.geo[row].astype(np.float64)
    r, c = texels // W, texels % W
    x = (c + 0.5) / W * w - 0.5
    y = (r + 0.5) / H * h - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    reach = TAP_REACH * fine.metres_per_texel * max(W / w, H / h)
    taps = np.full((texels.shape[0], 4), -1, np.int64)
    wts = np.zeros((texels.shape[0], 4))
    lost = np.zeros(texels.shape[0], bool)
    for k, (dx, dy, wk) in enumerate(((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                                      (0, 1, (1 - fx) * fy), (1, 1, fx * fy))):
        cx, cy = x0 + dx, y0 + dy
        inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        t = np.where(inside, where[np.clip(cy, 0, h - 1) * w + np.clip(cx, 0, w - 1)], -1)
        ok = t >= 0
        ts = np.maximum(t, 0)
        d = pts.pos[ts].astype(np.float64) - fp
        dist = np.linalg.norm(d, axis=1)
        ok &= np.einsum("ij,ij->i", pts.geo[ts].astype(np.float64), fg) > TAP_COS
        ok &= np.abs(np.einsum("ij,ij->i", d, fg)) <= TAP_SLOPE * dist + 1e-6 * reach
        ok &= dist <= reach
        taps[:, k] = np.where(ok, t, -1)
        wts[:, k] = np.where(ok, wk, 0.0)
        # interpolate, never extrapolate: a texel that needs a rejected tap (past the last gather
        # point of its chart, beside another surface) is gathered on its own instead, since
        # indirect light bends most near edges and corners
        lost |= ~ok & (wk > 0)
    wts[lost] = 0.0
    return taps, wts.astype(np.float32)


def build_atlas(maps: list) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate per-instance radiosity maps (H, W, 3) into ((texels, 4) float32 atlas, (M, 4)
    int32 (offset, W, H, 0) table). Refuses atlases over ATLAS_BUDGET_BYTES."""
    total = sum(m.shape[0] * m.shape[1] for m in maps)
    if 16 * total > ATLAS_BUDGET_BYTES:
        raise BakeError(None, "--bounces", f"the radiosity atlas needs {16 * total / 2**30:.1f} GiB "
                        f"(16 bytes a texel), over the {ATLAS_BUDGET_BYTES / 2**30:.0f} GiB budget; "
                        "lower the lightmap sizes")
    atlas = np.zeros((max(total, 1), 4), np.float32)
    info = np.zeros((len(maps), 4), np.int32)
    off = 0
    for i, m in enumerate(maps):
        H, W = m.shape[:2]
        atlas[off:off + H * W, :3] = m.reshape(-1, 3)
        info[i] = (off, W, H, 0)
        off += H * W
    return atlas, info

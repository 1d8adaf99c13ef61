"""Lightmap layout: sizes from texel density, bands of texel rows, tiles of samples.

Each texel's value depends only on its own samples, so neither bands nor tiles ever change a result.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import math

import numpy as np

from .errors import BakeError
from .raster.spans import Rasterizer
from .scene.geometry import uv_area, world_area
from .settings import BakeSettings


def lightmap_size(instance, settings: BakeSettings) -> tuple[int, int]:
    """(width, height) texels. Fixed ``resolution``, else from the texel density: the instance's
    world area over its UV area gives metres per UV unit; N = ceil(sqrt(ratio) * density) rounded up
    to a multiple of 4 and clamped to [min_size, max_size]."""
    if settings.resolution is not None:
        return settings.resolution, settings.resolution
    world = world_area(instance.positions, instance.triangles)
    uv = uv_area(instance.uvs, instance.triangles)
    if not (uv > 0):
        raise BakeError(None, f"instance {instance.name!r}", "its lightmap UVs have zero area")
    n = math.ceil(math.sqrt(world / uv) * settings.texel_density)
    n = -(-n // 4) * 4
    n = int(min(max(n, settings.min_size), settings.max_size))
    return n, n


def tiles(pixel: np.ndarray, limit: int):
    """Split samples sorted by pixel into [a, b) runs of <= limit samples at texel boundaries
    (a texel larger than the limit is kept whole). Yields (a, b, starts): starts (t,) int64 are
    the offsets, relative to a, of the tile's texels' first samples."""
    k = pixel.shape[0]
    if k == 0:
        return
    starts = np.flatnonzero(np.r_[True, pixel[1:] != pixel[:-1]])
    a, i0 = 0, 0
    while a < k:
        b = a + limit
        if b >= k:
            yield a, k, starts[i0:] - a
            return
        # last texel start <= b, so the tile ends on a boundary
        j = int(np.searchsorted(starts, b, side="right")) - 1
        if int(starts[j]) <= a:  # one texel holds more than `limit` samples
            j = i0 + 1
        cut = int(starts[j]) if j < starts.shape[0] else k
        yield a, cut, starts[i0:j] - a
        a, i0 = cut, j


def band_jobs(sizes, settings: BakeSettings) -> list:
    """(instance index, r0, r1) of every band of texel rows, in order: about ``tile_size``
    samples a band, the very first a quarter band."""
    S = settings.samples
    jobs = []
    for i, (W, H) in enumerate(sizes):
        band = max(1, settings.tile_size // max(1, W * S * S))
        # the very first band is a quarter band: nothing else can start before it exists
        r0 = 0
        while r0 < H:
            r1 = min(H, r0 + (max(1, band // 4) if not jobs else band))
            jobs.append((i, r0, r1))
            r0 = r1
    return jobs


def bands(scene, sizes, settings: BakeSettings, stages, helper: ThreadPoolExecutor):
    """Yield (instance index, r0, r1, Texels) for every band of texel rows of every instance, in
    order. The first band is rasterised on the calling thread (while the helper builds the BVH);
    from then on the next band, of this instance or the next (Rasterizer setup included), is
    rasterised on the helper thread while the caller lights and traces the current one. One band
    ahead at most, so memory holds two bands."""
    S = settings.samples
    jobs = band_jobs(sizes, settings)
    prepared: dict[int, Rasterizer] = {}

    def rasterise(j):            # never runs on two threads at once: job j + 1 starts after job j
        i, r0, r1 = jobs[j]
        if i not in prepared:
            prepared.clear()     # the previous instance is done
            prepared[i] = Rasterizer(scene.instances[i], *sizes[i], S)
        return prepared[i].rows(r0, r1)

    ahead = None
    for j, (i, r0, r1) in enumerate(jobs):
        with stages("rasterise"):
            tex = rasterise(j) if ahead is None else ahead.result()
        ahead = helper.submit(rasterise, j + 1) if j + 1 < len(jobs) else None
        yield i, r0, r1, tex

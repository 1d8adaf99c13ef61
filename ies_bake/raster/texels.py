"""The :class:`Texels` record and helpers over it."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Texels:
    """Samples of one instance's lightmap, sorted by pixel, then by sub-sample index.

    width, height : int
        Lightmap size in texels.
    positions : (k, 3) float32, metres, scene frame (the instance's frame: see scene.model)
    normals : (k, 3) float32, unit interpolated shading normals, world
    geo_normals : (k, 3) float32, unit geometric (face) normals, world, from the counter-clockwise
        winding of the world triangle
    pixel : (k,) int32, flat texel index row * width + col
    weight : (k,) float32, coverage this sample adds to its texel when valid (1/S^2 for point
        samples, the covered fraction for conservative samples)
    triangle : (k,) int32, triangle index within the instance
    overlap_samples : int, sub-sample points covered by 2+ triangles (overlapping UV charts)
    """

    width: int
    height: int
    positions: np.ndarray
    normals: np.ndarray
    geo_normals: np.ndarray
    pixel: np.ndarray
    weight: np.ndarray
    triangle: np.ndarray
    overlap_samples: int

    def __len__(self) -> int:
        return int(self.pixel.shape[0])


def row_tiles(width: int, height: int, samples: int = 1, max_points: int = 1 << 22):
    """Split texel rows into tiles ``[(r0, r1), ...]`` holding at most ``max_points`` sub-sample
    points each (at least one row per tile), for bounded-memory use of ``rasterize(..., rows=)``."""
    per_row = max(1, width * samples * samples)
    step = max(1, int(max_points) // per_row)
    return [(r0, min(height, r0 + step)) for r0 in range(0, height, step)]


def coverage_image(texels: Texels, valid: np.ndarray | None = None) -> np.ndarray:
    """Coverage per texel: sum of the weights of valid samples, clipped to [0, 1].

    valid : (k,) bool or None (all samples valid). Returns (height, width) float32.
    """
    w = texels.weight.astype(np.float64)
    pix = texels.pixel
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != pix.shape:
            raise ValueError(f"valid has shape {valid.shape}, expected {pix.shape}")
        w, pix = w[valid], pix[valid]
    cov = np.bincount(pix, weights=w, minlength=texels.width * texels.height)
    return np.clip(cov, 0.0, 1.0).astype(np.float32).reshape(texels.height, texels.width)



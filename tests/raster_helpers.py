"""Test-side views of a raster: row tiles for banded calls and the coverage image of a Texels."""
from __future__ import annotations

import numpy as np

from ies_bake.raster import Texels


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



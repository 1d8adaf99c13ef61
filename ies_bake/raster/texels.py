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

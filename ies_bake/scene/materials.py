"""Surface properties of texel samples (placeholder until the ``materials`` branch lands).

This minimal version gives every sample the uniform albedo ``albedo`` (if not None) else
``default_albedo``, and no emission. The materials branch replaces it with glTF-material albedo
and emission under the same signature.
"""
from __future__ import annotations

import numpy as np


def surface_maps(scene, index: int, texels, *, default_albedo: float = 0.5,
                 albedo: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(albedo (k, 3) float32 linear in [0, 1], emission (k, 3) float32 nits = cd/m^2) for the k
    samples of ``texels`` (a :class:`ies_bake.raster.Texels` of ``scene.instances[index]``)."""
    k = len(texels)
    rho = float(default_albedo if albedo is None else albedo)
    return np.full((k, 3), rho, np.float32), np.zeros((k, 3), np.float32)

"""Triangle measures shared by the stages, computed one way so every stage agrees bit for bit.

All in float64 from the arrays given; areas in the arrays' units squared (m^2 for world
positions, UV units^2 for texture coordinates).
"""
from __future__ import annotations

import numpy as np


def uv_area(uvs: np.ndarray, triangles: np.ndarray) -> float:
    """Total unsigned area of ``triangles`` (m, 3) over ``uvs`` (n, 2), in UV units^2."""
    a, b, c = (np.asarray(uvs, np.float64)[np.asarray(triangles)[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    return float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def world_area(positions: np.ndarray, triangles: np.ndarray) -> float:
    """Total area of ``triangles`` (m, 3) over ``positions`` (n, 3), m^2."""
    p = np.asarray(positions, np.float64)[np.asarray(triangles)]
    return float(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())


def face_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit geometric normals (m, 3) float64 of ``triangles`` (m, 3) over ``positions`` (n, 3), from
    the counter-clockwise winding (the front side); zeros for triangles without area.

    The one rule every stage uses (the rasteriser's ``Texels.geo_normals``, visibility's back-face
    test), so they agree bit for bit. Element-wise per triangle (no reduction across triangles),
    so any chunking or concatenation of the triangle list gives the same bits."""
    p = np.asarray(positions, np.float64)
    t = np.asarray(triangles)
    c0, c1, c2 = (p[t[:, j]] for j in range(3))
    d1, d2 = c1 - c0, c2 - c0
    g = [d1[:, 1] * d2[:, 2] - d1[:, 2] * d2[:, 1],            # np.cross, term by term
         d1[:, 2] * d2[:, 0] - d1[:, 0] * d2[:, 2],
         d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]]
    gl = g[0] * g[0]
    gl += g[1] * g[1]
    gl += g[2] * g[2]
    np.sqrt(gl, out=gl)
    ok = gl > 0
    gl[~ok] = 1.0
    return np.stack([np.where(ok, gc / gl, 0.0) for gc in g], axis=1)

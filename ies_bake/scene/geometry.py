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

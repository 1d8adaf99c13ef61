"""Light-frame direction <-> photometric angles: the one place the convention lives."""
from __future__ import annotations

import numpy as np


# ----------------------------------------------------------------------------------------------
# Frames: light-frame direction <-> photometric angles (the one place the convention lives)
# ----------------------------------------------------------------------------------------------
def light_from_photometric(vertical_deg, horizontal_deg, photometric_type: str = "C") -> np.ndarray:
    """Unit light-frame directions of photometric angle pairs.

    vertical_deg, horizontal_deg : (n,) float, degrees -- the file's vertical and horizontal
        angles (Type A: vertical = Y, horizontal = X).
    Returns (n, 3) float64 unit vectors, glTF light frame.

    ======  =====================================================  =================================
    type    direction                                              landmarks
    ======  =====================================================  =================================
    C       d(V, H) = (-sin V sin H,  sin V cos H,  -cos V)        (0, *) -> -Z; H0 -> +Y, H90 -> -X,
                                                                   H270 -> +X (V90, H270 = +X)
    B       d(H, V) = ( sin H,  cos H sin V,  -cos H cos V)        (0, 0) -> -Z; H90 -> +X, V90 -> +Y
    A       d(X, Y) = ( sin X cos Y,  sin Y,  -cos X cos Y)        (0, 0) -> -Z; X90 -> +X, Y90 -> +Y
    ======  =====================================================  =================================

    This follows the EXT_lights_ies draft's +X targets (Type C (V90, H270), Type B (H90, V0),
    Type A (Y0, X90)) with Type C horizontal angles counter-clockwise seen from +Z (looking down
    the aim) and A/B clockwise. The final extension text does not pin the azimuth; Blender Cycles
    uses d = (-sin V sin H, -sin V cos H, -cos V), i.e. it renders the mirror image (about the X/Z
    plane) of asymmetric and bilateral Type C files: street side and house side swap.
    """
    v = np.radians(np.asarray(vertical_deg, dtype=np.float64))
    h = np.radians(np.asarray(horizontal_deg, dtype=np.float64))
    v, h = np.broadcast_arrays(v, h)
    sv, cv, sh, ch = np.sin(v), np.cos(v), np.sin(h), np.cos(h)
    if photometric_type == "C":
        d = (-sv * sh, sv * ch, -cv)
    elif photometric_type == "B":
        d = (sh, ch * sv, -ch * cv)
    elif photometric_type == "A":
        d = (sh * cv, sv, -ch * cv)
    else:
        raise ValueError(f"unknown photometric type {photometric_type!r} (expected 'C', 'B' or 'A')")
    return np.stack(d, axis=-1)


def photometric_from_light(directions, photometric_type: str = "C") -> tuple[np.ndarray, np.ndarray]:
    """Photometric angles of light-frame directions: the inverse of :func:`light_from_photometric`.

    directions : (n, 3) float, light frame, any non-zero length.
    Returns (vertical_deg, horizontal_deg), each (n,) float64 degrees:
      Type C: V in [0, 180], H in [0, 360);  Type B: H in [-90, 90], V in (-180, 180];
      Type A: Y (vertical) in [-90, 90], X (horizontal) in (-180, 180].
    """
    d = as_directions(directions)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    # 0.0 - z, not -z: at a pole of the parametrisation (z == 0 on the X or Y axis) -z would be
    # -0.0 and arctan2(0, -0.0) = 180 deg; +0.0 gives the table's own 0 deg instead.
    nz = 0.0 - z
    if photometric_type == "C":
        vert = np.degrees(np.arctan2(np.hypot(x, y), nz))
        horiz = np.mod(np.degrees(np.arctan2(-x, y)), 360.0)
        horiz = np.where(horiz >= 360.0, 0.0, horiz)  # mod can round up to the period
    elif photometric_type == "B":
        horiz = np.degrees(np.arctan2(x, np.hypot(y, z)))
        vert = np.degrees(np.arctan2(y, nz))
    elif photometric_type == "A":
        vert = np.degrees(np.arctan2(y, np.hypot(x, z)))
        horiz = np.degrees(np.arctan2(x, nz))
    else:
        raise ValueError(f"unknown photometric type {photometric_type!r} (expected 'C', 'B' or 'A')")
    return vert, horiz


def as_directions(directions) -> np.ndarray:
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim == 1 and d.shape[0] == 3:
        d = d[None, :]
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must have shape (n, 3), got {np.shape(directions)}")
    if not np.isfinite(d).all():
        raise ValueError("directions must be finite")
    return d



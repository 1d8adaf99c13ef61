"""Checks of in-memory profiles (what parsing, building and writing all rely on)."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..errors import IESParseError
from .constants import CODE_FROM_TYPE, MAX_CANDELA, VERSIONS
from .unfold import horizontal_symmetry, vertical_warnings

if TYPE_CHECKING:
    from .profile import IESProfile


# ----------------------------------------------------------------------------------------------
# Validation of in-memory profiles
# ----------------------------------------------------------------------------------------------
def check_profile(p: IESProfile) -> None:
    def fail(reason):
        raise IESParseError(p.path, None, reason)

    if p.version not in VERSIONS:
        fail(f"unknown version {p.version!r} (expected one of {', '.join(VERSIONS)})")
    if p.photometric_type not in CODE_FROM_TYPE:
        fail(f"unknown photometric type {p.photometric_type!r} (expected 'C', 'B' or 'A')")
    v = np.asarray(p.vertical_angles, dtype=np.float64)
    h = np.asarray(p.horizontal_angles, dtype=np.float64)
    c = np.asarray(p.candela, dtype=np.float64)
    if v.ndim != 1 or h.ndim != 1 or h.size < 1:
        fail("vertical and horizontal angles must be non-empty 1-D arrays")
    if c.shape != (h.size, v.size):
        fail(f"candela must have shape (n_horizontal, n_vertical) = ({h.size}, {v.size}), got {c.shape}")
    for name, arr in (("vertical angles", v), ("horizontal angles", h), ("candela", c)):
        if not np.isfinite(arr).all():
            fail(f"{name} must be finite")
    if (np.diff(v) <= 0).any() or (np.diff(h) <= 0).any():
        fail("angles must increase strictly")
    if (c < 0).any():
        fail("candela values must be >= 0")
    for name in ("candela_multiplier", "ballast_factor", "ballast_lamp_factor"):
        x = float(getattr(p, name))
        if not math.isfinite(x) or x < 0:
            fail(f"{name} must be finite and >= 0, got {x!r}")
    for name in ("lumens_per_lamp", "width", "length", "height", "input_watts"):
        if not math.isfinite(float(getattr(p, name))):
            fail(f"{name} must be finite")
    if int(p.n_lamps) != p.n_lamps or p.n_lamps < 0:
        fail(f"n_lamps must be a non-negative integer, got {p.n_lamps!r}")
    try:
        vertical_warnings(p.photometric_type, v)
        horizontal_symmetry(p.photometric_type, h)
    except ValueError as e:
        fail(str(e))
    scale = p.scale
    if not (math.isfinite(scale) and scale > 0.0):
        fail(f"the scale (candela multiplier x factors) {scale!r} is not finite and positive")
    if c.size and not (float(c.max()) * scale <= MAX_CANDELA):
        fail(f"peak intensity {float(c.max()) * scale:g} cd (candela x factors) is not plausible")
    if p.tilt == "INCLUDE":
        t = p.tilt_data
        if t is None or t.geometry not in (1, 2, 3):
            fail("TILT=INCLUDE needs tilt_data with geometry 1, 2 or 3")
        a, f = np.asarray(t.angles, dtype=np.float64), np.asarray(t.factors, dtype=np.float64)
        if a.ndim != 1 or a.shape != f.shape or a.size < 1 or not np.isfinite(a).all() \
                or not np.isfinite(f).all() or (np.diff(a) <= 0).any() or (f < 0).any():
            fail("tilt_data needs matching 1-D finite angles (strictly increasing) and factors (>= 0)")
    elif not p.tilt or "\n" in p.tilt or "\r" in p.tilt:
        fail(f"tilt must be 'NONE', 'INCLUDE' or a file name, got {p.tilt!r}")
    for kw, value in p.keywords:
        if not kw or "]" in kw or "\n" in kw or kw.strip().upper() == "MORE" or "\r" in value:
            fail(f"keyword [{kw}] cannot be written (names need no ']' or newlines, and not MORE)")



"""Angle-set classification, unfolding to the whole sphere, and the exact flux of the interpolant."""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import TYPE_CHECKING

import numpy as np

from .constants import ANGLE_TOL

if TYPE_CHECKING:
    from .profile import IESProfile


# ----------------------------------------------------------------------------------------------
# Symmetry: angle-set classification and unfolding to the whole sphere
# ----------------------------------------------------------------------------------------------
def near_angle(a: float, b: float) -> bool:
    return abs(a - b) <= ANGLE_TOL


def horizontal_symmetry(ptype: str, h: np.ndarray) -> tuple[str, list[str]]:
    """Classify a horizontal angle set -> (symmetry, warnings); ValueError(reason) if unusable."""
    h = np.asarray(h, dtype=np.float64)
    warns: list[str] = []
    first, last = float(h[0]), float(h[-1])
    span = last - first

    def plane(nominal_span):
        # The last angle is snapped onto the symmetry plane when unfolding; the one before it must
        # stay below that plane so the unfolded knots remain strictly increasing.
        if h.size >= 2 and h[-2] >= first + nominal_span:
            raise ValueError(f"horizontal angles {h[-2]:g} and {last:g} both lie on the "
                             f"{first + nominal_span:g} degree plane")

    if ptype == "C":
        # Checked before the single-angle case too: a huge lone angle h makes [h, h + 360]
        # collapse to one float, so every evaluation would be NaN.
        if not (-360.0 - ANGLE_TOL <= first and last <= 720.0 + ANGLE_TOL):
            raise ValueError(f"Type C horizontal angles {first:g}..{last:g} are outside -360..720 degrees")
        if h.size == 1:
            if not near_angle(first, 0.0):
                warns.append(f"single horizontal angle {first:g} (LM-63 writes 0): read as rotationally symmetric")
            return "rotational", warns
        if near_angle(span, 90.0):
            if not near_angle(math.remainder(first, 90.0), 0.0):
                raise ValueError(f"Type C horizontal angles {first:g}..{last:g}: a quadrant must start on a 90 degree plane")
            if not near_angle(first, 0.0):
                warns.append(f"non-standard quadrant {first:g}..{last:g} (LM-63 uses 0..90)")
            plane(90.0)
            return "quadrant", warns
        if near_angle(span, 180.0):
            plane(180.0)
            start = math.remainder(first, 180.0)
            if near_angle(start, 0.0):
                if not near_angle(first, 0.0):
                    warns.append(f"non-standard half range {first:g}..{last:g} (LM-63 uses 0..180)")
                return "bilateral_0_180", warns
            if near_angle(abs(start), 90.0):
                if not near_angle(first, 90.0):
                    warns.append(f"non-standard half range {first:g}..{last:g} (LM-63-1995 uses 90..270)")
                return "bilateral_90_270", warns
            raise ValueError(
                f"Type C horizontal angles {first:g}..{last:g}: a half range must start at 0 or 90 degrees")
        if near_angle(span, 360.0):
            plane(360.0)
            if not near_angle(first, 0.0):
                warns.append(f"non-standard full range {first:g}..{last:g} (LM-63 uses 0..360): read as periodic")
            return "none", warns
        if span > 360.0:
            raise ValueError(f"Type C horizontal angles {first:g}..{last:g} span more than 360 degrees")
        gap = 360.0 - span
        if span > 180.0 and gap <= float(np.max(np.diff(h))) + ANGLE_TOL:
            warns.append(
                f"horizontal angles end at {last:g} instead of {first + 360.0:g}: the {gap:g} degree gap "
                f"to the {first:g} plane is interpolated (full range, wrapped)")
            return "none", warns
        raise ValueError(
            f"unsupported Type C horizontal angle range {first:g}..{last:g} "
            "(expected 0, 0..90, 0..180, 90..270 or 0..360)")
    # Types A and B: H is the lateral angle, -90..90 or 0..90 (mirrored).
    if h.size < 2:
        raise ValueError(f"Type {ptype} needs at least 2 horizontal angles, got {h.size}")
    lo, hi = HORIZONTAL_RANGE[ptype]
    if first < lo - ANGLE_TOL or last > hi + ANGLE_TOL:
        raise ValueError(f"Type {ptype} horizontal angles {first:g}..{last:g} are outside {lo:g}..{hi:g} degrees")
    _clamp_keeps_order(h, lo, hi, "horizontal")
    if near_angle(first, 0.0):
        if h[1] <= 0.0:
            raise ValueError(f"horizontal angles {first:g} and {h[1]:g} both lie on the 0 degree plane")
        if not near_angle(last, 90.0):
            warns.append(f"non-standard Type {ptype} horizontal range 0..{last:g} (LM-63 uses 0..90): mirrored, 0 beyond")
        return "lateral", warns
    if not (near_angle(first, -90.0) and near_angle(last, 90.0)):
        warns.append(f"non-standard Type {ptype} horizontal range {first:g}..{last:g} (LM-63 uses -90..90): 0 outside")
    return "none", warns


#: The angle ranges of each photometric type, degrees. Angles up to ANGLE_TOL beyond them are
#: accepted and clamped onto them when the table is unfolded: past a pole sin/cos turn negative,
#: so an unclamped 180.001 would integrate to a negative flux.
VERTICAL_RANGE = {"C": (0.0, 180.0), "B": (-180.0, 180.0), "A": (-90.0, 90.0)}
HORIZONTAL_RANGE = {"B": (-90.0, 90.0), "A": (-180.0, 180.0)}


def _clamp_keeps_order(a: np.ndarray, lo: float, hi: float, what: str) -> None:
    """ValueError when clamping ``a`` to [lo, hi] would merge two knots (both at or past a pole)."""
    if a.size >= 2 and (a[-2] >= hi or a[1] <= lo):
        pole = hi if a[-2] >= hi else lo
        raise ValueError(f"two {what} angles lie at or beyond the {pole:g} degree limit")


def vertical_warnings(ptype: str, v: np.ndarray) -> list[str]:
    """Check a vertical angle set -> warnings; ValueError(reason) if unusable."""
    if v.size < 2:
        raise ValueError(f"at least 2 vertical angles are needed, got {v.size}")
    first, last = float(v[0]), float(v[-1])
    lo, hi = VERTICAL_RANGE[ptype]
    if ptype == "C":
        std = ((0.0, 90.0), (90.0, 180.0), (0.0, 180.0))
    else:
        std = ((-90.0, 90.0), (0.0, 90.0))
    if first < lo - ANGLE_TOL or last > hi + ANGLE_TOL:
        raise ValueError(f"Type {ptype} vertical angles {first:g}..{last:g} are outside {lo:g}..{hi:g} degrees")
    _clamp_keeps_order(v, lo, hi, "vertical")
    if not any(near_angle(first, a) and near_angle(last, b) for a, b in std):
        return [f"non-standard Type {ptype} vertical range {first:g}..{last:g}: intensity is 0 outside it"]
    return []


@dataclass(frozen=True)
class _Table:
    """A profile unfolded to the whole sphere: bilinear knots and scaled candela.

    vert : (nv,) float64 degrees, horiz : (nh,) float64 degrees, both strictly increasing.
    values : (nh, nv) float64 candela (scale applied). periodic: H wraps with period 360
    (Type C; horiz[-1] == horiz[0] + 360 exactly). Outside the knots of a non-periodic axis, 0.
    """

    ptype: str
    vert: np.ndarray
    horiz: np.ndarray
    values: np.ndarray
    periodic: bool

    def evaluate(self, vert: np.ndarray, horiz: np.ndarray) -> np.ndarray:
        if self.periodic:
            h0 = self.horiz[0]
            horiz = h0 + np.mod(horiz - h0, 360.0)
        iv, tv, inside = _segment(self.vert, vert)
        ih, th, inside_h = _segment(self.horiz, horiz)
        if not self.periodic:
            inside &= inside_h
        nv = self.vert.size
        flat = self.values.ravel()
        k = ih * nv + iv
        lo = flat[k] + th * (flat[k + nv] - flat[k])
        hi = flat[k + 1] + th * (flat[k + nv + 1] - flat[k + 1])
        out = lo + tv * (hi - lo)
        out[~inside] = 0.0
        return out

    def flux(self) -> float:
        v = np.radians(self.vert)
        h = np.radians(self.horiz)
        if self.ptype == "C":
            wv, wh = _hat_integrals(v, "sin"), _hat_integrals(h, "uniform")
        elif self.ptype == "B":
            wv, wh = _hat_integrals(v, "uniform"), _hat_integrals(h, "cos")
        else:
            wv, wh = _hat_integrals(v, "cos"), _hat_integrals(h, "uniform")
        return float(wh @ self.values @ wv)


def _segment(knots: np.ndarray, x: np.ndarray):
    """Segment index (n,) int, fraction in [0, 1] and inside-mask for piecewise-linear lookup."""
    i = np.searchsorted(knots, x, side="right") - 1
    np.clip(i, 0, knots.size - 2, out=i)
    x0 = knots[i]
    t = (x - x0) / (knots[i + 1] - x0)
    np.clip(t, 0.0, 1.0, out=t)
    inside = (x >= knots[0]) & (x <= knots[-1])
    return i, t, inside


def _hat_integrals(knots_rad: np.ndarray, weight: str) -> np.ndarray:
    """Integral of each piecewise-linear hat function times a weight, exactly.

    knots_rad : (n,) radians, increasing. weight: "uniform" (1), "sin" (sin t) or "cos" (cos t).
    Returns (n,) float64. Per segment [a, b] with m = (a+b)/2, h = (b-a)/2 and
    g(h) = sin(h)/h - cos(h) (a series for small h, where the difference cancels):
      integral of (t-a)/(b-a) sin t = cos m g + sin m sin h  (weight on b)
      integral of (b-t)/(b-a) sin t = sin m sin h - cos m g  (weight on a)
    and the cosine case is the sine case with m shifted by pi/2.
    """
    a, b = knots_rad[:-1], knots_rad[1:]
    half = 0.5 * (b - a)
    if weight == "uniform":
        w_a = w_b = half
    else:
        m = 0.5 * (a + b)
        if weight == "cos":
            m = m + 0.5 * np.pi
        sh = np.sin(half)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(half > 1e-2, sh / np.where(half > 0, half, 1.0) - np.cos(half), 0.0)
        h2 = half * half
        g_series = h2 * (1.0 / 3.0 - h2 * (1.0 / 30.0 - h2 * (1.0 / 840.0 - h2 / 45360.0)))
        g = np.where(half > 1e-2, g, g_series)
        sm, cm = np.sin(m), np.cos(m)
        w_b = cm * g + sm * sh
        w_a = sm * sh - cm * g
    out = np.zeros(knots_rad.size)
    out[:-1] += w_a
    out[1:] += w_b
    return out


def unfolded_table(p: IESProfile) -> _Table:
    """Unfold the file's angle sets to a whole-sphere table (cheap: a few array copies)."""
    v = np.clip(np.asarray(p.vertical_angles, dtype=np.float64), *VERTICAL_RANGE[p.photometric_type])
    h = np.asarray(p.horizontal_angles, dtype=np.float64)
    c = np.asarray(p.candela, dtype=np.float64) * p.scale
    sym, _ = horizontal_symmetry(p.photometric_type, h)
    if p.photometric_type != "C":
        h = np.clip(h, *HORIZONTAL_RANGE[p.photometric_type])
    if p.photometric_type == "C":
        if sym == "rotational":
            return _Table("C", v, np.array([h[0], h[0] + 360.0]), np.vstack([c[0], c[0]]), True)
        h = h.copy()
        if sym == "quadrant":
            # Mirror across the plane at s+90 to a half range, then across s (below).
            h[-1] = h[0] + 90.0
            h = np.concatenate([h, 2.0 * h[-1] - h[-2::-1]])
            c = np.vstack([c, c[-2::-1]])
            sym = "bilateral"
        if sym.startswith("bilateral"):
            # Mirror in place about the plane through the first angle (0-180 or 90-270):
            # I(H) = I(2 s - H). Never a rotation.
            h[-1] = h[0] + 180.0
            h = np.concatenate([2.0 * h[0] - h[:0:-1], h])
            c = np.vstack([c[:0:-1], c])
        elif h[-1] - h[0] > 360.0 - ANGLE_TOL:
            h[-1] = h[0] + 360.0
        else:  # full range without the repeated plane: wrap with a copy of the first
            h = np.append(h, h[0] + 360.0)
            c = np.vstack([c, c[:1]])
        return _Table("C", v, h, c, True)
    if sym == "lateral":
        h = h.copy()
        h[0] = 0.0
        h = np.concatenate([-h[:0:-1], h])
        c = np.vstack([c[:0:-1], c])
    return _Table(p.photometric_type, v, h, c, False)




def downward_flux(p: IESProfile) -> float:
    """Lumens of a Type C profile below its horizontal plane (V in [0, 90], light-frame z < 0).

    The exact integral of the same interpolant as :meth:`IESProfile.total_flux` over the lower
    hemisphere: the table is cut at V = 90 (a knot inserted there by linear interpolation, which
    is the interpolant itself) and integrated in closed form. Used for EULUMDAT's DFF.
    """
    if p.photometric_type != "C":
        raise ValueError("downward_flux is defined for Type C profiles")
    t = unfolded_table(p)
    v, c = t.vert, t.values
    if v[0] >= 90.0:
        return 0.0
    if v[-1] <= 90.0:
        return t.flux()
    k = int(np.searchsorted(v, 90.0, side="left"))  # first knot >= 90
    if v[k] == 90.0:
        vc, cc = v[:k + 1], c[:, :k + 1]
    else:
        f = (90.0 - v[k - 1]) / (v[k] - v[k - 1])
        mid = c[:, k - 1] + f * (c[:, k] - c[:, k - 1])
        vc, cc = np.append(v[:k], 90.0), np.hstack([c[:, :k], mid[:, None]])
    return _Table("C", vc, t.horiz, cc, True).flux()

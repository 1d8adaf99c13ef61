"""IES LM-63 photometric profiles: parse, validate, write, evaluate, integrate, resample.

One :class:`IESProfile` per file. It keeps the file's numbers exactly as written (angles in degrees,
candela before any factor) and evaluates them on demand:

* :meth:`IESProfile.intensity` -- candela towards unit directions of the glTF *light frame*
  (photometric (0, 0) is light-space -Z), with every symmetry unfolded to the whole sphere and
  bilinear interpolation (see :func:`light_from_photometric` for the frame, :class:`IESProfile`
  for the interpolant).
* :meth:`IESProfile.total_flux` -- lumens, the exact integral of that same interpolant.
* :meth:`IESProfile.to_grid` -- the kernel-ready octahedral :class:`ProfileGrid`.

Versions read: LM-63-1986 (no version line), -1991 (``IESNA91``), -1995, -2002 and -2019, plus the
non-standard first lines real files carry (``IESNA95``, free-text label lines). Written: -1995, -2002 and
-2019 (:func:`write_ies`). Every malformed input raises :class:`~ies_bake.errors.IESParseError`
with the file, the 1-based line and the reason.
"""
from __future__ import annotations

import functools
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from . import atomic
from .errors import IESParseError

__all__ = [
    "VERSIONS",
    "TiltData",
    "IESProfile",
    "ProfileGrid",
    "read_ies",
    "write_ies",
    "make_profile",
    "isotropic_profile",
    "photometric_from_light",
    "light_from_photometric",
    "octahedral_from_direction",
    "direction_from_octahedral",
    "FILE_GENERATION_TYPES",
]

VERSIONS = ("LM-63-1986", "LM-63-1991", "LM-63-1995", "LM-63-2002", "LM-63-2019")
_VERSION_LINES = {
    "LM-63-1991": "IESNA91",
    "LM-63-1995": "IESNA:LM-63-1995",
    "LM-63-2002": "IESNA:LM-63-2002",
    "LM-63-2019": "IES:LM-63-2019",
}
_STANDARD_TAGS = {line: version for version, line in _VERSION_LINES.items()}
_KNOWN_YEARS = {int(v[-4:]): v for v in VERSIONS}

#: LM-63-2019 file generation types (the 2nd value of record 2 in 2019 files).
FILE_GENERATION_TYPES = {
    1.00001: "undefined",
    1.00010: "computer simulation",
    1.00000: "unaccredited lab",
    1.00100: "unaccredited lab, lumen scaled",
    1.01000: "unaccredited lab, interpolated angle set",
    1.01100: "unaccredited lab, interpolated angle set, lumen scaled",
    1.10000: "accredited lab",
    1.10100: "accredited lab, lumen scaled",
    1.11000: "accredited lab, interpolated angle set",
    1.11100: "accredited lab, interpolated angle set, lumen scaled",
}
_UNDEFINED_GENERATION_TYPE = 1.00001

_TYPE_FROM_CODE = {1: "C", 2: "B", 3: "A"}
_CODE_FROM_TYPE = {v: k for k, v in _TYPE_FROM_CODE.items()}

# Angle-set recognition tolerance, degrees. Files write "90", "90.0" or "90.00"; anything within
# this of a nominal plane is that plane (and is snapped to it when the table is unfolded).
_ANGLE_TOL = 1e-3
# Largest plausible intensity after scaling, candela. Far above any luminaire (searchlights reach
# ~1e9 cd); a bound keeps flux and float32 grids finite for corrupted files.
_MAX_CANDELA = 1e15
# Record lines written for LM-63-2002 stay within 256 characters including CR LF.
_MAX_RECORD_LINE = 250

# Delimiters: whitespace, commas (also "comma surrounded by spaces"), semicolons.
_TOKEN = re.compile(r"[^\s,;]+")
# A real float grammar: sign, digits with optional point, optional exponent. No nan/inf/underscores.
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
_TILT_LINE = re.compile(r"\s*TILT\s*=\s*(.*?)\s*\Z", re.IGNORECASE)
_KEYWORD_LINE = re.compile(r"\s*\[([^\]]*)\](.*)\Z")
_VERSION_LM63 = re.compile(r"IES(?:NA)?\s*:\s*LM-63-?(\S*)", re.IGNORECASE)
_VERSION_SHORT = re.compile(r"IESNA\s*(\d{2})\Z", re.IGNORECASE)
# Bytes that never occur in text: NUL and the C0 controls other than \t \n \v \f \r and
# Ctrl-Z (0x1A, the DOS end-of-file mark some old files end with).
_BINARY = re.compile(rb"[\x00-\x08\x0e-\x19\x1b-\x1f\x7f]")


# ----------------------------------------------------------------------------------------------
# Records
# ----------------------------------------------------------------------------------------------
@dataclass(eq=False)
class TiltData:
    """The TILT=INCLUDE block: lamp output factor versus lamp tilt.

    geometry : int
        Lamp-to-luminaire geometry code 1, 2 or 3 (LM-63).
    angles : (n,) float64, degrees, strictly increasing
    factors : (n,) float64, dimensionless multiplying factors (>= 0)

    Stored and written back; not applied to intensities (EXT_lights_ies does not require it and
    the tilt of a lamp in a scene is unknown to a profile).
    """

    geometry: int
    angles: np.ndarray
    factors: np.ndarray


@dataclass(eq=False)
class IESProfile:
    """One LM-63 photometric profile, numbers as in the file.

    Fields
    ------
    version : "LM-63-1986" | "LM-63-1991" | "LM-63-1995" | "LM-63-2002" | "LM-63-2019"
    version_line : str or None -- the first line as written (None for 1986 files)
    keywords : list of (name, value) -- file order; ``[MORE]`` lines joined with "\\n"
    labels : list of str -- free-text (non-keyword) lines before TILT
    tilt : "NONE" | "INCLUDE" | the file name of ``TILT=<filename>`` (never opened)
    tilt_data : TiltData or None -- present for INCLUDE
    n_lamps : int; lumens_per_lamp : float (-1 = absolute photometry); candela_multiplier : float
    photometric_type : "C" | "B" | "A" (file codes 1, 2, 3). Types A/B with vertical angles
        0..90: negative vertical angles are outside the measured range and read 0 (no mirroring),
        the same rule as Type C's vertical coverage.
    units_type : int (1 feet, 2 metres); width, length, height : float, in those units
    ballast_factor : float
    ballast_lamp_factor : float -- 2nd value of record 2: the ballast-lamp photometric factor
        before LM-63-2019, the *file generation type* in LM-63-2019 files (never applied there)
    input_watts : float, W
    vertical_angles : (nv,) float64, degrees, strictly increasing, as in the file
    horizontal_angles : (nh,) float64, degrees, strictly increasing, as in the file
    candela : (nh, nv) float64, candela before any factor; row = horizontal angle
    path : str or None; warnings : list of str (tolerated oddities, in file order)

    Evaluation (why bilinear): every symmetry is unfolded to an explicit table over the whole
    sphere (Type C: H over one full period, so 0/360 and every mirror seam are ordinary interior
    knots) and the table is interpolated *linearly in each angle*. That interpolant is continuous
    across seams and the wrap, it is monotone between knots, never negative and never overshoots
    at beam cut-offs (cubic interpolation rings and needs clamping), and it is exactly the function
    LM-63 flux tools integrate (linear in V with exact sine weighting, trapezoid in H), so
    :meth:`total_flux` can integrate it in closed form and agree with published lumens. Outside the
    measured vertical range (e.g. above 90 deg for a 0..90 file) the intensity is 0.
    """

    version: str
    version_line: str | None
    keywords: list
    labels: list
    tilt: str
    tilt_data: TiltData | None
    n_lamps: int
    lumens_per_lamp: float
    candela_multiplier: float
    photometric_type: str
    units_type: int
    width: float
    length: float
    height: float
    ballast_factor: float
    ballast_lamp_factor: float
    input_watts: float
    vertical_angles: np.ndarray
    horizontal_angles: np.ndarray
    candela: np.ndarray
    path: str | None = None
    warnings: list = field(default_factory=list)

    # -- derived --------------------------------------------------------------------------------
    @property
    def scale(self) -> float:
        """Factor from file candela to intensity: multiplier x ballast x ballast-lamp factor.

        The ballast-lamp factor applies to files before LM-63-2019 only; in 2019 files that field
        is the file generation type and is ignored here.
        """
        s = float(self.candela_multiplier) * float(self.ballast_factor)
        if self.version != "LM-63-2019":
            s *= float(self.ballast_lamp_factor)
        return s

    @property
    def symmetry(self) -> str:
        """Horizontal symmetry the angle set implies.

        Type C: "rotational" (one H), "quadrant" (0..90), "bilateral_0_180" (0..180),
        "bilateral_90_270" (90..270, LM-63-1995), "none" (0..360, also with a missing 360 plane).
        Types A/B: "lateral" (H 0..90, I(-H) = I(H)), "none" (-90..90).
        """
        return _horizontal_symmetry(self.photometric_type, self.horizontal_angles)[0]

    @property
    def absolute_photometry(self) -> bool:
        """True when lumens per lamp is -1 (absolute photometry, common for LED luminaires)."""
        return float(self.lumens_per_lamp) < 0

    # -- evaluation -----------------------------------------------------------------------------
    def intensity(self, directions) -> np.ndarray:
        """Luminous intensity towards ``directions``.

        directions : (n, 3) float, light frame (photometric (0, 0) = -Z); need not be unit
            length (the angles are scale-invariant); a zero vector reads as -Z.
        Returns (n,) float64, candela, scale applied (:attr:`scale`).
        """
        d = _as_directions(directions)
        table = _unfolded_table(self)
        vert, horiz = photometric_from_light(d, self.photometric_type)
        return table.evaluate(vert, horiz)

    def total_flux(self) -> float:
        """Total luminous flux, lumens: the exact sphere integral of :meth:`intensity`.

        The interpolant is sum_jk c_jk phi_j(H) psi_k(V) with piecewise-linear hat functions, so
        the integral is sum_jk c_jk w_j u_k with closed-form 1-D weights:
        Type C: dOmega = sin V dV dH -> u_k = integral of psi_k(V) sin V (exact per segment:
        integral of (a + b t) sin t), w_j = trapezoid weight in H (exact for linear-in-H);
        Type B: dOmega = cos H dH dV (H the lateral angle) -> w_j cos-weighted, u_k trapezoid;
        Type A: dOmega = cos Y dX dY (Y = vertical) -> u_k cos-weighted, w_j trapezoid.
        Times :attr:`scale`.
        """
        return _unfolded_table(self).flux()

    def to_grid(self, resolution: int = 256) -> "ProfileGrid":
        """Resample to the kernel-ready octahedral :class:`ProfileGrid` (R x R cells + border).

        values[j+1, i+1] = intensity at the centre of cell (i, j); border cells repeat the cell
        reflected back across the square's edge, so bilinear lookups never leave the array.
        """
        r = int(resolution)
        if r != resolution or not 2 <= r <= 8192:
            raise ValueError(f"grid resolution must be an integer in [2, 8192], got {resolution!r}")
        vert, horiz = _grid_angles(r, self.photometric_type)
        inner = _unfolded_table(self).evaluate(vert, horiz).reshape(r, r).astype(np.float32)
        values = np.empty((r + 2, r + 2), dtype=np.float32)
        values[1:-1, 1:-1] = inner
        # (1+e, v) is the point (1-e, -v); (u, 1+e) is (-u, 1-e); corners apply both.
        values[1:-1, 0] = inner[::-1, 0]
        values[1:-1, -1] = inner[::-1, -1]
        values[0, 1:-1] = inner[0, ::-1]
        values[-1, 1:-1] = inner[-1, ::-1]
        values[0, 0] = inner[-1, -1]
        values[0, -1] = inner[-1, 0]
        values[-1, 0] = inner[0, -1]
        values[-1, -1] = inner[0, 0]
        return ProfileGrid(values=values, resolution=r)

    def validate(self) -> None:
        """Check the in-memory fields are a profile this module can evaluate and write.

        Raises IESParseError(path, None, reason). Parsing already runs these checks with lines.
        """
        _check_profile(self)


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
    d = _as_directions(directions)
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


def _as_directions(directions) -> np.ndarray:
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim == 1 and d.shape[0] == 3:
        d = d[None, :]
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must have shape (n, 3), got {np.shape(directions)}")
    if not np.isfinite(d).all():
        raise ValueError("directions must be finite")
    return d


# ----------------------------------------------------------------------------------------------
# Symmetry: angle-set classification and unfolding to the whole sphere
# ----------------------------------------------------------------------------------------------
def _near(a: float, b: float) -> bool:
    return abs(a - b) <= _ANGLE_TOL


def _horizontal_symmetry(ptype: str, h: np.ndarray) -> tuple[str, list[str]]:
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
        if h.size == 1:
            if not _near(first, 0.0):
                warns.append(f"single horizontal angle {first:g} (LM-63 writes 0): read as rotationally symmetric")
            return "rotational", warns
        if not (-360.0 - _ANGLE_TOL <= first and last <= 720.0 + _ANGLE_TOL):
            raise ValueError(f"Type C horizontal angles {first:g}..{last:g} are outside -360..720 degrees")
        if _near(span, 90.0):
            if not _near(math.remainder(first, 90.0), 0.0):
                raise ValueError(f"Type C horizontal angles {first:g}..{last:g}: a quadrant must start on a 90 degree plane")
            if not _near(first, 0.0):
                warns.append(f"non-standard quadrant {first:g}..{last:g} (LM-63 uses 0..90)")
            plane(90.0)
            return "quadrant", warns
        if _near(span, 180.0):
            plane(180.0)
            start = math.remainder(first, 180.0)
            if _near(start, 0.0):
                if not _near(first, 0.0):
                    warns.append(f"non-standard half range {first:g}..{last:g} (LM-63 uses 0..180)")
                return "bilateral_0_180", warns
            if _near(abs(start), 90.0):
                if not _near(first, 90.0):
                    warns.append(f"non-standard half range {first:g}..{last:g} (LM-63-1995 uses 90..270)")
                return "bilateral_90_270", warns
            raise ValueError(
                f"Type C horizontal angles {first:g}..{last:g}: a half range must start at 0 or 90 degrees")
        if _near(span, 360.0):
            plane(360.0)
            if not _near(first, 0.0):
                warns.append(f"non-standard full range {first:g}..{last:g} (LM-63 uses 0..360): read as periodic")
            return "none", warns
        if span > 360.0:
            raise ValueError(f"Type C horizontal angles {first:g}..{last:g} span more than 360 degrees")
        gap = 360.0 - span
        if span > 180.0 and gap <= float(np.max(np.diff(h))) + _ANGLE_TOL:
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
    lo, hi = (-90.0, 90.0) if ptype == "B" else (-180.0, 180.0)
    if first < lo - _ANGLE_TOL or last > hi + _ANGLE_TOL:
        raise ValueError(f"Type {ptype} horizontal angles {first:g}..{last:g} are outside {lo:g}..{hi:g} degrees")
    if _near(first, 0.0):
        if h[1] <= 0.0:
            raise ValueError(f"horizontal angles {first:g} and {h[1]:g} both lie on the 0 degree plane")
        if not _near(last, 90.0):
            warns.append(f"non-standard Type {ptype} horizontal range 0..{last:g} (LM-63 uses 0..90): mirrored, 0 beyond")
        return "lateral", warns
    if not (_near(first, -90.0) and _near(last, 90.0)):
        warns.append(f"non-standard Type {ptype} horizontal range {first:g}..{last:g} (LM-63 uses -90..90): 0 outside")
    return "none", warns


def _vertical_warnings(ptype: str, v: np.ndarray) -> list[str]:
    """Check a vertical angle set -> warnings; ValueError(reason) if unusable."""
    if v.size < 2:
        raise ValueError(f"at least 2 vertical angles are needed, got {v.size}")
    first, last = float(v[0]), float(v[-1])
    if ptype == "C":
        lo, hi, std = 0.0, 180.0, ((0.0, 90.0), (90.0, 180.0), (0.0, 180.0))
    elif ptype == "B":
        lo, hi, std = -180.0, 180.0, ((-90.0, 90.0), (0.0, 90.0))
    else:
        lo, hi, std = -90.0, 90.0, ((-90.0, 90.0), (0.0, 90.0))
    if first < lo - _ANGLE_TOL or last > hi + _ANGLE_TOL:
        raise ValueError(f"Type {ptype} vertical angles {first:g}..{last:g} are outside {lo:g}..{hi:g} degrees")
    if not any(_near(first, a) and _near(last, b) for a, b in std):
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


def _unfolded_table(p: IESProfile) -> _Table:
    """Unfold the file's angle sets to a whole-sphere table (cheap: a few array copies)."""
    v = np.asarray(p.vertical_angles, dtype=np.float64)
    h = np.asarray(p.horizontal_angles, dtype=np.float64)
    c = np.asarray(p.candela, dtype=np.float64) * p.scale
    sym, _ = _horizontal_symmetry(p.photometric_type, h)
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
        elif h[-1] - h[0] > 360.0 - _ANGLE_TOL:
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


# ----------------------------------------------------------------------------------------------
# Octahedral grid (kernel-ready form)
# ----------------------------------------------------------------------------------------------
def octahedral_from_direction(directions) -> np.ndarray:
    """Octahedral map coordinates of light-frame directions.

    directions : (n, 3) float, any non-zero length (zero reads as -Z).
    Returns (n, 2) float64 uv in [-1, 1]^2; the centre (0, 0) is -Z (nadir), the corners +Z.
    s = d / (|x|+|y|+|z|); lower hemisphere (s.z <= 0): uv = (s.x, s.y); upper: folded outwards,
    uv = ((1-|s.y|) sgn s.x, (1-|s.x|) sgn s.y) with sgn(0) = +1.
    """
    d = _as_directions(directions)
    l1 = np.abs(d).sum(axis=1)
    l1 = np.where(l1 > 0.0, l1, 1.0)
    s = d / l1[:, None]
    sx, sy, sz = s[:, 0], s[:, 1], s[:, 2]
    sgx = np.where(sx >= 0.0, 1.0, -1.0)
    sgy = np.where(sy >= 0.0, 1.0, -1.0)
    upper = sz > 0.0
    u = np.where(upper, (1.0 - np.abs(sy)) * sgx, sx)
    v = np.where(upper, (1.0 - np.abs(sx)) * sgy, sy)
    return np.stack([u, v], axis=1)


def direction_from_octahedral(uv) -> np.ndarray:
    """Unit light-frame directions of octahedral coordinates (inverse of the above).

    uv : (n, 2) float in [-1, 1]^2. Returns (n, 3) float64 unit vectors.
    """
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must have shape (n, 2), got {uv.shape}")
    u, v = uv[:, 0], uv[:, 1]
    z = np.abs(u) + np.abs(v) - 1.0
    sgu = np.where(u >= 0.0, 1.0, -1.0)
    sgv = np.where(v >= 0.0, 1.0, -1.0)
    upper = z > 0.0
    x = np.where(upper, (1.0 - np.abs(v)) * sgu, u)
    y = np.where(upper, (1.0 - np.abs(u)) * sgv, v)
    d = np.stack([x, y, z], axis=1)
    return d / np.linalg.norm(d, axis=1)[:, None]


@functools.lru_cache(maxsize=8)
def _grid_angles(r: int, photometric_type: str) -> tuple[np.ndarray, np.ndarray]:
    """Photometric angles (vertical, horizontal), each (r*r,) float64 degrees, read-only, of the
    octahedral cell centres of an r x r grid, row-major (row = v). The same for every profile of
    a type, so a bake with many profiles computes them once (two thirds of to_grid's time)."""
    centres = -1.0 + (np.arange(r) + 0.5) * (2.0 / r)
    uu, vv = np.meshgrid(centres, centres)  # row index = v, column index = u
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
    vert, horiz = photometric_from_light(direction_from_octahedral(uv), photometric_type)
    vert.flags.writeable = False
    horiz.flags.writeable = False
    return vert, horiz


@dataclass(frozen=True)
class ProfileGrid:
    """A profile resampled once on the host: octahedral map of the light-frame sphere.

    values : (R+2, R+2) float32, candela with scale applied; row index = v, column index = u;
        values[j+1, i+1] is the intensity at the centre of cell (i, j), u_i = -1 + (i+0.5) 2/R;
        a 1-cell border holds the reflected neighbours so a bilinear tap never leaves the array.
    resolution : int, R.
    """

    values: np.ndarray
    resolution: int

    def __post_init__(self):
        r = self.resolution
        if self.values.shape != (r + 2, r + 2) or self.values.dtype != np.float32:
            raise ValueError(f"ProfileGrid values must be ({r + 2}, {r + 2}) float32, got "
                             f"{self.values.shape} {self.values.dtype}")

    def lookup(self, directions) -> np.ndarray:
        """Bilinear lookup -- the numpy twin of the kernel's.

        directions : (n, 3) float, light frame. Returns (n,) float64 candela.
        fx = (u+1) R/2 + 0.5 (padded index space, within [0.5, R+0.5]); i0 = floor(fx); taps
        values[j0:j0+2, i0:i0+2].
        """
        uv = octahedral_from_direction(directions)
        r = self.resolution
        fx = (uv[:, 0] + 1.0) * (0.5 * r) + 0.5
        fy = (uv[:, 1] + 1.0) * (0.5 * r) + 0.5
        i0 = np.clip(np.floor(fx).astype(np.int64), 0, r)
        j0 = np.clip(np.floor(fy).astype(np.int64), 0, r)
        tx = np.clip(fx - i0, 0.0, 1.0)
        ty = np.clip(fy - j0, 0.0, 1.0)
        val = self.values.astype(np.float64)
        top = val[j0, i0] + tx * (val[j0, i0 + 1] - val[j0, i0])
        bot = val[j0 + 1, i0] + tx * (val[j0 + 1, i0 + 1] - val[j0 + 1, i0])
        return top + ty * (bot - top)


# ----------------------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------------------
def read_ies(source, *, name: str | None = None) -> IESProfile:
    """Parse an IES LM-63 file.

    source : path (str or os.PathLike) or the file's bytes. name : what to call the file in
        messages and ``profile.path`` (default: the path; None for bytes).
    Returns an :class:`IESProfile`; raises IESParseError(path, line, reason) for malformed input.
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
        path = name
    else:
        path = os.fspath(source)
        try:
            with open(path, "rb") as f:
                data = f.read()
        except OSError as e:
            raise IESParseError(name or path, None, f"cannot read file: {e.strerror or e}") from None
        path = name or path
    return _parse(data, path)


def _decode(data: bytes, path) -> str:
    m = _BINARY.search(data)
    if m:
        line = data.count(b"\n", 0, m.start()) + 1
        raise IESParseError(path, line, f"binary data (byte 0x{data[m.start()]:02x}): not an IES text file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")  # every byte decodes; old files carry Latin-1 keywords
    if text.startswith("\ufeff"):
        text = text[1:]
    return text.replace("\r\n", "\n").replace("\r", "\n").rstrip("\x1a")


def _version_of(first_line: str) -> tuple[str | None, str | None, list[str]]:
    """(version, version_line, warnings) of a first line; version None = not a version line."""
    s = first_line.strip()
    if s in _STANDARD_TAGS:
        return _STANDARD_TAGS[s], s, []
    m = _VERSION_LM63.match(s)
    if m:
        digits = re.match(r"\d{2}(?:\d{2})?(?!\d)", m.group(1))
        year = None
        if digits:
            yy = int(digits.group(0))
            year = yy if yy >= 1000 else (1900 + yy if yy >= 50 else 2000 + yy)
        if year in _KNOWN_YEARS:
            return _KNOWN_YEARS[year], s, [f"non-standard version line {s!r}: read as {_KNOWN_YEARS[year]}"]
        return VERSIONS[-1], s, [f"unknown version line {s!r}: read as {VERSIONS[-1]} (the newest known)"]
    m = _VERSION_SHORT.match(s)
    if m:
        yy = int(m.group(1))
        year = 1900 + yy if yy >= 50 else 2000 + yy
        version = _KNOWN_YEARS.get(year, VERSIONS[-1])
        return version, s, [f"non-standard version line {s!r}: read as {version}"]
    return None, None, []


class _Tokens:
    """The numbers after the TILT line, each with its 1-based line, consumed in order."""

    def __init__(self, lines: list[str], first_line_no: int, path):
        toks: list[str] = []
        line_of: list[int] = []
        for no, line in enumerate(lines, start=first_line_no):
            found = _TOKEN.findall(line)
            if found:
                toks.extend(found)
                line_of.extend([no] * len(found))
        self.toks, self.line_of, self.path = toks, line_of, path
        self.pos = 0
        self.end_line = first_line_no + len(lines) - 1

    def remaining(self) -> int:
        return len(self.toks) - self.pos

    def line(self, k: int | None = None) -> int:
        k = self.pos if k is None else k
        if k < len(self.line_of):
            return self.line_of[k]
        return self.line_of[-1] if self.line_of else self.end_line

    def error(self, k: int | None, reason: str) -> IESParseError:
        return IESParseError(self.path, self.line(k), reason)

    def floats(self, n: int, what: str) -> tuple[np.ndarray, int]:
        """Next n numbers -> ((n,) float64, index of the first); checks each is a finite number."""
        start = self.pos
        if n > self.remaining():
            raise self.error(len(self.toks) - 1 if self.toks else None,
                             f"file ends inside {what}: expected {n} values, found {self.remaining()}")
        chunk = self.toks[start:start + n]
        for k, tok in enumerate(chunk):
            if not _NUMBER.match(tok):
                raise self.error(start + k, f"{tok!r} is not a number (reading {what})")
        vals = np.array(chunk, dtype=np.float64)
        bad = ~np.isfinite(vals)
        if bad.any():
            k = int(np.argmax(bad))
            raise self.error(start + k, f"{chunk[k]!r} is out of range (reading {what})")
        self.pos += n
        return vals, start

    def number(self, what: str) -> float:
        return float(self.floats(1, what)[0][0])

    def nonnegative(self, what: str, name: str | None = None) -> float:
        """A number that must be >= 0; ``name`` words the error (default ``what``)."""
        k = self.pos
        v = self.number(what)
        if v < 0:
            raise self.error(k, f"negative {name or what} {v:g}")
        return v

    def integer(self, what: str, lo: int, hi: int | None = None) -> int:
        k = self.pos
        x = self.number(what)
        if not x.is_integer():
            raise self.error(k, f"{what} must be an integer, got {self.toks[k]!r}")
        if x < lo or (hi is not None and x > hi):
            rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise self.error(k, f"{what} must be {rng}, got {self.toks[k]!r}")
        return int(x)


def _increasing(vals: np.ndarray, start: int, tokens: _Tokens, what: str) -> None:
    d = np.diff(vals)
    if d.size and not (d > 0).all():
        k = int(np.argmax(~(d > 0))) + 1
        raise tokens.error(start + k, f"{what} must increase strictly: {vals[k - 1]:g} then {vals[k]:g}")


def _parse(data: bytes, path) -> IESProfile:
    if not data.strip():
        raise IESParseError(path, None, "empty file")
    text = _decode(data, path)
    lines = text.split("\n")
    if not text.strip():
        raise IESParseError(path, None, "empty file")
    warnings: list[str] = []

    version, version_line, vwarn = _version_of(lines[0])
    warnings += vwarn
    if version is None:
        version = "LM-63-1986"  # no version line: the first line is already a label
    keywords: list[tuple[str, str]] = []
    labels: list[str] = []
    tilt_index = None
    for idx in range(1 if version_line is not None else 0, len(lines)):
        line = lines[idx]
        m = _TILT_LINE.match(line)
        if m:
            tilt_index = idx
            break
        k = _KEYWORD_LINE.match(line)
        if k:
            kw, value = k.group(1).strip(), k.group(2).strip()
            if kw.upper() == "MORE":
                if keywords:
                    keywords[-1] = (keywords[-1][0], keywords[-1][1] + "\n" + value)
                else:
                    warnings.append(f"line {idx + 1}: [MORE] before any keyword, kept as a label")
                    labels.append(value)
            else:
                keywords.append((kw, value))
        elif line.strip():
            labels.append(line.strip())
    if tilt_index is None:
        last = len(lines) - (1 if lines[-1] == "" else 0)
        raise IESParseError(path, last, "no TILT= line: the header must end with TILT=NONE, "
                                              "TILT=INCLUDE or TILT=<filename>")
    tilt_value = m.group(1)
    if not tilt_value:
        raise IESParseError(path, tilt_index + 1, "TILT= has no value (expected NONE, INCLUDE or a file name)")
    if tilt_value.upper() in ("NONE", "INCLUDE"):
        tilt = tilt_value.upper()
    else:
        tilt = tilt_value
        warnings.append(f"TILT={tilt_value} refers to an external tilt file, which is not read "
                        "(tilt factors are not applied)")
        if version == "LM-63-2019":
            warnings.append("LM-63-2019 does not allow TILT=<filename>")

    tokens = _Tokens(lines[tilt_index + 1:], tilt_index + 2, path)
    if tokens.remaining() == 0:
        raise IESParseError(path, tilt_index + 1, "file ends after the TILT line (no photometric data)")
    tilt_data = None
    if tilt == "INCLUDE":
        geometry = tokens.integer("TILT lamp-to-luminaire geometry", 1, 3)
        k = tokens.pos
        n_tilt = tokens.integer("number of TILT angle/factor pairs", 1)
        if 2 * n_tilt > tokens.remaining():
            raise tokens.error(k, f"TILT block declares {n_tilt} pairs but only {tokens.remaining()} "
                                  "values remain in the file")
        angles, start = tokens.floats(n_tilt, "TILT angles")
        _increasing(angles, start, tokens, "TILT angles")
        factors, start = tokens.floats(n_tilt, "TILT multiplying factors")
        if (factors < 0).any():
            k = int(np.argmax(factors < 0))
            raise tokens.error(start + k, f"negative TILT multiplying factor {factors[k]:g}")
        tilt_data = TiltData(geometry=geometry, angles=angles, factors=factors)

    n_lamps = tokens.integer("number of lamps", 0)
    lumens = tokens.number("lumens per lamp")
    multiplier = tokens.nonnegative("candela multiplier")
    k_nv = tokens.pos
    nv = tokens.integer("number of vertical angles", 2)
    nh = tokens.integer("number of horizontal angles", 1)
    need = 3 + nv + nh + nv * nh
    if need > tokens.remaining() - 5:  # 5 = rest of record 1
        raise tokens.error(k_nv, f"header declares {nv} vertical x {nh} horizontal angles, which needs "
                                 f"{need + 5} more values, but only {tokens.remaining()} remain up to the "
                                 f"end of the file at line {tokens.line(len(tokens.toks) - 1)} "
                                 "(truncated file or wrong counts)")
    k_type = tokens.pos
    code = tokens.number("photometric type")
    if not code.is_integer() or int(code) not in _TYPE_FROM_CODE:
        raise tokens.error(k_type, f"unknown photometric type {tokens.toks[k_type]!r} (expected 1 = C, 2 = B, 3 = A)")
    ptype = _TYPE_FROM_CODE[int(code)]
    k_units = tokens.pos
    units = tokens.number("units type")
    if not units.is_integer():
        raise tokens.error(k_units, f"units type must be an integer, got {tokens.toks[k_units]!r}")
    units = int(units)
    if units not in (1, 2):
        warnings.append(f"line {tokens.line(k_units)}: unknown units type {units} (1 = feet, 2 = metres)")
    width = tokens.number("luminous opening width")
    length = tokens.number("luminous opening length")
    height = tokens.number("luminous opening height")
    ballast = tokens.nonnegative("ballast factor")
    k_blp = tokens.pos
    blp = tokens.nonnegative("ballast-lamp photometric factor / file generation type",
                             "ballast-lamp photometric factor")
    if version == "LM-63-2019" and not any(abs(blp - g) < 5e-6 for g in FILE_GENERATION_TYPES):
        warnings.append(f"line {tokens.line(k_blp)}: unknown LM-63-2019 file generation type {blp:g}")
    watts = tokens.number("input watts")

    vert, start_v = tokens.floats(nv, "vertical angles")
    _increasing(vert, start_v, tokens, "vertical angles")
    horiz, start_h = tokens.floats(nh, "horizontal angles")
    _increasing(horiz, start_h, tokens, "horizontal angles")
    try:
        warnings += [f"line {tokens.line(start_v)}: {w}" for w in _vertical_warnings(ptype, vert)]
    except ValueError as e:
        raise tokens.error(start_v, str(e)) from None
    try:
        warnings += [f"line {tokens.line(start_h)}: {w}" for w in _horizontal_symmetry(ptype, horiz)[1]]
    except ValueError as e:
        raise tokens.error(start_h, str(e)) from None
    cd, start_c = tokens.floats(nv * nh, "candela values")
    if (cd < 0).any():
        k = int(np.argmax(cd < 0))
        raise tokens.error(start_c + k, f"negative candela value {cd[k]:g}")
    cd = cd + 0.0  # -0.0 -> 0.0
    if tokens.remaining():
        warnings.append(f"line {tokens.line()}: {tokens.remaining()} values after the candela table ignored")

    profile = IESProfile(
        version=version, version_line=version_line, keywords=keywords, labels=labels, tilt=tilt,
        tilt_data=tilt_data, n_lamps=n_lamps, lumens_per_lamp=lumens, candela_multiplier=multiplier,
        photometric_type=ptype, units_type=units, width=width, length=length, height=height,
        ballast_factor=ballast, ballast_lamp_factor=blp, input_watts=watts, vertical_angles=vert,
        horizontal_angles=horiz, candela=cd.reshape(nh, nv), path=path, warnings=warnings)
    peak = float(cd.max()) * profile.scale
    if peak > _MAX_CANDELA:
        raise tokens.error(start_c + int(np.argmax(cd)),
                           f"peak intensity {peak:g} cd (candela x factors) is not plausible")
    if ptype == "C" and profile.symmetry == "none" and horiz[-1] - horiz[0] > 360.0 - _ANGLE_TOL:
        seam = float(np.max(np.abs(profile.candela[-1] - profile.candela[0])))
        if seam > 1e-9 * max(float(cd.max()), 1e-300):
            warnings.append(f"the {horiz[-1]:g} and {horiz[0]:g} planes differ by up to {seam:g} cd; "
                            "both kept as written")
    return profile


# ----------------------------------------------------------------------------------------------
# Validation of in-memory profiles
# ----------------------------------------------------------------------------------------------
def _check_profile(p: IESProfile) -> None:
    def fail(reason):
        raise IESParseError(p.path, None, reason)

    if p.version not in VERSIONS:
        fail(f"unknown version {p.version!r} (expected one of {', '.join(VERSIONS)})")
    if p.photometric_type not in _CODE_FROM_TYPE:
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
        _vertical_warnings(p.photometric_type, v)
        _horizontal_symmetry(p.photometric_type, h)
    except ValueError as e:
        fail(str(e))
    if c.size and float(c.max()) * p.scale > _MAX_CANDELA:
        fail("peak intensity (candela x factors) is not plausible")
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


def make_profile(vertical_angles, horizontal_angles, candela, *, photometric_type: str = "C",
                 candela_multiplier: float = 1.0, keywords=None, name: str | None = None) -> IESProfile:
    """Build a validated in-memory LM-63-2002 profile.

    vertical_angles : (nv,) degrees; horizontal_angles : (nh,) degrees (strictly increasing, with
    the same range rules as files); candela : (nh, nv) candela (or (nv,) when nh == 1).
    keywords : list of (name, value) or dict. Absolute photometry (lumens -1), 1 lamp, metres,
    ballast factors 1, TILT=NONE. Raises IESParseError(name, None, reason) for invalid input.
    """
    v = np.array(vertical_angles, dtype=np.float64, ndmin=1)
    h = np.array(horizontal_angles, dtype=np.float64, ndmin=1)
    c = np.array(candela, dtype=np.float64)
    if c.ndim == 1 and h.size == 1:
        c = c[None, :]
    if isinstance(keywords, dict):
        keywords = list(keywords.items())
    p = IESProfile(
        version="LM-63-2002", version_line=_VERSION_LINES["LM-63-2002"],
        keywords=[(str(k), str(val)) for k, val in (keywords or [])], labels=[], tilt="NONE",
        tilt_data=None, n_lamps=1, lumens_per_lamp=-1.0, candela_multiplier=float(candela_multiplier),
        photometric_type=photometric_type, units_type=2, width=0.0, length=0.0, height=0.0,
        ballast_factor=1.0, ballast_lamp_factor=1.0, input_watts=0.0, vertical_angles=v,
        horizontal_angles=h, candela=c + 0.0, path=name, warnings=[])
    _check_profile(p)
    return p


def isotropic_profile(candela: float) -> IESProfile:
    """A profile of ``candela`` cd in every direction (V 0..180, H {0}); flux 4 pi candela lm."""
    i = float(candela)
    return make_profile([0.0, 180.0], [0.0], [[i, i]], name=f"isotropic {i:g} cd")


# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------
def _fmt(x) -> str:
    """Shortest text that reads back as exactly the same float64 (repr precision)."""
    x = float(x)
    return "0" if x == 0.0 else repr(x)


def _wrap(values) -> list[str]:
    """Numbers as record lines of at most _MAX_RECORD_LINE characters."""
    out, cur = [], ""
    for s in (_fmt(x) for x in values):
        if cur and len(cur) + 1 + len(s) > _MAX_RECORD_LINE:
            out.append(cur)
            cur = s
        else:
            cur = f"{cur} {s}" if cur else s
    if cur:
        out.append(cur)
    return out


def write_ies(profile: IESProfile, path, *, version: str = "LM-63-2002") -> None:
    """Write ``profile`` as an LM-63-2002 or LM-63-2019 file (or LM-63-1995, the same layout under
    the older version line, e.g. for a Type C 90..270 table), atomically (temp file + rename).

    Keywords in order (multi-line values as [MORE] lines); free-text labels (1986-style files)
    become ``[OTHER]`` keyword lines ahead of them, since later versions have no label lines;
    TILT=NONE / INCLUDE with its data / <filename> (refused for 2019); record lines wrapped to
    <= 256 characters with CR LF; every number in repr precision, so read -> write -> read gives
    the same floats.

    The 2nd value of record 2 is the ballast-lamp factor in 2002 and the file generation type in
    2019. Writing 2019 from an older profile writes 1.00001 ("undefined") and folds its ballast-lamp
    factor into the candela multiplier; writing 2002 from a 2019 profile writes 1 there (the
    generation type is dropped). Either way :attr:`IESProfile.scale` is preserved.
    """
    if version not in ("LM-63-1995", "LM-63-2002", "LM-63-2019"):
        raise ValueError(f"write_ies writes LM-63-1995, LM-63-2002 or LM-63-2019, not {version!r}")
    _check_profile(profile)
    p = profile
    multiplier = float(p.candela_multiplier)
    if version == "LM-63-2019":
        if p.tilt not in ("NONE", "INCLUDE"):
            raise ValueError("LM-63-2019 does not allow TILT=<filename>; write LM-63-2002 instead")
        if p.version == "LM-63-2019":
            field2 = float(p.ballast_lamp_factor)
        else:
            field2 = _UNDEFINED_GENERATION_TYPE
            multiplier *= float(p.ballast_lamp_factor)
    else:
        field2 = 1.0 if p.version == "LM-63-2019" else float(p.ballast_lamp_factor)

    lines = [_VERSION_LINES[version]]
    entries = [("OTHER", label) for label in p.labels] + list(p.keywords)
    for kw, value in entries:
        parts = str(value).split("\n")
        for tag, part in zip([kw] + ["MORE"] * (len(parts) - 1), parts):
            lines.append(f"[{tag}] {part}".rstrip())
    if p.tilt == "INCLUDE":
        t = p.tilt_data
        lines += ["TILT=INCLUDE", str(int(t.geometry)), str(len(t.angles))]
        lines += _wrap(t.angles) + _wrap(t.factors)
    else:
        lines.append(f"TILT={p.tilt}")
    v, h = np.asarray(p.vertical_angles), np.asarray(p.horizontal_angles)
    lines.append(" ".join([str(int(p.n_lamps)), _fmt(p.lumens_per_lamp), _fmt(multiplier), str(v.size),
                           str(h.size), str(_CODE_FROM_TYPE[p.photometric_type]), str(int(p.units_type)),
                           _fmt(p.width), _fmt(p.length), _fmt(p.height)]))
    lines.append(" ".join([_fmt(p.ballast_factor), _fmt(field2), _fmt(p.input_watts)]))
    lines += _wrap(v) + _wrap(h)
    for row in np.asarray(p.candela, dtype=np.float64):
        lines += _wrap(row)
    text = "\r\n".join(lines) + "\r\n"
    atomic.write_bytes(path, text.encode("utf-8"))

"""The :class:`IESProfile` record (numbers as in the file) and its evaluation; profiles built from arrays."""
from __future__ import annotations

from dataclasses import dataclass, field
import hashlib

import numpy as np

from ..memo import BoundedMemo
from .constants import VERSION_LINES
from .frames import as_directions, photometric_from_light
from .grid import ProfileGrid, grid_angles
from .unfold import horizontal_symmetry, unfolded_table
from .validate import check_profile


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
    eulumdat : EulumdatHeader or None -- the .ldt header of a profile read from EULUMDAT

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
    #: The EULUMDAT header (:class:`~.eulumdat.EulumdatHeader`) of a profile read from a .ldt file
    #: (lamp sets, LORL, DFF, dimensions in mm, ...); None for IES and in-memory profiles.
    eulumdat: object | None = None

    @property
    def source_format(self) -> str:
        """"EULUMDAT" for a profile read from a .ldt file, else "IES"."""
        return "IES" if self.eulumdat is None else "EULUMDAT"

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
        return horizontal_symmetry(self.photometric_type, self.horizontal_angles)[0]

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
        d = as_directions(directions)
        table = unfolded_table(self)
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
        return unfolded_table(self).flux()

    def to_grid(self, resolution: int = 256) -> "ProfileGrid":
        """Resample to the kernel-ready octahedral :class:`ProfileGrid`: the intensity at the
        (R+1) x (R+1) nodes of an R x R cell grid (R even, so nodes lie on the axis planes).
        Its values are read-only: the grid is kept for later calls on a profile with the same
        table (type, angles, candela, scale), so repeated bakes in one process resample once."""
        r = int(resolution)
        if r != resolution or not 2 <= r <= 8192 or r % 2:
            raise ValueError(f"grid resolution must be an even integer in [2, 8192], got {resolution!r}")
        key = _grid_key(self, r)
        hit = GRIDS.get(key)
        if hit is not None:
            return hit
        vert, horiz = grid_angles(r, self.photometric_type)
        values = unfolded_table(self).evaluate(vert, horiz).reshape(r + 1, r + 1).astype(np.float32)
        # read-only (the memo's rule): shared by every later bake of the same table, on any thread
        return GRIDS.put(key, ProfileGrid(values=values, resolution=r))

    def validate(self) -> None:
        """Check the in-memory fields are a profile this module can evaluate and write.

        Raises IESParseError(path, None, reason). Parsing already runs these checks with lines.
        """
        check_profile(self)




#: ProfileGrids by the content of the table they resample (see :func:`_grid_key`); a grid of the
#: default resolution is 264 KB, so the memo holds at most ~8 MB of them.
GRIDS = BoundedMemo(32)


def _grid_key(p: "IESProfile", r: int) -> bytes:
    """A digest of everything :func:`unfolded_table` and :func:`grid_angles` read: the type, the
    two angle arrays and the candela table (as float64 bytes, with their shapes), the scale and
    the resolution. A profile edited in place gets a new key, so it is resampled again."""
    h = hashlib.blake2b(digest_size=20)
    h.update(f"{p.photometric_type}|{r}|{float(p.scale)!r}|".encode())
    for a in (p.vertical_angles, p.horizontal_angles, p.candela):
        a = np.ascontiguousarray(a, dtype="<f8")
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.digest()


def make_profile(vertical_angles, horizontal_angles, candela, *, photometric_type: str = "C",
                 candela_multiplier: float = 1.0, keywords=None, name: str | None = None,
                 lumens_per_lamp: float = -1.0) -> IESProfile:
    """Build a validated in-memory LM-63-2002 profile.

    vertical_angles : (nv,) degrees; horizontal_angles : (nh,) degrees (strictly increasing, with
    the same range rules as files); candela : (nh, nv) candela (or (nv,) when nh == 1).
    keywords : list of (name, value) or dict. lumens_per_lamp : lm of the one lamp, or -1
    (default) for absolute photometry. 1 lamp, metres, ballast factors 1, TILT=NONE.
    Raises IESParseError(name, None, reason) for invalid input.
    """
    v = np.array(vertical_angles, dtype=np.float64, ndmin=1)
    h = np.array(horizontal_angles, dtype=np.float64, ndmin=1)
    c = np.array(candela, dtype=np.float64)
    if c.ndim == 1 and h.size == 1:
        c = c[None, :]
    if isinstance(keywords, dict):
        keywords = list(keywords.items())
    p = IESProfile(
        version="LM-63-2002", version_line=VERSION_LINES["LM-63-2002"],
        keywords=[(str(k), str(val)) for k, val in (keywords or [])], labels=[], tilt="NONE",
        tilt_data=None, n_lamps=1, lumens_per_lamp=float(lumens_per_lamp), candela_multiplier=float(candela_multiplier),
        photometric_type=photometric_type, units_type=2, width=0.0, length=0.0, height=0.0,
        ballast_factor=1.0, ballast_lamp_factor=1.0, input_watts=0.0, vertical_angles=v,
        horizontal_angles=h, candela=c + 0.0, path=name, warnings=[])
    check_profile(p)
    return p


def isotropic_profile(candela: float) -> IESProfile:
    """A profile of ``candela`` cd in every direction (V 0..180, H {0}); flux 4 pi candela lm."""
    i = float(candela)
    return make_profile([0.0, 180.0], [0.0], [[i, i]], name=f"isotropic {i:g} cd")



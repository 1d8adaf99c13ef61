"""EULUMDAT (.ldt): read into a Type C :class:`IESProfile`, write from any Type C profile.

Layout (one field a line; numbers may use a decimal comma; CR LF or LF; trailing blanks ignored)::

    1 company / databank     2 Ityp (0-3)    3 Isym (0-4)    4 Mc (C planes in 0..360)
    5 Dc (deg, 0 = uneven)   6 Ng (gamma angles)             7 Dg (deg, 0 = uneven)
    8 report number  9 luminaire name  10 luminaire number  11 file name  12 date / user
    13-15 luminaire length, width (0 = round), height (mm)
    16-17 luminous area length, width (0 = round) (mm)  18-21 its heights at C0, C90, C180, C270 (mm)
    22 DFF (%)  23 LORL (%)  24 conversion factor of the intensities  25 tilt during measurement (deg)
    26 n lamp sets, then per set: 26a lamps (negative: absolute photometry), 26b lamp type,
       26c total flux of the set (lm), 26d colour / CCT, 26e CRI group, 26f watts incl. ballast
    27 ten direct ratios (room indices 0.6 .. 5)   28 Mc C angles   29 Ng gamma angles
    30 intensities, cd per 1000 lm of lamp flux, plane after plane (gamma fastest)

The numeric block (27-30) is read as whitespace-separated numbers, so files that put several
values on one line or leave blank lines still read; every value keeps its line for messages.

Stored planes (Isym): 0 all Mc planes; 1 one plane (rotational); 2 C0..C180 (Mc/2 + 1 planes,
mirror about the C0-C180 plane); 3 C270..C360/C0..C90 in that order (Mc/2 + 1 planes, from index
3 Mc/4, mirror about the C90-C270 plane, the standard's Mc1 = 3 Mc/4 + 1); 4 C0..C90 (Mc/4 + 1).

Frame: the C-plane angle C *is* the Type C horizontal angle H of the IES reader and gamma is V:
C0 along the luminaire's length axis, C90 across it, counter-clockwise seen from above, gamma 0 =
nadir = light-frame -Z (:func:`~.frames.light_from_photometric`, Type C). Isym 3 becomes the
LM-63-1995 90..270 half (H = 180 - C, rows reversed), which is the same mirror in place.

Intensities: the profile keeps the file's cd/klm values and sets ``candela_multiplier`` =
lamp flux / 1000 x conversion factor, where the lamp flux is the **sum over every lamp set**
(26c). A negative lamp count marks absolute photometry (as LED files write it): |n| lamps, the
set's flux is the luminaire's and the values are still cd per 1000 lm of it (``lumens_per_lamp``
-1). The stated luminaire flux (:func:`~.sanity.stated_flux`) is lamp flux x LORL / 100.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
import re

import numpy as np

from .. import atomic
from ..errors import LDTParseError, ProfileError
from ..guards import DEFAULT_MAX_IES_VALUES
from .constants import ANGLE_TOL, MAX_CANDELA, MAX_LAMPS, MAX_LUMENS
from .profile import IESProfile
from .sanity import negative_candela_warning
from .source import profile_bytes
from .unfold import downward_flux
from .validate import check_profile

__all__ = ["LampSet", "EulumdatHeader", "read_ldt", "format_ldt", "write_ldt", "looks_like_ldt"]

# ASCII digits only: \d would take any Unicode digit ("\uff11" read as 1)
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
_BINARY = re.compile(rb"[\x00-\x08\x0e-\x19\x1b-\x1f\x7f]")
#: Plausibility bounds on counts read from a file, checked before anything is allocated.
MAX_PLANES = 3600
MAX_LAMP_SETS = 1000
#: Feet -> metres for IES dimensions (units type 1).
FOOT_M = 0.3048


@dataclass(eq=False)
class LampSet:
    """One EULUMDAT lamp set (26a-26f). count < 0 marks absolute photometry; flux in lm (the
    whole set's), watts including ballast."""

    count: int
    lamp_type: str
    flux: float
    colour: str
    cri: str
    watts: float


@dataclass(eq=False)
class EulumdatHeader:
    """The EULUMDAT fields an LM-63 profile has no place for, as written (lengths in mm, ratios in %)."""

    company: str
    ityp: int
    isym: int
    n_c: int
    dc: float
    n_g: int
    dg: float
    report_number: str
    luminaire_name: str
    luminaire_number: str
    file_name: str
    date_user: str
    luminaire_mm: tuple          # (length, width, height); width 0 = round
    area_mm: tuple               # (length, width); width 0 = round
    area_heights_mm: tuple       # at C0, C90, C180, C270
    dff: float
    lorl: float
    conversion_factor: float
    tilt_deg: float
    lamp_sets: list = field(default_factory=list)
    direct_ratios: tuple = (0.0,) * 10

    @property
    def lamp_flux(self) -> float:
        """Total lamp flux, lm: the sum of every lamp set's flux (what the cd/klm values refer to)."""
        return float(sum(s.flux for s in self.lamp_sets))

    @property
    def absolute(self) -> bool:
        """True when a lamp count is negative (absolute photometry)."""
        return any(s.count < 0 for s in self.lamp_sets)


# ----------------------------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------------------------
def _number(tok: str) -> float | None:
    t = tok.strip().replace(",", ".")
    if not _NUMBER.match(t):
        return None
    x = float(t)
    return x if math.isfinite(x) else None


def looks_like_ldt(data: bytes) -> bool:
    """True when the bytes have EULUMDAT's shape: lines 2-7 (Ityp .. Dg) one number each.

    An IES file never does: its line 2 is a keyword, a label or TILT=, and a version line
    (IESNA..., IES:LM-63...) decides at once.
    """
    head = data[:4096].decode("latin-1").replace("\r\n", "\n").replace("\r", "\n").lstrip("\ufeff")
    lines = head.split("\n")
    if len(lines) < 8 or lines[0].lstrip().upper().startswith(("IESNA", "IES:")):
        return False
    if any(line.lstrip().upper().startswith("TILT") for line in lines[:8]):
        return False  # a 1986-style IES file with one value a line
    # the ranges of Ityp / Isym are the reader's to check, with their line, not the detector's
    return all(_number(x) is not None for x in lines[1:7])


def read_ldt(source, *, name: str | None = None, max_values: int = DEFAULT_MAX_IES_VALUES) -> IESProfile:
    """Parse a EULUMDAT file into a Type C :class:`IESProfile` (``profile.eulumdat`` keeps the header).

    source : path (str or os.PathLike; a regular file) or the file's bytes. name : what to call
        the file in messages and ``profile.path`` (default: the path; None for bytes).
        max_values : the file-size budget, as for :func:`~ies_bake.photometry.read_ies`.
    Raises LDTParseError(path, line, reason) for malformed input.
    """
    data, label = profile_bytes(source, name, max_values, LDTParseError)
    return _parse(data, label, max_values)


class _Lines:
    """The header, line by line (1-based numbers in messages)."""

    def __init__(self, lines: list[str], path):
        self.lines, self.path, self.i = lines, path, 0

    def error(self, line: int | None, reason: str) -> LDTParseError:
        return LDTParseError(self.path, line, reason)

    def text(self, what: str) -> str:
        if self.i >= len(self.lines):
            raise self.error(len(self.lines), f"file ends before line {self.i + 1} ({what})")
        self.i += 1
        return self.lines[self.i - 1].strip()

    def number(self, what: str) -> float:
        tok = self.text(what)
        x = _number(tok)
        if x is None:
            raise self.error(self.i, f"{what}: {tok!r} is not a number")
        return x

    def integer(self, what: str, lo: int, hi: int) -> int:
        x = self.number(what)
        if not x.is_integer() or not lo <= x <= hi:
            raise self.error(self.i, f"{what} must be an integer in {lo}..{hi}, got {self.lines[self.i - 1].strip()!r}")
        return int(x)


class _Numbers:
    """Every number after the lamp sets, each with its line."""

    def __init__(self, lines: list[str], first_line_no: int, path):
        self.toks: list[str] = []
        self.line_of: list[int] = []
        for no, line in enumerate(lines, start=first_line_no):
            for tok in line.split():
                self.toks.append(tok)
                self.line_of.append(no)
        self.path, self.pos, self.last_line = path, 0, first_line_no + len(lines) - 1

    def line(self, k: int) -> int:
        return self.line_of[k] if k < len(self.line_of) else self.last_line

    def take(self, n: int, what: str) -> tuple[np.ndarray, int]:
        if n > len(self.toks) - self.pos:
            raise LDTParseError(self.path, self.line(len(self.toks) - 1) if self.toks else self.last_line,
                                f"file ends inside {what}: expected {n} values, found {len(self.toks) - self.pos}")
        start = self.pos
        out = np.empty(n)
        for k in range(n):
            x = _number(self.toks[start + k])
            if x is None:
                raise LDTParseError(self.path, self.line(start + k),
                                    f"{self.toks[start + k]!r} is not a number (reading {what})")
            out[k] = x
        self.pos += n
        return out, start


def _decode(data: bytes, path) -> list[str]:
    m = _BINARY.search(data)
    if m:
        raise LDTParseError(path, data.count(b"\n", 0, m.start()) + 1,
                            f"binary data (byte 0x{data[m.start()]:02x}): not a EULUMDAT text file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("cp1252", errors="replace")  # EULUMDAT files are Windows ANSI
    text = text.lstrip("\ufeff").replace("\r\n", "\n").replace("\r", "\n").rstrip("\x1a")
    return text.split("\n")


def _stored_planes(isym: int, c: np.ndarray, line_c: int, lines: _Lines) -> tuple[np.ndarray, np.ndarray]:
    """(order, h): the stored rows taken in ``order`` are the profile's rows at horizontal angles
    ``h`` (degrees, increasing). c : (Mc,) the file's C angles; line_c : their first line."""
    mc = c.size

    def need(cond, reason):
        if not cond:
            raise lines.error(line_c, reason)

    def at(k, angle):
        return abs(c[k] - angle) <= ANGLE_TOL

    if isym == 1 or mc == 1:
        return np.array([0]), np.array([0.0])
    if isym == 0:
        return np.arange(mc), c.copy()
    if isym == 2:
        need(mc % 2 == 0 and at(0, 0.0) and at(mc // 2, 180.0),
             f"Isym 2 needs an even number of C planes with C0 first and C180 at index Mc/2; got Mc {mc}")
        n = mc // 2 + 1
        return np.arange(n), c[:n].copy()
    if isym == 4:
        need(mc % 4 == 0 and at(0, 0.0) and at(mc // 4, 90.0),
             f"Isym 4 needs Mc divisible by 4 with C0 first and C90 at index Mc/4; got Mc {mc}")
        n = mc // 4 + 1
        return np.arange(n), c[:n].copy()
    # Isym 3: planes C270 .. C360/C0 .. C90 from index 3 Mc/4; as the 90..270 half, H = 180 - C,
    # which runs backwards through the stored rows.
    need(mc % 4 == 0 and at(3 * mc // 4, 270.0) and at(mc // 4, 90.0),
         f"Isym 3 needs Mc divisible by 4 with C90 at index Mc/4 and C270 at 3 Mc/4; got Mc {mc}")
    n = mc // 2 + 1
    idx = (3 * mc // 4 + np.arange(n)) % mc
    h = np.mod(180.0 - c[idx], 360.0)
    h[0], h[-1] = 270.0, 90.0
    return np.arange(n)[::-1], h[::-1].copy()


def _parse(data: bytes, path, max_values: int = DEFAULT_MAX_IES_VALUES) -> IESProfile:
    if not data.strip():
        raise LDTParseError(path, None, "empty file")
    lines = _Lines(_decode(data, path), path)
    warnings: list[str] = []
    company = lines.text("company identification")
    ityp = lines.integer("type indicator Ityp", 0, 3)
    isym = lines.integer("symmetry indicator Isym", 0, 4)
    mc = lines.integer("number of C planes Mc", 1, MAX_PLANES)
    dc = lines.number("C plane distance Dc")
    ng = lines.integer("number of gamma angles Ng", 2, MAX_PLANES)
    dg = lines.number("gamma distance Dg")
    texts = [lines.text(w) for w in ("measurement report number", "luminaire name", "luminaire number",
                                     "file name", "date / user")]
    dims = [lines.number(w) for w in ("luminaire length", "luminaire width", "luminaire height",
                                      "luminous area length", "luminous area width", "luminous area height C0",
                                      "luminous area height C90", "luminous area height C180",
                                      "luminous area height C270")]
    dff = lines.number("downward flux fraction DFF")
    lorl = lines.number("light output ratio LORL")
    conv_line = lines.i + 1
    conv = lines.number("conversion factor for luminous intensities")
    tilt = lines.number("tilt during measurement")
    n_sets = lines.integer("number of lamp sets", 1, MAX_LAMP_SETS)
    sets = []
    flux_line = None
    for k in range(n_sets):
        count = lines.number(f"lamp set {k + 1}: number of lamps")
        if not count.is_integer() or abs(count) > MAX_LAMPS:
            raise lines.error(lines.i, f"lamp set {k + 1}: number of lamps must be an integer of at most "
                                       f"{MAX_LAMPS:,} lamps (negative: absolute photometry), got {count:g}")
        ltype = lines.text(f"lamp set {k + 1}: lamp type")
        flux = lines.number(f"lamp set {k + 1}: luminous flux")
        if flux < 0 or flux > MAX_LUMENS * MAX_LAMPS:
            raise lines.error(lines.i, f"lamp set {k + 1}: luminous flux {flux:g} lm is not plausible "
                                       f"(0..{MAX_LUMENS * MAX_LAMPS:g} lm)")
        flux_line = flux_line or lines.i
        colour = lines.text(f"lamp set {k + 1}: colour appearance")
        cri = lines.text(f"lamp set {k + 1}: colour rendering group")
        watts = lines.number(f"lamp set {k + 1}: wattage")
        sets.append(LampSet(int(count), ltype, flux, colour, cri, watts))
    lamp_flux = float(sum(s.flux for s in sets))
    if lamp_flux <= 0.0:
        raise lines.error(flux_line, "the lamp sets' luminous flux is 0 lm, so the cd/klm intensities cannot be scaled")
    if conv <= 0.0:
        warnings.append(f"line {conv_line}: conversion factor {conv:g} is not positive; 1 used")
        conv = 1.0
    if tilt != 0.0:
        warnings.append(f"measured tilted by {tilt:g} deg (line {conv_line + 1}); the table is used as written")

    nums = _Numbers(lines.lines[lines.i:], lines.i + 1, path)
    stored = {0: mc, 1: 1, 2: mc // 2 + 1, 3: mc // 2 + 1, 4: mc // 4 + 1}[isym]
    if stored * ng > max_values:
        raise LDTParseError(path, lines.i, f"Mc {mc}, Ng {ng} and Isym {isym} declare {stored * ng:,} intensities, "
                                           f"more than the limit of {max_values:,}; raise it with --max-ies-values")
    need = 10 + mc + ng + stored * ng
    if need > len(nums.toks):
        raise LDTParseError(path, lines.i + 1 if nums.toks else lines.i,
                            f"Mc {mc}, Ng {ng} and Isym {isym} need {need} numbers after the lamp sets "
                            f"(direct ratios, angles, intensities) but only {len(nums.toks)} remain "
                            "(truncated file or wrong counts)")
    ratios, _ = nums.take(10, "direct ratios")
    c, start_c = nums.take(mc, "C angles")
    line_c = nums.line(start_c)
    if (np.diff(c) <= 0).any() or c[0] < -ANGLE_TOL or (mc > 1 and c[-1] >= 360.0 - ANGLE_TOL):
        bad = int(np.argmax(np.diff(c) <= 0)) + 1 if (np.diff(c) <= 0).any() else mc - 1
        raise LDTParseError(path, nums.line(start_c + bad),
                            f"C angles must increase strictly within 0..360 (360 excluded): {c[bad]:g}")
    g, start_g = nums.take(ng, "gamma angles")
    if (np.diff(g) <= 0).any() or g[0] < -ANGLE_TOL or g[-1] > 180.0 + ANGLE_TOL:
        bad = int(np.argmax(np.diff(g) <= 0)) + 1 if (np.diff(g) <= 0).any() else (0 if g[0] < 0 else ng - 1)
        raise LDTParseError(path, nums.line(start_g + bad),
                            f"gamma angles must increase strictly within 0..180: {g[bad]:g}")
    order, h = _stored_planes(isym, c, line_c, lines)
    values, start_i = nums.take(stored * ng, "intensities (cd/klm)")
    if (values < 0).any():
        k = int(np.argmax(values < 0))
        warnings.append(negative_candela_warning(int((values < 0).sum()), float(values.min()), nums.line(start_i + k)))
        values = np.maximum(values, 0.0)
    table = values.reshape(stored, ng) + 0.0
    if isym == 1 or mc == 1:
        table = table[:1]
    table = table[order]
    if isym == 0 and mc > 1:  # close the circle: the 360 plane is the 0 plane
        h = np.append(h, h[0] + 360.0)
        table = np.vstack([table, table[:1]])
    if nums.pos < len(nums.toks):
        warnings.append(f"line {nums.line(nums.pos)}: {len(nums.toks) - nums.pos} values after the intensity table ignored")

    header = EulumdatHeader(
        company=company, ityp=ityp, isym=isym, n_c=mc, dc=dc, n_g=ng, dg=dg, report_number=texts[0],
        luminaire_name=texts[1], luminaire_number=texts[2], file_name=texts[3], date_user=texts[4],
        luminaire_mm=tuple(dims[:3]), area_mm=tuple(dims[3:5]), area_heights_mm=tuple(dims[5:9]),
        dff=dff, lorl=lorl, conversion_factor=conv, tilt_deg=tilt, lamp_sets=sets,
        direct_ratios=tuple(float(r) for r in ratios))
    n_lamps = max(1, sum(abs(s.count) for s in sets))
    keywords = [(kw, val) for kw, val in (
        ("TEST", texts[0]), ("MANUFAC", company), ("LUMCAT", texts[2]), ("LUMINAIRE", texts[1]),
        ("LAMP", "; ".join(f"{abs(s.count)} x {s.lamp_type}".strip() for s in sets if s.lamp_type)),
        ("ISSUEDATE", texts[4]), ("_EULUMDAT_FILE", texts[3])) if val]
    length, width = dims[3] / 1000.0, dims[4] / 1000.0
    if width == 0.0 and length > 0.0:  # round luminous area: LM-63-2002 writes negative dimensions
        length = width = -length
    profile = IESProfile(
        version="LM-63-2002", version_line=None, keywords=keywords, labels=[], tilt="NONE", tilt_data=None,
        n_lamps=n_lamps, lumens_per_lamp=-1.0 if header.absolute else lamp_flux / n_lamps,
        candela_multiplier=lamp_flux / 1000.0 * conv, photometric_type="C", units_type=2, width=width,
        length=length, height=float(np.mean(dims[5:9])) / 1000.0, ballast_factor=1.0, ballast_lamp_factor=1.0,
        input_watts=float(sum(s.watts for s in sets)), vertical_angles=g, horizontal_angles=h,
        candela=table, path=path, warnings=warnings, eulumdat=header)
    if float(table.max()) * profile.scale > MAX_CANDELA:
        raise LDTParseError(path, nums.line(start_i + int(np.argmax(values))),
                            "peak intensity (cd/klm x lamp flux / 1000) is not plausible")
    try:
        check_profile(profile)
    except ProfileError as e:
        raise LDTParseError(path, line_c, e.reason) from None
    return profile


# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------
def _num(x) -> str:
    """Shortest text that reads back as the same float64."""
    x = float(x) + 0.0
    if x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


def _step(a: np.ndarray) -> float:
    """The common step of an evenly spaced angle list (EULUMDAT Dc/Dg), else 0 (uneven)."""
    d = np.diff(a)
    return float(d[0]) if d.size and np.allclose(d, d[0], rtol=0, atol=1e-9) else 0.0


def _full_circle(p: IESProfile) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(Isym, all Mc C angles in [0, 360), stored rows (k, nv) of the file's candela, in file order)."""
    h = np.asarray(p.horizontal_angles, dtype=np.float64)
    cd = np.asarray(p.candela, dtype=np.float64)
    sym = p.symmetry
    std = abs(h[0]) <= ANGLE_TOL
    if sym == "rotational":
        return 1, np.array([0.0]), cd[:1]
    if sym == "quadrant" and std:
        q = h.copy()
        q[-1] = 90.0
        full = np.concatenate([q, 180.0 - q[-2::-1], 180.0 + q[1:], 360.0 - q[-2:0:-1]])
        return 4, full, cd
    if sym == "bilateral_0_180" and std:
        q = h.copy()
        q[-1] = 180.0
        return 2, np.concatenate([q, 360.0 - q[-2:0:-1]]), cd
    if sym == "bilateral_90_270" and abs(h[0] - 90.0) <= ANGLE_TOL:
        # the other half of the circle, C = 180 - H; stored planes C270 .. C0 .. C90 are rows reversed
        q = h.copy()
        q[0], q[-1] = 90.0, 270.0
        full = np.sort(np.unique(np.round(np.concatenate([q, np.mod(180.0 - q, 360.0)]), 9)))
        mc = full.size
        if mc % 4 == 0 and abs(full[mc // 4] - 90.0) <= ANGLE_TOL and abs(full[3 * mc // 4] - 270.0) <= ANGLE_TOL:
            return 3, full, cd[::-1]
    # Everything else is written without symmetry: every plane of one period, 360 = 0 dropped.
    rows_h, rows = [], []
    if sym.startswith("bilateral") or sym == "quadrant":
        unfolded = _unfold_rows(p)
    else:
        unfolded = (h, cd)
    for angle, row in zip(*unfolded):
        a = float(np.mod(angle, 360.0))
        if a >= 360.0 - ANGLE_TOL:
            a = 0.0
        if all(abs(a - b) > ANGLE_TOL for b in rows_h):
            rows_h.append(a)
            rows.append(row)
    order = np.argsort(rows_h)
    return 0, np.asarray(rows_h)[order], np.asarray(rows)[order]


def _unfold_rows(p: IESProfile):
    """(H (n,), rows (n, nv)) over a whole period by the profile's own mirrors (the file's rows)."""
    h = np.asarray(p.horizontal_angles, dtype=np.float64)
    cd = np.asarray(p.candela, dtype=np.float64)
    if p.symmetry == "quadrant":
        h = np.concatenate([h, 2 * (h[0] + 90.0) - h[-2::-1]])
        cd = np.vstack([cd, cd[-2::-1]])
    return np.concatenate([2 * h[0] - h[:0:-1], h]), np.vstack([cd[:0:-1], cd])


def _kw(p: IESProfile, name: str) -> str:
    for k, v in p.keywords:
        if k.upper() == name:
            return " ".join(v.split("\n"))
    return ""


def format_ldt(profile: IESProfile) -> str:
    """``profile`` (Type C) as the text of a EULUMDAT file, CR LF line ends. Pure.

    Lamp flux: the profile's EULUMDAT lamp sets when it came from a .ldt file; else lamps x lumens
    per lamp (IES relative photometry); else (absolute photometry) the table's own integral, with
    LORL 100 %. Intensities are candela x scale x 1000 / lamp flux (cd/klm, conversion factor 1),
    every number in repr precision. LORL and DFF are the file's when it had them, else computed
    from the table (exact integrals of the interpolant); the direct ratios are the file's, else 0
    (not computed). Symmetry: rotational -> Isym 1, 0..180 -> 2, 0..90 -> 4, 90..270 -> 3 where
    its C angles allow (else 0), any other range -> 0 (one full period, the 360 plane dropped).
    Raises ProfileError for Type A/B profiles (EULUMDAT holds C planes only).
    """
    p = profile
    if p.photometric_type != "C":
        raise ProfileError(p.path, None, f"EULUMDAT holds C-plane (Type C) photometry only; this profile is "
                                         f"Type {p.photometric_type}")
    check_profile(p)
    ldt: EulumdatHeader | None = p.eulumdat  # type: ignore[assignment]
    flux = float(p.total_flux())
    if ldt is not None:
        lamp_flux = ldt.lamp_flux
        sets = ldt.lamp_sets
    else:
        stated = _stated_lamp_flux(p)
        lamp_flux = stated if stated is not None else (flux if flux > 0 else 1000.0)
        sets = [LampSet(max(1, int(p.n_lamps)), _kw(p, "LAMP"), lamp_flux, "", "", float(p.input_watts))]
    isym, c_full, rows = _full_circle(p)
    factor = p.scale * 1000.0 / lamp_flux
    if abs(factor - 1.0) > 1e-12:  # else the file's numbers already are cd/klm: kept bit for bit
        rows = rows * factor
    v = np.asarray(p.vertical_angles, dtype=np.float64)
    if ldt is not None:
        lorl, dff, ratios = ldt.lorl, ldt.dff, ldt.direct_ratios
        body, area, heights = ldt.luminaire_mm, ldt.area_mm, ldt.area_heights_mm
        texts = [ldt.company, ldt.report_number, ldt.luminaire_name, ldt.luminaire_number, ldt.file_name,
                 ldt.date_user]
        ityp, tilt = ldt.ityp, ldt.tilt_deg
    else:
        lorl = flux / lamp_flux * 100.0
        dff = downward_flux(p) / flux * 100.0 if flux > 0 else 0.0
        ratios = (0.0,) * 10
        to_mm = (FOOT_M if p.units_type == 1 else 1.0) * 1000.0
        length, width = abs(p.length) * to_mm, abs(p.width) * to_mm
        if p.width < 0 or p.length < 0:  # round opening
            width = 0.0
        body, area, heights = (length, width, p.height * to_mm), (length, width), (p.height * to_mm,) * 4
        texts = [_kw(p, "MANUFAC"), _kw(p, "TEST"), _kw(p, "LUMINAIRE"), _kw(p, "LUMCAT"),
                 _kw(p, "_EULUMDAT_FILE") or (os.path.basename(p.path) if p.path else ""), _kw(p, "ISSUEDATE")]
        ityp, tilt = (1 if isym == 1 else 3), 0.0
    texts = [" ".join(t.split()) for t in texts]
    # what EULUMDAT's reader (this one included) refuses must not be written: a lamp flux of
    # 1e-320 lm makes the cd/klm table infinite, dimensions of 1e308 ft infinite millimetres
    fields = [("luminaire dimensions (mm)", np.asarray([*body, *area, *heights], np.float64)),
              ("DFF / LORL (%)", np.asarray([dff, lorl], np.float64)),
              ("lamp flux (lm)", np.asarray([s.flux for s in sets], np.float64)),
              ("intensities (cd/klm)", np.asarray(rows, np.float64))]
    for what, values in fields:
        if values.size and not np.isfinite(values).all():
            raise ProfileError(p.path, None, f"cannot be written as EULUMDAT: its {what} would not be finite "
                                             f"(lamp flux {lamp_flux:g} lm, scale {p.scale:g})")
    out = [texts[0], str(ityp), str(isym), str(c_full.size), _num(_step(c_full)), str(v.size), _num(_step(v)),
           *texts[1:]]
    out += [_num(x) for x in (*body, *area, *heights, dff, lorl, 1.0, tilt)]
    out.append(str(len(sets)))
    for s in sets:
        out += [str(int(s.count)), " ".join(s.lamp_type.split()), _num(s.flux), " ".join(s.colour.split()),
                " ".join(s.cri.split()), _num(s.watts)]
    out += [_num(r) for r in ratios]
    out += [_num(a) for a in c_full] + [_num(a) for a in v]
    out += [_num(x) for x in np.asarray(rows, dtype=np.float64).ravel()]
    return "\r\n".join(out) + "\r\n"


def ldt_losses(profile: IESProfile) -> list[str]:
    """What :func:`format_ldt` cannot carry from ``profile`` into EULUMDAT, one line each (for the
    converter to print): a C360 plane that differs from C0 (EULUMDAT's planes stop short of
    360), a TILT table, absolute photometry (written as one lamp set of the table's own flux), and
    a light output ratio above 100 % (the table holds more flux than the stated lamps emit)."""
    p = profile
    out = []
    if p.eulumdat is not None:       # read from EULUMDAT: the same fields go back out
        return out
    h = np.asarray(p.horizontal_angles, dtype=np.float64)
    if p.symmetry == "none" and h.size > 1 and h[-1] - h[0] > 360.0 - ANGLE_TOL:
        seam = float(np.max(np.abs(np.asarray(p.candela)[-1] - np.asarray(p.candela)[0]))) * p.scale
        if seam > 0.0:
            out.append(f"the C{h[-1]:g} plane is not written (EULUMDAT planes end before 360); it differs "
                       f"from C{h[0]:g} by up to {seam:g} cd, so reading the .ldt back gives C{h[-1]:g} = C{h[0]:g}")
    if p.tilt_data is not None or str(p.tilt).upper() not in ("NONE", ""):
        out.append(f"TILT={p.tilt} is not written: EULUMDAT has no tilt table (the intensities are "
                   "those at the lamp's test orientation)")
    flux = float(p.total_flux())
    stated = _stated_lamp_flux(p)
    if stated is None:
        out.append(f"absolute photometry (lumens per lamp -1) is written as one lamp set of the table's "
                   f"flux, {flux:.6g} lm, with LORL 100 %: the intensities are kept, the file reads back as "
                   "relative photometry")
    elif flux / stated * 100.0 > 100.0 + 1e-9:          # format_ldt's LORL
        out.append(f"LORL {flux / stated * 100.0:.4g} %: the table holds more flux ({flux:.6g} lm) than its "
                   f"lamps' stated {stated:g} lm; written as found")
    return out


def _stated_lamp_flux(p: IESProfile) -> float | None:
    """Lamps x lumens per lamp of an IES profile with relative photometry, lm; None for absolute
    photometry (or no lamps), which EULUMDAT gets as one lamp set of the table's own flux."""
    if p.absolute_photometry or not (p.n_lamps > 0 and p.lumens_per_lamp > 0):
        return None
    return float(p.n_lamps * p.lumens_per_lamp)


def write_ldt(profile: IESProfile, path) -> None:
    """Write :func:`format_ldt` of ``profile`` to ``path`` atomically (Windows-1252, as EULUMDAT tools expect)."""
    atomic.write_bytes(path, format_ldt(profile).encode("cp1252", errors="replace"))

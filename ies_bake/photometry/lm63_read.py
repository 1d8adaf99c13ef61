"""LM-63 parsing: bytes -> :class:`IESProfile`, every problem an IESParseError with its line."""
from __future__ import annotations

import itertools
import math
import re

import numpy as np

from ..errors import IESParseError
from ..guards import DEFAULT_MAX_IES_VALUES
from .constants import (ANGLE_TOL, FILE_GENERATION_TYPES, MAX_CANDELA, MAX_LAMPS, MAX_LUMENS, TYPE_FROM_CODE,
                        VERSION_LINES, VERSIONS)
from .profile import IESProfile, TiltData
from .sanity import negative_candela_warning
from .source import LIMIT_FLAG, profile_bytes
from .unfold import horizontal_symmetry, vertical_warnings

_STANDARD_TAGS = {line: version for version, line in VERSION_LINES.items()}
_KNOWN_YEARS = {int(v[-4:]): v for v in VERSIONS}
# Delimiters: whitespace, commas (also "comma surrounded by spaces"), semicolons.
_TOKEN = re.compile(r"[^\s,;]+")
# A real float grammar: sign, digits with optional point, optional exponent. No nan/inf/underscores.
# ASCII digits only: \d would take any Unicode digit ("\uff11" read as 1)
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
_TILT_LINE = re.compile(r"\s*TILT\s*=\s*(.*?)\s*\Z", re.IGNORECASE)
_KEYWORD_LINE = re.compile(r"\s*\[([^\]]*)\](.*)\Z")
_VERSION_LM63 = re.compile(r"IES(?:NA)?\s*:\s*LM-63-?(\S*)", re.IGNORECASE)
_VERSION_SHORT = re.compile(r"IESNA\s*(\d{2})\Z", re.IGNORECASE)
# Bytes that never occur in text: NUL and the C0 controls other than \t \n \v \f \r and
# Ctrl-Z (0x1A, the DOS end-of-file mark some old files end with).
_BINARY = re.compile(rb"[\x00-\x08\x0e-\x19\x1b-\x1f\x7f]")
#: What a table-size error tells the user to pass (the API keyword is ``max_values``).




# ----------------------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------------------
def read_ies(source, *, name: str | None = None, max_values: int = DEFAULT_MAX_IES_VALUES) -> IESProfile:
    """Parse an IES LM-63 file.

    source : path (str or os.PathLike; a regular file) or the file's bytes. name : what to call
        the file in messages and ``profile.path`` (default: the path; None for bytes).
    max_values : the largest candela table (and TILT block) accepted, values; files larger than
        :func:`ies_bake.guards.ies_byte_limit` bytes are refused unread (CLI ``--max-ies-values``).
    Returns an :class:`IESProfile`; raises IESParseError(path, line, reason) for malformed input.
    """
    data, path = profile_bytes(source, name, max_values, IESParseError)
    return _parse(data, path, int(max_values))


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
    """The numbers after the TILT line, each with its 1-based line, consumed in order.

    Tokenised lazily from ``text[offset:]`` as they are asked for, so a header that declares
    more values than allowed is refused before the table is split into strings."""

    def __init__(self, text: str, offset: int, first_line_no: int, path):
        self.text, self.path = text, path
        self._it = _TOKEN.finditer(text, offset)
        self._at, self._line = offset, first_line_no     # scan position and its line
        self.toks: list[str] = []
        self.line_of: list[int] = []
        self.pos = 0
        self._done = False

    def _next(self):
        m = next(self._it, None)
        if m is None:
            self._done = True
            return None
        self._line += self.text.count("\n", self._at, m.start())
        self._at = m.start()
        return m

    def _fill(self, n: int) -> None:
        while len(self.toks) < n and not self._done:
            m = self._next()
            if m is not None:
                self.toks.append(m.group(0))
                self.line_of.append(self._line)

    def has(self, n: int) -> bool:
        """At least ``n`` values remain."""
        self._fill(self.pos + n)
        return len(self.toks) - self.pos >= n

    def remaining(self) -> int:
        self._fill(1 << 62)
        return len(self.toks) - self.pos

    def count_rest(self) -> int:
        """Values left after the last one read, counted without keeping them."""
        n = len(self.toks) - self.pos
        while self._next() is not None:
            n += 1
        return n

    def line(self, k: int | None = None) -> int:
        k = self.pos if k is None else k
        self._fill(k + 1)
        if k < len(self.line_of):
            return self.line_of[k]
        if self.line_of:
            return self.line_of[-1]
        return self._line + self.text.count("\n", self._at)

    def error(self, k: int | None, reason: str) -> IESParseError:
        return IESParseError(self.path, self.line(k), reason)

    def floats(self, n: int, what: str) -> tuple[np.ndarray, int]:
        """Next n numbers -> ((n,) float64, index of the first); checks each is a finite number."""
        start = self.pos
        if not self.has(n):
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


def _lines(text: str):
    """(index, line, offset just past its newline) of each line, lazily: the header is split
    into lines, the table after TILT never is."""
    start, idx = 0, 0
    while True:
        end = text.find("\n", start)
        if end < 0:
            yield idx, text[start:], len(text)
            return
        yield idx, text[start:end], end + 1
        start, idx = end + 1, idx + 1


def _parse(data: bytes, path, max_values: int = DEFAULT_MAX_IES_VALUES) -> IESProfile:
    if not data.strip():
        raise IESParseError(path, None, "empty file")
    text = _decode(data, path)
    if not text.strip():
        raise IESParseError(path, None, "empty file")
    warnings: list[str] = []

    line_iter = _lines(text)
    first = next(line_iter)
    version, version_line, vwarn = _version_of(first[1])
    warnings += vwarn
    if version is None:
        version = "LM-63-1986"  # no version line: the first line is already a label
    # (name, value parts): [MORE] lines append a part, joined once at the end (joining on every
    # line made a header of many [MORE] lines quadratic: 200,000 of them took minutes)
    keywords: list[tuple[str, list[str]]] = []
    labels: list[str] = []
    tilt_index = None
    n_lines = 1  # the first line, already read
    for idx, line, after in (line_iter if version_line is not None else itertools.chain([first], line_iter)):
        n_lines = idx + 1
        m = _TILT_LINE.match(line)
        if m:
            tilt_index, table_offset = idx, after
            break
        k = _KEYWORD_LINE.match(line)
        if k:
            kw, value = k.group(1).strip(), k.group(2).strip()
            if kw.upper() == "MORE":
                if keywords:
                    keywords[-1][1].append(value)
                else:
                    warnings.append(f"line {idx + 1}: [MORE] before any keyword, kept as a label")
                    labels.append(value)
            else:
                keywords.append((kw, [value]))
        elif line.strip():
            labels.append(line.strip())
    keywords = [(kw, "\n".join(parts)) for kw, parts in keywords]
    if tilt_index is None:
        last = n_lines - (1 if text.endswith("\n") else 0)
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

    tokens = _Tokens(text, table_offset, tilt_index + 2, path)
    if not tokens.has(1):
        raise IESParseError(path, tilt_index + 1, "file ends after the TILT line (no photometric data)")
    tilt_data = None
    if tilt == "INCLUDE":
        geometry = tokens.integer("TILT lamp-to-luminaire geometry", 1, 3)
        k = tokens.pos
        n_tilt = tokens.integer("number of TILT angle/factor pairs", 1)
        if n_tilt > max_values:
            raise tokens.error(k, f"TILT block declares {n_tilt} pairs, more than the limit of {max_values} "
                                  f"values; raise it with {LIMIT_FLAG}")
        if not tokens.has(2 * n_tilt):
            raise tokens.error(k, f"TILT block declares {n_tilt} pairs but only {tokens.remaining()} "
                                  "values remain in the file")
        angles, start = tokens.floats(n_tilt, "TILT angles")
        _increasing(angles, start, tokens, "TILT angles")
        factors, start = tokens.floats(n_tilt, "TILT multiplying factors")
        if (factors < 0).any():
            k = int(np.argmax(factors < 0))
            raise tokens.error(start + k, f"negative TILT multiplying factor {factors[k]:g}")
        tilt_data = TiltData(geometry=geometry, angles=angles, factors=factors)

    # bounded: a lamp count of 1e308 made the lamp flux infinite downstream (EULUMDAT's lamp set)
    n_lamps = tokens.integer("number of lamps", 0, MAX_LAMPS)
    k_lumens = tokens.pos
    lumens = tokens.number("lumens per lamp")
    if not abs(lumens) <= MAX_LUMENS:
        raise tokens.error(k_lumens, f"lumens per lamp {tokens.toks[k_lumens]!r} is not plausible "
                                     f"(-1 for absolute photometry, else at most {MAX_LUMENS:g} lm)")
    k_mult = tokens.pos
    multiplier = tokens.nonnegative("candela multiplier")
    k_nv = tokens.pos
    nv = tokens.integer("number of vertical angles", 2)
    nh = tokens.integer("number of horizontal angles", 1)
    if nv * nh > max_values:
        raise tokens.error(k_nv, f"header declares {nv} vertical x {nh} horizontal angles = {nv * nh} candela "
                                 f"values, more than the limit of {max_values}; raise it with {LIMIT_FLAG}")
    need = 3 + nv + nh + nv * nh
    if not tokens.has(need + 5):  # 5 = rest of record 1
        raise tokens.error(k_nv, f"header declares {nv} vertical x {nh} horizontal angles, which needs "
                                 f"{need + 5} more values, but only {tokens.remaining()} remain up to the "
                                 f"end of the file at line {tokens.line(len(tokens.toks) - 1)} "
                                 "(truncated file or wrong counts)")
    k_type = tokens.pos
    code = tokens.number("photometric type")
    if not code.is_integer() or int(code) not in TYPE_FROM_CODE:
        raise tokens.error(k_type, f"unknown photometric type {tokens.toks[k_type]!r} (expected 1 = C, 2 = B, 3 = A)")
    ptype = TYPE_FROM_CODE[int(code)]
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
        warnings += [f"line {tokens.line(start_v)}: {w}" for w in vertical_warnings(ptype, vert)]
    except ValueError as e:
        raise tokens.error(start_v, str(e)) from None
    try:
        warnings += [f"line {tokens.line(start_h)}: {w}" for w in horizontal_symmetry(ptype, horiz)[1]]
    except ValueError as e:
        raise tokens.error(start_h, str(e)) from None
    cd, start_c = tokens.floats(nv * nh, "candela values")
    if (cd < 0).any():
        # Impossible but found in real files (noise after dark subtraction): clamped, and said.
        k = int(np.argmax(cd < 0))
        warnings.append(negative_candela_warning(int((cd < 0).sum()), float(cd.min()), tokens.line(start_c + k)))
        cd = np.maximum(cd, 0.0)
    cd = cd + 0.0  # -0.0 -> 0.0
    if tokens.has(1):
        line = tokens.line()
        warnings.append(f"line {line}: {tokens.count_rest()} values after the candela table ignored")

    profile = IESProfile(
        version=version, version_line=version_line, keywords=keywords, labels=labels, tilt=tilt,
        tilt_data=tilt_data, n_lamps=n_lamps, lumens_per_lamp=lumens, candela_multiplier=multiplier,
        photometric_type=ptype, units_type=units, width=width, length=length, height=height,
        ballast_factor=ballast, ballast_lamp_factor=blp, input_watts=watts, vertical_angles=vert,
        horizontal_angles=horiz, candela=cd.reshape(nh, nv), path=path, warnings=warnings)
    scale = profile.scale
    if not (math.isfinite(scale) and scale > 0.0):
        # 0 x inf, an overflowing product or a zero factor: every intensity would be NaN, inf or 0
        raise tokens.error(k_mult, f"candela multiplier {multiplier:g} x ballast factor {ballast:g}"
                                   + ("" if version == "LM-63-2019" else f" x ballast-lamp factor {blp:g}")
                                   + f" = {scale:g} is not a finite positive scale")
    peak = float(cd.max()) * scale
    if not (peak <= MAX_CANDELA):
        raise tokens.error(start_c + int(np.argmax(cd)),
                           f"peak intensity {peak:g} cd (candela x factors) is not plausible")
    if ptype == "C" and profile.symmetry == "none" and horiz[-1] - horiz[0] > 360.0 - ANGLE_TOL:
        seam = float(np.max(np.abs(profile.candela[-1] - profile.candela[0])))
        if seam > 1e-9 * max(float(cd.max()), 1e-300):
            warnings.append(f"the {horiz[-1]:g} and {horiz[0]:g} planes differ by up to {seam:g} cd; "
                            "both kept as written")
    flux = profile.total_flux()
    if not (math.isfinite(flux) and flux >= 0.0):  # never expected: the angle checks and pole clamping
        raise tokens.error(start_c, f"total flux {flux:g} lm is not finite and non-negative")
    return profile



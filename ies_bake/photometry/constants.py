"""LM-63 constants shared by the reader, the writer and the profile model."""
from __future__ import annotations

VERSIONS = ("LM-63-1986", "LM-63-1991", "LM-63-1995", "LM-63-2002", "LM-63-2019")
VERSION_LINES = {
    "LM-63-1991": "IESNA91",
    "LM-63-1995": "IESNA:LM-63-1995",
    "LM-63-2002": "IESNA:LM-63-2002",
    "LM-63-2019": "IES:LM-63-2019",
}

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
UNDEFINED_GENERATION_TYPE = 1.00001

TYPE_FROM_CODE = {1: "C", 2: "B", 3: "A"}
CODE_FROM_TYPE = {v: k for k, v in TYPE_FROM_CODE.items()}

# Angle-set recognition tolerance, degrees. Files write "90", "90.0" or "90.00"; anything within
# this of a nominal plane is that plane (and is snapped to it when the table is unfolded).
ANGLE_TOL = 1e-3
# Largest plausible intensity after scaling, candela. Far above any luminaire (searchlights reach
# ~1e9 cd); a bound keeps flux and float32 grids finite for corrupted files.
MAX_CANDELA = 1e15
#: Lamps in one luminaire (IES "number of lamps", a EULUMDAT lamp set's count) at most: far above any
#: real luminaire, and small enough that lamps x lumens stay finite.
MAX_LAMPS = 1_000_000
#: Lumens of one lamp (IES "lumens per lamp", a EULUMDAT lamp set's flux) at most, in magnitude.
MAX_LUMENS = 1e9



# Profile sanity checks (photometry/sanity.py).
# A pole (Type C nadir V0 / zenith V180, Type A Y+-90, Type B H+-90) is one direction, so its value
# cannot depend on the other angle. Files still vary there (and the bilinear interpolant then draws
# a star around the pole); it is flagged when the spread exceeds POLE_RELATIVE_SPREAD of the pole's
# largest value *and* POLE_PEAK_FRACTION of the profile's peak, so rounding of near-zero poles
# (0.1 cd steps in a 1000 cd file) stays quiet.
POLE_RELATIVE_SPREAD = 0.01
POLE_PEAK_FRACTION = 1e-3
# Stated lumens (EULUMDAT: lamp flux x LORL; IES: lamps x lumens per lamp) versus the integral of
# the table: more than this relative difference is flagged (the 5 %).
FLUX_TOLERANCE = 0.05

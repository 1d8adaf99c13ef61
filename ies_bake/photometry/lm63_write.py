"""LM-63 writing: :func:`format_ies` (pure) and :func:`write_ies` (atomic)."""
from __future__ import annotations

import numpy as np

from .. import atomic
from .constants import CODE_FROM_TYPE, UNDEFINED_GENERATION_TYPE, VERSION_LINES
from .profile import IESProfile
from .validate import check_profile

# Record lines written for LM-63-2002 stay within 256 characters including CR LF.
MAX_RECORD_LINE = 250




# ----------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------
def _fmt(x) -> str:
    """Shortest text that reads back as exactly the same float64 (repr precision)."""
    x = float(x)
    return "0" if x == 0.0 else repr(x)


def _wrap(values) -> list[str]:
    """Numbers as record lines of at most MAX_RECORD_LINE characters."""
    out, cur = [], ""
    for s in (_fmt(x) for x in values):
        if cur and len(cur) + 1 + len(s) > MAX_RECORD_LINE:
            out.append(cur)
            cur = s
        else:
            cur = f"{cur} {s}" if cur else s
    if cur:
        out.append(cur)
    return out


def write_ies(profile: IESProfile, path, *, version: str = "LM-63-2002") -> None:
    """Write :func:`format_ies` of ``profile`` to ``path`` atomically (temp file + rename), UTF-8."""
    atomic.write_bytes(path, format_ies(profile, version=version).encode("utf-8"))


def format_ies(profile: IESProfile, *, version: str = "LM-63-2002") -> str:
    """``profile`` as the text of an LM-63-2002 or LM-63-2019 file (or LM-63-1995, the same layout
    under the older version line, e.g. for a Type C 90..270 table). Pure: nothing is written.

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
    check_profile(profile)
    p = profile
    multiplier = float(p.candela_multiplier)
    if version == "LM-63-2019":
        if p.tilt not in ("NONE", "INCLUDE"):
            raise ValueError("LM-63-2019 does not allow TILT=<filename>; write LM-63-2002 instead")
        if p.version == "LM-63-2019":
            field2 = float(p.ballast_lamp_factor)
        else:
            field2 = UNDEFINED_GENERATION_TYPE
            multiplier *= float(p.ballast_lamp_factor)
    else:
        field2 = 1.0 if p.version == "LM-63-2019" else float(p.ballast_lamp_factor)

    lines = [VERSION_LINES[version]]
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
                           str(h.size), str(CODE_FROM_TYPE[p.photometric_type]), str(int(p.units_type)),
                           _fmt(p.width), _fmt(p.length), _fmt(p.height)]))
    lines.append(" ".join([_fmt(p.ballast_factor), _fmt(field2), _fmt(p.input_watts)]))
    lines += _wrap(v) + _wrap(h)
    for row in np.asarray(p.candela, dtype=np.float64):
        lines += _wrap(row)
    return "\r\n".join(lines) + "\r\n"

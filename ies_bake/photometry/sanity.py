"""Profile sanity warnings: physically impossible or inconsistent tables that still parse.

Pure functions over an :class:`IESProfile` (any source format). Each returns human-readable
warnings; nothing here raises or changes a profile. ``ies info`` lists them and a bake reports
them once per profile (``report.json`` ``warnings`` and stderr).

* Poles that vary: the photometric poles are single directions (Type C: nadir V = 0 and zenith
  V = 180; Type A: Y = +-90; Type B: H = +-90), so a table whose values there depend on the other
  angle is impossible; bilinear interpolation then draws a star pattern around the pole (under a
  downlight). Tolerances: :data:`~.constants.POLE_RELATIVE_SPREAD`, :data:`~.constants.POLE_PEAK_FRACTION`.
* Negative candela: readers clamp them to 0 when parsing and word the warning with
  :func:`negative_candela_warning` (an in-memory profile never holds negative values).
* Stated versus integrated flux: :func:`stated_flux` against :meth:`IESProfile.total_flux`,
  tolerance :data:`~.constants.FLUX_TOLERANCE`.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .constants import ANGLE_TOL, FLUX_TOLERANCE, POLE_PEAK_FRACTION, POLE_RELATIVE_SPREAD

if TYPE_CHECKING:
    from .profile import IESProfile

__all__ = ["profile_warnings", "pole_warnings", "flux_warning", "stated_flux", "negative_candela_warning"]


def negative_candela_warning(count: int, most_negative: float, line: int | None) -> str:
    """The warning a reader records when it clamps ``count`` negative candela values to 0.

    most_negative : the smallest value as written (file units, before any factor); line : 1-based
    line of the first negative value, or None.
    """
    where = f" (first at line {line})" if line is not None else ""
    return (f"{count} negative candela value{'s' if count != 1 else ''}{where}, down to {most_negative:g}: "
            "physically impossible, read as 0")


def _pole_rows(p: IESProfile):
    """Yield (name, values (n,) candela with scale) for every pole knot of the table."""
    v = np.asarray(p.vertical_angles, dtype=np.float64)
    h = np.asarray(p.horizontal_angles, dtype=np.float64)
    c = np.asarray(p.candela, dtype=np.float64) * p.scale
    if p.photometric_type in ("C", "A"):
        # the poles are vertical angles; the values there vary along the rows (horizontal angle)
        poles = ((0.0, "nadir (V 0)"), (180.0, "zenith (V 180)")) if p.photometric_type == "C" \
            else ((-90.0, "pole Y -90"), (90.0, "pole Y 90"))
        other = "horizontal angle"
        for angle, name in poles:
            k = np.nonzero(np.abs(v - angle) <= ANGLE_TOL)[0]
            if k.size and h.size > 1:
                yield name, other, c[:, int(k[0])]
    else:  # Type B: the poles are the lateral angles H = +-90, the values vary along V
        for angle, name in ((-90.0, "pole H -90"), (90.0, "pole H 90")):
            j = np.nonzero(np.abs(h - angle) <= ANGLE_TOL)[0]
            if j.size and v.size > 1:
                yield name, "vertical angle", c[int(j[0]), :]


def pole_warnings(p: IESProfile) -> list[str]:
    """Warnings for poles whose candela depends on the other angle (see the module docstring)."""
    peak = float(np.max(p.candela)) * p.scale if np.size(p.candela) else 0.0
    out = []
    for name, other, values in _pole_rows(p):
        lo, hi = float(values.min()), float(values.max())
        spread = hi - lo
        if spread > POLE_RELATIVE_SPREAD * hi and spread > POLE_PEAK_FRACTION * peak:
            out.append(f"the {name} intensity varies with the {other} from {lo:.4g} to {hi:.4g} cd: one "
                       "direction has one value, and the table draws a star pattern around it")
    return out


def stated_flux(p: IESProfile) -> tuple[float | None, str]:
    """(lumens the file states, what they are) or (None, reason) when it states none.

    EULUMDAT: the lamp sets' total flux x LORL (the luminaire's flux; the table integrates to it
    in a well-made file). IES with relative photometry: lamps x lumens per lamp (the lamps' rated
    flux, an upper bound: LM-63 does not state the luminaire's efficiency). IES absolute
    photometry (lumens -1) states nothing.
    """
    ldt = getattr(p, "eulumdat", None)
    if ldt is not None:
        return ldt.lamp_flux * ldt.lorl / 100.0, "lamp flux x LORL"
    if p.absolute_photometry or p.n_lamps <= 0:
        return None, "absolute photometry"
    return float(p.n_lamps) * float(p.lumens_per_lamp), "lamps x lumens per lamp"


def flux_warning(p: IESProfile) -> str | None:
    """A warning when the stated lumens and the table's integral differ by more than 5 %.

    For IES relative photometry only an integral *above* the lamps' flux is flagged (a luminaire
    cannot emit more than its lamps; below is its efficiency, which the format does not state).
    """
    stated, what = stated_flux(p)
    if stated is None:
        return None
    flux = float(p.total_flux())
    if stated <= 0.0:
        return f"stated flux ({what}) is {stated:g} lm but the table integrates to {flux:.1f} lm"
    ratio = flux / stated
    lower_bound_only = getattr(p, "eulumdat", None) is None
    if ratio > 1.0 + FLUX_TOLERANCE or (not lower_bound_only and ratio < 1.0 - FLUX_TOLERANCE):
        return (f"the table integrates to {flux:.1f} lm but the file states {stated:.1f} lm ({what}): "
                f"{(ratio - 1.0) * 100:+.1f} %")
    return None


def profile_warnings(p: IESProfile) -> list[str]:
    """Every sanity warning of a profile: varying poles, then the flux check."""
    out = pole_warnings(p)
    w = flux_warning(p)
    if w:
        out.append(w)
    return out

"""Photometric summary of one profile (IES or EULUMDAT): a JSON-ready dict, its text form, a polar diagram.

Used by ``ies-bake ies info FILE [--json] [--plot OUT.png]`` through exactly
:func:`describe`, :func:`format_text` and :func:`plot_polar`.

Beam and field angles (definition used here): the intensity is sampled every 0.1 deg along the
two great circles through the photometric axis (-Z) -- for Type C the C0-C180 plane (light-frame
Y/Z) and the C90-C270 plane (X/Z); for Types A/B the same two light-frame planes (B: H = 0 and
V = 0). In each plane, starting from that plane's peak, the curve is followed outwards on both
sides to the first angle where it falls below 50 % (beam) or 10 % (field) of that plane's peak,
crossings linearly interpolated; the full angle is the sum of the two sides. The reported angle is
the mean of the two planes (per-plane values are kept too). None when a plane never falls that low
within 180 deg on a side (e.g. an isotropic source).
"""
from __future__ import annotations

import io
import os

import numpy as np

from .. import atomic
from .constants import FILE_GENERATION_TYPES
from .frames import light_from_photometric
from .profile import IESProfile
from .sanity import profile_warnings, stated_flux

__all__ = ["describe", "format_text", "plot_polar", "polar_figure", "plane_curves", "beam_angles"]

_STEP_DEG = 0.1  # sampling step of the plane curves


#: Lines per keyword value (and labels) and characters per line that the text summary shows.
_TEXT_LINES = 20
_TEXT_WIDTH = 200

def _plane_names(ptype: str) -> tuple[str, str]:
    if ptype == "C":
        return "C0-C180", "C90-C270"
    if ptype == "B":
        return "V plane (H=0)", "H plane (V=0)"
    return "Y plane (X=0)", "X plane (Y=0)"


def plane_curves(profile: IESProfile, step_deg: float = _STEP_DEG):
    """Intensity along the two photometric planes through the aim axis.

    Returns (gamma_deg (m,), curves {name: (m,) float64 candela}) with gamma in [-180, 180):
    gamma = 0 is nadir (-Z); gamma > 0 runs towards light-frame +Y in the first plane (Type C: C0)
    and towards -X in the second (Type C: C90); gamma < 0 is the opposite half-plane (C180, C270).
    """
    n = int(round(360.0 / step_deg))
    gamma = -180.0 + np.arange(n) * (360.0 / n)
    g = np.radians(gamma)
    zeros = np.zeros_like(g)
    first = np.stack([zeros, np.sin(g), -np.cos(g)], axis=1)
    second = np.stack([-np.sin(g), zeros, -np.cos(g)], axis=1)
    a, b = _plane_names(profile.photometric_type)
    return gamma, {a: profile.intensity(first), b: profile.intensity(second)}


def _full_angle(curve: np.ndarray, step: float, fraction: float) -> float | None:
    """Full angle (deg) between the first crossings of fraction x peak on both sides of the peak."""
    n = curve.size
    peak_i = int(np.argmax(curve))
    peak = float(curve[peak_i])
    if peak <= 0.0:
        return None
    level = fraction * peak
    total = 0.0
    for direction in (1, -1):
        k = np.arange(1, n // 2 + 1)
        idx = (peak_i + direction * k) % n
        below = np.nonzero(curve[idx] < level)[0]
        if below.size == 0:
            return None
        j = int(below[0])
        inner = float(curve[(peak_i + direction * j) % n]) if j > 0 else peak
        outer = float(curve[idx[j]])
        frac = (inner - level) / (inner - outer) if inner > outer else 0.0
        total += (j + frac) * step
    return total


def beam_angles(profile: IESProfile) -> dict:
    """{"beam": {plane: deg|None}, "field": {plane: deg|None}} as defined in the module docstring."""
    gamma, curves = plane_curves(profile)
    step = float(gamma[1] - gamma[0])
    return {name: {plane: _full_angle(c, step, frac) for plane, c in curves.items()}
            for name, frac in (("beam", 0.5), ("field", 0.1))}


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if len(vals) == len(list(values)) and vals else None


def _generation_type(value: float) -> str:
    for code, name in FILE_GENERATION_TYPES.items():
        if abs(value - code) < 5e-6:
            return name
    return f"unknown ({value:g})"


def describe(profile: IESProfile) -> dict:
    """Summary of a profile as plain JSON-ready values (str, float, int, bool, list, dict, None).

    Angles in degrees, intensities in candela (scale applied), flux in lumens. ``peak_direction``
    gives the file angles of the largest table entry and its light-frame unit vector. ``format``
    is "IES" or "EULUMDAT" (then ``eulumdat`` holds its header: Ityp, Isym, LORL and DFF in %,
    lamp sets); ``stated_flux_lm`` is what the file states (:func:`~.sanity.stated_flux`, None if
    nothing); ``warnings`` are the parse warnings followed by the sanity warnings
    (:func:`~.sanity.profile_warnings`), which ``sanity_warnings`` repeats on their own.
    """
    p = profile
    v, h = np.asarray(p.vertical_angles), np.asarray(p.horizontal_angles)
    cd = np.asarray(p.candela) * p.scale
    j, k = np.unravel_index(int(np.argmax(cd)), cd.shape)
    peak_dir = light_from_photometric([v[k]], [h[j]], p.photometric_type)[0]
    angles = beam_angles(p)
    tilt_data = None
    if p.tilt_data is not None:
        tilt_data = {"geometry": int(p.tilt_data.geometry),
                     "angles": [float(a) for a in p.tilt_data.angles],
                     "factors": [float(f) for f in p.tilt_data.factors]}
    stated, stated_what = stated_flux(p)
    sanity = profile_warnings(p)
    ldt = p.eulumdat
    eulumdat = None
    if ldt is not None:
        eulumdat = {"ityp": ldt.ityp, "isym": ldt.isym, "n_c_planes": ldt.n_c, "lorl_percent": ldt.lorl,
                    "dff_percent": ldt.dff, "lamp_flux_lm": ldt.lamp_flux, "conversion_factor": ldt.conversion_factor,
                    "tilt_deg": ldt.tilt_deg, "direct_ratios": list(ldt.direct_ratios),
                    "lamp_sets": [{"count": s_.count, "type": s_.lamp_type, "flux_lm": s_.flux, "colour": s_.colour,
                                   "cri": s_.cri, "watts": s_.watts} for s_ in ldt.lamp_sets]}
    return {
        "path": p.path,
        "format": p.source_format,
        "eulumdat": eulumdat,
        "version": p.version,
        "version_line": p.version_line,
        "photometric_type": p.photometric_type,
        "symmetry": p.symmetry,
        "n_vertical": int(v.size),
        "n_horizontal": int(h.size),
        "vertical_range": [float(v[0]), float(v[-1])],
        "horizontal_range": [float(h[0]), float(h[-1])],
        "n_lamps": int(p.n_lamps),
        "lumens_per_lamp": float(p.lumens_per_lamp),
        "absolute_photometry": bool(p.absolute_photometry),
        "candela_multiplier": float(p.candela_multiplier),
        "ballast_factor": float(p.ballast_factor),
        "ballast_lamp_factor": float(p.ballast_lamp_factor),
        "file_generation_type": (_generation_type(float(p.ballast_lamp_factor))
                                 if p.version == "LM-63-2019" else None),
        "scale": float(p.scale),
        "peak_cd": float(cd[j, k]),
        "peak_direction": {"vertical_deg": float(v[k]), "horizontal_deg": float(h[j]),
                           "light_frame": [float(x) + 0.0 for x in np.round(peak_dir, 12)]},
        "total_flux_lm": float(p.total_flux()),
        "stated_flux_lm": None if stated is None else float(stated),
        "stated_flux_source": stated_what,
        "beam_angle_deg": _mean(angles["beam"].values()),
        "field_angle_deg": _mean(angles["field"].values()),
        "beam_angle_planes_deg": angles["beam"],
        "field_angle_planes_deg": angles["field"],
        "tilt": p.tilt,
        "tilt_data": tilt_data,
        "units_type": int(p.units_type),
        "dimensions": [float(p.width), float(p.length), float(p.height)],
        "input_watts": float(p.input_watts),
        "labels": list(p.labels),
        "keywords": [[k_, v_] for k_, v_ in p.keywords],
        "warnings": list(p.warnings) + sanity,
        "sanity_warnings": sanity,
    }


def _angle(x) -> str:
    return "n/a" if x is None else f"{x:.1f} deg"


def format_text(desc: dict) -> str:
    """Human-readable multi-line text of a :func:`describe` dict."""
    d = desc
    lamps = f"{d['n_lamps']} lamp(s), "
    lamps += ("absolute photometry (lumens per lamp -1)" if d["absolute_photometry"]
              else f"{d['lumens_per_lamp']:g} lm per lamp")
    factors = (f"multiplier {d['candela_multiplier']:g}, ballast {d['ballast_factor']:g}, "
               f"ballast-lamp {d['ballast_lamp_factor']:g}")
    if d["file_generation_type"] is not None:
        factors = (f"multiplier {d['candela_multiplier']:g}, ballast {d['ballast_factor']:g}, "
                   f"file generation type {d['ballast_lamp_factor']:.5f} ({d['file_generation_type']}, "
                   "not applied)")
    pk = d["peak_direction"]
    xyz = ", ".join(f"{c:+.3f}" for c in pk["light_frame"])
    e = d.get("eulumdat")
    if e is not None:
        version = (f"Format:      EULUMDAT (Ityp {e['ityp']}, Isym {e['isym']}, {e['n_c_planes']} C planes), "
                   f"LORL {e['lorl_percent']:g} %, DFF {e['dff_percent']:g} %, lamp flux {e['lamp_flux_lm']:g} lm")
    else:
        version = f"Version:     {d['version']}" + (f" (first line {d['version_line']!r})" if d["version_line"] else
                                                     " (no version line)")
    flux = f"Flux:        {d['total_flux_lm']:.1f} lm"
    if d.get("stated_flux_lm") is not None:
        flux += f" (file states {d['stated_flux_lm']:.1f} lm: {d['stated_flux_source']})"
    lines = [
        f"File:        {d['path'] or '(in memory)'}",
        version,
        f"Type:        {d['photometric_type']}, symmetry {d['symmetry']}",
        f"Angles:      {d['n_vertical']} vertical ({d['vertical_range'][0]:g}..{d['vertical_range'][1]:g} deg)"
        f" x {d['n_horizontal']} horizontal ({d['horizontal_range'][0]:g}..{d['horizontal_range'][1]:g} deg)",
        f"Lamps:       {lamps}",
        f"Factors:     {factors} -> scale {d['scale']:g}",
        f"Peak:        {d['peak_cd']:.1f} cd at V {pk['vertical_deg']:g}, H {pk['horizontal_deg']:g} "
        f"(light frame {xyz})",
        flux,
        f"Beam (50%):  {_angle(d['beam_angle_deg'])}   Field (10%): {_angle(d['field_angle_deg'])}"
        "   (mean of the two planes through the axis)",
        f"TILT:        {d['tilt']}" + (f" (geometry {d['tilt_data']['geometry']}, "
                                       f"{len(d['tilt_data']['angles'])} angles)" if d["tilt_data"] else ""),
    ]
    if d["labels"]:
        lines.append("Labels:")
        lines += [f"  {label[:_TEXT_WIDTH]}" for label in d["labels"][:_TEXT_LINES]]
        if len(d["labels"]) > _TEXT_LINES:
            lines.append(f"  ... {len(d['labels']) - _TEXT_LINES:,} more labels (--json has them all)")
    if d["keywords"]:
        lines.append("Keywords:")
        for kw, value in d["keywords"]:
            # a screenful at most per keyword: --json has every line of every value
            parts = value.split("\n")
            shown = [p[:_TEXT_WIDTH] for p in parts[:_TEXT_LINES]]
            lines.append(f"  [{kw}] {shown[0]}".rstrip())
            lines += [f"  {' ' * (len(kw) + 2)} {part}".rstrip() for part in shown[1:]]
            if len(parts) > _TEXT_LINES:
                lines.append(f"  {' ' * (len(kw) + 2)} ... {len(parts) - _TEXT_LINES:,} more [MORE] lines")
    if d["warnings"]:
        lines.append("Warnings:")
        lines += [f"  - {w}" for w in d["warnings"]]
    return "\n".join(lines) + "\n"


#: Curve colours of :func:`plot_polar` (first plane, second plane).
PLOT_COLOURS = ("#d62728", "#1f77b4")


def plot_polar(profile: IESProfile, out_png, *, title: str | None = None) -> str:
    """Polar candela diagram as photometric reports draw it; PNG written atomically.

    Nadir (gamma 0) points down, gamma > 0 (C0 / C90 for Type C) to the right, the opposite
    half-planes (C180 / C270) to the left; two curves (the planes of :func:`plane_curves`) with a
    legend, radial ticks in candela, a title with the file name and the total flux.
    Returns the path written.
    """
    fig = polar_figure(profile, title=title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    out = os.fspath(out_png)
    atomic.write_bytes(out, buf.getvalue())
    return out


def polar_figure(profile: IESProfile, *, title: str | None = None):
    """The matplotlib Figure :func:`plot_polar` saves (Agg canvas, no pyplot, no display)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    gamma, curves = plane_curves(profile, step_deg=0.5)
    theta = np.radians(np.append(gamma, gamma[0] + 360.0))
    fig = Figure(figsize=(6.4, 6.8), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("S")  # nadir down
    ax.set_theta_direction(1)  # counter-clockwise from nadir: positive gamma to the right
    for (name, curve), colour in zip(curves.items(), PLOT_COLOURS):
        ax.plot(theta, np.append(curve, curve[0]), color=colour, linewidth=1.6, label=name)
    peak = max(float(c.max()) for c in curves.values())
    top = peak * 1.05 if peak > 0 else 1.0
    ax.set_ylim(0.0, top)
    ticks = _nice_ticks(top)
    ax.set_yticks(ticks)
    ax.set_yticklabels([f"{t:g} cd" for t in ticks], fontsize=7)
    ax.set_rlabel_position(100)
    ax.set_thetagrids(np.arange(0, 360, 30), [f"{a if a <= 180 else 360 - a}\u00b0" for a in range(0, 360, 30)])
    ax.legend(loc="upper right", bbox_to_anchor=(1.12, 1.12), fontsize=8)
    pos, neg = ("C0 / C90", "C180 / C270") if profile.photometric_type == "C" else ("+Y / -X", "-Y / +X")
    fig.text(0.97, 0.03, f"{pos} \u2192", ha="right", fontsize=8)
    fig.text(0.03, 0.03, f"\u2190 {neg}", ha="left", fontsize=8)
    name = title or (os.path.basename(profile.path) if profile.path else "IES profile")
    fig.suptitle(f"{name}\nType {profile.photometric_type}, {profile.total_flux():.1f} lm, "
                 f"peak {peak:.0f} cd", fontsize=9)
    return fig


def _nice_ticks(top: float) -> list[float]:
    raw = top / 4.0
    mag = 10.0 ** np.floor(np.log10(raw))
    step = min((s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw), default=10 * mag)
    return [float(t) for t in np.arange(step, top, step)]

"""``OUT/report.html``: one self-contained page (inline CSS and SVG, PNGs as data: URIs, no
script, nothing fetched) for lighting designers:

- the luminaire schedule: per profile its count in the scene, flux (lm), peak (cd), beam angle
  (50 % of peak) and a polar candela diagram (inline SVG of the C0-C180 and C90-C270 planes);
- per-surface statistics (area-weighted Eavg, Emin, Emax, U0, area) from report.json;
- every calculation grid: its isolux map and EN 12464-1 style Eavg / U0 (and Emin, Emax, Ud);
- the bake's warnings.

Every figure is printed from the report dict that becomes report.json, and each table cell
carries its exact value in ``data-value`` (``repr`` of the float), so a reader (or the browser
test) can hold the page to report.json.
"""
from __future__ import annotations

import base64
import html
import os

import numpy as np

_CSS = """
body{font:14px/1.4 system-ui,sans-serif;margin:2em;color:#222;max-width:1100px}
h1{font-size:1.6em}h2{margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td.t,th.t{text-align:left}
figure{display:inline-block;margin:1em 1em 0 0;vertical-align:top}figcaption{font-weight:bold}
svg.polar{background:#fff}li.warning{color:#8a4b00}
"""


def _esc(x) -> str:
    return html.escape(str(x), quote=True)


def _num(key: str, value, fmt: str = "{:.4g}") -> str:
    if value is None:
        return f'<td data-key="{key}">-</td>'
    return f'<td data-key="{key}" data-value="{float(value)!r}">{fmt.format(float(value))}</td>'


def polar_svg(profile, size: int = 180) -> str:
    """Inline SVG polar candela diagram: C0-C180 (solid) and C90-C270 (dashed) planes, nadir
    down, as photometric reports draw it; rings at a quarter of the peak."""
    from ..photometry.report import plane_curves

    gamma, curves = plane_curves(profile, step_deg=1.0)
    peak = max(float(np.max(c)) for c in curves.values()) or 1.0
    c = size / 2
    r = c - 8
    parts = [f'<svg class="polar" width="{size}" height="{size}" viewBox="0 0 {size} {size}" '
             'xmlns="http://www.w3.org/2000/svg">']
    for k in (1, 2, 3, 4):
        parts.append(f'<circle cx="{c}" cy="{c}" r="{r * k / 4:.1f}" fill="none" stroke="#ddd"/>')
    parts.append(f'<line x1="{c}" y1="4" x2="{c}" y2="{size - 4}" stroke="#ddd"/>'
                 f'<line x1="4" y1="{c}" x2="{size - 4}" y2="{c}" stroke="#ddd"/>')
    g = np.radians(gamma)
    for (name, cd), style in zip(curves.items(), ('stroke="#c0392b"', 'stroke="#2c3e90" stroke-dasharray="4 3"')):
        rr = r * np.asarray(cd) / peak
        # gamma 0 = nadir (down), positive gamma to the right
        x, y = c + rr * np.sin(g), c + rr * np.cos(g)
        pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x, y))
        parts.append(f'<polygon points="{pts}" fill="none" {style} stroke-width="1.5"><title>{_esc(name)}</title>'
                     '</polygon>')
    parts.append(f'<text x="4" y="12" font-size="10">{peak:.4g} cd</text></svg>')
    return "".join(parts)


def luminaire_schedule(scene) -> list[dict]:
    """Per profile used by a light: label, count, flux (lm), peak (cd), beam angle (deg)."""
    from ..photometry.report import describe
    from ..scene.groups import profile_label

    counts: dict[int, int] = {}
    first: dict[int, object] = {}
    for light in getattr(scene, "lights", []):
        counts[light.profile_key] = counts.get(light.profile_key, 0) + 1
        first.setdefault(light.profile_key, light)
    doc = getattr(getattr(scene, "asset", None), "json", None) or {}
    rows = []
    for key, prof in enumerate(getattr(scene, "profiles", [])):
        if key not in counts:
            continue
        d = describe(prof)
        # the name --light-groups by-profile gives it: the file's stem, else the EXT_lights_ies
        # entry's name (an embedded profile's label is only "bufferView N")
        label = profile_label(doc, first[key]) or (os.path.basename(prof.path) if prof.path else None)
        rows.append({"profile": label or f"profile {key}", "count": counts[key],
                     "flux_lm": d["total_flux_lm"], "peak_cd": d["peak_cd"], "beam_deg": d["beam_angle_deg"],
                     "svg": polar_svg(prof)})
    return rows


def report_html(report: dict, scene, images: dict[str, bytes]) -> str:
    """The page (module docstring) for ``report`` (the bake's report dict, with ``instances`` and
    ``grids``), the scene's profiles and ``images``: grid name -> isolux PNG bytes."""
    out = ["<!doctype html><html lang='en'><head><meta charset='utf-8'>",
           f"<title>ies_bake report: {_esc(os.path.basename(str(report.get('scene') or 'scene')))}</title>",
           f"<style>{_CSS}</style></head><body>",
           f"<h1>Lighting report: {_esc(os.path.basename(str(report.get('scene') or 'scene')))}</h1>",
           f"<p>ies_bake {_esc(report.get('version', ''))}. Illuminance in lux is photopic "
           "(0.2126 R + 0.7152 G + 0.0722 B of linear Rec.709); E<sub>avg</sub> is weighted by world area; "
           "U<sub>0</sub> = E<sub>min</sub> / E<sub>avg</sub>, U<sub>d</sub> = E<sub>min</sub> / E<sub>max</sub>.</p>"]
    out.append("<h2 id='luminaires'>Luminaire schedule</h2><table id='luminaires-table'><tr><th class='t'>profile"
               "</th><th>count</th><th>flux (lm)</th><th>peak (cd)</th><th>beam angle (&deg;)</th>"
               "<th>polar diagram</th></tr>")
    for row in luminaire_schedule(scene):
        out.append(f"<tr><td class='t'>{_esc(row['profile'])}</td><td data-key='count'>{row['count']}</td>"
                   f"{_num('flux_lm', row['flux_lm'], '{:.1f}')}{_num('peak_cd', row['peak_cd'], '{:.1f}')}"
                   f"{_num('beam_deg', row['beam_deg'], '{:.1f}')}<td>{row['svg']}</td></tr>")
    out.append("</table>")
    out.append("<h2 id='surfaces'>Surfaces</h2><table id='surfaces-table'><tr><th class='t'>surface</th>"
               "<th>area (m&sup2;)</th><th>E<sub>avg</sub> (lx)</th><th>E<sub>min</sub> (lx)</th>"
               "<th>E<sub>max</sub> (lx)</th><th>U<sub>0</sub></th></tr>")
    for inst in report.get("instances", []):
        out.append(f"<tr data-instance='{_esc(inst['name'])}'><td class='t'>{_esc(inst['name'])}</td>"
                   f"{_num('area_m2', inst.get('area_m2'))}{_num('lux_avg', inst.get('lux_avg'))}"
                   f"{_num('lux_min', inst.get('lux_min'))}{_num('lux_max', inst.get('lux_max'))}"
                   f"{_num('u0', inst.get('u0'), '{:.3f}')}</tr>")
    out.append("</table>")
    grids = report.get("grids", [])
    out.append(f"<h2 id='grids'>Calculation grids ({len(grids)})</h2>")
    for g in grids:
        png = images.get(g["name"], b"")
        out.append(f"<section class='grid' data-grid='{_esc(g['name'])}'><h3>{_esc(g['name'])}</h3>"
                   f"<p>{g['rows']} x {g['cols']} points every {g['spacing'][0]:g} x {g['spacing'][1]:g} m, "
                   f"first point at ({', '.join(f'{x:.3f}' for x in g['origin'])}) m, normal "
                   f"({', '.join(f'{x:.3g}' for x in g['normal'])}); {_esc(g.get('light', 'direct'))} light.</p>"
                   "<table><tr><th>E<sub>avg</sub> (lx)</th><th>U<sub>0</sub></th><th>E<sub>min</sub> (lx)</th>"
                   "<th>E<sub>max</sub> (lx)</th><th>U<sub>d</sub></th></tr><tr>"
                   f"{_num('lux_avg', g['lux_avg'])}{_num('u0', g['u0'], '{:.3f}')}{_num('lux_min', g['lux_min'])}"
                   f"{_num('lux_max', g['lux_max'])}{_num('ud', g['ud'], '{:.3f}')}</tr></table>"
                   f"<img class='isolux' alt='isolux map of {_esc(g['name'])}' "
                   f"src='data:image/png;base64,{base64.b64encode(png).decode('ascii')}'></section>")
    warnings = report.get("warnings", [])
    out.append(f"<h2 id='warnings'>Warnings ({len(warnings)})</h2><ul id='warnings-list'>")
    out += [f"<li class='warning'>{_esc(w)}</li>" for w in warnings]
    if not warnings:
        out.append("<li>none</li>")
    out.append("</ul></body></html>\n")
    return "".join(out)

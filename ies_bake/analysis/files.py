"""The analysis files of an output set: ``grids/<name>.csv / .exr / .png`` and ``report.html``.

:func:`analysis_files` returns them as ``{relative name: bytes}``; ``write_outputs`` puts them in
the staging folder with the rest of the set, so they appear and vanish with it as one unit.
"""
from __future__ import annotations

from pathlib import Path
import tempfile

import numpy as np

from .. import __version__
from .isolux import isolux_png
from .stats import illuminance

GRIDS_DIR = "grids"
REPORT_HTML = "report.html"


def grid_csv(grid) -> bytes:
    """``x,y,z,lux``: one line per point, row by row (v), then column (u); world metres and
    photopic lux, shortest round-trip decimals. With bounces ``x,y,z,lux,lux_direct,lux_indirect``:
    lux the total, then its direct and bounced parts."""
    pts = grid.points.reshape(-1, 3)
    cols = [grid.lux.reshape(-1)]
    head = "x,y,z,lux"
    if grid.indirect is not None:
        cols += [illuminance(grid.direct).reshape(-1), illuminance(grid.indirect).reshape(-1)]
        head += ",lux_direct,lux_indirect"
    lines = [head] + [",".join(repr(x) for x in (*p, *e)) for p, e in
                      zip(pts.tolist(), np.stack(cols, axis=1).tolist())]
    return ("\n".join(lines) + "\n").encode("ascii")


def grid_exr(grid, half: bool = False) -> bytes:
    """The grid as an EXR image (rows along v, columns along u): R, G, B lux per channel; with
    bounces also layers ``direct`` and ``indirect`` (as the lightmaps' EXRs)."""
    from ..outputs.exr import write_exr

    s = grid.spec
    with tempfile.TemporaryDirectory(prefix="ies_bake-grid-") as d:
        path = Path(d) / "grid.exr"
        write_exr(path, np.ascontiguousarray(grid.rgb, np.float32), None, half=half, attributes={
            "units": "lux (lm/m^2) per channel at the grid points", "version": __version__, "grid": s.name,
            "origin_m": list(s.origin), "u": list(s.u), "v": list(s.v), "normal": list(s.normal),
            "spacing_m": list(s.spacing)}, layers=None if grid.indirect is None else {
                "direct": np.ascontiguousarray(grid.direct, np.float32),
                "indirect": np.ascontiguousarray(grid.indirect, np.float32)})
        return path.read_bytes()


def analysis_files(result) -> dict[str, bytes]:
    """The grids' files and (unless ``settings.report_html`` is off) report.html of ``result``."""
    files: dict[str, bytes] = {}
    grids = getattr(result, "grids", None) or []
    settings = result.settings
    images = {}
    for g in grids:
        base = f"{GRIDS_DIR}/{g.spec.name}"
        files[base + ".csv"] = grid_csv(g)
        files[base + ".exr"] = grid_exr(g, settings.half)
        images[g.spec.name] = files[base + ".png"] = isolux_png(g.spec.name, g.lux)
    if getattr(settings, "report_html", False):
        from .report_html import report_html

        files[REPORT_HTML] = report_html(result.report, result.scene, images).encode("utf-8")
    return files

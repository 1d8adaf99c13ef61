"""Photometric analysis for lighting designers, after the lightmaps are baked.

- :mod:`.stats`: what "lux" means for coloured light (:func:`illuminance`), and per-surface
  statistics weighted by world area (:func:`surface_stats`).
- :mod:`.grids`: calculation grids (virtual surfaces: a work plane, rectangles from grids.json),
  defined (:func:`grid_specs`) and evaluated through the bake's own device pipeline
  (:func:`bake_grids`).
- :mod:`.isolux`: the false-colour isolux map of a grid (numpy + Pillow).
- :mod:`.files`: a grid's CSV / EXR / PNG and report.json entries.
- :mod:`.report_html`: ``OUT/report.html``, one self-contained page.
"""
from __future__ import annotations

from .stats import LUMA, illuminance, surface_stats, area_stats

__all__ = ["LUMA", "illuminance", "surface_stats", "area_stats"]

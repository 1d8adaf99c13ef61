"""The texel stage: UV-space rasterisation of one mesh instance into lightmap texel samples.

Texel (row r, column c) of an H x W lightmap covers u in [c/W, (c+1)/W], v in [r/H, (r+1)/H]
(glTF UV, v down, row 0 = top). With ``samples = S`` every texel holds S x S stratified sub-sample
points at ((c + (a + 0.5)/S)/W, (r + (b + 0.5)/S)/H), a, b in 0..S-1; S = 1 is the texel centre.

Modules: :mod:`.setup` (per-triangle setup: snapping, exact edge functions, gradients),
:mod:`.spans` (:class:`Rasterizer`: point samples, band by band), :mod:`.conservative` (one sample
for texels a triangle overlaps without a point sample), :mod:`.texels` (the :class:`Texels` record).


Point samples
    A sub-sample point inside a triangle's UV image becomes a sample with weight 1/S^2. The inside
    test is exact: UVs are snapped to a fixed-point grid of 2^-8 sub-sample spacing and edge
    functions are evaluated exactly (int64, or float64 where every intermediate is an integer
    below 2^53, which is then exact too), so a point on an edge shared by two triangles belongs to
    exactly one of them (half-open rule: an edge owns its points when it runs towards +v, or along
    -u when horizontal; a fan vertex is owned by exactly one triangle). Where UV charts overlap, the
    lowest triangle index wins and the point is counted in ``overlap_samples``.

Conservative samples
    A texel that the UV image of some triangle overlaps with positive area but that holds no point
    sample at all (thin slivers along chart borders) gets ONE sample, so chart edges don't go black:
    it belongs to the triangle covering the largest part of the texel (lowest index on ties), sits at
    the centroid of that triangle's part of the texel square (a point inside both the triangle and
    the texel), and weighs the exact covered fraction of the texel, summed over every triangle that
    touches it and clipped to 1 (areas by exact polygon clipping; slivers under 1e-12 of a texel are
    ignored). Its sub-sample index is 0.

Positions and normals interpolate the snapped UV triangle (UV error at most 2^-9 of a sub-sample
spacing), in float64, stored as float32.

Memory
    :class:`Rasterizer` keeps about 300 bytes per triangle (snapped corners, edge functions,
    interpolation gradients, ranges, in spatial order) plus 48 per vertex. Work proceeds in bands
    of texel rows holding at most ``setup.BAND_POINTS`` (2^19) sub-sample points; a band's temporaries
    (span lists, per-sample fields) stay around 20-40 MB whatever the lightmap size; between
    bands the Rasterizer keeps its scratch: two per-point lookup maps and the owner image (13
    bytes per point of a band) and 40 bytes of float64 per sample of a band. The returned
    :class:`Texels` costs 48 bytes per sample, allocated once at an upper bound (rows x W x S^2
    samples of address space, only the used part resident). For big lightmaps call
    one :class:`Rasterizer` band by band (``rows(r0, r1)``, as the bake does): the samples of a
    tile are exactly the full raster's samples restricted to those rows (same order, same values),
    and ``overlap_samples`` of the tiles add up to the full raster's.
"""
from __future__ import annotations

from .spans import Rasterizer, rasterize
from .texels import Texels

__all__ = ["Texels", "Rasterizer", "rasterize"]

"""texel_areas (ies_bake.analysis.stats), whose edge texels take a closed-form overlap (Green's
theorem on the clamped boundary) instead of polygon clipping, equals the clipping implementation
(kept below verbatim from commit 1fa45b8 as the reference path) to float64 rounding, and an
independent per-texel clip done one polygon at a time in plain Python."""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake.analysis.stats import texel_areas, triangle_ratios
from ies_bake.scene import Instance


def _clip_prev(poly: np.ndarray, count: np.ndarray, axis: int, limit: np.ndarray, keep_below: bool):
    """Sutherland-Hodgman clip of P convex polygons (P, M, 2) with ``count`` (P,) vertices against
    coordinate ``axis`` <= ``limit`` (P,) (or >= with keep_below False): (P, 2M, 2), counts."""
    P, M, _ = poly.shape
    i = np.arange(M)
    nxt = np.where(i[None, :] + 1 < count[:, None], i[None, :] + 1, 0)
    a = poly
    b = np.take_along_axis(poly, nxt[:, :, None], axis=1)
    sa = a[:, :, axis] - limit[:, None]
    sb = b[:, :, axis] - limit[:, None]
    if not keep_below:
        sa, sb = -sa, -sb
    live = i[None, :] < count[:, None]
    ina, inb = sa <= 0, sb <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ina != inb, sa / (sa - sb), 0.0)
    cross = a + t[:, :, None] * (b - a)
    out = np.stack([a, cross], axis=2).reshape(P, 2 * M, 2)
    keep = np.stack([live & ina, live & (ina != inb)], axis=2).reshape(P, 2 * M)
    order = np.argsort(~keep, axis=1, kind="stable")
    return np.take_along_axis(out, order[:, :, None], axis=1), keep.sum(axis=1)


def _areas_prev(poly: np.ndarray, count: np.ndarray) -> np.ndarray:
    M = poly.shape[1]
    i = np.arange(M)
    nxt = np.where(i[None, :] + 1 < count[:, None], i[None, :] + 1, 0)
    b = np.take_along_axis(poly, nxt[:, :, None], axis=1)
    cross = poly[:, :, 0] * b[:, :, 1] - poly[:, :, 1] * b[:, :, 0]
    return 0.5 * np.abs(np.where(i[None, :] < count[:, None], cross, 0.0).sum(axis=1))


def previous_texel_areas(inst, width: int, height: int, coverage: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float64 world area, m^2, of each texel's part of the instance: every triangle's UV
    image clipped exactly to each texel square it touches (float64 polygon clipping), times its
    world / UV area ratio. Texels with ``coverage`` (H, W) 0 (every sample buried, or none) get 0."""
    n = width * height
    area = np.zeros(n)
    uv = np.asarray(inst.uvs, np.float64)[np.asarray(inst.triangles).astype(np.int64)]
    ratio = triangle_ratios(inst)
    xy = uv * np.array([width, height], np.float64)         # texel units
    c0 = np.clip(np.floor(xy[:, :, 0].min(axis=1)), 0, width - 1).astype(np.int64)
    c1 = np.clip(np.ceil(xy[:, :, 0].max(axis=1)), 1, width).astype(np.int64)
    r0 = np.clip(np.floor(xy[:, :, 1].min(axis=1)), 0, height - 1).astype(np.int64)
    r1 = np.clip(np.ceil(xy[:, :, 1].max(axis=1)), 1, height).astype(np.int64)
    ok = (ratio > 0) & (c1 > c0) & (r1 > r0)
    tris = np.flatnonzero(ok)
    per = (c1 - c0)[tris] * (r1 - r0)[tris]
    ends = np.cumsum(per)
    a = 0
    while a < tris.shape[0]:
        # triangles whose (triangle, texel) pairs fit a chunk of about 2^18
        base = ends[a - 1] if a else 0
        b = max(a + 1, int(np.searchsorted(ends, base + (1 << 18), side="right")))
        t = tris[a:b]
        cnt = per[a:b]
        tri = np.repeat(t, cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w = (c1 - c0)[tri]
        col, row = c0[tri] + k % w, r0[tri] + k // w
        # Most pairs need no clipping: the texel square lies inside the triangle (all four corners
        # on the inner side of every edge: the whole texel) or outside one edge (nothing).
        # Only the rest, along the triangles' edges, are clipped.
        v = xy[tri]                                              # (p, 3, 2)
        orient = np.sign((v[:, 1, 0] - v[:, 0, 0]) * (v[:, 2, 1] - v[:, 0, 1])
                         - (v[:, 1, 1] - v[:, 0, 1]) * (v[:, 2, 0] - v[:, 0, 0]))
        inside_all = np.ones(tri.shape[0], bool)
        outside_any = np.zeros(tri.shape[0], bool)
        for e in range(3):
            pa, pb = v[:, e], v[:, (e + 1) % 3]
            ex, ey = pb[:, 0] - pa[:, 0], pb[:, 1] - pa[:, 1]
            side = []
            for dx in (0.0, 1.0):
                for dy in (0.0, 1.0):
                    side.append(orient * (ex * (row + dy - pa[:, 1]) - ey * (col + dx - pa[:, 0])))
            side = np.stack(side)
            inside_all &= (side > 0).all(axis=0)
            outside_any |= (side <= 0).all(axis=0)
        part = np.where(inside_all, 1.0, 0.0)
        edge = np.flatnonzero(~inside_all & ~outside_any)
        if edge.size:
            poly = v[edge].copy()
            count = np.full(edge.size, 3)
            ce, re = col[edge].astype(np.float64), row[edge].astype(np.float64)
            for axis, lim, below in ((0, ce + 1.0, True), (0, ce, False), (1, re + 1.0, True), (1, re, False)):
                poly, count = _clip_prev(poly, count, axis, lim, below)
            part[edge] = _areas_prev(poly, count)
        area += np.bincount(row * width + col, part / n * ratio[tri], n)      # UV units^2 x m^2 per UV unit^2
        a = b
    if coverage is not None:
        area[np.asarray(coverage).reshape(n) <= 0] = 0.0
    return area.reshape(height, width)


def _instance(rng, n_tri, snap=None):
    P = rng.normal(size=(3 * n_tri, 3)).astype(np.float32)
    uv = rng.uniform(0.0, 1.0, size=(3 * n_tri, 2))
    if snap is not None:         # vertices exactly on texel corners and edges
        uv = np.round(uv * snap) / snap
    tri = np.arange(3 * n_tri).reshape(n_tri, 3)
    return Instance("m", 0, 0, np.eye(4), P, P, uv.astype(np.float32), tri)


@pytest.mark.parametrize("seed,size,snap", [(1, (7, 5), None), (2, (64, 33), None), (3, (16, 16), 16),
                                            (4, (40, 24), 8), (5, (300, 200), None)])
def test_texel_areas_equal_the_clipping_path_to_rounding(seed, size, snap):
    rng = np.random.default_rng(seed)
    inst = _instance(rng, 40, snap)
    W, H = size
    cov = (rng.uniform(size=(H, W)) > 0.2).astype(np.float32)
    for c in (None, cov):
        new, ref = texel_areas(inst, W, H, c), previous_texel_areas(inst, W, H, c)
        assert new.dtype == ref.dtype
        # float64 rounding: both paths work on coordinates up to the map's size in texels (300
        # here), so they agree to ~1e-13 of a texel's full area, not to the last bit
        full = float(np.max(ref)) if ref.size else 0.0
        np.testing.assert_allclose(new, ref, rtol=1e-10, atol=1e-10 * full)


def _clip_one(poly, axis, limit, keep_below):
    out = []
    for j, a in enumerate(poly):
        b = poly[(j + 1) % len(poly)]
        sa, sb = a[axis] - limit, b[axis] - limit
        if not keep_below:
            sa, sb = -sa, -sb
        if sa <= 0:
            out.append(a)
        if (sa <= 0) != (sb <= 0):
            t = sa / (sa - sb)
            out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
    return out


def test_texel_areas_match_a_polygon_at_a_time_clip():
    rng = np.random.default_rng(11)
    inst = _instance(rng, 6)
    W, H = 9, 7
    xy = np.asarray(inst.uvs, np.float64)[inst.triangles] * [W, H]
    ratio = triangle_ratios(inst)
    want = np.zeros((H, W))
    for t in range(xy.shape[0]):
        for r in range(H):
            for c in range(W):
                poly = [tuple(p) for p in xy[t]]
                for axis, lim, below in ((0, c + 1.0, True), (0, c, False), (1, r + 1.0, True), (1, r, False)):
                    poly = _clip_one(poly, axis, lim, below) if poly else poly
                if len(poly) >= 3:
                    s = sum(p[0] * q[1] - p[1] * q[0] for p, q in zip(poly, poly[1:] + poly[:1]))
                    want[r, c] += 0.5 * abs(s) / (W * H) * ratio[t]
    np.testing.assert_allclose(texel_areas(inst, W, H), want, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("case", ["random", "on_corners", "slivers", "axis_edges"])
def test_square_overlap_equals_a_polygon_clip(case):
    """The closed form for one triangle and one texel square, against clipping the triangle to the
    square in plain Python, on triangles that straddle, touch or contain the square, vertices on
    its corners and edges, needle-thin slivers and axis-parallel edges."""
    from ies_bake.analysis.areas import square_overlap

    rng = np.random.default_rng({"random": 1, "on_corners": 2, "slivers": 3, "axis_edges": 4}[case])
    n = 400
    v = rng.uniform(-0.7, 1.7, size=(n, 3, 2))
    if case == "on_corners":
        v = np.round(v * 2) / 2
    elif case == "slivers":
        v[:, 2] = v[:, 0] + 1e-9 * rng.normal(size=(n, 2)) + rng.uniform(0, 1, (n, 1)) * (v[:, 1] - v[:, 0])
    elif case == "axis_edges":
        v[:, 1, 0] = v[:, 0, 0]
        v[:, 2, 1] = v[:, 1, 1]
    got = square_overlap(v, np.zeros(n), np.zeros(n))
    want = np.zeros(n)
    for i in range(n):
        poly = [tuple(p) for p in v[i]]
        for axis, lim, below in ((0, 1.0, True), (0, 0.0, False), (1, 1.0, True), (1, 0.0, False)):
            poly = _clip_one(poly, axis, lim, below) if poly else poly
        if len(poly) >= 3:
            want[i] = 0.5 * abs(sum(p[0] * q[1] - p[1] * q[0] for p, q in zip(poly, poly[1:] + poly[:1])))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_a_bakes_statistics_weigh_texels_by_their_areas_under_its_coverage():
    """The bake computes each map's texel areas on its helper thread while the tiles are lit
    (without the coverage, applied at the end): its statistics must be those of
    texel_areas(inst, W, H, coverage) computed here, exactly, for every instance of a scene of
    two maps with buried samples (a box standing on the floor)."""
    from bake_helpers import instance, light, scene, unit_uv_quad
    from ies_bake import BakeSettings, bake
    from ies_bake.analysis.stats import area_stats
    from ies_bake.photometry import isotropic_profile
    from ies_bake.scene.shapes import box

    floor = instance(unit_uv_quad("floor", (-2.0, 0.0, 2.0), (4.0, 0.0, 0.0), (0.0, 0.0, -4.0)), name="floor")
    crate = instance(box("crate", (0.3, 0.25, -0.2), (1.0, 0.5, 0.8)), name="crate")
    sc = scene([floor, crate], [light(isotropic_profile(300.0), np.array([0.5, 2.0, 0.4]))])
    res = bake(sc, BakeSettings(resolution=48, samples=2, padding=2, previews=False, viewer=False))
    buried = 0
    for inst, r in zip(sc.instances, res.instances):
        want = area_stats(r.irradiance, r.coverage, texel_areas(inst, r.width, r.height, r.coverage))
        for key, value in want.items():
            assert r.stats[key] == value, (r.name, key)
        buried += r.stats["invalid_samples"]
    assert buried > 0          # some floor samples lie under the crate
    assert all(r.stats["area_m2"] > 0 for r in res.instances)


def test_texel_areas_of_big_triangles_stay_within_a_bounded_working_set():
    """Two triangles covering a 1024^2 map: every (triangle, row) pair holds a thousand texels, so
    chunks must be bounded by texels as well as by pairs (about 40 bytes a texel of a chunk of
    2^18), not by the pairs alone (which would expand the whole map's runs at once)."""
    import tracemalloc

    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0]])
    P = np.array([[0, 0, 0], [4, 0, 0], [0, 0, 4], [4, 0, 4], [0, 0, 4], [4, 0, 0]], np.float32)
    inst = Instance("m", 0, 0, np.eye(4), P, P, uv.astype(np.float32), np.arange(6).reshape(-1, 3))
    tracemalloc.start()
    try:
        area = texel_areas(inst, 1024, 1024)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert area.sum() == pytest.approx(16.0, rel=1e-12)          # the quad's world area, m^2
    assert peak < area.nbytes + (32 << 20)                        # result 8 MB + a chunk's working set

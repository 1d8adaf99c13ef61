"""UV rasterisation: analytic positions, coverage conservation, tie rule, overlaps, tiling."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ies_bake.errors import BakeError
from ies_bake.raster import Texels, coverage_image, rasterize, row_tiles

FIELDS = ("positions", "normals", "geo_normals", "pixel", "weight", "triangle")


def make_instance(uvs, triangles, positions=None, normals=None, name="inst"):
    uvs = np.asarray(uvs, np.float32)
    if positions is None:  # world = (u, v, 0) unless the test needs another map
        positions = np.c_[uvs, np.zeros(len(uvs))]
    if normals is None:
        normals = np.tile([0.0, 0.0, 1.0], (len(uvs), 1))
    return SimpleNamespace(positions=np.asarray(positions, np.float32),
                           normals=np.asarray(normals, np.float32), uvs=uvs,
                           triangles=np.asarray(triangles, np.uint32), name=name)


SQUARE_UV = [[0, 0], [1, 0], [1, 1], [0, 1]]
SQUARE_TRI = [[0, 1, 2], [0, 2, 3]]            # shares the diagonal (0,0)-(1,1)


def affine_quad(origin, du, dv):
    """World quad P(u, v) = origin + u du + v dv on the unit UV square."""
    o, du, dv = (np.asarray(x, np.float64) for x in (origin, du, dv))
    uv = np.asarray(SQUARE_UV, np.float64)
    pos = o + uv[:, :1] * du + uv[:, 1:] * dv
    return make_instance(SQUARE_UV, SQUARE_TRI, positions=pos), (o, du, dv)


def sub_sample_uv(texels: Texels, S: int):
    """UV of each sample, assuming every texel holds all S*S point samples in sub-sample order."""
    r, c = np.divmod(texels.pixel.astype(np.int64), texels.width)
    sub = np.tile(np.arange(S * S), len(texels) // (S * S))
    b, a = np.divmod(sub, S)
    return (c + (a + 0.5) / S) / texels.width, (r + (b + 0.5) / S) / texels.height


@pytest.mark.parametrize("S", [1, 2, 3])
def test_full_square_positions_are_the_affine_map(S):
    inst, (o, du, dv) = affine_quad([1.0, -2.0, 0.5], [2.0, 0.5, 0.0], [0.0, 0.3, 3.0])
    W, H = 12, 7
    t = rasterize(inst, W, H, S)
    assert len(t) == W * H * S * S
    assert t.overlap_samples == 0
    assert np.array_equal(t.pixel, np.repeat(np.arange(W * H), S * S))
    assert np.allclose(t.weight, 1.0 / (S * S))
    u, v = sub_sample_uv(t, S)
    expect = o + u[:, None] * du + v[:, None] * dv
    assert np.abs(t.positions - expect).max() < 1e-5
    cov = coverage_image(t)
    assert cov.shape == (H, W) and cov.dtype == np.float32
    assert np.allclose(cov, 1.0, atol=1e-6)
    for f in FIELDS:
        assert getattr(t, f).flags.c_contiguous


def test_s1_samples_are_exact_texel_centres():
    inst = make_instance(SQUARE_UV, SQUARE_TRI)
    t = rasterize(inst, 8, 4, 1)
    r, c = np.divmod(t.pixel, 8)
    assert np.array_equal(t.positions[:, 0], ((c + 0.5) / 8).astype(np.float32))
    assert np.array_equal(t.positions[:, 1], ((r + 0.5) / 4).astype(np.float32))


def test_half_square_coverage_is_exact_and_diagonal_is_conservative():
    # Triangle (0,0),(1,0),(1,1): the part with v <= u. Its hypotenuse runs through the texel
    # centres of the diagonal, and this edge (direction +u+v, towards +v) owns its points only
    # for the triangle on its other side, so those texels are conservative with weight 1/2.
    inst = make_instance(SQUARE_UV, [[0, 1, 2]])
    W = 16
    t = rasterize(inst, W, W, 1)
    cov = coverage_image(t)
    assert cov.sum() == pytest.approx(0.5 * W * W, abs=1e-4)
    r, c = np.divmod(t.pixel, W)
    diag = r == c
    assert diag.sum() == W
    assert np.allclose(t.weight[diag], 0.5, atol=1e-9)
    assert np.all(t.weight[~diag] == 1.0)
    assert np.all(c >= r)
    # The conservative sample sits inside the triangle (v <= u) and inside its texel.
    u, v = t.positions[diag, 0].astype(np.float64), t.positions[diag, 1].astype(np.float64)
    assert np.all(v <= u + 1e-7)
    assert np.all((u >= c[diag] / W) & (u <= (c[diag] + 1) / W))
    assert np.all((v >= r[diag] / W) & (v <= (r[diag] + 1) / W))
    # Centroid of the covered half-texel: 1/3 from the right/top corner side.
    assert np.allclose(u - c[diag] / W, 2 / 3 / W, atol=1e-6)
    assert np.allclose(v - r[diag] / W, 1 / 3 / W, atol=1e-6)


def _fine_coverage(tri_uv, r, c, W, H, n=256):
    """Independent estimate of the fraction of texel (r, c) inside a UV triangle (n x n points)."""
    g = (np.arange(n) + 0.5) / n
    u = ((c + g[None, :]) / W).repeat(n, 0).ravel()
    v = ((r + g[:, None]) / H).repeat(n, 1).ravel()
    a, b, cc = np.asarray(tri_uv, np.float64)

    def side(p, q):
        return (q[0] - p[0]) * (v - p[1]) - (q[1] - p[1]) * (u - p[0])
    s = np.stack([side(a, b), side(b, cc), side(cc, a)])
    inside = np.all(s >= 0, axis=0) | np.all(s <= 0, axis=0)
    return inside.mean()


def test_conservative_weights_match_exact_clipped_area():
    # A thin sliver between texel-centre rows: most texels it touches hold no sample point.
    tri_uv = [[0.03, 0.26], [0.97, 0.30], [0.40, 0.33]]
    W = H = 10
    inst = make_instance(tri_uv, [[0, 1, 2]])
    t = rasterize(inst, W, H, 1)
    assert len(t) > 0
    r, c = np.divmod(t.pixel, W)
    cons = t.weight < 1.0
    assert cons.sum() >= 5
    for i in np.nonzero(cons)[0]:
        assert t.weight[i] == pytest.approx(_fine_coverage(tri_uv, r[i], c[i], W, H), abs=3e-3)
    # Sample positions lie in the triangle (barycentrics >= 0) and in their texel.
    A = np.c_[np.asarray(tri_uv, np.float64), np.ones(3)].T
    lam = np.linalg.solve(A, np.c_[t.positions[:, :2], np.ones(len(t))].T).T
    assert lam.min() > -1e-6
    assert np.all((t.positions[:, 0] >= c / W - 1e-7) & (t.positions[:, 0] <= (c + 1) / W + 1e-7))
    assert np.all((t.positions[:, 1] >= r / H - 1e-7) & (t.positions[:, 1] <= (r + 1) / H + 1e-7))
    # Total coverage equals the triangle's area in texels up to point-sampling error of the
    # (few) texels holding point samples.
    area = 0.5 * abs(np.linalg.det(A))
    assert coverage_image(t).sum() == pytest.approx(area * W * H, rel=0.15)


@pytest.mark.parametrize("S", [1, 2, 4])
def test_every_touched_texel_has_a_sample_and_coverage_converges(S):
    tri_uv = [[0.137, 0.061], [0.913, 0.412], [0.281, 0.877]]
    W = H = 24
    t = rasterize(make_instance(tri_uv, [[0, 1, 2]]), W, H, S)
    cov = coverage_image(t)
    fine = np.array([[_fine_coverage(tri_uv, r, c, W, H, n=16) for c in range(W)] for r in range(H)])
    touched = fine > 0
    assert np.all(cov[touched] > 0)                  # edges never go black
    assert np.all(cov[fine == 0] <= 1 / 8)            # at most a sliver between probe points
    A = np.c_[np.asarray(tri_uv), np.ones(3)]
    area = 0.5 * abs(np.linalg.det(A)) * W * H
    perimeter = sum(np.hypot(*(np.subtract(tri_uv[i], tri_uv[i - 1]) * [W, H])) for i in range(3))
    assert abs(cov.sum() - area) < perimeter / S        # point-sampling error lives on the edges


def test_shared_edge_and_fan_vertex_have_no_overlap_and_no_gaps():
    # Eight triangles around (0.5, 0.5); with odd W the fan vertex, both diagonals and the axis
    # spokes pass exactly through sample points, so the tie rule decides every one of them.
    uv = [[0.5, 0.5], [0, 0], [0.5, 0], [1, 0], [1, 0.5], [1, 1], [0.5, 1], [0, 1], [0, 0.5]]
    fan = [[0, i, i % 8 + 1] for i in range(1, 9)]
    for W, S in [(9, 1), (9, 3), (7, 1), (8, 2)]:
        t = rasterize(make_instance(uv, fan), W, W, S)
        assert t.overlap_samples == 0
        assert len(t) == W * W * S * S               # each point exactly once, no conservative
        assert np.allclose(coverage_image(t), 1.0)
    t = rasterize(make_instance(SQUARE_UV, SQUARE_TRI), 8, 8, 1)
    assert t.overlap_samples == 0 and len(t) == 64


def _inside_count(tri_uv, W, H, S):
    g_u = (np.arange(W * S) + 0.5) / (W * S)
    g_v = (np.arange(H * S) + 0.5) / (H * S)
    u, v = np.meshgrid(g_u, g_v)
    a, b, c = np.asarray(tri_uv, np.float64)

    def side(p, q):  # signed distance to the edge line, in sub-sample spacings
        d = (q - p) * [W * S, H * S]
        return (d[0] * (v - p[1]) * H * S - d[1] * (u - p[0]) * W * S) / np.hypot(*d)
    s = np.stack([side(a, b), side(b, c), side(c, a)])
    # keep points clear of the edges by more than the rasteriser's UV snapping (2^-9 spacing)
    assert np.abs(s).min() > 0.01
    return np.all(s > 0, axis=0) | np.all(s < 0, axis=0)


@pytest.mark.parametrize("S", [1, 2])
def test_overlapping_charts_are_counted_and_lowest_index_wins(S):
    t0 = [[0.004, 0.012], [0.937, 0.057], [0.038, 0.909]]
    t1 = [[0.204, 0.225], [0.87, 0.27], [0.24, 0.861]]  # mirrored winding on purpose below
    uv = t0 + t1
    inst = make_instance(uv, [[0, 1, 2], [3, 5, 4]])
    W, H = 13, 11
    t = rasterize(inst, W, H, S)
    in0 = _inside_count(t0, W, H, S)
    in1 = _inside_count(t1, W, H, S)
    both = in0 & in1
    assert both.sum() > 10
    assert t.overlap_samples == int(both.sum())
    point = t.weight == np.float32(1.0 / (S * S))
    assert point.sum() == int((in0 | in1).sum())
    assert (t.triangle[point] == 1).sum() == int((in1 & ~in0).sum())   # index 0 wins where both


def test_rows_tiles_reproduce_the_full_raster():
    rng = np.random.default_rng(3)
    n = 12
    g = np.linspace(0.05, 0.95, n + 1)
    uu, vv = np.meshgrid(g, g)
    uv = np.stack([uu, vv], -1).reshape(-1, 2) + rng.uniform(-0.02, 0.02, ((n + 1) ** 2, 2))
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)).ravel()
    tri = np.concatenate([np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]])
    extra = len(uv)
    uv = np.vstack([uv, [[0.2, 0.2], [0.6, 0.25], [0.3, 0.7]]])          # an overlapping chart
    tri = np.vstack([tri, [[extra, extra + 1, extra + 2]]])
    pos = np.c_[uv, np.sin(3 * uv[:, 0])]
    inst = make_instance(uv, tri, positions=pos)
    W, H, S = 37, 29, 2
    full = rasterize(inst, W, H, S)
    assert full.overlap_samples > 0
    tiles = [(0, 3), (3, 4), (4, 17), (17, 29)]
    parts = [rasterize(inst, W, H, S, rows=r) for r in tiles]
    for f in FIELDS:
        assert np.array_equal(getattr(full, f), np.concatenate([getattr(p, f) for p in parts])), f
    assert sum(p.overlap_samples for p in parts) == full.overlap_samples
    assert row_tiles(W, H, S, max_points=W * S * S * 5)[0] == (0, 5)
    assert row_tiles(W, H, S, max_points=1)[-1] == (H - 1, H)
    for a in (rasterize(inst, W, H, S, rows=(5, 5)),):
        assert len(a) == 0


def test_pixels_sorted_and_subsamples_in_order():
    tri_uv = [[0.137, 0.061], [0.913, 0.412], [0.281, 0.877]]
    t = rasterize(make_instance(tri_uv, [[0, 1, 2]]), 16, 16, 3)
    assert np.all(np.diff(t.pixel) >= 0)
    # within a texel, point samples come in sub-sample order b * S + a (row-major in the texel)
    r, c = np.divmod(t.pixel.astype(np.int64), 16)
    point = np.isclose(t.weight, 1 / 9)
    a = np.floor((t.positions[:, 0] * 16 - c) * 3).astype(int)
    b = np.floor((t.positions[:, 1] * 16 - r) * 3).astype(int)
    key = (t.pixel.astype(np.int64) * 9 + b * 3 + a)[point]
    assert np.all(np.diff(key) > 0)


def test_normals_interpolated_and_normalised_geo_normal_from_winding():
    uv = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    pos = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]             # CCW seen from +Z
    nrm = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1]], np.float64)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    t = rasterize(make_instance(uv, [[0, 1, 2]], positions=pos, normals=nrm), 8, 8, 1)
    lam = np.c_[1 - t.positions[:, 0] - t.positions[:, 1], t.positions[:, 0], t.positions[:, 1]]
    expect = lam @ nrm
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    assert np.allclose(np.linalg.norm(t.normals, axis=1), 1.0, atol=1e-6)
    assert np.abs(t.normals - expect).max() < 1e-5
    assert np.allclose(t.geo_normals, [0, 0, 1])
    # Reversed world winding flips the face normal; mirrored UVs don't.
    t2 = rasterize(make_instance(uv, [[0, 2, 1]], positions=pos, normals=nrm), 8, 8, 1)
    assert np.allclose(t2.geo_normals, [0, 0, -1])
    uv_m = [[1.0, 0.0], [0.0, 0.0], [1.0, 1.0]]        # mirrored chart, same world triangle
    t3 = rasterize(make_instance(uv_m, [[0, 1, 2]], positions=pos, normals=nrm), 8, 8, 1)
    assert len(t3) == len(t) and np.allclose(t3.geo_normals, [0, 0, 1])


def test_degenerate_uv_triangles_are_skipped():
    uv = SQUARE_UV + [[0.5, 0.5], [0.5, 0.5]]
    tri = [[0, 1, 2], [4, 5, 4], [0, 2, 3], [0, 4, 2]]   # #1 zero-size, #3 collinear
    t = rasterize(make_instance(uv, tri), 8, 8, 2)
    ref = rasterize(make_instance(SQUARE_UV, SQUARE_TRI), 8, 8, 2)
    assert set(np.unique(t.triangle)) == {0, 2}
    assert np.array_equal(t.pixel, ref.pixel)
    assert np.array_equal(t.positions, ref.positions)


def test_coverage_image_with_valid_mask_and_clipping():
    t = rasterize(make_instance(SQUARE_UV, SQUARE_TRI), 4, 4, 2)
    valid = np.ones(len(t), bool)
    valid[::4] = False                                   # drop sub-sample 0 of every texel
    assert np.allclose(coverage_image(t, valid), 0.75)
    assert np.allclose(coverage_image(t, ~valid), 0.25)


def test_uvs_outside_the_map_produce_nothing_and_partial_charts_clip():
    uv = [[1.2, 0.1], [1.8, 0.1], [1.5, 0.9]]
    assert len(rasterize(make_instance(uv, [[0, 1, 2]]), 8, 8, 2)) == 0
    uv = [[-0.5, -0.5], [1.5, -0.5], [1.5, 1.5], [-0.5, 1.5]]
    t = rasterize(make_instance(uv, SQUARE_TRI), 8, 8, 2)
    assert len(t) == 8 * 8 * 4 and np.allclose(coverage_image(t), 1.0)


def test_bad_input_raises_bake_error():
    good = make_instance(SQUARE_UV, SQUARE_TRI)
    bad_uv = make_instance([[0, 0], [1, np.nan], [1, 1], [0, 1]], SQUARE_TRI)
    with pytest.raises(BakeError, match="NaN"):
        rasterize(bad_uv, 4, 4)
    with pytest.raises(BakeError, match="inst"):
        rasterize(make_instance(SQUARE_UV, [[0, 1, 7]]), 4, 4)
    with pytest.raises(BakeError):
        rasterize(good, 0, 4)
    with pytest.raises(BakeError):
        rasterize(good, 4, 4, samples=17)
    with pytest.raises(BakeError, match="within"):
        rasterize(make_instance([[0, 0], [1e6, 0], [0, 1]], [[0, 1, 2]]), 4096, 4096, 16)
    with pytest.raises(ValueError):
        rasterize(good, 4, 4, rows=(3, 9))


def test_normal_fallbacks_for_degenerate_world_triangles_and_cancelling_normals():
    uv = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    # collinear world triangle: no face normal -> the geometric normal is the shading normal
    flat = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    t = rasterize(make_instance(uv, [[0, 1, 2]], positions=flat,
                                normals=np.tile([0.0, 1.0, 0.0], (3, 1))), 4, 4, 1)
    assert len(t) > 0 and np.allclose(t.geo_normals, [0, 1, 0])
    # vertex normals cancelling at the sample: the shading normal falls back to the face normal.
    # UV (0,0), (0.5,0), (0,1) on a 2 x 8 map: texel (0, 0) centre (0.25, 0.0625) has
    # barycentrics (0.4375, 0.5, 0.0625), so n = 0.4375 z - 0.5 z + 0.0625 z = 0.
    inst = make_instance([[0.0, 0.0], [0.5, 0.0], [0.0, 1.0]], [[0, 1, 2]],
                         positions=[[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                         normals=[[0, 0, 1], [0, 0, -1], [0, 0, 1]])
    t = rasterize(inst, 2, 8, 1)
    first = t.pixel == 0
    assert first.sum() == 1 and t.weight[first][0] == 1.0
    assert np.array_equal(t.normals[first], [[0, 0, 1]])
    assert np.allclose(np.linalg.norm(t.normals, axis=1), 1.0)
    assert np.all(np.isfinite(t.normals))

"""UV rasterisation: analytic positions, coverage conservation, tie rule, overlaps, tiling."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ies_bake.errors import BakeError
from ies_bake.raster import Texels, rasterize
from raster_helpers import coverage_image, row_tiles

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


# ---- internal paths: exact float64 / int64 spans, spatial order, bands and chunks ----

def _bits(a):
    a = np.ascontiguousarray(a)
    return a.dtype.str, a.shape, a.tobytes()


def _assert_same_raster(a, b, fields=FIELDS):
    assert a.overlap_samples == b.overlap_samples
    for f in fields:
        assert _bits(getattr(a, f)) == _bits(getattr(b, f)), f


def _ragged_mesh(seed):
    """Two jittered grid charts (one mirrored, boundaries jittered too), a big triangle pair and a
    sliver, all disjoint: many shared edges, conservative texels and triangle sizes."""
    rng = np.random.default_rng(seed)
    uvs, tris = [], []

    def add(uv, tri):
        tris.append(np.asarray(tri) + sum(len(u) for u in uvs))
        uvs.append(np.asarray(uv, np.float64))
    n = 9
    g = np.linspace(0.0, 1.0, n + 1)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)).ravel()
    quads = np.concatenate([np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]])
    for origin, flip in (([0.03, 0.04], False), ([0.03, 0.52], True)):
        uv = origin + 0.42 * (grid + rng.uniform(-0.3, 0.3, grid.shape) / n)
        add(uv, quads[:, ::-1] if flip else quads)
    add([[0.55, 0.05], [0.97, 0.08], [0.93, 0.61], [0.52, 0.58]], [[0, 1, 2], [0, 2, 3]])
    add([[0.56, 0.70], [0.96, 0.73], [0.60, 0.715]], [[0, 1, 2]])
    uv = np.concatenate(uvs)
    pos = np.c_[uv, np.sin(3.0 * uv[:, 0]) * np.cos(2.0 * uv[:, 1])]
    nrm = rng.normal(size=(len(uv), 3))
    return make_instance(uv, np.concatenate(tris), positions=pos, normals=nrm)


def test_float64_and_int64_edge_paths_agree(monkeypatch):
    # Spans and barycentrics run in float64 when every edge-function term is an integer below
    # 2^52 and in int64 otherwise; both are exact, so the rasters must agree bit for bit.
    from ies_bake import raster
    inst = _ragged_mesh(1)
    uv = np.vstack([inst.uvs, [[0.1, 0.1], [0.5, 0.15], [0.2, 0.45]]])      # + an overlapping chart
    tri = np.vstack([inst.triangles, [[len(uv) - 3, len(uv) - 2, len(uv) - 1]]])
    inst = make_instance(uv, tri, positions=np.vstack([inst.positions, np.zeros((3, 3))]),
                         normals=np.vstack([inst.normals, np.tile([0.0, 0.0, 1.0], (3, 1))]))
    for W, H, S in [(37, 29, 2), (16, 16, 1), (9, 13, 3)]:
        ref = raster.Rasterizer(inst, W, H, S)
        assert ref.prep.float_edges
        a = ref.rows(0, H)
        assert a.overlap_samples > 0 and np.any(a.weight < 1.0 / (S * S))
        with monkeypatch.context() as mp:
            _set_everywhere(mp, "EXACT_FLOAT", 0.0)
            r = raster.Rasterizer(inst, W, H, S)
            assert not r.prep.float_edges and r.prep.eaf is None
            _assert_same_raster(a, r.rows(0, H))


def test_triangle_order_changes_only_the_triangle_ids():
    # Triangles are processed in spatial order; without overlaps the raster depends on the set of
    # triangles only, so permuting the triangle list just relabels the triangle column.
    inst = _ragged_mesh(2)
    perm = np.random.default_rng(5).permutation(len(inst.triangles))
    shuffled = make_instance(inst.uvs, inst.triangles[perm], positions=inst.positions, normals=inst.normals)
    for W, H, S in [(41, 37, 2), (20, 23, 1)]:
        a, b = rasterize(inst, W, H, S), rasterize(shuffled, W, H, S)
        assert a.overlap_samples == 0 and np.any(a.weight < 1.0 / (S * S))
        _assert_same_raster(a, b, FIELDS[:-1])
        assert np.array_equal(perm[b.triangle], a.triangle)


def test_overlapping_soup_matches_an_exact_integer_inside_test():
    # Corners on the rasteriser's fixed-point grid (2^-8 sub-sample spacing) make its snapping
    # exact, so the inside test can be redone here with integer edge functions: every point sample
    # must belong to the lowest-index triangle containing its point, overlap_samples must count
    # the points inside two or more. Soups with a point exactly on an edge are redrawn (the tie
    # rule is tested elsewhere).
    W, H, S = 23, 19, 2
    sx, sy = W * S * 256, H * S * 256
    ix, iy = np.meshgrid(np.arange(W * S), np.arange(H * S))
    px, py = (256 * ix + 128).ravel(), (256 * iy + 128).ravel()       # fixed-point sample points
    rng = np.random.default_rng(11)
    while True:
        m = 30
        centre = rng.integers(0, [sx, sy], (m, 1, 2))
        corners = centre + rng.integers(-4000, 4000, (m, 3, 2))
        P = corners.astype(np.int64)
        e = [(P[:, (k + 1) % 3, None, 0] - P[:, k, None, 0]) * (py - P[:, k, None, 1])
             - (P[:, (k + 1) % 3, None, 1] - P[:, k, None, 1]) * (px - P[:, k, None, 0]) for k in range(3)]
        E = np.stack(e)                                                    # (3, m, points)
        d1, d2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
        area = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        if np.any(area == 0):
            continue
        E = E * np.sign(area)[None, :, None]                               # positive inside
        if np.any((E.min(axis=0) == 0)):
            continue
        break
    inside = E.min(axis=0) > 0                                             # (m, points)
    uv = (corners / [sx, sy]).reshape(-1, 2)
    inst = make_instance(uv, np.arange(3 * m).reshape(m, 3))
    assert np.array_equal(np.rint(inst.uvs.astype(np.float64) * [sx, sy]).astype(np.int64),
                          corners.reshape(-1, 2))                          # snapping is exact
    t = rasterize(inst, W, H, S)
    covered = inside.any(axis=0)
    assert t.overlap_samples == int((inside.sum(axis=0) >= 2).sum()) > 0
    texel = (iy.ravel() // S) * W + ix.ravel() // S
    point_texels = np.unique(texel[covered])
    is_point = np.isin(t.pixel, point_texels)             # conservative texels hold no point
    assert is_point.sum() == covered.sum()
    u, v = t.positions[is_point, 0].astype(np.float64), t.positions[is_point, 1].astype(np.float64)
    k = np.floor(v * H * S).astype(int) * (W * S) + np.floor(u * W * S).astype(int)
    winner = np.argmax(inside, axis=0)                     # lowest index containing each point
    assert np.array_equal(np.sort(k), np.flatnonzero(covered))
    assert np.array_equal(t.triangle[is_point], winner[k])


def _set_everywhere(mp, name, value):
    """Patch a raster constant in every raster module that holds it (each imports its own copy)."""
    from ies_bake.raster import conservative, setup, spans
    found = False
    for mod in (setup, spans, conservative):
        if hasattr(mod, name):
            mp.setattr(mod, name, value)
            found = True
    assert found, name


def test_bands_chunks_and_output_path_do_not_change_results(monkeypatch):
    # Band height, span / clip / preparation chunk sizes, the cached per-band maps and the
    # concatenating output path are internal: forcing them all small gives the same raster.
    from ies_bake import raster
    inst = _ragged_mesh(3)
    uv = np.vstack([inst.uvs, [[0.6, 0.1], [0.9, 0.3], [0.65, 0.5]]])      # overlaps the big pair
    tri = np.vstack([inst.triangles, [[len(uv) - 3, len(uv) - 2, len(uv) - 1]]])
    inst = make_instance(uv, tri)
    W, H, S = 31, 27, 2
    ref = rasterize(inst, W, H, S)
    assert ref.overlap_samples > 0
    with monkeypatch.context() as mp:
        for name, value in [("BAND_POINTS", 1), ("CHUNK", 7), ("CLIP_CHUNK", 3), ("PREP_CHUNK", 5),
                            ("PREALLOC_MAX", 0)]:
            _set_everywhere(mp, name, value)
        _assert_same_raster(ref, rasterize(inst, W, H, S))
    # one Rasterizer serving tiles (one band each) in any order: its per-band lookup maps are
    # built for the first band and extended or reused as a prefix by the others
    r = raster.Rasterizer(inst, W, H, S)
    tiles = [(20, 27), (0, 1), (1, 20)]
    parts = {rows: r.rows(*rows) for rows in tiles}
    ordered = [parts[rows] for rows in sorted(tiles)]
    for f in FIELDS:
        assert _bits(getattr(ref, f)) == _bits(np.concatenate([getattr(p, f) for p in ordered])), f
    assert sum(p.overlap_samples for p in ordered) == ref.overlap_samples

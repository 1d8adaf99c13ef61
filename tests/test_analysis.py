"""Calculation grids and area-weighted statistics against closed forms.

Grid values: E = I(theta) cos(theta) / d^2 at every point, computed here; area-weighted means:
the integral of I h / d^3 over the floor by an independent fine quadrature; never an earlier bake.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from bake_helpers import DOWN_FRAME, instance, light, scene, unit_uv_quad
from ies_bake import BakeSettings, bake
from ies_bake.analysis.grids import read_grids, work_plane
from ies_bake.analysis.isolux import contour_segments
from ies_bake.analysis.stats import illuminance
from ies_bake.errors import BakeError
from ies_bake.photometry import isotropic_profile, make_profile
from ies_bake.scene import Instance
from ies_bake.scene.shapes import box

FLOOR = ((-2.0, 0.0, 2.0), (4.0, 0.0, 0.0), (0.0, 0.0, -4.0))  # y = 0, facing +Y, 4 m x 4 m


def _floor(name="floor"):
    return instance(unit_uv_quad(name, *FLOOR), name=name)


def _settings(**kw):
    base = dict(resolution=16, samples=1, padding=0, device="auto", previews=False, viewer=False)
    base.update(kw)
    return BakeSettings(**base)


def _expect(points, normal, lpos, intensity):
    """Closed form E = I(theta) max(0, n . l) / d^2 at (n, 3) points; ``intensity``(cos gamma)."""
    d = np.asarray(lpos, np.float64) - points
    r = np.linalg.norm(d, axis=-1)
    cos_n = np.maximum(0.0, (d @ np.asarray(normal, np.float64)) / r)
    cos_gamma = (points[..., 1] * 0 + lpos[1] - points[..., 1]) / r      # aim straight down (-Y)
    return intensity(cos_gamma) * cos_n / r**2


def test_work_plane_isotropic_over_open_plane_matches_closed_form():
    I, lpos = 320.0, np.array([0.3, 1.7, -0.4])
    res = bake(scene([_floor()], [light(isotropic_profile(I), lpos)]), _settings(work_plane=0.0, grid_spacing=0.25))
    (g,) = res.grids
    s = g.spec
    # inset 0.5 m from the 4 m floor: 3 m at 0.25 m gives 13 x 13 points from (-1.5, 0, -1.5)
    assert (s.rows, s.cols) == (13, 13) and np.allclose(s.origin, (-1.5, 0.0, -1.5))
    assert np.allclose(g.points[0, 0], (-1.5, 0, -1.5)) and np.allclose(g.points[-1, -1], (1.5, 0, 1.5))
    expect = _expect(g.points, (0, 1, 0), lpos, lambda c: I + 0 * c)
    assert np.abs(g.lux / expect - 1).max() < 1e-3
    e = res.report["grids"][0]
    assert e["lux_avg"] == pytest.approx(expect.mean(), rel=1e-3)
    assert e["u0"] == pytest.approx(expect.min() / expect.mean(), rel=2e-3)
    assert e["ud"] == pytest.approx(expect.min() / expect.max(), rel=2e-3)


def test_cosine_power_profile_on_a_grid_matches_closed_form():
    # The kernels' octahedral profile grid errs most on the light's X = 0 plane (~0.75 n / R
    # there, 1e-5 elsewhere): R = 2048 keeps a cos^2 profile within 0.1 % everywhere.
    n, I0 = 2.0, 900.0
    v = np.linspace(0.0, 180.0, 721)
    cd = np.where(v <= 90, I0 * np.cos(np.radians(np.minimum(v, 90))) ** n, 0.0)
    prof = make_profile(v, np.array([0.0]), cd[None, :], photometric_type="C")
    lpos = np.array([0.0, 2.0, 0.0])
    res = bake(scene([_floor()], [light(prof, lpos, DOWN_FRAME)]),
               _settings(work_plane=0.0, grid_spacing=0.1, grid_border=0.3, profile_resolution=2048))
    (g,) = res.grids
    expect = _expect(g.points, (0, 1, 0), lpos, lambda c: I0 * c**n)
    assert np.abs(g.lux / expect - 1).max() < 1e-3


def test_grids_json_vertical_wall_grid_and_shadows(tmp_path):
    I, lpos = 500.0, np.array([0.0, 1.5, 0.0])
    spec = {"grids": [
        {"name": "wall", "origin": [1.5, 0.5, -1.0], "u": [0, 0, 1], "v": [0, 1, 0], "size": [2.0, 1.0],
         "spacing": 0.25, "normal": [-1, 0, 0]},
        {"name": "hidden", "origin": [-1.0, 0.0, -1.0], "u": [1, 0, 0], "v": [0, 0, 1], "cols": 3, "rows": 3,
         "spacing": 0.1, "normal": [0, 1, 0]},
    ]}
    path = tmp_path / "grids.json"
    path.write_text(json.dumps(spec))
    # a box over the "hidden" grid: its points are in shadow
    b = box("cover", (-0.9, 0.55, -0.9), (0.8, 0.1, 0.8))
    cover = Instance("cover", 1, 0, np.eye(4), b.positions, b.normals, b.uv1, b.indices)
    res = bake(scene([_floor(), cover], [light(isotropic_profile(I), lpos)]), _settings(grids=str(path)))
    wall, hidden = res.grids
    assert (wall.spec.cols, wall.spec.rows) == (9, 5)
    expect = _expect(wall.points, (-1, 0, 0), lpos, lambda c: I + 0 * c)
    assert np.abs(wall.lux / expect - 1).max() < 1e-3
    assert np.all(hidden.lux == 0.0)
    unshadowed = bake(scene([_floor(), cover], [light(isotropic_profile(I), lpos)]),
                      _settings(grids=str(path), shadows=False, inside_rays=0)).grids[1]
    assert np.allclose(unshadowed.lux, _expect(hidden.points, (0, 1, 0), lpos, lambda c: I + 0 * c), rtol=1e-3)


def test_grid_lux_is_photopic_luminance_of_coloured_light():
    I, lpos, col = 200.0, np.array([0.0, 1.0, 0.0]), (1.0, 0.5, 0.25)
    res = bake(scene([_floor()], [light(isotropic_profile(I), lpos, color=col)]), _settings(work_plane=0.0))
    g = res.grids[0]
    white = _expect(g.points, (0, 1, 0), lpos, lambda c: I + 0 * c)
    y = 0.2126 * col[0] + 0.7152 * col[1] + 0.0722 * col[2]
    assert np.allclose(g.rgb[..., 1] / white, col[1], rtol=1e-3)
    assert np.allclose(g.lux / white, y, rtol=1e-3)
    assert np.allclose(illuminance(g.rgb), g.lux)


def _two_chart_floor(name="floor"):
    """The 4 x 4 m floor in two charts with different UV scales that do not fill their texels:
    x < 0 on UV [0.03, 0.47] x [0.05, 0.93], x > 0 on [0.52, 0.97] x [0.31, 0.62]."""
    P = np.array([[-2, 0, 2], [0, 0, 2], [0, 0, -2], [-2, 0, -2],
                  [0, 0, 2], [2, 0, 2], [2, 0, -2], [0, 0, -2]], np.float32)
    uv = np.array([[0.03, 0.93], [0.47, 0.93], [0.47, 0.05], [0.03, 0.05],
                   [0.52, 0.62], [0.97, 0.62], [0.97, 0.31], [0.52, 0.31]], np.float32)
    tri = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.int64)
    nrm = np.tile(np.float32([0, 1, 0]), (8, 1))
    return Instance(name, 0, 0, np.eye(4), P, nrm, uv, tri)


def _floor_mean(I, lpos, n=2000):
    """Mean of I h / d^3 over [-2, 2]^2 by the midpoint rule on n x n cells (independent of the bake)."""
    c = -2 + (np.arange(n) + 0.5) * 4 / n
    X, Z = np.meshgrid(c, c)
    h = lpos[1]
    d2 = (X - lpos[0]) ** 2 + (Z - lpos[2]) ** 2 + h * h
    return float((I * h / d2**1.5).mean())


@pytest.mark.parametrize("resolution, samples", [(13, 1), (13, 2), (24, 1), (50, 2), (96, 1)])
def test_area_weighted_mean_matches_the_integral_at_every_resolution(resolution, samples):
    I, lpos = 400.0, np.array([-0.9, 1.3, 0.6])
    res = bake(scene([_two_chart_floor()], [light(isotropic_profile(I), lpos)]),
               _settings(resolution=resolution, samples=samples, inside_rays=0))
    st = res.instance("floor").stats
    exact = _floor_mean(I, lpos)
    assert st["area_m2"] == pytest.approx(16.0, rel=1e-6)     # exact clipping (float32 UVs)
    assert st["lux_avg"] == pytest.approx(exact, rel=5e-3)
    assert st["u0"] == pytest.approx(st["lux_min"] / st["lux_avg"])
    # the plain texel mean is biased towards the densely mapped left half (nearer the light)
    assert st["lux_mean"] > exact * 1.05


def test_work_plane_and_grids_json_errors(tmp_path):
    bad = {
        '{"grids": [{"name": "a b", "origin": [0,0,0], "u": [1,0,0], "v": [0,0,1], "cols": 2, "rows": 2}]}':
            "/grids/0/name",
        '{"grids": [{"name": "a", "origin": [0,0,0], "u": [1,0,0], "v": [0,0,1], "cols": 2, "rows": 2}]}':
            "/grids/0/normal",
        '{"grids": [{"name": "a", "origin": [0,0], "u": [1,0,0], "v": [0,0,1], "cols": 2, "rows": 2}]}':
            "/grids/0/origin",
        '{"grids": [{"name": "a", "origin": [0,0,0], "u": [1,0,0], "v": [1,0,1], "cols": 2, "rows": 2}]}':
            "/grids/0/v",
        '{"grids": [{"name": "a", "origin": [0,0,0], "u": [1,0,0], "v": [0,0,1], "size": [1, -1]}]}':
            "/grids/0/size/1",
        '{"grids": [{"name": "a", "origin": [0,0,0], "u": [1,0,0], "v": [0,0,1], "cols": 2}]}': "/grids/0/rows",
        '{"grids": [{"name": "a", "origin": [0,0,0], "u": [0,0,0], "v": [0,0,1], "cols": 2, "rows": 1}]}':
            "/grids/0/u",
        '{"grids": [{"name": "a", "origin": [0,0,0], "u": [1,0,0], "v": [0,0,1], "cols": 1, "rows": 1, "x": 1}]}':
            "/grids/0/x",
        '{"grids": {}}': "/grids",
        '{"grids": [': "line 1",
    }
    for k, (text, where) in enumerate(bad.items()):
        p = tmp_path / f"g{k}.json"
        p.write_text(text)
        with pytest.raises(BakeError) as e:
            read_grids(p, 0.25)
        assert e.value.path == str(p) and e.value.where == where, (text, str(e.value))
    with pytest.raises(BakeError, match="leaves no work plane"):
        work_plane(scene([_floor()], []), 0.8, 2.5, 0.25)
    for kw in ({"grid_spacing": 0.0}, {"grid_border": -1.0}, {"work_plane": float("nan")}):
        with pytest.raises(BakeError):
            BakeSettings(**kw)


def test_contour_segments_cross_at_the_level():
    y, x = np.mgrid[0:7, 0:9].astype(float)
    field = 3.0 * x + y            # planar: the contour 10 is the line 3x + y = 10
    segs = contour_segments(field, 10.0)
    assert segs
    for xa, ya, xb, yb in segs:
        assert 3 * xa + ya == pytest.approx(10.0) and 3 * xb + yb == pytest.approx(10.0)


def test_texel_areas_sum_to_the_world_area_of_a_tilted_irregular_mesh():
    rng = np.random.default_rng(7)
    from ies_bake.analysis.stats import texel_areas

    # a fan of triangles with random UVs inside the unit square and random world corners
    P = rng.normal(size=(30, 3)).astype(np.float32)
    uv = rng.uniform(0.02, 0.98, size=(30, 2)).astype(np.float32)
    tri = np.arange(30).reshape(10, 3)
    inst = Instance("m", 0, 0, np.eye(4), P, P, uv, tri)
    p = P.astype(np.float64)[tri]
    world = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    for W, H in ((7, 5), (33, 64)):
        a = texel_areas(inst, W, H)
        assert a.shape == (H, W) and a.min() >= 0
        assert a.sum() == pytest.approx(world, rel=1e-9)


def test_grids_over_an_open_floor_get_no_bounced_light():
    # nothing above an open floor: every upward gather ray misses, so with bounces the grid's
    # indirect is exactly zero and its total equals the direct-only grid bit for bit
    I, lpos = 200.0, np.array([0.0, 1.2, 0.0])
    sc = scene([_floor()], [light(isotropic_profile(I), lpos)])
    direct = bake(sc, _settings(work_plane=0.0, grid_spacing=0.5))
    bounced = bake(sc, _settings(work_plane=0.0, grid_spacing=0.5, bounces=1, indirect_rays=16))
    g = bounced.grids[0]
    assert np.array_equal(direct.grids[0].rgb, g.rgb) and np.array_equal(g.direct, g.rgb)
    assert not g.indirect.any()
    entry = bounced.report["grids"][0]
    assert entry["light"] == "direct+indirect" and entry["lux_avg_indirect"] == 0.0
    assert direct.report["grids"][0]["light"] == "direct" and direct.grids[0].indirect is None
    assert not any("grids" in w for w in bounced.report["warnings"] + direct.report["warnings"])

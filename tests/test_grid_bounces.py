"""Bounced light at calculation-grid points (analysis.grids with --bounces) against a closed form
and against the lightmap texels' own indirect light at the same places.

Closed form (a furnace): inside a closed room whose every wall emits the radiance L_e and reflects
rho, bounce 1 brings every point pi L_e whatever its place and orientation (uniform radiance from
every direction), and each later bounce rho times the one before, so N bounces give
E = pi L_e (1 + rho + ... + rho^(N-1)) at any grid point."""
from __future__ import annotations

import json

import numpy as np
import pytest

from bake_helpers import instance, light, scene, unit_uv_quad
from ies_bake import BakeSettings, bake
from ies_bake.analysis.files import grid_csv
from ies_bake.analysis.stats import illuminance
from ies_bake.photometry import isotropic_profile
from ies_bake.scene import shapes

ROOM = (4.0, 3.0, 5.0)


def _walls():
    quads = shapes.box_quads((0, ROOM[1] / 2, 0), ROOM, inward=True)
    return [instance(unit_uv_quad(f"wall{i}", *q), node=i) for i, q in enumerate(quads)], quads


def _settings(**kw):
    base = dict(resolution=32, samples=1, previews=False, viewer=False, indirect_rays=64, padding=2)
    base.update(kw)
    return BakeSettings(**base)


def _grids_file(tmp_path, grids) -> str:
    path = tmp_path / "grids.json"
    path.write_text(json.dumps({"grids": grids}))
    return str(path)


@pytest.mark.parametrize("rho,bounces", [(0.5, 1), (0.6, 3)])
def test_grid_points_in_an_emissive_furnace_match_the_geometric_series(monkeypatch, tmp_path, rho, bounces):
    from ies_bake.scene import materials

    Le = 3.0                                   # nits from every wall

    def furnace(scene_, index, texels, *, default_albedo=0.5, albedo=None):
        k = len(texels)
        return np.full((k, 3), rho, np.float32), np.full((k, 3), Le, np.float32)

    monkeypatch.setattr(materials, "surface_maps", furnace)
    walls, _ = _walls()
    # a work plane (up), a wall-facing vertical grid and a tilted one: orientation does not matter
    tilt = (np.array([0.0, 1.0, 1.0]) / np.sqrt(2)).tolist()
    grids = _grids_file(tmp_path, [
        {"name": "vertical", "origin": [-1.5, 0.3, 0.0], "u": [1, 0, 0], "v": [0, 1, 0], "size": [3, 2.4],
         "spacing": 0.6, "normal": [0, 0, -1]},
        {"name": "tilted", "origin": [-1.0, 1.0, -1.0], "u": [1, 0, 0], "v": [0, 0, 1], "size": [2, 2],
         "spacing": 0.5, "normal": tilt}])
    res = bake(scene(walls, []), _settings(bounces=bounces, work_plane=0.8, grid_spacing=0.5, grids=grids))
    expect = np.pi * Le * sum(rho**k for k in range(bounces))
    assert [g.spec.name for g in res.grids] == ["work_plane", "vertical", "tilted"]
    for g, entry in zip(res.grids, res.report["grids"]):
        assert not g.direct.any()                              # no lights
        # uniform radiance: every ray brings the same value, only float32 rounding differs
        np.testing.assert_allclose(g.indirect, expect, rtol=2e-4)
        np.testing.assert_allclose(g.rgb, g.direct + g.indirect, rtol=0, atol=0)
        assert entry["light"] == "direct+indirect"
        assert entry["lux_avg"] == pytest.approx(expect, rel=2e-4)
        assert entry["lux_avg_indirect"] == pytest.approx(expect, rel=2e-4) and entry["lux_avg_direct"] == 0.0
        assert entry["indirect_error_rms_rel"] < 1e-4


def test_a_grid_on_floor_texels_matches_their_indirect_within_the_error_estimate(tmp_path):
    """A grid laid exactly on the floor lightmap's texel centres, facing up: each point's
    indirect is gathered at the same place as the texel's (by other rays), so the two agree
    within the gathers' standard errors."""
    walls, quads = _walls()
    floor = next(i for i, inst in enumerate(walls) if inst.normals[0, 1] > 0.5)
    o, eu, ev = (np.asarray(a, np.float64) for a in quads[floor])
    W = H = 32
    su, sv = np.linalg.norm(eu) / W, np.linalg.norm(ev) / H
    origin = o + 0.5 / W * eu + (1 - 0.5 / H) * ev             # texel (0, 0)'s centre (unit_uv_quad)
    grids = _grids_file(tmp_path, [{"name": "floor", "origin": origin.tolist(), "u": (eu / np.linalg.norm(eu)).tolist(),
                                    "v": (-ev / np.linalg.norm(ev)).tolist(), "cols": W, "rows": H,
                                    "spacing": [su, sv], "normal": [0, 1, 0]}])
    sc = scene(walls, [light(isotropic_profile(100.0), (0.7, 1.9, -0.4))])
    res = bake(sc, _settings(bounces=2, albedo=0.6, resolution=W, indirect_rays=256, grids=grids))
    g, r = res.grids[0], res.instances[floor]
    texel = illuminance(r.layers["indirect"])
    point = illuminance(g.indirect)
    assert texel.shape == point.shape == (H, W) and texel.min() > 0
    # the same place: the grid's direct light equals the texel's exactly computed direct light
    np.testing.assert_allclose(illuminance(g.direct), illuminance(r.layers["direct"]), rtol=2e-3)
    # each gathered estimate carries a relative standard error of about its rms figure; the
    # texels' indirect is in addition interpolated from coarser gather points
    sigma = np.hypot(res.report["grids"][0]["indirect_error_rms_rel"], r.stats["indirect_error_rms_rel"])
    rel = point / texel - 1
    assert np.sqrt(np.mean(rel**2)) < 2 * sigma
    assert abs(point.mean() / texel.mean() - 1) < sigma
    # the CSV keeps the direct and bounced parts beside the total
    lines = grid_csv(g).decode().splitlines()
    assert lines[0] == "x,y,z,lux,lux_direct,lux_indirect" and len(lines) == W * H + 1
    x, y, z, lux, d, i = map(float, lines[1].split(","))
    assert lux == g.lux[0, 0] and d + i == pytest.approx(lux, rel=1e-6) and i == point[0, 0]

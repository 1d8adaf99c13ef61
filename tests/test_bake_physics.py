"""The bake against closed forms and conservation laws.

Each test would fail if a frame, a unit, a cosine, an inverse square, a shadow or the averaging were
wrong: the expected values are computed here from first principles, never from an earlier bake.
"""
from __future__ import annotations

import numpy as np
import pytest

from bake_helpers import DOWN_FRAME, instance, light, scene, texel_centres, unit_uv_quad
from ies_bake import BakeSettings, bake
from ies_bake.photometry import isotropic_profile, make_profile
from ies_bake.scene.shapes import box

FLOOR = ((-2.0, 0.0, 2.0), (4.0, 0.0, 0.0), (0.0, 0.0, -4.0))  # y = 0, facing +Y, 4 m x 4 m


def _floor(name="floor"):
    return instance(unit_uv_quad(name, *FLOOR), name=name)


def _settings(**kw):
    base = dict(resolution=64, samples=1, padding=0, device="auto", previews=False)
    base.update(kw)
    return BakeSettings(**base)


def test_isotropic_floor_texel_centres_match_closed_form():
    I, h = 250.0, 1.5
    res = bake(scene([_floor()], [light(isotropic_profile(I), (0.3, h, -0.2))]), _settings())
    lm = res.instance("floor")
    c = texel_centres(*FLOOR, 64, 64)
    r2 = (c[..., 0] - 0.3) ** 2 + (c[..., 2] + 0.2) ** 2 + h**2
    expect = I * h / r2**1.5
    assert np.all(lm.coverage == 1.0)
    got = lm.irradiance
    assert np.allclose(got[..., 0], got[..., 1]) and np.allclose(got[..., 0], got[..., 2])
    rel = np.abs(got[..., 0] - expect) / expect
    assert rel.max() < 1e-3, rel.max()


def _rect_solid_angle_integral(x0, x1, z0, z1, h):
    """Closed form of the integral of h / (h^2 + x^2 + z^2)^(3/2) over [x0,x1] x [z0,z1]."""
    F = lambda x, z: np.arctan(x * z / (h * np.sqrt(h * h + x * x + z * z)))
    return F(x1, z1) - F(x0, z1) - F(x1, z0) + F(x0, z0)


def test_supersampled_texels_equal_texel_area_average():
    I, h = 250.0, 1.2
    res = bake(scene([_floor()], [light(isotropic_profile(I), (0.0, h, 0.0))]), _settings(resolution=32, samples=4))
    got = res.instance("floor").irradiance[..., 0]
    W = 32
    edges = np.linspace(-2, 2, W + 1)
    # texel column c covers x in [edges[c], edges[c+1]]; row r covers z from +2 downwards (v down)
    x0, x1 = edges[:-1][None, :], edges[1:][None, :]
    z1, z0 = (2 - 4 * np.arange(W) / W)[:, None], (2 - 4 * (np.arange(W) + 1) / W)[:, None]
    area = (x1 - x0) * (z1 - z0)
    expect = I * _rect_solid_angle_integral(x0, x1, z0, z1, h) / area
    rel = np.abs(got - expect) / expect
    assert rel.max() < 1e-3, rel.max()


def test_inverse_square_and_cosine_laws():
    I = 100.0
    # a small patch facing +Y at the origin, light at distance r along a direction at angle theta
    patch = instance(unit_uv_quad("patch", (-0.01, 0, 0.01), (0.02, 0, 0), (0, 0, -0.02)), name="patch")
    values = {}
    for r in (1.0, 2.0, 4.0):
        for theta in (0.0, 30.0, 60.0):
            t = np.radians(theta)
            pos = (r * np.sin(t), r * np.cos(t), 0.0)
            res = bake(scene([patch], [light(isotropic_profile(I), pos)]), _settings(resolution=4))
            values[r, theta] = float(res.instance("patch").irradiance[..., 0].mean())
    for (r, theta), e in values.items():
        assert e == pytest.approx(I * np.cos(np.radians(theta)) / r**2, rel=2e-3)
    assert values[2.0, 0.0] / values[1.0, 0.0] == pytest.approx(0.25, rel=1e-3)


def test_surface_facing_away_gets_zero():
    back = unit_uv_quad("back", (-2, 0, -2), (4, 0, 0), (0, 0, 4))  # normal -Y
    res = bake(scene([instance(back, name="back")], [light(isotropic_profile(500), (0, 1.0, 0))]), _settings())
    assert np.all(res.instance("back").irradiance == 0.0)
    assert res.report["pairs_culled"] == res.report["pairs"] and res.report["rays"] == 0


def test_light_behind_wall_gives_zero_beyond_it():
    # wall at x = 0.5 from the floor to 3 m; light at x = -1: floor beyond x > 0.5 gets a shadow
    wall_a = unit_uv_quad("wall_a", (0.5, 0, 2.5), (0, 0, -5), (0, 3, 0))
    wall_b = unit_uv_quad("wall_b", (0.5, 0, -2.5), (0, 0, 5), (0, 3, 0))
    h = 1.0
    res = bake(scene([_floor(), instance(wall_a), instance(wall_b)],
                     [light(isotropic_profile(300), (-1.0, h, 0.0))]), _settings())
    got = res.instance("floor").irradiance[..., 0]
    c = texel_centres(*FLOOR, 64, 64)
    beyond = c[..., 0] > 0.5 + 4 / 64
    before = c[..., 0] < 0.5 - 4 / 64
    assert np.all(got[beyond] == 0.0)
    r2 = (c[..., 0] + 1.0) ** 2 + c[..., 2] ** 2 + h * h
    expect = 300 * h / r2**1.5
    assert np.allclose(got[before], expect[before], rtol=1e-3)


def test_closed_box_receives_total_flux():
    """Energy: inside faces of a box around the light receive the profile's flux (0.5 %)."""
    v = np.linspace(0, 180, 37)
    h = np.linspace(0, 360, 25)
    V, H = np.meshgrid(np.radians(v), np.radians(h))
    cd = 400 * (1.2 + np.cos(V)) * (1 + 0.4 * np.cos(H)) * (1 + 0.2 * np.sin(2 * H))
    prof = make_profile(v, h, cd, photometric_type="C")
    s = 1.0  # half side
    faces = [  # inward-facing unit-UV quads of the cube [-s, s]^3
        ("ymin", (-s, -s, s), (2 * s, 0, 0), (0, 0, -2 * s)),
        ("ymax", (-s, s, -s), (2 * s, 0, 0), (0, 0, 2 * s)),
        ("zmin", (-s, -s, -s), (2 * s, 0, 0), (0, 2 * s, 0)),
        ("zmax", (s, -s, s), (-2 * s, 0, 0), (0, 2 * s, 0)),
        ("xmin", (-s, -s, s), (0, 0, -2 * s), (0, 2 * s, 0)),
        ("xmax", (s, -s, -s), (0, 0, 2 * s), (0, 2 * s, 0)),
    ]
    insts = [instance(unit_uv_quad(n, *q), name=n) for n, *q in faces]
    for i in insts:  # inward normals point at the centre
        assert np.dot(i.normals[0], -i.positions.mean(0)) > 0
    rot = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    res = bake(scene(insts, [light(prof, (0.1, -0.05, 0.2), rot, multiplier=1.5)]),
               _settings(resolution=48, samples=2))
    texel_area = (2 * s) ** 2 / 48**2
    received = sum(float(r.irradiance[..., 0].sum()) * texel_area for r in res.instances)
    assert received == pytest.approx(1.5 * prof.total_flux(), rel=5e-3)


def _segment_hits_box(p, q, lo, hi):
    """(n,) bool: does the segment p -> q (n, 3) pass through the axis-aligned box [lo, hi]?"""
    d = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lo - p) / d
        t1 = (hi - p) / d
    tmin = np.nanmax(np.minimum(t0, t1), axis=1)
    tmax = np.nanmin(np.maximum(t0, t1), axis=1)
    return (tmax >= np.maximum(tmin, 0)) & (tmin <= 1)


def test_box_shadow_matches_geometric_projection():
    lo, hi = np.array([-0.4, 0.5, -0.3]), np.array([0.3, 0.9, 0.5])
    b = box("blocker", (lo + hi) / 2, hi - lo)
    lpos = np.array([0.4, 2.2, 0.3])
    res = bake(scene([_floor(), instance(b, name="blocker")], [light(isotropic_profile(300), lpos)]),
               _settings(resolution=96))
    got_shadow = res.instance("floor").irradiance[..., 0] == 0.0
    c = texel_centres(*FLOOR, 96, 96).reshape(-1, 3)
    expect = _segment_hits_box(c, np.repeat(lpos[None], c.shape[0], 0), lo, hi).reshape(96, 96)
    assert expect.sum() > 100
    wrong = got_shadow != expect
    # any disagreement must sit within one texel of the analytic shadow boundary
    pad = np.pad(expect, 1, mode="edge")
    neigh_differs = np.zeros_like(expect)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            neigh_differs |= pad[1 + dy:97 + dy, 1 + dx:97 + dx] != expect
    assert np.all(neigh_differs[wrong]), int(wrong.sum())
    assert wrong.sum() <= 0.1 * expect.sum()


def _asymmetric_profile():
    v = np.linspace(0, 180, 19)
    h = np.linspace(0, 360, 37)
    V, H = np.meshgrid(np.radians(v), np.radians(h))
    return make_profile(v, h, 300 * (1.1 + np.cos(V)) * (1 + 0.8 * np.cos(H - 0.7)) ** 2, photometric_type="C")


def test_rotating_light_and_scene_together_changes_nothing():
    prof = _asymmetric_profile()
    blocker = box("blocker", (0.3, 0.6, -0.2), (0.5, 0.3, 0.4))
    frame = DOWN_FRAME @ np.array([[np.cos(0.4), -np.sin(0.4), 0], [np.sin(0.4), np.cos(0.4), 0], [0, 0, 1]])
    base = bake(scene([_floor(), instance(blocker, name="blocker")], [light(prof, (0.1, 1.8, 0.2), frame)]),
                _settings(resolution=48))
    rot = np.linalg.qr(np.random.default_rng(7).normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    off = np.array([3.0, -1.0, 2.0])
    moved = bake(scene([instance(unit_uv_quad("floor", *FLOOR), name="floor", rotation=rot, offset=off),
                        instance(blocker, name="blocker", rotation=rot, offset=off)],
                       [light(prof, rot @ [0.1, 1.8, 0.2] + off, rot @ frame)]), _settings(resolution=48))
    for name in ("floor", "blocker"):
        a, b = base.instance(name).irradiance, moved.instance(name).irradiance
        assert np.abs(a - b).max() <= 2e-3 * a.max()
    assert a.max() > 0


def test_one_quadrant_profile_lights_the_documented_floor_quadrant():
    """Type C light aimed down with H0 -> world -Z and H90 -> world -X (DOWN_FRAME): candela only
    for H in [0, 90] must light only the floor quadrant x < 0, z < 0."""
    v = np.linspace(0, 90, 19)
    h = np.linspace(0, 360, 73)
    cd = np.where((h[:, None] > 0) & (h[:, None] < 90), 500.0, 0.0) * np.ones_like(v)[None, :]
    cd[:, 0] = 0.0
    prof = make_profile(v, h, cd, photometric_type="C")
    res = bake(scene([_floor()], [light(prof, (0.0, 1.0, 0.0), DOWN_FRAME)]), _settings(resolution=64))
    e = res.instance("floor").irradiance[..., 0]
    c = texel_centres(*FLOOR, 64, 64)
    x, z = c[..., 0], c[..., 2]
    margin = 0.12  # blur of the bilinear profile interpolation at the quadrant's edges, metres
    outside = (x > margin) | (z > margin)
    assert np.all(e[outside] == 0.0)
    # well inside the sector (10..80 deg from its edges, in azimuth) the profile is a flat 500 cd
    azimuth = np.degrees(np.arctan2(-x, -z))  # 0 along world -Z (H0), 90 along world -X (H90)
    # (and V > 8.5 deg: the V0 row is 0 for every H, since nadir is one direction)
    inside = (azimuth > 10) & (azimuth < 80) & (np.hypot(x, z) > 0.15) & (np.hypot(x, z) < 1.5)
    r = np.sqrt(x**2 + z**2 + 1.0)
    assert inside.sum() > 300
    assert np.allclose(e[inside], 500.0 / r[inside] ** 3, rtol=2e-2)


def test_multiplier_and_colour_scale_per_channel():
    prof = isotropic_profile(200)
    a = bake(scene([_floor()], [light(prof, (0, 1, 0))]), _settings(resolution=16)).instance("floor").irradiance
    b = bake(scene([_floor()], [light(prof, (0, 1, 0), multiplier=2.0, color=(1.0, 0.5, 0.25))]),
             _settings(resolution=16)).instance("floor").irradiance
    assert np.allclose(b, a * np.array([2.0, 1.0, 0.5]), rtol=1e-6)


def test_dark_light_is_culled_before_anything_runs():
    prof = isotropic_profile(200)
    res = bake(scene([_floor()], [light(prof, (0, 1, 0), multiplier=0.0), light(prof, (0, 1, 0), color=(0, 0, 0))]),
               _settings(resolution=16))
    assert np.all(res.instance("floor").irradiance == 0)
    assert res.report["lights_culled"] == 2 and res.report["pairs"] == 0


def _random_scene(seed):
    rng = np.random.default_rng(seed)
    prof = _asymmetric_profile()
    blockers = [instance(box(f"b{i}", rng.uniform(-1.5, 1.5, 3) * [1, 0, 1] + [0, rng.uniform(0.3, 1.2), 0],
                             rng.uniform(0.2, 0.6, 3)), name=f"b{i}") for i in range(3)]
    lights = [light(prof, rng.uniform(-1.5, 1.5, 3) * [1, 0, 1] + [0, 2.0, 0], DOWN_FRAME,
                    multiplier=float(rng.uniform(0.5, 2)), color=rng.uniform(0.2, 1, 3), name=f"l{i}")
              for i in range(4)]
    return scene([_floor()] + blockers, lights)


def test_opencl_bake_equals_numpy_reference_bake():
    sc = _random_scene(1)
    a = bake(sc, _settings(resolution=40, samples=2))
    b = bake(sc, _settings(resolution=40, samples=2, device="numpy"))
    for ra, rb in zip(a.instances, b.instances):
        assert np.array_equal(ra.coverage, rb.coverage)
        scale = max(float(rb.irradiance.max()), 1e-6)
        # shadow rays in float32 from either twin may flip a grazing ray: allow a handful of texels
        close = np.abs(ra.irradiance - rb.irradiance) <= 2e-4 * scale
        assert close.mean() > 0.995


def test_bakes_are_bit_identical_and_independent_of_tile_size():
    sc = _random_scene(2)
    a = bake(sc, _settings(resolution=48, samples=2, tile_size=65536))
    b = bake(sc, _settings(resolution=48, samples=2, tile_size=65536))
    c = bake(sc, _settings(resolution=48, samples=2, tile_size=300))
    assert c.report["tiles"] > a.report["tiles"]
    for ra, rb, rc in zip(a.instances, b.instances, c.instances):
        assert np.array_equal(ra.irradiance, rb.irradiance)
        assert np.array_equal(ra.irradiance, rc.irradiance)
        assert np.array_equal(ra.coverage, rc.coverage)

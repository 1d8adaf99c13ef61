"""Bounced light against closed forms and invariants (never against earlier output).

Every physics test sets one uniform albedo through ``BakeSettings(albedo=...)``, so it holds with
any materials module."""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake import BakeSettings, bake
from ies_bake.photometry import isotropic_profile
from ies_bake.scene import shapes

from bake_helpers import instance, light, scene, unit_uv_quad

I0 = 100.0          # candela


def _sphere(R=1.0, n=8):
    """A closed cube-sphere of radius R facing inward: six box faces of n x n cells projected onto
    the sphere, each its own UV chart."""
    m = shapes.quads("sphere", shapes.box_quads((0, 0, 0), (2, 2, 2), inward=True), gutter=0.25,
                     subdivisions=[(n, n)] * 6)
    p = m.positions.astype(np.float64)
    p = R * p / np.linalg.norm(p, axis=1)[:, None]
    nrm = -p / np.linalg.norm(p, axis=1)[:, None]
    return shapes.MeshData("sphere", p.astype(np.float32), nrm.astype(np.float32), m.uv0, m.uv1, m.indices)


def _tri_means(inst, img):
    """Area-weighted mean of a lightmap over the surface, sampled at every triangle's centroid UV
    (bilinear), and the surface area: an estimate independent of the baker's own bookkeeping."""
    p = inst.positions.astype(np.float64)[inst.triangles]
    a = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    uv = inst.uvs.astype(np.float64)[inst.triangles].mean(axis=1)
    H, W = img.shape[:2]
    x = np.clip(uv[:, 0] * W - 0.5, 0, W - 1)
    y = np.clip(uv[:, 1] * H - 0.5, 0, H - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    v = ((1 - fx) * (1 - fy) * img[y0, x0] + fx * (1 - fy) * img[y0, x1] + (1 - fx) * fy * img[y1, x0]
         + fx * fy * img[y1, x1]).mean(axis=1)
    return float((v * a).sum() / a.sum()), float(a.sum())


def _settings(**kw):
    base = dict(resolution=64, samples=1, previews=False, indirect_rays=128, padding=2)
    base.update(kw)
    return BakeSettings(**base)


@pytest.mark.parametrize("rho,bounces", [(0.5, 3), (0.8, 2)])
def test_closed_sphere_matches_geometric_series(rho, bounces):
    inst = instance(_sphere(1.0, 8))
    sc = scene([inst], [light(isotropic_profile(I0), (0, 0, 0))])
    res = bake(sc, _settings(bounces=bounces, albedo=rho, resolution=96))
    r = res.instance("sphere")
    mean_total, area = _tri_means(inst, r.irradiance)
    flux = 4 * np.pi * I0
    # tessellated sphere: every bounce re-emits rho^k of the flux onto the same area A, so the
    # area mean of E_k is rho^k flux / A (A -> 4 pi R^2 recovers I / R^2 rho^k)
    expect = flux / area * sum(rho**k for k in range(bounces + 1))
    assert mean_total == pytest.approx(expect, rel=0.01)
    # indirect light in a sphere is uniform: every covered texel within 3 %
    ind = r.layers["indirect"].mean(axis=2)[r.coverage > 0]
    expect_ind = flux / area * sum(rho**k for k in range(1, bounces + 1))
    assert np.abs(ind / expect_ind - 1).max() < 0.03
    assert [b["bounce"] for b in res.report["bounces"]] == list(range(1, bounces + 1))
    for k, b in enumerate(res.report["bounces"], start=1):   # energy added by bounce k: rho^k flux
        assert b["energy_lm"] == pytest.approx(flux * rho**k, rel=0.02)


ROOM = (4.0, 3.0, 5.0)


def _room(with_box=False):
    """A closed box room of unit-UV quads (one instance, one [0, 1]^2 lightmap per wall)."""
    X, Y, Z = ROOM
    quads = shapes.box_quads((0, Y / 2, 0), ROOM, inward=True)
    insts = [instance(unit_uv_quad(f"wall{i}", *q), node=i) for i, q in enumerate(quads)]
    if with_box:
        insts.append(instance(shapes.box("box", (0.8, 0.4, -0.5), (0.8, 0.8, 0.8), skip=("-y",)), node=9))
    return insts


def _room_scene(with_box=False):
    return scene(_room(with_box), [light(isotropic_profile(I0), (0.7, 1.9, -0.4))])


def test_energy_balance_in_a_closed_room():
    rho, N = 0.5, 10                       # rho^N < 0.1 %: the last bounce adds < 0.1 %
    res = bake(_room_scene(), _settings(bounces=N, albedo=rho, resolution=32))
    assert res.report["bounces"][-1]["energy_lm"] < 1e-3 * sum(b["energy_lm"] for b in res.report["bounces"])
    flux = 4 * np.pi * I0
    absorbed = 0.0
    for inst, r in zip(res.scene.instances, res.instances):
        p = inst.positions.astype(np.float64)
        area = np.linalg.norm(np.cross(p[1] - p[0], p[3] - p[0]))
        absorbed += r.irradiance.mean(axis=2).sum() * area / (r.width * r.height) * (1 - rho)
    # sum_k rho^k (1 - rho) flux over bounces 0..N
    assert absorbed == pytest.approx(flux * (1 - rho ** (N + 1)), rel=0.01)


def test_zero_albedo_is_the_direct_bake_exactly():
    sc = _room_scene(with_box=True)
    direct = bake(sc, _settings())
    zero = bake(sc, _settings(bounces=3, albedo=0.0))
    assert not direct.instances[0].layers                       # bounces 0: no layers at all
    for a, b in zip(direct.instances, zero.instances):
        np.testing.assert_array_equal(a.irradiance, b.irradiance)
        assert not b.layers["indirect"].any()
        np.testing.assert_array_equal(b.layers["direct"], a.irradiance)


def test_open_floor_gets_no_indirect_light():
    floor = instance(unit_uv_quad("floor", (-2, 0, 2), (4, 0, 0), (0, 0, -4)))
    res = bake(scene([floor], [light(isotropic_profile(I0), (0.3, 2.0, 0.1))]), _settings(bounces=3, albedo=0.9))
    r = res.instance("floor")
    assert r.irradiance.max() > 0
    assert not r.layers["indirect"].any()
    np.testing.assert_array_equal(r.irradiance, r.layers["direct"])


def test_every_bounce_adds_non_negative_light():
    sc = _room_scene(with_box=True)
    one = bake(sc, _settings(bounces=1, albedo=0.6))
    two = bake(sc, _settings(bounces=2, albedo=0.6))
    for a, b in zip(one.instances, two.instances):
        assert (a.layers["indirect"] >= 0).all()
        # bounce 1 is gathered with the same rays in both bakes, so bounce 2 is b - a, per texel
        assert (b.layers["indirect"] - a.layers["indirect"] >= 0).all()
    assert all(b["energy_lm"] > 0 for b in two.report["bounces"])


def test_bounces_independent_of_tiles_threads_and_runs():
    sc = _room_scene(with_box=True)
    ref = bake(sc, _settings(bounces=2, albedo=0.7))
    again = bake(sc, _settings(bounces=2, albedo=0.7))
    small = bake(sc, _settings(bounces=2, albedo=0.7, tile_size=256, threads=1))
    for a, b, c in zip(ref.instances, again.instances, small.instances):
        np.testing.assert_array_equal(a.irradiance, b.irradiance)
        np.testing.assert_array_equal(a.irradiance, c.irradiance)


def test_numpy_device_agrees_with_opencl():
    sc = _room_scene(with_box=True)
    a = bake(sc, _settings(bounces=2, albedo=0.7))
    b = bake(sc, _settings(bounces=2, albedo=0.7, device="numpy"))
    for x, y in zip(a.instances, b.instances):
        scale = float(x.layers["indirect"].max())
        np.testing.assert_allclose(y.layers["indirect"], x.layers["indirect"], rtol=0, atol=1e-3 * scale)


def _corner(a, b):
    """Form factor from a point to a parallel rectangle [0, a] x [0, b] (in units of the height)
    whose corner is straight above it; odd in a and in b, so signed corners add up."""
    sa, sb = np.sqrt(1 + a * a), np.sqrt(1 + b * b)
    return (a / sa * np.arctan(b / sa) + b / sb * np.arctan(a / sb)) / (2 * np.pi)


def test_emissive_ceiling_lights_the_floor_by_its_form_factor(monkeypatch):
    from ies_bake.scene import materials

    Le, h = 10.0, 1.0                          # nits, metres between the panels
    ceiling = instance(unit_uv_quad("ceiling", (-1, h, -1), (2, 0, 0), (0, 0, 2)), node=1)
    floor = instance(unit_uv_quad("floor", (-1, 0, 1), (2, 0, 0), (0, 0, -2)), node=0)
    assert ceiling.normals[0, 1] < 0 < floor.normals[0, 1]

    def emissive(scene_, index, texels, *, default_albedo=0.5, albedo=None):
        k = len(texels)
        emi = np.full((k, 3), Le if scene_.instances[index].name == "ceiling" else 0.0, np.float32)
        return np.zeros((k, 3), np.float32), emi

    monkeypatch.setattr(materials, "surface_maps", emissive)
    res = bake(scene([floor, ceiling], []), _settings(bounces=1, resolution=32, indirect_rays=1024, indirect_scale=2))
    r = res.instance("floor")
    c = (np.arange(32) + 0.5) / 32
    x = -1 + 2 * c[None, :]                    # texel centres: u along +x, v along +z (UV v down)
    z = -1 + 2 * c[:, None]
    F = (_corner((1 - x) / h, (1 - z) / h) - _corner((-1 - x) / h, (1 - z) / h)
         - _corner((1 - x) / h, (-1 - z) / h) + _corner((-1 - x) / h, (-1 - z) / h))
    got = r.irradiance.mean(axis=2)
    expect = np.pi * Le * F
    assert got.mean() == pytest.approx(expect.mean(), rel=0.01)
    assert np.abs(got / expect - 1).max() < 0.05           # per texel: QMC noise of 1024 rays


@pytest.mark.parametrize("args", [["--bounces", "17"], ["--indirect-rays", "100"], ["--indirect-rays", "8192"],
                                  ["--albedo", "nan"], ["--default-albedo", "-0.1"], ["--indirect-scale", "0"]])
def test_cli_refuses_bad_bounce_options(args, tmp_path, capsys):
    from ies_bake.cli import main

    assert main(["bake", str(tmp_path / "missing.glb"), "-o", str(tmp_path / "out"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and args[0] in err[0]


def test_negative_albedo_from_materials_names_the_node(monkeypatch):
    from ies_bake.errors import BakeError
    from ies_bake.scene import materials

    def bad(scene_, index, texels, **kw):
        return np.full((len(texels), 3), -0.2, np.float32), np.zeros((len(texels), 3), np.float32)

    monkeypatch.setattr(materials, "surface_maps", bad)
    with pytest.raises(BakeError, match=r"/nodes/0.*albedo"):
        bake(_room_scene(), _settings(bounces=1))

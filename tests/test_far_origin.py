"""Scenes far from the world origin and scale-aware ray offsets (issue 9, items 1 and 2).

* The demo room wrapped in a root node translated by (1e5, 0, 1e5) or (1e6, 0, 1e6) m (buildings at
  map coordinates) bakes the same lightmaps as at the origin: the scene keeps a float64 origin and
  every float32 array is relative to it. Before, world float32 positions there lost up to 6 cm
  (float32 steps at 1e6 m), walls lost every texel and coverage changed by ~50 %.
* A 0.2 m box on the floor of a 2 km site keeps its contact shadow within one texel of the
  analytic one: ray origins are offset by their own error bound, not by 1e-4 x the scene diagonal
  (which was 28 cm here, above the box).
"""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake import BakeSettings, bake
from ies_bake.demo.profiles import profile_dir
from ies_bake.demo.room import LUMINAIRES, frame_quaternion, room_meshes
from ies_bake.photometry import isotropic_profile
from ies_bake.scene import shapes
from ies_bake.scene.build import load_scene
from ies_bake.scene.gltf_builder import GltfBuilder

SETTINGS = BakeSettings(texel_density=16, samples=1, previews=False)


def _demo_at(path, offset):
    """The demo room (meshes and luminaires as ``build_demo_scene`` makes them) under one root node
    translated by ``offset`` metres."""
    b = GltfBuilder(generator="ies_bake test")
    kids = []
    for m in room_meshes():
        mi = b.add_mesh(m.positions, m.normals, uv0=m.uv0, uv1=m.uv1, indices=m.indices, name=m.name)
        kids.append(b.add_node(mi, name=m.name))
    profiles: dict[str, int] = {}
    for name, (fname, pos, aim, h0, mult) in LUMINAIRES.items():
        if fname not in profiles:
            profiles[fname] = b.add_ies_profile((profile_dir() / fname).read_bytes(), embed="bufferView")
        kids.append(b.add_node(name=name, translation=pos, rotation=frame_quaternion(aim, h0),
                               light=profiles[fname], multiplier=mult))
    root = b.add_node(children=kids, name="site", translation=tuple(float(x) for x in offset))
    b.add_scene([root])
    b.write(path)
    return load_scene(path)


@pytest.fixture(scope="module")
def demo_at_origin(tmp_path_factory):
    sc = _demo_at(tmp_path_factory.mktemp("far") / "origin.glb", (0.0, 0.0, 0.0))
    return sc, bake(sc, SETTINGS, progress=False)


@pytest.mark.parametrize("offset", [1e5, 1e6])
def test_demo_room_far_from_the_origin_bakes_the_same_lightmaps(demo_at_origin, tmp_path, offset):
    ref_scene, ref = demo_at_origin
    shift = np.array([offset, 0.0, offset])
    sc = _demo_at(tmp_path / "far.glb", shift)
    # the scene frame is the same room: the origin carries the offset, in float64
    np.testing.assert_allclose(sc.origin - ref_scene.origin, shift, rtol=0, atol=1e-9)
    for a, b in zip(sc.instances, ref_scene.instances):
        np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-6)
    got = bake(sc, SETTINGS, progress=False)
    for g, r in zip(got.instances, ref.instances):
        assert (g.name, g.width, g.height) == (r.name, r.width, r.height)
        cov_g, cov_r = g.stats["texels_covered"], r.stats["texels_covered"]
        assert abs(cov_g - cov_r) <= 0.005 * cov_r, (g.name, cov_g, cov_r)
        both = (g.coverage > 0) & (r.coverage > 0)
        diff = np.abs(g.irradiance[both] - r.irradiance[both]).sum() / np.abs(r.irradiance[both]).sum()
        assert diff <= 1e-3, (g.name, diff)
    # report.json names world positions: the origin added back
    for lg, lr in zip(got.report["lights"], ref.report["lights"]):
        np.testing.assert_allclose(np.subtract(lg["position"], lr["position"]), shift, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.subtract(got.report["scene_origin_m"], ref.report["scene_origin_m"]), shift,
                               rtol=0, atol=1e-9)


# --------------------------------------------------------------------------------------------
# 2 km site, small box: contact shadows

SITE = np.array([700.0, 0.0, -600.0])       # the patch, far from the site's centre: |p| ~ 900 m
BOX = 0.2                                    # m, cube standing on the patch at SITE
LIGHT = SITE + [0.45, 0.5, 0.25]
CANDELA = 100.0
PATCH = 2.0                                  # m, side of the floor patch around the box
RES = 256


def _site(path):
    b = GltfBuilder(generator="ies_bake test")
    half = PATCH / 2
    patch = shapes.quads("patch", [([-half, 0, half], [PATCH, 0, 0], [0, 0, -PATCH])], gutter=0.0)
    cube = shapes.box("box", [0.0, BOX / 2, 0.0], [BOX, BOX, BOX])
    # far markers make the site 2 km across (the old bias was 1e-4 of its 2.8 km diagonal: 28 cm)
    marker = shapes.quads("marker", [([-0.5, 0, 0.5], [1, 0, 0], [0, 0, -1])])
    nodes = []
    for m, at in ((patch, SITE), (cube, SITE), (marker, [-1000.0, 0, -1000.0]), (marker, [1000.0, 0, 1000.0])):
        mi = b.add_mesh(m.positions, m.normals, uv1=m.uv1, indices=m.indices, name=m.name)
        nodes.append(b.add_node(mi, name=m.name, translation=tuple(float(v) for v in at)))
    li = b.add_ies_profile(isotropic_profile(CANDELA))
    nodes.append(b.add_node(name="lamp", translation=tuple(float(v) for v in LIGHT), light=li))
    b.add_scene(nodes)
    b.write(path)
    return load_scene(path)


def _segment_hits_box(p, x, lo, hi):
    """(n,) bool: the segments p -> x (n, 3) float64 meet the box [lo, hi] (slab test)."""
    d = x - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lo - p) / d
        t1 = (hi - p) / d
    tmin = np.nanmax(np.minimum(t0, t1), axis=1)
    tmax = np.nanmin(np.maximum(t0, t1), axis=1)
    return (tmax >= np.maximum(tmin, 0.0)) & (tmin <= 1.0)


def test_small_box_on_a_2km_site_keeps_its_contact_shadow(tmp_path):
    sc = _site(tmp_path / "site.glb")
    lo, hi = sc.bounds()
    assert np.linalg.norm(hi - lo) > 2800
    res = bake(sc, BakeSettings(resolution=RES, samples=1, previews=False), progress=False)
    assert res.report["shadow_bias_m"] is None                  # the error-bounded offsets
    inst = next(i for i in sc.instances if i.name == "patch")
    lm = res.instance("patch")
    # texel centres (samples=1) in world metres, from the patch's affine UV map
    p = sc.origin + inst.positions.astype(np.float64)
    A = np.c_[inst.uvs.astype(np.float64), np.ones(len(p))]
    coef, *_ = np.linalg.lstsq(A, p, rcond=None)
    r, c = np.mgrid[0:RES, 0:RES]
    uv = np.stack([(c + 0.5) / RES, (r + 0.5) / RES], -1).reshape(-1, 2)
    q = np.c_[uv, np.ones(len(uv))] @ coef                                  # (RES^2, 3) world
    texel = PATCH / RES
    d = LIGHT - q
    r2 = np.einsum("ij,ij->i", d, d)
    unshadowed = CANDELA * d[:, 1] / r2 ** 1.5                              # I cos / r^2, lux
    box_lo, box_hi = SITE + [-BOX / 2, 0.0, -BOX / 2], SITE + [BOX / 2, BOX, BOX / 2]
    lift = np.array([0.0, 1e-9, 0.0])                                       # start on the floor, not in it
    shadow = _segment_hits_box(q + lift, np.broadcast_to(LIGHT, q.shape), box_lo, box_hi)
    under = np.all((q[:, [0, 2]] > box_lo[[0, 2]]) & (q[:, [0, 2]] < box_hi[[0, 2]]), axis=1)
    shadow = shadow.reshape(RES, RES)
    under = under.reshape(RES, RES)
    lux = lm.irradiance.mean(axis=2)
    cov = lm.coverage
    # texels whose 3 x 3 neighbourhood is all analytic shadow, or all lit (one texel of slack)
    pad_s = np.pad(shadow, 1, mode="edge")
    pad_u = np.pad(under, 1, mode="edge")
    win = lambda a: np.stack([a[i:i + RES, j:j + RES] for i in range(3) for j in range(3)])   # noqa: E731
    all_shadow = win(pad_s).all(axis=0) & ~win(pad_u).any(axis=0)
    all_lit = ~win(pad_s).any(axis=0) & ~win(pad_u).any(axis=0)
    inner = np.zeros((RES, RES), bool)
    inner[2:-2, 2:-2] = True                                   # the chart's edge texels are partial
    all_shadow &= inner & (cov == 1)
    all_lit &= inner & (cov == 1)
    assert all_shadow.sum() > 500 and all_lit.sum() > 20000   # a real shadow, on a lit floor
    E = unshadowed.reshape(RES, RES)
    assert np.all(lux[all_shadow] == 0.0)                      # the contact shadow is kept
    np.testing.assert_allclose(lux[all_lit], E[all_lit], rtol=1e-3)   # no acne, the direct term exact
    assert under.any() and not cov[under & inner].any()       # texels under the box: buried, excluded

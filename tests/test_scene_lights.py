"""Lights: EXT_lights_ies placement and frames (scale/shear removed, mirrored nodes), multiplier and
color, profiles parsed once and loaded from every kind of source; KHR_lights_punctual as profiles."""
from __future__ import annotations

import math
import urllib.parse

import numpy as np
import pytest

import ies_bake.scene.lights as scene_mod
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.photometry import isotropic_profile, make_profile, write_ies
from ies_bake.scene.lights import light_rotation, spot_profile
from ies_bake.scene import load_scene

S = 2 ** -0.5


def _rot_x(deg):
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _quat_x(deg):
    a = math.radians(deg) / 2
    return (math.sin(a), 0.0, 0.0, math.cos(a))


def _load(b, tmp_path, name="l.gltf", **kw):
    b.write(tmp_path / name)
    return load_scene(tmp_path / name, **kw)


def _asymmetric():
    # Type C, H 0..360 with intensity depending on H: catches any axis mix-up.
    v = [0.0, 45.0, 90.0, 180.0]
    h = [0.0, 90.0, 180.0, 270.0, 360.0]
    c = np.array([[10, 8, 1, 0], [20, 16, 2, 0], [30, 24, 3, 0], [40, 32, 4, 0], [10, 8, 1, 0]], float)
    return make_profile(v, h, c, name="asym")


def test_light_position_and_frame_ignore_scale(tmp_path):
    b = GltfBuilder()
    li = b.add_ies_profile(isotropic_profile(100.0))
    lamp = b.add_node(light=li, translation=(0, 0, 1), rotation=_quat_x(90), scale=(2, 3, 4))
    b.add_node(children=[lamp], translation=(1, 2, 3), scale=(5, 5, 5))
    s = _load(b, tmp_path)
    (light,) = s.lights
    np.testing.assert_allclose(s.origin + light.position, [1, 2, 8])                       # (0,0,1)*5 + (1,2,3)
    np.testing.assert_allclose(light.world_from_light, _rot_x(90), atol=1e-12)
    np.testing.assert_allclose(light.world_from_light @ [0, 0, -1], [0, 1, 0], atol=1e-12)   # aim
    assert light.index == 0 and light.node == lamp and light.multiplier == 1.0
    np.testing.assert_array_equal(light.color, [1, 1, 1])
    assert light.name == f"node{lamp}"


def test_sheared_node_frame_is_the_polar_rotation():
    rng = np.random.default_rng(7)
    for _ in range(20):
        a = rng.normal(size=(3, 3))
        if np.linalg.det(a) < 0:
            a[:, 0] *= -1
        r, mirrored = light_rotation(a)
        # independent: R = A (A^T A)^(-1/2) via the symmetric eigendecomposition
        w, q = np.linalg.eigh(a.T @ a)
        expected = a @ q @ np.diag(w ** -0.5) @ q.T
        assert not mirrored
        np.testing.assert_allclose(r, expected, atol=1e-9)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


@pytest.mark.parametrize("scale, flip", [
    ((-1, 1, 1), np.diag([1, 1, 1])),        # R = Q diag(-1,1,1), then diag(-1,1,1): back to Q
    ((1, -2, 1), np.diag([-1, -1, 1])),      # Q diag(1,-1,1) diag(-1,1,1)
    ((1, 1, -3), np.diag([-1, 1, -1])),      # aim follows the mirrored node: +Z of Q
    ((-1, -1, -1), np.diag([1, -1, -1])),
])
def test_mirrored_light_node(tmp_path, scale, flip):
    q = _rot_x(30)
    b = GltfBuilder()
    li = b.add_ies_profile(_asymmetric())
    b.add_node(light=li, rotation=_quat_x(30), scale=scale, name="Mirror")
    s = _load(b, tmp_path)
    (light,) = s.lights
    r = light.world_from_light
    np.testing.assert_allclose(r, q @ flip, atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    # -Z and +Y follow the mirrored node (the normalised images of the node's axes):
    m = q @ np.diag(scale)
    np.testing.assert_allclose(r @ [0, 0, -1], m @ [0, 0, -1] / abs(scale[2]), atol=1e-12)
    np.testing.assert_allclose(r @ [0, 1, 0], m @ [0, 1, 0] / abs(scale[1]), atol=1e-12)
    assert any(w.startswith("/nodes/0: light node has a mirroring transform") for w in s.warnings)


def test_multiplier_color_defaults_and_clamping(tmp_path):
    b = GltfBuilder()
    li = b.add_ies_profile(isotropic_profile(5.0))
    b.add_node(light=li, multiplier=2.5, color=(2.0, -1.0, 0.25), name="A")
    b.add_node(light=li, multiplier=0.0, name="B")
    s = _load(b, tmp_path)
    a, c = s.lights
    assert a.multiplier == 2.5 and c.multiplier == 0.0
    np.testing.assert_array_equal(a.color, [1.0, 0.0, 0.25])
    np.testing.assert_array_equal(c.color, [1.0, 1.0, 1.0])
    assert a.multiplier == 2.5                      # clamping never moves energy into the multiplier
    assert sum("/color: [2.0, -1.0, 0.25] clamped to [0, 1]" in w for w in s.warnings) == 1
    assert a.color.dtype == np.float64 and a.position.dtype == np.float64


def test_profile_shared_by_nodes_is_parsed_once(tmp_path, monkeypatch):
    calls = []
    real = scene_mod.read_ies
    monkeypatch.setattr(scene_mod, "read_ies", lambda data, name=None, **kw: calls.append(name) or real(data, name=name, **kw))
    b = GltfBuilder()
    l0 = b.add_ies_profile(isotropic_profile(1.0))
    l1 = b.add_ies_profile(isotropic_profile(2.0))
    b.add_ies_profile(b"not an IES file")               # unused: never parsed
    for li in (l0, l1, l0, l0):
        b.add_node(light=li)
    s = _load(b, tmp_path)
    assert len(calls) == 2 and len(s.profiles) == 2
    assert [l.profile_key for l in s.lights] == [0, 1, 0, 0]
    assert [l.index for l in s.lights] == [0, 1, 0, 0]
    assert s.lights[0].profile is s.lights[2].profile is s.profiles[0]
    assert s.profiles[1].intensity(np.array([[0.0, 0.0, -1.0]]))[0] == pytest.approx(2.0)


def test_profile_sources_give_the_same_profile(tmp_path):
    prof = _asymmetric()
    write_ies(prof, tmp_path / "src.ies")
    text = (tmp_path / "src.ies").read_bytes()
    b = GltfBuilder()
    ids = [b.add_ies_profile(prof, embed="bufferView"), b.add_ies_profile(text, embed="data_uri"),
           b.add_ies_profile(text, embed="file", filename="lamp one.ies")]
    b.json["extensions"]["EXT_lights_ies"]["lights"].append(
        {"uri": "data:application/x-ies-lm-63," + urllib.parse.quote_from_bytes(text)})     # percent-encoded
    ids.append(3)
    for li in ids:
        b.add_node(light=li)
    s = _load(b, tmp_path)
    assert b.json["extensions"]["EXT_lights_ies"]["lights"][2]["uri"] == "lamp%20one.ies"
    dirs = np.random.default_rng(1).normal(size=(200, 3))
    ref = prof.intensity(dirs)
    assert len(s.profiles) == 4
    for p in s.profiles:
        np.testing.assert_array_equal(p.candela, prof.candela)
        np.testing.assert_allclose(p.intensity(dirs), ref, rtol=1e-12)
    assert s.profiles[2].path == "lamp one.ies"


def test_light_names(tmp_path):
    b = GltfBuilder()
    b.add_ies_profile(isotropic_profile(1.0), name="Downlight")
    b.add_node(light=0, name="Spot/1")
    b.add_node(light=0)
    b.add_node(light=0)
    assert [l.name for l in _load(b, tmp_path).lights] == ["Spot_1", "Downlight", "Downlight_1"]


# ---------------------------------------------------------------------------------------------
# KHR_lights_punctual


def test_punctual_point_color_fold_range_and_directional(tmp_path):
    b = GltfBuilder()
    p = b.add_punctual_light("point", intensity=40.0, color=(2.0, 1.0, 0.5), range=10.0)
    d = b.add_punctual_light("directional", intensity=3.0)
    b.add_node(punctual_light=p, translation=(1, 2, 3), name="bulb")
    b.add_node(punctual_light=d)
    b.add_node(punctual_light=p, name="bulb2")
    s = _load(b, tmp_path)
    assert [l.name for l in s.lights] == ["bulb", "bulb2"]
    bulb = s.lights[0]
    # the same rule as EXT_lights_ies: components clamped to [0, 1], with a warning
    assert bulb.index == -1 and bulb.multiplier == 1.0
    np.testing.assert_array_equal(bulb.color, [1.0, 1.0, 0.5])
    assert any("/extensions/KHR_lights_punctual/lights/0/color: [2.0, 1.0, 0.5] clamped" in w for w in s.warnings)
    np.testing.assert_allclose(s.origin + bulb.position, [1, 2, 3])
    np.testing.assert_allclose(bulb.profile.intensity(np.random.default_rng(0).normal(size=(50, 3))), 40.0)
    assert bulb.profile_key == s.lights[1].profile_key == 0 and len(s.profiles) == 1
    assert any("/extensions/KHR_lights_punctual/lights/0/range: ignored" in w for w in s.warnings)
    assert any(w.startswith("/extensions/KHR_lights_punctual/lights/1: directional lights are not supported")
               for w in s.warnings)
    assert sum("range" in w for w in s.warnings) == 1          # once per light, not per node


def _khr_falloff(theta, intensity, inner, outer):
    scale = 1.0 / max(0.001, math.cos(inner) - math.cos(outer))
    t = np.clip(np.cos(theta) * scale - math.cos(outer) * scale, 0.0, 1.0)
    return intensity * t * t


@pytest.mark.parametrize("inner, outer", [(0.0, math.pi / 4), (0.3, 0.35), (0.5, math.pi / 2), (1.0, 1.2)])
def test_spot_profile_matches_the_khr_falloff(inner, outer):
    prof = spot_profile(250.0, inner, outer)
    assert prof.photometric_type == "C" and prof.symmetry == "rotational"
    theta = np.linspace(0, math.pi, 20001)
    phi = np.random.default_rng(2).uniform(0, 2 * math.pi, theta.size)
    # light frame: theta from -Z
    d = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)], axis=1)
    got = prof.intensity(d)
    exp = _khr_falloff(theta, 250.0, inner, outer)
    assert np.max(np.abs(got - exp)) < 1e-3 * 250.0
    assert got[theta > outer + 1e-9].max() == 0.0
    np.testing.assert_allclose(got[theta <= inner], 250.0, rtol=1e-12)


def test_punctual_spot_frame_and_defaults(tmp_path):
    b = GltfBuilder()
    sp = b.add_punctual_light("spot", intensity=100.0, inner_cone_angle=0.2, outer_cone_angle=0.6)
    default = b.add_punctual_light("spot", intensity=10.0)
    b.add_node(punctual_light=sp, rotation=_quat_x(90), scale=(3, 3, 3))
    b.add_node(punctual_light=default)
    s = _load(b, tmp_path)
    a, c = s.lights
    np.testing.assert_allclose(a.world_from_light @ [0, 0, -1], [0, 1, 0], atol=1e-12)
    axis = a.world_from_light.T @ [0, 1, 0]                    # world +Y in the light frame: the spot axis
    assert a.profile.intensity(axis[None])[0] == pytest.approx(100.0)
    off = a.world_from_light.T @ [0, math.cos(0.7), math.sin(0.7)]   # 0.7 rad off axis: outside the cone
    assert a.profile.intensity(off[None])[0] == 0.0
    # default cone: inner 0, outer pi/4
    th = np.array([0.0, 0.3, math.pi / 4 + 0.01])
    d = np.stack([np.sin(th), 0 * th, -np.cos(th)], axis=1)
    np.testing.assert_allclose(c.profile.intensity(d), _khr_falloff(th, 10.0, 0.0, math.pi / 4), atol=1e-2)


@pytest.mark.parametrize("spot, pointer", [
    ({"innerConeAngle": 0.5, "outerConeAngle": 0.5}, "/extensions/KHR_lights_punctual/lights/0/spot/innerConeAngle"),
    ({"outerConeAngle": 2.0}, "/extensions/KHR_lights_punctual/lights/0/spot/outerConeAngle"),
    ({"innerConeAngle": -0.1}, "/extensions/KHR_lights_punctual/lights/0/spot/innerConeAngle"),
])
def test_punctual_spot_bad_cones(tmp_path, spot, pointer):
    from ies_bake.errors import GltfError

    b = GltfBuilder()
    b.add_punctual_light("spot")
    b.json["extensions"]["KHR_lights_punctual"]["lights"][0]["spot"] = spot
    b.add_node(punctual_light=0)
    with pytest.raises(GltfError) as ei:
        _load(b, tmp_path)
    assert ei.value.pointer == pointer


@pytest.mark.parametrize("patch, pointer, reason", [
    ({"type": "area"}, "/extensions/KHR_lights_punctual/lights/0/type", "unknown light type"),
    ({"intensity": -1}, "/extensions/KHR_lights_punctual/lights/0/intensity", "minimum"),
    ({"range": 0}, "/extensions/KHR_lights_punctual/lights/0/range", "> 0"),
])
def test_punctual_bad_fields(tmp_path, patch, pointer, reason):
    from ies_bake.errors import GltfError

    b = GltfBuilder()
    b.add_punctual_light("point")
    b.json["extensions"]["KHR_lights_punctual"]["lights"][0].update(patch)
    b.add_node(punctual_light=0)
    with pytest.raises(GltfError) as ei:
        _load(b, tmp_path)
    assert ei.value.pointer == pointer and reason in ei.value.reason
    b.json["nodes"][0]["extensions"]["KHR_lights_punctual"]["light"] = 3
    with pytest.raises(GltfError) as ei:
        _load(b, tmp_path)
    assert ei.value.pointer == "/nodes/0/extensions/KHR_lights_punctual/light"

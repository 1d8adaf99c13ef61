"""Light groups (ies_bake.scene.groups) and relighting (ies_bake.relight).

The checks are properties that hold only if the code is right: a bake whose lights' multipliers are
scaled per group equals the relit layers of one bake (light is linear, bounces included); the
groups' layers sum to the total; grouping leaves the total bit for bit as it was; the grouped
accumulation kernel equals its numpy twin and, for one group of every light, the total's kernel.

Tolerance of the recombinations: 1e-5 of the lightmap's maximum. Each layer is a float32 sum of
at most a few hundred rounded terms per texel (lights x samples, then K gather rays, bilinear
taps and dilation per bounce), each off by half an ulp (6e-8 relative); scaling a light's
multiplier instead of its layer moves the rounding of multiplier x colour by an ulp. Measured
differences are 1e-7..3e-7 of the maximum; a wrong group assignment or a missed bounce is off
by whole per cent.
"""
from __future__ import annotations

from dataclasses import replace
import json

import numpy as np
import pytest

from ies_bake import BakeError, BakeSettings, GltfError, bake, relight, write_outputs
from ies_bake.cli import main
from ies_bake.demo.room import build_demo_scene
from ies_bake.outputs.exr import read_exr
from ies_bake.scene import load_scene
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.scene.groups import group_name, light_groups
from ies_bake.photometry import isotropic_profile

from bake_helpers import instance, light, scene, unit_uv_quad
from test_kernels import DEVICES, _backends, _scene

RTOL = 1e-5


def _bounce_tables(rng, n: int, F: int = 40, maps=((8, 6), (5, 9))):
    """Gather points (n, 3) and a random triangle table / atlas in the layout of kernels/bounce.cl."""
    pos = rng.uniform(-3, 3, (n, 3)).astype(np.float32)
    g = rng.normal(size=(n, 3))
    geo = (g / np.linalg.norm(g, axis=1)[:, None]).astype(np.float32)
    tri = np.zeros((F, 16), np.float32)
    tri[:, 0:3], tri[:, 4:7], tri[:, 8:11] = (rng.uniform(-1, 1, (F, 3)) for _ in range(3))
    uv = rng.uniform(0, 1, (F, 3, 2))
    tri[:, 3], tri[:, 7] = uv[:, 0, 0], uv[:, 0, 1]
    tri[:, 11:13], tri[:, 13:15] = uv[:, 1], uv[:, 2]
    tri_map = (np.arange(F) % len(maps)).astype(np.int32)
    info = np.array([(sum(w * h for w, h in maps[:i]), W, H, 0) for i, (W, H) in enumerate(maps)], np.int32)
    atlas = rng.uniform(0, 10, (sum(w * h for w, h in maps), 4)).astype(np.float32)
    return pos, geo, tri, tri_map, info, atlas


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    return build_demo_scene(tmp_path_factory.mktemp("room") / "room.glb")


def _settings(**kw):
    base = dict(resolution=24, samples=1, indirect_rays=16, indirect_scale=2, previews=False, report_html=False)
    return BakeSettings(**{**base, **kw})


def _groups(result):
    return {r.name: {k[6:]: v for k, v in r.layers.items() if k.startswith("group.")} for r in result.instances}


@pytest.mark.parametrize("device", DEVICES)
def test_accumulate_groups_matches_twin_and_total_kernel(device):
    rng = np.random.default_rng(3)
    pack, pos, nrm, geo = _scene(rng, 7, 3000)
    cl_b, np_b = _backends(pack, device, pos, nrm, geo)
    contrib = np_b.contribution().astype(np.float32)
    start = np.r_[0, np.cumsum(rng.integers(1, 7, 600))]
    start = np.r_[start[start < 3000], 3000].astype(np.int32)
    valid = rng.random(3000) > 0.2
    # groups {0, 3, 6}, {}, {1, 2, 4, 5}: members in pack order within each group
    members = (np.array([0, 3, 3, 7], np.int32), np.array([0, 3, 6, 1, 2, 4, 5], np.int32))
    got = cl_b.accumulate_groups(start, valid, members, contrib)
    ref = np_b.accumulate_groups(start, valid, members, contrib)
    assert got.shape == ref.shape == (3, start.size - 1, 3)
    scale = ref.max()
    assert scale > 0 and (got[0] > 0).mean() > 0.3          # lit texels, not a trivial zero
    assert np.abs(got - ref).max() <= RTOL * scale
    assert not got[1].any()                                       # an empty group is exactly dark
    total = cl_b.accumulate(start, valid, contrib)[:, :3]
    assert np.abs(got.sum(axis=0) - total).max() <= RTOL * scale
    # independent of the twin: group 0 by hand for a few texels
    for t in rng.choice(start.size - 1, 8, replace=False):
        s = np.arange(start[t], start[t + 1])
        s = s[valid[s]]
        expect = (contrib[[0, 3, 6]][:, s].T.astype(np.float64) @ pack.rgb[[0, 3, 6], :3]).sum(0) / max(len(s), 1)
        assert np.allclose(got[0, t], expect, rtol=RTOL, atol=1e-6 * scale)
    # one group of every light sums in the total's order: the same float32 operations
    every = cl_b.accumulate_groups(start, valid, (np.array([0, 7], np.int32), np.arange(7, dtype=np.int32)), contrib)
    assert np.array_equal(every[0], total)


def test_group_names_are_safe_and_deduplicated():
    assert group_name("Büro Nord / Süd", "g") == "Buro_Nord_Sud"
    assert group_name("...", "group3") == "group3"
    assert group_name("a.b", "g") == "a_b"                        # '.' would split the EXR layer
    prof = isotropic_profile(100.0)
    lights = [light(prof, (0, 0, 0), name=f"l{i}") for i in range(5)]
    for l, g in zip(lights, ["A b", "A_b", "a b", None, "emissive"]):
        l.group = g
    groups = light_groups(scene([], lights), None)
    assert groups.mode == "extras"
    assert groups.names == ("A_b", "A_b_2", "a_b_3", "ungrouped", "emissive_2")
    assert groups.of_light.tolist() == [0, 1, 2, 3, 4]
    assert light_groups(scene([], lights), "none") is None
    for l in lights:
        l.group = None
    assert light_groups(scene([], lights), None) is None           # default: no extras, no groups


def _extras_room(tmp_path, extras):
    b = GltfBuilder()
    q = unit_uv_quad("floor", (-1, 0, 1), (2, 0, 0), (0, 0, -2))
    m = b.add_mesh(q.positions, q.normals, uv0=q.uv0, uv1=q.uv1, indices=q.indices)
    nodes = [b.add_node(m, name="floor")]
    li = b.add_punctual_light("point", intensity=100.0)
    for k, ex in enumerate(extras):
        nodes.append(b.add_node(punctual_light=li, translation=(0.5 * k - 0.5, 1.0, 0.0), name=f"lamp {k}", extras=ex))
    b.add_scene(nodes)
    path = tmp_path / "room.gltf"
    b.write(path)
    return path


def test_groups_from_extras_profiles_and_nodes(room, tmp_path):
    path = _extras_room(tmp_path, [{"light_group": "Row A"}, {"light_group": "Row A"}, {"other": 1}])
    groups = light_groups(load_scene(path), None)
    assert groups.names == ("Row_A", "ungrouped") and groups.of_light.tolist() == [0, 0, 1]
    demo = load_scene(room)
    by_profile = light_groups(demo, "by-profile")
    entries = demo.asset.json["extensions"]["EXT_lights_ies"]["lights"]     # embedded: the entries' names
    assert by_profile.names == tuple(dict.fromkeys(entries[l.index]["name"] for l in demo.lights))
    assert by_profile.names[0] == "downlight_round"
    same = [(a, b) for a in demo.lights for b in demo.lights if a.profile_key == b.profile_key]
    assert all(by_profile.of_light[demo.lights.index(a)] == by_profile.of_light[demo.lights.index(b)] for a, b in same)
    by_node = light_groups(demo, "by-node")
    assert by_node.names == tuple(demo.asset.json["nodes"][l.node]["name"] for l in demo.lights)


@pytest.mark.parametrize("value", ["", "  ", 3, None, ["a"]])
def test_bad_light_group_is_an_error_at_its_pointer(tmp_path, value):
    path = _extras_room(tmp_path, [{"light_group": "ok"}, {"light_group": value}])
    with pytest.raises(GltfError) as e:
        load_scene(path)
    assert "/nodes/2/extras/light_group" in str(e.value) and "room.gltf" in str(e.value)


def test_groups_sum_to_the_unchanged_total(room):
    base = _settings(bounces=2)
    plain = bake(str(room), base, progress=False)
    grouped = bake(str(room), replace(base, light_groups="by-profile"), progress=False)
    names = [g["name"] for g in grouped.report["light_groups"]]
    assert len(names) == 6 and "light_groups" not in plain.report
    flux = sum(l["emitted_flux_lm"] for l in grouped.report["lights"])
    assert sum(g["flux_lm"] for g in grouped.report["light_groups"]) == pytest.approx(flux, rel=1e-12)
    layers = _groups(grouped)
    for a, b in zip(plain.instances, grouped.instances):
        assert np.array_equal(a.irradiance, b.irradiance), a.name          # grouping leaves the total alone
        assert sorted(layers[b.name]) == sorted(names)
        s = np.sum(list(layers[b.name].values()), axis=0, dtype=np.float64)
        assert np.abs(s - b.irradiance).max() <= RTOL * b.irradiance.max()
        st = b.stats["groups"]
        assert sum(st[n]["lux_avg"] for n in names) == pytest.approx(b.stats["lux_avg"], rel=1e-5)


def test_relight_equals_a_bake_with_scaled_multipliers(room, tmp_path):
    settings = _settings(bounces=2, light_groups="by-node")
    result = bake(str(room), settings, progress=False)
    names = [g["name"] for g in result.report["light_groups"]]
    factors = {names[0]: 0.0, names[1]: 2.5, names[3]: 0.3}       # the rest keep 1
    relit = relight(result, factors)
    sc = load_scene(room)
    groups = light_groups(sc, "by-node")
    for l, g in zip(sc.lights, groups.of_light):
        l.multiplier *= factors.get(groups.names[g], 1.0)
    scaled = bake(sc, replace(settings, light_groups="none"), progress=False)
    moved = 0.0
    for r in scaled.instances:
        scale = r.irradiance.max()
        assert np.abs(relit[r.name] - r.irradiance).max() <= RTOL * scale, r.name
        moved = max(moved, np.abs(result.instance(r.name).irradiance - r.irradiance).max() / scale)
    assert moved > 0.05                    # the factors change the lightmaps by far more than the tolerance
    report = write_outputs(result, tmp_path / "out")
    from_disk = relight(tmp_path / "out", factors)
    assert list(from_disk) == list(relit)
    for name in relit:                     # float32 EXRs hold the layers exactly
        assert np.array_equal(from_disk[name], relit[name])
    exr = read_exr(tmp_path / "out" / report["instances"][0]["exr"])
    assert {f"group.{n}" for n in names} <= set(exr.layers)
    manifest = json.loads((tmp_path / "out" / "viewer" / "manifest.json").read_text())
    assert manifest["light_groups"] == names                        # one viewer dimmer per group
    assert manifest["layers"] == ["direct", "indirect"]
    assert all(len(i["groups"]) == len(names) for i in manifest["instances"])


def test_relight_refuses_unknown_groups_bad_factors_and_ungrouped_bakes(room, tmp_path):
    result = bake(str(room), _settings(light_groups="by-profile"), progress=False)
    with pytest.raises(BakeError, match="unknown light group 'nope'"):
        relight(result, {"nope": 1.0})
    with pytest.raises(BakeError, match="finite number >= 0"):
        relight(result, {"downlight_round": -1.0})
    with pytest.raises(BakeError, match="exceeds float32"):      # finite, but the lux overflow
        relight(result, {"downlight_round": 1e300})
    plain = bake(str(room), _settings(), progress=False)
    with pytest.raises(BakeError, match="no light groups"):
        relight(plain, {})
    with pytest.raises(BakeError, match="report.json"):
        relight(tmp_path / "missing", {})


def test_emission_is_its_own_group(monkeypatch):
    from ies_bake.scene import materials

    ceiling = instance(unit_uv_quad("ceiling", (-1, 1, -1), (2, 0, 0), (0, 0, 2)), node=1)
    floor = instance(unit_uv_quad("floor", (-1, 0, 1), (2, 0, 0), (0, 0, -2)), node=0)

    def emissive(scene_, index, texels, *, default_albedo=0.5, albedo=None):
        k = len(texels)
        emi = np.full((k, 3), 20.0 if scene_.instances[index].name == "ceiling" else 0.0, np.float32)
        return np.full((k, 3), 0.5, np.float32), emi

    monkeypatch.setattr(materials, "surface_maps", emissive)
    lamp = light(isotropic_profile(5.0), (0.2, 0.5, 0.1), name="lamp")
    lamp.group = "lamp"
    settings = _settings(bounces=2, resolution=16)
    res = bake(scene([floor, ceiling], [lamp]), settings, progress=False)
    assert [g["name"] for g in res.report["light_groups"]] == ["lamp", "emissive"]
    only_emission = bake(scene([floor, ceiling], []), settings, progress=False)
    for r, e in zip(res.instances, only_emission.instances):
        g = _groups(res)[r.name]
        assert np.abs(g["emissive"] + g["lamp"] - r.irradiance).max() <= RTOL * r.irradiance.max()
        assert np.abs(g["emissive"] - e.irradiance).max() <= RTOL * r.irradiance.max()
        assert e.irradiance.max() > 0.1 * r.irradiance.max()       # emission is a sizeable part


def test_group_memory_and_viewer_limits_are_checked_before_baking(room):
    # 10 lightmaps of 256^2: 32 B a texel for the total (20 MiB), 7 groups x 24 B more (105 MiB)
    with pytest.raises(BakeError, match="7 light groups over 655,360 texels need about 125 MiB"):
        bake(str(room), _settings(resolution=256, light_groups="by-node", max_lightmap_mb=100), progress=False)
    bake(str(room), _settings(resolution=256, light_groups="none", max_lightmap_mb=100), progress=False)
    sc = load_scene(room)
    # 21 lights on 21 nodes (copies of the 7 at the same places): 21 groups by node
    sc.lights = [replace(l, name=f"{l.name}_{k}", node=100 + 10 * k + i) for k in range(3) for i, l in enumerate(sc.lights)]
    with pytest.raises(BakeError, match="the viewer mixes at most 15"):
        bake(sc, _settings(light_groups="by-node"), progress=False)
    assert bake(sc, _settings(light_groups="by-node", viewer=False), progress=False).report["light_groups"]


def test_cli_light_groups_flag(room, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["bake", str(room), "-o", str(out), "--resolution", "16", "--samples", "1", "--no-previews",
                 "--light-groups", "by-profile"]) == 0
    report = json.loads((out / "report.json").read_text())
    names = [g["name"] for g in report["light_groups"]]
    assert len(names) == 6 and all(g["source"] == "by-profile" for g in report["light_groups"])
    inst = report["instances"][0]
    assert sorted(inst["groups"]) == sorted(names) and "lux_avg" in inst["groups"][names[0]]
    assert {f"group.{n}" for n in names} <= set(read_exr(out / inst["exr"]).layers)
    with pytest.raises(SystemExit) as e:           # argparse: one usage line, exit status 2
        main(["bake", str(room), "-o", str(tmp_path / "bad"), "--light-groups", "by-colour"])
    assert e.value.code == 2 and "--light-groups" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["opencl", "numpy"])
def test_gather_groups_traces_once_and_looks_up_every_atlas(kind):
    from ies_bake.device import bounce_twin
    from ies_bake.device.bounce import OpenCLBounce
    from ies_bake.device.runner import Runner
    from ies_bake.indirect.qmc import point_keys, sobol_2d

    rng = np.random.default_rng(5)
    lk = 5
    pos, geo, tri, tri_map, info, atlas = _bounce_tables(rng, 200)
    key = point_keys(1, np.arange(200))
    other = rng.uniform(0, 3, atlas.shape).astype(np.float32)
    sob = sobol_2d(1 << (lk - 1))
    backend = OpenCLBounce(Runner("auto"), sob, lk) if kind == "opencl" else bounce_twin.BounceTwin(sob, lk)
    backend.set_scene(tri, tri_map, info)
    traced = []

    def trace(org, dirs):            # a fixed pseudo-random hit per ray, the same for every call
        traced.append(org.shape[0])
        return (np.arange(org.shape[0]) * 7919 % (tri.shape[0] + 5) - 5).astype(np.int32)

    backend.set_atlas(atlas, [other, atlas + other])
    both = backend.gather_groups(pos, geo, key, 1, 1e-3, np.zeros(3), trace)
    assert traced == [200 << lk] and both.shape == (3, 200, 8)     # one trace for the total and every group
    for a, want in ((atlas, both[0]), (other, both[1])):
        backend.set_atlas(a)
        assert np.array_equal(backend.gather(pos, geo, key, 1, 1e-3, np.zeros(3), trace), want)
    # light is linear: the atlas of the sum gives the sum of the means (float32 rounding)
    assert np.abs(both[2, :, :3] - both[0, :, :3] - both[1, :, :3]).max() <= RTOL * both[2, :, :3].max()
    backend.close()


def test_group_layers_do_not_depend_on_tiles_or_threads(room):
    settings = _settings(bounces=1, light_groups="by-profile")
    a = _groups(bake(str(room), settings, progress=False))
    b = _groups(bake(str(room), replace(settings, tile_size=256, threads=1), progress=False))
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].keys() == b[name].keys()
        assert all(np.array_equal(a[name][g], b[name][g]) for g in a[name])

"""The built-in demo: its profiles are what the generator writes, and its bake makes physical sense."""
from __future__ import annotations

import json

import numpy as np
import pytest

from ies_bake import BakeSettings, bake
from ies_bake.demo import LUMINAIRES, TABLE_CENTER, build_demo_scene, run_demo
from ies_bake.demo.profiles import DEMO_PROFILES, profile_dir, write_demo_profiles
from ies_bake.photometry import read_ies
from ies_bake.scene import load_scene


def test_shipped_profiles_are_exactly_what_the_generator_writes(tmp_path):
    for path in write_demo_profiles(tmp_path):
        assert path.read_bytes() == (profile_dir() / path.name).read_bytes(), path.name


def test_demo_covers_the_required_photometric_cases():
    seen = {}
    for name in DEMO_PROFILES:
        p = read_ies(profile_dir() / name)
        seen[name] = (p.version, p.photometric_type, p.symmetry)
    cases = set(seen.values())
    assert ("LM-63-1995", "C", "bilateral_90_270") in cases
    assert any(t == "B" for _, t, _ in cases)
    assert any(t == "C" and s == "rotational" for _, t, s in cases)
    assert any(t == "C" and s == "bilateral_0_180" for _, t, s in cases)
    assert any(t == "C" and s == "none" for _, t, s in cases)
    assert len(LUMINAIRES) >= 6


@pytest.fixture(scope="module")
def demo_scene(tmp_path_factory):
    return load_scene(build_demo_scene(tmp_path_factory.mktemp("demo") / "demo_room.glb"))


def _floor_lux_at(result, scene, x, z):
    """Baked floor lux at world (x, z): the floor's UVs are affine in x, z, so invert them."""
    inst = next(i for i in scene.instances if i.name == "floor")
    lm = result.instance("floor")
    p, uv = scene.origin + inst.positions.astype(np.float64), inst.uvs.astype(np.float64)   # world
    A = np.c_[p[:, [0, 2]], np.ones(len(p))]
    coef, *_ = np.linalg.lstsq(A, uv, rcond=None)
    u, v = np.array([x, z, 1.0]) @ coef
    return lm.irradiance[int(v * lm.height), int(u * lm.width)].mean()


def test_demo_bake_makes_physical_sense(demo_scene):
    settings = BakeSettings(texel_density=16, samples=1, previews=False)
    lit = bake(demo_scene, settings)
    unshadowed = bake(demo_scene, BakeSettings(texel_density=16, samples=1, previews=False, shadows=False,
                                               inside_rays=0))
    stats = {r["name"]: r for r in lit.report["instances"]}
    # a lit floor: tens to hundreds of lux from seven ~1000 lm luminaires in a 30 m^2 room
    assert 20 < stats["floor"]["lux_mean"] < 1000
    # the floor under the table is in its shadow: far below what the lights would give unshadowed
    cx, _, cz = TABLE_CENTER
    under = _floor_lux_at(lit, demo_scene, cx, cz)
    open_ = _floor_lux_at(unshadowed, demo_scene, cx, cz)
    assert open_ > 50 and under < 0.2 * open_
    # the wall-washer washes its (east) wall: brighter than every other wall on average
    walls = {n: s["lux_mean"] for n, s in stats.items() if n.startswith("wall_")}
    assert max(walls, key=walls.get) == "wall_east", walls
    # culling saved rays: back-facing pairs were never traced
    assert lit.report["pairs_culled"] > 0.2 * lit.report["pairs"]
    # and pairs proven unoccluded (exact culling) were never traced either
    assert lit.report["rays"] == (lit.report["pairs"] - lit.report["pairs_culled"]
                                  - lit.report["rays_saved_by_exact_culling"])


def test_run_demo_writes_every_output(tmp_path):
    report = run_demo(tmp_path / "out", BakeSettings(texel_density=8, samples=1))
    out = tmp_path / "out"
    assert (out / "demo_room.glb").is_file() and (out / "demo_room.baked.gltf").is_file()
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["pairs"] == report["pairs"]
    for inst in report["instances"]:
        assert (out / inst["exr"]).is_file()
        assert (out / f"{inst['name']}.png").is_file() and (out / f"{inst['name']}.lux.png").is_file()
    from ies_bake.outputs.exr import read_exr

    img = read_exr(out / "floor.exr")
    assert img.attributes["units"].startswith("lux")
    assert img.attributes["settings"]["samples"] == 1 and len(img.attributes["lights"]) == len(LUMINAIRES)
    assert img.rgb.dtype == np.float32 and img.alpha is not None
    assert 0.0 <= img.alpha.min() and img.alpha.max() == 1.0
    floor = next(i for i in report["instances"] if i["name"] == "floor")
    assert int((img.alpha > 0).sum()) == floor["texels_covered"]
    assert img.rgb[img.alpha > 0].mean() == pytest.approx(floor["lux_mean"], rel=1e-5)
    baked = json.loads((out / "demo_room.baked.gltf").read_text())
    assert "IESBAKE_lightmap" in baked["extensionsUsed"]
    assert "IESBAKE_lightmap" not in baked.get("extensionsRequired", [])

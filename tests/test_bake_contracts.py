"""Contracts between the bake's stages: the UV set the outputs name, the pooled OpenCL runner's
life cycle, and a failed bake that neither waits for nor leaks its BVH."""
from __future__ import annotations

import json
import threading

import numpy as np
import pytest

import ies_bake
from ies_bake import BakeSettings, bake
from ies_bake.device import runner as runner_mod
from ies_bake.errors import BakeError
from ies_bake.outputs.write import write_outputs
from ies_bake.photometry import isotropic_profile
from ies_bake.scene import load_scene, shapes
from ies_bake.scene.gltf_builder import GltfBuilder


def _floor_scene(path):
    """A 2 m floor quad with lightmap UVs in TEXCOORD_0 only, lit by an isotropic light."""
    floor = shapes.quads("floor", [((-1, 0, 1), (2, 0, 0), (0, 0, -2))])
    b = GltfBuilder()
    mesh = b.add_mesh(floor.positions, floor.normals, uv0=floor.uv1, indices=floor.indices, name="floor")
    b.add_node(mesh, name="floor")
    b.add_node(light=b.add_ies_profile(isotropic_profile(100.0)), translation=(0, 2, 0), name="lamp")
    b.add_scene([0, 1])
    b.write(path)
    return path


def test_outputs_name_the_uv_set_that_was_baked(tmp_path):
    scene = load_scene(_floor_scene(tmp_path / "floor.gltf"), uv_set=0)
    result = bake(scene, BakeSettings(resolution=8, samples=1, previews=False, device="numpy"))
    report = write_outputs(result, tmp_path / "out")
    assert report["uv_set"] == 0
    doc = json.loads((tmp_path / "out" / "floor.baked.gltf").read_text())
    ext = doc["nodes"][0]["extensions"]["IESBAKE_lightmap"]
    assert ext["texCoord"] == 0
    assert ies_bake.read_exr(tmp_path / "out" / "floor.exr").attributes["uv_set"] == 0
    assert any("settings.uv_set=1 does not apply" in w for w in report["warnings"])
    # the same file loaded through the settings names TEXCOORD_0 without a warning
    r2 = bake(tmp_path / "floor.gltf", BakeSettings(resolution=8, samples=1, previews=False, device="numpy",
                                                   uv_set=0))
    assert r2.report["uv_set"] == 0 and not any("uv_set" in w for w in r2.report["warnings"])


def test_pooled_runner_is_discarded_after_an_exception_and_bounded():
    runner_mod.release_pooled_runners()
    spec = "auto"
    with pytest.raises(RuntimeError, match="boom"):
        with runner_mod.pooled_runner(spec) as r:
            raise RuntimeError("boom")
    with runner_mod.pooled_runner(spec) as r2:
        assert r2 is not r and not r2.reused           # the failed runner never came back
    with runner_mod.pooled_runner(spec) as r3:
        assert r3 is r2 and r3.reused                  # a clean one did
    # hold more runners at once than the pool keeps: only POOL_LIMIT come back
    held = [runner_mod.pooled_runner(spec) for _ in range(runner_mod.POOL_LIMIT + 1)]
    for cm in held:
        cm.__enter__()
    for cm in held:
        cm.__exit__(None, None, None)
    assert runner_mod.release_pooled_runners() == runner_mod.POOL_LIMIT
    assert runner_mod.release_pooled_runners() == 0


def test_device_failure_neither_waits_for_nor_leaks_the_bvh(tmp_path, monkeypatch):
    import sys

    bake_mod = sys.modules["ies_bake.bake"]      # the package attribute is the function

    scene = load_scene(_floor_scene(tmp_path / "floor.gltf"), uv_set=0)
    release, closed, started = threading.Event(), threading.Event(), threading.Event()

    class SlowVisibility:
        def __init__(self, scene, threads=None):
            started.set()
            # a long BVH build: the bake must fail without waiting for it (60 s is a hang guard)
            assert release.wait(60.0), "the failed bake waited for the BVH build"

        def close(self):
            closed.set()

    def broken_backend(*args, **kwargs):
        assert started.wait(30.0)                      # the build is under way
        raise BakeError(None, "--device", "no such device")

    monkeypatch.setattr(bake_mod, "EmbreeVisibility", SlowVisibility)
    monkeypatch.setattr(bake_mod, "make_backend", broken_backend)
    with pytest.raises(BakeError, match="no such device"):
        bake(scene, BakeSettings(resolution=8, samples=1, device="numpy"))
    assert not closed.is_set()           # still building when bake() returned
    release.set()
    assert closed.wait(30.0), "the visibility object built after the failure was never closed"


def test_too_many_profile_floats_is_a_clean_error():
    from ies_bake.device.pack import pack_lights
    from ies_bake.scene import Light

    # a grid of 2^31 floats without the memory: every element is the same float
    big = np.lib.stride_tricks.as_strided(np.zeros(1, np.float32), shape=(1 << 31,), strides=(0,))

    class Grid:
        resolution = 8
        values = big

    lamp = Light("lamp", 0, 0, np.zeros(3), np.eye(3), isotropic_profile(1.0), 0, 1.0, np.ones(3))
    with pytest.raises(BakeError, match="--profile-resolution"):
        pack_lights([lamp], lambda l: Grid)


def test_raster_and_visibility_face_normals_agree_bit_for_bit():
    # one rule (scene.geometry.face_normals): a sample's geometric normal is exactly the face normal
    # the inside test compares rays against, for every triangle, at any position magnitude
    from ies_bake.raster import rasterize
    from ies_bake.scene import Instance, Scene
    from ies_bake.visibility import BruteForceVisibility

    rng = np.random.default_rng(5)
    n = 40
    uv = rng.uniform(0, 1, (3 * n, 2)).astype(np.float32)
    pos = (rng.normal(size=(3 * n, 3)) * 7.0 + 1234.5).astype(np.float32)
    tri = np.arange(3 * n, dtype=np.uint32).reshape(n, 3)
    inst = Instance("soup", 0, 0, np.eye(4), pos, np.tile(np.float32([0, 0, 1]), (3 * n, 1)), uv, tri)
    tex = rasterize(inst, 32, 32, 2)
    vis = BruteForceVisibility(Scene(None, [inst], [], []))
    expect = vis.face_normals.astype(np.float32)[tex.triangle]
    assert len(tex) > 100
    assert np.array_equal(tex.geo_normals.view(np.uint32), expect.view(np.uint32))

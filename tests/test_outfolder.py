"""The output folder as one unit: umask, crash safety (a subprocess killed at named points), distinct
names, re-bake naming, the no-lights warning, and the CLI's plain errors for bad -o / formats."""
from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from ies_bake import atomic
from ies_bake.bake import bake
from ies_bake.outputs.exr import read_exr, write_exr
from ies_bake.outputs.folder import MARKER, check_target
from ies_bake.outputs.write import baked_stem, plan_names, write_outputs
from ies_bake.photometry.profile import isotropic_profile
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.settings import BakeSettings

from bake_helpers import DOWN_FRAME, instance, light, scene, unit_uv_quad

REPO = Path(__file__).resolve().parents[1]
FAST = BakeSettings(resolution=16, samples=1, device="numpy", inside_rays=0)


def _quad_scene(names=("floor",), multiplier=1.0, lights=True):
    insts = [instance(unit_uv_quad(n, (-1 + 0.01 * i, 0, 1), (2, 0, 0), (0, 0, -2)), name=n, node=i)
             for i, n in enumerate(names)]
    ls = [light(isotropic_profile(100.0), (0, 2, 0), DOWN_FRAME, multiplier=multiplier)] if lights else []
    return scene(insts, ls)


def cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "ies_bake.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300, env=env)


def _one_line_error(r, *needles):
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# --------------------------------------------------------------------------------------------
# umask


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_files_and_folder_follow_the_umask(tmp_path, mask):
    result = bake(_quad_scene(), FAST)
    old = os.umask(mask)
    try:
        write_outputs(result, tmp_path / "out")
        atomic.write_bytes(tmp_path / "single.bin", b"x")
    finally:
        os.umask(old)
    out = tmp_path / "out"
    files = [p for p in out.iterdir()] + [tmp_path / "single.bin"]
    assert {p.name for p in out.iterdir()} >= {"floor.exr", "floor.png", "floor.lux.png", "report.json", MARKER}
    for p in files:
        assert p.stat().st_mode & 0o777 == 0o666 & ~mask, p
    assert out.stat().st_mode & 0o777 == 0o777 & ~mask


# --------------------------------------------------------------------------------------------
# crash safety

_CHILD = r"""
import sys
sys.path.insert(0, {tests!r})
from bake_helpers import DOWN_FRAME, instance, light, scene, unit_uv_quad
from ies_bake.bake import bake
from ies_bake.outputs import folder
from ies_bake.outputs.write import write_outputs
from ies_bake.photometry.profile import isotropic_profile
from ies_bake.settings import BakeSettings
if {no_exchange!r}:
    folder.exchange = lambda a, b: False
mult = float(sys.argv[1])
insts = [instance(unit_uv_quad(n, (-1, 0, 1), (2, 0, 0), (0, 0, -2)), name=n, node=i)
         for i, n in enumerate(["a", "b", "c"])]
s = scene(insts, [light(isotropic_profile(100.0), (0, 2, 0), DOWN_FRAME, multiplier=mult)])
write_outputs(bake(s, BakeSettings(resolution=16, samples=1, device="numpy", inside_rays=0)), sys.argv[2])
"""


def _run_child(out, mult, hook=None, no_exchange=False):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("IES_BAKE_TEST_HOOK", None)
    if hook:
        env["IES_BAKE_TEST_HOOK"] = hook
    code = _CHILD.format(tests=str(REPO / "tests"), no_exchange=no_exchange)
    return subprocess.run([sys.executable, "-c", code, str(mult), str(out)], env=env, capture_output=True,
                          text=True, timeout=300)


def _complete_set(out: Path) -> float:
    """The light multiplier of the one complete set in ``out``; fails on any mixture."""
    report = json.loads((out / "report.json").read_text())
    mult = report["lights"][0]["multiplier"]
    expect = {MARKER, "report.json", "report.html"} | {f"{n}{ext}" for n in "abc" for ext in (".exr", ".png", ".lux.png")}
    assert {p.name for p in out.iterdir()} == expect
    assert json.loads((out / MARKER).read_text())["state"] == "complete"
    for n in "abc":
        img = read_exr(out / f"{n}.exr")
        assert img.attributes["lights"][0]["multiplier"] == mult       # every file of the same bake
        # lux scale with the multiplier: E = 100 cd * mult / 2^2 at the centre, cos^3 falloff
        assert img.rgb.max() == pytest.approx(25.0 * mult, rel=0.02)
    return mult


def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(out.name + "."))


@pytest.mark.parametrize("point, expect_new", [("staged", False), ("written-2", False), ("written-7", False),
                                               ("complete", False), ("swapped", True)])
def test_a_crash_leaves_the_previous_or_the_new_complete_set(tmp_path, point, expect_new):
    out = tmp_path / "out"
    r = _run_child(out, 1.0)
    assert r.returncode == 0, r.stderr
    assert _complete_set(out) == 1.0
    r = _run_child(out, 3.0, hook=f"{point}=exit")
    assert r.returncode == 70, r.stderr                 # it died at the point, like kill -9
    assert _complete_set(out) == (3.0 if expect_new else 1.0)
    assert _leftovers(out)                              # the crash left its staging or old folder
    r = _run_child(out, 2.0)                            # the next run cleans up
    assert r.returncode == 0, r.stderr
    assert _complete_set(out) == 2.0 and _leftovers(out) == []


def test_crash_between_the_two_renames_is_recovered(tmp_path):
    """Without RENAME_EXCHANGE OUT is briefly absent; the next run puts the new complete set in place."""
    out = tmp_path / "out"
    assert _run_child(out, 1.0).returncode == 0
    r = _run_child(out, 3.0, hook="aside=exit", no_exchange=True)
    assert r.returncode == 70, r.stderr
    assert not out.exists() and len(_leftovers(out)) == 2
    from ies_bake.outputs.folder import recover

    recover(out)
    assert _complete_set(out) == 3.0 and _leftovers(out) == []
    assert _run_child(out, 2.0, no_exchange=True).returncode == 0
    assert _complete_set(out) == 2.0 and _leftovers(out) == []


def test_a_failed_write_keeps_the_previous_set_and_foreign_folders_are_refused(tmp_path):
    out = tmp_path / "out"
    write_outputs(bake(_quad_scene(), FAST), out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    result = bake(_quad_scene(multiplier=2.0), FAST)
    result.instances[0].irradiance = result.instances[0].irradiance[..., :2]      # the EXR writer refuses it
    with pytest.raises(ValueError):
        write_outputs(result, out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before and _leftovers(out) == []
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.txt").write_text("not yours")
    from ies_bake.errors import BakeError

    with pytest.raises(BakeError, match="did not write"):
        write_outputs(bake(_quad_scene(), FAST), mine)
    assert (mine / "thesis.txt").read_text() == "not yours"


# --------------------------------------------------------------------------------------------
# names


def test_plan_names_are_distinct_ignoring_case():
    plan = plan_names(["a", "a.lux", "A_1", "report"], taken=["report.json", "scene.baked.gltf"])
    files = [f.lower() for p in plan for f in p]
    assert len(files) == len(set(files)) and "report.json" not in files
    assert plan[0] == ("a.exr", "a.png", "a.lux.png")
    assert plan[1][1] != "a.lux.png"                        # would overwrite a's false-colour map
    assert plan_names(["a.lux", "a"])[1][0] == "a_1.exr"    # the same rule in the other order


def test_colliding_instance_names_and_copied_textures_get_distinct_files(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    b = GltfBuilder()
    for i, n in enumerate(["floor", "floor.lux"]):
        q = unit_uv_quad(n, (-1 + 2.5 * i, 0, 1), (2, 0, 0), (0, 0, -2))
        b.add_node(b.add_mesh(q.positions, q.normals, uv0=q.uv0, uv1=q.uv1, indices=q.indices), name=n)
    b.add_node(name="lamp", translation=(0, 2, 0), rotation=(-0.7071068, 0, 0, 0.7071068),
               light=b.add_ies_profile(isotropic_profile(100.0), embed="bufferView"))
    b.add_scene([0, 1, 2])
    b.write(src / "room.gltf")
    doc = json.loads((src / "room.gltf").read_text())
    doc["images"] = [{"uri": "floor.png"}]                  # a texture named like floor's preview
    (src / "room.gltf").write_text(json.dumps(doc))
    (src / "floor.png").write_bytes(b"\x89PNG texture bytes")
    report = write_outputs(bake(src / "room.gltf", FAST), tmp_path / "out")
    out = tmp_path / "out"
    exrs = [i["exr"] for i in report["instances"]]
    assert exrs == ["floor.exr", "floor.lux_1.exr"]         # floor.lux.png is floor's false-colour map
    for inst in report["instances"]:
        assert read_exr(out / inst["exr"]).attributes["instance"] == inst["name"]
        assert all(p.endswith(".png") for p in inst["previews"])
    previews = [p for i in report["instances"] for p in i["previews"]]
    assert len(set(previews)) == 4
    baked = json.loads((out / "room.baked.gltf").read_text())
    tex = baked["images"][0]["uri"]
    assert tex not in previews and (out / tex).read_bytes() == b"\x89PNG texture bytes"
    assert (out / "floor.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"      # the preview kept its name
    lm = {n["name"]: n["extensions"]["IESBAKE_lightmap"]["uri"] for n in baked["nodes"] if "mesh" in n}
    assert lm == {i["name"]: i["exr"] for i in report["instances"]}


def test_rebaking_a_baked_file_keeps_one_baked_suffix(tmp_path):
    assert baked_stem("scene") == "scene.baked" and baked_stem("scene.baked") == "scene.baked"
    assert baked_stem("scene.BAKED.baked") == "scene.baked" and baked_stem(".baked") == ".baked.baked"
    b = GltfBuilder()
    q = unit_uv_quad("floor", (-1, 0, 1), (2, 0, 0), (0, 0, -2))
    b.add_node(b.add_mesh(q.positions, q.normals, uv0=q.uv0, uv1=q.uv1, indices=q.indices), name="floor")
    b.add_node(name="lamp", translation=(0, 2, 0), rotation=(-0.7071068, 0, 0, 0.7071068),
               light=b.add_ies_profile(isotropic_profile(100.0), embed="bufferView"))
    b.add_scene([0, 1])
    b.write(tmp_path / "scene.glb")
    write_outputs(bake(tmp_path / "scene.glb", FAST), tmp_path / "one")
    write_outputs(bake(tmp_path / "one" / "scene.baked.gltf", FAST), tmp_path / "two")
    assert sorted(p.name for p in (tmp_path / "two").glob("*.gltf")) == ["scene.baked.gltf"]


# --------------------------------------------------------------------------------------------
# no lights, CLI errors


def test_no_lights_bakes_zeros_with_a_warning(tmp_path):
    b = GltfBuilder()
    q = unit_uv_quad("floor", (-1, 0, 1), (2, 0, 0), (0, 0, -2))
    b.add_node(b.add_mesh(q.positions, q.normals, uv0=q.uv0, uv1=q.uv1, indices=q.indices), name="floor")
    b.add_scene([0])
    b.write(tmp_path / "dark.glb")
    r = cli("bake", tmp_path / "dark.glb", "-o", tmp_path / "out", "--resolution", "16", "--samples", "1")
    assert r.returncode == 0, r.stderr
    assert "warning: the scene has no lights" in r.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert any("no lights" in w for w in report["warnings"])
    img = read_exr(tmp_path / "out" / "floor.exr")
    assert img.alpha.max() == 1.0 and np.all(img.rgb == 0.0)


def test_output_that_is_a_file_and_unsupported_formats_exit_2(tmp_path):
    f = tmp_path / "taken.txt"
    f.write_text("x")
    scene_file = tmp_path / "s.glb"
    scene_file.write_bytes(b"")
    _one_line_error(cli("bake", scene_file, "-o", f), "taken.txt", "is a file, not a folder")
    with pytest.raises(Exception, match="is a file"):
        check_target(f)
    for ext in (".fbx", ".blend", ""):
        m = tmp_path / f"model{ext}"
        m.write_bytes(b"x")
        line = _one_line_error(cli("bake", m, "-o", tmp_path / "o"), f"model{ext}", "supported")
        assert ".gltf" in line and ".obj" in line and ".3mf" in line
    obj = tmp_path / "m.obj"
    obj.write_text("v 0 0 0\n")
    _one_line_error(cli("bake", obj, "-o", tmp_path / "o"), "m.obj", "--lights")


# --------------------------------------------------------------------------------------------
# speed knobs that must not change bytes


def test_exr_bytes_do_not_depend_on_openexr_threads(tmp_path):
    import OpenEXR

    rng = np.random.default_rng(1)
    rgb = rng.random((300, 200, 3), dtype=np.float32)
    old = OpenEXR.global_thread_count()
    try:
        data = []
        for n in (0, 2):
            OpenEXR.set_global_thread_count(n)
            write_exr(tmp_path / f"t{n}.exr", rgb, rgb[..., 0], attributes={"k": 1})
            data.append((tmp_path / f"t{n}.exr").read_bytes())
    finally:
        OpenEXR.set_global_thread_count(old)
    assert data[0] == data[1]


@pytest.mark.parametrize("no_exchange", [False, True])
def test_a_failed_swap_keeps_the_previous_set_leaves_no_staging_and_names_out(tmp_path, monkeypatch, no_exchange):
    """The final rename fails (an immutable folder, as `chattr +i` makes it): OUT keeps the
    previous set, the staged one is removed (it was left beside OUT), and the error names OUT
    (it named the staging folder)."""
    from ies_bake.outputs import folder

    out = tmp_path / "out"
    write_outputs(bake(_quad_scene(names=tuple("abc")), FAST), out)
    before = _complete_set(out)
    real = os.rename

    def refuse(src, dst, *a, **k):      # the staged set cannot move in; moving OUT aside and back can
        if Path(src).name.startswith("out.tmp-"):
            raise PermissionError(1, "Operation not permitted", str(src), None, str(dst))
        return real(src, dst, *a, **k)

    monkeypatch.setattr(folder.os, "rename", refuse)
    monkeypatch.setattr(folder, "exchange", (lambda a, b: (_ for _ in ()).throw(PermissionError(1, "Operation not permitted", str(a))))
                        if not no_exchange else (lambda a, b: False))
    with pytest.raises(OSError) as info:
        write_outputs(bake(_quad_scene(names=tuple("abc"), multiplier=2.0), FAST), out)
    assert info.value.filename == str(out) and "tmp-" not in str(info.value)
    assert _complete_set(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_an_unwritable_folder_names_the_file_not_its_temporary(tmp_path, monkeypatch):
    def refuse(folder, name):
        raise PermissionError(1, "Operation not permitted", str(folder / f".{name}.1234.tmp"))

    monkeypatch.setattr(atomic, "_create", refuse)
    with pytest.raises(OSError) as info:
        atomic.write_bytes(tmp_path / "x.ldt", b"data")
    assert info.value.filename == str(tmp_path / "x.ldt")

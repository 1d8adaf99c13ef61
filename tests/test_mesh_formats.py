"""Mesh files through trimesh: an OBJ made with trimesh (floor quad + box) lit by a lights.json
downlight bakes the closed-form illuminance; lights.json mistakes name the file and JSON pointer."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ies_bake.errors import BakeError
from ies_bake.outputs.exr import read_exr
from ies_bake.photometry import make_profile, write_ies
from ies_bake.scene.mesh_formats import load_mesh_scene, read_lights

trimesh = pytest.importorskip("trimesh")

H = 2.5          # light height above the floor, metres
I0 = 800.0       # candela straight down


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("IES_BAKE_CACHE", str(tmp_path / "uvcache"))


def _obj(tmp_path):
    """floor: 4 x 4 m quad at z = 0 (Z up) with UVs u = (x + 2) / 4, v = (y + 2) / 4 (OBJ, v up);
    box: 0.5 m cube standing on the floor at (1.2, 1.2), no UVs and no normals."""
    floor = trimesh.Trimesh(vertices=[[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], faces=[[0, 1, 2], [0, 2, 3]],
                            process=False)
    floor.visual = trimesh.visual.TextureVisuals(uv=(floor.vertices[:, :2] + 2) / 4)
    box = trimesh.creation.box((0.5, 0.5, 0.5))
    box.apply_translation((1.2, 1.2, 0.25))
    s = trimesh.Scene()
    s.add_geometry(floor, geom_name="floor", node_name="floor")
    s.add_geometry(box, geom_name="box", node_name="box")
    path = tmp_path / "room.obj"
    s.export(path, include_normals=False)
    return path


def _lights(tmp_path, **over):
    v = np.linspace(0, 180, 37)
    write_ies(make_profile(v, [0.0], [np.full(v.shape, I0)]), tmp_path / "profiles" / "iso.ies")
    light = {"name": "down", "position": [0.0, 0.0, H], "rotation": [0, 0, 0, 1], "profile": "profiles/iso.ies",
             "multiplier": 1.0, "color": [1, 1, 1], **over}
    path = tmp_path / "lights.json"
    path.write_text(json.dumps({"lights": [light]}))
    return path


def test_obj_with_lights_json_bakes_the_inverse_square_law(tmp_path):
    (tmp_path / "profiles").mkdir()
    obj, lights = _obj(tmp_path), _lights(tmp_path)
    scene = load_mesh_scene(obj, lights)
    names = sorted(i.name for i in scene.instances)
    assert len(scene.instances) == 2 and any("floor" in n for n in names), names
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(obj), "--lights", str(lights), "-o", str(out),
                        "--resolution", "64", "--samples", "1", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    floor = next(i for i in report["instances"] if "floor" in i["name"])
    img = read_exr(out / floor["exr"])
    # texel (row, col) centre: u = (col + .5) / 64 -> x = 4u - 2; glTF v = 1 - OBJ v -> y = 2 - 4 v
    rows, cols = np.mgrid[0:64, 0:64]
    x = 4 * (cols + 0.5) / 64 - 2
    y = 2 - 4 * (rows + 0.5) / 64
    r2 = x ** 2 + y ** 2 + H ** 2
    expect = I0 * H / r2 ** 1.5                     # E = I cos(theta) / d^2, cos(theta) = H / d
    near = (np.abs(x) < 0.5) & (np.abs(y) < 0.5)    # under the light, away from the box
    got = img.rgb[..., 1]
    assert got[near] == pytest.approx(expect[near], rel=2e-3)
    assert got[near].max() == pytest.approx(I0 / H ** 2, rel=5e-3)
    # the box shadows the floor behind it (seen from the light): the texel at (1.7, 1.7) is dark
    shadow = (np.abs(x - 1.6) < 0.05) & (np.abs(y - 1.6) < 0.05)
    assert got[shadow].max() < 0.05 * expect[shadow].min()
    box = next(i for i in report["instances"] if "box" in i["name"])
    assert box["lux_max"] > 0 and box["texels_covered"] > 0      # generated UVs were baked
    assert any("xatlas" in w for w in report["warnings"])


@pytest.mark.parametrize("change, pointer, words", [
    ({"position": [0, 0]}, "/lights/0/position", "3 numbers"),
    ({"profile": "missing.ies"}, "/lights/0/profile", "not found"),
    ({"profile": "../outside.ies"}, "/lights/0/profile", "outside"),
    ({"multiplier": -1}, "/lights/0/multiplier", ">= 0"),
    ({"colour": [1, 1, 1]}, "/lights/0/colour", "unknown key"),
    ({"rotation": [0, 0, 0, 0]}, "/lights/0/rotation", "zero length"),
])
def test_lights_json_errors_name_the_file_and_pointer(tmp_path, change, pointer, words):
    (tmp_path / "profiles").mkdir()
    path = _lights(tmp_path, **change)
    with pytest.raises(BakeError) as e:
        read_lights(path)
    assert e.value.path == str(path) and e.value.where == pointer and words in e.value.reason
    r = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(_obj(tmp_path)), "--lights", str(path),
                        "-o", str(tmp_path / "o")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and pointer in r.stderr and "lights.json" in r.stderr


def test_a_non_finite_vertex_is_refused_naming_the_file_and_vertex(tmp_path):
    """As the glTF reader refuses them (a NaN once reached the lightmap sizing: an internal error)."""
    (tmp_path / "profiles").mkdir()
    lights = _lights(tmp_path)
    obj = tmp_path / "nan.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    r = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(obj), "--lights", str(lights), "-o",
                        str(tmp_path / "out"), "--resolution", "16"], capture_output=True, text=True, timeout=300)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "nan.obj" in err[0] and "vertex 2" in err[0] and "non-finite position" in err[0]


@pytest.mark.parametrize("kind", ["fifo", "deep"])
def test_lights_and_grids_files_that_are_fifos_or_too_deep_are_clean_errors(tmp_path, kind):
    """A FIFO once blocked forever, a deeply nested file was a RecursionError (internal error)."""
    import os

    from ies_bake.analysis.grids import read_grids

    bad = tmp_path / f"bad.{kind}.json"
    if kind == "fifo":
        os.mkfifo(bad)
    else:
        bad.write_text("[" * 100_000 + "]" * 100_000)
    for read in (lambda p: read_lights(p), lambda p: read_grids(p, 0.25)):
        with pytest.raises(BakeError) as info:
            read(bad)
        msg = str(info.value)
        assert str(bad) in msg and ("FIFO" in msg if kind == "fifo" else "nested too deeply" in msg), msg

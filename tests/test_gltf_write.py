"""The writers: GltfBuilder output and write_baked_gltf (self-contained folder, IESBAKE_lightmap,
generated UVs carried in new accessors), checked by reading back and by the Khronos glTF-Validator
(npm gltf-validator, installed once into a cache folder; skipped when node/npm or the network
are missing)."""
from __future__ import annotations

import copy
import json
import math
import os
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

import ies_bake.scene.uvgen as uvgen
from ies_bake.scene.gltf_format import ARRAY_BUFFER, LIGHTMAP_EXTENSION
from ies_bake.scene.accessors import read_accessor
from ies_bake.scene.gltf_read import read_asset
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.scene.gltf_baked import write_baked_gltf
from ies_bake.photometry import isotropic_profile, make_profile, write_ies
from ies_bake.scene import load_scene

VALIDATOR_VERSION = "2.0.0-dev.3.10"
HERE = Path(__file__).resolve().parent
S = 2 ** -0.5
QUAD_P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
QUAD_T = np.array([[0, 1, 2], [0, 2, 3]])
BOX_P = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float32)
BOX_T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("IES_BAKE_CACHE", str(tmp_path / "uvcache"))
    uvgen.clear_memo()


@pytest.fixture(scope="session")
def validator():
    """A function path -> report dict, running tests/gltf_validator.js under node."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if not node or not npm:
        pytest.skip("node and npm are needed to run the Khronos glTF-Validator")
    prefix = Path(os.environ.get("IES_BAKE_TEST_CACHE") or Path.home() / ".cache" / "ies_bake-test")
    pkg = prefix / "node_modules" / "gltf-validator" / "package.json"
    installed = pkg.is_file() and json.loads(pkg.read_text()).get("version") == VALIDATOR_VERSION
    if not installed:
        prefix.mkdir(parents=True, exist_ok=True)
        try:
            r = subprocess.run([npm, "install", "--prefix", str(prefix), "--no-audit", "--no-fund",
                                f"gltf-validator@{VALIDATOR_VERSION}"], capture_output=True, text=True, timeout=180)
        except (OSError, subprocess.TimeoutExpired) as e:
            pytest.skip(f"npm install gltf-validator failed (offline?): {e}")
        if r.returncode != 0 or not pkg.is_file():
            pytest.skip(f"npm install gltf-validator failed (offline?): {r.stderr.strip()[-300:]}")
    env = {**os.environ, "NODE_PATH": str(prefix / "node_modules")}

    def run(path) -> dict:
        r = subprocess.run([node, str(HERE / "gltf_validator.js"), str(path)], capture_output=True, text=True,
                           env=env, timeout=60)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)

    return run


def _problems(report):
    return [(m["code"], m.get("pointer"), m["message"]) for m in report["messages"] if m["severity"] <= 1]


def _png_1x1() -> bytes:
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00\xff\x80\x00")) + chunk(b"IEND", b""))


def _rich_builder() -> GltfBuilder:
    b = GltfBuilder()
    n = np.tile(np.float32([0, 0, 1]), (4, 1))
    floor = b.add_mesh(QUAD_P * 4, n, uv0=QUAD_P[:, :2], uv1=QUAD_P[:, :2], indices=QUAD_T, name="floor")
    strip = b.add_mesh(QUAD_P[[0, 1, 3, 2]], None, uv0=QUAD_P[[0, 1, 3, 2], :2], uv1=QUAD_P[[0, 1, 3, 2], :2],
                       mode=5, name="strip")
    qp = np.round(QUAD_P * 32767).astype(np.int16)
    pa = b.add_accessor(qp, normalized=True, target=ARRAY_BUFFER, min_max=True)
    pos, nrm, uv = b.add_interleaved([QUAD_P, n, QUAD_P[:, :2]], min_max=[True, False, False])
    sp = b.add_accessor(QUAD_P, target=ARRAY_BUFFER, min_max=True, sparse=(np.array([2]), np.array([[2, 2, 0]], np.float32)))
    mixed = b.add_mesh(primitives=[b.add_primitive(attributes={"POSITION": pa, "TEXCOORD_0": uv, "TEXCOORD_1": uv},
                                                   indices=QUAD_T, index_component_type=5121),
                                   b.add_primitive(attributes={"POSITION": pos, "NORMAL": nrm, "TEXCOORD_0": uv,
                                                               "TEXCOORD_1": uv}, indices=QUAD_T),
                                   b.add_primitive(attributes={"POSITION": sp, "TEXCOORD_0": uv, "TEXCOORD_1": uv},
                                                   indices=QUAD_T)], name="mixed")
    a = b.add_node(floor, name="Floor")
    c = b.add_node(strip, name="Strip", matrix=np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1.0]]))
    d = b.add_node(mixed, name="Mixed", rotation=(0, 0, S, S), scale=(2, 2, 2))
    l0 = b.add_ies_profile(isotropic_profile(100.0), embed="bufferView", name="iso")
    l1 = b.add_ies_profile(make_profile([0, 45, 90], [0], [[10, 5, 0]]), embed="data_uri")
    l2 = b.add_ies_profile(isotropic_profile(3.0), embed="file", filename="lamp.ies")
    pt = b.add_punctual_light("spot", intensity=40, inner_cone_angle=0.1, outer_cone_angle=0.5, range=8)
    lamps = [b.add_node(light=l, translation=(i, 0, 3), multiplier=1.5, color=(1, 0.9, 0.8)) for i, l in enumerate((l0, l1, l2))]
    lamps.append(b.add_node(punctual_light=pt, translation=(0, 0, 4)))
    root = b.add_node(children=[a, c, d, *lamps], name="root")
    b.add_scene([root])
    return b


def test_builder_document_structure(tmp_path):
    b = _rich_builder()
    b.write(tmp_path / "r.gltf")
    doc = json.loads((tmp_path / "r.gltf").read_text())
    assert doc["asset"]["version"] == "2.0"
    assert {"EXT_lights_ies", "KHR_lights_punctual", "KHR_mesh_quantization"} <= set(doc["extensionsUsed"])
    assert doc["extensionsRequired"] == ["KHR_mesh_quantization"]
    assert all(bv["byteOffset"] % 4 == 0 for bv in doc["bufferViews"])
    pos_accessors = {p["attributes"]["POSITION"] for m in doc["meshes"] for p in m["primitives"]}
    for k in pos_accessors:
        assert "min" in doc["accessors"][k] and "max" in doc["accessors"][k]
    assert doc["accessors"][0]["min"] == [0, 0, 0] and doc["accessors"][0]["max"] == [4, 4, 0]
    idx = doc["meshes"][0]["primitives"][0]["indices"]
    assert doc["bufferViews"][doc["accessors"][idx]["bufferView"]]["target"] == 34963
    assert doc["bufferViews"][doc["accessors"][0]["bufferView"]]["target"] == 34962
    assert (tmp_path / "lamp.ies").is_file() and (tmp_path / "r.bin").stat().st_size == doc["buffers"][0]["byteLength"]
    assert not list(tmp_path.glob(".*tmp"))                        # atomic writes leave no temp files
    s = load_scene(tmp_path / "r.gltf")
    assert [i.name for i in s.instances] == ["Floor", "Strip", "Mixed"] and len(s.lights) == 4
    np.testing.assert_allclose(s.origin + s.instances[1].positions, [[1, 2, 3], [1, 3, 3], [0, 2, 3], [0, 3, 3]],
                               atol=1e-6)


@pytest.mark.parametrize("name, embed", [("r.gltf", False), ("e.gltf", True), ("r.glb", False)])
def test_builder_output_passes_the_validator(tmp_path, validator, name, embed):
    _rich_builder().write(tmp_path / name, embed_buffers=embed)
    report = validator(tmp_path / name)
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, _problems(report)


def _source_asset(folder: Path, outside: Path) -> Path:
    """A .gltf with an external .bin, an image under tex/, an IES file under ies/, an IES file
    outside the folder (allowed with allow_external) and one in a bufferView."""
    b = GltfBuilder()
    n = np.tile(np.float32([0, 0, 1]), (4, 1))
    m = b.add_mesh(primitives=[dict(positions=QUAD_P * 3, normals=n, uv0=QUAD_P[:, :2], uv1=QUAD_P[:, :2],
                                    indices=QUAD_T, material=0)], name="floor")
    b.json["images"] = [{"uri": "tex/albedo%201.png"}]
    b.json["textures"] = [{"source": 0}]
    b.json["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    f1 = b.add_node(m, name="Floor")
    f2 = b.add_node(m, name="Floor", translation=(0, 0, 1))
    l0 = b.add_ies_profile(isotropic_profile(10.0))
    b.add_ies_profile(isotropic_profile(20.0), embed="file", filename="lamp.ies")
    b.add_node(light=l0, translation=(1, 1, 2), name="lamp0")
    b.add_node(light=1, translation=(1, 1, 2), name="lamp1")
    b.add_node(light=2, translation=(2, 1, 2), name="lamp2")
    b.json["extensions"]["EXT_lights_ies"]["lights"].append({"uri": "../outside/far.ies", "name": "far"})
    b.json["nodes"][f1]["extras"] = {"keep": 1}
    b.write(folder / "src.gltf")
    (folder / "ies").mkdir()
    os.replace(folder / "lamp.ies", folder / "ies" / "lamp.ies")
    doc = json.loads((folder / "src.gltf").read_text())
    doc["extensions"]["EXT_lights_ies"]["lights"][1]["uri"] = "ies/lamp.ies"
    (folder / "src.gltf").write_text(json.dumps(doc))
    (folder / "tex").mkdir()
    (folder / "tex" / "albedo 1.png").write_bytes(_png_1x1())
    outside.mkdir(exist_ok=True)
    write_ies(isotropic_profile(30.0), outside / "far.ies")
    assert f2 == 1
    return folder / "src.gltf"


def _same_scene(a, b):
    assert [i.name for i in a.instances] == [i.name for i in b.instances]
    for x, y in zip(a.instances, b.instances):
        for f in ("positions", "normals", "uvs", "triangles", "world_from_node"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    assert len(a.lights) == len(b.lights)
    for x, y in zip(a.lights, b.lights):
        np.testing.assert_array_equal(x.position, y.position)
        np.testing.assert_array_equal(x.world_from_light, y.world_from_light)
        np.testing.assert_array_equal(x.profile.candela, y.profile.candela)
        assert (x.multiplier, x.index, x.profile_key) == (y.multiplier, y.index, y.profile_key)


def test_write_baked_gltf_is_self_contained(tmp_path, validator):
    src_dir = tmp_path / "src"
    src_dir.mkdir()
    src = _source_asset(src_dir, tmp_path / "outside")
    scene = load_scene(src, allow_external=True)
    before = copy.deepcopy(scene.asset.json)
    out = tmp_path / "out"
    write_baked_gltf(scene.asset, out / "src.baked.gltf",
                     {0: {"uri": "Floor.exr", "texCoord": 1}, 1: {"uri": "Floor_1.exr", "width": 64}}, embed_limit=0)
    assert scene.asset.json == before                                # the input document is untouched
    doc = json.loads((out / "src.baked.gltf").read_text())
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == \
        ["albedo 1.png", "far.ies", "lamp.ies", "src.baked.bin", "src.baked.gltf"]
    assert (out / "tex" / "albedo 1.png").read_bytes() == _png_1x1()
    assert (out / "ies" / "lamp.ies").read_bytes() == (src_dir / "ies" / "lamp.ies").read_bytes()
    assert doc["images"][0]["uri"] == "tex/albedo%201.png"
    lights_in, lights_out = before["extensions"]["EXT_lights_ies"]["lights"], doc["extensions"]["EXT_lights_ies"]["lights"]
    assert lights_out[:2] == lights_in[:2]                           # bufferView entry and relative uri unchanged
    assert lights_out[2] == {"uri": "far.ies", "name": "far"}         # the external file was copied in
    ext = doc["nodes"][0]["extensions"][LIGHTMAP_EXTENSION]
    assert ext == {"uri": "Floor.exr", "texCoord": 1, "units": "lux", "encoding": "linear"}
    assert doc["nodes"][0]["extras"] == {"keep": 1, "ies_bake_lightmap": "Floor.exr"}
    assert doc["nodes"][1]["extensions"][LIGHTMAP_EXTENSION]["width"] == 64
    assert LIGHTMAP_EXTENSION in doc["extensionsUsed"] and LIGHTMAP_EXTENSION not in doc.get("extensionsRequired", [])
    assert len(doc["buffers"]) == 1 and doc["buffers"][0]["uri"] == "src.baked.bin"
    assert not [p for p in out.rglob(".*") if p.is_file()]
    _same_scene(scene, load_scene(out / "src.baked.gltf"))           # now without allow_external
    report = validator(out / "src.baked.gltf")
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, _problems(report)


def test_write_baked_gltf_from_glb_merges_buffers(tmp_path, validator):
    b = GltfBuilder()
    b.add_node(b.add_mesh(QUAD_P, None, uv0=QUAD_P[:, :2], uv1=QUAD_P[:, :2], indices=QUAD_T), name="Q")
    b.add_node(light=b.add_ies_profile(isotropic_profile(1.0)), translation=(0, 0, 1))
    b.write(tmp_path / "in.glb")
    # a second buffer given as a data URI: both must be merged and the views rebased
    scene = load_scene(tmp_path / "in.glb")
    extra = np.array([[9, 9, 9]], np.float32).tobytes()
    scene.asset.buffers.append(extra)
    scene.asset.json["buffers"].append({"byteLength": 12})
    scene.asset.json["bufferViews"].append({"buffer": 1, "byteLength": 12})
    scene.asset.json["accessors"].append({"bufferView": len(scene.asset.json["bufferViews"]) - 1,
                                          "componentType": 5126, "count": 1, "type": "VEC3"})
    write_baked_gltf(scene.asset, tmp_path / "out" / "in.baked.gltf", {0: {"uri": "Q.exr"}})
    doc = json.loads((tmp_path / "out" / "in.baked.gltf").read_text())
    assert doc["buffers"][0]["uri"].startswith("data:application/octet-stream;base64,")   # tiny: embedded
    out = read_asset(tmp_path / "out" / "in.baked.gltf")
    np.testing.assert_array_equal(read_accessor(out, len(doc["accessors"]) - 1), [[9, 9, 9]])
    _same_scene(scene, load_scene(tmp_path / "out" / "in.baked.gltf"))
    assert doc["nodes"][0]["extensions"][LIGHTMAP_EXTENSION]["texCoord"] == 1
    report = validator(tmp_path / "out" / "in.baked.gltf")
    assert report["numErrors"] == 0, _problems(report)


def test_baked_gltf_carries_generated_uvs(tmp_path, validator):
    # Two primitives share one POSITION accessor and one index accessor; quantized TEXCOORD_0 on one.
    b = GltfBuilder()
    pos = b.add_accessor(BOX_P, target=ARRAY_BUFFER, min_max=True)
    q = b.add_accessor(np.round(BOX_P * 127).astype(np.int8), normalized=True, target=ARRAY_BUFFER, min_max=True)
    idx = b.add_accessor(BOX_T.reshape(-1).astype(np.uint16), target=34963)
    prims = [b.add_primitive(attributes={"POSITION": pos}), b.add_primitive(attributes={"POSITION": q})]
    for p in prims:
        p["indices"] = idx
    m = b.add_mesh(primitives=prims, name="box")
    b.add_node(m, name="A")
    b.add_node(m, name="B", translation=(3, 0, 0), scale=(1, -1, 1))
    b.write(tmp_path / "box.gltf")
    accessors_before = json.loads((tmp_path / "box.gltf").read_text())["accessors"]
    scene = load_scene(tmp_path / "box.gltf", generate_uvs=True)
    write_baked_gltf(scene.asset, tmp_path / "out" / "box.baked.gltf", {0: {"uri": "A.exr"}, 1: {"uri": "B.exr"}})
    doc = json.loads((tmp_path / "out" / "box.baked.gltf").read_text())
    assert doc["accessors"][:len(accessors_before)] == accessors_before     # shared accessors never edited
    p0, p1 = doc["meshes"][0]["primitives"]
    assert p0["attributes"]["POSITION"] != p1["attributes"]["POSITION"] and p0["indices"] != p1["indices"]
    assert p0["attributes"]["TEXCOORD_1"] == p0["attributes"]["TEXCOORD_0"]   # continuity from TEXCOORD_0
    assert doc["accessors"][p1["attributes"]["POSITION"]]["componentType"] == 5120
    assert doc["accessors"][p1["attributes"]["POSITION"]].get("normalized") is True
    baked = load_scene(tmp_path / "out" / "box.baked.gltf")                  # no generate_uvs needed now
    _same_scene(scene, baked)
    assert baked.asset.generated_uvs == {}
    report = validator(tmp_path / "out" / "box.baked.gltf")
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, _problems(report)


def test_baked_gltf_with_uv_set_0(tmp_path):
    b = GltfBuilder()
    b.add_node(b.add_mesh(BOX_P, None, indices=BOX_T), name="A")
    b.write(tmp_path / "b.glb")
    scene = load_scene(tmp_path / "b.glb", uv_set=0, generate_uvs=True)
    write_baked_gltf(scene.asset, tmp_path / "o.gltf", {0: {"uri": "A.exr"}})
    doc = json.loads((tmp_path / "o.gltf").read_text())
    assert set(doc["meshes"][0]["primitives"][0]["attributes"]) == {"POSITION", "TEXCOORD_0"}
    assert doc["nodes"][0]["extensions"][LIGHTMAP_EXTENSION]["texCoord"] == 0
    _same_scene(scene, load_scene(tmp_path / "o.gltf", uv_set=0))


def test_write_baked_gltf_rejects_bad_lightmap_keys(tmp_path):
    b = GltfBuilder()
    b.add_node(b.add_mesh(QUAD_P, None, uv1=QUAD_P[:, :2], indices=QUAD_T))
    b.add_node(translation=(0, 0, 1))
    b.write(tmp_path / "a.gltf")
    asset = load_scene(tmp_path / "a.gltf").asset
    for bad in ({5: {"uri": "x.exr"}}, {1: {"uri": "x.exr"}}, {0: {}}):
        with pytest.raises(ValueError):
            write_baked_gltf(asset, tmp_path / "o.gltf", bad)
    assert not (tmp_path / "o.gltf").exists()


def test_builder_matrix_argument_round_trips(tmp_path):
    a = math.radians(40)
    m = np.array([[math.cos(a), 0, math.sin(a), 1], [0, 2, 0, -2], [-math.sin(a), 0, math.cos(a), 0.5], [0, 0, 0, 1]])
    b = GltfBuilder()
    b.add_node(b.add_mesh(QUAD_P, None, uv1=QUAD_P[:, :2], indices=QUAD_T), matrix=m)
    b.write(tmp_path / "m.gltf")
    s = load_scene(tmp_path / "m.gltf")
    inst = s.instances[0]
    np.testing.assert_allclose(inst.world_from_node, m, atol=1e-12)
    np.testing.assert_allclose(s.origin + inst.positions, QUAD_P @ m[:3, :3].T + m[:3, 3], atol=1e-6)


def test_shared_external_resource_copied_once_and_numpy_values(tmp_path):
    src_dir = tmp_path / "src"
    src_dir.mkdir()
    src = _source_asset(src_dir, tmp_path / "outside")
    doc = json.loads(src.read_text())
    doc["extensions"]["EXT_lights_ies"]["lights"].append({"uri": "../outside/./far.ies"})
    src.write_text(json.dumps(doc))
    asset = load_scene(src, allow_external=True).asset
    write_baked_gltf(asset, tmp_path / "out" / "a.gltf", {0: {"uri": "Floor.exr", "width": np.int64(32)}})
    out = json.loads((tmp_path / "out" / "a.gltf").read_text())
    assert [l.get("uri") for l in out["extensions"]["EXT_lights_ies"]["lights"][2:]] == ["far.ies", "far.ies"]
    assert not (tmp_path / "out" / "far_1.ies").exists()
    assert out["nodes"][0]["extensions"][LIGHTMAP_EXTENSION]["width"] == 32

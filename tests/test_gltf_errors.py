"""Malformed and unsafe assets: a corpus built from a valid writer output, then corrupted. Each case
asserts the exact JSON pointer (None for GLB container bytes) and a substring of the reason."""
from __future__ import annotations

import base64
import json
import os
import struct

import numpy as np
import pytest

from ies_bake.errors import GltfError
from ies_bake.scene.gltf_read import read_asset
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.photometry import isotropic_profile
from ies_bake.scene import load_scene

QUAD_P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
QUAD_T = np.array([[0, 1, 2], [0, 2, 3]])


def _base_builder() -> GltfBuilder:
    """mesh 0 (POSITION=acc 0, NORMAL=1, TEXCOORD_1=2, indices=3); node 0 mesh; node 1 IES light 0
    (bufferView); IES light 1 by file light1.ies."""
    b = GltfBuilder()
    m = b.add_mesh(QUAD_P, np.tile([0, 0, 1], (4, 1)), uv1=QUAD_P[:, :2], indices=QUAD_T, name="Quad")
    b.add_node(m, name="Quad")
    lp = b.add_ies_profile(isotropic_profile(50.0), embed="bufferView")
    b.add_ies_profile(isotropic_profile(20.0), embed="file", filename="light1.ies")
    b.add_node(light=lp, translation=(0, 0, 2))
    return b


@pytest.fixture
def base(tmp_path):
    d = tmp_path / "asset"
    d.mkdir()
    _base_builder().write(d / "base.gltf")
    return d / "base.gltf"


def _edit(path, fn):
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _bv_of(doc, acc):
    bv = doc["bufferViews"][doc["accessors"][acc]["bufferView"]]
    return bv["byteOffset"] + doc["accessors"][acc].get("byteOffset", 0)


def _patch_bin(path, offset, data: bytes):
    binp = path.with_suffix(".bin")
    b = bytearray(binp.read_bytes())
    b[offset:offset + len(data)] = data
    binp.write_bytes(bytes(b))


def _set(obj_path, value):
    def fn(doc):
        o = doc
        for k in obj_path[:-1]:
            o = o[k]
        o[obj_path[-1]] = value
    return fn


def _delete(obj_path):
    def fn(doc):
        o = doc
        for k in obj_path[:-1]:
            o = o[k]
        del o[obj_path[-1]]
    return fn


def _bad_ies_uri(doc):
    doc["extensions"]["EXT_lights_ies"]["lights"][0] = {
        "uri": "data:application/x-ies-lm-63;base64," + base64.b64encode(b"IESNA:LM-63-2002\nTILT=NONE\n1 -1 1 2\n").decode()}


def _cycle(doc):
    doc["nodes"][0]["children"] = [1]
    doc["nodes"][1]["children"] = [0]


def _two_parents(doc):
    doc["nodes"].append({"children": [1]})
    doc["nodes"][0]["children"] = [1]


JSON_CASES = [
    ("asset_missing", _delete(["asset"]), "/asset", "missing"),
    ("version_1", _set(["asset", "version"], "1.0"), "/asset/version", "unsupported glTF version"),
    ("draco_required", _set(["extensionsRequired"], ["KHR_draco_mesh_compression"]), "/extensionsRequired/0",
     "KHR_draco_mesh_compression"),
    ("meshopt_required", _set(["extensionsRequired"], ["EXT_texture_webp", "EXT_meshopt_compression"]),
     "/extensionsRequired/1", "EXT_meshopt_compression"),
    ("buffer_bytelength_missing", _delete(["buffers", 0, "byteLength"]), "/buffers/0/byteLength", "missing"),
    ("buffer_short", _set(["buffers", 0, "byteLength"], 10 ** 6), "/buffers/0", "holds only"),
    ("buffer_file_missing", _set(["buffers", 0, "uri"], "nope.bin"), "/buffers/0/uri", "cannot read"),
    ("buffer_uri_missing", _delete(["buffers", 0, "uri"]), "/buffers/0/uri", "only buffer 0 of a GLB"),
    ("bad_base64", _set(["buffers", 0, "uri"], "data:application/octet-stream;base64,AAAA*AAA"),
     "/buffers/0/uri", "invalid base64"),
    ("data_uri_no_comma", _set(["buffers", 0, "uri"], "data:application/octet-stream;base64"),
     "/buffers/0/uri", "no ','"),
    ("http_uri", _set(["buffers", 0, "uri"], "http://example.com/base.bin"), "/buffers/0/uri", "never fetches"),
    ("https_uri", _set(["buffers", 0, "uri"], "HTTPS://example.com/base.bin"), "/buffers/0/uri", "scheme 'https:'"),
    ("file_uri", _set(["buffers", 0, "uri"], "file:///etc/passwd"), "/buffers/0/uri", "allow_external"),
    ("absolute_uri", _set(["buffers", 0, "uri"], "/etc/passwd"), "/buffers/0/uri", "absolute path"),
    ("dotdot_uri", _set(["buffers", 0, "uri"], "../outside.bin"), "/buffers/0/uri", "outside the asset folder"),
    ("dotdot_encoded", _set(["buffers", 0, "uri"], "sub/%2E%2E/%2E%2E/outside.bin"), "/buffers/0/uri",
     "outside the asset folder"),
    ("view_out_of_buffer", _set(["bufferViews", 0, "byteLength"], 4000), "/bufferViews/0", "exceeds buffer 0"),
    ("view_offset_out_of_buffer", _set(["bufferViews", 1, "byteOffset"], 10 ** 5), "/bufferViews/1", "exceeds"),
    ("view_buffer_index", _set(["bufferViews", 0, "buffer"], 3), "/bufferViews/0/buffer", "out of range"),
    ("accessor_count_too_big", _set(["accessors", 0, "count"], 5), "/accessors/0", "needs 60 bytes"),
    # glTF 2.0 3.6.2.4 alignment MUSTs (a misaligned FLOAT accessor was read as geometry)
    ("accessor_misaligned", _set(["accessors", 0, "byteOffset"], 1), "/accessors/0", "not a multiple of its 4-byte"),
    ("stride_not_multiple_of_4", _set(["bufferViews", 0, "byteStride"], 14), "/bufferViews/0/byteStride",
     "not a multiple of 4"),
    ("accessor_offset_too_big", _set(["accessors", 1, "byteOffset"], 8), "/accessors/1", "bufferView 1 holds 48"),
    ("accessor_view_index", _set(["accessors", 1, "bufferView"], 99), "/accessors/1/bufferView", "does not exist"),
    ("accessor_component_type_missing", _delete(["accessors", 0, "componentType"]),
     "/accessors/0/componentType", "missing"),
    ("accessor_component_type_unknown", _set(["accessors", 0, "componentType"], 5130),
     "/accessors/0/componentType", "unknown componentType"),
    ("accessor_type_unknown", _set(["accessors", 0, "type"], "VEC5"), "/accessors/0/type", "unknown accessor type"),
    ("accessor_type_wrong_for_position", _set(["accessors", 0, "type"], "VEC2"),
     "/meshes/0/primitives/0/attributes/POSITION", "must be VEC3"),
    ("normalized_float", _set(["accessors", 0, "normalized"], True), "/accessors/0/normalized", "FLOAT"),
    ("stride_too_small", _set(["bufferViews", 0, "byteStride"], 8), "/bufferViews/0/byteStride", "smaller"),
    ("zero_accessor_too_big", lambda d: d["accessors"].append({"componentType": 5126, "count": 10 ** 9, "type": "VEC3"})
     or d["meshes"][0]["primitives"][0]["attributes"].__setitem__("POSITION", len(d["accessors"]) - 1),
     "/accessors/4", "would allocate"),
    ("count_mismatch", _set(["accessors", 1, "count"], 3), "/meshes/0/primitives/0/attributes/NORMAL",
     "has 3 elements but POSITION has 4"),
    ("indices_count_not_triangles", _set(["accessors", 3, "count"], 5), "/meshes/0/primitives/0/indices",
     "not a multiple of 3"),
    ("indices_float", _set(["accessors", 3, "componentType"], 5126), "/meshes/0/primitives/0/indices",
     "must be SCALAR unsigned"),
    ("mesh_index", _set(["nodes", 0, "mesh"], 7), "/nodes/0/mesh", "out of range"),
    ("primitives_missing", _delete(["meshes", 0, "primitives"]), "/meshes/0/primitives", "missing"),
    ("mode_out_of_range", _set(["meshes", 0, "primitives", 0, "mode"], 9), "/meshes/0/primitives/0/mode", "maximum"),
    ("uv_missing", _delete(["meshes", 0, "primitives", 0, "attributes", "TEXCOORD_1"]),
     "/meshes/0/primitives/0/attributes", "generate_uvs"),
    ("matrix_length", _set(["nodes", 0, "matrix"], [1, 0, 0, 1]), "/nodes/0/matrix", "16 numbers"),
    ("matrix_and_trs", lambda d: d["nodes"][0].update(matrix=[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
                                                      scale=[1, 1, 1]), "/nodes/0", "both 'matrix'"),
    ("rotation_zero", _set(["nodes", 0, "rotation"], [0, 0, 0, 0]), "/nodes/0/rotation", "zero length"),
    ("translation_string", _set(["nodes", 0, "translation"], [0, "1", 0]), "/nodes/0/translation", "3 numbers"),
    ("cycle", _cycle, "/nodes/0/children", "cycle: 0 -> 1 -> 0"),
    ("self_child", _set(["nodes", 1, "children"], [1]), "/nodes/1/children", "cycle: 1 -> 1"),
    ("two_parents", _two_parents, "/nodes/2/children/0", "already a child of node 0"),
    ("child_index", _set(["nodes", 0, "children"], [12]), "/nodes/0/children/0", "not a node index"),
    ("scene_index", _set(["scene"], 4), "/scene", "does not exist"),
    ("scene_node_index", _set(["scenes", 0, "nodes"], [0, 9]), "/scenes/0/nodes/1", "not a node index"),
    ("light_index_range", _set(["nodes", 1, "extensions", "EXT_lights_ies", "light"], 5),
     "/nodes/1/extensions/EXT_lights_ies/light", "out of range"),
    ("light_index_string", _set(["nodes", 1, "extensions", "EXT_lights_ies", "light"], "0"),
     "/nodes/1/extensions/EXT_lights_ies/light", "integer"),
    ("light_index_bool", _set(["nodes", 1, "extensions", "EXT_lights_ies", "light"], True),
     "/nodes/1/extensions/EXT_lights_ies/light", "integer"),
    ("light_index_missing", _set(["nodes", 1, "extensions", "EXT_lights_ies"], {"multiplier": 2}),
     "/nodes/1/extensions/EXT_lights_ies/light", "missing"),
    ("lights_not_array", _set(["extensions", "EXT_lights_ies", "lights"], {}),
     "/extensions/EXT_lights_ies/lights", "array"),
    ("no_lights_array", _delete(["extensions", "EXT_lights_ies"]),
     "/nodes/1/extensions/EXT_lights_ies/light", "defines 0 EXT_lights_ies lights"),
    ("multiplier_negative", _set(["nodes", 1, "extensions", "EXT_lights_ies", "multiplier"], -1),
     "/nodes/1/extensions/EXT_lights_ies/multiplier", "minimum"),
    ("color_length", _set(["nodes", 1, "extensions", "EXT_lights_ies", "color"], [1, 1]),
     "/nodes/1/extensions/EXT_lights_ies/color", "3 numbers"),
    ("mime_wrong", _set(["extensions", "EXT_lights_ies", "lights", 0, "mimeType"], "text/plain"),
     "/extensions/EXT_lights_ies/lights/0/mimeType", "must be 'application/x-ies-lm-63'"),
    ("mime_missing", _delete(["extensions", "EXT_lights_ies", "lights", 0, "mimeType"]),
     "/extensions/EXT_lights_ies/lights/0/mimeType", "required with bufferView"),
    ("both_uri_and_view", _set(["extensions", "EXT_lights_ies", "lights", 0, "uri"], "light1.ies"),
     "/extensions/EXT_lights_ies/lights/0", "both 'uri' and 'bufferView'"),
    ("neither_uri_nor_view", _set(["extensions", "EXT_lights_ies", "lights", 0], {"name": "x"}),
     "/extensions/EXT_lights_ies/lights/0", "neither 'uri' nor 'bufferView'"),
    ("light_view_index", _set(["extensions", "EXT_lights_ies", "lights", 0, "bufferView"], 50),
     "/extensions/EXT_lights_ies/lights/0/bufferView", "out of range"),
    ("ies_parse_error", _bad_ies_uri, "/extensions/EXT_lights_ies/lights/0", "IES profile 'data URI' line"),
    ("gpu_instancing", _set(["nodes", 0, "extensions"], {"EXT_mesh_gpu_instancing": {"attributes": {}}}),
     "/nodes/0/extensions/EXT_mesh_gpu_instancing", "not supported"),
]


@pytest.mark.parametrize("name, mutate, pointer, reason", JSON_CASES, ids=[c[0] for c in JSON_CASES])
def test_corrupted_json(base, name, mutate, pointer, reason):
    _edit(base, mutate)
    with pytest.raises(GltfError) as ei:
        load_scene(base)
    e = ei.value
    assert e.path == str(base)
    assert e.pointer == pointer, str(e)
    assert reason in e.reason, str(e)


def test_base_is_valid(base):
    s = load_scene(base)
    assert len(s.instances) == 1 and len(s.lights) == 1 and s.warnings == []


def test_uri_errors_on_a_light_file(base):
    for uri, why in (("http://x/l.ies", "never fetches"), ("../l.ies", "outside the asset folder"),
                     ("missing.ies", "cannot read")):
        _edit(base, lambda d: d["nodes"][1]["extensions"]["EXT_lights_ies"].__setitem__("light", 1)
              or d["extensions"]["EXT_lights_ies"]["lights"][1].__setitem__("uri", uri))
        with pytest.raises(GltfError) as ei:
            load_scene(base)
        assert ei.value.pointer == "/extensions/EXT_lights_ies/lights/1/uri" and why in ei.value.reason


def test_ies_error_names_file_and_line(base):
    (base.parent / "light1.ies").write_text("IESNA:LM-63-2002\n[TEST] x\nTILT=NONE\n1 -1 1 3 1 1 2 0 0 0\n1 1 0\n0 45 abc\n0\n1 1 1\n")
    _edit(base, lambda d: d["nodes"][1]["extensions"]["EXT_lights_ies"].__setitem__("light", 1))
    with pytest.raises(GltfError) as ei:
        load_scene(base)
    e = ei.value
    assert e.pointer == "/extensions/EXT_lights_ies/lights/1"
    assert "IES profile 'light1.ies' line 6" in e.reason, e.reason


def test_invalid_json_reports_position(tmp_path):
    p = tmp_path / "bad.gltf"
    p.write_text('{\n  "asset": {"version": "2.0"},\n  "nodes": [1, 2,]\n}')
    with pytest.raises(GltfError) as ei:
        load_scene(p)
    assert ei.value.pointer == "" and "invalid JSON at line 3 column" in ei.value.reason
    p.write_text('[1, 2]')
    with pytest.raises(GltfError) as ei:
        load_scene(p)
    assert ei.value.pointer == "" and "JSON object" in ei.value.reason
    p.write_text('{"asset": {"version": "2.0"}, "x": NaN}')
    with pytest.raises(GltfError) as ei:
        load_scene(p)
    assert ei.value.pointer == "" and "NaN" in ei.value.reason
    p.write_bytes(b'{"asset": {"version": "\xff"}}')
    with pytest.raises(GltfError) as ei:
        load_scene(p)
    assert ei.value.pointer == "" and "UTF-8" in ei.value.reason


def test_index_out_of_range_and_non_finite_positions(base):
    doc = json.loads(base.read_text())
    _patch_bin(base, _bv_of(doc, 3) + 2, struct.pack("<H", 99))     # second index of triangle 0
    with pytest.raises(GltfError) as ei:
        load_scene(base)
    assert ei.value.pointer == "/meshes/0/primitives/0/indices"
    assert "index 99 (element 1) is out of range for 4 vertices" in ei.value.reason
    _patch_bin(base, _bv_of(doc, 3) + 2, struct.pack("<H", 1))
    _patch_bin(base, _bv_of(doc, 0) + 12 * 2 + 4, struct.pack("<f", float("nan")))   # vertex 2, y
    with pytest.raises(GltfError) as ei:
        load_scene(base)
    assert ei.value.pointer == "/accessors/0" and "non-finite value (element 2)" in ei.value.reason
    _patch_bin(base, _bv_of(doc, 0) + 12 * 2 + 4, struct.pack("<f", float("inf")))
    with pytest.raises(GltfError):
        load_scene(base)


def test_sparse_index_out_of_range(tmp_path):
    b = GltfBuilder()
    k = b.add_accessor(np.zeros((3, 3), np.float32), sparse=(np.array([2]), np.ones((1, 3), np.float32)),
                       buffer_view=False, min_max=False)
    m = b.add_mesh(primitives=[b.add_primitive(attributes={"POSITION": k}, uv1=np.zeros((3, 2)))])
    b.add_node(m)
    b.write(tmp_path / "s.gltf")
    doc = json.loads((tmp_path / "s.gltf").read_text())
    view = doc["bufferViews"][doc["accessors"][k]["sparse"]["indices"]["bufferView"]]
    assert doc["accessors"][k]["sparse"]["indices"]["componentType"] == 5121
    _patch_bin(tmp_path / "s.gltf", view["byteOffset"], bytes([7]))
    with pytest.raises(GltfError) as ei:
        load_scene(tmp_path / "s.gltf")
    assert ei.value.pointer == "/accessors/0/sparse/indices" and "sparse index 7" in ei.value.reason


def test_symlink_escape_refused_unless_allowed(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    d = tmp_path / "asset"
    d.mkdir()
    _base_builder().write(d / "base.gltf")
    os.replace(d / "base.bin", outside / "base.bin")
    try:
        (d / "base.bin").symlink_to(outside / "base.bin")
    except OSError as e:  # pragma: no cover - platforms without symlinks
        pytest.skip(f"cannot create symlinks here: {e}")
    with pytest.raises(GltfError) as ei:
        load_scene(d / "base.gltf")
    assert ei.value.pointer == "/buffers/0/uri" and "symlink" in ei.value.reason
    assert len(load_scene(d / "base.gltf", allow_external=True).instances) == 1


def test_allow_external_permits_local_paths_but_never_http(base, tmp_path):
    other = tmp_path / "elsewhere"
    other.mkdir()
    os.replace(base.with_suffix(".bin"), other / "data.bin")
    _edit(base, _set(["buffers", 0, "uri"], "../elsewhere/data.bin"))
    with pytest.raises(GltfError):
        load_scene(base)
    assert len(load_scene(base, allow_external=True).instances) == 1
    _edit(base, _set(["buffers", 0, "uri"], str(other / "data.bin")))
    assert len(load_scene(base, allow_external=True).instances) == 1
    _edit(base, _set(["buffers", 0, "uri"], (other / "data.bin").as_uri()))
    assert len(load_scene(base, allow_external=True).instances) == 1
    _edit(base, _set(["buffers", 0, "uri"], "https://example.com/data.bin"))
    with pytest.raises(GltfError) as ei:
        load_scene(base, allow_external=True)
    assert "never fetches" in ei.value.reason


# ---------------------------------------------------------------------------------------------
# GLB container corruption


@pytest.fixture
def glb(tmp_path):
    p = tmp_path / "base.glb"
    _base_builder().write(p)
    return p


def _u32(data: bytes, off: int) -> int:
    return struct.unpack_from("<I", data, off)[0]


def _glb_cases(data: bytes):
    jlen = _u32(data, 12)
    bin_hdr = 20 + jlen
    n = len(data)
    with_len = lambda d: d[:8] + struct.pack("<I", len(d)) + d[12:]
    return [
        ("magic", b"gltf" + data[4:], None, "not a GLB file"),
        ("version", data[:4] + struct.pack("<I", 1) + data[8:], None, "unsupported GLB version 1"),
        ("header_too_short", data[:10], None, "header alone needs 12"),
        ("truncated", data[:n - 8], None, "truncated GLB: the header says"),
        ("length_smaller", data[:8] + struct.pack("<I", n - 4) + data[12:], None, "does not match the file size"),
        ("first_chunk_bin", data[:16] + struct.pack("<I", 0x004E4942) + data[20:], None, "first GLB chunk must be JSON"),
        ("json_chunk_too_long", data[:12] + struct.pack("<I", n) + data[16:], None, "declares"),
        ("chunk_header_cut", with_len(data[:bin_hdr + 4]), None, "chunk 1 header"),
        ("bin_chunk_cut", with_len(data[:bin_hdr + 8 + 16]), None, "chunk 1 at byte"),
        ("chunk_unaligned", data[:bin_hdr] + struct.pack("<I", _u32(data, bin_hdr) - 1) + data[bin_hdr + 4:], None,
         "not a multiple of 4"),
        ("second_json", with_len(data + struct.pack("<II", 4, 0x4E4F534A) + b"{}  "), None, "second JSON chunk"),
        ("no_bin_chunk", with_len(data[:bin_hdr]), "/buffers/0", "no BIN chunk"),
    ]


def test_glb_corruption(glb):
    data = glb.read_bytes()
    assert len(load_scene(glb).instances) == 1
    for name, bad, pointer, reason in _glb_cases(data):
        glb.write_bytes(bad)
        with pytest.raises(GltfError) as ei:
            load_scene(glb)
        assert ei.value.pointer == pointer, (name, str(ei.value))
        assert reason in ei.value.reason, (name, str(ei.value))


def test_glb_bin_chunk_shorter_than_buffer(glb):
    data = glb.read_bytes()
    jlen = _u32(data, 12)
    doc = json.loads(data[20:20 + jlen])
    doc["buffers"][0]["byteLength"] += 64
    j = json.dumps(doc).encode()
    j += b" " * (-len(j) % 4)
    body = struct.pack("<II", len(j), 0x4E4F534A) + j + data[20 + jlen:]
    glb.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    with pytest.raises(GltfError) as ei:
        read_asset(glb)
    assert ei.value.pointer == "/buffers/0" and "BIN chunk holds only" in ei.value.reason


def test_glb_invalid_json_chunk(glb):
    data = bytearray(glb.read_bytes())
    data[20] = ord("[") if data[20] != ord("[") else ord("{")
    data[21] = ord("x")
    glb.write_bytes(bytes(data))
    with pytest.raises(GltfError) as ei:
        load_scene(glb)
    assert ei.value.pointer == "" and "invalid JSON at line 1" in ei.value.reason


def test_missing_file(tmp_path):
    with pytest.raises(GltfError) as ei:
        load_scene(tmp_path / "none.gltf")
    assert ei.value.pointer is None and "cannot read the file" in ei.value.reason

"""Containers and accessors: .gltf with .bin / data URIs, .glb chunks, every component type,
normalized integers, byteOffset/byteStride, sparse, accessors without a bufferView."""
from __future__ import annotations

import base64
import json
import struct
import urllib.parse

import numpy as np
import pytest

from ies_bake.scene.gltf_format import ARRAY_BUFFER
from ies_bake.scene.gltf_read import parse_asset, read_asset
from ies_bake.scene.accessors import read_accessor
from ies_bake.scene.nodes import scene_nodes
from ies_bake.scene.gltf_builder import GltfBuilder, pack_glb


def _doc(buffers, views, accessors, **extra):
    d = {"asset": {"version": "2.0"}, "buffers": buffers, "bufferViews": views, "accessors": accessors}
    d.update(extra)
    return d


def _data_uri(b: bytes) -> str:
    return "data:application/octet-stream;base64," + base64.b64encode(b).decode()


def _asset_from(doc, tmp_path, name="a.gltf"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return read_asset(p)


RAW = {
    5120: np.array([-128, -127, -1, 0, 64, 127], np.int8),
    5121: np.array([0, 1, 128, 254, 255, 7], np.uint8),
    5122: np.array([-32768, -32767, -2, 0, 1000, 32767], np.int16),
    5123: np.array([0, 1, 32768, 65534, 65535, 9], np.uint16),
    5125: np.array([0, 1, 2 ** 31, 2 ** 32 - 1, 5, 6], np.uint32),
    5126: np.array([-1.5, 0.0, 0.25, 3.0, 1e30, -2.0], np.float32),
}


@pytest.mark.parametrize("ct", sorted(RAW))
def test_component_types_raw_and_decoded(tmp_path, ct):
    raw = RAW[ct]
    doc = _doc([{"byteLength": raw.nbytes, "uri": _data_uri(raw.tobytes())}],
               [{"buffer": 0, "byteLength": raw.nbytes}],
               [{"bufferView": 0, "componentType": ct, "count": 6, "type": "SCALAR"}])
    a = _asset_from(doc, tmp_path)
    got = read_accessor(a, 0)
    assert got.dtype == raw.dtype and got.shape == (6, 1)
    np.testing.assert_array_equal(got[:, 0], raw)
    np.testing.assert_array_equal(read_accessor(a, 0, raw=True)[:, 0], raw)


@pytest.mark.parametrize("ct, expected", [
    (5120, [-1.0, -1.0, -1 / 127, 0.0, 64 / 127, 1.0]),          # max(c / 127, -1)
    (5121, [0.0, 1 / 255, 128 / 255, 254 / 255, 1.0, 7 / 255]),
    (5122, [-1.0, -1.0, -2 / 32767, 0.0, 1000 / 32767, 1.0]),
    (5123, [0.0, 1 / 65535, 32768 / 65535, 65534 / 65535, 1.0, 9 / 65535]),
])
def test_normalized_integers(tmp_path, ct, expected):
    raw = RAW[ct]
    doc = _doc([{"byteLength": raw.nbytes, "uri": _data_uri(raw.tobytes())}],
               [{"buffer": 0, "byteLength": raw.nbytes}],
               [{"bufferView": 0, "componentType": ct, "count": 6, "type": "SCALAR", "normalized": True}])
    got = read_accessor(_asset_from(doc, tmp_path), 0)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got[:, 0], expected, rtol=1e-7, atol=0)


def test_byte_offset_and_stride_interleaved_by_hand(tmp_path):
    # Record of 20 bytes: 4 pad, VEC3 float at +4, u16 VEC2 at +16. View starts 8 bytes in.
    n = 3
    pos = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], np.float32)
    uv = np.array([[0, 65535], [100, 200], [65535, 0]], np.uint16)
    rec = bytearray(8)
    for i in range(n):
        rec += b"\xee" * 4 + pos[i].tobytes() + uv[i].tobytes()
    doc = _doc([{"byteLength": len(rec), "uri": _data_uri(bytes(rec))}],
               [{"buffer": 0, "byteOffset": 8, "byteLength": len(rec) - 8, "byteStride": 20}],
               [{"bufferView": 0, "byteOffset": 4, "componentType": 5126, "count": n, "type": "VEC3"},
                {"bufferView": 0, "byteOffset": 16, "componentType": 5123, "count": n, "type": "VEC2",
                 "normalized": True}])
    a = _asset_from(doc, tmp_path)
    np.testing.assert_array_equal(read_accessor(a, 0), pos)
    np.testing.assert_allclose(read_accessor(a, 1), uv / 65535.0, rtol=1e-7)


def test_builder_interleaved_roundtrip(tmp_path):
    b = GltfBuilder()
    pos = np.arange(12, dtype=np.float32).reshape(4, 3)
    nrm = np.array([[127, 0, 0], [0, -127, 0], [0, 0, 127], [-128, 0, 0]], np.int8)
    uv = np.array([[0, 1], [2, 3], [4, 5], [6, 7]], np.uint8)
    ids = b.add_interleaved([pos, nrm, uv], normalized=[False, True, False])
    b.write(tmp_path / "i.gltf")
    doc = json.loads((tmp_path / "i.gltf").read_text())
    assert doc["bufferViews"][0]["byteStride"] == 12 + 4 + 4      # components padded to 4 bytes
    a = read_asset(tmp_path / "i.gltf")
    np.testing.assert_array_equal(read_accessor(a, ids[0]), pos)
    np.testing.assert_allclose(read_accessor(a, ids[1]), np.maximum(nrm / 127.0, -1), rtol=1e-7)
    np.testing.assert_array_equal(read_accessor(a, ids[2]), uv)


def test_vertex_attribute_padding_sets_byte_stride(tmp_path):
    b = GltfBuilder()
    q = np.array([[1, -2, 3], [4, 5, -6]], np.int16)        # 6-byte elements -> stride 8
    k = b.add_accessor(q, target=ARRAY_BUFFER)
    b.write(tmp_path / "p.glb")
    a = read_asset(tmp_path / "p.glb")
    assert a.json["bufferViews"][0]["byteStride"] == 8
    np.testing.assert_array_equal(read_accessor(a, k), q)


def test_matrix_columns_are_padded_to_four_bytes(tmp_path):
    # MAT2 of unsigned bytes: each 2-byte column starts on a 4-byte boundary.
    data = bytes([1, 2, 0, 0, 3, 4, 0, 0, 5, 6, 0, 0, 7, 8, 0, 0])
    doc = _doc([{"byteLength": 16, "uri": _data_uri(data)}], [{"buffer": 0, "byteLength": 16}],
               [{"bufferView": 0, "componentType": 5121, "count": 2, "type": "MAT2"}])
    np.testing.assert_array_equal(read_accessor(_asset_from(doc, tmp_path), 0), [[1, 2, 3, 4], [5, 6, 7, 8]])


def test_sparse_on_buffer_view_and_on_zeros(tmp_path):
    b = GltfBuilder()
    base = np.arange(15, dtype=np.float32).reshape(5, 3)
    idx = np.array([1, 4])
    vals = np.array([[-1, -2, -3], [10, 20, 30]], np.float32)
    k1 = b.add_accessor(base, sparse=(idx, vals), min_max=True)
    k2 = b.add_accessor(base, sparse=(idx, vals), buffer_view=False)
    b.write(tmp_path / "s.gltf")
    a = read_asset(tmp_path / "s.gltf")
    exp1 = base.copy()
    exp1[1], exp1[4] = vals
    np.testing.assert_array_equal(read_accessor(a, k1), exp1)
    assert a.json["accessors"][k1]["max"] == [10, 20, 30]
    exp2 = np.zeros((5, 3), np.float32)
    exp2[1], exp2[4] = vals
    assert "bufferView" not in a.json["accessors"][k2]
    np.testing.assert_array_equal(read_accessor(a, k2), exp2)


def test_sparse_normalized_applies_after_substitution(tmp_path):
    b = GltfBuilder()
    base = np.array([0, 255, 51], np.uint8)
    k = b.add_accessor(base, normalized=True, sparse=(np.array([0]), np.array([102], np.uint8)))
    b.write(tmp_path / "s.glb")
    np.testing.assert_allclose(read_accessor(read_asset(tmp_path / "s.glb"), k)[:, 0], [0.4, 1.0, 0.2], rtol=1e-6)


def test_min_max_are_never_trusted(tmp_path):
    b = GltfBuilder()
    vals = np.array([[0, 0, 0], [2, 3, 4]], np.float32)
    k = b.add_accessor(vals, min_max=True)
    b.json["accessors"][k]["min"] = [100, 100, 100]
    b.json["accessors"][k]["max"] = [-1, -1, -1]
    b.write(tmp_path / "m.gltf")
    np.testing.assert_array_equal(read_accessor(read_asset(tmp_path / "m.gltf"), k), vals)


def test_percent_encoded_external_uri_and_plain_data_uri(tmp_path):
    payload = np.array([1.0, 2.0, 3.0], np.float32).tobytes()
    (tmp_path / "my data #1.bin").write_bytes(payload)
    plain = "data:application/octet-stream," + urllib.parse.quote_from_bytes(payload)   # not base64
    doc = _doc([{"byteLength": 12, "uri": urllib.parse.quote("my data #1.bin")}, {"byteLength": 12, "uri": plain}],
               [{"buffer": 0, "byteLength": 12}, {"buffer": 1, "byteLength": 12}],
               [{"bufferView": 0, "componentType": 5126, "count": 1, "type": "VEC3"},
                {"bufferView": 1, "componentType": 5126, "count": 1, "type": "VEC3"}])
    a = _asset_from(doc, tmp_path)
    np.testing.assert_array_equal(read_accessor(a, 0), [[1, 2, 3]])
    np.testing.assert_array_equal(read_accessor(a, 1), [[1, 2, 3]])


def test_buffer_longer_than_byte_length_is_cut(tmp_path):
    payload = np.array([5.0, 6.0, 7.0, 8.0], np.float32).tobytes()
    doc = _doc([{"byteLength": 12, "uri": _data_uri(payload)}], [{"buffer": 0, "byteLength": 12}],
               [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "SCALAR"}])
    a = _asset_from(doc, tmp_path)
    assert len(a.buffers[0]) == 12
    np.testing.assert_array_equal(read_accessor(a, 0)[:, 0], [5, 6, 7])


def test_glb_chunks_padding_and_unknown_chunk(tmp_path):
    blob = np.array([1.0, 2.0, 3.0], np.float32).tobytes() + b"\x01"        # 13 bytes -> padded BIN
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": 13}],
           "bufferViews": [{"buffer": 0, "byteLength": 12}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 1, "type": "VEC3"}]}
    glb = pack_glb(doc, blob)
    magic, version, length = struct.unpack_from("<4sII", glb)
    assert (magic, version, length) == (b"glTF", 2, len(glb))
    jlen = struct.unpack_from("<I", glb, 12)[0]
    assert jlen % 4 == 0 and glb[20 + jlen - 1:20 + jlen] in (b" ", b"}")
    # Append a chunk of an unknown type: readers must skip it.
    extra = struct.pack("<II", 4, 0x12345678) + b"abcd"
    glb2 = glb[:8] + struct.pack("<I", len(glb) + len(extra)) + glb[12:] + extra
    for data in (glb, glb2):
        a = parse_asset(data, path="x.glb")
        assert a.container == "glb" and len(a.buffers[0]) == 13
        np.testing.assert_array_equal(read_accessor(a, 0), [[1, 2, 3]])


def test_glb_json_chunk_padded_with_nuls_is_accepted():
    j = json.dumps({"asset": {"version": "2.0"}}).encode()
    j += b"\x00" * (-len(j) % 4 or 4)
    body = struct.pack("<II", len(j), 0x4E4F534A) + j
    a = parse_asset(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body, path="n.glb")
    assert a.json == {"asset": {"version": "2.0"}}


def test_node_world_transforms_matrix_column_major_and_trs():
    s = 2 ** -0.5
    doc = {"asset": {"version": "2.0"},
           "nodes": [
               {"translation": [1, 0, 0], "rotation": [0, 0, s, s], "scale": [2, 1, 1], "children": [1]},
               {"matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 1, 0, 1], "children": [2]},   # translate (0,1,0)
               {},
           ]}
    worlds = dict(scene_nodes(parse_asset(json.dumps(doc).encode())))
    # node 2's origin: (0,0,0) -> +(0,1,0) -> scale x2 -> (0,1,0) -> rot 90 about Z -> (-1,0,0) -> +(1,0,0)
    np.testing.assert_allclose(worlds[2] @ [0, 0, 0, 1], [0, 0, 0, 1], atol=1e-12)
    # point (1,0,0) in node 2: -> (1,1,0) -> (2,1,0) -> (-1,2,0) -> (0,2,0)
    np.testing.assert_allclose(worlds[2] @ [1, 0, 0, 1], [0, 2, 0, 1], atol=1e-12)
    np.testing.assert_allclose(worlds[1][:3, 3], [0, 0, 0], atol=1e-12)


def test_scene_selection_default_first_and_roots():
    nodes = [{"name": "a"}, {"name": "b", "children": [2]}, {"name": "c"}]
    base = {"asset": {"version": "2.0"}, "nodes": nodes}
    pick = lambda d: [i for i, _ in scene_nodes(parse_asset(json.dumps(d).encode()))]
    assert pick(base) == [0, 1, 2]                                              # no scenes: all roots
    assert pick({**base, "scenes": [{"nodes": [1]}, {"nodes": [0]}]}) == [1, 2]  # first scene
    assert pick({**base, "scenes": [{"nodes": [1]}, {"nodes": [0]}], "scene": 1}) == [0]

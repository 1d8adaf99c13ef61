"""World-space geometry from the node hierarchy: transforms, normals (inverse transpose), winding,
strips and fans, instancing, several primitives, quantized / interleaved / sparse inputs, names,
and identical Scenes from .gltf + .bin, embedded data URIs and .glb."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ies_bake.scene.gltf_format import ARRAY_BUFFER
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.scene import load_scene, safe_name
from ies_bake.scene.meshes import vertex_normals

S = 2 ** -0.5
TRI_P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
TRI_UV = np.array([[0, 0], [1, 0], [0, 1]], np.float32)
UP = np.tile(np.float32([0, 0, 1]), (3, 1))


def _write_load(b: GltfBuilder, tmp_path, name="s.gltf", **kw):
    b.write(tmp_path / name)
    return load_scene(tmp_path / name, **kw)


def _world(scene, inst):
    """An instance's positions in world metres: the scene frame plus the scene's float64 origin."""
    return scene.origin + inst.positions.astype(np.float64)


def _face_normals(inst):
    p = inst.positions.astype(np.float64)
    t = inst.triangles.astype(np.int64)
    return np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])


def test_nested_rotated_scaled_hierarchy_positions(tmp_path):
    b = GltfBuilder()
    m = b.add_mesh(TRI_P, UP, uv1=TRI_UV, name="tri")
    leaf = b.add_node(m, name="leaf", translation=(0, 1, 0))
    b.add_node(children=[leaf], translation=(1, 0, 0), rotation=(0, 0, S, S), scale=(2, 1, 1))
    s = _write_load(b, tmp_path)
    inst = s.instances[0]
    # p -> +(0,1,0) -> scale (2,1,1) -> rotate 90 deg about Z ((x,y) -> (-y,x)) -> +(1,0,0)
    # (0,0,0): (0,1,0) (0,1,0) (-1,0,0) (0,0,0); (1,0,0): (1,1,0) (2,1,0) (-1,2,0) (0,2,0)
    # (0,1,0): (0,2,0) (0,2,0) (-2,0,0) (-1,0,0)
    np.testing.assert_allclose(_world(s, inst), [[0, 0, 0], [0, 2, 0], [-1, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(s.origin, [-0.5, 1.0, 0.0])        # the centre of the world AABB
    np.testing.assert_allclose(inst.normals, [[0, 0, 1]] * 3, atol=1e-6)   # rotation about Z keeps +Z
    assert inst.positions.dtype == np.float32 and inst.normals.dtype == np.float32
    assert inst.triangles.dtype == np.uint32 and inst.uvs.dtype == np.float32
    np.testing.assert_array_equal(inst.triangles, [[0, 1, 2]])
    np.testing.assert_array_equal(inst.uvs, TRI_UV)


def test_matrix_node_column_major(tmp_path):
    b = GltfBuilder()
    m = b.add_mesh(TRI_P, UP, uv1=TRI_UV)
    b.add_node(m)
    b.json["nodes"][0]["matrix"] = [0, 1, 0, 0, -1, 0, 0, 0, 0, 0, 1, 0, 5, 6, 7, 1]   # rot 90 about Z, then +(5,6,7)
    s = _write_load(b, tmp_path)
    inst = s.instances[0]
    np.testing.assert_allclose(_world(s, inst), [[5, 6, 7], [5, 7, 7], [4, 6, 7]], atol=1e-6)
    np.testing.assert_allclose(inst.world_from_node[:3, 3], [5, 6, 7])


def test_normals_use_inverse_transpose_under_non_uniform_scale(tmp_path):
    # A slanted triangle with its exact normal; stretched by (1, 3, 0.5) and rotated 30 deg about X.
    p = np.array([[0, 0, 0], [1, 0, 1], [0, 1, 1]], np.float32)
    n = np.cross(p[1] - p[0], p[2] - p[0])
    n = np.tile(n / np.linalg.norm(n), (3, 1)).astype(np.float32)
    b = GltfBuilder()
    m = b.add_mesh(p, n, uv1=TRI_UV)
    a = math.radians(30)
    b.add_node(m, rotation=(math.sin(a / 2), 0, 0, math.cos(a / 2)), scale=(1, 3, 0.5), translation=(0, 0, 4))
    inst = _write_load(b, tmp_path).instances[0]
    w = inst.positions.astype(np.float64)
    nw = inst.normals.astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(nw, axis=1), 1, atol=1e-6)
    for e in (w[1] - w[0], w[2] - w[0], w[2] - w[1]):
        np.testing.assert_allclose(nw @ e, 0, atol=1e-6)       # perpendicular to the transformed edges
    assert (nw @ _face_normals(inst)[0] > 0).all()              # and on the front side
    # The naive transform (A n) is not perpendicular here, so the check has teeth.
    A = inst.world_from_node[:3, :3]
    naive = A @ n[0]
    assert abs(naive @ (w[1] - w[0])) > 0.1


@pytest.mark.parametrize("scale", [(-1, 1, 1), (1, -2, 1), (1, 1, -1), (-1, -1, -1)])
def test_mirrored_node_flips_winding(tmp_path, scale):
    b = GltfBuilder()
    m = b.add_mesh(TRI_P, UP, uv1=TRI_UV)
    b.add_node(m, scale=scale)
    inst = _write_load(b, tmp_path).instances[0]
    np.testing.assert_array_equal(inst.triangles, [[0, 2, 1]])
    # inverse transpose of diag(s) maps (0,0,1) to sign(s_z) (0,0,1)
    np.testing.assert_allclose(inst.normals, [[0, 0, np.sign(scale[2])]] * 3, atol=1e-7)
    # counter-clockwise (the output winding) agrees with the normals again
    assert (_face_normals(inst) @ inst.normals[0] > 0).all()


def test_strip_and_fan_winding_and_restart(tmp_path):
    quad = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    fanp = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    b = GltfBuilder()
    m1 = b.add_mesh(quad, np.tile(np.float32([0, 0, 1]), (4, 1)), uv1=quad[:, :2], mode=5)
    m2 = b.add_mesh(fanp, None, uv1=fanp[:, :2], mode=6)
    # strip with a repeated index (a restart): 0 1 2 2 3 -> tris (0,1,2) (1,2,2)x (2,3,2)x ... kept: (0,1,2)
    m3 = b.add_mesh(quad, None, uv1=quad[:, :2], indices=[0, 1, 2, 3, 3], mode=5)
    for mm in (m1, m2, m3):
        b.add_node(mm)
    s = _write_load(b, tmp_path)
    strip, fan, restart = s.instances
    np.testing.assert_array_equal(strip.triangles, [[0, 1, 2], [1, 3, 2]])    # p_i = v_i, v_i+1+i%2, v_i+2-i%2
    np.testing.assert_array_equal(fan.triangles, [[1, 2, 0], [2, 3, 0]])      # p_i = v_i+1, v_i+2, v_0
    np.testing.assert_array_equal(restart.triangles, [[0, 1, 2], [1, 3, 2]])  # (2,3,3) dropped
    for inst in (strip, fan, restart):
        assert (_face_normals(inst)[:, 2] > 0).all()
        np.testing.assert_allclose(inst.normals, [[0, 0, 1]] * 4, atol=1e-7)


def test_points_and_lines_skipped_with_warning_and_primitives_concatenated(tmp_path):
    b = GltfBuilder()
    p0 = dict(positions=TRI_P, normals=UP, uv1=TRI_UV)
    p1 = dict(positions=TRI_P + [0, 0, 1], normals=UP, uv1=TRI_UV * 0.5, indices=[0, 1, 2])
    lines = dict(positions=TRI_P, indices=[0, 1, 1, 2], mode=1)
    m = b.add_mesh(primitives=[p0, lines, p1])
    b.add_node(m)
    s = _write_load(b, tmp_path)
    assert any(w.startswith("/meshes/0/primitives/1: mode 1 (LINES) skipped") for w in s.warnings)
    inst = s.instances[0]
    np.testing.assert_allclose(_world(s, inst), np.vstack([TRI_P, TRI_P + [0, 0, 1]]))
    np.testing.assert_array_equal(inst.triangles, [[0, 1, 2], [3, 4, 5]])
    np.testing.assert_allclose(inst.uvs, np.vstack([TRI_UV, TRI_UV * 0.5]))


def test_area_weighted_normals_where_absent(tmp_path):
    # Vertex 0 is shared by a triangle in the XY plane (cross = (0,0,4)) and one in the XZ plane
    # wound to face -Y (cross = (0,-1,0)): its normal is normalize((0,-1,4)).
    p = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 1], [1, 0, 0]], np.float64)
    t = np.array([[0, 1, 2], [0, 4, 3]])
    n = vertex_normals(p, t)
    np.testing.assert_allclose(n[0], np.array([0, -1, 4]) / math.sqrt(17), atol=1e-12)
    np.testing.assert_allclose(n[2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(n[3], [0, -1, 0], atol=1e-12)
    b = GltfBuilder()
    m = b.add_mesh(p.astype(np.float32), None, uv1=np.zeros((5, 2)) + [[0, 0], [1, 0], [0, 1], [1, 1], [.5, .5]],
                   indices=t)
    b.add_node(m, scale=(1, 1, 2))          # world normals are computed from world triangles
    inst = _write_load(b, tmp_path).instances[0]
    pw = p * [1, 1, 2]
    np.testing.assert_allclose(inst.normals[0], np.array([0, -2, 4]) / math.sqrt(20), atol=1e-6)
    np.testing.assert_allclose(inst.normals, vertex_normals(pw, t), atol=1e-6)


def test_zero_length_normals_in_file_are_replaced(tmp_path):
    n = UP.copy()
    n[1] = 0
    b = GltfBuilder()
    b.add_node(b.add_mesh(TRI_P, n, uv1=TRI_UV))
    inst = _write_load(b, tmp_path).instances[0]
    np.testing.assert_allclose(inst.normals, [[0, 0, 1]] * 3, atol=1e-7)


def test_instancing_gives_one_instance_per_node_with_shared_uvs(tmp_path):
    b = GltfBuilder()
    m = b.add_mesh(TRI_P, UP, uv1=TRI_UV, name="chair")
    b.add_node(m, name="Chair", translation=(1, 0, 0))
    b.add_node(m, name="Chair", translation=(0, 5, 0))
    b.add_node(m, translation=(0, 0, 9))
    s = _write_load(b, tmp_path)
    assert [i.name for i in s.instances] == ["Chair", "Chair_1", "node2"]
    assert [i.mesh for i in s.instances] == [0, 0, 0] and [i.node for i in s.instances] == [0, 1, 2]
    for inst, t in zip(s.instances, [(1, 0, 0), (0, 5, 0), (0, 0, 9)]):
        np.testing.assert_allclose(_world(s, inst), TRI_P + t)
        np.testing.assert_array_equal(inst.uvs, TRI_UV)
    lo, hi = s.bounds()                      # scene frame: centred on the world AABB's centre
    np.testing.assert_allclose(s.origin + lo, [0, 0, 0]) and np.testing.assert_allclose(s.origin + hi, [2, 6, 9])
    np.testing.assert_allclose(lo, -hi)


def test_safe_and_unique_names():
    assert safe_name("Lamp.001", "node0") == "Lamp.001"
    assert safe_name("a/b\\c:d*e", "node0") == "a_b_c_d_e"
    assert safe_name("..", "node3") == "node3"                # only underscores left: fallback
    assert safe_name("../../etc/passwd", "n") == "___.._etc_passwd"
    assert safe_name("Küche Wand", "n") == "Kuche_Wand"
    assert safe_name("CON", "n") == "CON_" and safe_name("com1.txt", "n") == "com1.txt_"
    assert safe_name("trail...", "n") == "trail"
    assert safe_name("", "node7") == "node7" and safe_name(None, "node7") == "node7"
    assert safe_name("***", "node7") == "node7" and safe_name("灯", "node2") == "node2"
    assert len(safe_name("x" * 500, "n")) == 100


def test_unique_names_ignore_case(tmp_path):
    b = GltfBuilder()
    m = b.add_mesh(TRI_P, UP, uv1=TRI_UV)
    for name in ("Wall", "wall", "Wall_1", "a/b", "a:b"):
        b.add_node(m, name=name)
    assert [i.name for i in _write_load(b, tmp_path).instances] == ["Wall", "wall_1", "Wall_1_1", "a_b", "a_b_1"]


def test_default_scene_selects_nodes(tmp_path):
    b = GltfBuilder()
    m = b.add_mesh(TRI_P, UP, uv1=TRI_UV)
    n0, n1 = b.add_node(m, name="A"), b.add_node(m, name="B")
    b.add_scene([n0])
    b.add_scene([n1])
    b.json["scene"] = 1
    assert [i.name for i in _write_load(b, tmp_path).instances] == ["B"]


def test_quantized_positions_normals_uvs_with_node_transform(tmp_path):
    # KHR_mesh_quantization: int16 normalized positions, int8 normalized normals, uint16 normalized
    # TEXCOORD_1, dequantized by the node's scale and translation.
    qp = np.array([[0, 0, 0], [32767, 0, 0], [0, 32767, -32767]], np.int16)
    qn = np.array([[0, 0, 127], [0, 0, 127], [0, -128, 0]], np.int8)
    qu = np.array([[0, 0], [65535, 0], [0, 32768]], np.uint16)
    b = GltfBuilder()
    prim = b.add_primitive(attributes={
        "POSITION": b.add_accessor(qp, normalized=True, target=ARRAY_BUFFER, min_max=True),
        "NORMAL": b.add_accessor(qn, normalized=True, target=ARRAY_BUFFER),
        "TEXCOORD_1": b.add_accessor(qu, normalized=True, target=ARRAY_BUFFER)})
    b.add_node(b.add_mesh(primitives=[prim]), scale=(4, 4, 4), translation=(1, 2, 3))
    assert "KHR_mesh_quantization" in b.json["extensionsRequired"]
    s = _write_load(b, tmp_path)
    inst = s.instances[0]
    np.testing.assert_allclose(_world(s, inst), [[1, 2, 3], [5, 2, 3], [1, 6, -1]], atol=1e-6)
    np.testing.assert_allclose(inst.normals, [[0, 0, 1], [0, 0, 1], [0, -1, 0]], atol=1e-7)
    np.testing.assert_allclose(inst.uvs, [[0, 0], [1, 0], [0, 32768 / 65535]], rtol=1e-7)


def test_quantized_non_normalized_positions(tmp_path):
    qp = np.array([[0, 0, 0], [10, 0, 0], [0, 20, 0]], np.uint16)
    b = GltfBuilder()
    prim = b.add_primitive(attributes={"POSITION": b.add_accessor(qp, target=ARRAY_BUFFER, min_max=True)},
                           uv1=TRI_UV)
    b.add_node(b.add_mesh(primitives=[prim]), scale=(0.1, 0.1, 0.1))
    s = _write_load(b, tmp_path)
    np.testing.assert_allclose(_world(s, s.instances[0]), [[0, 0, 0], [1, 0, 0], [0, 2, 0]], atol=1e-6)


def test_interleaved_and_sparse_vertex_data(tmp_path):
    b = GltfBuilder()
    pa, na, ua = b.add_interleaved([TRI_P, UP, TRI_UV], min_max=[True, False, False])
    sp = b.add_accessor(TRI_P, target=ARRAY_BUFFER, min_max=True,
                        sparse=(np.array([2]), np.array([[0, 3, 0]], np.float32)))
    b.add_node(b.add_mesh(primitives=[b.add_primitive(attributes={"POSITION": pa, "NORMAL": na, "TEXCOORD_1": ua}),
                                      b.add_primitive(attributes={"POSITION": sp, "NORMAL": na, "TEXCOORD_1": ua})]))
    s = _write_load(b, tmp_path)
    inst = s.instances[0]
    exp = np.vstack([TRI_P, [[0, 0, 0], [1, 0, 0], [0, 3, 0]]])
    np.testing.assert_allclose(_world(s, inst), exp)
    np.testing.assert_allclose(inst.uvs, np.vstack([TRI_UV, TRI_UV]))


def test_morph_target_default_weights(tmp_path):
    b = GltfBuilder()
    d = b.add_accessor(np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1]], np.float32), target=ARRAY_BUFFER, min_max=True)
    prim = b.add_primitive(TRI_P, UP, uv1=TRI_UV, targets=[{"POSITION": d}])
    m = b.add_mesh(primitives=[prim], weights=[0.5])
    b.add_node(m)
    b.add_node(m, weights=[2.0])
    s = _write_load(b, tmp_path)
    np.testing.assert_allclose(_world(s, s.instances[0])[:, 2], 0.5)
    np.testing.assert_allclose(_world(s, s.instances[1])[:, 2], 2.0)


def test_singular_node_is_skipped_with_warning(tmp_path):
    b = GltfBuilder()
    m = b.add_mesh(TRI_P, UP, uv1=TRI_UV)
    b.add_node(m, scale=(1, 0, 1))
    b.add_node(m, name="ok")
    s = _write_load(b, tmp_path)
    assert [i.name for i in s.instances] == ["ok"]
    assert any(w.startswith("/nodes/0: singular transform") for w in s.warnings)


def _scene_arrays(s):
    out = []
    for i in s.instances:
        out += [i.name, i.node, i.mesh, i.world_from_node, i.positions, i.normals, i.uvs, i.triangles]
    for l in s.lights:
        out += [l.name, l.node, l.index, l.position, l.world_from_light, l.multiplier, l.color, l.profile_key,
                l.profile.candela, l.profile.vertical_angles]
    return out


def test_gltf_bin_data_uri_and_glb_give_identical_scenes(tmp_path):
    from ies_bake.photometry import isotropic_profile

    rng = np.random.default_rng(3)
    p = rng.normal(size=(40, 3)).astype(np.float32)
    t = rng.integers(0, 40, size=(60, 3))
    t = t[(t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])]
    b = GltfBuilder()
    m = b.add_mesh(p, None, uv1=rng.random((40, 2)), indices=t, name="blob")
    child = b.add_node(m, name="c", rotation=(0.1, 0.2, 0.3, 0.927), scale=(1, 2, 3))
    b.add_node(children=[child], translation=(3, 2, 1))
    li = b.add_ies_profile(isotropic_profile(10.0))
    b.add_node(light=li, translation=(0, 0, 3), rotation=(S, 0, 0, S), multiplier=2, color=(1, .5, .25))
    b.write(tmp_path / "bin.gltf")
    b.write(tmp_path / "emb.gltf", embed_buffers=True)
    b.write(tmp_path / "one.glb")
    doc = json.loads((tmp_path / "emb.gltf").read_text())
    assert doc["buffers"][0]["uri"].startswith("data:application/octet-stream;base64,")
    assert json.loads((tmp_path / "bin.gltf").read_text())["buffers"][0]["uri"] == "bin.bin"
    scenes = [load_scene(tmp_path / n) for n in ("bin.gltf", "emb.gltf", "one.glb")]
    ref = _scene_arrays(scenes[0])
    assert len(scenes[0].instances) == 1 and len(scenes[0].lights) == 1
    for s in scenes[1:]:
        for a, c in zip(ref, _scene_arrays(s), strict=True):
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, c)
            else:
                assert a == c
    assert scenes[2].asset.container == "glb"


def test_mesh_with_only_lines_gives_no_instance(tmp_path):
    b = GltfBuilder()
    b.add_node(b.add_mesh(TRI_P, None, indices=[0, 1, 1, 2], mode=1))
    s = _write_load(b, tmp_path)
    assert s.instances == []
    assert any(w.startswith("/nodes/0: mesh 0 has no triangles") for w in s.warnings)
    np.testing.assert_array_equal(s.bounds()[0], np.zeros(3))


@pytest.mark.parametrize("where", ["node", "parent"])
def test_singular_light_node_is_skipped_with_warning(tmp_path, where):
    """A light under a zero scale has no aim (the polar decomposition of a singular matrix is any
    rotation: the bake once used the identity, silently) and, under a parent, no position: it is
    not baked, with a warning, as a mesh node is not; the other light stays."""
    from ies_bake.photometry import isotropic_profile

    b = GltfBuilder()
    li = b.add_ies_profile(isotropic_profile(100.0), name="iso")
    if where == "node":
        bad = b.add_node(translation=(0, 2, 0), scale=(0, 0, 0), light=li, name="bad")
    else:
        bad = b.add_node(scale=(1, 0, 1), children=[b.add_node(translation=(0, 2, 0), light=li, name="bad")])
    b.add_node(translation=(1, 2, 0), light=li, name="good")
    b.add_node(b.add_mesh(TRI_P, UP, uv1=TRI_UV), name="tri")
    s = _write_load(b, tmp_path)
    assert [l.name for l in s.lights] == ["good"]
    lines = [w for w in s.warnings if "light node has a singular transform" in w]
    assert len(lines) == 1 and lines[0].startswith(f"/nodes/{bad if where == 'node' else bad - 1}:")

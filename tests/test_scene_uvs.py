"""Lightmap UV sets: TEXCOORD_1 / TEXCOORD_0 selection, missing or degenerate sets, xatlas
generation (vertex split, shared by instances) and its content-keyed cache."""
from __future__ import annotations

import numpy as np
import pytest

import ies_bake.scene.uvgen as uvgen
from ies_bake.errors import BakeError, GltfError
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.scene import load_scene

BOX_P = np.array([[x, y, z] for x in (0, 1) for y in (0, 2) for z in (0, 3)], np.float32)
BOX_T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
TRI_P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("IES_BAKE_CACHE", str(tmp_path / "uvcache"))
    uvgen.clear_memo()
    yield
    uvgen.clear_memo()


def _box_builder(split: bool = True, uv0: bool = False) -> GltfBuilder:
    """The box as two primitives (first 6 and last 6 triangles), no lightmap UVs."""
    b = GltfBuilder()
    prims = [dict(positions=BOX_P, indices=BOX_T[:6]), dict(positions=BOX_P, indices=BOX_T[6:])] if split \
        else [dict(positions=BOX_P, indices=BOX_T)]
    if uv0:
        for p in prims:
            p["uv0"] = BOX_P[:, :2] / 2
    m = b.add_mesh(primitives=prims, name="box")
    b.add_node(m, name="A", translation=(5, 0, 0))
    b.add_node(m, name="B", scale=(-1, 1, 1))
    return b


def _covered_count(uvs, tris, n=200):
    """How many UV triangles contain each point of an n x n grid (barycentric test)."""
    g = (np.arange(n) + 0.5) / n
    pts = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    a, b, c = (uvs[tris[:, k]].astype(np.float64) for k in range(3))
    v0, v1 = b - a, c - a
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    d = pts[:, None, :] - a[None]
    s = (d[..., 0] * v1[None, :, 1] - d[..., 1] * v1[None, :, 0]) / den
    t = (v0[None, :, 0] * d[..., 1] - v0[None, :, 1] * d[..., 0]) / den
    inside = (s > 1e-9) & (t > 1e-9) & (s + t < 1 - 1e-9)
    return inside.sum(axis=1)


def test_uv_set_selection(tmp_path):
    b = GltfBuilder()
    uv0 = np.array([[0, 0], [1, 0], [0, 1]], np.float32)
    uv1 = uv0 * 0.5 + 0.25
    b.add_node(b.add_mesh(TRI_P, None, uv0=uv0, uv1=uv1))
    b.write(tmp_path / "t.gltf")
    np.testing.assert_array_equal(load_scene(tmp_path / "t.gltf").instances[0].uvs, uv1)
    np.testing.assert_array_equal(load_scene(tmp_path / "t.gltf", uv_set=0).instances[0].uvs, uv0)
    with pytest.raises(GltfError) as ei:
        load_scene(tmp_path / "t.gltf", uv_set=2)
    assert ei.value.pointer == "/meshes/0/primitives/0/attributes" and "TEXCOORD_2" in ei.value.reason
    with pytest.raises(BakeError):
        load_scene(tmp_path / "t.gltf", uv_set=-1)


def test_missing_uvs_error_suggests_options(tmp_path):
    _box_builder(uv0=True).write(tmp_path / "b.gltf")
    with pytest.raises(GltfError) as ei:
        load_scene(tmp_path / "b.gltf")
    e = ei.value
    assert e.pointer == "/meshes/0/primitives/0/attributes"
    assert "mesh 0 ('box') primitive 0 has no TEXCOORD_1" in e.reason
    assert "generate_uvs=True (CLI --generate-uvs)" in e.reason and "uv_set=0" in e.reason


def test_zero_area_uvs_are_unusable(tmp_path):
    b = GltfBuilder()
    b.add_node(b.add_mesh(TRI_P, None, uv1=np.zeros((3, 2))))
    b.write(tmp_path / "z.gltf")
    with pytest.raises(GltfError) as ei:
        load_scene(tmp_path / "z.gltf")
    assert "UV area is zero" in ei.value.reason
    s = load_scene(tmp_path / "z.gltf", generate_uvs=True)
    assert any("UV area is zero" in w and "generated with xatlas" in w for w in s.warnings)
    assert np.ptp(s.instances[0].uvs, axis=0).min() > 0


def test_uvs_outside_unit_square_warn(tmp_path):
    b = GltfBuilder()
    b.add_node(b.add_mesh(TRI_P, None, uv1=np.array([[0, 0], [1.5, 0], [0, 1]])))
    b.write(tmp_path / "o.gltf")
    assert any("outside [0, 1]" in w for w in load_scene(tmp_path / "o.gltf").warnings)


def test_generated_uvs_split_vertices_and_are_shared_by_instances(tmp_path):
    _box_builder().write(tmp_path / "b.gltf")
    s = load_scene(tmp_path / "b.gltf", generate_uvs=True)
    a, b = s.instances
    assert a.positions.shape[0] > 16                              # seams split vertices (2 x 8 before)
    np.testing.assert_array_equal(a.uvs, b.uvs)
    assert a.uvs.min() >= 0 and a.uvs.max() <= 1
    # face order and corners preserved: the world triangles are the box's triangles
    tri_world = np.vstack([BOX_P[BOX_T[:6]], BOX_P[BOX_T[6:]]]) + [5, 0, 0]
    np.testing.assert_allclose(s.origin + a.positions[a.triangles.astype(int)], tri_world, atol=1e-6)
    # mirrored instance: same UV layout, winding reversed
    np.testing.assert_array_equal(b.triangles, a.triangles[:, [0, 2, 1]])
    # charts do not overlap and every triangle has UV area
    uv, t = a.uvs, a.triangles.astype(int)
    e1, e2 = uv[t[:, 1]] - uv[t[:, 0]], uv[t[:, 2]] - uv[t[:, 0]]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert (area > 1e-4).all() and area.sum() <= 1
    assert _covered_count(uv, t).max() == 1
    parts = s.asset.generated_uvs[0]
    assert len(parts) == 2 and all(p is not None for p in parts)
    # normals were computed on the split mesh: each face of the box is flat
    fn = np.cross(a.positions[t[:, 1]] - a.positions[t[:, 0]], a.positions[t[:, 2]] - a.positions[t[:, 0]])
    assert (np.einsum("ij,ij->i", a.normals[t[:, 0]], fn) > 0).all()


def test_partial_uvs_regenerate_whole_mesh(tmp_path):
    b = GltfBuilder()
    uvq = np.array([[0, 0], [1, 0], [0, 1]], np.float32)
    m = b.add_mesh(primitives=[dict(positions=TRI_P, uv1=uvq), dict(positions=TRI_P + [0, 0, 1])])
    b.add_node(m)
    b.write(tmp_path / "p.gltf")
    s = load_scene(tmp_path / "p.gltf", generate_uvs=True)
    assert any(w.startswith("/meshes/0: primitive 1 has no TEXCOORD_1") for w in s.warnings)
    uv, t = s.instances[0].uvs, s.instances[0].triangles.astype(int)
    assert _covered_count(uv, t).max() == 1                        # one atlas for both primitives


def test_disk_cache_and_memo(tmp_path, monkeypatch):
    _box_builder().write(tmp_path / "b.gltf")
    first = load_scene(tmp_path / "b.gltf", generate_uvs=True).instances[0]
    files = list((tmp_path / "uvcache").glob("*.npz"))
    assert len(files) == 1 and len(files[0].stem) == 64

    def boom(*a, **k):
        raise AssertionError("xatlas must not run: the result is cached")

    real = uvgen._run_xatlas
    monkeypatch.setattr(uvgen, "_run_xatlas", boom)
    files[0].rename(files[0].with_suffix(".bak"))
    again = load_scene(tmp_path / "b.gltf", generate_uvs=True).instances[0]     # from the memo
    np.testing.assert_array_equal(again.uvs, first.uvs)
    files[0].with_suffix(".bak").rename(files[0])
    uvgen.clear_memo()
    disk = load_scene(tmp_path / "b.gltf", generate_uvs=True).instances[0]      # from the disk cache
    np.testing.assert_array_equal(disk.uvs, first.uvs)
    np.testing.assert_array_equal(disk.triangles, first.triangles)
    # a corrupt cache file is ignored and rewritten
    files[0].write_bytes(b"garbage")
    uvgen.clear_memo()
    monkeypatch.setattr(uvgen, "_run_xatlas", real)
    regen = load_scene(tmp_path / "b.gltf", generate_uvs=True).instances[0]
    np.testing.assert_array_equal(regen.uvs, first.uvs)
    assert files[0].stat().st_size > 100


def test_cache_key_depends_on_content():
    k1 = uvgen.cache_key([(BOX_P, BOX_T)], 1024, 4)
    assert k1 == uvgen.cache_key([(BOX_P.copy(), BOX_T.astype(np.uint32))], 1024, 4)
    p2 = BOX_P.copy()
    p2[0, 0] = 1e-3
    assert k1 != uvgen.cache_key([(p2, BOX_T)], 1024, 4)
    assert k1 != uvgen.cache_key([(BOX_P, BOX_T[:, [0, 2, 1]])], 1024, 4)
    assert k1 != uvgen.cache_key([(BOX_P, BOX_T)], 512, 4)


def test_cache_that_fails_validation_is_ignored(tmp_path):
    parts = uvgen.generate_lightmap_uvs([(BOX_P, BOX_T)], cache_dir=tmp_path)
    (f,) = tmp_path.glob("*.npz")
    bad = uvgen.ChartedPrimitive(parts[0].vmapping[::-1].copy(), parts[0].triangles, parts[0].uvs)
    uvgen._store(f, [bad])
    assert uvgen._load(f, [(BOX_P, BOX_T.astype(np.uint32))]) is None
    uvgen.clear_memo()
    again = uvgen.generate_lightmap_uvs([(BOX_P, BOX_T)], cache_dir=tmp_path)
    np.testing.assert_array_equal(again[0].vmapping, parts[0].vmapping)


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("IES_BAKE_CACHE", str(tmp_path / "x"))
    assert uvgen.default_cache_dir() == tmp_path / "x"
    monkeypatch.delenv("IES_BAKE_CACHE")
    monkeypatch.setattr(uvgen.sys, "platform", "linux")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert uvgen.default_cache_dir() == tmp_path / "xdg" / "ies_bake" / "uv"

"""Materials: diffuse albedo and emission at surface samples, held to values the tests compute on
their own (the IEC 61966-2-1 curve, the KHR_texture_transform matrices, texel lookups written out
here), and every bad-material case answered with a clean error at its JSON pointer."""
from __future__ import annotations

import io
import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from ies_bake import BakeSettings
from ies_bake.errors import BakeError, GltfError
from ies_bake.raster import rasterize
from ies_bake.scene import build_scene, load_scene
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.scene.gltf_read import read_asset
from ies_bake.scene.materials import barycentrics, surface_maps
from ies_bake.scene.textures import MAX_IMAGE_SIDE, srgb_to_linear
from test_gltf_write import validator  # noqa: F401  (the Khronos validator fixture)

# A 2 m x 1 m quad in the z = 0 plane; TEXCOORD_0 is a skewed affine function of (x, y), so the
# test knows it at any point without barycentrics.
QUAD_P = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]], np.float32)
QUAD_N = np.tile(np.float32([0, 0, 1]), (4, 1))
QUAD_T = np.array([[0, 1, 2], [0, 2, 3]])
UV1 = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float32)


def uv0_at(xy: np.ndarray) -> np.ndarray:
    return np.stack([0.5 * xy[:, 0] + 0.1 * xy[:, 1], 0.9 * xy[:, 1] + 0.05], axis=1)


def srgb_closed_form(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def checker_image(h=8, w=8) -> np.ndarray:
    """(h, w, 3) uint8, every texel a different colour, B a checkerboard."""
    r, c = np.mgrid[0:h, 0:w]
    return np.stack([(r * w + c) * 255 // (h * w - 1), 255 - c * 30, np.where((r + c) % 2, 230, 20)],
                    axis=2).astype(np.uint8)


def png_bytes(a: np.ndarray, fmt="PNG") -> bytes:
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format=fmt)
    return buf.getvalue()


def quad_builder(material=None, **mesh):
    b = GltfBuilder()
    mi = None if material is None else b.add_material(**material)
    m = b.add_mesh(QUAD_P, QUAD_N, uv0=uv0_at(QUAD_P[:, :2].astype(np.float64)), uv1=UV1, indices=QUAD_T,
                   name="quad", material=mi, **mesh)
    b.add_node(m, name="quad")
    return b


def write_and_load(b: GltfBuilder, tmp_path, edit=None, name="q.gltf"):
    path = tmp_path / name
    b.write(path)
    if edit is not None:
        doc = json.loads(path.read_text())
        edit(doc)
        path.write_text(json.dumps(doc))
    return world_frame(load_scene(path))


def world_frame(scene):
    """The scene with its arrays back in world coordinates (origin 0), so the tests can place
    sample points by their world position; materials do not depend on the frame."""
    for inst in scene.instances:
        inst.positions = (inst.positions.astype(np.float64) + scene.origin).astype(np.float32)
    for light in scene.lights:
        light.position = light.position + scene.origin
    scene.origin = np.zeros(3)
    return scene


def points_on_quad(n=400, seed=1):
    """Random points inside the quad and the index of the triangle holding each."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0.01, 0.01], [1.99, 0.99], (n, 2))
    tri = (xy[:, 1] > xy[:, 0] / 2).astype(np.int32)        # triangle 0 lies below the diagonal
    pts = np.c_[xy, np.zeros(n)].astype(np.float32)
    return SimpleNamespace(positions=pts, triangle=tri), pts[:, :2].astype(np.float64)


def transform_matrix(offset, rotation, scale):
    """KHR_texture_transform: T * R * S, the extension's matrices written out."""
    t = np.array([[1, 0, offset[0]], [0, 1, offset[1]], [0, 0, 1]], np.float64)
    c, s = np.cos(rotation), np.sin(rotation)
    r = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]], np.float64)
    sc = np.diag([scale[0], scale[1], 1.0])
    return t @ r @ sc


# --------------------------------------------------------------------------------------------
# Decoding and lookups


def test_srgb_curve_is_iec_61966_2_1():
    c = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(srgb_to_linear(c), srgb_closed_form(c), rtol=1e-15, atol=0)
    assert srgb_to_linear(0.0) == 0.0 and srgb_to_linear(1.0) == pytest.approx(1.0, abs=1e-15)
    # the two pieces meet at the threshold (continuous to 1e-7, as the standard's constants give)
    assert abs(0.04045 / 12.92 - ((0.04045 + 0.055) / 1.055) ** 2.4) < 1e-7


def test_every_8_bit_value_decodes_to_the_curve(tmp_path):
    """A 16 x 16 PNG holding all 256 values; sampled at texel centres (NEAREST) it gives the
    closed-form sRGB decode in R and G, B stays linear through the factor, alpha is ignored."""
    v = np.arange(256, dtype=np.uint8).reshape(16, 16)
    img = np.stack([v, v[::-1], v, np.full_like(v, 7)], axis=2)
    b = quad_builder(dict(base_color=(1, 1, 0.5, 1), base_color_texture=png_bytes(img),
                          sampler={"magFilter": 9728}))
    s = write_and_load(b, tmp_path)
    # texel centres: solve uv0 = ((c + 0.5) / 16, (r + 0.5) / 16) for (x, y)
    r, c = np.mgrid[0:16, 0:16]
    uv = np.stack([(c.ravel() + 0.5) / 16, (r.ravel() + 0.5) / 16], axis=1)
    y = (uv[:, 1] - 0.05) / 0.9
    x = (uv[:, 0] - 0.1 * y) / 0.5
    inside = (y > 0) & (y < 1) & (x > 0) & (x < 2)
    xy = np.c_[x, y][inside]
    tex = SimpleNamespace(positions=np.c_[xy, np.zeros(len(xy))].astype(np.float32),
                          triangle=(xy[:, 1] > xy[:, 0] / 2).astype(np.int32))
    albedo, emission = surface_maps(s, 0, tex)
    values = v.ravel()[inside] / 255.0
    flipped = v[::-1].ravel()[inside] / 255.0
    np.testing.assert_allclose(albedo[:, 0], srgb_closed_form(values), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(albedo[:, 1], srgb_closed_form(flipped), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(albedo[:, 2], 0.5 * srgb_closed_form(values), rtol=1e-6, atol=1e-7)
    assert inside.sum() > 150 and not emission.any()


@pytest.mark.parametrize("filter_", ["nearest", "linear"])
@pytest.mark.parametrize("wrap", [10497, 33071, 33648])
def test_textured_quad_with_transform_matches_independent_lookup(tmp_path, filter_, wrap):
    """Checkerboard texture, KHR_texture_transform (offset, rotation, scale), a wrap mode and a
    filter: surface_maps at random points equals the texel colour the test looks up itself in an
    explicitly tiled (or mirrored, or edge-extended) copy of the image."""
    img8 = checker_image()
    offset, rotation, scale = (0.3, -0.2), 0.4, (2.5, 1.7)
    factor = np.array([0.9, 0.8, 0.6])
    sampler = {"wrapS": wrap, "wrapT": wrap, "magFilter": 9728 if filter_ == "nearest" else 9729}
    b = quad_builder(dict(base_color=(*factor, 1.0), base_color_texture=png_bytes(img8),
                          texture_transform={"offset": list(offset), "rotation": rotation, "scale": list(scale)},
                          sampler=sampler))
    s = write_and_load(b, tmp_path)
    texels, xy = points_on_quad()
    albedo, _ = surface_maps(s, 0, texels)

    uv = (transform_matrix(offset, rotation, scale) @ np.c_[uv0_at(xy), np.ones(len(xy))].T).T[:, :2]
    lin = srgb_closed_form(img8 / 255.0)
    h, w = lin.shape[:2]
    # a big explicit canvas of the wrapped image covering texel indices -P..P-1 on both axes
    P = 8 * max(h, w)
    if wrap == 10497:
        canvas = np.tile(lin, (2 * P // h, 2 * P // w, 1))
    elif wrap == 33648:
        cell = np.concatenate([lin, lin[::-1]], axis=0)
        cell = np.concatenate([cell, cell[:, ::-1]], axis=1)
        canvas = np.tile(cell, (P // h, P // w, 1))
    else:
        canvas = np.pad(lin, ((P, P - h), (P, P - w), (0, 0)), mode="edge")
    x, y = uv[:, 0] * w + P, uv[:, 1] * h + P        # canvas texel coordinates
    assert x.min() > 1 and y.min() > 1 and x.max() < 2 * P - 1 and y.max() < 2 * P - 1
    if filter_ == "nearest":
        keep = (np.abs(x - np.round(x)) > 1e-3) & (np.abs(y - np.round(y)) > 1e-3)   # not on a texel edge
        expect = canvas[np.floor(y).astype(int), np.floor(x).astype(int)]
    else:
        keep = np.ones(len(x), bool)
        x0, y0 = np.floor(x - 0.5).astype(int), np.floor(y - 0.5).astype(int)
        fx, fy = (x - 0.5 - x0)[:, None], (y - 0.5 - y0)[:, None]
        expect = ((canvas[y0, x0] * (1 - fx) + canvas[y0, x0 + 1] * fx) * (1 - fy)
                  + (canvas[y0 + 1, x0] * (1 - fx) + canvas[y0 + 1, x0 + 1] * fx) * fy)
    assert keep.sum() > 300
    np.testing.assert_allclose(albedo[keep], (expect * factor)[keep], rtol=1e-5, atol=2e-6)
    # the texture really varies over the points (a constant lookup would not pass this)
    assert albedo[:, 2].max() > 3 * albedo[:, 2].min()


def test_rasterised_texels_sample_the_texture_at_their_positions(tmp_path):
    """Real Texels of the textured quad: every sample's albedo is the bilinear lookup at the
    sample's own position (TEXCOORD_0 known in closed form), so triangle indices and barycentrics
    are wired right."""
    img8 = checker_image(4, 4)
    s = write_and_load(quad_builder(dict(base_color_texture=png_bytes(img8))), tmp_path)
    t = rasterize(s.instances[0], 32, 32, samples=2)
    albedo, _ = surface_maps(s, 0, t)
    uv = uv0_at(t.positions[:, :2].astype(np.float64))
    lin = np.tile(srgb_closed_form(img8 / 255.0), (3, 3, 1))    # REPEAT, indices -4..7
    x, y = uv[:, 0] * 4 - 0.5 + 4, uv[:, 1] * 4 - 0.5 + 4
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    expect = ((lin[y0, x0] * (1 - fx) + lin[y0, x0 + 1] * fx) * (1 - fy)
              + (lin[y0 + 1, x0] * (1 - fx) + lin[y0 + 1, x0 + 1] * fx) * fy)
    assert len(t) > 3000
    np.testing.assert_allclose(albedo, expect, atol=2e-5)


def test_texcoord_override_of_the_transform_samples_that_set(tmp_path):
    """KHR_texture_transform.texCoord = 1 makes the texture follow TEXCOORD_1 (= UV1 here)."""
    img8 = checker_image()
    b = quad_builder(dict(base_color_texture=png_bytes(img8), texture_transform={"texCoord": 1},
                          sampler={"magFilter": 9728, "wrapS": 33071, "wrapT": 33071}))
    s = write_and_load(b, tmp_path)
    assert set(s.instances[0].texcoords) == {1}
    texels, xy = points_on_quad()
    albedo, _ = surface_maps(s, 0, texels)
    u, v = xy[:, 0] / 2, 1 - xy[:, 1]                       # UV1 of the quad
    col, row = np.floor(u * 8).astype(int), np.floor(v * 8).astype(int)
    keep = (np.abs(u * 8 - np.round(u * 8)) > 1e-3) & (np.abs(v * 8 - np.round(v * 8)) > 1e-3)
    np.testing.assert_allclose(albedo[keep], srgb_closed_form(img8[row, col] / 255.0)[keep], rtol=1e-5, atol=1e-7)


def test_barycentrics_recover_the_weights_that_made_the_points():
    rng = np.random.default_rng(5)
    pos = rng.normal(size=(30, 3)).astype(np.float32)
    tris = rng.integers(0, 30, (40, 3))
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])]
    which = rng.integers(0, len(tris), 500)
    lam = rng.dirichlet([1, 1, 1], 500)
    corners = pos[tris[which]].astype(np.float64)
    pts = np.einsum("kj,kjc->kc", lam, corners)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    off_plane = pts + 0.01 * normal                          # projection ignores the normal offset
    for p in (pts, off_plane):
        got = barycentrics(pos, tris, which, p)
        np.testing.assert_allclose(got, lam, atol=1e-9)
    outside = corners[:, 0] + 2.0 * (corners[:, 0] - corners[:, 1])   # beyond vertex 0
    got = barycentrics(pos, tris, which, outside)
    assert (got >= 0).all() and np.allclose(got.sum(axis=1), 1)


# --------------------------------------------------------------------------------------------
# Factors, defaults, overrides, emission


def test_metallic_scales_the_diffuse_share(tmp_path):
    for metallic, want in ((1.0, 0.0), (0.25, 0.75), (0.0, 1.0)):
        s = write_and_load(quad_builder(dict(base_color=(0.6, 0.4, 0.2, 0.3), metallic=metallic)), tmp_path)
        albedo, _ = surface_maps(s, 0, points_on_quad(50)[0])
        np.testing.assert_allclose(albedo, np.tile(np.array([0.6, 0.4, 0.2]) * want, (50, 1)), rtol=1e-6, atol=1e-8)


def test_metallic_roughness_texture_blue_channel_is_linear_metalness(tmp_path):
    mr = np.zeros((2, 2, 3), np.uint8)
    mr[..., 2] = 51                                          # metalness 0.2, linear
    mr[..., 1] = 255                                         # roughness: ignored
    b = quad_builder(dict(base_color=(0.5, 0.5, 0.5, 1), metallic=0.5))
    img = b.add_image(png_bytes(mr))

    def edit(doc):
        doc["textures"] = [{"source": img}]
        doc["materials"][0]["pbrMetallicRoughness"]["metallicRoughnessTexture"] = {"index": 0}

    s = write_and_load(b, tmp_path, edit)
    albedo, _ = surface_maps(s, 0, points_on_quad(50)[0])
    np.testing.assert_allclose(albedo, 0.5 * (1 - 0.5 * 0.2), rtol=1e-6)


def test_primitives_without_material_get_the_default_and_albedo_overrides_all(tmp_path):
    b = GltfBuilder()
    red = b.add_material((0.8, 0.1, 0.1, 1.0))
    uv0 = uv0_at(QUAD_P[:, :2].astype(np.float64))
    m = b.add_mesh(primitives=[dict(positions=QUAD_P, normals=QUAD_N, uv0=uv0, uv1=UV1 * 0.5, indices=QUAD_T[:1],
                                    material=red),
                               dict(positions=QUAD_P, normals=QUAD_N, uv0=uv0, uv1=UV1 * 0.5 + 0.5,
                                    indices=QUAD_T[1:])], name="two")
    b.add_node(m, name="two")
    s = write_and_load(b, tmp_path)
    inst = s.instances[0]
    assert inst.material.tolist() == [0, -1] and s.materials[0].index == red
    texels, _ = points_on_quad()
    on_red = texels.triangle == 0
    albedo, emission = surface_maps(s, 0, texels)
    np.testing.assert_allclose(albedo[on_red], np.tile([0.8, 0.1, 0.1], (on_red.sum(), 1)), rtol=1e-6)
    np.testing.assert_array_equal(albedo[~on_red], np.float32(0.5))
    albedo, _ = surface_maps(s, 0, texels, default_albedo=0.2)
    np.testing.assert_array_equal(albedo[~on_red], np.float32(0.2))
    albedo, _ = surface_maps(s, 0, texels, albedo=0.9)
    np.testing.assert_array_equal(albedo, np.float32(0.9))
    assert not emission.any()


def test_emission_is_factor_times_strength_times_texture_in_nits(tmp_path):
    b = quad_builder(dict(base_color=(0.2, 0.2, 0.2, 1), emissive=(0.5, 0.25, 1.0), emissive_strength=40.0))
    s = write_and_load(b, tmp_path)
    texels = points_on_quad(60)[0]
    albedo, emission = surface_maps(s, 0, texels, albedo=0.7)
    np.testing.assert_allclose(emission, np.tile([20.0, 10.0, 40.0], (60, 1)), rtol=1e-6)
    np.testing.assert_array_equal(albedo, np.float32(0.7))        # the override keeps the emission
    assert "KHR_materials_emissive_strength" in s.asset.json["extensionsUsed"]

    # with an emissive texture (sRGB) the radiance is scaled texel by texel
    grey = np.full((2, 2, 3), 188, np.uint8)
    img = b.add_image(png_bytes(grey))

    def edit(doc):
        doc["textures"] = [{"source": img}]
        doc["materials"][0]["emissiveTexture"] = {"index": 0}

    s = write_and_load(b, tmp_path, edit)
    _, emission = surface_maps(s, 0, texels)
    np.testing.assert_allclose(emission, np.tile([20.0, 10.0, 40.0], (60, 1)) * srgb_closed_form(188 / 255),
                               rtol=1e-6)
    # without the extension, emissiveFactor alone is the radiance in nits
    s = write_and_load(quad_builder(dict(emissive=(1.0, 0.5, 0.0))), tmp_path)
    np.testing.assert_allclose(surface_maps(s, 0, texels)[1], np.tile([1.0, 0.5, 0.0], (60, 1)))


def test_settings_and_cli_validate_albedos(tmp_path):
    assert BakeSettings().default_albedo == 0.5 and BakeSettings().albedo is None
    for kw in ({"default_albedo": -0.1}, {"default_albedo": float("nan")}, {"albedo": 1.5}, {"albedo": True}):
        with pytest.raises(BakeError, match=f"--{next(iter(kw)).replace('_', '-')}"):
            BakeSettings(**kw)
    r = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(tmp_path / "x.glb"), "-o",
                        str(tmp_path / "o"), "--albedo", "1.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--albedo" in r.stderr and "Traceback" not in r.stderr


def test_only_used_materials_are_read(tmp_path):
    """A material no primitive uses may hold an undecodable image: nothing decodes it."""
    b = quad_builder(dict(base_color=(0.3, 0.3, 0.3, 1)))
    b.add_material(base_color_texture=b"not an image at all")
    s = write_and_load(b, tmp_path)
    assert [m.index for m in s.materials] == [0]


def test_baked_gltf_keeps_materials_and_images(tmp_path):
    from ies_bake import bake, write_outputs
    from ies_bake.photometry import isotropic_profile

    b = quad_builder(dict(base_color=(0.9, 0.8, 0.7, 1), base_color_texture=checker_image()))
    lamp = b.add_ies_profile(isotropic_profile(100.0))
    b.add_node(light=lamp, translation=(1, 0.5, 1))
    b.write(tmp_path / "q.glb")
    scene = load_scene(tmp_path / "q.glb")
    write_outputs(bake(scene, BakeSettings(resolution=16, samples=1, previews=False)), tmp_path / "out")
    again = load_scene(tmp_path / "out" / "q.baked.gltf")
    texels = points_on_quad(100)[0]
    np.testing.assert_array_equal(surface_maps(again, 0, texels)[0], surface_maps(scene, 0, texels)[0])


# --------------------------------------------------------------------------------------------
# Bad material data


def _textured(tmp_path):
    return quad_builder(dict(base_color=(0.5, 0.5, 0.5, 1), base_color_texture=checker_image(2, 2)))


def _image_uri(uri):
    """Edit: image 0 read from ``uri`` instead of its bufferView."""
    def edit(d):
        d["images"][0] = {"uri": uri}
    return edit


BAD_CASES = {
    "material index": (lambda d: d["meshes"][0]["primitives"][0].update(material=5),
                       "/meshes/0/primitives/0/material", "out of range"),
    "texture index": (lambda d: d["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"].update(index=3),
                      "/materials/0/pbrMetallicRoughness/baseColorTexture/index", "out of range"),
    "image index": (lambda d: d["textures"][0].update(source=9), "/textures/0/source", "out of range"),
    "sampler wrap": (lambda d: (d.setdefault("samplers", []).append({"wrapS": 1}), d["textures"][0].update(sampler=0)),
                     "/samplers/0/wrapS", "wrap mode"),
    "negative base colour": (lambda d: d["materials"][0]["pbrMetallicRoughness"].update(baseColorFactor=[0.5, -0.2, 0.5, 1]),
                             "/materials/0/pbrMetallicRoughness/baseColorFactor", "component 1"),
    "negative metallic": (lambda d: d["materials"][0]["pbrMetallicRoughness"].update(metallicFactor=-1),
                          "/materials/0/pbrMetallicRoughness/metallicFactor", "negative"),
    "negative emissive": (lambda d: d["materials"][0].update(emissiveFactor=[0, -1, 0]),
                          "/materials/0/emissiveFactor", "component 1"),
    "negative strength": (lambda d: d["materials"][0].update(
        extensions={"KHR_materials_emissive_strength": {"emissiveStrength": -3}}),
        "/materials/0/extensions/KHR_materials_emissive_strength/emissiveStrength", "minimum"),
    # finite but overflowing the bounce maps (it was an error without the file, at the node)
    "huge strength": (lambda d: d["materials"][0].update(
        emissiveFactor=[1, 1, 1], extensions={"KHR_materials_emissive_strength": {"emissiveStrength": 1e308}}),
        "/materials/0/extensions/KHR_materials_emissive_strength/emissiveStrength", "not plausible"),
    "missing texcoord set": (lambda d: d["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"].update(texCoord=3),
                             "/meshes/0/primitives/0/attributes", "TEXCOORD_3"),
    "image escapes folder": (_image_uri("../elsewhere/albedo.png"), "/images/0/uri", "outside the asset folder"),
    "image network": (_image_uri("https://example.com/a.png"), "/images/0/uri", "network"),
    "image not decodable": (_image_uri("data:image/png;base64,aGVsbG8gd29ybGQ="), "/images/0", "cannot decode"),
    "image missing file": (_image_uri("nope.png"), "/images/0/uri", "cannot read"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_material_data_is_a_clean_error(tmp_path, case):
    edit, pointer, reason = BAD_CASES[case]
    with pytest.raises(GltfError) as e:
        write_and_load(_textured(tmp_path), tmp_path, edit)
    assert e.value.pointer == pointer, str(e.value)
    assert reason in e.value.reason and "q.gltf" in str(e.value)


def test_non_finite_factors_name_their_pointer(tmp_path):
    _textured(tmp_path).write(tmp_path / "q.gltf")
    text = (tmp_path / "q.gltf").read_text()
    doc = json.loads(text)
    doc["materials"][0]["emissiveFactor"] = [0, 0, 0]
    (tmp_path / "q.gltf").write_text(json.dumps(doc).replace('"emissiveFactor": [0, 0, 0]',
                                                             '"emissiveFactor": [0, 1e999, 0]'))
    with pytest.raises(GltfError) as e:                       # JSON 1e999 parses as infinity
        load_scene(tmp_path / "q.gltf")
    # refused at load by the document check (scene.gltf_check), at the number itself
    assert e.value.pointer == "/materials/0/emissiveFactor/1" and "not a finite double" in e.value.reason
    doc["materials"][0]["emissiveFactor"] = [0, 0, 0]
    doc["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"] = [0.5, float("nan"), 0.5, 1]
    (tmp_path / "q.gltf").write_text(json.dumps({**doc, "materials": []}))
    asset = read_asset(tmp_path / "q.gltf")
    asset.json["materials"] = doc["materials"]               # NaN cannot be written as JSON: set it here
    with pytest.raises(GltfError) as e:
        build_scene(asset)
    assert e.value.pointer == "/materials/0/pbrMetallicRoughness/baseColorFactor" and "non-finite" in e.value.reason


@pytest.mark.parametrize("kind", ["gif", "too large"])
def test_unsupported_or_huge_images_are_refused(tmp_path, kind):
    if kind == "gif":
        data, reason = png_bytes(checker_image(2, 2), fmt="GIF"), "GIF images are not supported"
    else:
        data, reason = png_bytes(np.zeros((1, MAX_IMAGE_SIDE + 1, 3), np.uint8)), f"at most {MAX_IMAGE_SIDE}"
    b = quad_builder(dict(base_color_texture=data))
    with pytest.raises(GltfError) as e:
        write_and_load(b, tmp_path)
    assert e.value.pointer == "/images/0" and reason in e.value.reason


def test_cli_reports_bad_material_in_one_line(tmp_path):
    b = _textured(tmp_path)
    from ies_bake.photometry import isotropic_profile

    b.add_node(light=b.add_ies_profile(isotropic_profile(10.0)), translation=(1, 0.5, 1))
    b.write(tmp_path / "q.gltf")
    doc = json.loads((tmp_path / "q.gltf").read_text())
    doc["meshes"][0]["primitives"][0]["material"] = 7
    (tmp_path / "q.gltf").write_text(json.dumps(doc))
    r = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(tmp_path / "q.gltf"), "-o",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "q.gltf" in lines[0] and "/meshes/0/primitives/0/material" in lines[0]


# --------------------------------------------------------------------------------------------
# The demo's materials


def test_demo_surfaces_have_their_documented_matte_albedos(tmp_path):
    from ies_bake.demo import build_demo_scene

    s = load_scene(build_demo_scene(tmp_path / "room.glb"))
    want = {"floor": 0.3, "ceiling": 0.8}
    for i, inst in enumerate(s.instances):
        assert inst.material is not None and (inst.material >= 0).all(), inst.name
        albedo, emission = surface_maps(s, i, SimpleNamespace(positions=inst.positions[inst.triangles[:, 0]],
                                                              triangle=np.arange(len(inst.triangles))))
        expect = want.get(inst.name, 0.7 if inst.name.startswith("wall_") else 0.5)
        assert albedo.mean() == pytest.approx(expect, abs=1e-6), inst.name
        assert not emission.any()
    assert all(m.metallic == 0.0 for m in s.materials)
    floor = s.materials[s.instances[0].material[0]]
    assert floor.base_color[0] > floor.base_color[1] > floor.base_color[2]     # warm


def test_builder_materials_pass_the_validator(tmp_path, validator):
    b = quad_builder(dict(base_color=(0.9, 0.8, 0.7, 1), base_color_texture=checker_image(), emissive=(1, 1, 1),
                          emissive_strength=5.0, texture_transform={"offset": [0.1, 0], "rotation": 0.2},
                          sampler={"wrapS": 33648, "magFilter": 9728}, name="checker"))
    b.write(tmp_path / "m.glb")
    report = validator(tmp_path / "m.glb")
    problems = [(m["code"], m.get("pointer")) for m in report["messages"] if m["severity"] <= 1]
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, problems


def test_texcoords_follow_the_vertex_split_of_generated_uvs(tmp_path, monkeypatch):
    """A welded cube (8 shared vertices) without TEXCOORD_1: xatlas must split its vertices to
    chart it; the material's TEXCOORD_0 is remapped with them, so texels still sample the texture
    at their own positions."""
    from ies_bake.scene import uvgen

    monkeypatch.setenv("IES_BAKE_CACHE", str(tmp_path / "uvcache"))
    uvgen.clear_memo()
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float32)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])

    def uv_of(p):
        return np.stack([0.7 * p[:, 0] + 0.3 * p[:, 2], 0.6 * p[:, 1] + 0.25 * p[:, 2]], axis=1)

    b = GltfBuilder()
    mat = b.add_material(base_color_texture=checker_image(4, 4), sampler={"magFilter": 9728})
    m = b.add_mesh(corners, uv0=uv_of(corners.astype(np.float64)), indices=faces, material=mat)
    b.add_node(m, name="cube")
    b.write(tmp_path / "g.gltf")
    s = load_scene(tmp_path / "g.gltf", generate_uvs=True)
    assert len(s.instances[0].positions) > 8                  # xatlas did split the vertices
    t = rasterize(s.instances[0], 64, 64)
    albedo, _ = surface_maps(s, 0, t)
    uv = uv_of(t.positions.astype(np.float64) + s.origin) * 4          # world positions: scene frame + origin
    keep = (np.abs(uv - np.round(uv)) > 1e-3).all(axis=1)
    lin = srgb_closed_form(checker_image(4, 4) / 255.0)
    expect = lin[np.floor(uv[:, 1]).astype(int) % 4, np.floor(uv[:, 0]).astype(int) % 4]
    assert keep.sum() > 1000
    np.testing.assert_allclose(albedo[keep], expect[keep], atol=1e-6)


def test_16_bit_and_jpeg_images_decode(tmp_path):
    """16-bit greyscale PNGs keep their precision (value / 65535); JPEG decodes through Pillow."""
    from ies_bake.scene.gltf_read import GltfAsset
    from ies_bake.scene.textures import decode_image

    grey = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5461)
    flat = np.full((8, 8, 3), 128, np.uint8)
    asset = GltfAsset(path="mem.gltf", json={"images": [
        {"uri": "grey16.png"}, {"uri": "flat.jpg"}]}, buffers=[], base_dir=str(tmp_path))
    Image.fromarray(grey).save(tmp_path / "grey16.png")
    Image.fromarray(flat).save(tmp_path / "flat.jpg", quality=100)
    g = decode_image(asset, 0, srgb=False)
    np.testing.assert_allclose(g[..., :3], np.repeat((grey / 65535.0)[..., None], 3, axis=2), atol=1e-7)
    np.testing.assert_allclose(decode_image(asset, 0, srgb=True)[..., 0], srgb_closed_form(grey / 65535.0), atol=1e-7)
    j = decode_image(asset, 1, srgb=True)
    np.testing.assert_allclose(j[..., :3], srgb_closed_form(128 / 255), atol=2e-3)
    assert (g[..., 3] == 1).all() and (j[..., 3] == 1).all()

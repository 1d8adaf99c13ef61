"""glTF materials -> diffuse albedo and emitted radiance at surface samples.

What is read
------------
``pbrMetallicRoughness``: the base colour is ``baseColorFactor`` times ``baseColorTexture`` (sRGB
decoded to linear), the metalness ``metallicFactor`` times the B channel of
``metallicRoughnessTexture`` (linear), and the **diffuse albedo** is ``baseColor.rgb * (1 -
metallic)`` (a metal reflects no diffuse light). Emission is ``emissiveFactor`` times
``emissiveTexture`` (sRGB) times ``KHR_materials_emissive_strength.emissiveStrength`` (1 without the
extension), read as **radiance in nits (cd/m^2)** per linear RGB channel: the surface is a
Lambertian emitter of that radiance. Alpha (``baseColorFactor[3]``, texture alpha, ``alphaMode``) is
ignored: every surface is opaque to light and bounces with its RGB albedo. Normal, occlusion and
other textures, and ``KHR_materials_*`` extensions other than emissive strength, do not change a
diffuse lightmap and are not read. Texture lookup (transform, wrap, filter, decoding) is
:mod:`ies_bake.scene.textures`.

Checks: a material, texture, sampler or image index out of range, a texture sampling a
``TEXCOORD_n`` its primitive lacks, an undecodable image or one outside the asset's folder raise
:class:`~ies_bake.errors.GltfError` at the JSON pointer. A negative or non-finite factor is an error
at the factor's pointer; a ``baseColorFactor``, ``metallicFactor`` or ``roughnessFactor`` above 1
(outside glTF's range) is clamped to 1 with a warning, an ``emissiveFactor`` above 1 is kept (it is
a radiance scale) with a warning. Only materials some instance uses are read, and only their images
are decoded, once per (image, colour space).

Samples
-------
:func:`surface_maps` evaluates an instance's materials at lightmap samples. A sample's barycentric
coordinates are recovered on the host in float64 from its position and its triangle's corners
(least-squares projection onto the triangle's plane, negative weights clipped and the rest
renormalised; the centroid for a triangle with no area), then the material's ``TEXCOORD_n`` is
interpolated with them.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import BakeError, GltfError
from .gltf_read import GltfAsset, as_object, get_number, get_numbers, json_kind
from .textures import TextureInfo, TextureRef, decode_image, read_texture_info, sample

# A triangle whose squared-area measure (|e0|^2 |e1|^2 - (e0.e1)^2) is below this fraction of
# |e0|^2 |e1|^2 has no usable plane: its samples take the centroid.
_DEGENERATE_RTOL = 1e-12


@dataclass
class Material:
    """One glTF material as the bake uses it (linear RGB; textures decoded).

    index : int, the glTF material index (``/materials/<index>``); name : str or None
    base_color : (4,) float64, ``baseColorFactor`` (linear RGBA in [0, 1]; alpha unused)
    metallic, roughness : float in [0, 1], the factors (roughness unused by a diffuse bake)
    emissive : (3,) float64 >= 0, ``emissiveFactor``; emissive_strength : float >= 0
    base_color_texture, metallic_roughness_texture, emissive_texture : TextureRef or None
    """

    index: int
    name: str | None
    base_color: np.ndarray
    metallic: float
    roughness: float
    emissive: np.ndarray
    emissive_strength: float
    base_color_texture: TextureRef | None = None
    metallic_roughness_texture: TextureRef | None = None
    emissive_texture: TextureRef | None = None

    @property
    def textures(self) -> list[TextureRef]:
        return [t for t in (self.base_color_texture, self.metallic_roughness_texture, self.emissive_texture)
                if t is not None]

    @property
    def emits(self) -> bool:
        return self.emissive_strength > 0 and bool(np.any(self.emissive > 0))

    def albedo(self, k: int, texcoords: dict[int, np.ndarray]) -> np.ndarray:
        """Diffuse albedo (k, 3) float64 in [0, 1] at k samples whose ``TEXCOORD_n`` values are
        ``texcoords[n]`` (k, 2) float64 (only the sets this material's textures use are read)."""
        base = np.broadcast_to(self.base_color[:3], (k, 3)).copy()
        if self.base_color_texture is not None:
            ref = self.base_color_texture
            base *= sample(ref, texcoords[ref.texcoord])[:, :3]
        metal = np.full((k, 1), self.metallic)
        if self.metallic_roughness_texture is not None:
            ref = self.metallic_roughness_texture
            metal *= sample(ref, texcoords[ref.texcoord])[:, 2:3]
        return np.clip(base * (1.0 - metal), 0.0, 1.0)

    def emission(self, k: int, texcoords: dict[int, np.ndarray]) -> np.ndarray:
        """Emitted radiance (k, 3) float64, nits per channel, at the samples (see :meth:`albedo`)."""
        out = np.broadcast_to(self.emissive * self.emissive_strength, (k, 3)).copy()
        if self.emissive_texture is not None and self.emits:
            ref = self.emissive_texture
            out *= sample(ref, texcoords[ref.texcoord])[:, :3]
        return out


# --------------------------------------------------------------------------------------------
# Parsing


#: Largest emitted luminance accepted, cd/m^2 (nits): far above any surface, and small enough that
#: the bounces' radiosity (pi L) and its sums stay finite in float32.
MAX_EMISSION_NITS = 1e12


def _factors(path, obj: dict, key: str, ptr: str, n: int, default, what: str, clamp: bool,
             warnings: list[str]) -> np.ndarray:
    """``n`` factors at ``obj[key]``: finite (get_numbers), >= 0, and above 1 clamped (``clamp``)
    or kept, with a warning either way."""
    v = get_numbers(path, obj, key, ptr, n, np.asarray(default, np.float64))
    fptr = f"{ptr}/{key}"
    for c, x in enumerate(v):
        if x < 0:
            raise GltfError(path, fptr, f"component {c} is {x:g}; {what} must be >= 0")
    if np.any(v > 1):
        action = "clamped to 1" if clamp else "kept as given (a radiance scale)"
        warnings.append(f"{fptr}: a component is above glTF's range [0, 1]; {action}")
        if clamp:
            v = np.minimum(v, 1.0)
    return v


def _factor(path, obj: dict, key: str, ptr: str, what: str, warnings: list[str]) -> float:
    v = get_number(path, obj, key, ptr, 1.0)
    if v < 0:
        raise GltfError(path, f"{ptr}/{key}", f"{v:g} is negative; {what} must be in [0, 1]")
    if v > 1:
        warnings.append(f"{ptr}/{key}: {v:g} is above glTF's range [0, 1]; clamped to 1")
        v = 1.0
    return float(v)


def _parse(asset: GltfAsset, i: int, warnings: list[str]) -> tuple[Material, dict[str, tuple[TextureInfo, bool]]]:
    """Material ``i``'s numbers (as a Material without textures) and its texture infos, slot ->
    (TextureInfo, sRGB), read from the JSON; no image is decoded here."""
    path, doc = asset.path, asset.json
    ptr = f"/materials/{i}"
    mat = as_object(path, doc["materials"][i], ptr)
    pbr_ptr = ptr + "/pbrMetallicRoughness"
    pbr = as_object(path, mat.get("pbrMetallicRoughness", {}), pbr_ptr)
    base = _factors(path, pbr, "baseColorFactor", pbr_ptr, 4, np.ones(4), "baseColorFactor", True, warnings)
    metallic = _factor(path, pbr, "metallicFactor", pbr_ptr, "metallicFactor", warnings)
    roughness = _factor(path, pbr, "roughnessFactor", pbr_ptr, "roughnessFactor", warnings)
    emissive = _factors(path, mat, "emissiveFactor", ptr, 3, np.zeros(3), "emissiveFactor", False, warnings)
    strength = 1.0
    exts = mat.get("extensions") or {}
    if not isinstance(exts, dict):
        raise GltfError(path, ptr + "/extensions", f"expected a JSON object, found {json_kind(exts)}")
    if "KHR_materials_emissive_strength" in exts:
        eptr = ptr + "/extensions/KHR_materials_emissive_strength"
        ext = as_object(path, exts["KHR_materials_emissive_strength"], eptr)
        strength = get_number(path, ext, "emissiveStrength", eptr, 1.0, minimum=0.0)
        peak = float(np.max(emissive)) * strength
        if not peak <= MAX_EMISSION_NITS:       # 1e308 once overflowed the bounce maps to infinity
            raise GltfError(path, eptr + "/emissiveStrength",
                            f"emissiveFactor x emissiveStrength = {peak:g} nits is not plausible "
                            f"(the sun's disc is ~1.6e9; limit {MAX_EMISSION_NITS:g})")
    textures = {}
    for slot, obj, optr, srgb in (("base_color_texture", pbr, pbr_ptr + "/baseColorTexture", True),
                                  ("metallic_roughness_texture", pbr, pbr_ptr + "/metallicRoughnessTexture", False),
                                  ("emissive_texture", mat, ptr + "/emissiveTexture", True)):
        key = optr.rsplit("/", 1)[1]
        if key in obj:
            textures[slot] = (read_texture_info(asset, obj[key], optr), srgb)
    name = mat.get("name") if isinstance(mat.get("name"), str) else None
    return Material(i, name, base, metallic, roughness, emissive, float(strength)), textures


def material_texcoord_sets(asset: GltfAsset, i: int) -> list[int]:
    """The ``TEXCOORD_n`` sets material ``i``'s base-colour, metallic-roughness and emissive
    textures sample (sorted; textures without a decodable source are not counted)."""
    _, textures = _parse(asset, i, [])
    return sorted({info.texcoord for info, _ in textures.values() if info.image is not None})


def _distinct(values: np.ndarray) -> np.ndarray:
    """The sorted distinct values of an integer array (np.unique without its import of numpy.ma,
    ~16 ms of every bake's process)."""
    v = np.sort(np.asarray(values).reshape(-1))
    return v[np.r_[True, v[1:] != v[:-1]]] if v.size else v


def read_materials(asset: GltfAsset, instances: list, warnings: list[str]) -> list[Material]:
    """The materials the ``instances`` use, in glTF index order, with their images decoded.

    Each instance's ``material`` holds glTF material indices on entry (-1: none) and indices into
    the returned list on return (a new array; -1 stays)."""
    used = sorted({int(m) for inst in instances if inst.material is not None for m in _distinct(inst.material)
                   if m >= 0})
    images: dict[tuple[int, bool], np.ndarray] = {}
    out = []
    for i in used:
        numbers, textures = _parse(asset, i, warnings)
        refs = {}
        for slot, (info, srgb) in textures.items():
            if info.image is None:
                warnings.append(f"{info.pointer}: texture {info.texture} has no PNG/JPEG source (an image "
                                "extension ies_bake does not decode); the factor alone is used")
                continue
            key = (info.image, srgb)
            if key not in images:
                images[key] = decode_image(asset, info.image, srgb=srgb)
            refs[slot] = TextureRef(images[key], info.texcoord, info.uv_from_texcoord, info.wrap_s, info.wrap_t,
                                    info.nearest, info.texture, info.pointer)
        out.append(replace(numbers, **refs))
    remap = np.full(len(asset.json.get("materials") or []) + 1, -1, np.int32)
    remap[np.asarray(used, np.int64)] = np.arange(len(used), dtype=np.int32)
    for inst in instances:
        if inst.material is not None:
            inst.material = remap[inst.material]   # -1 indexes the trailing -1
    return out


# --------------------------------------------------------------------------------------------
# Samples


def barycentrics(positions: np.ndarray, triangles: np.ndarray, triangle: np.ndarray,
                 points: np.ndarray) -> np.ndarray:
    """Barycentric weights (k, 3) float64 (>= 0, summing to 1) of ``points`` (k, 3) in their
    triangles ``triangles[triangle]`` of ``positions`` (n, 3) (rules in the module docstring)."""
    tri = triangles[triangle].astype(np.int64)
    a, b, c = (positions[tri[:, j]].astype(np.float64) for j in range(3))
    e0, e1, d = b - a, c - a, points.astype(np.float64) - a
    d00 = np.einsum("ij,ij->i", e0, e0)
    d01 = np.einsum("ij,ij->i", e0, e1)
    d11 = np.einsum("ij,ij->i", e1, e1)
    d20 = np.einsum("ij,ij->i", d, e0)
    d21 = np.einsum("ij,ij->i", d, e1)
    den = d00 * d11 - d01 * d01
    ok = den > _DEGENERATE_RTOL * d00 * d11
    safe = np.where(ok, den, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / safe, 1.0 / 3.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / safe, 1.0 / 3.0)
    lam = np.maximum(np.stack([1.0 - v - w, v, w], axis=1), 0.0)
    return lam / lam.sum(axis=1, keepdims=True)


def _check_albedo(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 <= value <= 1.0):  # NaN fails too
        raise BakeError(None, name, f"must be a number in [0, 1], got {value!r}")
    return float(value)


def surface_maps(scene, index: int, texels, *, default_albedo: float = 0.5, albedo: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample diffuse albedo and emitted radiance of instance ``scene.instances[index]``.

    texels : an :class:`ies_bake.raster.Texels` (or any object with ``positions`` (k, 3) float32,
        metres, world, and ``triangle`` (k,) int, the triangle index within the instance; nothing
        else is read), e.g. ray hits on the instance.
    default_albedo : grey albedo where a triangle's primitive has no material.
    albedo : when given, this grey albedo everywhere instead of the materials' (emission is kept).
    Returns albedo (k, 3) float32 linear RGB in [0, 1] (``baseColor * (1 - metallic)``) and
    emission (k, 3) float32, radiance in nits (cd/m^2) per channel (0 where none).
    """
    default_albedo = _check_albedo(default_albedo, "--default-albedo")
    if albedo is not None:
        albedo = _check_albedo(albedo, "--albedo")
    inst = scene.instances[index]
    tri = np.asarray(texels.triangle, np.int64)
    k = tri.shape[0]
    out_albedo = np.full((k, 3), default_albedo if albedo is None else albedo, np.float32)
    out_emission = np.zeros((k, 3), np.float32)
    if inst.material is None or k == 0:
        return out_albedo, out_emission
    mid = inst.material[tri]
    materials = scene.materials
    for m in np.unique(mid):
        if m < 0:
            continue
        mat = materials[m]
        if albedo is not None and not mat.emits:
            continue
        sel = np.flatnonzero(mid == m)
        sets = {ref.texcoord for ref in mat.textures}
        texcoords = {}
        if sets:
            lam = barycentrics(inst.positions, inst.triangles, tri[sel], texels.positions[sel])
            corners = inst.triangles[tri[sel]].astype(np.int64)
            for n in sets:
                tc = inst.texcoords[n]
                texcoords[n] = sum(lam[:, j:j + 1] * tc[corners[:, j]].astype(np.float64) for j in range(3))
        if albedo is None:
            out_albedo[sel] = mat.albedo(sel.shape[0], texcoords)
        if mat.emits:
            out_emission[sel] = mat.emission(sel.shape[0], texcoords)
    return out_albedo, out_emission


"""glTF textures: image decoding (Pillow), samplers, ``KHR_texture_transform`` and bilinear lookup.

Decoding
--------
Images are PNG or JPEG (the two formats core glTF 2.0 allows), read from a ``bufferView`` or a
``uri`` through :meth:`GltfAsset.read_uri` (the same folder and network rules as buffers) and decoded
by Pillow, never by hand. Any other format, an undecodable or truncated file, or a side above
:data:`MAX_IMAGE_SIDE` texels raises :class:`~ies_bake.errors.GltfError` at ``/images/<i>``. The
decoded image is (H, W, 4) float32, row 0 the image's top row (glTF UV v = 0): colour textures
(base colour, emissive) are decoded from sRGB with the exact IEC 61966-2-1 curve
(:func:`srgb_to_linear`), data textures (metallic-roughness) are the stored value / 255 (or / 65535
for 16-bit greyscale PNGs). Alpha is always linear. Embedded colour profiles (ICC, gAMA) and EXIF
orientation are ignored, as the glTF spec requires.

Sampling
--------
A texture reference is evaluated at the material's ``TEXCOORD_n`` (``texCoord``, which
``KHR_texture_transform`` may override), transformed by that extension's
``uv' = T(offset) R(rotation) S(scale) uv`` (the extension's matrices: ``u' = sx cos(r) u + sy sin(r) v
+ ox``, ``v' = -sx sin(r) u + sy cos(r) v + oy``). Texel (row r, column c) of an H x W image has its
centre at ``((c + 0.5) / W, (r + 0.5) / H)``. The sampler's ``magFilter`` picks the lookup: LINEAR
(default) is bilinear between the four nearest texel centres, NEAREST the texel containing the point.
Each texel index is wrapped on its own, as a GPU does: REPEAT (default) ``i mod W``, CLAMP_TO_EDGE
``clip(i, 0, W - 1)``, MIRRORED_REPEAT reflects every other period (the edge texel is repeated at
the seam). No mipmaps: a bake samples each texture at its S x S points per lightmap texel, so a
texture much finer than the lightmap is point-sampled (``minFilter`` is not used).
"""
from __future__ import annotations

from dataclasses import dataclass
import io
import warnings

import numpy as np

from ..errors import GltfError
from .accessors import buffer_view_bytes
from .gltf_read import GltfAsset, as_object, get_index, get_int, get_number, get_numbers, json_kind

#: Largest accepted image side, texels. A decoded 8192 x 8192 image is 1 GiB of float32 RGBA.
MAX_IMAGE_SIDE = 8192

REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT = 10497, 33071, 33648
NEAREST, LINEAR = 9728, 9729
_WRAPS = {REPEAT: "REPEAT", CLAMP_TO_EDGE: "CLAMP_TO_EDGE", MIRRORED_REPEAT: "MIRRORED_REPEAT"}
_MAG_FILTERS = (NEAREST, LINEAR)
_MIN_FILTERS = (9728, 9729, 9984, 9985, 9986, 9987)
_FORMATS = ("PNG", "JPEG")


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB decoding: encoded values in [0, 1] -> linear values in [0, 1] (float64).

    ``c / 12.92`` for ``c <= 0.04045``, else ``((c + 0.055) / 1.055) ** 2.4``."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((np.maximum(c, 0.04045) + 0.055) / 1.055) ** 2.4)


# The 256 sRGB values of 8-bit images, computed once in float64 then rounded to float32.
_SRGB_LUT = srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Images


def _image_bytes(asset: GltfAsset, i: int) -> bytes:
    path = asset.path
    ptr = f"/images/{i}"
    img = as_object(path, asset.json["images"][i], ptr)
    has_uri, has_view = "uri" in img, "bufferView" in img
    if has_uri == has_view:
        raise GltfError(path, ptr, "an image needs exactly one of 'uri' and 'bufferView'")
    if has_view:
        if "mimeType" not in img:
            raise GltfError(path, ptr + "/mimeType", "required with bufferView")
        k = get_index(path, asset.json, img, "bufferView", ptr, "bufferViews")
        return buffer_view_bytes(asset, k, ptr + "/bufferView")
    return asset.read_uri(img["uri"], ptr + "/uri")


def decode_image(asset: GltfAsset, i: int, *, srgb: bool) -> np.ndarray:
    """Image ``i`` of ``asset`` as (H, W, 4) float32 RGBA in [0, 1], row 0 = top; RGB decoded from
    sRGB when ``srgb`` (colour textures), else linear (data textures). GltfError at ``/images/i``
    for anything but a PNG or JPEG Pillow can decode, or a side above :data:`MAX_IMAGE_SIDE`."""
    from PIL import Image

    path, ptr = asset.path, f"/images/{i}"
    data = _image_bytes(asset, i)
    try:
        # Pillow warns (and past twice its limit, raises) on huge images: both mean "too big".
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(io.BytesIO(data))
            if im.format not in _FORMATS:
                raise GltfError(path, ptr, f"{im.format} images are not supported; glTF images are PNG or JPEG")
            w, h = im.size
            if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE:
                raise GltfError(path, ptr, f"image is {w} x {h} texels; at most {MAX_IMAGE_SIDE} per side is read")
            im.load()
            if im.mode.startswith("I"):           # 16-bit (or 32-bit) greyscale PNG
                grey = np.asarray(im).astype(np.float64) / 65535.0
                rgba = np.empty((h, w, 4), np.float32)
                rgba[..., :3] = (srgb_to_linear(grey) if srgb else grey)[..., None]
                rgba[..., 3] = 1.0
                return rgba
            raw = np.asarray(im.convert("RGBA"))
    except GltfError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise GltfError(path, ptr, f"image is too large to decode; at most {MAX_IMAGE_SIDE} texels per side "
                                   "is read") from None
    except MemoryError:
        raise
    except Exception as e:  # noqa: BLE001  Pillow's decoders raise many types on corrupt data
        raise GltfError(path, ptr, f"cannot decode the image: {type(e).__name__}: {e}") from None
    out = np.empty(raw.shape, np.float32)
    if srgb:
        out[..., :3] = _SRGB_LUT[raw[..., :3]]
    else:
        out[..., :3] = raw[..., :3] / np.float32(255.0)
    out[..., 3] = raw[..., 3] / np.float32(255.0)
    return out


# --------------------------------------------------------------------------------------------
# Texture references


@dataclass
class TextureRef:
    """One ``textureInfo`` of a material, resolved.

    image : (H, W, 4) float32 RGBA in [0, 1], linear (decoded, possibly shared with other refs)
    texcoord : int, the ``TEXCOORD_n`` set sampled (after any KHR_texture_transform override)
    uv_from_texcoord : (2, 3) float64 affine map (identity without KHR_texture_transform)
    wrap_s, wrap_t : int, glTF wrap enums (REPEAT 10497, CLAMP_TO_EDGE 33071, MIRRORED_REPEAT 33648)
    nearest : bool, the sampler's magFilter is NEAREST (else bilinear)
    texture : int, the glTF texture index; pointer : str, where the reference is in the document
    """

    image: np.ndarray
    texcoord: int
    uv_from_texcoord: np.ndarray
    wrap_s: int
    wrap_t: int
    nearest: bool
    texture: int
    pointer: str


@dataclass
class TextureInfo:
    """A ``textureInfo`` read from the JSON, before its image is decoded (see :func:`read_texture_info`)."""

    texture: int
    image: int | None
    texcoord: int
    uv_from_texcoord: np.ndarray
    wrap_s: int
    wrap_t: int
    nearest: bool
    pointer: str


def texture_transform(path, ext: dict, ptr: str) -> tuple[np.ndarray, int | None]:
    """(2, 3) affine ``uv' = M [u, v, 1]`` of a ``KHR_texture_transform`` object and its texCoord
    override (None if absent)."""
    ext = as_object(path, ext, ptr)
    ox, oy = get_numbers(path, ext, "offset", ptr, 2, np.zeros(2))
    rot = get_number(path, ext, "rotation", ptr, 0.0)
    sx, sy = get_numbers(path, ext, "scale", ptr, 2, np.ones(2))
    tc = get_int(path, ext, "texCoord", ptr, None)
    c, s = np.cos(rot), np.sin(rot)
    m = np.array([[sx * c, sy * s, ox], [-sx * s, sy * c, oy]], dtype=np.float64)
    return m, tc


def read_texture_info(asset: GltfAsset, info, ptr: str) -> TextureInfo:
    """Validate a ``textureInfo`` object at ``ptr`` and the texture and sampler it names."""
    path, doc = asset.path, asset.json
    info = as_object(path, info, ptr)
    t = get_index(path, doc, info, "index", ptr, "textures")
    texcoord = get_int(path, info, "texCoord", ptr, 0)
    m = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    exts = info.get("extensions") or {}
    if not isinstance(exts, dict):
        raise GltfError(path, ptr + "/extensions", f"expected a JSON object, found {json_kind(exts)}")
    if "KHR_texture_transform" in exts:
        m, override = texture_transform(path, exts["KHR_texture_transform"], ptr + "/extensions/KHR_texture_transform")
        if override is not None:
            texcoord = override
    tptr = f"/textures/{t}"
    tex = as_object(path, doc["textures"][t], tptr)
    image = get_index(path, doc, tex, "source", tptr, "images", default=None)
    wrap_s = wrap_t = REPEAT
    nearest = False
    if "sampler" in tex:
        s = get_index(path, doc, tex, "sampler", tptr, "samplers")
        sptr = f"/samplers/{s}"
        smp = as_object(path, doc["samplers"][s], sptr)
        wrap_s = get_int(path, smp, "wrapS", sptr, REPEAT)
        wrap_t = get_int(path, smp, "wrapT", sptr, REPEAT)
        for key, v in (("wrapS", wrap_s), ("wrapT", wrap_t)):
            if v not in _WRAPS:
                raise GltfError(path, f"{sptr}/{key}", f"{v} is not a wrap mode (10497 REPEAT, 33071 CLAMP_TO_EDGE, "
                                                       "33648 MIRRORED_REPEAT)")
        mag = get_int(path, smp, "magFilter", sptr, LINEAR)
        if mag not in _MAG_FILTERS:
            raise GltfError(path, sptr + "/magFilter", f"{mag} is not a magFilter (9728 NEAREST, 9729 LINEAR)")
        mn = get_int(path, smp, "minFilter", sptr, LINEAR)
        if mn not in _MIN_FILTERS:
            raise GltfError(path, sptr + "/minFilter", f"{mn} is not a minFilter (9728, 9729, 9984..9987)")
        nearest = mag == NEAREST
    return TextureInfo(t, image, texcoord, m, wrap_s, wrap_t, nearest, ptr)


# --------------------------------------------------------------------------------------------
# Lookup


def wrap_index(i: np.ndarray, n: int, mode: int) -> np.ndarray:
    """Integer texel indices ``i`` (any int array) wrapped into 0..n-1 by glTF wrap ``mode``."""
    if mode == CLAMP_TO_EDGE:
        return np.clip(i, 0, n - 1)
    if mode == MIRRORED_REPEAT:
        j = np.mod(i, 2 * n)
        return np.where(j < n, j, 2 * n - 1 - j)
    return np.mod(i, n)


def sample(ref: TextureRef, texcoords: np.ndarray) -> np.ndarray:
    """The texture at ``texcoords`` (k, 2) float64 (the untransformed TEXCOORD_n values): (k, 4)
    float64 linear RGBA, with the reference's transform, wrap modes and filter (module docstring)."""
    uv = texcoords @ ref.uv_from_texcoord[:, :2].T + ref.uv_from_texcoord[:, 2]
    h, w = ref.image.shape[:2]
    flat = ref.image.reshape(h * w, 4)          # one flat take per corner is faster than 2-D indexing
    x = uv[:, 0] * w
    y = uv[:, 1] * h
    if ref.nearest:
        c = wrap_index(np.floor(x).astype(np.int64), w, ref.wrap_s)
        r = wrap_index(np.floor(y).astype(np.int64), h, ref.wrap_t)
        return np.take(flat, r * w + c, axis=0).astype(np.float64)
    x -= 0.5
    y -= 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    c0, r0 = x0.astype(np.int64), y0.astype(np.int64)
    c = (wrap_index(c0, w, ref.wrap_s), wrap_index(c0 + 1, w, ref.wrap_s))
    r = (wrap_index(r0, h, ref.wrap_t) * w, wrap_index(r0 + 1, h, ref.wrap_t) * w)
    top = np.take(flat, r[0] + c[0], axis=0) * (1.0 - fx) + np.take(flat, r[0] + c[1], axis=0) * fx
    bottom = np.take(flat, r[1] + c[0], axis=0) * (1.0 - fx) + np.take(flat, r[1] + c[1], axis=0) * fx
    return top * (1.0 - fy) + bottom * fy

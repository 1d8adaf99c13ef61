"""Load-time checks of the parts of a glTF document that no stage decodes but the baked-glTF writer
copies (unused bufferViews and accessors, images, unused IES lights, top-level extensions).

Without them a bad field surfaces only when the bake is over and the scene is written back (an
IndexError after minutes of baking). :func:`check_document` runs when the asset is parsed, so every
such problem is a :class:`~ies_bake.errors.GltfError` with its JSON pointer before anything is baked:

- no number anywhere is infinite or NaN (``1e999`` parses to infinity in Python and cannot be
  written back as JSON);
- every top-level array (``accessors``, ``bufferViews``, ``materials``, ``textures``, ``images``,
  ``samplers``, ...) is an array of objects; every ``extensions`` is an object of objects; every
  ``name`` is a string;
- every bufferView lies inside its buffer; every accessor header is valid and names an existing
  bufferView; ``min``/``max`` are arrays of numbers;
- all accessors together declare at most ``limits.max_decoded_bytes`` of decoded data (each
  component counted as at least 4 bytes, as decoded to float32), checked before any is decoded;
- every image and ``EXT_lights_ies`` light URI obeys the URI safety rules (no folder escapes) and
  names a regular file that exists.
"""
from __future__ import annotations

from typing import Any

from ..errors import GltfError
from ..guards import MIB, file_size
from .accessors import accessor_info, buffer_view_range, check_zero_fill
from .gltf_format import COMPONENT_DTYPES
from .gltf_read import GltfAsset, as_object, get_index, get_int, get_list, json_kind, pointer_join, resolve_uri_path

#: Every top-level array property of glTF 2.0 (each item must be a JSON object).
TOP_LEVEL_ARRAYS = ("accessors", "animations", "buffers", "bufferViews", "cameras", "images", "materials",
                    "meshes", "nodes", "samplers", "scenes", "skins", "textures")


def check_document(asset: GltfAsset) -> None:
    """Raise GltfError (file, JSON pointer, reason) for the problems listed in the module docstring."""
    path, doc = asset.path, asset.json
    check_numbers(path, doc)
    for key in TOP_LEVEL_ARRAYS:
        for i, item in enumerate(get_list(path, doc, key, "", default=[])):
            obj = as_object(path, item, f"/{key}/{i}")
            _check_common(path, obj, f"/{key}/{i}")
    _check_common(path, doc, "")
    if "scene" in doc:
        k = get_int(path, doc, "scene", "")
        if k >= len(doc.get("scenes", [])):
            raise GltfError(path, "/scene", f"scene {k} does not exist ({len(doc.get('scenes', []))} scenes)")
    for i in range(len(doc.get("bufferViews", []))):
        buffer_view_range(asset, i)
    declared = 0
    for i, acc in enumerate(doc.get("accessors", [])):
        ptr = f"/accessors/{i}"
        info = accessor_info(asset, i)
        if "bufferView" not in acc:
            check_zero_fill(asset, i, info)
        # Every accessor together bounds what decoding can allocate (zero-filled accessors have no
        # bytes in the file), so the budget is checked here, before anything is decoded.
        declared += info.count * info.ncomp * max(4, COMPONENT_DTYPES[info.component_type].itemsize)
        if declared > asset.limits.max_decoded_bytes:
            raise GltfError(path, ptr, f"the accessors up to this one declare {declared / MIB:.0f} MiB of decoded "
                                       f"data, over the limit of {asset.limits.max_decoded_bytes / MIB:.0f} MiB; "
                                       "raise the limit with --max-decoded-mb")
        if "bufferView" in acc:
            buffer_view_range(asset, get_int(path, acc, "bufferView", ptr), ptr + "/bufferView")
        get_int(path, acc, "byteOffset", ptr, 0)
        for key in ("min", "max"):  # copied by the writer; their values are never trusted
            if key in acc:
                v = acc[key]
                if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
                    raise GltfError(path, pointer_join(ptr, key), f"expected an array of numbers, found {json_kind(v)}")
    for i, img in enumerate(doc.get("images", [])):
        ptr = f"/images/{i}"
        if "bufferView" in img:
            get_index(path, doc, img, "bufferView", ptr, "bufferViews")
        if "uri" in img:
            _check_file_uri(asset, img["uri"], ptr + "/uri")
    exts = doc.get("extensions", {})
    if "EXT_lights_ies" in exts:
        block = exts["EXT_lights_ies"]
        for i, light in enumerate(get_list(path, block, "lights", "/extensions/EXT_lights_ies", default=[])):
            ptr = f"/extensions/EXT_lights_ies/lights/{i}"
            light = as_object(path, light, ptr)
            if "uri" in light:
                _check_file_uri(asset, light["uri"], ptr + "/uri")


def _check_common(path, obj: dict, ptr: str) -> None:
    """``extensions`` (an object whose values are objects) and ``name`` (a string) of ``obj``."""
    if "extensions" in obj:
        ext = as_object(path, obj["extensions"], ptr + "/extensions")
        for name, value in ext.items():
            as_object(path, value, pointer_join(ptr + "/extensions", name))
    if "name" in obj and not isinstance(obj["name"], str):
        raise GltfError(path, ptr + "/name", f"expected a string, found {json_kind(obj['name'])}")


def _check_file_uri(asset: GltfAsset, uri: Any, pointer: str) -> None:
    if isinstance(uri, str) and uri[:5].lower() == "data:":
        return
    local = resolve_uri_path(uri, path=asset.path, base_dir=asset.base_dir, allow_external=asset.allow_external,
                             pointer=pointer)
    if file_size(local) is None:
        raise GltfError(asset.path, pointer, f"cannot read {uri!r}: not an existing regular file")


def check_numbers(path, doc: Any) -> None:
    """GltfError at the pointer of the first number that is not finite (JSON has no NaN or
    infinity; Python reads an out-of-range literal such as ``1e999`` as infinity)."""
    stack: list[tuple[Any, str]] = [(doc, "")]
    while stack:
        value, ptr = stack.pop()
        if isinstance(value, float):
            if value != value or value in (float("inf"), float("-inf")):
                raise GltfError(path, ptr, f"number {value!r} is out of range (not a finite double)")
        elif isinstance(value, dict):
            stack.extend((v, pointer_join(ptr, k)) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, f"{ptr}/{i}") for i, v in enumerate(value))

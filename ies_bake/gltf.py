"""glTF 2.0 reading: containers, accessors and node transforms.

Reading
-------
:func:`read_asset` parses a ``.gltf`` (JSON whose buffers are external ``.bin`` files or ``data:``
URIs) or a ``.glb`` (12-byte header ``glTF`` / version 2 / total length, a JSON chunk, then an
optional BIN chunk, every chunk padded to 4 bytes) into a :class:`GltfAsset`: the raw JSON dict, so
every extension, extra and array index survives, and the bytes of each buffer. :func:`read_accessor`
decodes accessors (all six component types, ``normalized`` integers, byteOffset and byteStride,
sparse substitution, accessors without a bufferView); accessor ``min``/``max`` are never trusted.
:func:`scene_nodes` walks the node hierarchy and gives each node of the chosen scene its
``world_from_node`` matrix. :mod:`ies_bake.scene` turns all this into a :class:`~ies_bake.scene.Scene`.

Every count, offset and length read from the file is checked against the bytes actually present
before anything is allocated; problems raise :class:`~ies_bake.errors.GltfError` with the file, an
RFC 6901 JSON pointer (``""`` for the whole document, None for GLB container bytes) and the reason.

URI safety
----------
A ``uri`` (buffers, images, IES profiles) may be a ``data:`` URI (``;base64`` or percent-encoded
payload) or a relative path, percent-decoded, resolved against the asset's folder. Refused unless
``allow_external=True`` (CLI ``--allow-external``): absolute paths, ``file:`` URIs, and relative
paths whose real path (``..`` and symlinks resolved) leaves the asset's folder. Every other scheme
(``http:``, ``https:``, ...) is refused always: ies_bake never touches the network.

Writing lives in :mod:`ies_bake.gltf_write` (the builder and the baked-scene writer).
"""
from __future__ import annotations

import base64
import binascii
import json
import os
import re
import struct
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import GltfError

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
IES_MIME = "application/x-ies-lm-63"
LIGHTMAP_EXTENSION = "IESBAKE_lightmap"

#: Extensions whose data ies_bake cannot decode; refused when required.
UNDECODABLE_EXTENSIONS = {
    "KHR_draco_mesh_compression": "Draco-compressed meshes",
    "EXT_meshopt_compression": "meshopt-compressed buffers",
}
#: Extensions ies_bake reads or that do not change geometry or lighting.
UNDERSTOOD_EXTENSIONS = {
    "EXT_lights_ies", "KHR_lights_punctual", "KHR_mesh_quantization", "KHR_texture_transform",
    "KHR_materials_emissive_strength", "KHR_materials_unlit", "KHR_texture_basisu",
    "EXT_texture_webp", "KHR_materials_variants", LIGHTMAP_EXTENSION,
}

COMPONENT_DTYPES = {5120: np.dtype("<i1"), 5121: np.dtype("<u1"), 5122: np.dtype("<i2"),
                    5123: np.dtype("<u2"), 5125: np.dtype("<u4"), 5126: np.dtype("<f4")}
#: accessor type -> (columns, rows); a VECn is one column of n components.
TYPE_SHAPES = {"SCALAR": (1, 1), "VEC2": (1, 2), "VEC3": (1, 3), "VEC4": (1, 4),
               "MAT2": (2, 2), "MAT3": (3, 3), "MAT4": (4, 4)}
_TYPE_OF_WIDTH = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_DTYPE_TO_COMPONENT = {np.dtype(v).str: k for k, v in COMPONENT_DTYPES.items()}

# An accessor without a bufferView is all zeros (then sparse values): it costs memory the file
# does not contain, so cap it at the larger of 64 MiB and 16x the asset's buffer bytes.
_ZERO_ACCESSOR_MIN_LIMIT = 1 << 26
_ZERO_ACCESSOR_FACTOR = 16

_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]*):")
_REQUIRED = object()


# --------------------------------------------------------------------------------------------
# The parsed document


@dataclass
class GltfAsset:
    """A parsed glTF document.

    path : str or None
        The .gltf/.glb file as given (error messages name it).
    json : dict
        The document exactly as parsed (never modified by the reader).
    buffers : list of bytes
        ``buffers[i]`` holds exactly ``json["buffers"][i]["byteLength"]`` bytes.
    base_dir : str
        Folder relative URIs resolve against (the file's folder).
    allow_external : bool
        Whether URIs outside ``base_dir`` (never the network) are allowed.
    container : str
        ``"gltf"`` or ``"glb"``.
    uv_set : int
        The ``TEXCOORD_n`` set :func:`ies_bake.scene.load_scene` used for lightmaps.
    generated_uvs : dict
        mesh index -> list (one entry per primitive, None for primitives not charted) of
        :class:`ies_bake.uvgen.ChartedPrimitive`; filled by ``load_scene`` where it generated UVs,
        read by :func:`write_baked_gltf`.
    """

    path: str | None
    json: dict
    buffers: list[bytes]
    base_dir: str = "."
    allow_external: bool = False
    container: str = "gltf"
    uv_set: int = 1
    generated_uvs: dict = field(default_factory=dict)
    _accessor_cache: dict = field(default_factory=dict, repr=False, compare=False)

    def read_uri(self, uri: Any, pointer: str) -> bytes:
        """The bytes a ``uri`` names (data: URI or safe local file); GltfError at ``pointer``."""
        return _read_uri(uri, path=self.path, base_dir=self.base_dir,
                         allow_external=self.allow_external, pointer=pointer)


# --------------------------------------------------------------------------------------------
# Small JSON validation helpers (each raises GltfError at the field's pointer)


def _esc(part: Any) -> str:
    return str(part).replace("~", "~0").replace("/", "~1")


def pointer_join(base: str, *parts: Any) -> str:
    """RFC 6901 pointer ``base`` extended by ``parts`` (escaped)."""
    return base + "".join("/" + _esc(p) for p in parts)


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "an array"
    return "an object"


def as_object(path, value: Any, pointer: str) -> dict:
    if not isinstance(value, dict):
        raise GltfError(path, pointer, f"expected a JSON object, found {_kind(value)}")
    return value


def _property(path, obj: dict, key: str, pointer: str, default: Any):
    """(pointer, value, found) of ``obj[key]``; an absent key gives ``default`` (found False)
    unless it is required, which raises."""
    ptr = pointer_join(pointer, key)
    if key in obj:
        return ptr, obj[key], True
    if default is _REQUIRED:
        raise GltfError(path, ptr, "required property is missing")
    return ptr, default, False


def get_list(path, obj: dict, key: str, pointer: str, default: Any = _REQUIRED) -> list:
    ptr, v, found = _property(path, obj, key, pointer, default)
    if not found:
        return v
    if not isinstance(v, list):
        raise GltfError(path, ptr, f"expected an array, found {_kind(v)}")
    return v


def get_int(path, obj: dict, key: str, pointer: str, default: Any = _REQUIRED, *,
            minimum: int | None = 0, maximum: int | None = None) -> int:
    ptr, v, found = _property(path, obj, key, pointer, default)
    if not found:
        return v
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise GltfError(path, ptr, f"expected an integer, found {_kind(v)}")
    if minimum is not None and v < minimum:
        raise GltfError(path, ptr, f"{v} is below the minimum {minimum}")
    if maximum is not None and v > maximum:
        raise GltfError(path, ptr, f"{v} is above the maximum {maximum}")
    return v


def get_number(path, obj: dict, key: str, pointer: str, default: Any = _REQUIRED, *,
               minimum: float | None = None) -> float:
    ptr, v, found = _property(path, obj, key, pointer, default)
    if not found:
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise GltfError(path, ptr, f"expected a finite number, found {_kind(v)} {v!r}")
    if minimum is not None and v < minimum:
        raise GltfError(path, ptr, f"{v} is below the minimum {minimum}")
    return float(v)


def get_numbers(path, obj: dict, key: str, pointer: str, n: int, default: Any = _REQUIRED) -> np.ndarray:
    """A JSON array of exactly ``n`` finite numbers as float64, or ``default``."""
    ptr, v, found = _property(path, obj, key, pointer, default)
    if not found:
        return v
    if (not isinstance(v, list) or len(v) != n
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v)):
        raise GltfError(path, ptr, f"expected an array of {n} numbers, found {json.dumps(v)[:80]}")
    a = np.array(v, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise GltfError(path, ptr, "contains a non-finite number")
    return a


def get_index(path, doc: dict, obj: dict, key: str, pointer: str, array: str,
              default: Any = _REQUIRED) -> int:
    """An integer property that indexes the top-level array ``array``, checked in range."""
    if key not in obj and default is not _REQUIRED:
        return default
    v = get_int(path, obj, key, pointer)
    n = len(doc.get(array) or [])
    if v >= n:
        raise GltfError(path, pointer_join(pointer, key),
                        f"index {v} is out of range: the asset has {n} {array}")
    return v


# --------------------------------------------------------------------------------------------
# Containers


def read_asset(path: str | os.PathLike, *, allow_external: bool = False) -> GltfAsset:
    """Read a ``.gltf`` or ``.glb`` file and every buffer it uses (see the module docstring)."""
    p = os.fspath(path)
    try:
        data = Path(p).read_bytes()
    except OSError as e:
        raise GltfError(p, None, f"cannot read the file: {e.strerror or e}") from None
    return parse_asset(data, path=p, base_dir=os.path.dirname(os.path.abspath(p)),
                       allow_external=allow_external)


def parse_asset(data: bytes, *, path: str | None = None, base_dir: str = ".",
                allow_external: bool = False) -> GltfAsset:
    """Parse glTF JSON or GLB bytes; relative URIs resolve against ``base_dir``."""
    bin_chunk = None
    if data[:4] == GLB_MAGIC:
        container = "glb"
        json_bytes, bin_chunk = _split_glb(data, path)
    elif path is not None and str(path).lower().endswith(".glb"):
        raise GltfError(path, None, f"not a GLB file: it starts with {bytes(data[:4])!r}, not b'glTF'")
    else:
        container = "gltf"
        json_bytes = data
    doc = _parse_json(json_bytes, path)
    _check_header(doc, path)
    buffers = _load_buffers(doc, path, base_dir, allow_external, bin_chunk, container)
    return GltfAsset(path=path, json=doc, buffers=buffers, base_dir=base_dir,
                     allow_external=allow_external, container=container)


def _split_glb(data: bytes, path) -> tuple[bytes, bytes | None]:
    if len(data) < 12:
        raise GltfError(path, None, f"truncated GLB: {len(data)} bytes, the header alone needs 12")
    _, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise GltfError(path, None, f"unsupported GLB version {version}; ies_bake reads version 2 (glTF 2.0)")
    if length > len(data):
        raise GltfError(path, None, f"truncated GLB: the header says {length} bytes but the file has {len(data)}")
    if length != len(data):
        raise GltfError(path, None, f"GLB header length {length} does not match the file size {len(data)}")
    offset, index = 12, 0
    json_bytes = bin_chunk = None
    while offset < length:
        if offset + 8 > length:
            raise GltfError(path, None, f"truncated GLB: chunk {index} header at byte {offset} is cut off")
        clen, ctype = struct.unpack_from("<II", data, offset)
        start = offset + 8
        if clen > length - start:
            raise GltfError(path, None, f"truncated GLB: chunk {index} at byte {offset} declares {clen} "
                                        f"bytes but only {length - start} remain")
        if clen % 4:
            raise GltfError(path, None, f"GLB chunk {index} length {clen} is not a multiple of 4")
        if index == 0 and ctype != CHUNK_JSON:
            raise GltfError(path, None, f"the first GLB chunk must be JSON (type 0x{CHUNK_JSON:08X}), "
                                        f"found type 0x{ctype:08X}")
        if index > 0 and ctype == CHUNK_JSON:
            raise GltfError(path, None, f"GLB chunk {index} is a second JSON chunk")
        if ctype == CHUNK_BIN:
            if index != 1:
                raise GltfError(path, None, f"GLB chunk {index}: the BIN chunk must directly follow the JSON chunk")
            bin_chunk = data[start:start + clen]
        elif ctype == CHUNK_JSON:
            json_bytes = data[start:start + clen]
        # Chunks of other types are ignored, as the GLB spec requires.
        offset = start + clen
        index += 1
    if json_bytes is None:
        raise GltfError(path, None, "GLB has no JSON chunk")
    # The spec pads with spaces; some writers pad with NULs, which JSON parsers reject.
    return json_bytes.rstrip(b"\x00"), bin_chunk


def _reject_constant(name: str):
    raise ValueError(f"non-standard JSON constant {name}")


def _parse_json(data: bytes, path) -> dict:
    try:
        text = bytes(data).decode("utf-8")
    except UnicodeDecodeError as e:
        raise GltfError(path, "", f"invalid JSON: not UTF-8 (byte {e.start})") from None
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        doc = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise GltfError(path, "", f"invalid JSON at line {e.lineno} column {e.colno} (char {e.pos}): {e.msg}") from None
    except (ValueError, RecursionError) as e:
        raise GltfError(path, "", f"invalid JSON: {e}") from None
    if not isinstance(doc, dict):
        raise GltfError(path, "", f"the top level of a glTF must be a JSON object, found {_kind(doc)}")
    return doc


def _check_header(doc: dict, path) -> None:
    asset = as_object(path, doc.get("asset"), "/asset") if "asset" in doc else None
    if asset is None:
        raise GltfError(path, "/asset", "required property is missing")
    version = asset.get("version")
    if not isinstance(version, str):
        raise GltfError(path, "/asset/version", "required string property is missing")
    if version.split(".")[0] != "2":
        raise GltfError(path, "/asset/version", f"unsupported glTF version {version!r}; ies_bake reads glTF 2.x")
    for key in ("extensionsRequired", "extensionsUsed"):
        names = get_list(path, doc, key, "", default=[])
        for i, name in enumerate(names):
            if not isinstance(name, str):
                raise GltfError(path, f"/{key}/{i}", f"expected an extension name, found {_kind(name)}")
    for i, name in enumerate(doc.get("extensionsRequired", [])):
        if name in UNDECODABLE_EXTENSIONS:
            raise GltfError(path, f"/extensionsRequired/{i}",
                            f"{name} ({UNDECODABLE_EXTENSIONS[name]}) is required but not supported; "
                            "decompress the asset first, e.g. `gltf-transform copy in.glb out.glb`")


def _load_buffers(doc, path, base_dir, allow_external, bin_chunk, container) -> list[bytes]:
    out = []
    for i, b in enumerate(get_list(path, doc, "buffers", "", default=[])):
        ptr = f"/buffers/{i}"
        b = as_object(path, b, ptr)
        n = get_int(path, b, "byteLength", ptr, minimum=1)
        if "uri" not in b:
            if container == "glb" and i == 0:
                if bin_chunk is None:
                    raise GltfError(path, ptr, "buffer 0 has no uri and the GLB has no BIN chunk")
                if len(bin_chunk) < n:
                    raise GltfError(path, ptr, f"byteLength is {n} but the GLB BIN chunk holds only "
                                               f"{len(bin_chunk)} bytes")
                out.append(bytes(bin_chunk[:n]))
                continue
            ext = b.get("extensions") or {}
            if isinstance(ext, dict) and "EXT_meshopt_compression" in ext:
                raise GltfError(path, ptr, "buffer is a meshopt fallback without data; "
                                           "EXT_meshopt_compression is not supported")
            raise GltfError(path, pointer_join(ptr, "uri"),
                            "required property is missing (only buffer 0 of a GLB may use the BIN chunk)")
        data = _read_uri(b["uri"], path=path, base_dir=base_dir, allow_external=allow_external,
                         pointer=pointer_join(ptr, "uri"))
        if len(data) < n:
            raise GltfError(path, ptr, f"byteLength is {n} but its uri holds only {len(data)} bytes")
        out.append(data[:n])
    return out


# --------------------------------------------------------------------------------------------
# URIs


def decode_data_uri(uri: str, *, path, pointer: str) -> tuple[str, bytes]:
    """``(media type, payload bytes)`` of a ``data:`` URI (base64 or percent-encoded)."""
    head, sep, payload = uri[5:].partition(",")
    if not sep:
        raise GltfError(path, pointer, "data URI has no ',' before its payload")
    params = head.split(";")
    mime = params[0] or "text/plain"
    if params[-1].strip().lower() == "base64":
        text = urllib.parse.unquote(payload) if "%" in payload else payload
        text = "".join(text.split())
        if len(text) % 4 in (2, 3):  # tolerate dropped '=' padding
            text += "=" * (4 - len(text) % 4)
        try:
            return mime, base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError) as e:
            raise GltfError(path, pointer, f"invalid base64 in data URI: {e}") from None
    return mime, urllib.parse.unquote_to_bytes(payload)


def resolve_uri_path(uri: Any, *, path, base_dir: str, allow_external: bool, pointer: str) -> Path:
    """The local file a non-data ``uri`` names, after the safety rules of the module docstring."""
    if not isinstance(uri, str):
        raise GltfError(path, pointer, f"expected a URI string, found {_kind(uri)}")
    if uri == "":
        raise GltfError(path, pointer, "empty URI")
    hint = "pass allow_external=True (CLI --allow-external) to allow it"
    m = _SCHEME.match(uri)
    if m and len(m.group(1)) > 1:  # one letter is a Windows drive, handled as a path below
        scheme = m.group(1).lower()
        if scheme != "file":
            raise GltfError(path, pointer, f"URI scheme '{scheme}:' is refused: ies_bake never fetches "
                                           "from the network; use relative paths or data: URIs")
        if not allow_external:
            raise GltfError(path, pointer, f"file: URI {uri!r} is outside the asset folder; {hint}")
        return Path(urllib.request.url2pathname(urllib.parse.urlparse(uri).path))
    rel = urllib.parse.unquote(uri).replace("\\", "/")
    if "\x00" in rel:
        raise GltfError(path, pointer, "URI contains a NUL character")
    if rel.startswith("/") or (m is not None) or os.path.isabs(rel):
        if not allow_external:
            raise GltfError(path, pointer, f"absolute path {uri!r} is outside the asset folder; {hint}")
        return Path(rel)
    base = os.path.realpath(base_dir)
    target = os.path.realpath(os.path.join(base, rel))
    if not allow_external and os.path.commonpath([base, target]) != base:
        raise GltfError(path, pointer, f"{uri!r} resolves outside the asset folder (via '..' or a "
                                       f"symlink); {hint}")
    return Path(target)


def _read_uri(uri: Any, *, path, base_dir: str, allow_external: bool, pointer: str) -> bytes:
    if isinstance(uri, str) and uri[:5].lower() == "data:":
        return decode_data_uri(uri, path=path, pointer=pointer)[1]
    local = resolve_uri_path(uri, path=path, base_dir=base_dir, allow_external=allow_external,
                             pointer=pointer)
    try:
        return local.read_bytes()
    except OSError as e:
        raise GltfError(path, pointer, f"cannot read {uri!r}: {e.strerror or e}") from None


# --------------------------------------------------------------------------------------------
# Accessors


@dataclass(frozen=True)
class AccessorInfo:
    """What an accessor holds: ``count`` elements of ``ncomp`` components."""

    component_type: int
    type: str
    count: int
    normalized: bool
    ncomp: int


def accessor_info(asset: GltfAsset, index: int) -> AccessorInfo:
    """Validated header fields of accessor ``index``."""
    path, doc = asset.path, asset.json
    accessors = doc.get("accessors") or []
    if not (0 <= index < len(accessors)):
        raise GltfError(path, f"/accessors/{index}", f"accessor {index} does not exist ({len(accessors)} accessors)")
    ptr = f"/accessors/{index}"
    acc = as_object(path, accessors[index], ptr)
    ct = get_int(path, acc, "componentType", ptr, minimum=None)
    if ct not in COMPONENT_DTYPES:
        raise GltfError(path, ptr + "/componentType", f"unknown componentType {ct}")
    t = acc.get("type")
    if "type" not in acc:
        raise GltfError(path, ptr + "/type", "required property is missing")
    if t not in TYPE_SHAPES:
        raise GltfError(path, ptr + "/type", f"unknown accessor type {t!r}")
    count = get_int(path, acc, "count", ptr, minimum=1)
    normalized = acc.get("normalized", False)
    if not isinstance(normalized, bool):
        raise GltfError(path, ptr + "/normalized", f"expected a boolean, found {_kind(normalized)}")
    if normalized and ct in (5125, 5126):
        raise GltfError(path, ptr + "/normalized", "must not be true for FLOAT or UNSIGNED_INT components")
    cols, rows = TYPE_SHAPES[t]
    return AccessorInfo(ct, t, count, normalized, cols * rows)


def buffer_view_range(asset: GltfAsset, index: int, pointer: str | None = None) -> tuple[bytes, int, int, int | None]:
    """``(buffer bytes, byteOffset, byteLength, byteStride or None)`` of bufferView ``index``,
    checked to lie inside its buffer. ``pointer`` is where the index was read (for errors)."""
    path, doc = asset.path, asset.json
    views = doc.get("bufferViews") or []
    if not (0 <= index < len(views)):
        raise GltfError(path, pointer or f"/bufferViews/{index}",
                        f"bufferView {index} does not exist ({len(views)} bufferViews)")
    ptr = f"/bufferViews/{index}"
    bv = as_object(path, views[index], ptr)
    b = get_index(path, doc, bv, "buffer", ptr, "buffers")
    length = get_int(path, bv, "byteLength", ptr, minimum=1)
    offset = get_int(path, bv, "byteOffset", ptr, 0)
    stride = get_int(path, bv, "byteStride", ptr, None, minimum=4, maximum=252)
    buf = asset.buffers[b]
    if offset + length > len(buf):
        raise GltfError(path, ptr, f"byteOffset {offset} + byteLength {length} = {offset + length} exceeds "
                                   f"buffer {b}'s {len(buf)} bytes")
    return buf, offset, length, stride


def buffer_view_bytes(asset: GltfAsset, index: int, pointer: str | None = None) -> bytes:
    """The bytes of bufferView ``index`` (bounds checked)."""
    buf, offset, length, _ = buffer_view_range(asset, index, pointer)
    return bytes(buf[offset:offset + length])


def _element_layout(info: AccessorInfo) -> tuple[int, int, int, int]:
    """(columns, rows, column bytes, element bytes): matrix columns start on 4-byte boundaries."""
    cols, rows = TYPE_SHAPES[info.type]
    item = COMPONENT_DTYPES[info.component_type].itemsize
    col_bytes = rows * item
    if cols > 1:
        col_bytes = (col_bytes + 3) & ~3
    return cols, rows, col_bytes, cols * col_bytes


def _read_elements(asset, view: int, view_ptr: str, acc_ptr: str, byte_offset: int, count: int,
                   info: AccessorInfo, allow_stride: bool, what: str) -> np.ndarray:
    buf, vo, vlen, stride = buffer_view_range(asset, view, view_ptr)
    cols, rows, col_bytes, elem = _element_layout(info)
    if not allow_stride or stride is None:
        stride = elem
    elif stride < elem:
        raise GltfError(asset.path, f"/bufferViews/{view}/byteStride",
                        f"byteStride {stride} is smaller than the {elem}-byte elements of {acc_ptr}")
    need = byte_offset + (count - 1) * stride + elem
    if need > vlen:
        raise GltfError(asset.path, acc_ptr, f"{what} needs {need} bytes (byteOffset {byte_offset}, {count} x "
                                             f"{stride}-byte stride) but bufferView {view} holds {vlen}")
    dtype = COMPONENT_DTYPES[info.component_type]
    arr = np.ndarray(shape=(count, cols, rows), dtype=dtype, buffer=buf, offset=vo + byte_offset,
                     strides=(stride, col_bytes, dtype.itemsize))
    return np.array(arr).reshape(count, cols * rows)


def read_accessor(asset: GltfAsset, index: int, *, raw: bool = False) -> np.ndarray:
    """Decode accessor ``index``.

    Returns a read-only ``(count, ncomp)`` array (matrices flattened column by column):
    ``raw=True`` gives the stored component values (sparse substitution applied) in the component's
    dtype; otherwise FLOAT and ``normalized`` integers come back as float32 (unsigned ``c / max``,
    signed ``max(c / max, -1)``) and other integers in their own dtype. Decoded arrays are cached
    on the asset.
    """
    key = (index, raw)
    hit = asset._accessor_cache.get(key)
    if hit is not None:
        return hit
    info = accessor_info(asset, index)
    path = asset.path
    ptr = f"/accessors/{index}"
    acc = asset.json["accessors"][index]
    dtype = COMPONENT_DTYPES[info.component_type]
    if "bufferView" in acc:
        view = get_int(path, acc, "bufferView", ptr)
        offset = get_int(path, acc, "byteOffset", ptr, 0)
        values = _read_elements(asset, view, ptr + "/bufferView", ptr, offset, info.count, info, True,
                                "the accessor")
    else:
        if "byteOffset" in acc and acc["byteOffset"] not in (0,):
            raise GltfError(path, ptr + "/byteOffset", "byteOffset without a bufferView")
        nbytes = info.count * info.ncomp * dtype.itemsize
        limit = max(_ZERO_ACCESSOR_MIN_LIMIT, _ZERO_ACCESSOR_FACTOR * sum(len(b) for b in asset.buffers))
        if nbytes > limit:
            raise GltfError(path, ptr, f"accessor without a bufferView would allocate {nbytes} bytes of zeros "
                                       f"(limit {limit}); refusing")
        values = np.zeros((info.count, info.ncomp), dtype=dtype)
    if "sparse" in acc:
        _apply_sparse(asset, index, info, values)
    if not raw:
        if info.normalized:
            scale = float(np.iinfo(dtype).max)
            f = values.astype(np.float64) / scale
            if np.issubdtype(dtype, np.signedinteger):
                f = np.maximum(f, -1.0)
            values = f.astype(np.float32)
    values.flags.writeable = False
    asset._accessor_cache[key] = values
    return values


def _apply_sparse(asset: GltfAsset, index: int, info: AccessorInfo, values: np.ndarray) -> None:
    path = asset.path
    ptr = f"/accessors/{index}/sparse"
    sp = as_object(path, asset.json["accessors"][index]["sparse"], ptr)
    n = get_int(path, sp, "count", ptr, minimum=1, maximum=info.count)
    idx_obj = as_object(path, sp.get("indices"), ptr + "/indices") if "indices" in sp else None
    val_obj = as_object(path, sp.get("values"), ptr + "/values") if "values" in sp else None
    if idx_obj is None:
        raise GltfError(path, ptr + "/indices", "required property is missing")
    if val_obj is None:
        raise GltfError(path, ptr + "/values", "required property is missing")
    ict = get_int(path, idx_obj, "componentType", ptr + "/indices", minimum=None)
    if ict not in (5121, 5123, 5125):
        raise GltfError(path, ptr + "/indices/componentType",
                        f"sparse indices must be UNSIGNED_BYTE, SHORT or INT, found {ict}")
    iinfo = AccessorInfo(ict, "SCALAR", n, False, 1)
    iv = get_int(path, idx_obj, "bufferView", ptr + "/indices")
    idx = _read_elements(asset, iv, ptr + "/indices/bufferView", ptr + "/indices",
                         get_int(path, idx_obj, "byteOffset", ptr + "/indices", 0), n, iinfo, False,
                         "sparse indices")[:, 0].astype(np.int64)
    bad = np.flatnonzero(idx >= info.count)
    if bad.size:
        raise GltfError(path, ptr + "/indices", f"sparse index {idx[bad[0]]} (entry {bad[0]}) is out of range "
                                                f"for {info.count} elements")
    vinfo = AccessorInfo(info.component_type, info.type, n, info.normalized, info.ncomp)
    vv = get_int(path, val_obj, "bufferView", ptr + "/values")
    vals = _read_elements(asset, vv, ptr + "/values/bufferView", ptr + "/values",
                          get_int(path, val_obj, "byteOffset", ptr + "/values", 0), n, vinfo, False,
                          "sparse values")
    values[idx] = vals


# --------------------------------------------------------------------------------------------
# Node hierarchy


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) float64 rotation of the unit quaternion ``q = (x, y, z, w)`` (glTF order)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def node_local_matrix(asset: GltfAsset, index: int) -> np.ndarray:
    """(4, 4) float64 ``parent_from_node``: ``matrix`` (column-major in JSON) or T @ R @ S."""
    path = asset.path
    ptr = f"/nodes/{index}"
    node = asset.json["nodes"][index]
    trs = [k for k in ("translation", "rotation", "scale") if k in node]
    if "matrix" in node:
        if trs:
            raise GltfError(path, ptr, f"node has both 'matrix' and {trs[0]!r}; glTF allows one or the other")
        return get_numbers(path, node, "matrix", ptr, 16).reshape(4, 4).T.copy()
    m = np.eye(4)
    t = get_numbers(path, node, "translation", ptr, 3, None)
    r = get_numbers(path, node, "rotation", ptr, 4, None)
    s = get_numbers(path, node, "scale", ptr, 3, None)
    if r is not None:
        if np.linalg.norm(r) < 1e-12:
            raise GltfError(path, ptr + "/rotation", "rotation quaternion has zero length")
        m[:3, :3] = quaternion_matrix(r)
    if s is not None:
        m[:3, :3] = m[:3, :3] * s[None, :]
    if t is not None:
        m[:3, 3] = t
    return m


def scene_nodes(asset: GltfAsset) -> list[tuple[int, np.ndarray]]:
    """Nodes of the default ``scene`` (else ``scenes[0]``, else every root node), in depth-first
    pre-order, each with its (4, 4) float64 ``world_from_node``.

    The whole node graph is checked first: child indices in range, one parent per node, no cycles.
    """
    path, doc = asset.path, asset.json
    nodes = get_list(path, doc, "nodes", "", default=[])
    n = len(nodes)
    parent = [-1] * n
    children: list[list[int]] = []
    for i, node in enumerate(nodes):
        node = as_object(path, node, f"/nodes/{i}")
        ch = get_list(path, node, "children", f"/nodes/{i}", default=[])
        for k, c in enumerate(ch):
            cp = f"/nodes/{i}/children/{k}"
            if isinstance(c, bool) or not isinstance(c, int) or not (0 <= c < n):
                raise GltfError(path, cp, f"{c!r} is not a node index (the asset has {n} nodes)")
            if parent[c] != -1:
                raise GltfError(path, cp, f"node {c} is already a child of node {parent[c]}; "
                                          "a node may have only one parent")
            parent[c] = i
        children.append(list(ch))

    world: dict[int, np.ndarray] = {}
    stack = [(r, np.eye(4)) for r in reversed(range(n)) if parent[r] == -1]
    while stack:
        i, parent_world = stack.pop()
        w = parent_world @ node_local_matrix(asset, i)
        if not np.all(np.isfinite(w)):
            raise GltfError(path, f"/nodes/{i}", "world transform overflows (non-finite values)")
        world[i] = w
        stack.extend((c, w) for c in reversed(children[i]))
    if len(world) < n:
        u = min(set(range(n)) - set(world))
        seen = []
        while u not in seen:
            seen.append(u)
            u = parent[u]
        cycle = seen[seen.index(u):][::-1]  # parent -> child order
        start = cycle.index(min(cycle))
        cycle = cycle[start:] + cycle[:start]
        raise GltfError(path, f"/nodes/{cycle[0]}/children",
                        "the node hierarchy has a cycle: " + " -> ".join(map(str, cycle + [cycle[0]])))

    scenes = get_list(path, doc, "scenes", "", default=[])
    if "scene" in doc:
        s = get_int(path, doc, "scene", "")
        if s >= len(scenes):
            raise GltfError(path, "/scene", f"scene {s} does not exist ({len(scenes)} scenes)")
    else:
        s = 0 if scenes else None
    if s is None:
        starts = [i for i in range(n) if parent[i] == -1]
    else:
        sc = as_object(path, scenes[s], f"/scenes/{s}")
        starts = get_list(path, sc, "nodes", f"/scenes/{s}", default=[])
        for k, r in enumerate(starts):
            if isinstance(r, bool) or not isinstance(r, int) or not (0 <= r < n):
                raise GltfError(path, f"/scenes/{s}/nodes/{k}", f"{r!r} is not a node index (the asset has {n} nodes)")
    out, visited = [], set()
    for r in starts:
        stack = [r]
        while stack:
            i = stack.pop()
            if i in visited:
                continue
            visited.add(i)
            out.append((i, world[i]))
            stack.extend(reversed(children[i]))
    return out

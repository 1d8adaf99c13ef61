"""glTF 2.0 containers, accessors and node transforms, plus the writers ies_bake uses.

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

Writing
-------
:class:`GltfBuilder` builds a small glTF from numpy arrays (meshes, nodes with TRS or matrix,
``EXT_lights_ies`` profiles, ``KHR_lights_punctual`` lights) and writes ``.gltf`` (external ``.bin``
or an embedded data URI) or ``.glb``. It is used by the tests, the demo and the benchmarks.
:func:`write_baked_gltf` writes a loaded asset back out next to its lightmaps. All files are written
atomically (temporary file in the target folder, then ``os.replace``).

The ``IESBAKE_lightmap`` convention
-----------------------------------
No ratified glTF extension carries lightmaps or EXR images, so the baked glTF names each lit node's
sidecar EXR in a node-level extension, declared in ``extensionsUsed`` and never in
``extensionsRequired`` (every viewer still opens the file)::

    "nodes": [{"mesh": 0, "name": "Floor",
               "extensions": {"IESBAKE_lightmap": {"uri": "Floor.exr", "texCoord": 1,
                                                   "units": "lux", "encoding": "linear"}},
               "extras": {"ies_bake_lightmap": "Floor.exr"}}]

- ``uri``: the EXR, relative to the glTF file (percent-encoded). Channels R, G, B hold direct
  irradiance in lux, A the texel coverage in [0, 1].
- ``texCoord``: the ``TEXCOORD_n`` set of the node's mesh the lightmap is laid out in. glTF UV
  (0, 0) is the image's top-left corner (EXR row 0).
- ``units``: ``"lux"``; ``encoding``: ``"linear"`` (scene-referred values, no transfer curve).
- Extra keys the baker passes (e.g. ``width``, ``height``) are copied into the object.
- Instances of one mesh share its UVs; each node has its own lightmap. Where lightmap UVs were
  generated with xatlas, the baked glTF carries them: the affected primitives get new accessors
  (every attribute remapped through xatlas's vertex split, new indices, ``mode`` 4) appended to the
  buffer; accessors shared with other primitives are never edited. glTF requires ``TEXCOORD_n`` sets
  to be numbered from 0 without gaps, so a primitive that had no ``TEXCOORD_0`` gets a copy of the
  generated set there as well when the lightmap set is ``TEXCOORD_1``.
- The node's ``extras.ies_bake_lightmap`` repeats the file name for tools that only read extras.
- ``EXT_lights_ies`` (and ``KHR_lights_punctual``) are preserved unchanged; IES files and images
  referenced by relative URI are copied beside the output under the same relative path (external
  ones, where they were allowed, under their file name), so the output folder is self-contained.
"""
from __future__ import annotations

import base64
import binascii
import copy
import json
import os
import posixpath
import re
import struct
import tempfile
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from . import atomic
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


def get_list(path, obj: dict, key: str, pointer: str, default: Any = _REQUIRED) -> list:
    ptr = pointer_join(pointer, key)
    if key not in obj:
        if default is _REQUIRED:
            raise GltfError(path, ptr, "required property is missing")
        return default
    v = obj[key]
    if not isinstance(v, list):
        raise GltfError(path, ptr, f"expected an array, found {_kind(v)}")
    return v


def get_int(path, obj: dict, key: str, pointer: str, default: Any = _REQUIRED, *,
            minimum: int | None = 0, maximum: int | None = None) -> int:
    ptr = pointer_join(pointer, key)
    if key not in obj:
        if default is _REQUIRED:
            raise GltfError(path, ptr, "required property is missing")
        return default
    v = obj[key]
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
    ptr = pointer_join(pointer, key)
    if key not in obj:
        if default is _REQUIRED:
            raise GltfError(path, ptr, "required property is missing")
        return default
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise GltfError(path, ptr, f"expected a finite number, found {_kind(v)} {v!r}")
    if minimum is not None and v < minimum:
        raise GltfError(path, ptr, f"{v} is below the minimum {minimum}")
    return float(v)


def get_numbers(path, obj: dict, key: str, pointer: str, n: int, default: Any = _REQUIRED) -> np.ndarray:
    """A JSON array of exactly ``n`` finite numbers as float64, or ``default``."""
    ptr = pointer_join(pointer, key)
    if key not in obj:
        if default is _REQUIRED:
            raise GltfError(path, ptr, "required property is missing")
        return default
    v = obj[key]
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


# --------------------------------------------------------------------------------------------
# Writing



def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def dump_json(doc: dict, *, compact: bool = False) -> bytes:
    """UTF-8 JSON of a glTF document (numpy scalars and arrays allowed; NaN refused)."""
    if compact:
        return json.dumps(doc, separators=(",", ":"), allow_nan=False, default=_json_default).encode("utf-8")
    return json.dumps(doc, indent=1, allow_nan=False, default=_json_default).encode("utf-8")


def pack_glb(doc: dict, blob: bytes) -> bytes:
    """GLB bytes of ``doc`` (whose buffer 0, if any, must be the BIN chunk) and ``blob``."""
    j = dump_json(doc, compact=True)
    j += b" " * (-len(j) % 4)
    parts = [struct.pack("<II", len(j), CHUNK_JSON), j]
    if blob:
        b = bytes(blob) + b"\x00" * (-len(blob) % 4)
        parts += [struct.pack("<II", len(b), CHUNK_BIN), b]
    body = b"".join(parts)
    return struct.pack("<4sII", GLB_MAGIC, 2, 12 + len(body)) + body


def _component_type_of(values: np.ndarray) -> int:
    dt = values.dtype
    if dt == np.float64:
        return 5126
    try:
        return _DTYPE_TO_COMPONENT[dt.newbyteorder("<").str]
    except KeyError:
        raise ValueError(f"no glTF component type for dtype {dt}") from None


class _BinaryWriter:
    """Appends bufferViews and accessors to a document ``doc`` whose buffer ``buffer`` is ``blob``."""

    def __init__(self, doc: dict, blob: bytearray, buffer: int = 0):
        self.doc, self.blob, self.buffer = doc, blob, buffer

    def add_buffer_view(self, data: bytes, *, target: int | None = None, byte_stride: int | None = None) -> int:
        self.blob.extend(b"\x00" * (-len(self.blob) % 4))
        bv: dict[str, Any] = {"buffer": self.buffer, "byteOffset": len(self.blob), "byteLength": len(data)}
        if byte_stride is not None:
            bv["byteStride"] = int(byte_stride)
        if target is not None:
            bv["target"] = int(target)
        self.blob.extend(data)
        views = self.doc.setdefault("bufferViews", [])
        views.append(bv)
        return len(views) - 1

    @staticmethod
    def _prepare(values, component_type, type_) -> tuple[np.ndarray, int, str]:
        a = np.asarray(values)
        if a.ndim == 1:
            a = a[:, None]
        a = a.reshape(a.shape[0], -1)
        ct = _component_type_of(a) if component_type is None else int(component_type)
        a = np.ascontiguousarray(a, dtype=COMPONENT_DTYPES[ct])
        t = type_ or _TYPE_OF_WIDTH[a.shape[1]]
        cols, rows = TYPE_SHAPES[t]
        if cols * rows != a.shape[1]:
            raise ValueError(f"values of width {a.shape[1]} do not fit accessor type {t}")
        if cols > 1 and (rows * a.dtype.itemsize) % 4:
            raise ValueError("matrices with padded columns are not written by this writer")
        return a, ct, t

    @staticmethod
    def _element_bytes(a: np.ndarray, stride: int) -> bytes:
        """Rows of ``a`` laid out ``stride`` bytes apart (zero padding)."""
        raw = a.view(np.uint8).reshape(a.shape[0], -1)
        if raw.shape[1] == stride:
            return raw.tobytes()
        out = np.zeros((a.shape[0], stride), np.uint8)
        out[:, :raw.shape[1]] = raw
        return out.tobytes()

    def add_accessor(self, values, *, component_type: int | None = None, type: str | None = None,
                     normalized: bool = False, target: int | None = None, min_max: bool = False,
                     sparse: tuple[np.ndarray, np.ndarray] | None = None, buffer_view: bool = True,
                     sparse_index_type: int | None = None) -> int:
        a, ct, t = self._prepare(values, component_type, type)
        acc: dict[str, Any] = {"componentType": ct, "count": int(a.shape[0]), "type": t}
        if normalized:
            acc["normalized"] = True
        effective = a if buffer_view else np.zeros_like(a)
        if buffer_view:
            elem = a.shape[1] * a.dtype.itemsize
            stride = elem
            if target == ARRAY_BUFFER and elem % 4:
                stride = (elem + 3) & ~3  # vertex attributes must be 4-byte aligned
            acc["bufferView"] = self.add_buffer_view(self._element_bytes(a, stride), target=target,
                                                     byte_stride=stride if stride != elem else None)
        if sparse is not None:
            sidx = np.asarray(sparse[0]).reshape(-1)
            svals, _, _ = self._prepare(sparse[1], ct, t)
            if sidx.size != svals.shape[0]:
                raise ValueError("sparse indices and values differ in length")
            ict = sparse_index_type or (5121 if sidx.max() < 256 else 5123 if sidx.max() < 65536 else 5125)
            ib = self.add_buffer_view(np.ascontiguousarray(sidx, COMPONENT_DTYPES[ict]).tobytes())
            vb = self.add_buffer_view(svals.tobytes())
            acc["sparse"] = {"count": int(sidx.size),
                             "indices": {"bufferView": ib, "componentType": ict},
                             "values": {"bufferView": vb}}
            if min_max:
                effective = effective.copy()
                effective[sidx] = svals
        if min_max:
            acc["min"] = [_json_number(v) for v in effective.min(axis=0)]
            acc["max"] = [_json_number(v) for v in effective.max(axis=0)]
        accessors = self.doc.setdefault("accessors", [])
        accessors.append(acc)
        return len(accessors) - 1

    def add_interleaved(self, arrays: Sequence[np.ndarray], *, component_types: Sequence[int | None] | None = None,
                        normalized: Sequence[bool] | None = None, min_max: Sequence[bool] | None = None) -> list[int]:
        prepared = [self._prepare(v, (component_types or [None] * len(arrays))[i], None)
                    for i, v in enumerate(arrays)]
        count = prepared[0][0].shape[0]
        if any(p[0].shape[0] != count for p in prepared):
            raise ValueError("interleaved arrays differ in count")
        offsets, stride = [], 0
        for a, _, _ in prepared:
            offsets.append(stride)
            stride += (a.shape[1] * a.dtype.itemsize + 3) & ~3
        record = np.zeros((count, stride), np.uint8)
        for (a, _, _), off in zip(prepared, offsets):
            raw = a.view(np.uint8).reshape(count, -1)
            record[:, off:off + raw.shape[1]] = raw
        view = self.add_buffer_view(record.tobytes(), target=ARRAY_BUFFER, byte_stride=stride)
        out = []
        for i, ((a, ct, t), off) in enumerate(zip(prepared, offsets)):
            acc: dict[str, Any] = {"bufferView": view, "byteOffset": off, "componentType": ct,
                                   "count": int(count), "type": t}
            if normalized and normalized[i]:
                acc["normalized"] = True
            if min_max and min_max[i]:
                acc["min"] = [_json_number(v) for v in a.min(axis=0)]
                acc["max"] = [_json_number(v) for v in a.max(axis=0)]
            self.doc.setdefault("accessors", []).append(acc)
            out.append(len(self.doc["accessors"]) - 1)
        return out


def _json_number(v) -> int | float:
    return int(v) if np.issubdtype(type(v), np.integer) else float(v)


def _add_used(doc: dict, name: str, required: bool = False) -> None:
    used = doc.setdefault("extensionsUsed", [])
    if name not in used:
        used.append(name)
    if required:
        req = doc.setdefault("extensionsRequired", [])
        if name not in req:
            req.append(name)


_CORE_ATTRIBUTE_TYPES = {"POSITION": {5126}, "NORMAL": {5126}, "TANGENT": {5126}}
_CORE_TEXCOORD_TYPES = {5126, 5121, 5123}


class GltfBuilder:
    """Build a glTF 2.0 document from numpy arrays and write it as ``.gltf`` or ``.glb``.

    ``builder.json`` is the document being built (tests may edit it before :meth:`write`); all
    binary data goes to one buffer, written as ``<stem>.bin``, a data URI or the GLB BIN chunk.

    Example::

        b = GltfBuilder()
        m = b.add_mesh(positions, normals, uv1=uv1, indices=tris, name="Floor")
        b.add_node(m, name="Floor")
        lamp = b.add_ies_profile(profile, embed="bufferView", name="downlight")
        b.add_node(translation=(0, 0, 2.5), light=lamp, multiplier=2.0)
        b.write("room.glb")

    Frames: positions are node-local metres; ``matrix`` arguments are (4, 4) ``parent_from_node``
    in the usual column-vector layout (written column-major); ``rotation`` is a quaternion
    (x, y, z, w).
    """

    def __init__(self, *, generator: str = "ies_bake"):
        self.json: dict[str, Any] = {"asset": {"version": "2.0", "generator": generator}}
        self._blob = bytearray()
        self._bin = _BinaryWriter(self.json, self._blob)
        self._files: dict[str, bytes] = {}

    # -- low level ------------------------------------------------------------------------
    def use_extension(self, name: str, *, required: bool = False) -> None:
        """List ``name`` in ``extensionsUsed`` (and ``extensionsRequired`` when ``required``)."""
        _add_used(self.json, name, required)

    def add_buffer_view(self, data: bytes, *, target: int | None = None, byte_stride: int | None = None) -> int:
        """Append raw bytes (4-byte aligned) as a bufferView; returns its index."""
        return self._bin.add_buffer_view(bytes(data), target=target, byte_stride=byte_stride)

    def add_accessor(self, values, *, component_type: int | None = None, type: str | None = None,
                     normalized: bool = False, target: int | None = None, min_max: bool = False,
                     sparse: tuple[np.ndarray, np.ndarray] | None = None, buffer_view: bool = True,
                     sparse_index_type: int | None = None) -> int:
        """Append an accessor holding ``values`` ((count,) or (count, n)); returns its index.

        component_type : 5120..5126, default from the dtype (float64 -> FLOAT). Values are stored
            as given (``normalized`` only sets the flag; pass integer codes).
        target : bufferView target; ARRAY_BUFFER elements are padded to 4 bytes (byteStride set).
        min_max : write ``min``/``max`` (of the values after sparse substitution).
        sparse : (indices (k,), values (k, n)) substituted on top of the base.
        buffer_view : False writes no bufferView: the base is zeros (``values`` gives count/type).
        """
        return self._bin.add_accessor(values, component_type=component_type, type=type, normalized=normalized,
                                      target=target, min_max=min_max, sparse=sparse, buffer_view=buffer_view,
                                      sparse_index_type=sparse_index_type)

    def add_interleaved(self, arrays: Sequence[np.ndarray], *, component_types: Sequence[int | None] | None = None,
                        normalized: Sequence[bool] | None = None, min_max: Sequence[bool] | None = None) -> list[int]:
        """Vertex attributes interleaved in one ARRAY_BUFFER bufferView (byteStride = padded record)."""
        return self._bin.add_interleaved(arrays, component_types=component_types, normalized=normalized,
                                         min_max=min_max)

    # -- meshes -----------------------------------------------------------------------------
    def add_primitive(self, positions=None, normals=None, uv0=None, uv1=None, indices=None, *,
                      mode: int = 4, attributes: Mapping[str, int] | None = None,
                      index_component_type: int | None = None, targets: Sequence[Mapping[str, int]] | None = None,
                      material: int | None = None) -> dict:
        """A primitive dict (not yet in a mesh). Arrays become new accessors; ``attributes`` maps
        semantics to existing accessor indices. positions (n, 3) metres, normals (n, 3) unit,
        uv0/uv1 (n, 2) glTF UV, indices (m, 3) or (k,) vertex indices."""
        attrs: dict[str, int] = {}
        if positions is not None:
            attrs["POSITION"] = self.add_accessor(np.asarray(positions, np.float32), target=ARRAY_BUFFER, min_max=True)
        if normals is not None:
            attrs["NORMAL"] = self.add_accessor(np.asarray(normals, np.float32), target=ARRAY_BUFFER)
        if uv0 is not None:
            attrs["TEXCOORD_0"] = self.add_accessor(np.asarray(uv0, np.float32), target=ARRAY_BUFFER)
        if uv1 is not None:
            attrs["TEXCOORD_1"] = self.add_accessor(np.asarray(uv1, np.float32), target=ARRAY_BUFFER)
        attrs.update(attributes or {})
        prim: dict[str, Any] = {"attributes": attrs, "mode": int(mode)}
        if indices is not None:
            idx = np.asarray(indices).reshape(-1)
            if index_component_type is None:
                top = int(idx.max()) if idx.size else 0
                index_component_type = 5123 if top < 65535 else 5125
            prim["indices"] = self.add_accessor(idx, component_type=index_component_type, target=ELEMENT_ARRAY_BUFFER)
        if targets:
            prim["targets"] = [dict(t) for t in targets]
        if material is not None:
            prim["material"] = int(material)
        self._note_quantization(attrs)
        return prim

    def _note_quantization(self, attrs: Mapping[str, int]) -> None:
        for sem, a in attrs.items():
            ct = self.json["accessors"][a]["componentType"]
            base = sem.split("_")[0]
            core = _CORE_ATTRIBUTE_TYPES.get(sem) or (_CORE_TEXCOORD_TYPES if base == "TEXCOORD" else None)
            if core is not None and ct not in core:
                self.use_extension("KHR_mesh_quantization", required=True)

    def add_mesh(self, positions=None, normals=None, uv0=None, uv1=None, indices=None, *,
                 name: str | None = None, mode: int = 4, primitives: Sequence[Mapping] | None = None,
                 weights: Sequence[float] | None = None) -> int:
        """Append a mesh; returns its index. Either one primitive from the array arguments, or
        ``primitives``: each a primitive dict from :meth:`add_primitive` (has "attributes") or a
        dict of :meth:`add_primitive` keyword arguments."""
        if primitives is None:
            prims = [self.add_primitive(positions, normals, uv0, uv1, indices, mode=mode)]
        else:
            prims = [dict(p) if "attributes" in p else self.add_primitive(**p) for p in primitives]
        mesh: dict[str, Any] = {"primitives": prims}
        if name is not None:
            mesh["name"] = name
        if weights is not None:
            mesh["weights"] = [float(w) for w in weights]
        meshes = self.json.setdefault("meshes", [])
        meshes.append(mesh)
        return len(meshes) - 1

    # -- nodes, scenes, lights ------------------------------------------------------------
    def add_node(self, mesh: int | None = None, *, translation=None, rotation=None, scale=None, matrix=None,
                 children: Sequence[int] | None = None, name: str | None = None, light: int | None = None,
                 multiplier: float | None = None, color=None, punctual_light: int | None = None,
                 weights: Sequence[float] | None = None, extras: Any = None) -> int:
        """Append a node; returns its index. ``light`` is an EXT_lights_ies light index (with
        optional ``multiplier`` and ``color``), ``punctual_light`` a KHR_lights_punctual index."""
        node: dict[str, Any] = {}
        if name is not None:
            node["name"] = name
        if mesh is not None:
            node["mesh"] = int(mesh)
        if matrix is not None:
            node["matrix"] = [float(v) for v in np.asarray(matrix, np.float64).reshape(4, 4).T.reshape(-1)]
        if translation is not None:
            node["translation"] = [float(v) for v in translation]
        if rotation is not None:
            node["rotation"] = [float(v) for v in rotation]
        if scale is not None:
            node["scale"] = [float(v) for v in scale]
        if children:
            node["children"] = [int(c) for c in children]
        if weights is not None:
            node["weights"] = [float(w) for w in weights]
        if light is not None:
            ext: dict[str, Any] = {"light": int(light)}
            if multiplier is not None:
                ext["multiplier"] = float(multiplier)
            if color is not None:
                ext["color"] = [float(c) for c in color]
            node.setdefault("extensions", {})["EXT_lights_ies"] = ext
            self.use_extension("EXT_lights_ies")
        if punctual_light is not None:
            node.setdefault("extensions", {})["KHR_lights_punctual"] = {"light": int(punctual_light)}
            self.use_extension("KHR_lights_punctual")
        if extras is not None:
            node["extras"] = extras
        nodes = self.json.setdefault("nodes", [])
        nodes.append(node)
        return len(nodes) - 1

    def add_scene(self, nodes: Sequence[int], *, name: str | None = None) -> int:
        """Append a scene of root ``nodes``; the first scene added becomes the default ``scene``."""
        sc: dict[str, Any] = {"nodes": [int(n) for n in nodes]}
        if name is not None:
            sc["name"] = name
        scenes = self.json.setdefault("scenes", [])
        scenes.append(sc)
        self.json.setdefault("scene", 0)
        return len(scenes) - 1

    def add_ies_profile(self, profile_or_bytes, *, embed: str = "bufferView", name: str | None = None,
                        filename: str | None = None) -> int:
        """Append an ``EXT_lights_ies`` light profile; returns its light index.

        profile_or_bytes : an :class:`~ies_bake.ies.IESProfile` (written with ``write_ies``), or the
            bytes/str of an LM-63 file.
        embed : "bufferView" (with mimeType), "data_uri" (base64) or "file" (``filename``, default
            ``light<i>.ies``, written beside the glTF by :meth:`write`).
        """
        data = _ies_bytes(profile_or_bytes)
        lights = self.json.setdefault("extensions", {}).setdefault("EXT_lights_ies", {}).setdefault("lights", [])
        entry: dict[str, Any] = {}
        if embed == "bufferView":
            entry = {"bufferView": self.add_buffer_view(data), "mimeType": IES_MIME}
        elif embed == "data_uri":
            entry = {"uri": f"data:{IES_MIME};base64," + base64.b64encode(data).decode("ascii")}
        elif embed == "file":
            fname = filename or f"light{len(lights)}.ies"
            self._files[fname] = data
            entry = {"uri": urllib.parse.quote(fname)}
        else:
            raise ValueError(f"embed must be 'bufferView', 'data_uri' or 'file', not {embed!r}")
        if name is not None:
            entry["name"] = name
        lights.append(entry)
        self.use_extension("EXT_lights_ies")
        return len(lights) - 1

    def add_punctual_light(self, type: str, *, intensity: float | None = None, color=None,
                           inner_cone_angle: float | None = None, outer_cone_angle: float | None = None,
                           range: float | None = None, name: str | None = None) -> int:
        """Append a ``KHR_lights_punctual`` light (type "point", "spot" or "directional");
        intensity in candela (lux for directional), cone angles in radians."""
        light: dict[str, Any] = {"type": type}
        if intensity is not None:
            light["intensity"] = float(intensity)
        if color is not None:
            light["color"] = [float(c) for c in color]
        if type == "spot":
            spot = {}
            if inner_cone_angle is not None:
                spot["innerConeAngle"] = float(inner_cone_angle)
            if outer_cone_angle is not None:
                spot["outerConeAngle"] = float(outer_cone_angle)
            light["spot"] = spot
        if range is not None:
            light["range"] = float(range)
        if name is not None:
            light["name"] = name
        lights = self.json.setdefault("extensions", {}).setdefault("KHR_lights_punctual", {}).setdefault("lights", [])
        lights.append(light)
        self.use_extension("KHR_lights_punctual")
        return len(lights) - 1

    # -- output -----------------------------------------------------------------------------
    def document(self) -> dict:
        """A copy of the document with a default scene (all root nodes) if none was added."""
        doc = copy.deepcopy(self.json)
        nodes = doc.get("nodes") or []
        if nodes and "scenes" not in doc:
            kids = {c for nd in nodes for c in nd.get("children", [])}
            doc["scenes"] = [{"nodes": [i for i in range(len(nodes)) if i not in kids]}]
            doc["scene"] = 0
        return doc

    def write(self, path: str | os.PathLike, *, embed_buffers: bool = False) -> None:
        """Write ``.glb`` (one BIN chunk) or ``.gltf`` (``<stem>.bin`` beside it, or a base64 data
        URI when ``embed_buffers``); IES files added with ``embed="file"`` are written beside it."""
        path = Path(path)
        doc = self.document()
        blob = bytes(self._blob)
        glb = path.suffix.lower() == ".glb"
        for fname, data in self._files.items():
            atomic.write_bytes(path.parent / fname, data)
        if blob:
            buf: dict[str, Any] = {"byteLength": len(blob)}
            if not glb:
                if embed_buffers:
                    buf["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii")
                else:
                    bin_name = path.stem + ".bin"
                    atomic.write_bytes(path.parent / bin_name, blob)
                    buf["uri"] = urllib.parse.quote(bin_name)
            doc["buffers"] = [buf]
        if glb:
            atomic.write_bytes(path, pack_glb(doc, blob))
        else:
            atomic.write_bytes(path, dump_json(doc))


def _ies_bytes(profile_or_bytes) -> bytes:
    if isinstance(profile_or_bytes, (bytes, bytearray, memoryview)):
        return bytes(profile_or_bytes)
    if isinstance(profile_or_bytes, str):
        return profile_or_bytes.encode("utf-8")
    from .ies import write_ies  # only the writer needs the IES module

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "profile.ies"
        write_ies(profile_or_bytes, p)
        return p.read_bytes()


# --------------------------------------------------------------------------------------------
# The baked glTF


def write_baked_gltf(asset: GltfAsset, out_path: str | os.PathLike, lightmaps: Mapping[int, Mapping[str, Any]],
                     *, embed_limit: int = 4096) -> None:
    """Write ``asset`` as ``out_path`` (.gltf, or .glb) with each lit node naming its lightmap.

    lightmaps : node index -> {"uri": "<instance>.exr" (a relative file path, not yet
        percent-encoded), optional "texCoord" (default ``asset.uv_set``), "units" (default "lux"),
        "encoding" (default "linear"), and any extra keys, copied}.
    embed_limit : the merged binary data is embedded as a data URI when it is at most this many
        bytes, else written as ``<stem>.bin`` beside the glTF.

    See the module docstring for the ``IESBAKE_lightmap`` convention. All input buffers are merged
    into one (bufferViews rebased); external images and IES files are copied beside the output.
    """
    out_path = Path(out_path)
    out_dir = out_path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = copy.deepcopy(asset.json)
    nodes = doc.get("nodes") or []
    for node_index, info in lightmaps.items():
        if not (isinstance(node_index, (int, np.integer)) and 0 <= int(node_index) < len(nodes)):
            raise ValueError(f"lightmaps key {node_index!r} is not a node index")
        if "mesh" not in nodes[int(node_index)]:
            raise ValueError(f"node {node_index} has no mesh, so it cannot carry a lightmap")
        if not isinstance(info.get("uri"), str) or not info["uri"]:
            raise ValueError(f"lightmaps[{node_index}] needs a 'uri' string")

    blob = bytearray()
    offsets = []
    for data in asset.buffers:
        blob.extend(b"\x00" * (-len(blob) % 4))
        offsets.append(len(blob))
        blob.extend(data)
    for bv in doc.get("bufferViews") or []:
        old = int(bv.get("buffer", 0))
        bv["buffer"] = 0
        bv["byteOffset"] = offsets[old] + int(bv.get("byteOffset", 0))
    writer = _BinaryWriter(doc, blob)
    _write_generated_uvs(asset, doc, writer)

    bin_name = out_path.stem + ".bin"
    copier = _ResourceCopier(asset, out_dir, {out_path.name.lower(), bin_name.lower()})
    for i, img in enumerate(doc.get("images") or []):
        if isinstance(img, dict) and "uri" in img:
            img["uri"] = copier(img["uri"], f"/images/{i}/uri")
    ies_lights = ((doc.get("extensions") or {}).get("EXT_lights_ies") or {}).get("lights") or []
    for i, light in enumerate(ies_lights):
        if isinstance(light, dict) and "uri" in light:
            light["uri"] = copier(light["uri"], f"/extensions/EXT_lights_ies/lights/{i}/uri")

    for node_index, info in lightmaps.items():
        node = nodes[int(node_index)]
        ext = {"uri": urllib.parse.quote(info["uri"]), "texCoord": int(info.get("texCoord", asset.uv_set)),
               "units": info.get("units", "lux"), "encoding": info.get("encoding", "linear")}
        for k, v in info.items():
            ext.setdefault(k, v)
        exts = node.get("extensions")
        if not isinstance(exts, dict):
            exts = node["extensions"] = {}
        exts[LIGHTMAP_EXTENSION] = ext
        extras = node.get("extras")
        if "extras" in node and not isinstance(extras, dict):
            extras = {"value": extras}
        extras = dict(extras or {})
        extras["ies_bake_lightmap"] = info["uri"]
        node["extras"] = extras
    if lightmaps:
        _add_used(doc, LIGHTMAP_EXTENSION)

    glb = out_path.suffix.lower() == ".glb"
    if blob:
        buf: dict[str, Any] = {"byteLength": len(blob)}
        if not glb:
            if len(blob) <= embed_limit:
                buf["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(blob)).decode("ascii")
            else:
                atomic.write_bytes(out_dir / bin_name, bytes(blob))
                buf["uri"] = urllib.parse.quote(bin_name)
        doc["buffers"] = [buf]
    else:
        doc.pop("buffers", None)
    if glb:
        atomic.write_bytes(out_path, pack_glb(doc, bytes(blob)))
    else:
        atomic.write_bytes(out_path, dump_json(doc))


class _ResourceCopier:
    """Copies the files URIs name beside the output; each source file is copied once."""

    def __init__(self, asset: GltfAsset, out_dir: Path, used: set[str]):
        self.asset, self.out_dir, self.used = asset, out_dir, used
        self.done: dict[str, str] = {}

    def __call__(self, uri: Any, pointer: str) -> Any:
        """The uri to write for ``uri`` (data: URIs unchanged), after copying its file."""
        asset = self.asset
        if isinstance(uri, str) and uri[:5].lower() == "data:":
            return uri
        src = resolve_uri_path(uri, path=asset.path, base_dir=asset.base_dir, allow_external=asset.allow_external,
                               pointer=pointer)
        key = os.path.realpath(src)
        if key in self.done:
            return self.done[key]
        try:
            data = src.read_bytes()
        except OSError as e:
            raise GltfError(asset.path, pointer, f"cannot read {uri!r}: {e.strerror or e}") from None
        rel = posixpath.normpath(urllib.parse.unquote(uri).replace("\\", "/"))
        inside = (not _SCHEME.match(uri) and not rel.startswith("/") and rel != ".."
                  and not rel.startswith("../") and not os.path.isabs(rel))
        if inside:  # same relative place: the URI string stays exactly as it was
            new_uri, dest = uri, self.out_dir / rel
        else:
            stem, suffix = os.path.splitext(src.name)
            name, k = src.name, 0
            while name.lower() in self.used:
                k += 1
                name = f"{stem}_{k}{suffix}"
            new_uri, dest = urllib.parse.quote(name), self.out_dir / name
        self.used.add(posixpath.normpath(str(dest.relative_to(self.out_dir)).replace(os.sep, "/")).lower())
        try:
            same = dest.exists() and os.path.samefile(dest, src)
        except OSError:
            same = False
        if not same:
            atomic.write_bytes(dest, data)
        self.done[key] = new_uri
        return new_uri


def _write_generated_uvs(asset: GltfAsset, doc: dict, writer: _BinaryWriter) -> None:
    """Give every primitive whose lightmap UVs were generated new, vertex-split accessors."""
    uv_key = f"TEXCOORD_{asset.uv_set}"
    for mesh_index, parts in sorted(asset.generated_uvs.items()):
        prims = doc["meshes"][mesh_index]["primitives"]
        for j, part in enumerate(parts):
            if part is None:
                continue
            prim = prims[j]
            vm = np.asarray(part.vmapping, dtype=np.int64)

            def remap(acc_index: int, is_position: bool) -> int:
                info = accessor_info(asset, acc_index)
                raw = np.asarray(read_accessor(asset, acc_index, raw=True))[vm]
                return writer.add_accessor(raw, component_type=info.component_type, type=info.type,
                                           normalized=info.normalized, target=ARRAY_BUFFER, min_max=is_position)

            attrs = {sem: remap(a, sem == "POSITION") for sem, a in prim["attributes"].items()
                     if sem != uv_key}
            uv_acc = writer.add_accessor(np.asarray(part.uvs, np.float32), target=ARRAY_BUFFER)
            attrs[uv_key] = uv_acc
            for k in range(asset.uv_set):
                attrs.setdefault(f"TEXCOORD_{k}", uv_acc)
            prim["attributes"] = attrs
            if prim.get("targets"):
                prim["targets"] = [{sem: remap(a, sem == "POSITION") for sem, a in t.items()}
                                   for t in prim["targets"]]
            tris = np.asarray(part.triangles).reshape(-1)
            ct = 5123 if tris.size == 0 or int(tris.max()) < 65535 else 5125
            prim["indices"] = writer.add_accessor(tris, component_type=ct, target=ELEMENT_ARRAY_BUFFER)
            prim["mode"] = 4

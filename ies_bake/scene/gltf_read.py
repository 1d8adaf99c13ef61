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
from dataclasses import dataclass, field
import json
import os
from pathlib import Path
import re
import struct
from typing import Any
import urllib.parse

import numpy as np

from ..errors import GltfError
from ..guards import LoadLimits, read_regular
from .gltf_format import CHUNK_BIN, CHUNK_JSON, GLB_MAGIC, UNDECODABLE_EXTENSIONS

URI_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]*):")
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
    limits : LoadLimits
        Budgets of decoded bytes, world triangles and IES table sizes (:mod:`ies_bake.guards`).
    decoded_bytes, world_triangles : int
        Running totals checked against ``limits`` by the accessor reader and the mesh instancer.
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
    limits: LoadLimits = field(default_factory=LoadLimits)
    decoded_bytes: int = 0
    world_triangles: int = 0
    uv_set: int = 1
    generated_uvs: dict = field(default_factory=dict)
    _accessor_cache: dict = field(default_factory=dict, repr=False, compare=False)

    def read_uri(self, uri: Any, pointer: str, max_bytes: int | None = None) -> bytes:
        """The bytes a ``uri`` names (data: URI or safe local regular file, at most ``max_bytes``
        of it); GltfError at ``pointer``."""
        return _read_uri(uri, path=self.path, base_dir=self.base_dir,
                         allow_external=self.allow_external, pointer=pointer, max_bytes=max_bytes)


# --------------------------------------------------------------------------------------------
# Small JSON validation helpers (each raises GltfError at the field's pointer)


def _esc(part: Any) -> str:
    return str(part).replace("~", "~0").replace("/", "~1")


def pointer_join(base: str, *parts: Any) -> str:
    """RFC 6901 pointer ``base`` extended by ``parts`` (escaped)."""
    return base + "".join("/" + _esc(p) for p in parts)


def json_kind(v: Any) -> str:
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
        raise GltfError(path, pointer, f"expected a JSON object, found {json_kind(value)}")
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
        raise GltfError(path, ptr, f"expected an array, found {json_kind(v)}")
    return v


def get_int(path, obj: dict, key: str, pointer: str, default: Any = _REQUIRED, *,
            minimum: int | None = 0, maximum: int | None = None) -> int:
    ptr, v, found = _property(path, obj, key, pointer, default)
    if not found:
        return v
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int):
        raise GltfError(path, ptr, f"expected an integer, found {json_kind(v)}")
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
        raise GltfError(path, ptr, f"expected a finite number, found {json_kind(v)} {v!r}")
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


def read_asset(path: str | os.PathLike, *, allow_external: bool = False,
               limits: LoadLimits | None = None) -> GltfAsset:
    """Read a ``.gltf`` or ``.glb`` file (a regular file) and every buffer it uses (see the module
    docstring). ``limits`` : budgets for the later decoding (defaults of :mod:`ies_bake.guards`)."""
    p = os.fspath(path)
    try:
        data = read_regular(p)
    except OSError as e:
        raise GltfError(p, None, f"cannot read the file: {e.strerror or e}") from None
    return parse_asset(data, path=p, base_dir=os.path.dirname(os.path.abspath(p)),
                       allow_external=allow_external, limits=limits)


def parse_asset(data: bytes, *, path: str | None = None, base_dir: str = ".",
                allow_external: bool = False, limits: LoadLimits | None = None) -> GltfAsset:
    """Parse glTF JSON or GLB bytes; relative URIs resolve against ``base_dir``. Everything the
    baked-scene writer will copy is validated here too (:mod:`ies_bake.scene.gltf_check`)."""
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
    asset = GltfAsset(path=path, json=doc, buffers=buffers, base_dir=base_dir,
                      allow_external=allow_external, container=container, limits=limits or LoadLimits())
    from .gltf_check import check_document  # it builds on the accessor reader, which imports this module

    check_document(asset)
    return asset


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
        raise GltfError(path, "", f"the top level of a glTF must be a JSON object, found {json_kind(doc)}")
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
                raise GltfError(path, f"/{key}/{i}", f"expected an extension name, found {json_kind(name)}")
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
        # Read byteLength bytes at most: a file far larger than its buffer costs nothing extra.
        data = _read_uri(b["uri"], path=path, base_dir=base_dir, allow_external=allow_external,
                         pointer=pointer_join(ptr, "uri"), max_bytes=n)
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
        raise GltfError(path, pointer, f"expected a URI string, found {json_kind(uri)}")
    if uri == "":
        raise GltfError(path, pointer, "empty URI")
    hint = "pass allow_external=True (CLI --allow-external) to allow it"
    m = URI_SCHEME.match(uri)
    if m and len(m.group(1)) > 1:  # one letter is a Windows drive, handled as a path below
        scheme = m.group(1).lower()
        if scheme != "file":
            raise GltfError(path, pointer, f"URI scheme '{scheme}:' is refused: ies_bake never fetches "
                                           "from the network; use relative paths or data: URIs")
        if not allow_external:
            raise GltfError(path, pointer, f"file: URI {uri!r} is outside the asset folder; {hint}")
        from urllib.request import url2pathname  # only here: it pulls in http.client and email (~15 ms)

        return Path(url2pathname(urllib.parse.urlparse(uri).path))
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


def _read_uri(uri: Any, *, path, base_dir: str, allow_external: bool, pointer: str,
              max_bytes: int | None = None) -> bytes:
    if isinstance(uri, str) and uri[:5].lower() == "data:":
        return decode_data_uri(uri, path=path, pointer=pointer)[1]
    local = resolve_uri_path(uri, path=path, base_dir=base_dir, allow_external=allow_external,
                             pointer=pointer)
    try:  # regular files only: a FIFO or a device would block or never end
        return read_regular(local, max_bytes)
    except OSError as e:
        raise GltfError(path, pointer, f"cannot read {uri!r}: {e.strerror or e}") from None



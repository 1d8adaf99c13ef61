"""glTF accessors and buffer views: bytes -> numpy arrays, every range checked first."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import GltfError
from ..guards import MIB
from .gltf_format import COMPONENT_DTYPES, TYPE_SHAPES
from .gltf_read import GltfAsset, as_object, get_index, get_int, json_kind

# An accessor without a bufferView is all zeros (then sparse values): it costs memory the file
# does not contain, so cap it at the larger of 64 MiB and 16x the asset's buffer bytes.
_ZERO_ACCESSOR_MIN_LIMIT = 1 << 26
_ZERO_ACCESSOR_FACTOR = 16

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
    if not isinstance(t, str) or t not in TYPE_SHAPES:
        raise GltfError(path, ptr + "/type", f"unknown accessor type {t!r}")
    count = get_int(path, acc, "count", ptr, minimum=1)
    normalized = acc.get("normalized", False)
    if not isinstance(normalized, bool):
        raise GltfError(path, ptr + "/normalized", f"expected a boolean, found {json_kind(normalized)}")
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
    item = COMPONENT_DTYPES[info.component_type].itemsize
    # glTF 2.0 3.6.2.4 (data alignment): MUSTs, so a misaligned file is not read as if aligned
    if byte_offset % item or (vo + byte_offset) % item:
        raise GltfError(asset.path, acc_ptr, f"{what}: byteOffset {byte_offset} (at byte {vo + byte_offset} of its "
                                             f"buffer) is not a multiple of its {item}-byte components")
    if allow_stride and stride is not None and stride % 4:      # the schema's multipleOf 4
        raise GltfError(asset.path, f"/bufferViews/{view}/byteStride", f"byteStride {stride} is not a multiple of 4")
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
    cost = info.count * info.ncomp * (dtype.itemsize + (4 if info.normalized and not raw else 0))
    if "bufferView" in acc:
        view = get_int(path, acc, "bufferView", ptr)
        offset = get_int(path, acc, "byteOffset", ptr, 0)
        _charge(asset, ptr, cost)
        values = _read_elements(asset, view, ptr + "/bufferView", ptr, offset, info.count, info, True,
                                "the accessor")
    else:
        if "byteOffset" in acc and acc["byteOffset"] not in (0,):
            raise GltfError(path, ptr + "/byteOffset", "byteOffset without a bufferView")
        check_zero_fill(asset, index, info)
        _charge(asset, ptr, cost)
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


def _charge(asset: GltfAsset, ptr: str, nbytes: int) -> None:
    """Count ``nbytes`` of decoding against the asset's budget before they are allocated."""
    total = asset.decoded_bytes + int(nbytes)
    limit = asset.limits.max_decoded_bytes
    if total > limit:
        raise GltfError(asset.path, ptr, f"decoding it would bring the accessor data decoded so far to "
                                         f"{total / MIB:.0f} MiB, over the limit of {limit / MIB:.0f} MiB; raise "
                                         "the limit with --max-decoded-mb")
    asset.decoded_bytes = total


def check_zero_fill(asset: GltfAsset, index: int, info: AccessorInfo) -> None:
    """GltfError when accessor ``index`` (without a bufferView) would allocate more zeros than
    the larger of 64 MiB and 16x the asset's buffer bytes."""
    nbytes = info.count * info.ncomp * COMPONENT_DTYPES[info.component_type].itemsize
    limit = max(_ZERO_ACCESSOR_MIN_LIMIT, _ZERO_ACCESSOR_FACTOR * sum(len(b) for b in asset.buffers))
    if nbytes > limit:
        raise GltfError(asset.path, f"/accessors/{index}", f"accessor without a bufferView would allocate {nbytes} "
                                                          f"bytes of zeros (limit {limit}); refusing")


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



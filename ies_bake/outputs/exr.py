"""OpenEXR lightmaps: R, G, B (irradiance, lux) and optional A (coverage), ZIP compressed,
float32 or half, with ies_bake metadata in the header.

Layers: further (H, W, 3) images are stored beside R, G, B as channels ``<layer>.R``,
``<layer>.G``, ``<layer>.B`` (the OpenEXR layer convention, which exrheader, oiiotool, Blender and
Nuke show as layers), e.g. ``direct`` and ``indirect`` when bounces are baked, ``group.<name>``
per light group. :func:`read_exr` returns them in :attr:`ExrImage.layers`.

Header attributes: every key of ``attributes`` is stored as ``ies_bake:<key>``. ``str`` values
and ``int`` values within int32 are stored natively (readable by any EXR tool); everything else
(float -- EXR float attributes are 32-bit --, bool, large int, None, dict, list, tuple) is stored
as a JSON string and its key listed in the string-vector attribute ``ies_bake:json``, so
:func:`read_exr` gives back the same Python values.

Pitfall handled here: the OpenEXR 3.x bindings write non-contiguous numpy arrays wrong without
any error (AcademySoftwareFoundation/openexr#1929), so every channel is made C-contiguous first.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import errno
import json
import re
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import BakeError
from ..jsonutil import json_default

PREFIX = "ies_bake:"
_LAYER_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*\Z")
_JSON_KEYS = PREFIX + "json"
_INT32 = (-(2 ** 31), 2 ** 31 - 1)


@dataclass
class ExrImage:
    """A lightmap read back from disk.

    rgb : (H, W, 3) float32, lux; alpha : (H, W) float32 coverage, or None;
    attributes : the ies_bake header attributes, prefix removed, values decoded;
    header : every header attribute as the OpenEXR bindings return it (compression, channels, ...);
    layers : layer name -> (H, W, 3) float32 (channels ``<name>.R/G/B``), in name order.
    """

    rgb: np.ndarray
    alpha: np.ndarray | None
    attributes: dict
    header: dict = field(default_factory=dict)
    layers: dict = field(default_factory=dict)


_HALF_MAX = float(np.finfo(np.float16).max)   # 65504


def _channel(a: np.ndarray, dtype) -> np.ndarray:
    if dtype == np.float16:
        # Finite values beyond the half range would become inf: clamp them to +-65504 instead.
        a = np.asarray(a, np.float32)
        a = np.where(np.isfinite(a), np.clip(a, -_HALF_MAX, _HALF_MAX), a)
    return np.ascontiguousarray(a, dtype=dtype)


def write_exr(path, rgb, alpha=None, *, half: bool = False, attributes: dict | None = None,
              layers: dict | None = None) -> None:
    """Write ``rgb`` (H, W, 3) and optional ``alpha`` (H, W) to ``path`` atomically (temporary
    file in the target folder, then os.replace), ZIP compression, FLOAT or HALF channels.
    ``layers`` : name -> (H, W, 3), written as channels ``<name>.R/G/B`` (names of letters,
    digits, ``_ - .``; not R, G, B or A).

    With ``half=True`` finite values beyond the half-float range are clamped to +-65504 (not
    turned into infinity). ``attributes`` : see the module docstring."""
    path = Path(path)
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
    if alpha is not None:
        alpha = np.asarray(alpha)
        if alpha.shape != rgb.shape[:2]:
            raise ValueError(f"alpha {alpha.shape} must match rgb {rgb.shape[:2]}")
    import OpenEXR

    dtype = np.float16 if half else np.float32
    channels = {name: _channel(rgb[..., i], dtype) for i, name in enumerate("RGB")}
    if alpha is not None:
        channels["A"] = _channel(alpha, dtype)
    for name, image in (layers or {}).items():
        image = np.asarray(image)
        if not isinstance(name, str) or not _LAYER_NAME.match(name) or name in ("R", "G", "B", "A"):
            raise ValueError(f"layer name {name!r} is not a valid EXR layer name")
        if image.shape != rgb.shape:
            raise ValueError(f"layer {name!r} {image.shape} must match rgb {rgb.shape}")
        for i, c in enumerate("RGB"):
            channels[f"{name}.{c}"] = _channel(image[..., i], dtype)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    header.update(_encode_attributes(attributes or {}))

    with atomic.replacing(path) as tmp:
        try:
            with OpenEXR.File(header, channels) as f:
                f.write(str(tmp))
        except OSError:
            raise
        except Exception as e:  # the bindings raise a bare RuntimeError for ENOSPC / EFBIG
            raise OSError(errno.EIO, f"cannot write the OpenEXR file ({e})", str(path)) from None
        # atomic.replacing fsyncs the file before the rename, like every other output


def _encode_attributes(attributes: dict) -> dict:
    out, json_keys = {}, []
    for key, value in attributes.items():
        key = str(key)
        name = key if key.startswith(PREFIX) else PREFIX + key
        if name == _JSON_KEYS:
            raise ValueError(f"attribute name {key!r} is reserved")
        if isinstance(value, str):
            out[name] = value
        elif isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)) \
                and _INT32[0] <= int(value) <= _INT32[1]:
            out[name] = int(value)
        else:
            try:
                out[name] = json.dumps(value, default=json_default, sort_keys=True)
            except (TypeError, ValueError) as e:
                raise ValueError(f"attribute {key!r}: cannot store {type(value).__name__}: {e}") from e
            json_keys.append(name)
    if json_keys:
        out[_JSON_KEYS] = sorted(json_keys)
    return out


def read_exr(path) -> ExrImage:
    """Read an EXR with R, G, B (and optional A) channels. Raises :class:`BakeError` naming the
    file for a missing, unreadable or non-RGB file."""
    path = Path(path)
    if not path.is_file():
        raise BakeError(path, None, "EXR file not found")
    import OpenEXR

    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            header = dict(f.header())
            chans = {name: np.array(c.pixels) for name, c in f.channels().items()}
    except Exception as e:  # the bindings raise RuntimeError/OSError/ValueError by case
        raise BakeError(path, None, f"not a readable OpenEXR file ({e})") from e
    missing = [c for c in "RGB" if c not in chans]
    if missing:
        raise BakeError(path, "channels", f"missing channel(s) {', '.join(missing)}; "
                                          f"found {', '.join(sorted(chans)) or 'none'}")
    rgb = np.stack([chans[c].astype(np.float32) for c in "RGB"], axis=-1)
    alpha = chans["A"].astype(np.float32) if "A" in chans else None
    layers = {}
    for name in sorted({c.rsplit(".", 1)[0] for c in chans if "." in c}):
        parts = [chans.get(f"{name}.{c}") for c in "RGB"]
        if all(p is not None for p in parts):
            layers[name] = np.stack([p.astype(np.float32) for p in parts], axis=-1)
    return ExrImage(rgb, alpha, _decode_attributes(path, header), header, layers)


def _decode_attributes(path, header: dict) -> dict:
    json_keys = set(header.get(_JSON_KEYS, []) or [])
    attrs = {}
    for name, value in header.items():
        if not name.startswith(PREFIX) or name == _JSON_KEYS:
            continue
        if name in json_keys:
            try:
                value = json.loads(value)
            except (TypeError, ValueError) as e:
                raise BakeError(path, name, f"attribute is not valid JSON ({e})") from e
        attrs[name[len(PREFIX):]] = value
    return attrs

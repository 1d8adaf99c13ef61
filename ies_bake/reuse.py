"""Light-independent results of a bake, kept for re-bakes of the same geometry.

A lighting designer, an editor or an engine re-bakes one scene after editing its lights. Two of the
bake's results depend on the geometry alone, never on a light:

* the buried-sample test (visibility.inside, 3-6 closest-hit rays per sample: a fifth to a
  quarter of a bake), kept per band of texel rows as the (n,) bool "valid" mask of its samples;
* the texel areas (analysis.areas, the statistics' weights), kept per lightmap as (H, W) m^2.

A later bake of the same geometry and settings takes them from here instead of recomputing them,
bit for bit the same values (the lightmaps and statistics are identical; the report counts the
reused samples in ``inside_samples_reused`` and traces no inside rays for them).

Keys are exact, never approximate: :func:`geometry_key` digests every instance's scene-frame
positions, normals, lightmap UVs and triangles (every input of the rasteriser, the BVH and the
areas), and each entry adds what else its result depends on (map size, samples per texel, the
band's rows, the inside rays and the device). A band's samples are a function of the instance, the
map size, the samples per texel and the band's rows (raster.Rasterizer.rows); their masks do not
depend on how the band is split into tiles (each sample's rays are its own), so a re-bake with
more lights (smaller tiles) reuses them too. Anything else misses and is computed as usual.

Where they are kept:

* in this process (:data:`MEMO`, at most :data:`MAX_BYTES`, oldest first out);
* on disk, so that the next ``ies-bake`` process re-baking the scene reuses them too: one file
  per geometry, ``<cache>/geometry/<sha256>.bin`` beside the kernel cache
  (device.program_cache.cache_dir: ``$IES_BAKE_CACHE_DIR``, else ``~/.cache/ies_bake``), read
  once at the geometry's first lookup and written once by :func:`flush` at the end of the bake
  (a file per entry cost a write and a look at the folder per instance: quadratic in the
  instances), at most :data:`MAX_DISK_BYTES` in all (oldest files removed first). The file name
  digests the geometry key, this ies_bake's own source files and the numpy and embreex builds,
  so another version never reads it; the file carries the sha256 of its payload (checked_file)
  and each entry its dtype and shape, and is written atomically; a damaged or unreadable file is
  a miss, an unwritable folder only costs the next bake the work. ``IES_BAKE_GEOMETRY_CACHE=0``
  leaves the disk out.

:func:`clear` drops what this process holds; ``set_enabled(False)`` turns reuse off for this
process, memory and disk (every bake then computes everything, as the benchmarks' cold figures
and the tests need).
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
import threading
import zlib

import numpy as np

from .checked_file import discard, read_checked, write_checked
from .memo import BoundedMemo

#: Bytes of kept results in memory (a 1024^2 map's areas are 8 MB, its masks about 1 MB).
MAX_BYTES = 128 << 20
MEMO = BoundedMemo(4096, MAX_BYTES)
#: Bytes of kept results on disk (compressed: the room's 1024^2 areas take 0.3 MB).
MAX_DISK_BYTES = 256 << 20
#: Environment variable: "0" (or "off", "no", "false") keeps results in memory only.
DISK_ENV = "IES_BAKE_GEOMETRY_CACHE"
MAGIC = b"IESBAKE-GEOMETRY-1\n"
_ENABLED = True
_CODE: bytes | None = None
_LOCK = threading.Lock()
#: geometry hex -> {key json: encoded entry}, as on disk, for the last few geometries (a file is
#: read again after it is evicted): a long-lived process baking many scenes holds only these
_BUNDLES_MAX = 8
_BUNDLES: dict[str, dict] = {}
_PENDING: dict[str, dict] = {}      # geometry hex -> entries kept since, written by flush()


def clear() -> None:
    """Forget every result kept in this process (the memory goes back; the disk cache stays)."""
    MEMO.clear()
    with _LOCK:
        _BUNDLES.clear()
        _PENDING.clear()


def set_enabled(flag: bool) -> bool:
    """Keep and reuse results (True, the default) or not, for bakes started from now on in this
    process; turning it off also forgets what was kept in memory. Returns the previous setting."""
    global _ENABLED
    previous, _ENABLED = _ENABLED, bool(flag)
    if not _ENABLED:
        clear()
    return previous


def enabled() -> bool:
    return _ENABLED


def geometry_key(scene) -> bytes:
    """20-byte digest of every instance's positions, normals, lightmap UVs and triangles (dtype,
    shape and bytes), in scene order: equal keys mean the same geometry in the same frame."""
    h = hashlib.blake2b(digest_size=20, person=b"ies_bake-geom-v1")
    instances = list(getattr(scene, "instances", []))
    h.update(len(instances).to_bytes(8, "little"))
    for inst in instances:
        for a in (inst.positions, inst.normals, inst.uvs, inst.triangles):
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.data)
    return h.digest()


def device_label(backend) -> str:
    """What of ``backend``'s device can change a ray's float32 arithmetic (platform, device,
    driver), not how its program was loaded."""
    d = dict(getattr(backend, "description", {}) or {})
    d.pop("program", None)
    return json.dumps(d, sort_keys=True, default=str)


def areas_key(geometry: bytes, index: int, width: int, height: int) -> tuple:
    return ("areas", geometry.hex(), int(index), int(width), int(height))


def inside_key(geometry: bytes, index: int, width: int, height: int, samples: int, rows: tuple[int, int],
               inside_rays: int, device: str) -> tuple:
    return ("inside", geometry.hex(), int(index), int(width), int(height), int(samples), int(rows[0]), int(rows[1]),
            int(inside_rays), str(device))


def load(key: tuple) -> np.ndarray | None:
    """The result kept under ``key`` (read-only), from memory or else from its geometry's file on
    disk; None on a miss."""
    hit = MEMO.get(key)
    if hit is not None:
        return hit
    encoded = _bundle(key[1]).get(json.dumps(key))
    value = _decode(encoded) if encoded is not None else None
    if value is None or not _fits(key, value):   # only a crafted or buggy file could get here
        return None
    return MEMO.put(key, value)


def _fits(key: tuple, value: np.ndarray) -> bool:
    """Whether ``value`` has the dtype and shape ``key``'s result has: a 1-D bool mask for a
    band, (height, width) float64 areas for a map."""
    if key[0] == "inside":
        return value.dtype == np.bool_ and value.ndim == 1
    if key[0] == "areas":
        return value.dtype == np.float64 and value.shape == (int(key[4]), int(key[3]))
    return False


def keep(key: tuple, value: np.ndarray) -> None:
    """Keep ``value`` (bool or float64; made read-only, so pass a copy of an array still in use)
    under ``key``: in memory now, on disk at the bake's :func:`flush`."""
    MEMO.put(key, value)
    if _folder() is not None:
        encoded = _encode(value)              # on the calling thread (the areas' is the helper)
        with _LOCK:
            _PENDING.setdefault(key[1], {})[json.dumps(key)] = encoded


def flush(geometry: bytes | None) -> None:
    """Write what this process kept for ``geometry`` since its file was read, merged with the
    file's entries, as that geometry's one file (one write and one look at the folder per bake,
    whatever the number of instances and bands). Never raises for the disk's sake."""
    if geometry is None:
        return
    g = geometry.hex()
    with _LOCK:
        pending = _PENDING.pop(g, None)
    folder = _folder()
    if not pending or folder is None:
        return
    merged = {**_bundle(g), **pending}
    if sum(len(v) for v in merged.values()) > MAX_DISK_BYTES // 4:
        merged = pending                      # one geometry never fills the cache with old settings
    try:
        write_checked(folder / _file_name(g), MAGIC, _pack(merged))
        _prune(folder)
    except OSError:          # a read-only or full cache folder: the next bake computes it again
        return
    with _LOCK:
        _remember(g, merged)


# -- the disk side ------------------------------------------------------------------------------

def _disk_on() -> bool:
    return os.environ.get(DISK_ENV, "1").strip().lower() not in ("0", "off", "no", "false")


def _code_version() -> bytes:
    """Digest of this ies_bake's version, its source files (``*.py``, ``*.cl``: each one's path,
    size and modification time, as installing or editing any of them changes them; reading their
    ~0.8 MB took 24 ms of every process), numpy's version and embreex's compiled modules: an
    entry written by other code is never read."""
    global _CODE
    if _CODE is None:
        from . import __version__
        from .device.runner import kernel_dir

        h = hashlib.sha256(f"ies_bake geometry cache 1|{__version__}".encode())
        root = Path(__file__).resolve().parent
        files = sorted(root.rglob("*.py")) + sorted(Path(kernel_dir()).glob("*.cl"))
        for f in files:
            try:
                st = f.stat()
                h.update(f"{f}|{st.st_size}|{st.st_mtime_ns}\n".encode())
            except OSError:
                h.update(f"{f}|?\n".encode())
        try:
            # its compiled modules' paths, sizes and times, found without importing it
            # (embreex.__version__ imports ~26 ms of submodules through its lazy __getattr__)
            import importlib.util

            spec = importlib.util.find_spec("embreex")
            folder = Path(spec.origin).resolve().parent if spec is not None and spec.origin else None
            for f in sorted(folder.glob("*.so")) if folder is not None else []:
                st = f.stat()
                h.update(f"{f}|{st.st_size}|{st.st_mtime_ns}\n".encode())
        except (ImportError, OSError, ValueError):
            h.update(b"no embreex")
        # the CPU: Embree picks its instruction set at run time, so a cache folder shared by
        # machines must not mix their answers
        h.update(_cpu_label().encode())
        h.update(np.__version__.encode())
        _CODE = h.digest()
    return _CODE


def _cpu_label() -> str:
    import platform

    label = f"{platform.machine()}|{platform.processor()}"
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            info = f.read(1 << 16)
        for line in info.splitlines():
            if line.startswith(("model name", "flags", "Features")):
                label += "|" + line.split(":", 1)[-1].strip()
            if line.startswith("flags") or line.startswith("Features"):
                break          # the first processor's: every core of a machine has the same
    except OSError:
        pass
    return label


def _folder() -> Path | None:
    if not (_ENABLED and _disk_on()):
        return None
    from .device.program_cache import cache_dir

    base = cache_dir()
    return None if base is None else base / "geometry"


def _file_name(geometry_hex: str) -> str:
    return hashlib.sha256(_code_version() + geometry_hex.encode()).hexdigest() + ".bin"


def _bundle(geometry_hex: str) -> dict:
    """{key: encoded entry} of the geometry's file, read once per process ({} when absent, off,
    damaged or foreign: a damaged file is removed)."""
    with _LOCK:
        hit = _BUNDLES.get(geometry_hex)
    if hit is not None:
        return hit
    folder = _folder()
    if folder is None:
        return {}
    path = folder / _file_name(geometry_hex)
    payload = read_checked(path, MAGIC)
    entries = _unpack(payload) if payload is not None else {}
    if payload is not None and entries is None:
        discard(path)
    entries = entries or {}
    if entries:
        try:
            os.utime(path)           # recently used: the last to be pruned
        except OSError:
            pass
    with _LOCK:
        if geometry_hex not in _BUNDLES:
            _remember(geometry_hex, entries)
        return _BUNDLES[geometry_hex]


def _remember(geometry_hex: str, entries: dict) -> None:
    """Keep ``entries`` as the geometry's file (under _LOCK), the oldest geometry out first."""
    _BUNDLES.pop(geometry_hex, None)
    while len(_BUNDLES) >= _BUNDLES_MAX:
        _BUNDLES.pop(next(iter(_BUNDLES)))
    _BUNDLES[geometry_hex] = entries


def _pack(entries: dict) -> bytes:
    index, body, at = [], [], 0
    for k, v in entries.items():
        index.append([k, at, len(v)])
        body.append(v)
        at += len(v)
    head = json.dumps(index).encode()
    return len(head).to_bytes(8, "little") + head + b"".join(body)


def _unpack(payload: bytes) -> dict | None:
    try:
        n = int.from_bytes(payload[:8], "little")
        index = json.loads(payload[8:8 + n])
        base = 8 + n
        out = {}
        for k, at, size in index:
            if not (isinstance(k, str) and 0 <= int(at) and 0 <= int(size) and base + at + size <= len(payload)):
                return None
            out[k] = payload[base + at:base + at + size]
        return out
    except (ValueError, TypeError, OverflowError, RecursionError, MemoryError):
        return None


def _encode(value: np.ndarray) -> bytes:
    a = np.ascontiguousarray(value)
    if a.dtype == np.bool_:
        body, dtype = np.packbits(a.reshape(-1)).tobytes(), "bool"
    elif a.dtype == np.float64:
        body, dtype = a.astype("<f8", copy=False).tobytes(), "<f8"
    else:
        raise TypeError(f"reuse keeps bool or float64 arrays, not {a.dtype}")
    head = json.dumps({"dtype": dtype, "shape": list(a.shape)}).encode()
    return len(head).to_bytes(4, "little") + head + zlib.compress(body, 1)


def _decode(payload: bytes) -> np.ndarray | None:
    """The array ``_encode`` wrote, or None for anything else."""
    try:
        n = int.from_bytes(payload[:4], "little")
        head = json.loads(payload[4:4 + n])
        shape = tuple(int(x) for x in head["shape"])
        count = int(np.prod(shape, dtype=np.int64))
        if count < 0 or any(x < 0 for x in shape) or count > 1 << 31:
            return None
        # bounded: a bool mask packs 8 to a byte, float64 is 8 bytes a value
        inflate = zlib.decompressobj()
        body = inflate.decompress(payload[4 + n:], 8 * count + 8)
        if not inflate.eof or inflate.unconsumed_tail or inflate.unused_data:
            return None             # truncated (no end of stream and checksum), or more than written
        if head["dtype"] == "bool":
            if len(body) != (count + 7) // 8:
                return None
            return np.unpackbits(np.frombuffer(body, np.uint8), count=count).astype(bool).reshape(shape)
        if head["dtype"] == "<f8" and len(body) == 8 * count:
            return np.frombuffer(body, "<f8").astype(np.float64).reshape(shape)
    except (ValueError, KeyError, TypeError, OverflowError, RecursionError, MemoryError, zlib.error):
        return None         # JSON's Infinity, deep nesting, a huge shape: not an entry this wrote
    return None


def _prune(folder: Path) -> None:
    """Remove the oldest files until the folder holds at most MAX_DISK_BYTES."""
    files = []
    for p in folder.glob("*.bin"):
        try:
            st = p.stat()
        except OSError:
            continue
        files.append((st.st_mtime, st.st_size, p))
    total = sum(size for _, size, _ in files)
    for _, size, p in sorted(files):
        if total <= MAX_DISK_BYTES:
            break
        discard(p)
        total -= size


# The code digest is taken when this module is imported, i.e. when the code that will compute the
# results is loaded: taken at the first lookup, a process that imported ies_bake before its
# sources changed would file its results under the new code's name.
_code_version()

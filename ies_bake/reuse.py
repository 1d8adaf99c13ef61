"""Light-independent results of a bake, kept for re-bakes of the same geometry in this process.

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

Memory: at most :data:`MAX_BYTES` (oldest first out); :func:`clear` drops everything, and
``set_enabled(False)`` turns reuse off for this process (every bake then computes everything, as
the benchmarks' cold figures need).
"""
from __future__ import annotations

import hashlib

import numpy as np

from .memo import BoundedMemo

#: Bytes of kept results (a 1024^2 map's areas are 8 MB, its masks about 1 MB).
MAX_BYTES = 128 << 20
MEMO = BoundedMemo(4096, MAX_BYTES)
_ENABLED = True


def clear() -> None:
    """Forget every kept result (the memory goes back; later bakes compute them again)."""
    MEMO.clear()


def set_enabled(flag: bool) -> bool:
    """Keep and reuse results (True, the default) or not, for bakes started from now on in this
    process; turning it off also forgets what was kept. Returns the previous setting."""
    global _ENABLED
    previous, _ENABLED = _ENABLED, bool(flag)
    if not _ENABLED:
        MEMO.clear()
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


def areas_key(geometry: bytes, index: int, width: int, height: int) -> tuple:
    return ("areas", geometry, int(index), int(width), int(height))


def inside_key(geometry: bytes, index: int, width: int, height: int, samples: int, rows: tuple[int, int],
               inside_rays: int, device: str) -> tuple:
    return ("inside", geometry, int(index), int(width), int(height), int(samples), int(rows[0]), int(rows[1]),
            int(inside_rays), str(device))

"""Lightmap UV generation with xatlas, cached by mesh content.

All primitives of one mesh are charted into one shared atlas (one lightmap per instance covers the
whole mesh). xatlas splits vertices along chart seams: ``vmapping[k]`` is the source vertex of new
vertex ``k``, so every other attribute is remapped as ``attr[vmapping]``; face count, face order
and corner order are preserved (``positions[vmapping[triangles]] == positions[input triangles]``).

xatlas takes about 15 s per 100k triangles, so results are cached:

- in process, keyed by the content hash below;
- on disk as ``<key>.npz`` in ``$IES_BAKE_CACHE`` if set, else the platform cache folder
  (``$XDG_CACHE_HOME/ies_bake/uv`` or ``~/.cache/ies_bake/uv`` on Linux, ``~/Library/Caches/ies_bake/uv``
  on macOS, ``%LOCALAPPDATA%\\ies_bake\\Cache\\uv`` on Windows). The key is a SHA-256 of a format tag,
  the xatlas options and each primitive's float32 positions and uint32 triangles. A cache file that
  fails validation (shapes, index ranges, the positions identity above) is ignored and rewritten;
  an unwritable cache folder only costs the regeneration next time.
"""
from __future__ import annotations

from dataclasses import dataclass
import hashlib
import io
import os
from pathlib import Path
import sys
from typing import Sequence

import numpy as np

from ..memo import BoundedMemo

_FORMAT = b"ies_bake-uvgen-v1"
#: Charted primitives by :func:`cache_key`; scenes loaded on several threads share it.
_MEMO = BoundedMemo(64)

#: Seconds xatlas may run for one mesh (about 15 s per 100k triangles); $IES_BAKE_XATLAS_TIMEOUT overrides.
XATLAS_TIMEOUT = float(os.environ.get("IES_BAKE_XATLAS_TIMEOUT") or 900.0)
#: Largest |coordinate| (mesh-local metres) handed to xatlas; 1000 km is beyond any baked scene.
MAX_EXTENT = 1e6


class UVGenerationError(RuntimeError):
    """xatlas cannot chart a mesh (bad geometry, an xatlas failure or its time bound)."""


#: Pack options: atlas resolution (texels) and chart padding (texels of that resolution).
DEFAULT_RESOLUTION = 1024
DEFAULT_PADDING = 4


@dataclass(frozen=True)
class ChartedPrimitive:
    """One primitive's share of a generated atlas.

    vmapping : (k,) uint32, source vertex index of each new vertex
    triangles : (m, 3) uint32, into the new vertices; same faces, order and winding as the input
    uvs : (k, 2) float32 in [0, 1], glTF convention ((0, 0) = image top-left)
    """

    vmapping: np.ndarray
    triangles: np.ndarray
    uvs: np.ndarray


def default_cache_dir() -> Path:
    """``$IES_BAKE_CACHE`` or the platform's per-user cache folder for ies_bake UVs."""
    env = os.environ.get("IES_BAKE_CACHE")
    if env:
        return Path(env)
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local") / "ies_bake" / "Cache"
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Caches" / "ies_bake"
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ies_bake"
    return base / "uv"


def cache_key(primitives: Sequence[tuple[np.ndarray, np.ndarray]], resolution: int, padding: int) -> str:
    """SHA-256 hex of the mesh content (positions + triangles bytes) and the options."""
    import xatlas

    h = hashlib.sha256(_FORMAT)
    h.update(f"|xatlas={getattr(xatlas, '__version__', '?')}|res={resolution}|pad={padding}|n={len(primitives)}".encode())
    for pos, tri in primitives:
        p = np.ascontiguousarray(pos, dtype="<f4")
        t = np.ascontiguousarray(tri, dtype="<u4")
        h.update(np.array([p.shape[0], t.shape[0]], dtype="<u8").tobytes())
        h.update(p.tobytes())
        h.update(t.tobytes())
    return h.hexdigest()


def _valid(parts: list[ChartedPrimitive], primitives) -> bool:
    if len(parts) != len(primitives):
        return False
    for part, (pos, tri) in zip(parts, primitives):
        vm, t, uv = part.vmapping, part.triangles, part.uvs
        if (vm.ndim != 1 or t.shape != np.shape(tri) or uv.shape != (vm.shape[0], 2)
                or not np.all(np.isfinite(uv))):
            return False
        if vm.size and int(vm.max()) >= len(pos):
            return False
        if t.size and int(t.max()) >= vm.shape[0]:
            return False
        if not np.array_equal(np.asarray(pos)[vm[t]], np.asarray(pos)[np.asarray(tri)]):
            return False
    return True


def _load(path: Path, primitives) -> list[ChartedPrimitive] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            n = int(z["count"])
            parts = [ChartedPrimitive(z[f"vmapping{i}"].astype(np.uint32), z[f"triangles{i}"].astype(np.uint32),
                                      z[f"uvs{i}"].astype(np.float32)) for i in range(n)]
    except (OSError, KeyError, ValueError, EOFError):
        return None
    return parts if _valid(parts, primitives) else None


def _store(path: Path, parts: list[ChartedPrimitive]) -> None:
    from .. import atomic

    arrays = {"count": np.array(len(parts))}
    for i, p in enumerate(parts):
        arrays[f"vmapping{i}"], arrays[f"triangles{i}"], arrays[f"uvs{i}"] = p.vmapping, p.triangles, p.uvs
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    try:
        atomic.write_bytes(path, buf.getvalue())
    except OSError:
        pass  # a read-only cache only costs the regeneration next time


def _xatlas_here(primitives, resolution: int, padding: int) -> list[ChartedPrimitive]:
    """xatlas in this process (no time bound); see :func:`_run_xatlas`."""
    import xatlas

    atlas = xatlas.Atlas()
    for pos, tri in primitives:
        atlas.add_mesh(np.ascontiguousarray(pos, np.float32), np.ascontiguousarray(tri, np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = int(resolution)
    pack.padding = int(padding)
    pack.bilinear = True
    atlas.generate(xatlas.ChartOptions(), pack)
    if atlas.atlas_count != 1:
        raise RuntimeError(f"xatlas produced {atlas.atlas_count} atlases; ies_bake needs one per mesh")
    out = []
    for i in range(len(primitives)):
        vm, tri, uv = atlas[i]
        out.append(ChartedPrimitive(np.asarray(vm, np.uint32), np.asarray(tri, np.uint32).reshape(-1, 3),
                                    np.asarray(uv, np.float32).reshape(-1, 2)))
    return out


def _pack_arrays(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def child_main() -> None:
    """The xatlas child process (``python -c "...child_main()"``): reads the primitives and options
    as an .npz on stdin, writes the charted primitives as an .npz on stdout (exit 0), or the
    reason on stderr (exit 1)."""
    try:
        with np.load(io.BytesIO(sys.stdin.buffer.read()), allow_pickle=False) as z:
            n = int(z["count"])
            prims = [(z[f"pos{i}"], z[f"tri{i}"]) for i in range(n)]
            resolution, padding = int(z["resolution"]), int(z["padding"])
        parts = _xatlas_here(prims, resolution, padding)
    except Exception as e:  # reported to the parent, which raises UVGenerationError
        sys.stderr.write(f"{type(e).__name__}: {e}")
        sys.exit(1)
    out = {"count": np.array(len(parts))}
    for i, p in enumerate(parts):
        out[f"vmapping{i}"], out[f"triangles{i}"], out[f"uvs{i}"] = p.vmapping, p.triangles, p.uvs
    sys.stdout.buffer.write(_pack_arrays(out))


#: Runs of the xatlas child per mesh when it dies by a signal. xatlas charts on its own worker
#: threads, and on 2-core machines a run occasionally crashes (SIGSEGV) on input that charts fine
#: the next time (seen in CI on a 12-triangle box; upstream reports the same on 2-vCPU runners).
#: Its output does not depend on thread timing, so a rerun gives the same atlas.
XATLAS_ATTEMPTS = 3


def _child_command() -> list[str]:
    return [sys.executable, "-c", "from ies_bake.scene.uvgen import child_main; child_main()"]


def _signal_name(code: int) -> str:
    import signal

    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def _run_xatlas(primitives, resolution: int, padding: int, timeout: float | None = None) -> list[ChartedPrimitive]:
    """xatlas in a child interpreter that is killed after ``timeout`` seconds (default
    :data:`XATLAS_TIMEOUT`): on some inputs xatlas fails an internal assertion and then loops
    forever while its memory grows, which no thread of this process could stop. A plain
    subprocess (not multiprocessing), so the caller's ``__main__`` is never re-imported. A child
    killed by a signal is run again, :data:`XATLAS_ATTEMPTS` times in all."""
    timeout = XATLAS_TIMEOUT if timeout is None else float(timeout)
    payload = {"count": np.array(len(primitives)), "resolution": np.array(resolution), "padding": np.array(padding)}
    for i, (pos, tri) in enumerate(primitives):
        payload[f"pos{i}"], payload[f"tri{i}"] = pos, tri
    data = _pack_arrays(payload)
    for attempt in range(1, XATLAS_ATTEMPTS + 1):
        code, out, err = _run_child(data, timeout)
        if code >= 0 or attempt == XATLAS_ATTEMPTS:
            break
    if code != 0:
        reason = err.decode("utf-8", "replace").strip().splitlines()
        if code < 0:
            raise UVGenerationError(f"the xatlas process was killed by {_signal_name(code)} "
                                    f"in each of {XATLAS_ATTEMPTS} runs")
        raise UVGenerationError(reason[-1] if reason else f"the xatlas process ended with exit status {code}")
    with np.load(io.BytesIO(out), allow_pickle=False) as z:
        return [ChartedPrimitive(z[f"vmapping{i}"].astype(np.uint32), z[f"triangles{i}"].astype(np.uint32),
                                 z[f"uvs{i}"].astype(np.float32)) for i in range(int(z["count"]))]


def _run_child(data: bytes, timeout: float) -> tuple[int, bytes, bytes]:
    """One xatlas child: (exit status, negative for a signal; stdout; stderr)."""
    import subprocess

    with subprocess.Popen(_child_command(), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE) as proc:
        try:
            out, err = proc.communicate(data, timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise UVGenerationError(f"xatlas did not finish within {timeout:g} s (set IES_BAKE_XATLAS_TIMEOUT "
                                    "to allow longer)") from None
        except BaseException:  # Ctrl-C: never leave the child spinning
            proc.kill()
            raise
    return proc.returncode, out, err


def check_geometry(primitives) -> None:
    """UVGenerationError unless the positions are finite, within :data:`MAX_EXTENT` metres of the
    origin, and some triangle has an area (xatlas asserts, then spins, on such input)."""
    area = 0.0
    for k, (pos, tri) in enumerate(primitives):
        p = np.asarray(pos, np.float64)
        if not np.isfinite(p).all():
            raise UVGenerationError(f"primitive {k} has non-finite positions")
        if p.size and float(np.abs(p).max()) > MAX_EXTENT:
            raise UVGenerationError(f"primitive {k} reaches {float(np.abs(p).max()):g} m from the mesh origin, "
                                    f"beyond the {MAX_EXTENT:g} m xatlas is given")
        if tri.size:
            a, b, c = (p[tri[:, i]] for i in range(3))
            area += float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
    if not area > 0.0:
        raise UVGenerationError("every triangle has zero area; there is nothing to chart")


def generate_lightmap_uvs(primitives: Sequence[tuple[np.ndarray, np.ndarray]], *,
                          resolution: int = DEFAULT_RESOLUTION, padding: int = DEFAULT_PADDING,
                          cache_dir: str | os.PathLike | None = None, use_cache: bool = True) -> list[ChartedPrimitive]:
    """Chart the primitives of one mesh into one atlas.

    primitives : sequence of (positions (n, 3) float32 metres, mesh-local; triangles (m, 3) uint32)
    Returns one :class:`ChartedPrimitive` per input primitive. ``cache_dir`` defaults to
    :func:`default_cache_dir`; ``use_cache=False`` bypasses both the memo and the disk cache.
    Raises :class:`UVGenerationError` (a RuntimeError) for geometry xatlas cannot chart (see
    :func:`check_geometry`), when xatlas fails, or when it runs past :data:`XATLAS_TIMEOUT`.
    """
    prims = [(np.ascontiguousarray(p, np.float32).reshape(-1, 3), np.ascontiguousarray(t, np.uint32).reshape(-1, 3))
             for p, t in primitives]
    check_geometry(prims)
    if not use_cache:
        return _run_xatlas(prims, resolution, padding)
    key = cache_key(prims, resolution, padding)
    hit = _MEMO.get(key)
    if hit is not None:
        return hit
    path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    file = path / f"{key}.npz"
    parts = _load(file, prims) if file.is_file() else None
    if parts is None:
        parts = _run_xatlas(prims, resolution, padding)
        _store(file, parts)
    return _MEMO.put(key, parts)


def clear_memo() -> None:
    """Forget the in-process results (tests use it to exercise the disk cache)."""
    _MEMO.clear()

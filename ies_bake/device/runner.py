"""OpenCL plumbing: device choice, program build from ``kernels/*.cl``, launches with timing events.

Nothing here knows about lighting. ``irradiance.py`` maps scene records to buffers and calls the
kernels through a :class:`Runner`.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
import threading
import time

import numpy as np

from ..errors import BakeError
from ..visibility import POSITION_ERROR, TRACER_ERROR
from . import program_cache

#: Kernel sources, joined in this order into one program.
KERNEL_FILES = ("irradiance.cl", "bounce.cl")

#: Every launch uses this work-group size (global sizes are padded to a multiple). PoCL compiles one
#: specialisation per distinct local size, so a fixed size keeps the cold build to one compile.
LOCAL_SIZE = 256

#: clBuildProgram options (also part of the program cache key).
#: Build options: the work-group size and the ray-offset error constants (visibility.py) the
#: kernels share with their numpy twins.
BUILD_OPTIONS = [f"-DLOCAL_SIZE={LOCAL_SIZE}", f"-DPOSITION_ERROR={POSITION_ERROR!r}f",
                 f"-DTRACER_ERROR={TRACER_ERROR!r}f", "-cl-mad-enable", "-cl-no-signed-zeros"]


def kernel_dir() -> Path:
    """The folder holding the ``.cl`` files: ``kernels/`` of a source checkout, else the installed
    ``ies_bake.kernels`` package data."""
    checkout = Path(__file__).resolve().parents[2] / "kernels"     # <repo>/ies_bake/device/runner.py
    if (checkout / KERNEL_FILES[0]).is_file():
        return checkout
    return Path(str(resources.files("ies_bake.kernels")))


def kernel_source() -> str:
    folder = kernel_dir()
    return "\n".join((folder / name).read_text(encoding="utf-8") for name in KERNEL_FILES)


def _cl():
    from ..preflight import ensure_pocl_cache

    ensure_pocl_cache()  # before PoCL loads: an unwritable cache means no device, a tiny ulimit -f an abort
    try:
        import pyopencl as cl
    except ImportError as exc:  # optional piece: fail late and loudly with the original error
        raise BakeError(None, "--device", f"pyopencl is not importable ({exc}); use --device numpy") from exc
    return cl


def list_devices() -> list[str]:
    """``"P:D platform / device (type, OpenCL C version)"`` for every OpenCL device found."""
    cl = _cl()
    out = []
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        return out
    for pi, plat in enumerate(platforms):
        for di, dev in enumerate(plat.get_devices()):
            kind = cl.device_type.to_string(dev.type)
            out.append(f"{pi}:{di} {plat.name} / {dev.name} ({kind}, {dev.opencl_c_version})")
    return out


def select_device(spec: str = "auto"):
    """Pick an OpenCL device.

    spec : "auto" -> the first CPU device of a PoCL platform, else the first device of any platform;
           "P" or "P:D" -> platform P (index or case-insensitive name substring), device D likewise.
    """
    cl = _cl()
    try:
        platforms = cl.get_platforms()
    except cl.Error as exc:
        raise BakeError(None, "--device", f"no OpenCL platform found ({exc})") from None
    if not platforms:
        raise BakeError(None, "--device", "no OpenCL platform found")

    def pick(items, key, what):
        if key == "":
            return items[0]
        if key.isdigit():
            idx = int(key)
            if idx < len(items):
                return items[idx]
            raise BakeError(None, "--device", f"{what} index {idx} out of range (have {len(items)})")
        for it in items:
            if key.lower() in it.name.lower():
                return it
        names = ", ".join(it.name for it in items)
        raise BakeError(None, "--device", f"no {what} matches {key!r} (have: {names})")

    if spec in ("auto", ""):
        for plat in platforms:
            if "portable" in plat.name.lower():
                devs = plat.get_devices(device_type=cl.device_type.CPU) or plat.get_devices()
                if devs:
                    return devs[0]
        for plat in platforms:
            devs = plat.get_devices()
            if devs:
                return devs[0]
        raise BakeError(None, "--device", "no OpenCL device found")
    pkey, _, dkey = spec.partition(":")
    plat = pick(platforms, pkey.strip(), "OpenCL platform")
    devices = plat.get_devices()
    if not devices:
        raise BakeError(None, "--device", f"platform {plat.name!r} has no devices")
    return pick(devices, dkey.strip(), "OpenCL device")


@dataclass
class KernelTimes:
    """Accumulated device time per kernel from profiling events, seconds, plus build time."""

    build_seconds: float = 0.0
    kernel_seconds: dict = field(default_factory=dict)
    launches: dict = field(default_factory=dict)

    def add(self, name: str, seconds: float) -> None:
        self.kernel_seconds[name] = self.kernel_seconds.get(name, 0.0) + seconds
        self.launches[name] = self.launches.get(name, 0) + 1


class Runner:
    """One OpenCL context + in-order profiling queue + the built program."""

    def __init__(self, device_spec: str = "auto"):
        cl = _cl()
        self.cl = cl
        self.device = select_device(device_spec)
        self.context = cl.Context([self.device])
        self.queue = cl.CommandQueue(
            self.context, properties=cl.command_queue_properties.PROFILING_ENABLE
        )
        self.times = KernelTimes()
        self._scratch: dict[str, object] = {}
        self._host: dict[str, np.ndarray] = {}
        self._host_bufs: dict[int, tuple] = {}
        t0 = time.perf_counter()
        source = kernel_source()
        self.program_key = program_cache.program_key(self.device, source, BUILD_OPTIONS)
        try:
            # "binary cache" when a program built earlier for this device, driver and source was
            # kept (program_cache.prebuild), else "source"
            self.program, self.program_origin = program_cache.build_program(
                cl, self.context, self.device, source, BUILD_OPTIONS)
        except cl.RuntimeError as exc:  # a build failure is a bug in kernels/, say so loudly
            raise RuntimeError(f"OpenCL build of {kernel_dir()} failed:\n{exc}") from exc
        self.kernels = {k.function_name: k for k in self.program.all_kernels()}
        self.times.build_seconds = time.perf_counter() - t0
        self.reused = False          # True when pooled_runner hands it to a later bake

    @property
    def description(self) -> dict:
        d = self.device
        return {
            "platform": d.platform.name,
            "platform_version": d.platform.version,
            "device": d.name,
            "device_version": d.version,
            "driver": d.driver_version,
            "opencl_c": d.opencl_c_version,
            "compute_units": d.max_compute_units,
            "program": self.program_origin,
        }

    # -- buffers -------------------------------------------------------------------------------
    def to_device(self, array: np.ndarray):
        mf = self.cl.mem_flags
        array = np.ascontiguousarray(array)
        if array.nbytes == 0:
            array = np.zeros(1, dtype=array.dtype)
        return self.cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=array)

    def empty(self, nbytes: int):
        return self.cl.Buffer(self.context, self.cl.mem_flags.READ_WRITE, size=max(int(nbytes), 4))

    def read(self, buf, out: np.ndarray) -> np.ndarray:
        self.cl.enqueue_copy(self.queue, out, buf)
        return out

    def scratch(self, name: str, nbytes: int):
        """A device buffer of at least ``nbytes`` kept for reuse under ``name``: fresh buffers cost
        page faults on first touch, which for per-tile outputs was a third of the kernel time."""
        buf = self._scratch.get(name)
        if buf is None or buf.size < nbytes:
            size = max(int(nbytes * 1.25), 4)
            buf = self.cl.Buffer(self.context, self.cl.mem_flags.READ_WRITE, size=size)
            self._scratch[name] = buf
        return buf

    def host_array(self, name: str, size: int, dtype) -> np.ndarray:
        """A 1-D host array of at least ``size`` elements kept under ``name`` for the runner's life
        (so across the bakes of a pooled runner): fresh multi-megabyte arrays cost a page fault
        per 4 KiB on first touch. Grows by 25 % when too small; contents are undefined."""
        arr = self._host.get(name)
        if arr is None or arr.size < size or arr.dtype != np.dtype(dtype):
            if arr is not None:
                self._host_bufs.pop(id(arr), None)
            arr = self._host[name] = np.empty(max(int(size * 1.25), 1), dtype)
        return arr

    def host_buffer(self, array: np.ndarray):
        """A device buffer over ``array``'s memory (CL_MEM_USE_HOST_PTR: no copy on a CPU device).
        Cached for the runner's own :meth:`host_array` arrays; a caller's array gets a fresh one
        (a pooled runner must not keep callers' arrays alive)."""
        hit = self._host_bufs.get(id(array))
        if hit is not None and hit[0] is array:
            return hit[1]
        cl = self.cl
        buf = cl.Buffer(self.context, cl.mem_flags.READ_WRITE | cl.mem_flags.USE_HOST_PTR, hostbuf=array)
        if any(a is array for a in self._host.values()):
            self._host_bufs[id(array)] = (array, buf)
        return buf

    def upload(self, name: str, array: np.ndarray):
        """Copy ``array`` into the scratch buffer ``name``; returns the buffer."""
        array = np.ascontiguousarray(array)
        buf = self.scratch(name, array.nbytes)
        if array.nbytes:
            self.cl.enqueue_copy(self.queue, buf, array)
        return buf

    # -- launches ------------------------------------------------------------------------------
    def launch(self, name: str, n_items: int, *args, rows: int = 1) -> None:
        """Run kernel ``name`` over ``n_items`` work-items (padded to LOCAL_SIZE; kernels guard),
        times ``rows`` in a second dimension when rows > 1."""
        if n_items <= 0 or rows <= 0:
            return
        knl = self.kernels[name]
        gsize = -(-n_items // LOCAL_SIZE) * LOCAL_SIZE
        if rows > 1:
            evt = knl(self.queue, (gsize, rows), (LOCAL_SIZE, 1), *args)
        else:
            evt = knl(self.queue, (gsize,), (LOCAL_SIZE,), *args)
        evt.wait()
        self.times.add(name, (evt.profile.end - evt.profile.start) * 1e-9)


#: Idle runners per device selector, kept for the process's later bakes (see pooled_runner).
_POOL: dict[str, list] = {}
_POOL_LOCK = threading.Lock()
#: Idle runners kept per device selector. Each holds a context, a program and its host arrays
#: (tens of MB after a big bake), so the pool keeps only as many as concurrent bakes usually need.
POOL_LIMIT = 2


@contextmanager
def pooled_runner(device_spec: str = "auto"):
    """A :class:`Runner` for ``device_spec``, held exclusively until the block exits and then
    kept for the next bake in this process: creating the context and building the program costs
    0.05-0.1 s (from PoCL's binary cache), which an editor or engine that re-bakes in one process
    pays once. Concurrent bakes each get their own runner. Its timers restart at zero
    (build_seconds stays 0 when the program was already built).

    A runner whose block raised is discarded, never pooled: its queue or mapped buffers may be in
    any state. At most :data:`POOL_LIMIT` idle runners are kept per selector (the others are
    dropped); :func:`release_pooled_runners` empties the pool."""
    with _POOL_LOCK:
        idle = _POOL.setdefault(device_spec, [])
        runner = idle.pop() if idle else None
    if runner is None:
        runner = Runner(device_spec)
    else:
        runner.times = KernelTimes()
        runner.reused = True
    yield runner                         # an exception propagates here and skips the pooling
    with _POOL_LOCK:
        idle = _POOL.setdefault(device_spec, [])
        if len(idle) < POOL_LIMIT:
            idle.append(runner)


def release_pooled_runners() -> int:
    """Drop every idle pooled runner (their contexts, programs and buffers are freed when the
    last reference goes). Returns how many were dropped. Runners in use are not affected."""
    with _POOL_LOCK:
        n = sum(len(v) for v in _POOL.values())
        _POOL.clear()
    return n

"""Built OpenCL programs kept on disk, so that a fresh process never compiles the kernels twice.

A cold build of ``kernels/*.cl`` on PoCL (empty PoCL cache) costs about a second: ``clBuildProgram``
plus the machine code PoCL generates for each kernel at its first launch. PoCL keeps its own cache,
but that one lives wherever ``POCL_CACHE_DIR`` points (``/tmp`` on read-only homes, see
:func:`ies_bake.device.runner.pocl_env_defaults`), is emptied by tools that clear caches, and is keyed
by PoCL's own rules. This module keeps the program *binary* (``CL_PROGRAM_BINARIES``: for PoCL the
LLVM module and the compiled kernels) under a key of everything that decides the machine code:

    sha256(format, platform name + version, device name + version (PoCL's names the CPU target),
           driver version, vendor id, build options, kernel source)

so another device, driver, option or source edit simply misses, and a hit is loaded with
``clCreateProgramWithBinary`` instead of compiling. The binary is fetched after the kernels have run
(:func:`store_program`), which costs PoCL one more code generation (~0.7-1.3 s on 2 cores), so it is
done once, where a first run is expected to be slow: ``ies-bake demo`` (see :func:`prebuild`), never
inside an ordinary bake.

Files: ``<cache_dir()>/programs/<key>.bin`` = MAGIC, the sha256 of the payload (32 bytes), the
payload. The checksum is checked before the driver sees a byte; a file that fails it, or that the
driver refuses (another device, a corrupt payload), is deleted and the program is built from
source. Files are written to a temporary name and renamed. The cache is a convenience: any
``OSError`` (unwritable or missing folder, full disk) means "no cache", with a debug log note,
never a failed bake.
"""
from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

from ..checked_file import discard, read_checked, write_checked

log = logging.getLogger(__name__)

#: Environment variable naming the cache folder; set but empty disables the cache.
CACHE_ENV = "IES_BAKE_CACHE_DIR"
#: Bump when the file layout or the key changes meaning.
FORMAT = 1
MAGIC = b"IESBAKE-CLPROG-1\n"


def cache_dir() -> Path | None:
    """The cache folder: ``$IES_BAKE_CACHE_DIR`` (None when set to ""), else
    ``$XDG_CACHE_HOME/ies_bake``, else ``~/.cache/ies_bake``. Not created here."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return Path(env) if env.strip() else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ies_bake"


def program_key(device, source: str, options) -> str:
    """Hex sha256 over everything that decides the program's machine code (see module docstring).
    ``device`` is a pyopencl Device; ``options`` the build options, in order."""
    plat = device.platform
    parts = [f"ies_bake program cache {FORMAT}", plat.name, plat.version, device.name, device.version,
             device.driver_version, str(device.vendor_id), "\x1f".join(options), source]
    return hashlib.sha256("\x1e".join(parts).encode("utf-8")).hexdigest()


def entry_path(key: str) -> Path | None:
    """Where the program with ``key`` is (or would be) kept; None when the cache is disabled."""
    folder = cache_dir()
    return None if folder is None else folder / "programs" / f"{key}.bin"


def load_binary(key: str) -> bytes | None:
    """The cached binary for ``key`` whose checksum holds, else None (a damaged file is removed)."""
    path = entry_path(key)
    if path is None:
        return None
    existed = path.exists()
    payload = read_checked(path, MAGIC)
    if payload is None and existed:
        log.debug("ies_bake program cache: %s is damaged or unreadable; building from source", path)
    return payload


def store_binary(key: str, binary: bytes) -> Path | None:
    """Keep ``binary`` under ``key`` (atomically); returns its path, or None when the cache is
    disabled or cannot be written (logged at debug level, never raised)."""
    path = entry_path(key)
    if path is None or not binary:
        return None
    try:
        write_checked(path, MAGIC, binary)
    except OSError as exc:
        log.debug("ies_bake program cache: cannot write %s (%s); continuing without it", path, exc)
        return None
    return path


def build_program(cl, context, device, source: str, options: list[str]):
    """``(program, origin)``: the program for ``device`` from the cache when a valid entry exists
    (origin "binary cache"), else compiled from ``source`` (origin "source"). A cached binary the
    driver refuses is removed, then the source is built; a source build failure propagates."""
    key = program_key(device, source, options)
    binary = load_binary(key)
    if binary is not None:
        try:
            program = cl.Program(context, [device], [binary]).build(options=options)
            return program, "binary cache"
        except (cl.Error, ValueError, TypeError) as exc:   # another device's or a corrupt payload
            log.debug("ies_bake program cache: driver refused %s (%s); building from source",
                      entry_path(key), exc)
            path = entry_path(key)
            if path is not None:
                discard(path)
    return cl.Program(context, source).build(options=options), "source"


def store_program(runner) -> Path | None:
    """Keep ``runner``'s built program in the cache unless an entry for it exists already; returns
    the entry's path (None: cache disabled or unwritable). Fetching CL_PROGRAM_BINARIES makes PoCL
    generate code for every kernel (about a second cold), so call it where that is expected."""
    key = runner.program_key
    path = entry_path(key)
    if path is None:
        return None
    if load_binary(key) is not None:
        return path
    try:
        binaries = runner.program.get_info(runner.cl.program_info.BINARIES)
    except runner.cl.Error as exc:
        log.debug("ies_bake program cache: the driver gives no program binary (%s)", exc)
        return None
    return store_binary(key, binaries[0] if binaries else b"")


def prebuild(device_spec: str = "auto") -> Path | None:
    """Build (or load) the program for ``device_spec`` in this process's runner pool and keep its
    binary in the cache, so the next process starts warm even with an empty PoCL cache. Returns
    the cache entry (None: cache disabled or unwritable)."""
    from .runner import pooled_runner

    with pooled_runner(device_spec) as runner:
        # store_program returns an entry that exists in the cache now (a pooled runner may have
        # been loaded from another cache folder earlier in the process)
        return store_program(runner)

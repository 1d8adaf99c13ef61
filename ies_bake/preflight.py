"""Environment checks made before a bake starts, so a fault that would surface after minutes of work
(or abort the process from inside LLVM) is one clean error naming the folder first.

- :func:`check_output_folder`: the output folder can be created and written (a probe file is
  written, flushed to disk and removed). A read-only or full file system, or a path below a regular
  file, fails here rather than after the bake.
- :func:`ensure_pocl_cache`: PoCL's kernel cache folder (``$POCL_CACHE_DIR``, else
  ``$XDG_CACHE_HOME/pocl/kcache`` or ``~/.cache/pocl/kcache``) is writable; if it is not, a private
  folder in the system temporary folder is used instead (PoCL finds no device at all with an
  unwritable cache). The file-size limit (``ulimit -f``) leaves room for the kernel build, whose
  LLVM back end aborts the whole process (exit 134) when a write fails.
"""
from __future__ import annotations

import os
from pathlib import Path
import tempfile

from .errors import BakeError
from .guards import MIB

#: The smallest file-size limit (``ulimit -f``) the OpenCL kernel build is allowed to run under:
#: PoCL writes the program's bitcode and the compiled kernels (a few MiB) into its cache.
KERNEL_BUILD_FILE_BYTES = 64 * MIB


def _probe(folder: Path) -> None:
    """Create ``folder`` and write, fsync and remove a small file in it (OSError on failure)."""
    folder.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=".ies_bake-probe.", dir=folder)
    try:
        os.write(fd, b"ies_bake")
        os.fsync(fd)
    finally:
        os.close(fd)
        os.unlink(name)


def check_output_folder(out) -> None:
    """BakeError(out) unless ``out`` can be an output folder (:func:`ies_bake.outputs.folder.check_target`:
    not a file, not someone else's folder) and files can be written where its staging folder goes
    (beside it, in its parent, created if needed)."""
    from .outputs.folder import check_target

    target = check_target(out)
    try:
        _probe(target.parent)
    except OSError as e:
        raise BakeError(str(out), None, f"cannot write to the output folder: {e.strerror or e}") from None


def file_size_limit() -> int | None:
    """The soft ``RLIMIT_FSIZE`` in bytes (``ulimit -f``), or None when unlimited or unknown."""
    try:
        import resource
    except ImportError:  # not POSIX
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    return None if soft == resource.RLIM_INFINITY or soft < 0 else int(soft)


def pocl_cache_dir() -> Path:
    """The folder PoCL keeps compiled kernels in (its own default when POCL_CACHE_DIR is unset)."""
    env = os.environ.get("POCL_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pocl" / "kcache"


def ensure_pocl_cache() -> Path:
    """Make sure PoCL can write its kernel cache before it is first loaded; returns the folder used.

    Falls back to ``<tmp>/ies_bake-pocl-<uid>`` (and sets POCL_CACHE_DIR) when the usual folder is
    not writable; BakeError naming the folder when neither is, or when ``ulimit -f`` is below
    :data:`KERNEL_BUILD_FILE_BYTES`."""
    folder = pocl_cache_dir()
    try:
        _probe(folder)
    except OSError as first:
        uid = os.getuid() if hasattr(os, "getuid") else "user"
        fallback = Path(tempfile.gettempdir()) / f"ies_bake-pocl-{uid}"
        try:
            _probe(fallback)
        except OSError:
            raise BakeError(str(folder), None, f"PoCL's kernel cache folder is not writable "
                                               f"({first.strerror or first}) and neither is {fallback}; set "
                                               "POCL_CACHE_DIR to a writable folder or use --device numpy") from None
        os.environ["POCL_CACHE_DIR"] = str(fallback)
        folder = fallback
    limit = file_size_limit()
    if limit is not None and limit < KERNEL_BUILD_FILE_BYTES:
        raise BakeError(str(folder), None, f"the file size limit (ulimit -f) is {limit // 1024} KiB, below the "
                                           f"{KERNEL_BUILD_FILE_BYTES // MIB} MiB the OpenCL kernel build may write "
                                           "here (LLVM would abort); raise the limit or use --device numpy")
    return folder

"""Atomic file output: every file ies_bake writes goes to a temporary name in the target folder, is
flushed to disk (fsync) and renamed into place, so an interrupted run never leaves a half-written
file under a final name and never damages the file it replaces.

This is the one writer: EXR, PNG, glTF, IES and cache files all go through :func:`replacing` or
:func:`write_bytes`. The temporary file is created with mode 0666 and the process umask applies,
as for any ``open(path, "w")`` (``tempfile.mkstemp`` would give 0600 and keep it after the
rename). Whole output folders are made atomic one level up, by :mod:`ies_bake.outputs.folder`.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path


def _create(folder: Path, name: str) -> Path:
    """Create a new empty file ``.<name>.<random>.tmp`` in ``folder`` (mode 0666 & ~umask)."""
    while True:
        tmp = folder / f".{name}.{os.urandom(4).hex()}.tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp


def fsync_path(path, *, directory: bool = False) -> None:
    """fsync a file, or a folder (its entries: renames and creations), by path. Folders cannot be
    opened for syncing on Windows; there this is a no-op for them."""
    if directory and os.name == "nt":
        return
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_BINARY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def replacing(path):
    """Yield a temporary path beside ``path`` for a writer that opens files by name (OpenEXR);
    on a clean exit it is fsynced and replaces ``path``, on an exception it is deleted and
    ``path`` is left as it was. The folder is created if needed."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = _create(folder, path.name)
    except OSError as e:    # an unwritable folder: name the file asked for, not the temporary one
        raise OSError(e.errno, e.strerror or str(e), str(path)) from None
    try:
        yield tmp
        fsync_path(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError) and not isinstance(e, FileNotFoundError):
            # A full disk (ENOSPC), a file-size limit (EFBIG) or a read-only file system: name the
            # file the user asked for, not the temporary one.
            raise OSError(e.errno, e.strerror or str(e), str(path)) from None
        raise


def write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    with replacing(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)


def write_text(path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))

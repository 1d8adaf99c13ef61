"""Atomic file output: every file ies_bake writes goes to a temporary name in the target folder and
is renamed into place, so an interrupted run never leaves a half-written file under a final name
and never damages the file it replaces."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def replacing(path):
    """Yield a temporary path beside ``path``; on a clean exit it replaces ``path``, on an
    exception it is deleted and ``path`` is left as it was. The folder is created if needed."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        yield Path(tmp)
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
            f.flush()
            os.fsync(f.fileno())


def write_text(path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))

"""Cache files that prove their own integrity: MAGIC, the sha256 of the payload (32 bytes), the
payload. The kernel-program cache (device.program_cache) and the geometry-pass cache (reuse) keep
their entries this way: a file that fails the check is removed and read as a miss, and writing is
atomic (a temporary name, then a rename), so a reader never sees half a file."""
from __future__ import annotations

import hashlib
from pathlib import Path

from . import atomic


def discard(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass


def read_checked(path: Path, magic: bytes) -> bytes | None:
    """The payload of ``path`` when its magic and checksum hold; None when absent or unreadable,
    and None (the file removed) when damaged."""
    try:
        data = path.read_bytes()
    except OSError:        # absent (the usual miss) or unreadable
        return None
    head = len(magic)
    payload = data[head + 32:]
    if data[:head] != magic or not payload or hashlib.sha256(payload).digest() != data[head:head + 32]:
        discard(path)
        return None
    return payload


def write_checked(path: Path, magic: bytes, payload: bytes) -> None:
    """Write ``payload`` to ``path`` atomically with its magic and checksum (OSError propagates)."""
    atomic.write_bytes(path, magic + hashlib.sha256(payload).digest() + bytes(payload))

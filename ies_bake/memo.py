"""A bounded, thread-safe, in-process memo: the one pattern behind every result ies_bake keeps
for a later call in the same process (profile grids, generated UVs, a re-bake's geometry pass).

Entries are evicted oldest first, by count and, where a byte bound is given, by the size of the
numpy arrays they hold. Arrays stored are made read-only: a hit hands the same array to every
caller, so no caller may write to it (a caller that needs to write takes a copy).
"""
from __future__ import annotations

import threading
from typing import Any, Hashable

import numpy as np


def _arrays(value, depth: int = 3) -> list[np.ndarray]:
    """The numpy arrays ``value`` holds: itself, or those of the items of a tuple or list and of
    the fields of a dataclass-like object (its ``__dict__``), ``depth`` levels down (a list of
    ChartedPrimitive objects is two)."""
    if isinstance(value, np.ndarray):
        return [value]
    if depth <= 0:
        return []
    if isinstance(value, (tuple, list)):
        items = list(value)
    else:
        items = list(getattr(value, "__dict__", {}).values())
    return [a for v in items for a in _arrays(v, depth - 1)]


class BoundedMemo:
    """Key -> value, at most ``max_entries`` entries and (if given) ``max_bytes`` bytes of the
    numpy arrays they hold. A value larger than ``max_bytes`` on its own is not kept."""

    def __init__(self, max_entries: int, max_bytes: int | None = None):
        if max_entries < 1:
            raise ValueError(f"max_entries must be >= 1, got {max_entries}")
        self.max_entries = int(max_entries)
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        self._items: dict[Hashable, tuple[Any, int]] = {}
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, key: Hashable, default=None):
        with self._lock:
            hit = self._items.get(key)
        return default if hit is None else hit[0]

    def put(self, key: Hashable, value) -> Any:
        """Keep ``value`` under ``key`` (its arrays made read-only) and return it."""
        arrays = _arrays(value)
        for a in arrays:
            a.flags.writeable = False
        size = sum(a.nbytes for a in arrays)
        if self.max_bytes is not None and size > self.max_bytes:
            return value
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self._bytes -= old[1]
            while self._items and (len(self._items) >= self.max_entries or (
                    self.max_bytes is not None and self._bytes + size > self.max_bytes)):
                self._bytes -= self._items.pop(next(iter(self._items)))[1]
            self._items[key] = (value, size)
            self._bytes += size
        return value

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._items

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays held now."""
        with self._lock:
            return self._bytes

"""One progress bar for a whole run: the CLI makes a tqdm bar and hands it to each stage, which
turns it to its own phase (load, bake in texels, write in files) with :func:`phase`."""
from __future__ import annotations

import sys


def wants_bar(enabled: bool | None) -> bool:
    """Whether a bar shows: ``enabled``, or when None, only when stderr is a terminal."""
    if enabled is None:
        return sys.stderr is not None and sys.stderr.isatty()
    return bool(enabled)


def make_bar(enabled: bool | None = None):
    """A tqdm bar on stderr when :func:`wants_bar`, else None (and tqdm is not imported: its
    ~20 ms of imports buy nothing in a pipe or a CI log)."""
    if not wants_bar(enabled):
        return None
    from tqdm import tqdm

    return tqdm(total=1, unit="step", unit_scale=True, desc="loading", leave=False)


def phase(bar, desc: str, total: int, unit: str) -> None:
    """Show ``desc`` with a fresh count of ``total`` ``unit`` on ``bar`` (None: nothing)."""
    if bar is None:
        return
    bar.reset(total=max(int(total), 1))
    bar.unit = unit
    bar.set_description(desc, refresh=True)

"""One progress bar for a whole run: the CLI makes a tqdm bar and hands it to each stage, which
turns it to its own phase (load, bake in texels, write in files) with :func:`phase`."""
from __future__ import annotations


def make_bar(enabled: bool | None = None):
    """A tqdm bar on stderr (None = only when stderr is a terminal), or None without tqdm."""
    try:
        from tqdm import tqdm
    except ImportError:  # progress is a nicety; nothing depends on it
        return None
    return tqdm(total=1, unit="step", unit_scale=True, desc="loading", leave=False,
                disable=(None if enabled is None else not enabled))


def phase(bar, desc: str, total: int, unit: str) -> None:
    """Show ``desc`` with a fresh count of ``total`` ``unit`` on ``bar`` (None: nothing)."""
    if bar is None:
        return
    bar.reset(total=max(int(total), 1))
    bar.unit = unit
    bar.set_description(desc, refresh=True)

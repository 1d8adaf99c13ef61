"""Shared fixtures. ``shared_dir`` is ../shared beside the checkout (present on the team's machines
and in CI); tests that need it skip with a clear reason elsewhere, e.g. on a user's fresh clone."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _find_shared() -> Path | None:
    env = os.environ.get("IES_BAKE_SHARED")
    cands = [Path(env)] if env else []
    cands += [REPO.parent / "shared", REPO / "shared"]
    for c in cands:
        if (c / "ies" / "SOURCES.tsv").is_file():
            return c
    return None


SHARED = _find_shared()


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if SHARED is None:
        pytest.skip("../shared (team sample IES files) is not present on this machine")
    return SHARED


@pytest.fixture(scope="session")
def shared_ies_files(shared_dir) -> list[Path]:
    files = sorted(p for p in (shared_dir / "ies").iterdir() if p.suffix.lower() == ".ies")
    assert files, "no .ies files in ../shared/ies"
    return files


@pytest.fixture(scope="session", autouse=True)
def private_program_cache(tmp_path_factory) -> Path:
    """Built kernel binaries (ies_bake.device.program_cache) go to a folder of this test session,
    never the user's cache; child processes inherit it through the environment."""
    old = os.environ.get("IES_BAKE_CACHE_DIR")
    folder = tmp_path_factory.mktemp("ies_bake_cache")
    os.environ["IES_BAKE_CACHE_DIR"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("IES_BAKE_CACHE_DIR", None)
    else:
        os.environ["IES_BAKE_CACHE_DIR"] = old


@pytest.fixture(autouse=True)
def cold_bakes(request, monkeypatch):
    """Every bake computes its whole geometry pass, in this process and in the CLI processes a
    test starts: the tests compare the work bakes do (rays, counters) from bake to bake, which
    re-bakes of the same geometry would skip (ies_bake.reuse). Tests marked ``reuse``
    (tests/test_reuse.py) have it on, the disk cache in the session's private cache folder."""
    from ies_bake import reuse

    on = request.node.get_closest_marker("reuse") is not None
    monkeypatch.setenv(reuse.DISK_ENV, "1" if on else "0")
    previous = reuse.set_enabled(on)
    yield
    reuse.set_enabled(previous)
    reuse.clear()

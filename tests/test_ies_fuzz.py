"""Property test: mutated IES files either parse to finite, non-negative profiles or raise
IESParseError -- never another exception, never unbounded time or memory.

Mutations (deleting, duplicating, swapping and replacing tokens and lines) are applied to the
shared sample files, and always also to synthetic files written with write_ies, so the test never
silently does nothing on a machine without ../shared.
"""
from __future__ import annotations

import functools
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ies_bake.errors import IESParseError
from ies_bake.photometry import read_ies
from test_ies_support import random_directions, synthetic_files

MEMORY_LIMIT = 64 * 2**20  # bytes traced per parse + evaluation; the largest sample needs ~3 MB
DIRECTIONS = random_directions(200, seed=31)
ODD_TOKENS = ["0", "-1", "1", "2", "3", "90", "180", "360", "-90", "1e9", "999999999", "2.5", "nan",
              "inf", "1e999", "12a.5", "-0", "TILT=INCLUDE", "TILT=NONE", "[MORE] x", ",", "", "\x00"]


@functools.lru_cache(maxsize=1)
def _synthetic_corpus() -> tuple[bytes, ...]:
    with tempfile.TemporaryDirectory() as tmp:
        return tuple(p.read_bytes() for p in synthetic_files(Path(tmp)))


@st.composite
def mutated(draw, corpus):
    data = draw(st.sampled_from(corpus))
    lines = data.decode("latin-1").split("\n")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["del_line", "dup_line", "swap_lines", "del_token", "dup_token",
                                   "swap_tokens", "replace_token", "truncate"]))
        n = len(lines)
        if n == 0:
            break
        i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        if op == "del_line":
            del lines[i]
        elif op == "dup_line":
            lines.insert(i, lines[i])
        elif op == "swap_lines":
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "truncate":
            lines = lines[: i + 1]
            lines[-1] = lines[-1][: draw(st.integers(0, len(lines[-1])))]
        else:
            ti, tj = lines[i].split(), lines[j].split()
            if not ti:
                continue
            a = draw(st.integers(0, len(ti) - 1))
            if op == "del_token":
                del ti[a]
            elif op == "dup_token":
                ti.insert(a, ti[a])
            elif op == "replace_token":
                ti[a] = draw(st.sampled_from(ODD_TOKENS))
            else:  # swap a token of line i with one of line j
                if not tj or i == j:
                    continue
                b = draw(st.integers(0, len(tj) - 1))
                ti[a], tj[b] = tj[b], ti[a]
                lines[j] = " ".join(tj)
            lines[i] = " ".join(ti)
    return "\n".join(lines).encode("latin-1")


def _check(data: bytes) -> None:
    tracemalloc.start()
    try:
        try:
            p = read_ies(data, name="fuzz.ies")
        except IESParseError as e:
            assert e.path == "fuzz.ies" and e.reason
            assert e.line is None or 1 <= e.line <= data.count(b"\n") + data.count(b"\r") + 1
            return
        for arr in (p.vertical_angles, p.horizontal_angles, p.candela):
            assert np.isfinite(arr).all()
        assert (p.candela >= 0).all() and np.isfinite(p.scale) and p.scale >= 0
        i = p.intensity(DIRECTIONS)
        assert np.isfinite(i).all() and (i >= 0).all()
        flux = p.total_flux()
        assert np.isfinite(flux) and flux >= 0
        g = p.to_grid(8)
        assert np.isfinite(g.values).all() and (g.values >= 0).all()
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < MEMORY_LIMIT, f"{peak / 2**20:.1f} MiB traced"


FUZZ = settings(deadline=2000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@settings(FUZZ, max_examples=60)
@given(data=st.data())
def test_fuzz_synthetic_files(data):
    _check(data.draw(mutated(_synthetic_corpus())))


def test_synthetic_corpus_is_valid():
    corpus = _synthetic_corpus()
    assert len(corpus) == 10
    profiles = [read_ies(b) for b in corpus]
    assert {p.photometric_type for p in profiles} == {"A", "B", "C"}
    assert {p.version for p in profiles} == {"LM-63-2002", "LM-63-2019"}
    assert any(p.tilt == "INCLUDE" for p in profiles)


@settings(FUZZ, max_examples=150)
@given(data=st.data())
def test_fuzz_shared_files(shared_ies_files, data):
    corpus = _shared_corpus(tuple(shared_ies_files))
    _check(data.draw(mutated(corpus)))


@functools.lru_cache(maxsize=1)
def _shared_corpus(paths) -> tuple[bytes, ...]:
    return tuple(Path(p).read_bytes() for p in paths)

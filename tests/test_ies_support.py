"""Helpers shared by the tests/test_ies_* files (no tests here).

Independent of ies_bake's own geometry: the sphere quadrature below builds directions from
(z, azimuth) directly, so it can check total_flux() and the grid against intensity().
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ies_bake.photometry import IESProfile, make_profile


def sphere_quadrature(n_z: int = 800, n_phi: int = 1600):
    """Equal-area midpoint rule on the unit sphere: (directions (n, 3), weights (n,) steradian).

    dOmega = dz dphi exactly (Archimedes), so each (z, phi) cell has area (2/n_z)(2 pi/n_phi).
    """
    z = -1.0 + (np.arange(n_z) + 0.5) * (2.0 / n_z)
    phi = (np.arange(n_phi) + 0.5) * (2.0 * np.pi / n_phi)
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1.0 - zz * zz)
    d = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    w = np.full(d.shape[0], (2.0 / n_z) * (2.0 * np.pi / n_phi))
    return d, w


def random_directions(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def sources_rows(shared_dir: Path) -> dict[str, dict[str, str]]:
    """SOURCES.tsv as {filename: {column: value}}."""
    lines = (shared_dir / "ies" / "SOURCES.tsv").read_text().splitlines()
    head = lines[0].split("\t")
    return {row.split("\t")[0]: dict(zip(head, row.split("\t"))) for row in lines[1:] if row.strip()}


def note_number(notes: str, key: str) -> float | None:
    """A 'key=value' number from the SOURCES.tsv notes column."""
    m = re.search(re.escape(key) + r"=\s*([-+0-9.eE]+)", notes)
    return float(m.group(1)) if m else None


def oracle_flux(notes: str) -> float | None:
    m = re.search(r"integrated flux x mult = ([0-9.]+) lm", notes)
    return float(m.group(1)) if m else None


def random_angles(rng, lo: float, hi: float, n: int) -> np.ndarray:
    """n strictly increasing angles from lo to hi (both included), irregular steps."""
    steps = rng.uniform(0.3, 1.0, size=n - 1)
    return lo + (hi - lo) * np.concatenate([[0.0], np.cumsum(steps) / steps.sum()])


# (type, vertical range, horizontal range or None for a single angle)
SYMMETRY_CASES = [
    ("C", (0.0, 180.0), None),
    ("C", (0.0, 90.0), (0.0, 90.0)),
    ("C", (0.0, 180.0), (0.0, 180.0)),
    ("C", (90.0, 180.0), (90.0, 270.0)),
    ("C", (0.0, 180.0), (0.0, 360.0)),
    ("B", (-90.0, 90.0), (0.0, 90.0)),
    ("B", (-90.0, 90.0), (-90.0, 90.0)),
    ("B", (0.0, 90.0), (-90.0, 90.0)),
    ("A", (-90.0, 90.0), (0.0, 90.0)),
    ("A", (0.0, 90.0), (-90.0, 90.0)),
]


def random_profile(rng, ptype, vrange, hrange, nv=None, nh=None, multiplier=1.0) -> IESProfile:
    nv = nv or int(rng.integers(5, 30))
    nh = 1 if hrange is None else (nh or int(rng.integers(3, 20)))
    v = random_angles(rng, *vrange, nv)
    h = np.array([0.0]) if hrange is None else random_angles(rng, *hrange, nh)
    c = rng.uniform(0.0, 1000.0, size=(nh, nv))
    if ptype == "C" and hrange == (0.0, 360.0):
        c[-1] = c[0]  # the 360 plane repeats the 0 plane
    return make_profile(v, h, c, photometric_type=ptype, candela_multiplier=multiplier)


def synthetic_files(tmp_dir: Path) -> list[Path]:
    """Small valid files of every type/symmetry, TILT=INCLUDE and 2019, written with write_ies."""
    from ies_bake.photometry import TiltData, write_ies

    rng = np.random.default_rng(1234)
    out = []
    for k, (ptype, vr, hr) in enumerate(SYMMETRY_CASES):
        p = random_profile(rng, ptype, vr, hr, nv=9, nh=5)
        p.keywords = [("TEST", f"synthetic {k}"), ("MANUFAC", "ies_bake tests\nsecond line")]
        if k == 1:
            p.tilt = "INCLUDE"
            p.tilt_data = TiltData(1, np.array([0.0, 45.0, 90.0]), np.array([1.0, 0.9, 0.8]))
        path = tmp_dir / f"synthetic_{k}.ies"
        write_ies(p, path, version="LM-63-2019" if k % 3 == 2 else "LM-63-2002")
        out.append(path)
    return out

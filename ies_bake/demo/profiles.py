"""The demo's luminaires: analytic photometric distributions written as LM-63 files by ``write_ies``.

The files in ``ies_bake/data/profiles/`` are exactly what :func:`write_demo_profiles` produces (a test
regenerates them and compares bytes), so they are ours to redistribute (see the README there).
Each distribution is chosen to exercise one photometric case the baker must get right, and each is
physically consistent: the nadir and zenith are one direction each, so every horizontal
dependence fades out there (a factor sin V), and the stated lumens per lamp are the table's own
integral (relative photometry, one lamp, 100 % efficiency), so ``photometry.sanity`` finds nothing.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _tidy(cd):
    """Candela rounded to 0.01 cd, so the files stay readable (the profile is what is written)."""
    return np.round(np.asarray(cd, np.float64), 2)


def _rated(v, h, cd, ptype, keywords):
    """The profile with its lumens per lamp set to its own integral (0.1 lm), so stated = emitted."""
    from ..photometry import make_profile

    flux = make_profile(v, h, cd, photometric_type=ptype).total_flux()
    return make_profile(v, h, cd, photometric_type=ptype, keywords=keywords, lumens_per_lamp=round(flux, 1))


def downlight_round():
    """Type C, rotationally symmetric (one horizontal angle): I = I0 cos^6 V below the horizon.
    Flux of cos^n over the lower hemisphere is 2 pi I0 / (n + 1); 900 lm."""

    v = np.arange(0.0, 180.0 + 1e-9, 2.5)
    n = 6
    i0 = 900.0 * (n + 1) / (2 * np.pi)
    cd = np.where(v < 90.0, i0 * np.cos(np.radians(np.minimum(v, 90.0))) ** n, 0.0)
    return _rated(v, [0.0], _tidy(cd[None, :]), "C", [
        ("TEST", "ies_bake demo: analytic"), ("MANUFAC", "ies_bake"),
        ("LUMINAIRE", "round downlight, cos^6, 900 lm"), ("LAMPCAT", "LED")])


def pendant_bilateral():
    """Type C, bilateral about the 0-180 plane (H 0..180): I = I0 cos^2 V (1 + 0.5 sin V cos H), V < 90.
    Throws more light along H0 (+Y in the light frame) than H180."""

    v = np.arange(0.0, 90.0 + 1e-9, 5.0)
    h = np.arange(0.0, 180.0 + 1e-9, 15.0)
    i0 = 350.0
    sv = np.sin(np.radians(v))[None, :]
    cd = i0 * np.cos(np.radians(v))[None, :] ** 2 * (1.0 + 0.5 * sv * np.cos(np.radians(h))[:, None])
    return _rated(v, h, _tidy(cd), "C", [
        ("TEST", "ies_bake demo: analytic"), ("MANUFAC", "ies_bake"),
        ("LUMINAIRE", "linear pendant, bilateral 0-180"), ("LAMPCAT", "LED")])


def wallwasher_asymmetric():
    """Type C, no symmetry (H 0..360): a lobe at V ~ 55 deg thrown towards H90 (-X in the light
    frame) with a small symmetric base, so the wall it faces is washed brighter than the room:
    I = I0 lobe(V) (0.12 + 0.88 (w aim(H) + (1 - w) / 4)), aim = max(0, cos(H - 90))^2 (whose mean
    over H is 1/4) and w = min(1, V / 30 deg): the aim fades out towards the nadir, so the nadir
    value is the same from every H while the lobe itself (V ~ 55) keeps its full aim."""

    v = np.arange(0.0, 180.0 + 1e-9, 5.0)
    h = np.arange(0.0, 360.0 + 1e-9, 10.0)
    i0 = 1400.0
    lobe = np.exp(-(((v - 55.0) / 20.0) ** 2)) * (v < 90.0)
    aim = np.maximum(0.0, np.cos(np.radians(h - 90.0))) ** 2
    w = np.minimum(1.0, v / 30.0)[None, :]
    cd = i0 * lobe[None, :] * (0.12 + 0.88 * (w * aim[:, None] + (1.0 - w) / 4.0))
    return _rated(v, h, _tidy(cd), "C", [
        ("TEST", "ies_bake demo: analytic"), ("MANUFAC", "ies_bake"),
        ("LUMINAIRE", "asymmetric wall-washer, lobe towards H90"), ("LAMPCAT", "LED")])


def sconce_90_270():
    """Type C as LM-63-1995 allowed: H 90..270, bilateral about the 90-270 plane. Up and down light,
    brighter towards H90 than H270: I = I0 (cos^2 V down, 0.6 cos^2 V up) (1 + 0.5 sin V sin H)."""

    v = np.arange(0.0, 180.0 + 1e-9, 5.0)
    h = np.arange(90.0, 270.0 + 1e-9, 15.0)
    i0 = 260.0
    c = np.cos(np.radians(v))
    vert = np.where(v <= 90.0, c**2, 0.6 * c**2)
    sv = np.sin(np.radians(v))[None, :]
    cd = i0 * vert[None, :] * (1.0 + 0.5 * sv * np.sin(np.radians(h))[:, None])
    return _rated(v, h, _tidy(cd), "C", [
        ("TEST", "ies_bake demo: analytic"), ("MANUFAC", "ies_bake"),
        ("LUMINAIRE", "up/down wall sconce, LM-63-1995 90-270"), ("LAMPCAT", "LED")])


def flood_type_b():
    """Type B, laterally symmetric (H 0..90 mirrored), V -90..90: an elliptical flood beam,
    I = I0 exp(-(H/22)^2 - (V/14)^2)."""

    h = np.arange(0.0, 90.0 + 1e-9, 5.0)
    v = np.arange(-90.0, 90.0 + 1e-9, 5.0)
    i0 = 4200.0
    cd = i0 * np.exp(-((h[:, None] / 22.0) ** 2) - (v[None, :] / 14.0) ** 2)
    return _rated(v, h, _tidy(cd), "B", [
        ("TEST", "ies_bake demo: analytic"), ("MANUFAC", "ies_bake"),
        ("LUMINAIRE", "Type B flood, 44 x 28 deg"), ("LAMPCAT", "LED")])


def downlight_quadrant():
    """Type C, quadrant symmetric (H 0..90): a square-ish beam, I = I0 cos^4 V (1 + 0.35 sin^2 V cos 4H)."""

    v = np.arange(0.0, 90.0 + 1e-9, 5.0)
    h = np.arange(0.0, 90.0 + 1e-9, 10.0)
    i0 = 600.0
    s2 = np.sin(np.radians(v))[None, :] ** 2
    cd = i0 * np.cos(np.radians(v))[None, :] ** 4 * (1.0 + 0.35 * s2 * np.cos(np.radians(4 * h))[:, None])
    return _rated(v, h, _tidy(cd), "C", [
        ("TEST", "ies_bake demo: analytic"), ("MANUFAC", "ies_bake"),
        ("LUMINAIRE", "square downlight, quadrant symmetric"), ("LAMPCAT", "LED")])


#: file name -> (builder, LM-63 version written)
DEMO_PROFILES = {
    "downlight_round.ies": (downlight_round, "LM-63-2002"),
    "pendant_bilateral.ies": (pendant_bilateral, "LM-63-2002"),
    "wallwasher_asymmetric.ies": (wallwasher_asymmetric, "LM-63-2019"),
    "sconce_90_270.ies": (sconce_90_270, "LM-63-1995"),
    "flood_type_b.ies": (flood_type_b, "LM-63-2002"),
    "downlight_quadrant.ies": (downlight_quadrant, "LM-63-2002"),
}


def profile_dir() -> Path:
    from importlib import resources

    return Path(str(resources.files("ies_bake.data.profiles")))


def write_demo_profiles(folder) -> list[Path]:
    """(Re)write every demo profile into ``folder``; returns the paths."""
    from ..photometry import write_ies

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, (build, version) in DEMO_PROFILES.items():
        path = folder / name
        write_ies(build(), path, version=version)
        out.append(path)
    return out


if __name__ == "__main__":  # maintainer: python -m ies_bake.demo.profiles
    for p in write_demo_profiles(profile_dir()):
        print(p)

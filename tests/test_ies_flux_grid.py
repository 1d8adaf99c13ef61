"""total_flux() (exact integral of the interpolant) and the octahedral ProfileGrid.

Tolerances, with their reasons:
  FLUX_ORACLE_TOL   0.5 % (2 % below 10 vertical angles): SOURCES.tsv lumens are rounded to 0.1 lm and
                    computed with the same linear-in-angle rule, so only rounding separates them.
  QUADRATURE_TOL    1e-3: an equal-area 1000 x 2000 midpoint rule on piecewise-bilinear data with
                    beam cut-offs is good to ~1.5e-4 (measured); 1e-3 leaves margin, and any wrong
                    weight (sin vs cos, a missing mirror half) is off by > 1 %.
  GRID_*            R = 256: the octahedral map has kinks (|u|+|v| = 1, u = 0, v = 0, the square's
                    edge), so bilinear lookups are second order away from them and first order on
                    them: measured max 2.7e-3 x peak, 8e-5 x peak two cells away, mean 2e-5.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from ies_bake.photometry import ProfileGrid, direction_from_octahedral, isotropic_profile, light_from_photometric, make_profile, octahedral_from_direction, read_ies
from thread_helpers import run_on_threads
from test_ies_support import (
    SYMMETRY_CASES,
    oracle_flux,
    random_directions,
    random_profile,
    sources_rows,
    sphere_quadrature,
)

FLUX_ORACLE_TOL, FLUX_ORACLE_TOL_COARSE = 5e-3, 2e-2
QUADRATURE_TOL = 1e-3
GRID_SMOOTH_MAX, GRID_SMOOTH_OFF_FOLD, GRID_SMOOTH_MEAN = 5e-3, 3e-4, 1e-4
GRID_FILE_MEAN, GRID_FILE_FLUX = 2e-3, 5e-3


@pytest.fixture(scope="module")
def quadrature():
    return sphere_quadrature(1000, 2000)


# ----------------------------------------------------------------------------------------------
# Flux
# ----------------------------------------------------------------------------------------------
def test_flux_of_every_shared_file(shared_dir, shared_ies_files, quadrature):
    rows = sources_rows(shared_dir)
    d, w = quadrature
    checked_oracle = checked_quadrature = 0
    for path in shared_ies_files:
        p = read_ies(path)
        flux = p.total_flux()
        ref = oracle_flux(rows[path.name]["notes"])
        if ref is not None:
            # the oracle's "x mult" includes the candela multiplier only; these files' ballast
            # factors are 1, so it equals our scale
            assert p.ballast_factor == 1.0 and p.ballast_lamp_factor == 1.0
            tol = FLUX_ORACLE_TOL_COARSE if p.vertical_angles.size < 10 else FLUX_ORACLE_TOL
            assert flux == pytest.approx(ref, rel=tol), path.name
            checked_oracle += 1
        else:  # no oracle (the Type B flood): an independent quadrature of intensity()
            brute = float((p.intensity(d) * w).sum())
            assert flux == pytest.approx(brute, rel=QUADRATURE_TOL), path.name
            checked_quadrature += 1
    assert checked_oracle >= 15 and checked_quadrature >= 1


@pytest.mark.parametrize("case", SYMMETRY_CASES, ids=[f"{c[0]} V{c[1]} H{c[2]}" for c in SYMMETRY_CASES])
def test_flux_matches_brute_force_quadrature(case, quadrature):
    d, w = quadrature
    rng = np.random.default_rng(99 + SYMMETRY_CASES.index(case))
    for _ in range(2):
        p = random_profile(rng, *case, multiplier=float(rng.uniform(0.5, 2.0)))
        brute = float((p.intensity(d) * w).sum())
        assert p.total_flux() == pytest.approx(brute, rel=QUADRATURE_TOL), case


def test_flux_closed_forms():
    four_pi = 4.0 * math.pi
    assert isotropic_profile(123.0).total_flux() == pytest.approx(four_pi * 123.0, rel=1e-12)
    # a constant over the whole (H, V) domain of each type covers the sphere once
    b_full = make_profile([-180, 0, 180], [-90, 90], np.full((2, 3), 5.0), photometric_type="B")
    a_full = make_profile([-90, 90], [-180, 0, 180], np.full((3, 2), 5.0), photometric_type="A")
    assert b_full.total_flux() == pytest.approx(four_pi * 5.0, rel=1e-12)
    assert a_full.total_flux() == pytest.approx(four_pi * 5.0, rel=1e-12)
    # the standard -90..90 x -90..90 A/B layouts cover the front hemisphere; lateral halves mirror
    for ptype in ("A", "B"):
        half = make_profile([-90, 90], [0, 90], np.full((2, 2), 5.0), photometric_type=ptype)
        assert half.total_flux() == pytest.approx(2 * math.pi * 5.0, rel=1e-12)
    c_down = make_profile([0, 90], [0], [[7.0, 7.0]])
    assert c_down.total_flux() == pytest.approx(2 * math.pi * 7.0, rel=1e-12)


@pytest.mark.parametrize("ptype, vr, hr", [("C", (0, 90), None), ("B", (-90, 90), (-90, 90)),
                                           ("A", (-90, 90), (-90, 90))])
def test_lambertian_flux_is_pi_i0(ptype, vr, hr):
    """I = I0 cos(angle to nadir) = I0 (-z) emits pi I0 lumens, whatever the type."""
    v = np.arange(vr[0], vr[1] + 0.25, 0.5)
    h = np.array([0.0]) if hr is None else np.arange(hr[0], hr[1] + 0.25, 0.5)
    vv, hh = np.meshgrid(v, h)
    z = light_from_photometric(vv.ravel(), hh.ravel(), ptype)[:, 2]
    p = make_profile(v, h, np.clip(-800.0 * z, 0, None).reshape(vv.shape), photometric_type=ptype)
    assert p.total_flux() == pytest.approx(math.pi * 800.0, rel=2e-5)


def test_flux_scales_and_unfolding_agree(shared_ies_files):
    quad = read_ies(next(p for p in shared_ies_files if "ies__1.IES" in p.name))
    assert quad.symmetry == "quadrant"
    # the same light written out by hand over 0..360
    h = quad.horizontal_angles
    h_full = np.concatenate([h, 180 - h[-2::-1], 180 + h[1:], 360 - h[-2::-1]])
    c = quad.candela
    c_full = np.vstack([c, c[-2::-1], c[1:], c[-2::-1]])
    full = make_profile(quad.vertical_angles, h_full, c_full, candela_multiplier=quad.candela_multiplier)
    assert full.total_flux() == pytest.approx(quad.total_flux(), rel=1e-12)
    d = random_directions(5000, seed=21)
    assert np.allclose(full.intensity(d), quad.intensity(d), rtol=1e-12, atol=1e-9)
    base = quad.total_flux()
    quad.ballast_factor = 0.5
    assert quad.total_flux() == pytest.approx(0.5 * base, rel=1e-14)
    quad.version = "LM-63-2019"
    quad.ballast_lamp_factor = 1.1  # a file generation type: never applied
    assert quad.total_flux() == pytest.approx(0.5 * base, rel=1e-14)
    quad.version = "LM-63-1995"  # a ballast-lamp factor: applied
    assert quad.total_flux() == pytest.approx(0.55 * base, rel=1e-14)


def test_flux_does_not_depend_on_the_call():
    # total_flux integrates the unfolded table in closed form: the same number every call, and
    # the same for a copy (no state carried between calls)
    import copy

    p = random_profile(np.random.default_rng(2), "C", (0.0, 180.0), (0.0, 360.0), nv=361, nh=73)
    f = p.total_flux()
    assert all(p.total_flux() == f for _ in range(3)) and copy.deepcopy(p).total_flux() == f


# ----------------------------------------------------------------------------------------------
# The octahedral map and the grid
# ----------------------------------------------------------------------------------------------
def test_octahedral_mapping():
    d = random_directions(20000, seed=12)
    uv = octahedral_from_direction(d)
    assert (np.abs(uv) <= 1.0).all()
    assert np.allclose(direction_from_octahedral(uv), d, atol=1e-14)
    assert np.allclose(octahedral_from_direction([[0, 0, -1.0]]), [[0, 0]])
    for corner in ([1, 1], [-1, 1], [1, -1], [-1, -1]):
        assert np.allclose(direction_from_octahedral(np.array([corner], float)), [[0, 0, 1]], atol=1e-15)
    # centre of the map is nadir; the diamond |u|+|v| = 1 is the horizon
    assert np.allclose(direction_from_octahedral(np.array([[0.5, 0.5], [-0.25, 0.75]]))[:, 2], 0.0)
    lower = d[:, 2] < 0
    assert (np.abs(uv[lower]).sum(axis=1) <= 1 + 1e-15).all()
    assert (np.abs(uv[~lower]).sum(axis=1) >= 1 - 1e-15).all()


def _smooth_profile(ptype):
    """A table sampled from a smooth function of the direction, so the profile is smooth on the sphere."""
    vr, hr = {"C": ((0, 180), (0, 360)), "B": ((-180, 180), (-90, 90)), "A": ((-90, 90), (-180, 180))}[ptype]
    v = np.arange(vr[0], vr[1] + 0.5, 1.0)
    h = np.arange(hr[0], hr[1] + 0.5, 1.0)
    vv, hh = np.meshgrid(v, h)
    x, y, z = light_from_photometric(vv.ravel(), hh.ravel(), ptype).T
    c = 1000.0 * (1.5 + 0.5 * x - 0.3 * y - 0.6 * z + 0.8 * z * x + 0.4 * y * y)
    return make_profile(v, h, c.reshape(vv.shape), photometric_type=ptype)


def _nodes(r):
    nodes = -1.0 + np.arange(r + 1) * (2.0 / r)
    uu, vv = np.meshgrid(nodes, nodes)
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


@pytest.mark.parametrize("resolution", [4, 8, 256])
@pytest.mark.parametrize("ptype", ["C", "B"])
def test_grid_nodes_hold_the_intensity(ptype, resolution):
    p = _smooth_profile(ptype)  # asymmetric and lit in every direction, so every edge node counts
    g = p.to_grid(resolution)
    r = resolution
    assert isinstance(g, ProfileGrid) and g.values.shape == (r + 1, r + 1) and g.values.dtype == np.float32
    dirs = direction_from_octahedral(_nodes(r))
    expected = p.intensity(dirs).astype(np.float32)
    assert np.array_equal(g.values.ravel(), expected)
    # at the nodes the lookup returns the stored value: exact up to the float64 round trip
    # direction -> uv (an ulp of tx times a neighbour), far below float32 resolution
    peak = float(expected.max())
    assert np.allclose(g.lookup(dirs), expected, rtol=2 ** -24, atol=1e-12 * peak)
    # the square's edges are shared by the two sides of the fold: (1, v) and (1, -v) are one
    # direction, so the edge columns and rows are mirror images (no border cells needed)
    assert np.array_equal(g.values[:, -1], g.values[::-1, -1]) and np.array_equal(g.values[0], g.values[0, ::-1])


def test_odd_grid_resolution_is_refused():
    # nodes on the u = 0 and v = 0 lines need an even R (see ProfileGrid)
    with pytest.raises(ValueError, match="even"):
        _smooth_profile("C").to_grid(7)


@pytest.mark.parametrize("n", [1, 5, 20])
def test_grid_is_accurate_on_the_axis_planes(n):
    # a cos^n beam along the light frame's x = 0 / y = 0 planes (the L1 map's kink lines): within
    # 0.3 % of the intensity wherever it is above a tenth of the peak at the default R = 256 (taps
    # at cell centres, straddling the kink, read up to 2 % low there). What is left comes from
    # the table's own 0.5-degree knots, which a grid cell cannot resolve: first order in 1/R.
    v = np.linspace(0, 90, 181)
    p = make_profile(v, [0.0], (np.cos(np.radians(v)) ** n * 1000.0)[None, :])
    t = np.radians(np.linspace(1.0, 80.0, 400))
    dirs = np.concatenate([np.stack([0 * t, np.sin(t), -np.cos(t)], 1), np.stack([np.sin(t), 0 * t, -np.cos(t)], 1)])
    exact = p.intensity(dirs)
    lit = exact > 100.0
    errs = {}
    for r in (256, 1024):
        errs[r] = np.max(np.abs(p.to_grid(r).lookup(dirs)[lit] / exact[lit] - 1.0))
    assert errs[256] < 3e-3, errs
    assert errs[1024] < errs[256] / 3, errs


@pytest.mark.parametrize("ptype", ["C", "B", "A"])
def test_grid_error_on_smooth_profiles(ptype):
    p = _smooth_profile(ptype)
    g = p.to_grid(256)
    d = random_directions(200000, seed=13)
    exact = p.intensity(d)
    err = np.abs(g.lookup(d) - exact) / exact.max()
    uv = octahedral_from_direction(d)
    fold_distance = np.minimum.reduce([np.abs(uv[:, 0]), np.abs(uv[:, 1]), np.abs(np.abs(uv).sum(axis=1) - 1),
                                       1 - np.abs(uv[:, 0]), 1 - np.abs(uv[:, 1])])
    off_fold = fold_distance > 2 * (2.0 / 256)
    assert err.max() < GRID_SMOOTH_MAX
    assert err[off_fold].max() < GRID_SMOOTH_OFF_FOLD
    assert err.mean() < GRID_SMOOTH_MEAN


def test_grid_error_and_flux_on_real_files(shared_ies_files):
    d, w = sphere_quadrature(600, 1200)
    for path in shared_ies_files:
        p = read_ies(path)
        g = p.to_grid(256)
        exact = p.intensity(d)
        looked = g.lookup(d)
        peak = exact.max()
        assert np.abs(looked - exact).mean() < GRID_FILE_MEAN * peak, path.name
        assert float((looked * w).sum()) == pytest.approx(p.total_flux(), rel=GRID_FILE_FLUX), path.name
        assert (looked >= 0).all() and looked.max() <= p.candela.max() * p.scale * (1 + 1e-6)


@pytest.mark.parametrize("ptype", ["C", "B"])
def test_grid_is_continuous_across_folds(ptype):
    p = _smooth_profile(ptype)
    g = p.to_grid(256)
    rng = np.random.default_rng(14)
    eps, n = 1e-7, 5000
    tol = 1e-5 * p.candela.max()
    a = rng.uniform(-1, 1, (n, 2))
    xy = a / np.abs(a).sum(axis=1, keepdims=True)
    t = rng.uniform(-1, 1, n)
    up = rng.uniform(0.01, 1, n)
    pairs = {
        "horizon": (np.c_[xy, np.full(n, eps)], np.c_[xy, np.full(n, -eps)]),
        "square edge u=+-1 (y = 0, z > 0)": (np.c_[t, np.full(n, eps), up], np.c_[t, np.full(n, -eps), up]),
        "square edge v=+-1 (x = 0, z > 0)": (np.c_[np.full(n, eps), t, up], np.c_[np.full(n, -eps), t, up]),
        "axis u = 0 (x = 0, z < 0)": (np.c_[np.full(n, eps), t, -up], np.c_[np.full(n, -eps), t, -up]),
    }
    for name, (dp, dm) in pairs.items():
        assert np.abs(g.lookup(dp) - g.lookup(dm)).max() < tol, name
    # the zenith is the four corners of the map
    zen = np.array([[eps, eps, 1], [-eps, eps, 1], [eps, -eps, 1], [-eps, -eps, 1]])
    assert np.ptp(g.lookup(zen)) < tol and g.lookup(zen)[0] == pytest.approx(p.intensity(zen)[0], rel=5e-3)


def test_to_grid_validates():
    p = _smooth_profile("C")
    with pytest.raises(ValueError):
        p.to_grid(1)
    with pytest.raises(ValueError):
        p.to_grid(64.5)
    with pytest.raises(ValueError):
        ProfileGrid(values=np.zeros((5, 5)), resolution=3)  # float64, wrong dtype


def _node_intensity(p, r):
    return p.intensity(direction_from_octahedral(_nodes(r))).astype(np.float32).reshape(r + 1, r + 1)


def test_grids_are_kept_by_table_content():
    import copy

    p = _smooth_profile("C")
    g = p.to_grid(64)
    assert p.to_grid(64) is g                                  # resampled once
    assert copy.deepcopy(p).to_grid(64) is g                   # the same table in another object
    with pytest.raises(ValueError):
        g.values[0, 0] = 1.0                                   # shared, so read-only
    assert p.to_grid(32) is not g and p.to_grid(32).values.shape == (33, 33)
    # a profile edited in place is resampled: every field the table reads changes the grid
    p.candela = p.candela * 2.0
    g2 = p.to_grid(64)
    assert g2 is not g and np.array_equal(g2.values, _node_intensity(p, 64))
    assert np.array_equal(g2.values, 2.0 * g.values)
    p.candela_multiplier = 0.5
    g3 = p.to_grid(64)
    assert np.array_equal(g3.values, _node_intensity(p, 64)) and np.allclose(g3.values, g.values, rtol=1e-6)
    p.candela[0, 3] += 100.0                                   # one value, in place
    g4 = p.to_grid(64)
    assert g4 is not g3 and np.array_equal(g4.values, _node_intensity(p, 64))
    v = p.vertical_angles.copy()
    v[1:-1] += 0.5
    p.vertical_angles = v
    assert np.array_equal(p.to_grid(64).values, _node_intensity(p, 64))
    b = _smooth_profile("B")
    assert np.array_equal(b.to_grid(64).values, _node_intensity(b, 64))


def test_grid_memo_is_bounded_and_safe_across_threads(monkeypatch):
    from ies_bake.memo import BoundedMemo
    from ies_bake.photometry import profile as profile_module

    monkeypatch.setattr(profile_module, "GRIDS", BoundedMemo(3))
    base = _smooth_profile("C")
    profiles = []
    for k in range(12):
        p = make_profile(base.vertical_angles, base.horizontal_angles, base.candela * (1.0 + k))
        profiles.append(p)

    def work(offset):
        for i in range(40):
            p = profiles[(i + offset) % len(profiles)]
            g = p.to_grid(16)
            assert np.array_equal(g.values, _node_intensity(p, 16))

    run_on_threads(work)
    assert len(profile_module.GRIDS) <= 3

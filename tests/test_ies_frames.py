"""Light frame <-> photometric angles, symmetry unfolding and the bilinear interpolant.

The expected regions below are derived by hand from the binding formulas
  Type C: d(V, H) = (-sin V sin H,  sin V cos H, -cos V)
  Type B: d(H, V) = ( sin H,  cos H sin V, -cos H cos V)
  Type A: d(X, Y) = ( sin X cos Y,  sin Y, -cos X cos Y)
and written as inequalities on (x, y, z), not through the module's own inverse mapping.
"""
from __future__ import annotations


import numpy as np
import pytest

from ies_bake.photometry import light_from_photometric, make_profile, photometric_from_light, read_ies
from test_ies_support import SYMMETRY_CASES, random_directions, random_profile

T20, T70 = np.tan(np.radians(20.0)), np.tan(np.radians(70.0))
S20, S70 = np.sin(np.radians(20.0)), np.sin(np.radians(70.0))


# ----------------------------------------------------------------------------------------------
# The mapping
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ptype, vert, horiz, expected", [
    ("C", 90, 270, (1, 0, 0)), ("C", 0, 0, (0, 0, -1)), ("C", 0, 123, (0, 0, -1)),
    ("C", 90, 0, (0, 1, 0)), ("C", 90, 90, (-1, 0, 0)), ("C", 90, 180, (0, -1, 0)), ("C", 180, 0, (0, 0, 1)),
    ("B", 0, 90, (1, 0, 0)), ("B", 0, 0, (0, 0, -1)), ("B", 90, 0, (0, 1, 0)), ("B", 0, -90, (-1, 0, 0)),
    ("B", 180, 0, (0, 0, 1)),
    ("A", 0, 90, (1, 0, 0)), ("A", 0, 0, (0, 0, -1)), ("A", 90, 0, (0, 1, 0)), ("A", 0, 180, (0, 0, 1)),
])
def test_landmarks(ptype, vert, horiz, expected):
    d = light_from_photometric([vert], [horiz], ptype)[0]
    assert np.allclose(d, expected, atol=1e-15)


@pytest.mark.parametrize("ptype, vr, hr", [("C", (0, 180), (0, 360)), ("B", (-180, 180), (-90, 90)),
                                           ("A", (-90, 90), (-180, 180))])
def test_inverse_mapping_round_trip(ptype, vr, hr):
    rng = np.random.default_rng(11)
    # stay off the poles, where the azimuth is undefined
    v = rng.uniform(vr[0] + 1, vr[1] - 1, 5000)
    h = rng.uniform(hr[0] + 1, hr[1] - 1, 5000)
    d = light_from_photometric(v, h, ptype)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    v2, h2 = photometric_from_light(d, ptype)
    assert np.allclose(v2, v, atol=1e-9) and np.allclose(h2, h, atol=1e-9)
    # directions need not be unit length
    v3, h3 = photometric_from_light(d * 7.0, ptype)
    assert np.allclose(v3, v2, atol=1e-12) and np.allclose(h3, h2, atol=1e-12)


@pytest.mark.parametrize("ptype, vert, horiz, nv, nh", [
    ("C", (0, 180), (0, 360), 90, 270), ("B", (-90, 90), (-90, 90), 0, 90), ("A", (-90, 90), (-90, 90), 0, 90)])
def test_plus_x_target_through_intensity(ptype, vert, horiz, nv, nh):
    """A profile lit only at the draft's +X target angle pair shines only towards +X."""
    v = np.arange(vert[0], vert[1] + 1, 10.0)
    h = np.arange(horiz[0], horiz[1] + 1, 10.0)
    c = np.zeros((h.size, v.size))
    c[np.searchsorted(h, nh), np.searchsorted(v, nv)] = 1000.0
    p = make_profile(v, h, c, photometric_type=ptype)
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    assert p.intensity(axes).tolist() == [1000.0, 0, 0, 0, 0, 0]


# ----------------------------------------------------------------------------------------------
# One-quadrant-only profiles: light must leave exactly through the documented region
# ----------------------------------------------------------------------------------------------
def sector_profile(ptype, v_knots, h_knots, v_on, h_on):
    """1000 cd at knots strictly inside v_on x h_on, 0 elsewhere: positive exactly on the open box."""
    v, h = np.asarray(v_knots, float), np.asarray(h_knots, float)
    on_v = (v > v_on[0]) & (v < v_on[1])
    on_h = (h > h_on[0]) & (h < h_on[1])
    return make_profile(v, h, 1000.0 * np.outer(on_h, on_v), photometric_type=ptype)


def _steps(a, b, step=10.0):
    return np.arange(a, b + step / 2, step)


SECTOR_CASES = {
    # Type C, no symmetry: H (0, 90) is x < 0, y > 0; H (180, 270) is x > 0, y < 0
    "C full H0-90": (("C", _steps(0, 180), _steps(0, 360), (0, 180), (0, 90)),
                     lambda x, y, z: (x < 0) & (y > 0)),
    "C full H180-270 V0-60": (("C", _steps(0, 180), _steps(0, 360), (0, 60), (180, 270)),
                              lambda x, y, z: (x > 0) & (y < 0) & (-z > 0.5)),
    # quadrant: H (20, 70) mirrored into all four quadrants
    "C quadrant": (("C", _steps(0, 90), _steps(0, 90), (0, 90), (20, 70)),
                   lambda x, y, z: (np.abs(x) > T20 * np.abs(y)) & (np.abs(x) < T70 * np.abs(y)) & (z < 0)),
    # bilateral 0..180: mirror x -> -x only
    "C bilateral 0-180 front": (("C", _steps(0, 180), _steps(0, 180), (0, 180), (20, 70)),
                                lambda x, y, z: (y > 0) & (np.abs(x) > T20 * y) & (np.abs(x) < T70 * y)),
    "C bilateral 0-180 back": (("C", _steps(0, 180), _steps(0, 180), (0, 180), (110, 160)),
                               lambda x, y, z: (y < 0) & (np.abs(x) > -T20 * y) & (np.abs(x) < -T70 * y)),
    # 90..270 (LM-63-1995): mirror y -> -y in place, light stays on the x < 0 side (a rotation
    # by -90 deg, as Cycles does, would put it at x > 0)
    "C bilateral 90-270": (("C", _steps(0, 90), _steps(90, 270), (0, 90), (110, 160)),
                           lambda x, y, z: (x < 0) & (np.abs(y) > -T20 * x) & (np.abs(y) < -T70 * x) & (z < 0)),
    "C rotational": (("C", _steps(0, 180), [0.0], (30, 60), (-1, 1)),
                     lambda x, y, z: (-z > np.cos(np.radians(60))) & (-z < np.cos(np.radians(30)))),
    "C uplight 90-180": (("C", _steps(90, 180), [0.0], (80, 190), (-1, 1)), lambda x, y, z: z > 0),
    "C downlight 0-90": (("C", _steps(0, 90), _steps(0, 90), (-10, 100), (-10, 100)), lambda x, y, z: z < 0),
    # Type B: x = sin H, y = cos H sin V, z = -cos H cos V
    "B full quadrant": (("B", _steps(-90, 90), _steps(-90, 90), (0, 90), (0, 90)),
                        lambda x, y, z: (x > 0) & (y > 0) & (z < 0)),
    "B lateral": (("B", _steps(-90, 90), _steps(0, 90), (-90, 0), (20, 70)),
                  lambda x, y, z: (np.abs(x) > S20) & (np.abs(x) < S70) & (y < 0) & (z < 0)),
    "B vertical 0-90": (("B", _steps(0, 90), _steps(-90, 90), (-10, 100), (-100, 100)),
                        lambda x, y, z: (y > 0) & (z < 0)),
    # Type A: x = sin X cos Y, y = sin Y, z = -cos X cos Y
    "A full quadrant": (("A", _steps(-90, 90), _steps(-90, 90), (0, 90), (0, 90)),
                        lambda x, y, z: (x > 0) & (y > 0) & (z < 0)),
    "A lateral": (("A", _steps(-90, 90), _steps(0, 90), (-100, 100), (20, 70)),
                  lambda x, y, z: (np.abs(x) > -T20 * z) & (np.abs(x) < -T70 * z) & (z < 0)),
    "A vertical 0-90": (("A", _steps(0, 90), _steps(-90, 90), (-10, 100), (-100, 100)),
                        lambda x, y, z: (y > 0) & (z < 0)),
}


@pytest.mark.parametrize("case", list(SECTOR_CASES), ids=list(SECTOR_CASES))
def test_light_leaves_through_exactly_the_documented_region(case):
    args, region = SECTOR_CASES[case]
    p = sector_profile(*args)
    d = random_directions(40000, seed=sum(map(ord, case)))
    lit = p.intensity(d) > 0
    expected = region(d[:, 0], d[:, 1], d[:, 2])
    assert expected.mean() > 0.005  # the region is not empty
    mismatch = np.nonzero(lit != expected)[0]
    assert mismatch.size == 0, (case, d[mismatch[:5]])


def test_bilateral_90_270_file_is_mirrored_not_rotated(shared_ies_files):
    path = next(p for p in shared_ies_files if "Isym2" in p.name)
    p = read_ies(path)
    assert p.symmetry == "bilateral_90_270" and p.horizontal_angles.tolist() == list(np.arange(90.0, 271, 15))
    # By hand: the full 0..360 table, I(H) = file(H) on 90..270 and file((180 - H) mod 360) elsewhere
    h_full = np.arange(0.0, 361, 15)
    rows = [p.candela[int(round(((hh if 90 <= hh <= 270 else (180 - hh) % 360) - 90) / 15))] for hh in h_full]
    full = make_profile(p.vertical_angles, h_full, np.array(rows))
    d = random_directions(20000, seed=2)
    assert np.allclose(p.intensity(d), full.intensity(d), rtol=1e-12, atol=1e-9)
    # the file's own knots come back exactly, and so do their mirror images
    for j, hh in enumerate(p.horizontal_angles):
        for h_at in (hh, 180.0 - hh):
            dirs = light_from_photometric(p.vertical_angles, np.full(p.vertical_angles.size, h_at))
            assert np.allclose(p.intensity(dirs), p.candela[j] * p.scale, rtol=1e-12, atol=1e-9)
    # a rotation by -90 deg (the 0..180 reading Cycles and LuxCore use) is a different light
    rotated = make_profile(p.vertical_angles, p.horizontal_angles - 90.0, p.candela)
    assert np.max(np.abs(rotated.intensity(d) - p.intensity(d))) > 0.05 * p.candela.max()


# ----------------------------------------------------------------------------------------------
# Symmetry of real files, seams, bilinear exactness, vertical coverage
# ----------------------------------------------------------------------------------------------
MIRROR_X = np.array([-1.0, 1.0, 1.0])
MIRROR_Y = np.array([1.0, -1.0, 1.0])


def test_symmetric_files_give_symmetric_intensities(shared_ies_files):
    d = random_directions(20000, seed=4)
    checked = set()
    for path in shared_ies_files:
        p = read_ies(path)
        i = p.intensity(d)
        tol = 1e-9 * max(1.0, i.max())
        sym = p.symmetry
        if sym in ("quadrant", "bilateral_0_180", "lateral"):
            assert np.allclose(p.intensity(d * MIRROR_X), i, rtol=0, atol=tol), path.name
        if sym in ("quadrant", "bilateral_90_270"):
            assert np.allclose(p.intensity(d * MIRROR_Y), i, rtol=0, atol=tol), path.name
        if sym == "rotational":
            ang = np.radians(37.0)
            rot = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
            assert np.allclose(p.intensity(d @ rot.T), i, rtol=0, atol=1e-9 * max(1.0, i.max())), path.name
        if "ies__3.IES" in path.name:  # asymmetric: the mirror tests above would notice a swap
            assert np.max(np.abs(p.intensity(d * MIRROR_X) - i)) > 0.01 * i.max()
        checked.add(sym)
    assert {"quadrant", "bilateral_0_180", "bilateral_90_270", "rotational", "lateral", "none"} <= checked


@pytest.mark.parametrize("case", SYMMETRY_CASES, ids=[f"{c[0]} V{c[1]} H{c[2]}" for c in SYMMETRY_CASES])
def test_interpolant_is_continuous_across_seams(case):
    ptype, vr, hr = case
    rng = np.random.default_rng(7)
    p = random_profile(rng, ptype, vr, hr)
    v = np.linspace(vr[0] + 0.5, vr[1] - 0.5, 23)
    seams = [0.0, 90.0, 180.0, 270.0, 360.0] if ptype == "C" else [0.0]
    eps = 1e-7
    for s in seams:
        a = p.intensity(light_from_photometric(v, np.full(v.size, s - eps), ptype))
        b = p.intensity(light_from_photometric(v, np.full(v.size, s + eps), ptype))
        assert np.allclose(a, b, rtol=0, atol=1e-3), (case, s)


@pytest.mark.parametrize("case", SYMMETRY_CASES, ids=[f"{c[0]} V{c[1]} H{c[2]}" for c in SYMMETRY_CASES])
def test_bilinear_at_knots_and_cell_centres(case):
    ptype, vr, hr = case
    rng = np.random.default_rng(8)
    p = random_profile(rng, ptype, vr, hr, multiplier=1.7)
    v, h, c = p.vertical_angles, p.horizontal_angles, p.candela * 1.7
    vv, hh = np.meshgrid(v, h)
    at_knots = p.intensity(light_from_photometric(vv.ravel(), hh.ravel(), ptype)).reshape(c.shape)
    # a pole of the parametrisation collapses a row of knots into one direction
    pole = {"C": np.isclose(vv, 0.0) | np.isclose(vv, 180.0), "B": np.isclose(np.abs(hh), 90.0),
            "A": np.isclose(np.abs(vv), 90.0)}[ptype]
    assert np.allclose(at_knots[~pole], c[~pole], rtol=1e-12, atol=1e-9)
    if h.size > 1:
        vm, hm = 0.5 * (v[1:] + v[:-1]), 0.5 * (h[1:] + h[:-1])
        vvm, hhm = np.meshgrid(vm, hm)
        mid = p.intensity(light_from_photometric(vvm.ravel(), hhm.ravel(), ptype)).reshape(hm.size, vm.size)
        corners = 0.25 * (c[:-1, :-1] + c[1:, :-1] + c[:-1, 1:] + c[1:, 1:])
        assert np.allclose(mid, corners, rtol=1e-12, atol=1e-9)
    mirrored = (ptype == "C" and hr in ((0.0, 90.0), (0.0, 180.0), (90.0, 270.0))) or \
        (ptype != "C" and hr[0] == 0.0)
    if mirrored:  # the mirror images of the knots carry the same values
        mirror = 180.0 - hh if hr == (90.0, 270.0) else -hh
        at_mirror = p.intensity(light_from_photometric(vv.ravel(), mirror.ravel(), ptype)).reshape(c.shape)
        assert np.allclose(at_mirror[~pole], c[~pole], rtol=1e-12, atol=1e-9)


def test_intensity_is_zero_outside_the_vertical_range():
    rng = np.random.default_rng(9)
    down = random_profile(rng, "C", (0.0, 90.0), (0.0, 90.0))
    up = random_profile(rng, "C", (90.0, 180.0), (0.0, 180.0))
    d = random_directions(10000, seed=5)
    assert (down.intensity(d[d[:, 2] > 1e-9]) == 0).all() and (up.intensity(d[d[:, 2] < -1e-9]) == 0).all()
    b = random_profile(rng, "B", (0.0, 90.0), (-90.0, 90.0))
    assert (b.intensity(d[(d[:, 1] < -1e-9) | (d[:, 2] > 1e-9)]) == 0).all()


def test_intensity_of_one_million_directions_does_not_depend_on_the_batch():
    # speed is measured in benchmarks/, not here: one call over 1e6 directions gives the values
    # of ten calls over its slices, bit for bit
    p = random_profile(np.random.default_rng(1), "C", (0.0, 180.0), (0.0, 360.0), nv=181, nh=73)
    d = random_directions(1_000_000, seed=6)
    whole = p.intensity(d)
    parts = np.concatenate([p.intensity(d[i:i + 100_000]) for i in range(0, d.shape[0], 100_000)])
    assert whole.shape == (1_000_000,) and np.isfinite(whole).all() and (whole >= 0).all()
    assert np.array_equal(whole, parts)


def test_non_standard_horizontal_ranges():
    rng = np.random.default_rng(17)
    v = np.arange(0.0, 181, 10.0)
    # -180..180: a full period starting at -180; H -90 is H 270 (+X side)
    h = np.arange(-180.0, 181, 30.0)
    c = rng.uniform(0, 100, (h.size, v.size))
    c[-1] = c[0]
    p = make_profile(v, h, c)
    assert p.symmetry == "none"
    order = np.argsort(np.mod(h[:-1], 360.0))  # the same planes written as 0..330 (+ 360 = 0)
    std = make_profile(v, np.append(np.mod(h[:-1], 360.0)[order], 360.0),
                       np.vstack([c[:-1][order], c[h == 0.0]]))
    d = random_directions(5000, seed=18)
    assert np.allclose(p.intensity(d), std.intensity(d), rtol=1e-12, atol=1e-9)
    # 0..350: the missing 360 plane is a copy of 0, so the 350..360 gap interpolates to the 0 plane
    h2 = np.arange(0.0, 351, 10.0)
    c2 = rng.uniform(0, 100, (h2.size, v.size))
    gap = make_profile(v, h2, c2)
    assert gap.symmetry == "none"
    at = light_from_photometric(np.full(5, 60.0), [350.0, 355.0, 359.999999, 0.0, 0.000001], "C")
    vals = gap.intensity(at)
    k = 6  # V = 60
    assert vals[0] == pytest.approx(c2[-1, k]) and vals[1] == pytest.approx(0.5 * (c2[-1, k] + c2[0, k]))
    assert vals[2] == pytest.approx(c2[0, k], abs=1e-3) and vals[3] == pytest.approx(c2[0, k])
    # a gap wider than the table's own step is not a full range
    from ies_bake.errors import IESParseError
    with pytest.raises(IESParseError, match="unsupported Type C horizontal angle range 0..240"):
        make_profile(v, np.arange(0.0, 241, 30), np.ones((9, v.size)))

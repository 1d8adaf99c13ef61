"""EULUMDAT (.ldt): every symmetry, the C-plane frame, lamp sets, round trips, errors, CLI, glTF.

Fixtures are written by hand here (:func:`ldt_text`, line by line as the format lays them out), never
by the writer under test, and the expected intensities come from the analytic functions they sample.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ies_bake import cli
from ies_bake.errors import IESParseError, LDTParseError, ProfileError
from ies_bake.photometry import (format_ies, format_ldt, light_from_photometric, make_profile, read_ies,
                                 read_ldt, read_profile, write_ies)
from ies_bake.photometry.report import describe, format_text
from ies_bake.photometry.sanity import pole_warnings

C_STEP, G_STEP = 15.0, 5.0
C_ALL = np.arange(0.0, 360.0, C_STEP)  # Mc = 24 planes
G_ALL = np.arange(0.0, 180.0 + 1e-9, G_STEP)  # Ng = 37 angles


def _stored_c(isym: int) -> np.ndarray:
    """The C angles whose planes a file with this Isym stores, in file order (the standard's Mc1..Mc2)."""
    mc = C_ALL.size
    if isym == 0:
        return C_ALL
    if isym == 1:
        return C_ALL[:1]
    if isym == 2:
        return C_ALL[: mc // 2 + 1]
    if isym == 4:
        return C_ALL[: mc // 4 + 1]
    return C_ALL[(3 * mc // 4 + np.arange(mc // 2 + 1)) % mc]  # C270 .. C345, C0 .. C90


def ldt_text(fn, isym: int, *, c=C_ALL, g=G_ALL, lamp_sets=((1, "LED", 1000.0, "3000K", "1B", 12.0),),
             lorl=80.0, dff=100.0, conv=1.0, comma=False, eol="\r\n", trailing="", stored_c=None,
             values=None, ityp=3) -> bytes:
    """A EULUMDAT file sampling cd/klm = fn(C deg, gamma deg) on the planes Isym stores."""
    stored = _stored_c(isym) if stored_c is None else stored_c
    if values is None:
        values = [fn(ci, gi) for ci in stored for gi in g]

    def n(x):
        s = repr(float(x))
        return s.replace(".", ",") if comma else s

    lines = ["ies_bake test company", str(ityp), str(isym), str(len(c)), n(C_STEP), str(len(g)), n(G_STEP),
             "report 42", "test luminaire", "LUM-1", "test.ldt", "2026-01-01 tester",
             n(600), n(100), n(50), n(580), n(90), n(0), n(0), n(0), n(0), n(dff), n(lorl), n(conv), n(0),
             str(len(lamp_sets))]
    for count, ltype, flux, colour, cri, watts in lamp_sets:
        lines += [str(count), ltype, n(flux), colour, cri, n(watts)]
    lines += [n(0.5 + 0.05 * k) for k in range(10)]
    lines += [n(x) for x in c] + [n(x) for x in g] + [n(x) for x in values]
    return (eol.join(line + trailing for line in lines) + eol).encode("latin-1")


def _g(gamma):
    """A downlight-ish gamma curve in cd/klm: 300 cos^2 below the horizon, 40 sin^2 above it."""
    r = np.radians(gamma)
    return np.where(gamma <= 90.0, 300.0 * np.cos(r) ** 2 + 20.0, 20.0 + 40.0 * np.sin(r) ** 2)


#: Isym -> an analytic cd/klm distribution with exactly that symmetry (poles consistent: sin gamma).
SYMMETRIC = {
    1: lambda c, g: float(_g(g)),
    2: lambda c, g: float(_g(g) * (1 + 0.5 * math.sin(math.radians(g)) * math.cos(math.radians(c)))),  # I(C) = I(-C)
    3: lambda c, g: float(_g(g) * (1 + 0.5 * math.sin(math.radians(g)) * math.sin(math.radians(c)))),  # I(C) = I(180-C)
    4: lambda c, g: float(_g(g) * (1 + 0.3 * math.sin(math.radians(g)) ** 2 * math.cos(math.radians(2 * c)))),
}


def _random_dirs(n=4000, seed=7):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("isym", [1, 2, 3, 4])
def test_every_symmetry_reads_like_the_full_table(isym):
    """A symmetric file and the same distribution stored without symmetry (Isym 0) are one profile,
    and at every stored knot the intensity is the analytic value x lamp flux / 1000."""
    fn = SYMMETRIC[isym]
    sym = read_ldt(ldt_text(fn, isym), name=f"isym{isym}.ldt")
    full = read_ldt(ldt_text(fn, 0), name="full.ldt")
    assert sym.eulumdat.isym == isym and sym.photometric_type == "C"
    assert sym.symmetry == {1: "rotational", 2: "bilateral_0_180", 3: "bilateral_90_270", 4: "quadrant"}[isym]
    d = _random_dirs()
    np.testing.assert_allclose(sym.intensity(d), full.intensity(d), rtol=1e-12, atol=1e-9)
    cc, gg = np.meshgrid(C_ALL, G_ALL[1:-1], indexing="ij")  # off the poles: H is defined there
    dirs = light_from_photometric(gg.ravel(), cc.ravel(), "C")
    expected = np.array([fn(c, g) for c, g in zip(cc.ravel(), gg.ravel())])  # lamp flux 1000 lm: cd = cd/klm
    np.testing.assert_allclose(sym.intensity(dirs), expected, rtol=1e-9)
    assert sym.total_flux() == pytest.approx(full.total_flux(), rel=1e-12)
    assert not sym.warnings and not pole_warnings(sym)  # the poles are consistent (a sin gamma factor)


def test_one_quadrant_ldt_lands_where_the_same_ies_puts_it():
    """Light only between C0 and C90 below the horizon: C0 is +Y, C90 is -X of the light frame
    (light_from_photometric, Type C), exactly where an IES file with the same table puts it."""
    def quadrant(c, g):
        return 500.0 if 0.0 < c < 90.0 and 0.0 < g < 90.0 else 0.0

    ldt = read_ldt(ldt_text(quadrant, 0), name="quadrant.ldt")
    h = np.append(C_ALL, 360.0)
    rows = np.array([[quadrant(c % 360.0, g) for g in G_ALL] for c in h])
    ies = read_ies(format_ies(make_profile(G_ALL, h, rows)).encode())
    d = _random_dirs()
    np.testing.assert_allclose(ldt.intensity(d), ies.intensity(d), rtol=1e-12, atol=1e-12)
    s = math.sqrt(0.5)
    lit = ldt.intensity(np.array([[-0.5, 0.5, -s]]))[0]  # C45, gamma 45: -X, +Y, below
    assert lit == pytest.approx(500.0)  # lamp flux 1000 lm: cd/klm = cd
    for x, y, z in [(0.5, 0.5, -s), (-0.5, -0.5, -s), (0.5, -0.5, -s), (-0.5, 0.5, s)]:
        assert ldt.intensity(np.array([[x, y, z]]))[0] == 0.0


def test_lamp_sets_absolute_photometry_and_conversion_factor():
    fn = SYMMETRIC[1]
    two = read_ldt(ldt_text(fn, 1, lamp_sets=((2, "T5", 2000.0, "4000K", "1B", 30.0), (1, "LED", 500.0, "", "", 5.0)),
                            conv=1.5))
    one = read_ldt(ldt_text(fn, 1))
    assert two.n_lamps == 3 and two.lumens_per_lamp == pytest.approx(2500.0 / 3)
    assert two.input_watts == 35.0 and two.eulumdat.lamp_flux == 2500.0
    d = _random_dirs(500)
    np.testing.assert_allclose(two.intensity(d), one.intensity(d) * 2.5 * 1.5, rtol=1e-12)
    absolute = read_ldt(ldt_text(fn, 1, lamp_sets=((-1, "LED module", 1800.0, "", "", 20.0),)))
    assert absolute.absolute_photometry and absolute.n_lamps == 1
    np.testing.assert_allclose(absolute.intensity(d), one.intensity(d) * 1.8, rtol=1e-12)


def test_comma_decimals_lf_and_trailing_blanks_read_the_same():
    fn = SYMMETRIC[2]
    ref = read_ldt(ldt_text(fn, 2))
    for variant in (dict(comma=True), dict(eol="\n"), dict(trailing="   "), dict(comma=True, eol="\n", trailing=" \t")):
        p = read_ldt(ldt_text(fn, 2, **variant))
        np.testing.assert_array_equal(p.candela, ref.candela)
        np.testing.assert_array_equal(p.vertical_angles, ref.vertical_angles)
        assert p.eulumdat.luminaire_name == "test luminaire" and p.eulumdat.lorl == 80.0


def test_flux_agrees_with_lamp_flux_times_lorl_on_a_well_made_file():
    """cd/klm = I0 cos(gamma) below the horizon emits pi I0 lm per klm; LORL states exactly that."""
    i0 = 250.0
    lorl = math.pi * i0 / 10.0  # % of 1000 lm
    fn = lambda c, g: i0 * math.cos(math.radians(g)) if g <= 90.0 else 0.0  # noqa: E731
    p = read_ldt(ldt_text(fn, 1, lorl=lorl, lamp_sets=((1, "LED", 3000.0, "", "", 30.0),)))
    d = describe(p)
    assert d["format"] == "EULUMDAT" and d["stated_flux_lm"] == pytest.approx(3000.0 * lorl / 100.0)
    assert d["total_flux_lm"] == pytest.approx(3000.0 * lorl / 100.0, rel=0.01)
    assert d["total_flux_lm"] == pytest.approx(math.pi * i0 * 3.0, rel=0.01)  # closed form, 3 klm
    assert not d["sanity_warnings"]
    assert "EULUMDAT (Ityp 3, Isym 1" in format_text(d)
    badly = describe(read_ldt(ldt_text(fn, 1, lorl=50.0)))
    assert any("states 500.0 lm" in w for w in badly["sanity_warnings"]), badly["sanity_warnings"]


@pytest.mark.parametrize("isym", [0, 1, 2, 3, 4])
def test_ldt_to_ies_to_ldt_round_trip(isym):
    fn = SYMMETRIC.get(isym, lambda c, g: float(_g(g) * (1 + 0.4 * math.sin(math.radians(g)) * max(0.0, math.cos(math.radians(c - 30))))))
    src = read_ldt(ldt_text(fn, isym, lamp_sets=((2, "LED", 1600.0, "", "", 20.0),)), name="src.ldt")
    ies_text = format_ies(src)
    assert ies_text.startswith("IESNA:LM-63-2002\r\n")
    ies = read_ies(ies_text.encode(), name="mid.ies")
    back = read_ldt(format_ldt(ies).encode(), name="back.ldt")
    again = read_ldt(format_ldt(src).encode(), name="again.ldt")
    d = _random_dirs()
    ref = src.intensity(d)
    for p in (ies, back, again):
        assert p.total_flux() == pytest.approx(src.total_flux(), rel=1e-3)
        np.testing.assert_allclose(p.intensity(d), ref, rtol=1e-3, atol=1e-9 * ref.max())
    # .ldt -> .ldt keeps the file's own numbers and header
    np.testing.assert_array_equal(again.candela, src.candela)
    assert again.eulumdat.isym == isym and again.eulumdat.lorl == src.eulumdat.lorl
    assert [s.flux for s in again.eulumdat.lamp_sets] == [1600.0]


def _type_c_profiles(shared_dir=None):
    from ies_bake.demo.profiles import DEMO_PROFILES

    out = [(name, build()) for name, (build, _) in DEMO_PROFILES.items()]
    return [(n, p) for n, p in out if p.photometric_type == "C"]


def _check_ies_round_trip(name, p):
    back = read_ldt(format_ldt(p).encode(), name=name + ".ldt")
    again = read_ies(format_ies(back).encode(), name=name + ".again.ies")
    d = _random_dirs(3000)
    ref = p.intensity(d)
    h = p.horizontal_angles
    # EULUMDAT has no 360 plane: a file whose 360 and 0 planes differ (one plane, two values) keeps
    # its 0 plane, so only its flux is held to 0.1 %
    seam_differs = h.size > 1 and h[-1] - h[0] >= 360.0 and not np.array_equal(p.candela[-1], p.candela[0])
    for q in (back, again):
        assert q.total_flux() == pytest.approx(p.total_flux(), rel=1e-3), name
        if not seam_differs:
            np.testing.assert_allclose(q.intensity(d), ref, rtol=1e-3, atol=1e-6 * max(ref.max(), 1e-12),
                                       err_msg=name)
    # every table value survives: the knots' intensities, pole rows included (compare unscaled rows)
    assert (back.candela * back.scale).max() == pytest.approx((p.candela * p.scale).max(), rel=1e-3)


def test_ies_to_ldt_to_ies_round_trip_demo_profiles():
    for name, p in _type_c_profiles():
        _check_ies_round_trip(name, p)


def test_ies_to_ldt_to_ies_round_trip_shared_files(shared_ies_files):
    for path in shared_ies_files:
        p = read_ies(path)
        if p.photometric_type == "C":
            _check_ies_round_trip(path.name, p)


def test_read_profile_picks_the_format_from_the_content(tmp_path):
    ldt = tmp_path / "really_ldt.ies"
    ldt.write_bytes(ldt_text(SYMMETRIC[4], 4))
    ies = tmp_path / "really_ies.ldt"
    write_ies(make_profile([0, 90], [0], [[100, 0]]), ies)
    assert read_profile(ldt).source_format == "EULUMDAT"
    assert read_profile(ies).source_format == "IES" and read_profile(ies.read_bytes()).source_format == "IES"
    with pytest.raises(ProfileError):
        read_profile(tmp_path / "missing.ldt")


GOOD = ldt_text(SYMMETRIC[2], 2, eol="\n")
LINES = GOOD.decode().split("\n")


def _with(line_no: int, text: str) -> bytes:
    lines = list(LINES)
    lines[line_no - 1] = text
    return "\n".join(lines).encode()


BAD_LDT = [
    # (id, data, expected 1-based line, reason substring)
    ("Ityp 7", _with(2, "7"), 2, "Ityp must be an integer in 0..3"),
    ("Isym 5", _with(3, "5"), 3, "Isym must be an integer in 0..4"),
    ("Mc not a number", _with(4, "twenty"), 4, "'twenty' is not a number"),
    ("Isym 2 without C180 at Mc/2", _with(43 + 12, "181"), 43, "Isym 2 needs"),
    ("header truncated", "\n".join(LINES[:15]).encode(), 15, "file ends before line 16"),
    ("table truncated", "\n".join(LINES[:-40]).encode(), 33, "only 513 remain"),
    ("bad intensity", _with(len(LINES) - 5, "12x"), len(LINES) - 5, "'12x' is not a number"),
    ("gamma decreasing", _with(27 + 6 + 10 + 24 + 3, "1"), 27 + 6 + 10 + 24 + 3, "gamma angles must increase"),
    ("zero lamp flux", _with(27 + 2, "0"), 29, "flux is 0 lm"),
    ("binary", GOOD[:200] + b"\x00\x01" + GOOD[200:], GOOD[:200].count(b"\n") + 1, "binary data"),
    # a lamp count of 1e308 once overflowed (an internal error); a flux of 1e308 made it infinite
    ("1e308 lamps", _with(27, "1e308"), 27, "number of lamps must be an integer of at most 1,000,000"),
    ("1e308 lm", _with(29, "1e308"), 29, "luminous flux 1e+308 lm is not plausible"),
    ("full-width digit", _with(2, "\uff13"), 2, "is not a number"),
]


@pytest.mark.parametrize("case", BAD_LDT, ids=[c[0] for c in BAD_LDT])
def test_bad_ldt_raises_with_file_line_and_reason(case):
    name, data, line, reason = case
    with pytest.raises(LDTParseError) as info:
        read_ldt(data, name="bad.ldt")
    err = info.value
    assert isinstance(err, ProfileError) and reason in err.reason, (name, str(err))
    assert err.line == line, (name, str(err))
    assert str(err).startswith(f"bad.ldt: line {line}: ")


def test_a_broken_ldt_is_read_as_eulumdat_and_tables_are_bounded(tmp_path):
    """A .ldt whose line 5 is not a number still reads as EULUMDAT (the error names line 5, not a
    missing TILT= line); a table larger than max_values is refused by its declared size."""
    bad = tmp_path / "dc.ldt"
    bad.write_bytes(_with(5, "abc"))
    with pytest.raises(LDTParseError) as info:
        read_profile(bad)
    assert info.value.line == 5 and "'abc' is not a number" in info.value.reason
    with pytest.raises(LDTParseError) as info:
        read_profile(GOOD, max_values=100)
    assert "more than the limit of 100" in info.value.reason and "--max-ies-values" in info.value.reason
    assert read_profile(GOOD).total_flux() > 0          # the default limit takes it


@pytest.mark.parametrize("record, what", [("1 1e-320 1.0 5 1 1 2 0 0 0", "DFF / LORL"),
                                          ("1 1000 1.0 5 1 1 1 1e308 1e308 0", "luminaire dimensions")])
def test_convert_refuses_what_eulumdat_cannot_hold_finitely(tmp_path, capsys, record, what):
    src = tmp_path / "odd.ies"
    src.write_text(f"IESNA:LM-63-2002\nTILT=NONE\n{record}\n1.0 1.0 0\n0 22.5 45 67.5 90\n0\n100 90 70 40 0\n")
    assert cli.main(["ies", "convert", str(src), str(tmp_path / "odd.ldt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "odd.ies" in err[0] and what in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "odd.ldt").exists()


@pytest.mark.parametrize("record, line_text", [("1e308 1000 1.0 5 1 1 2 0 0 0", "number of lamps must be in 0..1000000"),
                                               ("1 1e300 1.0 5 1 1 2 0 0 0", "lumens per lamp '1e300' is not plausible"),
                                               ("\uff11 1000 1.0 5 1 1 2 0 0 0", "is not a number")])
def test_ies_lamp_fields_are_bounded(record, line_text):
    with pytest.raises(IESParseError) as info:
        read_ies(f"IESNA:LM-63-2002\nTILT=NONE\n{record}\n1.0 1.0 0\n0 22.5 45 67.5 90\n0\n100 90 70 40 0\n".encode(),
                 name="odd.ies")
    assert info.value.line == 3 and line_text in info.value.reason


def test_profile_error_is_the_common_base():
    assert issubclass(IESParseError, ProfileError) and issubclass(LDTParseError, ProfileError)


def test_cli_info_and_convert_both_ways(tmp_path, capsys):
    src = tmp_path / "lum.ldt"
    src.write_bytes(ldt_text(SYMMETRIC[3], 3))
    assert cli.main(["ies", "info", str(src), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["format"] == "EULUMDAT" and d["symmetry"] == "bilateral_90_270"
    flux = read_ldt(src).total_flux()
    assert d["total_flux_lm"] == pytest.approx(flux)
    assert cli.main(["ies", "convert", str(src), str(tmp_path / "lum.ies")]) == 0
    assert cli.main(["ies", "convert", str(tmp_path / "lum.ies"), str(tmp_path / "lum2.ldt")]) == 0
    capsys.readouterr()
    assert read_ies(tmp_path / "lum.ies").total_flux() == pytest.approx(flux, rel=1e-3)
    assert read_profile(tmp_path / "lum2.ldt").total_flux() == pytest.approx(flux, rel=1e-3)
    assert cli.main(["ies", "convert", str(src), str(tmp_path / "lum.txt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected .ies or .ldt" in err[0]
    bad = tmp_path / "bad.ldt"
    bad.write_bytes(BAD_LDT[0][1])
    assert cli.main(["ies", "info", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.ldt: line 2:" in err[0] and "Traceback" not in err[0]
    type_b = tmp_path / "flood.ies"
    write_ies(make_profile([-90, 0, 90], [0, 90], [[0, 100, 0], [0, 0, 0]], photometric_type="B"), type_b)
    assert cli.main(["ies", "convert", str(type_b), str(tmp_path / "flood.ldt")]) == 2
    assert "Type C" in capsys.readouterr().err


def test_gltf_builder_embeds_a_converted_ies(tmp_path):
    from ies_bake.scene import load_scene
    from ies_bake.scene.gltf_builder import GltfBuilder

    data = ldt_text(SYMMETRIC[4], 4)
    profile = read_ldt(data)
    b = GltfBuilder()
    pos = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    mesh = b.add_mesh(pos, np.tile([0, 1, 0], (4, 1)).astype(np.float32), uv, uv, np.array([0, 2, 1, 0, 3, 2], np.uint32))
    from_bytes = b.add_ies_profile(data)
    from_profile = b.add_ies_profile(profile, embed="data_uri")
    floor = b.add_node(mesh, name="floor")
    b.add_scene([floor, b.add_node(translation=(0, 2, 0), light=from_bytes),
                 b.add_node(translation=(1, 2, 0), light=from_profile)])
    b.write(tmp_path / "room.glb")
    scene = load_scene(tmp_path / "room.glb")
    assert len(scene.profiles) == 2
    d = _random_dirs(500)
    for p in scene.profiles:
        assert p.source_format == "IES" and p.version == "LM-63-2002"
        np.testing.assert_allclose(p.intensity(d), profile.intensity(d), rtol=1e-12)


_TILT_IES = """IESNA:LM-63-2002
[TEST] tilt
TILT=INCLUDE
1
3
0 45 90
1.0 0.9 0.8
1 1000 1 3 1 1 2 0 0 0
1 1 10
0 45 90
0
300 250 100
"""


def test_convert_to_ldt_names_what_eulumdat_cannot_hold(tmp_path, capsys):
    """ies convert .ies -> .ldt warns, once each, about what is lost or reinterpreted, and says
    nothing for a profile EULUMDAT holds whole."""
    def convert(profile=None, text=None):
        src = tmp_path / "src.ies"
        if text is None:
            write_ies(profile, src)
        else:
            src.write_text(text)
        dst = tmp_path / "out.ldt"
        assert cli.main(["ies", "convert", str(src), str(dst)]) == 0
        return [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln], dst

    v = [0, 30, 60, 90]
    clean = make_profile(v, [0, 90], [[500, 400, 200, 0], [450, 380, 150, 0]], lumens_per_lamp=2000.0)
    assert convert(clean)[0] == []
    absolute, _ = convert(make_profile(v, [0, 90], [[500, 400, 200, 0], [450, 380, 150, 0]]))
    assert len(absolute) == 1 and "absolute photometry" in absolute[0]
    hot = make_profile(v, [0], [900, 800, 400, 0], lumens_per_lamp=100.0)
    lorl, _ = convert(hot)
    assert len(lorl) == 1 and f"LORL {hot.total_flux() / 100.0 * 100.0:.4g} %" in lorl[0]
    h = np.arange(0, 361, 90)
    cd = np.array([[300, 200, 0, 0], [280, 150, 0, 0], [260, 120, 0, 0], [240, 110, 0, 0], [310, 210, 0, 0]], float)
    seam, ldt = convert(make_profile(v, h, cd, lumens_per_lamp=5000.0))
    lines = [w for w in seam if "C360 plane is not written" in w]
    assert len(lines) == 1 and "up to 10 cd" in lines[0]
    back = read_profile(ldt)                    # read back: C0 kept, C360 = C0 (the source's is gone)
    bh, bcd = np.asarray(back.horizontal_angles), np.asarray(back.candela) * back.scale
    assert bh[0] == 0.0 and bh[-1] == 360.0
    np.testing.assert_allclose(bcd[0], cd[0], rtol=1e-12)
    np.testing.assert_allclose(bcd[-1], cd[0], rtol=1e-12)
    tilt, _ = convert(text=_TILT_IES)
    assert len([w for w in tilt if "TILT=INCLUDE is not written" in w]) == 1

"""LM-63 parsing: every shared sample file, versions, keywords, TILT, tokens, factors, bad input,
and the write -> read round trip."""
from __future__ import annotations

import math
import os
import tracemalloc

import numpy as np
import pytest

from ies_bake.errors import IESParseError
from ies_bake.photometry import TiltData, isotropic_profile, make_profile, read_ies, write_ies
from test_ies_support import note_number, sources_rows


def ies_text(*, version="IESNA:LM-63-2002", header=("[TEST] t1", "[MANUFAC] m"), tilt="TILT=NONE",
             tilt_block="", record1=None, record2="1 1 10", vert="0 45 90", horiz="0",
             candela="100 50 0", sep="\n") -> bytes:
    """A small valid file (Type C, 3 vertical x 1 horizontal) with replaceable parts."""
    if record1 is None:
        nv = len(vert.replace(",", " ").split())
        nh = len(horiz.replace(",", " ").split())
        record1 = f"1 -1 1 {nv} {nh} 1 2 0 0 0"
    parts = ([version] if version is not None else []) + list(header) + [tilt]
    if tilt_block:
        parts.append(tilt_block)
    parts += [record1, record2, vert, horiz, candela]
    return (sep.join(parts) + sep).encode("latin-1")


# ----------------------------------------------------------------------------------------------
# The shared sample files
# ----------------------------------------------------------------------------------------------
def test_every_shared_file_matches_sources_tsv(shared_dir, shared_ies_files):
    rows = sources_rows(shared_dir)
    assert {p.name for p in shared_ies_files} == set(rows)
    for path in shared_ies_files:
        row = rows[path.name]
        p = read_ies(path)
        notes = row["notes"]
        where = path.name
        if row["version line"].startswith("(none"):
            assert p.version == "LM-63-1986" and p.version_line is None, where
        else:
            assert p.version_line == row["version line"], where
            expect = {"IESNA91": "LM-63-1991", "IESNA95": "LM-63-1995"}.get(
                row["version line"], "LM-63-" + row["version line"][-4:])
            assert p.version == expect, where
        assert p.photometric_type == row["photometric type"], where
        assert p.vertical_angles.shape == (int(row["n_vertical"]),), where
        assert p.horizontal_angles.shape == (int(row["n_horizontal"]),), where
        assert p.candela.shape == (int(row["n_horizontal"]), int(row["n_vertical"])), where
        h0, h1 = (float(x) for x in row["horizontal range"].split(".."))
        assert (p.horizontal_angles[0], p.horizontal_angles[-1]) == (h0, h1), where
        v0, v1 = (float(x) for x in notes.split("; V ")[1].split(";")[0].split(".."))
        assert (p.vertical_angles[0], p.vertical_angles[-1]) == (v0, v1), where
        assert p.candela_multiplier == note_number(notes, "mult"), where
        assert p.ballast_factor == note_number(notes, "ballast"), where
        assert p.ballast_lamp_factor == note_number(notes, "blp/filegen"), where
        assert p.lumens_per_lamp == note_number(notes, "lumens/lamp"), where
        assert p.n_lamps == note_number(notes, "lamps"), where
        assert p.absolute_photometry == (note_number(notes, "lumens/lamp") == -1), where
        assert p.units_type == (2 if "units=m" in notes else 1), where
        assert p.tilt == ("INCLUDE" if "TILT=INCLUDE" in notes else "NONE"), where
        assert np.isfinite(p.candela).all() and (p.candela >= 0).all(), where
        assert (np.diff(p.vertical_angles) > 0).all() and (np.diff(p.horizontal_angles) > 0).all()
        if "MANUFAC=" in notes:
            manufac = notes.split("MANUFAC=")[1].split(";")[0].strip()
            if manufac.startswith("["):  # the TSV scraped the next line: "[MANUFAC] " is empty
                assert dict(p.keywords)["MANUFAC"] == "", where
            else:
                assert dict(p.keywords)["MANUFAC"].startswith(manufac), where
        assert p.path == str(path)


def _shared(shared_ies_files, stem):
    return next(p for p in shared_ies_files if stem in p.name)


def test_keywords_more_labels_and_layout_quirks(shared_ies_files):
    p = read_ies(_shared(shared_ies_files, "ies__1.IES"))
    kw = dict(p.keywords)
    assert kw["LUMINAIRE"] == (
        "FROSTED TRANSLUCENT PLASTIC DIFFUSER, SANDWICHED BETWEEN CAST\n"
        "METAL HOUSING AND CAST METAL HEAT SINK, DIFFUSER FROSTED SIDE\n"
        "IN, 4 WHITE CIRCUIT BOARD EACH WITH 48 LEDS, MOLDED PLASTIC\n"
        "REFLECTOR WITH SPECULAR FINISH.")
    names = [k for k, _ in p.keywords]
    assert names[:5] == ["TEST", "TESTLAB", "ISSUEDATE", "MANUFAC", "LUMCAT"]
    assert p.vertical_angles[26:29].tolist() == [65.0, 66.0, 67.5]  # non-uniform step kept

    radiance = read_ies(_shared(shared_ies_files, "examp1"))
    assert radiance.labels == ['SCCSid "@(#)examp1.ies 1.2 4/27/95 LBL"']
    assert any("IESNA95" in w for w in radiance.warnings)
    assert (radiance.width, radiance.length, radiance.height) == (0.85, 4.04, 0.292)
    assert radiance.input_watts == 63.7

    old = read_ies(_shared(shared_ies_files, "lid_file2b"))
    assert len(old.labels) == 7 and old.labels[0].startswith("REPORT NUMBER: Test001")
    assert old.labels[-1] == "MOUNTING: SUSPENDED-DIRECT/INDIRECT" and old.keywords == []

    mdl = read_ies(_shared(shared_ies_files, "example_modules"))  # one value per line, no final EOL
    assert mdl.candela[0].tolist() == [0.0, 0.0, 0.125, 0.25, 0.5, 1.0, 2.0, 10.0, 2.0, 1.0, 0.5,
                                       0.25, 0.125, 0.0, 0.0, 0.0]
    flood = read_ies(_shared(shared_ies_files, "flood__2.1"))
    assert "_LED DRIVER" in dict(flood.keywords)  # keyword with a space
    assert flood.ballast_factor == 1.0 and flood.candela[0, :3].tolist() == [0.0, 21.0, 98.0]


def test_tilt_include_sample_file(shared_ies_files):
    p = read_ies(_shared(shared_ies_files, "TILT_TEST"))
    assert p.tilt == "INCLUDE"
    assert p.tilt_data.geometry == 1
    assert p.tilt_data.angles.tolist() == [0.0, 45.0, 90.0, 180.0]
    assert p.tilt_data.factors.tolist() == [1.0, 0.9, 0.8, 1.0]
    # "[LUMINAIRE] TILT=INCLUDE Test Fixture" and "[LUMCAT] TILT-TEST" are keywords, not the TILT line
    assert dict(p.keywords)["LUMINAIRE"] == "TILT=INCLUDE Test Fixture"
    assert dict(p.keywords)["LUMCAT"] == "TILT-TEST"
    assert p.lumens_per_lamp == 1000.0 and p.candela[0].tolist() == [1000.0, 900.0, 700.0, 400.0, 100.0]


# ----------------------------------------------------------------------------------------------
# Versions and header
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("line, version, warned", [
    ("IESNA91", "LM-63-1991", False),
    ("IESNA:LM-63-1995", "LM-63-1995", False),
    ("IESNA:LM-63-2002", "LM-63-2002", False),
    ("IES:LM-63-2019", "LM-63-2019", False),
    ("IESNA95", "LM-63-1995", True),
    ("IESNA:LM-63-2019", "LM-63-2019", True),
    ("IESNA:LM-63-2030", "LM-63-2019", True),
    ("IES:LM-63-20XX", "LM-63-2019", True),
])
def test_version_lines(line, version, warned):
    p = read_ies(ies_text(version=line))
    assert p.version == version and p.version_line == line
    assert any("version line" in w for w in p.warnings) == warned
    assert p.labels == [] and dict(p.keywords) == {"TEST": "t1", "MANUFAC": "m"}


def test_1986_file_first_line_is_a_label():
    p = read_ies(ies_text(version=None, header=("ACME LIGHTING TEST REPORT 42", "LAMP: 100W")))
    assert p.version == "LM-63-1986" and p.version_line is None
    assert p.labels == ["ACME LIGHTING TEST REPORT 42", "LAMP: 100W"] and p.keywords == []
    bare = read_ies(ies_text(version=None, header=()))  # TILT on the first line
    assert bare.version == "LM-63-1986" and bare.candela.tolist() == [[100.0, 50.0, 0.0]]


def test_keyword_values_latin1_utf8_and_more():
    header = ("[MANUFAC] M\u00fcller Leuchten \u00b5", "[_TOTAL INPUT ]  42 W  ", "[LUMINAIRE] first",
              "[MORE] second", "[MORE]", "[MORE]   fourth", "[TEST] t1", "[TEST] duplicate kept")
    latin = read_ies(ies_text(header=header))  # encoded Latin-1: not valid UTF-8
    utf8 = read_ies(ies_text(header=header).decode("latin-1").encode("utf-8"))
    for p in (latin, utf8):
        assert p.keywords == [("MANUFAC", "M\u00fcller Leuchten \u00b5"), ("_TOTAL INPUT", "42 W"),
                              ("LUMINAIRE", "first\nsecond\n\nfourth"), ("TEST", "t1"),
                              ("TEST", "duplicate kept")]


@pytest.mark.parametrize("tilt_line", ["TILT=NONE", "  tilt = none", "Tilt= None  ", "\tTILT =NONE"])
def test_tilt_line_spelling(tilt_line):
    p = read_ies(ies_text(tilt=tilt_line, header=("[TEST] TILT=INCLUDE is only a keyword value",
                                                  "TILTED label line without equals")))
    assert p.tilt == "NONE" and p.labels == ["TILTED label line without equals"]
    assert p.candela.tolist() == [[100.0, 50.0, 0.0]]


def test_tilt_filename_is_recorded_not_opened():
    p = read_ies(ies_text(tilt="TILT=lamp_tilt.dat"))
    assert p.tilt == "lamp_tilt.dat" and p.tilt_data is None
    assert any("lamp_tilt.dat" in w and "not read" in w for w in p.warnings)
    assert p.candela.tolist() == [[100.0, 50.0, 0.0]]


def test_tilt_include_tokens_wrap_lines():
    p = read_ies(ies_text(tilt="TILT=INCLUDE", tilt_block="2 5 0 22.5\n45\n\n67.5 90 1.0 .95\n.9 , .85\n0.8"))
    assert p.tilt_data.geometry == 2
    assert p.tilt_data.angles.tolist() == [0.0, 22.5, 45.0, 67.5, 90.0]
    assert p.tilt_data.factors.tolist() == [1.0, 0.95, 0.9, 0.85, 0.8]
    assert p.candela.tolist() == [[100.0, 50.0, 0.0]]


# ----------------------------------------------------------------------------------------------
# Tokens
# ----------------------------------------------------------------------------------------------
def _same_numbers(a, b, exclude=()):
    for name in ("vertical_angles", "horizontal_angles", "candela"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for name in ("n_lamps", "lumens_per_lamp", "candela_multiplier", "ballast_factor",
                 "ballast_lamp_factor", "input_watts", "width", "length", "height", "units_type"):
        if name not in exclude:
            assert getattr(a, name) == getattr(b, name), name
    assert a.scale == b.scale


def test_token_layouts_are_equivalent():
    base = read_ies(ies_text(vert="0 30 60 90", horiz="0 90", candela="100 80 40 0 90 70 30 0",
                             record1="1 -1 1 4 2 1 2 0 0 0"))
    variants = {
        "commas": ies_text(vert="0,30,60,90", horiz="0,90", candela="100,80,40,0,90,70,30,0",
                           record1="1,-1,1,4,2,1,2,0,0,0", record2="1,1,10"),
        "spaced commas": ies_text(vert="0 , 30 ,60, 90", horiz="0 ,  90", candela="100 , 80 40,0 90 70 30 0",
                                  record1="1 , -1 , 1 , 4 , 2 , 1 , 2 , 0 , 0 , 0"),
        "wrapped everywhere": ies_text(vert="0\n30\n\n60\n  90", horiz="\n0\n\n90\n",
                                       candela="100\n80 40\n\n\n0 90\n70\n30 0", record1="1 -1\n1 4\n2 1 2\n0 0 0"),
        "crlf": ies_text(vert="0 30 60 90", horiz="0 90", candela="100 80 40 0 90 70 30 0",
                         record1="1 -1 1 4 2 1 2 0 0 0", sep="\r\n"),
        "cr only": ies_text(vert="0 30 60 90", horiz="0 90", candela="100 80 40 0 90 70 30 0",
                            record1="1 -1 1 4 2 1 2 0 0 0", sep="\r"),
        "exponents and 3.0 ints": ies_text(vert="0e0 3.0E1 6e+1 9.0e1", horiz="0. 9E1",
                                           candela="1e2 8.0e1 4E1 0 9e1 7e1 3e1 0",
                                           record1="1.0 -1.0 1.0 4.0 2.0 1.0 2.0 0 0 0", record2="1.0 1 1e1"),
        "tabs and semicolons": ies_text(vert="0\t30\t60\t90", horiz="0;90", candela="100\t80\t40\t0\t90 70 30 0",
                                        record1="1\t-1\t1\t4\t2\t1\t2\t0\t0\t0"),
        "long line": ies_text(vert="0 30 60 90", horiz="0 90",
                              candela=" ".join(["100", "80", "40", "0", "90", "70", "30", "0"]) + " " * 1200,
                              record1="1 -1 1 4 2 1 2 0 0 0"),
    }
    for name, data in variants.items():
        p = read_ies(data, name=name)
        _same_numbers(p, base)
        assert p.warnings == [], name
    no_eol = ies_text(vert="0 30 60 90", horiz="0 90", candela="100 80 40 0 90 70 30 0",
                      record1="1 -1 1 4 2 1 2 0 0 0").rstrip(b"\n")
    _same_numbers(read_ies(no_eol), base)
    long_row = " ".join(f"{x:.6f}" for x in np.linspace(0, 90, 181))
    p = read_ies(ies_text(vert=long_row, candela=" ".join(["5"] * 181)))
    assert len(long_row) > 1000 and p.vertical_angles.size == 181 and p.candela.shape == (1, 181)


def test_trailing_values_are_ignored_with_a_warning():
    p = read_ies(ies_text(candela="100 50 0\n7 8 END"))
    assert p.candela.tolist() == [[100.0, 50.0, 0.0]]
    assert any("3 values after the candela table" in w for w in p.warnings)


# ----------------------------------------------------------------------------------------------
# Factors
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("version, applied", [("IESNA91", True), ("IESNA:LM-63-1995", True),
                                              ("IESNA:LM-63-2002", True), ("IES:LM-63-2019", False)])
def test_scale_and_the_2019_file_generation_type(version, applied):
    p = read_ies(ies_text(version=version, record1="1 -1 2.5 3 1 1 2 0 0 0", record2="0.8 1.10000 10"))
    assert p.ballast_lamp_factor == 1.1
    expect = 2.5 * 0.8 * (1.1 if applied else 1.0)
    assert p.scale == pytest.approx(expect, rel=1e-15)
    d = np.array([[0.0, 0.0, -1.0]])
    assert p.intensity(d)[0] == pytest.approx(100.0 * expect, rel=1e-14)
    if not applied:
        assert not any("generation type" in w for w in p.warnings)


def test_absolute_photometry_is_normal():
    p = read_ies(ies_text(record1="3 -1 1 3 1 1 2 0 0 0"))
    assert p.absolute_photometry and p.n_lamps == 3 and p.lumens_per_lamp == -1.0 and p.warnings == []
    rel = read_ies(ies_text(record1="1 1200 1 3 1 1 2 0 0 0"))
    assert not rel.absolute_photometry


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------
def _line_of(data: bytes, needle: bytes) -> int:
    return data[: data.index(needle)].count(b"\n") + 1


def _bad(**kw) -> bytes:
    return ies_text(**kw)


BAD_CASES = [
    # (id, data, expected line (int, None, or bytes needle to locate), reason substring)
    ("empty", b"", None, "empty file"),
    ("whitespace", b"  \r\n\n\t\n", None, "empty file"),
    ("header only", b"IESNA:LM-63-2002\n[TEST] x\n[MANUFAC] y\n", 3, "no TILT= line"),
    ("tilt only", b"IESNA:LM-63-2002\n[TEST] x\nTILT=NONE\n", 3, "no photometric data"),
    ("tilt empty", b"IESNA:LM-63-2002\nTILT=\n1 -1 1 2 1 1 2 0 0 0\n", 2, "TILT= has no value"),
    ("truncated table", _bad(candela="100 50"), b"1 -1 1 3 1", "remain up to the end of the file at line 9"),
    ("truncated record 1", b"IESNA:LM-63-2002\nTILT=NONE\n1 -1\n1 3\n", 4,
     "file ends inside number of horizontal angles"),
    ("truncated record 2", b"IESNA:LM-63-2002\nTILT=NONE\n1 -1 1 2 1 1 2 0 0 0\n1 1\n", 3,
     "which needs"),
    ("letters in number", _bad(candela="100 12a.5 0"), b"100 12a.5", "'12a.5' is not a number"),
    ("nan", _bad(candela="100 nan 0"), b"100 nan", "'nan' is not a number"),
    ("inf", _bad(candela="100 inf 0"), b"100 inf", "'inf' is not a number"),
    ("overflow", _bad(candela="100 1e999 0"), b"100 1e999", "out of range"),
    ("negative count", _bad(record1="1 -1 1 -3 1 1 2 0 0 0"), b"1 -1 1 -3", "number of vertical angles must be >= 2"),
    ("fractional count", _bad(record1="1 -1 1 2.5 1 1 2 0 0 0"), b"1 -1 1 2.5", "must be an integer"),
    ("absurd count", _bad(record1="1 -1 1 1000000000 1000000 1 2 0 0 0"), b"1 -1 1 1000000000",
     "more than the limit of 1000000"),
    ("counts beyond tokens", _bad(record1="1 -1 1 3 2 1 2 0 0 0"), b"1 -1 1 3 2", "needs"),
    ("unknown type", _bad(record1="1 -1 1 3 1 4 2 0 0 0"), b"1 -1 1 3 1 4", "unknown photometric type '4'"),
    ("type 1.5", _bad(record1="1 -1 1 3 1 1.5 2 0 0 0"), b"1 -1 1 3 1 1.5", "unknown photometric type"),
    ("non-monotonic V", _bad(vert="0 60 45", candela="1 2 3"), b"0 60 45", "vertical angles must increase strictly"),
    ("repeated H", _bad(horiz="0 90 90", record1="1 -1 1 3 3 1 2 0 0 0", candela="1 2 3 1 2 3 1 2 3"),
     b"0 90 90", "horizontal angles must increase strictly"),
    ("negative multiplier", _bad(record1="1 -1 -2 3 1 1 2 0 0 0"), b"1 -1 -2", "negative candela multiplier"),
    ("negative ballast", _bad(record2="-1 1 10"), b"-1 1 10", "negative ballast factor"),
    ("NUL bytes", b"IESNA:LM-63-2002\nTILT=NONE\n1 -1 1\x00 3 1 1 2 0 0 0\n", 3, "binary data"),
    ("binary garbage", bytes(range(256)) * 4, 1, "binary data"),
    ("Type C H 0..45", _bad(horiz="0 45", record1="1 -1 1 3 2 1 2 0 0 0", candela="1 2 3 1 2 3"),
     b"0 45\n", "unsupported Type C horizontal angle range"),
    ("Type C V below 0", _bad(vert="-10 45 90", candela="1 2 3"), b"-10 45", "outside 0..180"),
    ("Type B H 0..120", _bad(horiz="0 120", record1="1 -1 1 3 2 2 2 0 0 0", candela="1 2 3 1 2 3"),
     b"0 120", "outside -90..90"),
    ("Type B single H", _bad(record1="1 -1 1 3 1 2 2 0 0 0"), b"0\n100", "at least 2 horizontal angles"),
    ("tilt geometry", _bad(tilt="TILT=INCLUDE", tilt_block="7 1 0 1"), b"7 1 0 1", "geometry must be in 1..3"),
    ("tilt count", _bad(tilt="TILT=INCLUDE", tilt_block="1 99999999 0 1"), b"1 99999999",
     "declares 99999999 pairs"),
    ("absurd intensity", _bad(record1="1 -1 1e12 3 1 1 2 0 0 0", candela="1e6 1 0"), b"1e6 1 0", "not plausible"),
]


@pytest.mark.parametrize("case", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_input_raises_with_line_and_reason(case):
    name, data, where, reason = case
    with pytest.raises(IESParseError) as info:
        read_ies(data, name=f"{name}.ies")
    err = info.value
    expected_line = _line_of(data, where) if isinstance(where, bytes) else where
    assert err.line == expected_line, (name, str(err))
    assert reason in err.reason, (name, err.reason)
    assert err.path == f"{name}.ies"
    assert str(err).startswith(f"{name}.ies: ")


def test_absurd_counts_are_rejected_before_allocating():
    data = _bad(record1="1 -1 1 200000 200000 1 2 0 0 0")
    tracemalloc.start()
    try:
        with pytest.raises(IESParseError, match="more than the limit of 1000000"):
            read_ies(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000  # a 200000 x 200000 table would need 320 GB


def test_missing_file_is_a_parse_error(tmp_path):
    with pytest.raises(IESParseError, match="cannot read file") as info:
        read_ies(tmp_path / "nope.ies")
    assert info.value.path == str(tmp_path / "nope.ies") and info.value.line is None


# ----------------------------------------------------------------------------------------------
# make_profile / isotropic_profile
# ----------------------------------------------------------------------------------------------
def test_make_profile_and_isotropic():
    p = make_profile([0, 90], [0, 90], [[1, 2], [3, 4]], candela_multiplier=2.0, keywords={"TEST": "x"},
                     name="mem")
    assert p.version == "LM-63-2002" and p.symmetry == "quadrant" and p.scale == 2.0
    assert p.keywords == [("TEST", "x")] and p.path == "mem" and p.tilt == "NONE"
    iso = isotropic_profile(7.5)
    assert iso.symmetry == "rotational" and iso.candela.tolist() == [[7.5, 7.5]]
    dirs = np.random.default_rng(3).normal(size=(1000, 3))
    assert np.allclose(iso.intensity(dirs), 7.5, rtol=0, atol=1e-12)


@pytest.mark.parametrize("args, kwargs, reason", [
    (([0, 90], [0], [[1, 2, 3]]), {}, "shape"),
    (([0, 90, 45], [0], [[1, 2, 3]]), {}, "increase strictly"),
    (([0, 90], [0], [[1, -2]]), {}, ">= 0"),
    (([0, 90], [0], [[1, np.nan]]), {}, "finite"),
    (([0, 90], [0, 45], [[1, 2], [1, 2]]), {}, "unsupported Type C horizontal"),
    (([0, 90], [0], [[1, 2]]), {"photometric_type": "D"}, "unknown photometric type"),
    (([0, 90], [0], [[1, 2]]), {"candela_multiplier": -1.0}, "candela_multiplier"),
    (([0, 90], [0], [[1, 2]]), {"keywords": [("MORE", "x")]}, "cannot be written"),
])
def test_make_profile_validates(args, kwargs, reason):
    with pytest.raises(IESParseError, match=reason) as info:
        make_profile(*args, name="bad", **kwargs)
    assert info.value.path == "bad" and info.value.line is None


# ----------------------------------------------------------------------------------------------
# Round trip
# ----------------------------------------------------------------------------------------------
def _assert_same_profile(a, b, *, keywords=None, version=None, exclude=()):
    _same_numbers(a, b, exclude)
    assert b.photometric_type == a.photometric_type
    assert b.keywords == (a.keywords if keywords is None else keywords)
    assert b.tilt == a.tilt
    if a.tilt_data is None:
        assert b.tilt_data is None
    else:
        assert b.tilt_data.geometry == a.tilt_data.geometry
        assert np.array_equal(b.tilt_data.angles, a.tilt_data.angles)
        assert np.array_equal(b.tilt_data.factors, a.tilt_data.factors)
    if version:
        assert b.version == version


def test_round_trip_every_shared_file(shared_ies_files, tmp_path):
    for path in shared_ies_files:
        a = read_ies(path)
        out = tmp_path / (path.stem + ".ies")
        write_ies(a, out)
        b = read_ies(out)
        expected_kw = [("OTHER", label) for label in a.labels] + a.keywords
        _assert_same_profile(a, b, keywords=expected_kw, version="LM-63-2002")
        assert b.labels == [] and b.scale == a.scale and b.total_flux() == pytest.approx(a.total_flux(), rel=1e-14)
        raw = out.read_bytes()
        lines = raw.split(b"\r\n")
        assert lines[-1] == b"" and b"\n" not in raw.replace(b"\r\n", b"")
        tilt_at = next(i for i, line in enumerate(lines) if line.startswith(b"TILT="))
        assert max(len(line) + 2 for line in lines[tilt_at:]) <= 256, path.name
        # a second write of the re-read profile is byte-identical (a fixed point)
        out2 = tmp_path / (path.stem + "_2.ies")
        write_ies(b, out2)
        assert out2.read_bytes() == raw
    assert sorted(os.listdir(tmp_path)) == sorted(f"{p.stem}{s}.ies" for p in shared_ies_files for s in ("", "_2"))


def test_round_trip_2019_and_the_ballast_lamp_factor(tmp_path):
    src = read_ies(ies_text(version="IESNA:LM-63-1995", record1="2 500 1.5 3 1 1 1 0.5 -0.25 0.1",
                            record2="0.9 0.8 23.5", header=("[TEST] x", "[LUMINAIRE] a\n[MORE] b")))
    assert src.scale == pytest.approx(1.5 * 0.9 * 0.8, rel=1e-15)
    write_ies(src, tmp_path / "a.ies", version="LM-63-2019")
    text = (tmp_path / "a.ies").read_bytes().decode("utf-8")
    assert text.startswith("IES:LM-63-2019\r\n") and "[LUMINAIRE] a\r\n[MORE] b\r\n" in text
    b = read_ies(tmp_path / "a.ies")
    assert b.version == "LM-63-2019" and b.ballast_lamp_factor == 1.00001
    assert b.candela_multiplier == 1.5 * 0.8 and b.ballast_factor == 0.9
    assert b.scale == pytest.approx(src.scale, rel=1e-15)
    assert np.array_equal(b.candela, src.candela) and b.keywords == [("TEST", "x"), ("LUMINAIRE", "a\nb")]
    assert (b.n_lamps, b.lumens_per_lamp, b.units_type, b.width, b.length, b.height, b.input_watts) == \
        (2, 500.0, 1, 0.5, -0.25, 0.1, 23.5)
    # 2019 -> 2019 keeps the file generation type; 2019 -> 2002 writes 1 so nothing is applied
    accredited = read_ies(ies_text(version="IES:LM-63-2019", record2="1 1.10000 10"))
    write_ies(accredited, tmp_path / "b.ies", version="LM-63-2019")
    assert read_ies(tmp_path / "b.ies").ballast_lamp_factor == 1.1
    write_ies(accredited, tmp_path / "c.ies", version="LM-63-2002")
    c = read_ies(tmp_path / "c.ies")
    assert c.ballast_lamp_factor == 1.0 and c.scale == accredited.scale == 1.0


def test_round_trip_tilt_include_and_exact_floats(tmp_path):
    rng = np.random.default_rng(5)
    v = np.sort(rng.uniform(0, 180, 40))
    v[0], v[-1] = 0.0, 180.0
    h = np.array([0.0, 33.3, 90.0, 123.456789012345, 180.0])
    c = rng.uniform(0, 1e4, size=(5, 40)) ** 1.3
    p = make_profile(v, h, c, candela_multiplier=1 / 3, keywords=[("TEST", "t"), ("NOTE", "\u00e9\nx")])
    p.tilt, p.tilt_data = "INCLUDE", TiltData(3, np.array([0.0, 12.5, 90.0]), np.array([1.0, 1 / 7, 0.5]))
    for version in ("LM-63-2002", "LM-63-2019"):
        write_ies(p, tmp_path / "t.ies", version=version)
        b = read_ies(tmp_path / "t.ies")
        # 2019 from a 2002 profile: the 2nd record-2 value becomes the generation type 1.00001
        exclude = ("ballast_lamp_factor",) if version == "LM-63-2019" else ()
        _assert_same_profile(p, b, version=version, exclude=exclude)
        assert b.ballast_lamp_factor == (1.00001 if exclude else 1.0)
    p.tilt, p.tilt_data = "my.tilt", None
    write_ies(p, tmp_path / "f.ies")
    assert read_ies(tmp_path / "f.ies").tilt == "my.tilt"
    with pytest.raises(ValueError, match="TILT=<filename>"):
        write_ies(p, tmp_path / "g.ies", version="LM-63-2019")
    assert not (tmp_path / "g.ies").exists()
    with pytest.raises(ValueError, match="LM-63-2002 or LM-63-2019"):
        write_ies(p, tmp_path / "g.ies", version="LM-63-1991")
    # LM-63-1995 has the 2002 layout under its own version line
    p.tilt, p.tilt_data = "NONE", None
    write_ies(p, tmp_path / "h.ies", version="LM-63-1995")
    h = read_ies(tmp_path / "h.ies")
    assert h.version == "LM-63-1995" and h.version_line == "IESNA:LM-63-1995"
    _assert_same_profile(p, h, version="LM-63-1995", exclude=())


def test_write_is_atomic(tmp_path, monkeypatch):
    p = isotropic_profile(10.0)
    target = tmp_path / "iso.ies"
    target.write_bytes(b"old contents")
    write_ies(p, target)
    assert read_ies(target).candela.tolist() == [[10.0, 10.0]]
    assert os.listdir(tmp_path) == ["iso.ies"]

    import ies_bake.atomic as ies_mod

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(ies_mod.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        write_ies(isotropic_profile(99.0), target)
    assert read_ies(target).candela.tolist() == [[10.0, 10.0]]  # old file untouched
    assert os.listdir(tmp_path) == ["iso.ies"]  # temp file removed
    assert math.isclose(read_ies(target).total_flux(), 40 * math.pi, rel_tol=1e-12)


def test_angles_crowding_a_symmetry_plane_are_rejected():
    crowded = _bad(horiz="0 90.0002 90.0008", record1="1 -1 1 3 3 1 2 0 0 0", candela="1 2 3 1 2 3 1 2 3")
    with pytest.raises(IESParseError, match="both lie on the 90 degree plane") as info:
        read_ies(crowded)
    assert info.value.line == _line_of(crowded, b"0 90.0002")
    # within the tolerance of the plane, the last angle is that plane
    near = read_ies(_bad(horiz="0 45 90.0004", record1="1 -1 1 3 3 1 2 0 0 0", candela="1 2 3 1 2 3 1 2 3"))
    assert near.symmetry == "quadrant"


def test_label_lines_that_merely_mention_ies_are_not_version_lines():
    p = read_ies(ies_text(version="IES LM63 PHOTOMETRIC REPORT 17", record2="1 0.9 10"))
    assert p.version == "LM-63-1986" and p.labels[0] == "IES LM63 PHOTOMETRIC REPORT 17"
    assert p.scale == pytest.approx(0.9)  # 1986: the ballast-lamp factor applies


def test_a_keyword_of_very_many_more_lines(tmp_path):
    """100,000 [MORE] lines join into one value (each kept, in order); joining them one line at a
    time was quadratic and never finished on a 6 MB header. The text summary shows 20 lines of
    it and says how many more there are; --json keeps every one."""
    from ies_bake.photometry.report import describe, format_text

    n = 100_000
    head = ["IESNA:LM-63-2002", "[TEST] first", *(f"[MORE] part {i}" for i in range(n)), "[LUMCAT] X1"]
    body = ["TILT=NONE", "1 -1 1 3 1 1 2 0 0 0", "1 1 10", "0 45 90", "0", "300 250 100"]
    path = tmp_path / "many.ies"
    path.write_text("\n".join(head + body) + "\n")
    p = read_ies(path)
    assert p.keywords[0][0] == "TEST" and p.keywords[1] == ("LUMCAT", "X1")
    parts = p.keywords[0][1].split("\n")
    assert len(parts) == n + 1 and parts[0] == "first" and parts[-1] == f"part {n - 1}"
    assert parts[1:] == [f"part {i}" for i in range(n)]
    text = format_text(describe(p))
    assert "[TEST] first" in text and "part 18" in text and "part 19\n" not in text
    assert f"... {n + 1 - 20:,} more [MORE] lines" in text and len(text) < 20_000

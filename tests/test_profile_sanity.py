"""Profile sanity warnings: varying poles, negative candela, stated versus integrated lumens;
listed by ``ies info``, reported once per profile by a bake; the demo's profiles have none."""
from __future__ import annotations

import json

import numpy as np
import pytest

from ies_bake import cli
from ies_bake.demo.profiles import DEMO_PROFILES
from ies_bake.photometry import make_profile, read_ies, read_ldt
from ies_bake.photometry.report import describe, format_text
from ies_bake.photometry.sanity import flux_warning, pole_warnings, profile_warnings

from test_ies_parse import ies_text
from test_profile_ldt import SYMMETRIC, ldt_text

V = np.arange(0.0, 180.0 + 1e-9, 10.0)
H = np.arange(0.0, 360.0 + 1e-9, 30.0)


def _table(nadir_spread=0.0, zenith_spread=0.0):
    """cd (nh, nv): 500 at nadir falling to 100 at the zenith, pole rows varied by the spreads."""
    base = 100.0 + 400.0 * np.cos(np.radians(V) / 2) ** 2
    cd = np.tile(base, (H.size, 1))
    wave = np.cos(np.radians(H))
    cd[:, 0] += nadir_spread * wave
    cd[:, -1] += zenith_spread * wave
    cd[-1] = cd[0]  # the 360 plane is the 0 plane
    return cd


def test_varying_nadir_and_zenith_are_flagged_and_consistent_poles_are_not():
    assert pole_warnings(make_profile(V, H, _table())) == []
    nadir = pole_warnings(make_profile(V, H, _table(nadir_spread=50.0)))
    assert len(nadir) == 1 and "nadir (V 0)" in nadir[0] and "from 450 to 550 cd" in nadir[0]
    both = pole_warnings(make_profile(V, H, _table(nadir_spread=50.0, zenith_spread=20.0)))
    assert len(both) == 2 and "zenith (V 180)" in both[1]
    # below the tolerances (1 % of the pole's value, 0.1 % of the peak): rounding, not a star
    assert pole_warnings(make_profile(V, H, _table(nadir_spread=2.0))) == []


def test_type_b_poles_are_the_lateral_angles_90():
    v = np.arange(-90.0, 90.0 + 1e-9, 15.0)
    h = np.arange(0.0, 90.0 + 1e-9, 15.0)
    cd = np.tile(1000.0 * np.cos(np.radians(v)) + 10.0, (h.size, 1))
    cd[-1] = 50.0  # H90 row constant: one direction, one value
    assert pole_warnings(make_profile(v, h, cd, photometric_type="B")) == []
    cd[-1] = 50.0 + 40.0 * np.cos(np.radians(v))
    w = pole_warnings(make_profile(v, h, cd, photometric_type="B"))
    assert len(w) == 1 and "pole H 90" in w[0] and "vertical angle" in w[0]


def test_negative_candela_is_read_as_zero_with_its_line():
    data = ies_text(vert="0 45 90", candela="100 -5 -0.5")
    p = read_ies(data, name="neg.ies")
    assert (p.candela >= 0).all() and p.candela[0].tolist() == [100.0, 0.0, 0.0]
    line = data.decode().splitlines().index("100 -5 -0.5") + 1
    assert any(w.startswith(f"2 negative candela values (first at line {line}), down to -5") for w in p.warnings), p.warnings
    values = [SYMMETRIC[1](0.0, g) for g in np.arange(0.0, 181.0, 5.0)]
    values[3] = -2.0
    ldt = read_ldt(ldt_text(SYMMETRIC[1], 1, values=values), name="neg.ldt")
    assert ldt.candela.min() == 0.0 and any("1 negative candela value" in w for w in ldt.warnings)


def test_stated_lumens_against_the_integral():
    v = np.arange(0.0, 90.0 + 1e-9, 5.0)
    cd = 1000.0 * np.cos(np.radians(v))  # pi x 1000 lm
    flux = np.pi * 1000.0
    assert flux_warning(make_profile(v, [0.0], cd[None])) is None  # absolute photometry: nothing stated
    assert flux_warning(make_profile(v, [0.0], cd[None], lumens_per_lamp=flux)) is None
    over = flux_warning(make_profile(v, [0.0], cd[None], lumens_per_lamp=flux / 1.2))
    assert over is not None and "states 2618.0 lm" in over and ("+19.9 %" in over or "+20.0 %" in over)
    # below the lamps' lumens is the luminaire's efficiency, which LM-63 does not state: quiet
    assert flux_warning(make_profile(v, [0.0], cd[None], lumens_per_lamp=flux / 0.7)) is None


def test_demo_profiles_are_physically_consistent():
    """One value at each pole whatever the azimuth (checked on the interpolant, independently of
    sanity.py), stated lumens = the integral, and no sanity warning at all."""
    az = np.radians(np.arange(0.0, 360.0, 7.0))
    eps = 1e-7
    for name, (build, _) in DEMO_PROFILES.items():
        p = build()
        assert profile_warnings(p) == [], name
        assert p.n_lamps * p.lumens_per_lamp == pytest.approx(p.total_flux(), rel=1e-3), name
        for z in (-1.0, 1.0):  # nadir and zenith of the light frame
            ring = np.stack([eps * np.cos(az), eps * np.sin(az), np.full_like(az, z)], axis=1)
            i = p.intensity(ring)
            assert i.max() - i.min() <= 1e-4 * max(i.max(), 1.0), (name, z)


def test_ies_info_lists_sanity_warnings(tmp_path, capsys):
    from ies_bake.photometry import write_ies

    path = tmp_path / "star.ies"
    write_ies(make_profile(V, H, _table(nadir_spread=50.0)), path)
    assert cli.main(["ies", "info", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert len(d["sanity_warnings"]) == 1 and d["sanity_warnings"][0] in d["warnings"]
    text = format_text(describe(read_ies(path)))
    assert "Warnings:" in text and "nadir (V 0)" in text


def test_bake_warns_once_per_profile(tmp_path, capsys):
    """Two lights share one star-shaped profile, a third has another: two warnings, each once, in
    report.json and on stderr (by the CLI), not on stdout."""
    from ies_bake.scene.gltf_builder import GltfBuilder

    b = GltfBuilder()
    pos = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    mesh = b.add_mesh(pos, np.tile([0, 1, 0], (4, 1)).astype(np.float32), uv, uv,
                      np.array([0, 2, 1, 0, 3, 2], np.uint32))
    star = b.add_ies_profile(make_profile(V, H, _table(nadir_spread=50.0)), embed="file", filename="star.ies")
    other = b.add_ies_profile(make_profile(V, H, _table(zenith_spread=30.0)), embed="file", filename="other.ies")
    down = [0.7071068, 0, 0, 0.7071068]  # -Z of the light onto world -Y
    nodes = [b.add_node(mesh, name="floor")]
    nodes += [b.add_node(translation=(x, 2, 0), rotation=down, light=star) for x in (-0.5, 0.5)]
    nodes.append(b.add_node(translation=(0, 2, 0.5), rotation=down, light=other))
    b.add_scene(nodes)
    b.write(tmp_path / "room.gltf")
    out = tmp_path / "out"
    assert cli.main(["bake", str(tmp_path / "room.gltf"), "-o", str(out), "--resolution", "8", "--samples", "1",
                     "--device", "numpy", "--no-previews", "--inside-rays", "0"]) == 0
    printed = capsys.readouterr()
    report = json.loads((out / "report.json").read_text())
    mine = [w for w in report["warnings"] if "star pattern" in w]
    assert len(mine) == 2, report["warnings"]
    assert sum("'star.ies'" in w for w in mine) == 1 and sum("'other.ies'" in w for w in mine) == 1
    assert sum("star pattern" in line for line in printed.err.splitlines()) == 2
    assert "star pattern" not in printed.out

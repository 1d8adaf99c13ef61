"""photometry_report: describe(), format_text(), plot_polar()."""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from ies_bake.photometry import light_from_photometric, make_profile, read_ies
from ies_bake.photometry.report import PLOT_COLOURS, describe, format_text, plot_polar, polar_figure

REQUIRED_KEYS = {
    "version", "version_line", "photometric_type", "symmetry", "n_vertical", "n_horizontal",
    "vertical_range", "horizontal_range", "n_lamps", "lumens_per_lamp", "absolute_photometry",
    "candela_multiplier", "ballast_factor", "ballast_lamp_factor", "file_generation_type", "scale",
    "peak_cd", "peak_direction", "total_flux_lm", "beam_angle_deg", "field_angle_deg", "tilt",
    "keywords", "warnings", "path",
}


def _from_function(fn, ptype="C", vr=(0.0, 90.0), hr=(0.0, 360.0), vstep=0.25, hstep=5.0, **kw):
    v = np.arange(vr[0], vr[1] + vstep / 2, vstep)
    h = np.arange(hr[0], hr[1] + hstep / 2, hstep)
    vv, hh = np.meshgrid(v, h)
    d = light_from_photometric(vv.ravel(), hh.ravel(), ptype)
    return make_profile(v, h, fn(d).reshape(vv.shape), photometric_type=ptype, **kw)


def test_describe_every_shared_file(shared_ies_files):
    for path in shared_ies_files:
        p = read_ies(path)
        d = describe(p)
        assert REQUIRED_KEYS <= set(d), path.name
        json.dumps(d)  # plain values only
        assert d["total_flux_lm"] == p.total_flux() and d["scale"] == p.scale
        assert d["peak_cd"] == pytest.approx(p.candela.max() * p.scale, rel=1e-15)
        pk = d["peak_direction"]
        assert p.intensity(np.array([pk["light_frame"]]))[0] == pytest.approx(d["peak_cd"], rel=1e-9)
        assert d["n_vertical"] == p.vertical_angles.size and d["horizontal_range"] == \
            [p.horizontal_angles[0], p.horizontal_angles[-1]]
        assert d["absolute_photometry"] == (p.lumens_per_lamp == -1)
        assert d["file_generation_type"] is None  # no 2019 files among the samples
        assert d["keywords"] == [list(kv) for kv in p.keywords] and d["path"] == str(path)
        text = format_text(d)
        assert f"{p.total_flux():.1f} lm" in text and p.version in text and f"symmetry {p.symmetry}" in text


def test_file_generation_type_is_decoded_for_2019_only():
    p = make_profile([0, 90], [0], [[10.0, 0.0]])
    p.version, p.ballast_lamp_factor = "LM-63-2019", 1.10100
    d = describe(p)
    assert d["file_generation_type"] == "accredited lab, lumen scaled" and d["scale"] == 1.0
    assert "accredited lab, lumen scaled, not applied" in format_text(d)
    p.ballast_lamp_factor = 1.00010
    assert describe(p)["file_generation_type"] == "computer simulation"
    p.version = "LM-63-2002"
    assert describe(p)["file_generation_type"] is None and describe(p)["scale"] == pytest.approx(1.0001)


@pytest.mark.parametrize("m", [2.0, 8.0, 30.0])
def test_beam_and_field_angles_of_a_cos_power_beam(m):
    """I = I0 cos^m(V): the 50 % and 10 % points are at acos(0.5^(1/m)) and acos(0.1^(1/m))."""
    p = _from_function(lambda d: 1000.0 * np.clip(-d[:, 2], 0, None) ** m, hr=(0.0, 0.0))
    d = describe(p)
    beam = 2 * math.degrees(math.acos(0.5 ** (1 / m)))
    field = 2 * math.degrees(math.acos(0.1 ** (1 / m)))
    assert d["beam_angle_deg"] == pytest.approx(beam, abs=0.05)
    assert d["field_angle_deg"] == pytest.approx(field, abs=0.05)
    assert d["peak_direction"]["vertical_deg"] == 0.0 and d["peak_direction"]["light_frame"] == [0, 0, -1]


def test_beam_angle_is_the_mean_of_the_two_planes():
    """An elliptical beam, wider along X (the C90-C270 plane) than along Y (C0-C180)."""
    sx, sy = 0.35, 0.15

    def ellipse(d):
        return np.where(d[:, 2] < 0, 500.0 * np.exp(-0.5 * ((d[:, 0] / sx) ** 2 + (d[:, 1] / sy) ** 2)), 0.0)

    p = _from_function(ellipse)
    d = describe(p)
    k = math.sqrt(2 * math.log(2))
    c0 = 2 * math.degrees(math.asin(sy * k))
    c90 = 2 * math.degrees(math.asin(sx * k))
    assert d["beam_angle_planes_deg"]["C0-C180"] == pytest.approx(c0, abs=0.05)
    assert d["beam_angle_planes_deg"]["C90-C270"] == pytest.approx(c90, abs=0.05)
    assert d["beam_angle_deg"] == pytest.approx(0.5 * (c0 + c90), abs=0.05)
    # an isotropic source never falls to 50 %
    iso = describe(make_profile([0, 180], [0], [[3.0, 3.0]]))
    assert iso["beam_angle_deg"] is None and iso["total_flux_lm"] == pytest.approx(12 * math.pi)


def test_format_text_lists_keywords_tilt_and_warnings(shared_ies_files):
    p = read_ies(next(f for f in shared_ies_files if "TILT_TEST" in f.name))
    text = format_text(describe(p))
    assert "TILT:        INCLUDE (geometry 1, 4 angles)" in text
    assert "[LUMINAIRE] TILT=INCLUDE Test Fixture" in text
    radiance = format_text(describe(read_ies(next(f for f in shared_ies_files if "examp1" in f.name))))
    assert "Warnings:" in radiance and "IESNA95" in radiance and "Labels:" in radiance


def test_polar_figure_contents():
    p = _from_function(lambda d: 800.0 * np.clip(-d[:, 2], 0, None) ** 4, name="beam.ies")
    fig = polar_figure(p)
    ax = fig.axes[0]
    assert ax.get_theta_offset() == pytest.approx(-math.pi / 2) or \
        ax.get_theta_offset() == pytest.approx(3 * math.pi / 2)  # zero at the bottom: nadir down
    assert ax.get_theta_direction() == 1
    lines = ax.get_lines()
    assert [ln.get_label() for ln in lines] == ["C0-C180", "C90-C270"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["C0-C180", "C90-C270"]
    theta, r = lines[0].get_data()
    # the curve is the intensity along the C0-C180 plane: gamma = theta, d = (0, sin g, -cos g)
    d = np.stack([np.zeros_like(theta), np.sin(theta), -np.cos(theta)], axis=1)
    assert np.allclose(r, p.intensity(d), rtol=1e-12, atol=1e-9)
    title = fig._suptitle.get_text()
    assert "beam.ies" in title and f"{p.total_flux():.1f} lm" in title
    assert any(lbl.get_text().endswith(" cd") for lbl in ax.get_yticklabels())


def _red_centroid(png):
    import matplotlib.image

    img = matplotlib.image.imread(png)[..., :3]
    target = np.array([int(PLOT_COLOURS[0][i:i + 2], 16) / 255 for i in (1, 3, 5)])
    ys, xs = np.nonzero(np.abs(img - target).max(axis=2) < 0.08)
    assert ys.size > 50
    return xs.mean() / img.shape[1], ys.mean() / img.shape[0]


def test_plot_polar_writes_png_atomically_nadir_down(tmp_path):
    # beams wider along Y than X, so the C0-C180 (red) curve lies outside the C90-C270 one
    def beam(d, sign):
        return np.where(sign * d[:, 2] > 0, 800.0 * np.exp(-(d[:, 0] / 0.1) ** 2 - (d[:, 1] / 0.6) ** 2), 0.0)

    down = _from_function(lambda d: beam(d, -1.0), name="down.ies")
    up = _from_function(lambda d: beam(d, 1.0), vr=(90.0, 180.0), name="up.ies")
    # lit only towards the C0 half-plane (light-frame +Y)
    c0 = _from_function(lambda d: 800.0 * np.clip(d[:, 1], 0, None) ** 4, name="c0.ies")
    out = {}
    for prof in (down, up, c0):
        path = tmp_path / (prof.path + ".png")
        assert plot_polar(prof, path) == str(path)
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        out[prof.path] = _red_centroid(path)
    assert sorted(os.listdir(tmp_path)) == ["c0.ies.png", "down.ies.png", "up.ies.png"]  # no temp files
    assert out["down.ies"][1] - out["up.ies"][1] > 0.2  # image rows grow downwards: nadir at the bottom
    assert out["c0.ies"][0] - out["down.ies"][0] > 0.1  # C0 drawn on the right

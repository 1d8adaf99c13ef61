"""OUT/report.html and OUT/grids/ as a user gets them from the CLI: the files, the CSV against
report.json, bad grids.json files, and the page in headless Chromium (it loads from file:// with
nothing else, shows one isolux image per grid, and every number on it equals report.json's)."""
from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from ies_bake import read_exr

GRIDS = {"grids": [
    {"name": "desk", "origin": [-0.6, 0.76, -0.4], "u": [1, 0, 0], "v": [0, 0, 1], "size": [1.2, 0.8],
     "spacing": 0.1, "normal": [0, 1, 0]},
    {"name": "north_wall", "origin": [-2.5, 0.2, -2.49], "u": [1, 0, 0], "v": [0, 1, 0], "size": [5.0, 2.4],
     "spacing": [0.25, 0.2], "normal": [0, 0, 1]},
]}


def run(*args):
    return subprocess.run([sys.executable, "-m", "ies_bake.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    d = tmp_path_factory.mktemp("report_html")
    (d / "grids.json").write_text(json.dumps(GRIDS))
    out = d / "out"
    r = run("demo", "-o", out, "--texel-density", "8", "--samples", "1", "--bounces", "0", "--no-viewer",
            "--work-plane", "0.8", "--grids", d / "grids.json")
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "report.json").read_text())


def test_grid_files_agree_with_report_json(baked):
    out, report = baked
    names = [g["name"] for g in report["grids"]]
    assert names == ["work_plane", "desk", "north_wall"]
    for g in report["grids"]:
        rows = list(csv.DictReader(io.StringIO((out / "grids" / f"{g['name']}.csv").read_text())))
        assert len(rows) == g["rows"] * g["cols"]
        lux = np.array([float(r["lux"]) for r in rows])
        assert float(lux.mean()) == pytest.approx(g["lux_avg"], rel=1e-12)
        assert float(lux.min()) == g["lux_min"] and float(lux.max()) == g["lux_max"]
        assert g["lux_avg"] > 0 and g["u0"] == pytest.approx(g["lux_min"] / g["lux_avg"])
        assert g["ud"] == pytest.approx(g["lux_min"] / g["lux_max"])
        first = np.array([float(rows[0][k]) for k in "xyz"])
        assert np.allclose(first, g["origin"])          # world metres, point (0, 0) first
        img = read_exr(out / "grids" / f"{g['name']}.exr")
        assert img.rgb.shape == (g["rows"], g["cols"], 3)
        y = img.rgb.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
        assert np.allclose(y.reshape(-1), lux, rtol=1e-6)
        assert (out / "grids" / f"{g['name']}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    desk = report["grids"][1]
    assert (desk["cols"], desk["rows"]) == (13, 9) and desk["normal"] == [0.0, 1.0, 0.0] and desk["lux_avg"] > 0
    for inst in report["instances"]:
        assert inst["area_m2"] > 0 and inst["u0"] == pytest.approx(inst["lux_min"] / inst["lux_avg"])


def test_bad_grids_file_exits_2_naming_file_and_pointer(tmp_path):
    bad = tmp_path / "g.json"
    bad.write_text(json.dumps({"grids": [{"name": "a", "origin": [0, 0, 0], "u": [1, 0, 0], "v": [0, 0, 1],
                                          "size": [1, "x"]}]}))
    r = run("demo", "-o", tmp_path / "o", "--grids", bad)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(bad) in r.stderr and "/grids/0/size/1" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
    r = run("demo", "-o", tmp_path / "o", "--grid-spacing", "0")
    assert r.returncode == 2 and "--grid-spacing" in r.stderr


def test_no_report_html_flag(tmp_path):
    r = run("demo", "-o", tmp_path / "o", "--texel-density", "4", "--samples", "1", "--bounces", "0",
            "--no-viewer", "--no-previews", "--no-report-html")
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "o" / "report.html").exists() and not (tmp_path / "o" / "grids").exists()


def test_report_html_is_self_contained(baked):
    out, report = baked
    text = (out / "report.html").read_text()
    for attr in ("src=", "href="):
        for part in text.split(attr)[1:]:
            assert part[1:].startswith("data:"), part[:40]      # nothing fetched: inline images only
    assert "<script" not in text


def test_report_html_in_chromium_matches_report_json(baked):
    from cdp_browser import Chromium, chromium_or_skip

    exe = chromium_or_skip()
    out, report = baked
    with Chromium(exe, width=1100, height=900) as b:
        b.navigate((out / "report.html").as_uri())
        page = b.evaluate("""new Promise(done => {
            const read = () => {
              const imgs = [...document.querySelectorAll('img.isolux')];
              if (document.readyState !== 'complete' || !imgs.every(i => i.complete)) return setTimeout(read, 50);
              const cells = el => Object.fromEntries([...el.querySelectorAll('td[data-value]')]
                    .map(td => [td.dataset.key, [Number(td.dataset.value), td.textContent]]));
              done({
                images: imgs.map(i => [i.closest('section').dataset.grid, i.naturalWidth, i.naturalHeight]),
                grids: Object.fromEntries([...document.querySelectorAll('section.grid')].map(s => [s.dataset.grid, cells(s)])),
                surfaces: Object.fromEntries([...document.querySelectorAll('tr[data-instance]')]
                    .map(r => [r.dataset.instance, cells(r)])),
                luminaires: document.querySelectorAll('#luminaires-table tr').length - 1,
                polar: document.querySelectorAll('#luminaires-table svg polygon').length,
                warnings: [...document.querySelectorAll('li.warning')].map(li => li.textContent),
              });
            };
            read();
        })""")
    assert [i[0] for i in page["images"]] == [g["name"] for g in report["grids"]]
    assert all(w > 100 and h > 100 for _, w, h in page["images"])       # decoded PNGs
    for g in report["grids"]:
        cells = page["grids"][g["name"]]
        for key in ("lux_avg", "u0", "lux_min", "lux_max", "ud"):
            value, shown = cells[key]
            assert value == g[key]                       # exact (repr round trip)
            assert float(shown) == pytest.approx(g[key], rel=5e-3, abs=5e-4)
    for inst in report["instances"]:
        cells = page["surfaces"][inst["name"]]
        for key in ("area_m2", "lux_avg", "lux_min", "lux_max", "u0"):
            assert cells[key][0] == inst[key]
    profiles = {os.path.basename(l["name"]) for l in report["lights"]}
    assert 1 <= page["luminaires"] <= len(profiles) and page["polar"] == 2 * page["luminaires"]
    assert page["warnings"] == report["warnings"]


def test_luminaire_schedule_names_embedded_profiles(baked):
    """The demo embeds its profiles as bufferViews: the schedule names each by its EXT_lights_ies
    entry's name (as --light-groups by-profile does), not by "bufferView N"."""
    from ies_bake import load_scene
    from ies_bake.analysis.report_html import luminaire_schedule

    out, _ = baked
    scene = load_scene(out / "demo_room.glb")
    entries = scene.asset.json["extensions"]["EXT_lights_ies"]["lights"]
    rows = luminaire_schedule(scene)
    assert [r["profile"] for r in rows] == [entries[k]["name"] for k in sorted({l.profile_key for l in scene.lights})]
    assert sum(r["count"] for r in rows) == len(scene.lights)
    html = (out / "report.html").read_text()
    assert "bufferView" not in html and all(f">{r['profile']}<" in html for r in rows)


def test_report_json_lists_the_analysis_files(baked):
    """report.json's outputs name report.html and every grids/ file, and each grid names its own."""
    out, report = baked
    outs = report["outputs"]
    assert outs["report_html"] == str(out / "report.html") and (out / "report.html").is_file()
    on_disk = sorted(str(p) for p in (out / "grids").iterdir())
    assert sorted(outs["grids"]) == on_disk and len(on_disk) == 3 * len(report["grids"])
    for g in report["grids"]:
        assert g["files"] == {ext: f"grids/{g['name']}.{ext}" for ext in ("csv", "exr", "png")}
        assert all((out / rel).is_file() for rel in g["files"].values())


def test_dark_grid_points_are_counted_and_warned(baked):
    """The demo's 0.8 m work plane passes through furniture: its points inside a box read 0 lx
    (shadowed from every light, as a light meter there would be). report.json counts them and
    warns, since they set Emin, U0 and Ud to 0; the points are the ones inside a box's bounds
    (here one inside box_3, one on its face)."""
    from ies_bake import load_scene

    out, report = baked
    g = report["grids"][0]
    assert g["name"] == "work_plane"
    rows = list(csv.DictReader(io.StringIO((out / "grids" / "work_plane.csv").read_text())))
    pts = np.array([[float(r[k]) for k in "xyz"] for r in rows])
    dark = np.array([float(r["lux"]) == 0.0 for r in rows])
    scene = load_scene(out / "demo_room.glb")
    inside = np.zeros(len(rows), bool)
    for inst in scene.instances:
        if inst.name.startswith("box"):
            p = inst.positions.astype(np.float64) + scene.origin
            inside |= np.all((pts >= p.min(axis=0)) & (pts <= p.max(axis=0)), axis=1)     # faces included
    assert inside.any() and np.array_equal(dark, inside)
    assert g["points_dark"] == int(dark.sum()) and g["lux_min"] == 0.0 and g["u0"] == 0.0
    lines = [w for w in report["warnings"] if w.startswith("grid 'work_plane'")]
    assert len(lines) == 1 and f"{int(dark.sum())} of {len(rows)} points read 0 lx" in lines[0]
    assert all(gr["points_dark"] == 0 for gr in report["grids"][1:])
    assert not [w for w in report["warnings"] if w.startswith("grid 'desk'")]

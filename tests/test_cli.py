"""The CLI as a user runs it: exit codes, one-line errors without tracebacks, JSON output."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ies_bake.photometry import make_profile, write_ies


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ies_bake.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


@pytest.fixture()
def profile_file(tmp_path):
    v = np.linspace(0, 90, 19)
    cd = 1000 * np.cos(np.radians(v)) ** 2
    p = tmp_path / "down.ies"
    write_ies(make_profile(v, [0.0], cd[None]), p)
    return p


def test_ies_info_json(profile_file):
    r = run("ies", "info", profile_file, "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    # cos^2 over the lower hemisphere: flux = 2 pi I0 / 3
    assert d["total_flux_lm"] == pytest.approx(2 * np.pi * 1000 / 3, rel=2e-3)
    assert d["peak_cd"] == pytest.approx(1000)
    assert d["photometric_type"] == "C" and d["version"] == "LM-63-2002"
    # cos^2 falls to 50 % at 45 deg: full beam angle 90 deg
    assert d["beam_angle_deg"] == pytest.approx(90, abs=1.0)


def test_ies_info_text_and_plot(profile_file, tmp_path):
    png = tmp_path / "polar.png"
    r = run("ies", "info", profile_file, "--plot", png)
    assert r.returncode == 0, r.stderr
    assert "lm" in r.stdout and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("content", [b"", b"IESNA:LM-63-2002\n[TEST] x\n", b"\x00\x01\x02garbage"])
def test_bad_ies_exits_2_with_one_line(tmp_path, content):
    bad = tmp_path / "bad.ies"
    bad.write_bytes(content)
    r = run("ies", "info", bad)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.ies" in lines[0]


def test_missing_file_exits_2(tmp_path):
    r = run("ies", "info", tmp_path / "nope.ies")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "nope.ies" in r.stderr


def test_bad_scene_exits_2_with_pointer(tmp_path):
    bad = tmp_path / "bad.gltf"
    bad.write_text(json.dumps({"asset": {"version": "2.0"}, "nodes": [{"extensions": {"EXT_lights_ies": {"light": 3}}}],
                               "scenes": [{"nodes": [0]}], "scene": 0,
                               "extensions": {"EXT_lights_ies": {"lights": []}}}))
    r = run("bake", bad, "-o", tmp_path / "out")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert "bad.gltf" in r.stderr and "/nodes/0/extensions/EXT_lights_ies/light" in r.stderr


@pytest.mark.parametrize("option, value", [("--samples", "0"), ("--texel-density", "inf"),
                                           ("--texel-density", "1e308"), ("--texel-density", "nan"),
                                           ("--shadow-bias", "inf"), ("--shadow-bias", "nan")])
def test_bad_option_exits_2(tmp_path, option, value):
    """Refused before any work, naming the option (an infinite density once reached the layout
    as an internal error; an infinite bias ran the whole bake and failed on the report)."""
    r = run("bake", tmp_path / "x.glb", "-o", tmp_path / "o", option, value)
    assert r.returncode == 2 and option in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_devices_lists_pocl():
    r = run("devices")
    assert r.returncode == 0 and "Portable Computing Language" in r.stdout

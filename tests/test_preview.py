"""PNG previews: valid files of the expected size, monotone tone mapping, informative lux map."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ies_bake.outputs.colormap import INFERNO
from ies_bake.outputs.preview import colour_index, lux_scale, srgb8, tonemap, write_previews


def imread(path):
    """float RGB in [0, 1] (as matplotlib's imread gave for 8-bit PNGs)."""
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), np.float64) / 255.0


def _ramp(H=24, W=32, scale=100.0):
    lux = np.tile(np.linspace(0.0, 1.0, W, dtype=np.float32) * scale, (H, 1))
    rgb = np.repeat(lux[..., None], 3, axis=2)
    cov = np.ones((H, W), np.float32)
    cov[:, :3] = 0.0                                        # uncovered gutter on the left
    return rgb, cov


def test_files_exist_and_are_valid_pngs_of_expected_size(tmp_path):
    rgb, cov = _ramp()
    paths = write_previews(tmp_path / "out", "floor", rgb, cov)
    assert [p.name for p in paths] == ["floor.png", "floor.lux.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    tm = imread(paths[0])
    assert tm.shape[:2] == (24, 32)
    lux = imread(paths[1])
    assert lux.shape[:2] == (480, 640)
    assert not [p for p in (tmp_path / "out").iterdir() if p.suffix == ".tmp"]


def test_matplotlib_is_never_imported(tmp_path):
    code = ("import sys, numpy as np; from ies_bake.outputs.preview import write_previews; "
            f"write_previews({str(tmp_path)!r}, 'p', np.ones((4, 4, 3)), np.ones((4, 4))); "
            "assert 'matplotlib' not in sys.modules, 'matplotlib imported'")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr


def test_tonemap_is_monotone_and_uncovered_is_grey():
    rgb, cov = _ramp()
    out = tonemap(rgb, cov)
    assert out.dtype == np.uint8
    row = out[5, 3:, 0].astype(int)
    assert np.all(np.diff(row) >= 0) and row[-1] > row[0]
    assert np.all(out[:, :3] == 38)
    # exposure: the 99th percentile of covered luminance maps to ~0.8 -> sRGB ~ 231
    y = rgb[..., 0][cov > 0]
    p99 = np.percentile(y, 99)
    idx = np.argmin(np.abs(rgb[5, 3:, 0] - p99)) + 3
    lin = 0.8
    expect = 255 * (1.055 * lin ** (1 / 2.4) - 0.055)
    assert abs(int(out[5, idx, 0]) - expect) <= 4
    # brighter input texels are brighter within one image (same exposure)
    two = np.ones((1, 2, 3), np.float32)
    two[0, 1] *= 3
    t2 = tonemap(two, np.ones((1, 2), np.float32))
    assert np.all(t2[0, 1] > t2[0, 0])
    # hue kept: a red texel stays red
    red = tonemap(np.array([[[5.0, 0.0, 0.0], [1.0, 1.0, 1.0]]], np.float32), np.ones((1, 2)))
    assert red[0, 0, 0] > 0 and red[0, 0, 1] == 0 and red[0, 0, 2] == 0


def test_false_colour_differs_between_dark_and_bright(tmp_path):
    rgb, cov = _ramp(scale=10.0)
    dark = rgb.copy()
    dark[:, 16:] = 1.0
    write_previews(tmp_path, "a", rgb, cov)
    write_previews(tmp_path, "b", dark, cov)
    a, b = imread(tmp_path / "a.lux.png"), imread(tmp_path / "b.lux.png")
    assert a.shape == b.shape
    assert np.abs(a - b).mean() > 0.005


def test_log_scale_for_high_dynamic_range_and_empty_maps(tmp_path):
    H, W = 16, 16
    lux = np.geomspace(0.01, 1e4, H * W, dtype=np.float32).reshape(H, W)
    rgb = np.repeat(lux[..., None], 3, axis=2)
    paths = write_previews(tmp_path, "hdr", rgb, np.ones((H, W), np.float32))
    assert imread(paths[1]).shape[:2] == (480, 640)
    # all-uncovered and all-zero lightmaps still render
    write_previews(tmp_path, "empty", np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.float32))
    write_previews(tmp_path, "zero", np.zeros((4, 4, 3), np.float32), np.ones((4, 4), np.float32))
    assert np.all(imread(tmp_path / "empty.png")[..., :3] == pytest.approx(38 / 255))


def test_rejects_bad_input(tmp_path):
    rgb, cov = _ramp()
    with pytest.raises(ValueError):
        write_previews(tmp_path, "x", rgb[..., 0], cov)
    with pytest.raises(ValueError):
        write_previews(tmp_path, "x", rgb, cov[:, :5])
    with pytest.raises(ValueError):
        write_previews(tmp_path, "../x", rgb, cov)


def test_colour_lookup_matches_matplotlib():
    """The stored table and the vectorised lookup give matplotlib's inferno colours (linear and
    log scales), to the 8-bit rounding."""
    mpl = pytest.importorskip("matplotlib")
    from matplotlib import colors

    cmap = mpl.colormaps["inferno"]
    values = np.r_[np.geomspace(0.05, 5e3, 997), 0.0, 5e3]
    for scale, vmin, vmax, norm in [("linear", 0.0, 5e3, colors.Normalize(0.0, 5e3)),
                                    ("log", 0.05, 5e3, colors.LogNorm(0.05, 5e3))]:
        shown = np.maximum(values, vmin) if scale == "log" else values   # zeros sit at the bottom, not "bad"
        want = np.rint(cmap(norm(shown))[:, :3] * 255)
        idx = colour_index(values, scale, vmin, vmax)
        off = np.abs(INFERNO[idx].astype(float) - want).max(axis=1) > 1
        assert off.sum() <= 2, scale                  # values on a row boundary (float rounding of log) ...
        for i in np.flatnonzero(off):                 # ... take the neighbouring row
            assert min(np.abs(INFERNO[j].astype(float) - want[i]).max() for j in (idx[i] - 1, idx[i] + 1)) <= 1
    lux = np.geomspace(0.01, 1e4, 400).reshape(20, 20)
    assert lux_scale(lux, np.ones(lux.shape, bool))[0] == "log"
    assert lux_scale(np.linspace(1, 10, 400).reshape(20, 20), np.ones((20, 20), bool)) == ("linear", 0.0, 10.0)


def test_srgb_table_matches_the_transfer_function():
    lin = np.r_[np.random.default_rng(3).random(200_000), np.linspace(0, 1, 10_001)].astype(np.float32)
    x = lin.astype(np.float64)
    want = np.rint(255 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055))
    diff = np.abs(srgb8(lin).astype(float) - want)
    assert diff.max() <= 1 and (diff > 0).mean() < 1e-4      # off by one only at float32-rounded edges


def _tonemap_reference(rgb, cov):
    """The tone map written straight from its definition, float64 throughout: exposure k puts the
    99th percentile (np.percentile) of the covered luminance at Reinhard's 0.8, each texel's RGB
    is scaled by k / (1 + k Y), clipped, and encoded as rint(255 * sRGB); uncovered texels 38."""
    lin = np.nan_to_num(np.asarray(rgb, np.float64), nan=0.0, posinf=0.0, neginf=0.0).clip(0.0, None)
    y = lin @ np.array([0.2126, 0.7152, 0.0722])
    covered = cov > 0
    p99 = np.percentile(y[covered], 99)
    k = 4.0 / p99
    v = np.clip(lin * (k / (1.0 + k * y))[..., None], 0.0, 1.0)
    srgb = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    out = np.rint(255.0 * srgb).astype(np.uint8)
    out[~covered] = 38
    return out


def test_tonemap_in_chunks_matches_the_definition_across_chunk_boundaries(monkeypatch):
    """Chunks of 1000 texels over a 61 x 47 map (2,867 texels: two whole chunks and a tail), with
    non-finite and negative values: within one 8-bit step of the float64 definition everywhere,
    and the same bits as one chunk holding the whole map."""
    import ies_bake.outputs.preview as preview

    rng = np.random.default_rng(7)
    rgb = (rng.random((61, 47, 3)) ** 3 * 800).astype(np.float32)
    rgb[3, 4, 0], rgb[10, 11, 1], rgb[20, 30, 2] = np.nan, np.inf, -5.0
    cov = (rng.random((61, 47)) > 0.2).astype(np.float32)
    whole = tonemap(rgb, cov)
    monkeypatch.setattr(preview, "_TONEMAP_CHUNK", 1000)
    chunked = preview.tonemap(rgb, cov)
    assert np.array_equal(chunked, whole)
    diff = np.abs(chunked.astype(int) - _tonemap_reference(rgb, cov).astype(int))
    assert diff.max() <= 1 and (diff == 0).mean() > 0.98

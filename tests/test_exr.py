"""EXR write/read: exact round trip, half precision, attributes, atomic writes, contiguity."""
from __future__ import annotations

import os

import numpy as np
import OpenEXR
import pytest

import ies_bake.outputs.exr as exr
from ies_bake.errors import BakeError, IesBakeError
from ies_bake.outputs.exr import read_exr, write_exr


def _lightmap(H=13, W=17, seed=0):
    rng = np.random.default_rng(seed)
    rgb = (rng.lognormal(3.0, 1.5, (H, W, 3))).astype(np.float32)
    alpha = rng.uniform(0, 1, (H, W)).astype(np.float32)
    return rgb, alpha


def test_float32_round_trip_is_exact(tmp_path):
    rgb, alpha = _lightmap()
    p = tmp_path / "lm.exr"
    write_exr(p, rgb, alpha)
    img = read_exr(p)
    assert img.rgb.dtype == np.float32 and img.rgb.shape == rgb.shape
    assert np.array_equal(img.rgb, rgb)
    assert np.array_equal(img.alpha, alpha)
    assert img.header["compression"] == OpenEXR.ZIP_COMPRESSION
    names = sorted(c.name for c in img.header["channels"])
    assert names == ["A", "B", "G", "R"]
    raw = OpenEXR.File(str(p), separate_channels=True).channels()
    assert all(raw[c].pixels.dtype == np.float32 for c in "RGBA")
    assert not list(tmp_path.glob("*.tmp"))


def test_no_alpha_gives_exactly_rgb_channels(tmp_path):
    rgb, _ = _lightmap()
    write_exr(tmp_path / "a.exr", rgb)
    img = read_exr(tmp_path / "a.exr")
    assert img.alpha is None
    assert sorted(c.name for c in img.header["channels"]) == ["B", "G", "R"]


def test_half_within_half_precision(tmp_path):
    rgb, alpha = _lightmap()
    rgb[0, 0] = [1e6, -1e6, 7.0]                      # beyond half range: clamped, not inf
    p = tmp_path / "h.exr"
    write_exr(p, rgb, alpha, half=True)
    raw = OpenEXR.File(str(p), separate_channels=True).channels()
    assert raw["R"].pixels.dtype == np.float16
    img = read_exr(p)
    ok = np.abs(rgb) < 65504
    # half has an 11-bit significand: relative error <= 2^-11 for normal numbers
    rel = np.abs(img.rgb[ok] - rgb[ok]) / np.maximum(np.abs(rgb[ok]), 6.1e-5)
    assert rel.max() <= 2.0 ** -11
    assert np.abs(img.alpha - alpha).max() <= 2.0 ** -11
    assert img.rgb[0, 0].tolist() == [65504.0, -65504.0, 7.0]
    assert img.rgb.dtype == np.float32


def test_attributes_round_trip(tmp_path):
    rgb, _ = _lightmap(4, 5)
    attrs = {"units": "lux", "version": "0.1.0", "samples": 4, "exposure": 0.1,
             "big": 2 ** 40, "flag": True, "settings": {"padding": 2, "half": False},
             "lights": [{"name": "a", "multiplier": 1.5}], "none": None}
    write_exr(tmp_path / "m.exr", rgb, attributes=attrs)
    img = read_exr(tmp_path / "m.exr")
    assert img.attributes == attrs
    assert isinstance(img.attributes["exposure"], float) and img.attributes["exposure"] == 0.1
    # plain strings and int32 stay native EXR attributes, readable by any tool
    assert img.header["ies_bake:units"] == "lux"
    assert img.header["ies_bake:samples"] == 4


def test_non_contiguous_views_are_written_correctly(tmp_path):
    rgb, alpha = _lightmap(16, 12)
    big = np.zeros((32, 12, 6), np.float32)
    big[::2, :, ::2] = rgb
    view = big[::2, :, ::2]                          # strided in two axes
    assert not view.flags.c_contiguous
    flipped = rgb[::-1]
    write_exr(tmp_path / "v.exr", view, alpha.T.copy().T)
    write_exr(tmp_path / "f.exr", flipped, alpha[::-1])
    assert np.array_equal(read_exr(tmp_path / "v.exr").rgb, rgb)
    f = read_exr(tmp_path / "f.exr")
    assert np.array_equal(f.rgb, rgb[::-1]) and np.array_equal(f.alpha, alpha[::-1])
    f64 = read_exr(tmp_path / "f.exr")
    write_exr(tmp_path / "d.exr", rgb.astype(np.float64))  # float64 input is converted
    assert np.array_equal(read_exr(tmp_path / "d.exr").rgb, rgb)
    assert f64.rgb.flags.c_contiguous


def test_failed_write_leaves_no_file_and_keeps_the_old_one(tmp_path, monkeypatch):
    rgb, _ = _lightmap(4, 4)
    target = tmp_path / "lm.exr"
    real = OpenEXR.File

    class Exploding:
        def __init__(self, *a, **k):
            self._f = real(*a, **k)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def write(self, name):
            with open(name, "wb") as fh:
                fh.write(b"partial garbage")
            raise RuntimeError("disk full")

    monkeypatch.setattr(OpenEXR, "File", Exploding)
    with pytest.raises(OSError, match="disk full"):
        write_exr(target, rgb)
    assert not target.exists()
    assert os.listdir(tmp_path) == []
    monkeypatch.setattr(OpenEXR, "File", real)
    write_exr(target, rgb)
    before = target.read_bytes()
    monkeypatch.setattr(OpenEXR, "File", Exploding)
    with pytest.raises(OSError):
        write_exr(target, rgb * 2)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["lm.exr"]


def test_bad_files_raise_bake_error(tmp_path):
    with pytest.raises(BakeError, match="not found"):
        read_exr(tmp_path / "missing.exr")
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"this is not an exr file at all")
    with pytest.raises(IesBakeError) as e:
        read_exr(junk)
    assert str(junk) in str(e.value)
    only_y = tmp_path / "y.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION},
                 {"Y": np.zeros((3, 3), np.float32)}).write(str(only_y))
    with pytest.raises(BakeError, match="missing channel"):
        read_exr(only_y)


def test_rejects_bad_shapes_and_attributes(tmp_path):
    with pytest.raises(ValueError):
        write_exr(tmp_path / "x.exr", np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError):
        write_exr(tmp_path / "x.exr", np.zeros((4, 4, 3), np.float32), np.zeros((4, 5), np.float32))
    with pytest.raises(ValueError, match="obj"):
        write_exr(tmp_path / "x.exr", np.zeros((4, 4, 3), np.float32), attributes={"obj": object()})
    assert not (tmp_path / "x.exr").exists()
    assert exr.PREFIX == "ies_bake:"


def test_layers_round_trip_beside_rgb(tmp_path):
    rng = np.random.default_rng(3)
    rgb = rng.random((5, 7, 3), dtype=np.float32)
    direct = rng.random((5, 7, 3), dtype=np.float32)
    indirect = rgb - direct
    path = tmp_path / "layers.exr"
    exr.write_exr(path, rgb, np.ones((5, 7), np.float32), layers={"direct": direct, "indirect": indirect,
                                                                   "group.desk": direct * 0.5})
    img = exr.read_exr(path)
    assert sorted(img.layers) == ["direct", "group.desk", "indirect"]
    assert np.array_equal(img.rgb, rgb)
    assert np.array_equal(img.layers["direct"], direct)
    assert np.array_equal(img.layers["indirect"], indirect)
    assert np.array_equal(img.layers["group.desk"], direct * 0.5)
    assert {"direct.R", "direct.G", "direct.B", "R", "G", "B", "A"} <= {c.name for c in img.header["channels"]}


@pytest.mark.parametrize("name", ["R", "", "a b", "x/y", 3])
def test_bad_layer_names_are_refused(tmp_path, name):
    rgb = np.zeros((2, 2, 3), np.float32)
    with pytest.raises(ValueError, match="layer name"):
        exr.write_exr(tmp_path / "bad.exr", rgb, layers={name: rgb})

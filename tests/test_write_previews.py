"""The previews drawn on threads while the EXR is written (outputs.write) are the same bytes as
the preview functions give one after the other, streamed or not, and a failure on a preview
thread is the write's error."""
from __future__ import annotations

import contextlib

import numpy as np
import pytest

from ies_bake.bake import bake
from ies_bake.outputs import write as write_mod
from ies_bake.outputs.preview import lux_png, tonemap_png
from ies_bake.outputs.write import LightmapWriter, write_outputs
from ies_bake.photometry import isotropic_profile
from ies_bake.settings import BakeSettings

from bake_helpers import instance, light, scene as make_scene, unit_uv_quad


def _scene():
    quads = [instance(unit_uv_quad(f"q{k}", (2.0 * k, 0, 0), (1, 0, 0), (0, 1, 0)), name=f"q{k}", node=k)
             for k in range(3)]
    return make_scene(quads, [light(isotropic_profile(100.0), (2.0, 0.5, 1.0))])


SETTINGS = BakeSettings(resolution=48, samples=1, device="numpy", shadows=False, inside_rays=0)


def test_previews_are_the_bytes_of_the_serial_functions(tmp_path):
    s = _scene()
    kept = bake(s, SETTINGS)
    want = {r.name: (tonemap_png(r.irradiance, r.coverage), lux_png(r.name, r.irradiance, r.coverage))
            for r in kept.instances}
    assert len({w[0] for w in want.values()}) == 3          # three different pictures
    for mode in ("keep", "stream"):
        out = tmp_path / mode
        with (LightmapWriter(out, SETTINGS) if mode == "stream" else contextlib.nullcontext()) as writer:
            res = bake(s, SETTINGS, on_lightmap=writer) if mode == "stream" else kept
            report = write_outputs(res, out, streamed=writer)
        for name, (png, lux) in want.items():
            assert (out / f"{name}.png").read_bytes() == png, (mode, name)
            assert (out / f"{name}.lux.png").read_bytes() == lux, (mode, name)
        seconds = report["write_seconds"]["streamed_during_bake"] if mode == "stream" else report["write_seconds"]
        assert seconds["exr"] > 0 and seconds["previews"] >= 0


def test_a_failing_preview_is_the_writes_error(tmp_path, monkeypatch):
    def broken(*args):
        raise OSError(28, "No space left on device", "x.lux.png")

    monkeypatch.setattr(write_mod, "lux_png", broken)
    res = bake(_scene(), SETTINGS)
    with pytest.raises(OSError, match="No space left"):
        write_outputs(res, tmp_path / "out")
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.png"))

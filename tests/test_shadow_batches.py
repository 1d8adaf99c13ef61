"""The shadow stage's batches: a tile's rays are the light-major pairs that need one, built in
batches of whole culling blocks, and the contribution the tracing threads zero stays mapped across
a tile's batches. Cutting the rays into many small batches must change nothing: the same rays in
the same order reach Embree, and the lightmaps and every counter are bit for bit the same."""
from __future__ import annotations

import importlib

import numpy as np

from ies_bake import BakeSettings, bake
from ies_bake.device.limits import PAIR_BLOCK, RAY_BATCH
from ies_bake.visibility import EmbreeVisibility
from test_exact_culling import _box_on_floor_scene

bake_module = importlib.import_module("ies_bake.bake")

COUNTERS = ("pairs", "pairs_culled", "rays", "inside_rays", "samples", "invalid_samples", "tiles",
            "rays_saved_by_exact_culling", "inside_samples_skipped")


def _recorded_bake(monkeypatch, sc, settings):
    """(result, traced rays: origins, directions, tfar concatenated over every occluded call)."""
    calls = []
    method = EmbreeVisibility.occluded_shifted

    def wrapper(self, origins, directions, tfar, **kw):
        calls.append((np.array(origins), np.array(directions), np.array(tfar)))
        return method(self, origins, directions, tfar, **kw)

    with monkeypatch.context() as m:
        m.setattr(EmbreeVisibility, "occluded_shifted", wrapper)
        result = bake(sc, settings, progress=False)
    rays = tuple(np.concatenate([c[i] for c in calls]) for i in range(3))
    return result, rays, len(calls)


def test_small_ray_batches_trace_the_same_rays_and_give_the_same_lightmaps(monkeypatch):
    sc = _box_on_floor_scene()      # rays proven clear, rays occluded, buried samples
    settings = BakeSettings(resolution=96, samples=2, padding=0, previews=False, tile_size=4096)
    whole, rays, calls = _recorded_bake(monkeypatch, sc, settings)
    assert whole.report["rays"] > 4 * PAIR_BLOCK and whole.report["rays_saved_by_exact_culling"] > 0
    small = 2 * PAIR_BLOCK          # a block holds at most PAIR_BLOCK rays: many batches a tile
    assert small < RAY_BATCH
    monkeypatch.setattr(bake_module, "RAY_BATCH", small)
    cut, cut_rays, cut_calls = _recorded_bake(monkeypatch, sc, settings)
    assert cut_calls > 4 * calls
    for a, b in zip(rays, cut_rays):
        assert np.array_equal(a, b)
    for key in COUNTERS:
        assert cut.report[key] == whole.report[key], key
    for a, b in zip(whole.instances, cut.instances):
        assert np.array_equal(a.irradiance, b.irradiance), a.name
        assert np.array_equal(a.coverage, b.coverage), a.name
    # and shadows matter here: some rays were occluded, so the zeroing through the held mapping ran
    unshadowed = bake(sc, BakeSettings(resolution=96, samples=2, padding=0, previews=False, tile_size=4096,
                                       shadows=False), progress=False)
    assert any(not np.array_equal(a.irradiance, b.irradiance) for a, b in zip(whole.instances, unshadowed.instances))

"""analysis.stats.texel_areas by row bands (what a distributed bake task computes for its rows)
joins into exactly the whole map's areas, whatever the cut."""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake.analysis import areas
from ies_bake.analysis.stats import texel_areas
from ies_bake.scene import Instance


@pytest.mark.parametrize("W,H,cuts,chunk", [(33, 64, [0, 1, 7, 30, 64], None), (200, 150, [0, 75, 150], None),
                                            (64, 48, [0, 48], None), (33, 64, [0, 5, 6, 40, 64], 7),
                                            (200, 150, [0, 13, 150], 101)])
def test_row_bands_join_into_the_whole_maps_areas_bit_for_bit(W, H, cuts, chunk, monkeypatch):
    if chunk is not None:
        # chunks of (triangle, row) pairs that end inside triangles' row ranges and bands
        monkeypatch.setattr(areas, "_PAIR_CHUNK", chunk)
    rng = np.random.default_rng(W * H)
    # many overlapping triangles with random UVs: most texels sum several triangles' parts
    m = 3 * 60
    P = rng.normal(size=(m, 3)).astype(np.float32)
    uv = rng.uniform(0.0, 1.0, size=(m, 2)).astype(np.float32)
    tri = np.arange(m).reshape(-1, 3)
    inst = Instance("m", 0, 0, np.eye(4), P, P, uv, tri)
    whole = texel_areas(inst, W, H)
    parts = [texel_areas(inst, W, H, rows=(a, b)) for a, b in zip(cuts[:-1], cuts[1:])]
    assert [p.shape for p in parts] == [(b - a, W) for a, b in zip(cuts[:-1], cuts[1:])]
    joined = np.concatenate(parts)
    assert whole.sum() > 0 and np.array_equal(joined, whole)
    cov = rng.uniform(size=(H, W)) > 0.3
    bands = [texel_areas(inst, W, H, cov, rows=(a, b)) for a, b in zip(cuts[:-1], cuts[1:])]
    assert np.array_equal(np.concatenate(bands), texel_areas(inst, W, H, cov))

"""outputs.preview.percentile is np.percentile (method 'linear') bit for bit, so the previews'
exposure and colour scale are unchanged, without np.unique's import of numpy.ma."""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake.outputs.preview import percentile


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_percentile_is_numpys_bit_for_bit(dtype):
    rng = np.random.default_rng(3)
    for trial in range(400):
        n = int(rng.integers(1, 2000)) if trial % 20 else int(rng.integers(1, 200_000))
        v = rng.lognormal(0.0, 3.0, n)
        if trial % 3 == 0:
            v *= rng.integers(0, 2, n)           # many exact zeros
        if trial % 5 == 0:
            v = np.round(v, 1)                   # ties
        v = v.astype(dtype)
        for q in (0, 1, 5, 37.3, 50, 99, 99.9, 100):
            want, got = np.percentile(v, q), percentile(v, q)
            assert np.asarray(got).dtype == want.dtype
            assert np.asarray(got).tobytes() == want.tobytes(), (n, q)


def test_percentile_of_nothing_is_an_error():
    with pytest.raises(ValueError):
        percentile(np.zeros(0, np.float32), 99)

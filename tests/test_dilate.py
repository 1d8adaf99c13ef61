"""Gutter dilation: covered texels untouched, Chebyshev reach, plain neighbour means."""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake.outputs.dilate import dilate


def test_covered_texels_are_bit_identical_and_far_texels_zero():
    rng = np.random.default_rng(0)
    H, W = 40, 50
    img = rng.normal(size=(H, W, 3)).astype(np.float32) * 1e3
    cov = np.zeros((H, W), np.float32)
    cov[10:20, 5:15] = rng.uniform(0.01, 1.0, (10, 10))
    cov[30, 40] = 1e-6
    out = dilate(img, cov, 3)
    assert out.dtype == np.float32 and out.shape == img.shape
    covered = cov > 0
    assert np.array_equal(out[covered].view(np.uint32), img[covered].view(np.uint32))
    # Chebyshev distance to the nearest covered texel
    rr, cc = np.mgrid[0:H, 0:W]
    cr, ccv = np.nonzero(covered)
    dist = np.min(np.maximum(np.abs(rr[..., None] - cr), np.abs(cc[..., None] - ccv)), axis=-1)
    assert np.all(out[dist > 3] == 0)
    assert np.all(np.any(out[(dist >= 1) & (dist <= 3)] != 0, axis=-1))


@pytest.mark.parametrize("P", [1, 2, 5])
def test_single_texel_spreads_to_a_square(P):
    img = np.zeros((21, 23, 2), np.float32)
    img[10, 11] = [2.5, -1.0]
    cov = np.zeros((21, 23), np.float32)
    cov[10, 11] = 1.0
    out = dilate(img, cov, P)
    nz = np.any(out != 0, axis=-1)
    expect = np.zeros_like(nz)
    expect[10 - P:10 + P + 1, 11 - P:11 + P + 1] = True
    assert np.array_equal(nz, expect)
    # every filled texel descends from the single value: the mean of copies is the value
    assert np.allclose(out[expect], [2.5, -1.0])


def test_one_pass_is_the_plain_mean_of_filled_neighbours():
    img = np.zeros((3, 3, 1), np.float32)
    cov = np.zeros((3, 3), np.float32)
    img[0, 0], img[0, 2], img[2, 1] = 1.0, 4.0, 10.0
    cov[0, 0] = cov[0, 2] = cov[2, 1] = 0.5
    out = dilate(img, cov, 1)[..., 0]
    assert out[1, 1] == pytest.approx((1 + 4 + 10) / 3)
    assert out[0, 1] == pytest.approx((1 + 4) / 2)
    assert out[1, 0] == pytest.approx((1 + 10) / 2)
    assert out[2, 0] == pytest.approx(10.0)
    assert out[2, 2] == pytest.approx(10.0)


def test_linear_ramp_is_extended_sensibly():
    # A horizontal ramp v = c on columns 0..9; columns 10.. are gutter. Filled columns copy the
    # last column's neighbourhood mean, so values stay within the ramp's range and the edge
    # column continues smoothly (rows far from the top/bottom see the three neighbours 9,9,9).
    H, W = 12, 16
    ramp = np.tile(np.arange(W, dtype=np.float32), (H, 1))[..., None]
    cov = np.zeros((H, W), np.float32)
    cov[:, :10] = 1.0
    out = dilate(ramp, cov, 4)[..., 0]
    assert np.array_equal(out[:, :10], ramp[:, :10, 0])
    assert np.allclose(out[2:-2, 10], 9.0)
    assert np.allclose(out[:, 10:14], 9.0)
    assert np.all(out[:, 14:] == 0)
    # vertical ramp, gutter below: the new row repeats the mean of the three texels above
    vr = np.tile(np.arange(H, dtype=np.float32)[:, None], (1, W))[..., None] + \
        np.arange(W, dtype=np.float32)[None, :, None]
    cov = np.zeros((H, W), np.float32)
    cov[:6] = 1.0
    out = dilate(vr, cov, 1)[..., 0]
    assert np.allclose(out[6, 1:-1], vr[5, 1:-1, 0])          # mean of c-1, c, c+1 = c
    assert out[6, 0] == pytest.approx((vr[5, 0, 0] + vr[5, 1, 0]) / 2)


def test_padding_zero_is_identity_on_covered_and_zero_elsewhere():
    rng = np.random.default_rng(1)
    img = rng.normal(size=(8, 9, 3)).astype(np.float32)
    cov = (rng.uniform(size=(8, 9)) > 0.5).astype(np.float32)
    out = dilate(img, cov, 0)
    assert np.array_equal(out[cov > 0], img[cov > 0])
    assert np.all(out[cov == 0] == 0)
    full = np.ones((8, 9), np.float32)
    assert np.array_equal(dilate(img, full, 3), img)
    assert np.all(dilate(img, np.zeros((8, 9), np.float32), 3) == 0)


def test_rejects_bad_shapes():
    with pytest.raises(ValueError):
        dilate(np.zeros((4, 4), np.float32), np.zeros((4, 4), np.float32), 1)
    with pytest.raises(ValueError):
        dilate(np.zeros((4, 4, 3), np.float32), np.zeros((4, 5), np.float32), 1)
    with pytest.raises(ValueError):
        dilate(np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.float32), -1)


def _dilate_by_loops(img, cov, padding):
    """The documented rule, one texel at a time: each pass, every empty texel with a filled
    8-neighbour takes the float64 mean of those neighbours' float32 values (in the order
    (dr, dc) = (-1, -1), (-1, 0), ..., (1, 1)), written after the whole pass has read."""
    H, W, C = img.shape
    val = np.where((cov > 0)[..., None], img, 0).astype(np.float32)
    mask = cov > 0
    if not mask.any():
        return val
    for _ in range(padding):
        new = []
        for r in range(H):
            for c in range(W):
                if mask[r, c]:
                    continue
                acc, n = np.zeros(C), 0.0
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        rr, cc = r + dr, c + dc
                        if (dr, dc) != (0, 0) and 0 <= rr < H and 0 <= cc < W and mask[rr, cc]:
                            acc += val[rr, cc]
                            n += 1.0
                if n:
                    new.append((r, c, (acc / n).astype(np.float32)))
        for r, c, v in new:
            val[r, c] = v
            mask[r, c] = True
    return val


@pytest.mark.parametrize("seed", range(6))
def test_dilation_is_bit_identical_to_the_rule_texel_by_texel(seed):
    rng = np.random.default_rng(seed)
    H, W = (int(x) for x in rng.integers(3, 24, 2))
    C = int(rng.integers(1, 4))
    img = rng.normal(size=(H, W, C)).astype(np.float32)
    cov = np.where(rng.uniform(size=(H, W)) < rng.uniform(0.05, 0.6), rng.uniform(0.1, 1, (H, W)), 0).astype(np.float32)
    padding = int(rng.integers(1, 5))
    got = dilate(img, cov, padding)
    assert np.array_equal(got.view(np.uint32), _dilate_by_loops(img, cov, padding).view(np.uint32))

"""Gutter filling: extend UV charts into the uncovered texels around them, so that bilinear
filtering and mip-mapping in a viewer never blend in the black background."""
from __future__ import annotations

import numpy as np

_OFFSETS = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]


def dilate(image: np.ndarray, coverage: np.ndarray, padding: int) -> np.ndarray:
    """Fill uncovered texels near covered ones.

    image : (H, W, C) float32, e.g. irradiance in lux; coverage : (H, W) float32 in [0, 1];
    padding : int >= 0, texels (Chebyshev distance) to extend every chart by.

    Texels with coverage > 0 are copied bit for bit. Then ``padding`` passes run: in each, every
    still-empty texel with at least one filled 8-neighbour takes the plain mean of its filled
    8-neighbours (values from earlier passes count as filled). Empty texels farther than
    ``padding`` from any covered texel are 0. Returns a new (H, W, C) float32 array.
    """
    img = np.asarray(image)
    cov = np.asarray(coverage)
    if img.ndim != 3:
        raise ValueError(f"image must be (H, W, C), got {img.shape}")
    if cov.shape != img.shape[:2]:
        raise ValueError(f"coverage {cov.shape} must match image {img.shape[:2]}")
    padding = int(padding)
    if padding < 0:
        raise ValueError(f"padding must be >= 0, got {padding}")
    H, W, C = img.shape
    filled = cov > 0
    if padding == 0 or filled.all() or not filled.any():
        out = np.zeros((H, W, C), dtype=np.float32)
        np.copyto(out, img, where=filled[..., None], casting="unsafe")
        return out

    # The mask has a 1-texel empty border, so neighbour reads never need bounds checks, and
    # flat indices (a neighbour is a fixed offset away). The values are written straight into
    # the result: a bordered copy would cost one more image of fresh pages, and a border texel's
    # value is never read (its mask is False, so it is weighted 0; its index is clipped in range).
    out = np.zeros((H, W, C), dtype=np.float32)
    np.copyto(out, img, where=filled[..., None], casting="unsafe")
    mask = np.zeros((H + 2, W + 2), dtype=bool)
    mask[1:-1, 1:-1] = filled
    flat_val, flat_mask = out.reshape(-1, C), mask.reshape(-1)
    steps = [(dr * (W + 2) + dc, dr * W + dc) for dr, dc in _OFFSETS]     # in the mask, in the result

    for _ in range(padding):
        # Frontier: empty texels with a filled 8-neighbour (one boolean pass over the image);
        # only those are averaged, so the cost follows the gutter, not the image.
        grown = np.zeros_like(mask)
        for dr, dc in _OFFSETS:
            grown[1:-1, 1:-1] |= mask[1 + dr:H + 1 + dr, 1 + dc:W + 1 + dc]
        grown[1:-1, 1:-1] &= ~mask[1:-1, 1:-1]
        at = np.flatnonzero(grown)
        if at.size == 0:
            break
        r, c = np.divmod(at, W + 2)
        here = (r - 1) * W + (c - 1)                 # the frontier texels' flat indices in the result
        acc = np.zeros((at.size, C), dtype=np.float64)
        cnt = np.zeros(at.size, dtype=np.float64)
        for step, shift in steps:
            m = flat_mask[at + step]
            # a neighbour across the map's edge has m False; its clipped index reads some texel
            # that np.where then ignores (not even a non-finite value gets through)
            v = flat_val[np.clip(here + shift, 0, H * W - 1)]
            acc += np.where(m[:, None], v, np.float32(0.0))
            cnt += m
        # Written after all reads: a pass only sees the previous pass's texels.
        flat_val[here] = (acc / cnt[:, None]).astype(np.float32)
        flat_mask[at] = True
    return out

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

    # Work on a 1-texel zero border so neighbour reads never need bounds checks, and on flat
    # indices (a neighbour is a fixed offset away).
    val = np.zeros((H + 2, W + 2, C), dtype=np.float32)
    np.copyto(val[1:-1, 1:-1], img, where=filled[..., None], casting="unsafe")
    mask = np.zeros((H + 2, W + 2), dtype=bool)
    mask[1:-1, 1:-1] = filled
    flat_val, flat_mask = val.reshape(-1, C), mask.reshape(-1)
    steps = [dr * (W + 2) + dc for dr, dc in _OFFSETS]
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
        acc = np.zeros((at.size, C), dtype=np.float64)
        cnt = np.zeros(at.size, dtype=np.float64)
        for step in steps:
            m = flat_mask[at + step]
            acc += flat_val[at + step] * m[:, None]
            cnt += m
        # Written after all reads: a pass only sees the previous pass's texels.
        flat_val[at] = (acc / cnt[:, None]).astype(np.float32)
        flat_mask[at] = True
    return val[1:-1, 1:-1].copy()

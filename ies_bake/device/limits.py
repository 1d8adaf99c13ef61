"""Sizes the kernels and the bake's tiling rely on, with the invariants that tie them together.

Every figure here is checked once, at import, so a change that breaks an invariant fails at
once rather than as a wrong pixel.
"""
from __future__ import annotations

#: Upper bound on (light, sample) pairs held at once: the (L, k) contribution matrix is 4 bytes a
#: pair, so 2^24 pairs keep it at 64 MiB whatever the light count.
PAIR_BUDGET = 1 << 24
#: Shadow rays built and traced per batch: 28 bytes a ray, so 2^20 rays are 28 MiB. Also the
#: capacity of the inside test's ray arrays.
RAY_BATCH = 1 << 20
#: Samples per culling block: one work-item counts, then compacts the codes of, the pairs of this
#: many consecutive samples with one light (a light's last block holds the rest of its samples;
#: see :func:`cull_groups`). A batch of shadow rays is a run of whole blocks.
PAIR_BLOCK = 256
#: Largest pair code the kernels decode exactly: ``shadow_rays`` splits a code into (light,
#: sample) with a float32 estimate and one correction step, which is exact while every code and
#: every product light * n_samples is an integer float32 holds exactly (< 2^24).
EXACT_PAIR_CODES = 1 << 24

assert PAIR_BUDGET <= EXACT_PAIR_CODES, "pair codes of a full tile must stay exact in float32"
assert RAY_BATCH % PAIR_BLOCK == 0 and RAY_BATCH >= PAIR_BLOCK, "a ray batch holds whole blocks"


def cull_groups(n_samples: int) -> int:
    """Culling blocks per light for a tile of ``n_samples`` samples: block b holds light
    b // cull_groups(k) and samples (b % cull_groups(k)) * PAIR_BLOCK onwards, so the blocks in
    order are the light-major pairs in order."""
    return -(-int(n_samples) // PAIR_BLOCK)

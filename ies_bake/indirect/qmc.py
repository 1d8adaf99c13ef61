"""Low-discrepancy directions for the gathers, keyed by position in the work (never time or thread).

The first two dimensions of Sobol' (van der Corput in base 2, and the dimension with primitive
polynomial x + 1) form a (0, 2)-sequence: its first 2^m points are a (0, m, 2)-net, one point in
every elementary box of area 2^-m. Each gather point takes the net and XORs it with two 32-bit
words hashed from (instance, texel, bounce, half) (a random digital shift, which keeps the net
property), so every texel sees a differently placed but equally stratified set, and the two halves
of its rays are independent estimates. The kernel (``kernels/bounce.cl``) and its twin
(``ies_bake.device.bounce_twin``) apply the scramble; this module supplies the net and the keys.
"""
from __future__ import annotations

import numpy as np

def mix32(x) -> np.ndarray:
    """lowbias32 integer hash, (n,) uint32 -> (n,) uint32 (the kernel's ``ib_mix32``)."""
    x = np.asarray(x, np.uint32).copy()
    with np.errstate(over="ignore"):
        x ^= x >> np.uint32(16)
        x *= np.uint32(0x7FEB352D)
        x ^= x >> np.uint32(15)
        x *= np.uint32(0x846CA68B)
        x ^= x >> np.uint32(16)
    return x


def sobol_2d(n: int) -> np.ndarray:
    """The first ``n`` points of the 2-D Sobol' sequence as (n, 2) uint32 (value / 2^32 in [0, 1))."""
    j = np.arange(int(n), dtype=np.uint64)
    out = np.zeros((int(n), 2), np.uint64)
    v = np.uint64(1 << 31)
    for bit in range(32):
        if (1 << bit) > n:
            break
        on = ((j >> np.uint64(bit)) & np.uint64(1)).astype(bool)
        out[on, 0] ^= np.uint64(1 << (31 - bit))     # van der Corput: bit reversal
        out[on, 1] ^= v
        v = v ^ (v >> np.uint64(1))                   # x + 1: v_k = v_{k-1} xor (v_{k-1} >> 1)
    return out.astype(np.uint32)


def point_keys(instance: int, texels) -> np.ndarray:
    """(n,) uint32 keys of gather points: a hash of (instance index, texel index in its map)."""
    t = np.asarray(texels, np.int64).astype(np.uint32)
    return mix32(t ^ mix32(np.full(t.shape, instance, np.uint32) + np.uint32(0x632BE5AB)))



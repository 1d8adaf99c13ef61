"""The gather's batch pipeline: Embree traces batch i while the device builds the rays of batch
i + 1 and looks up and accumulates the hits of batch i - 1 (on devices other than the CPU that
traces: see :func:`overlaps`).

Every batch holds whole gather points (batches are cut only between points), and each stage of a
batch sees exactly the inputs it sees when the batches run one after the other: the rays of a
point depend only on (point, key, bounce, eps), its hit records only on its own rays and the
atlas, and its K rays are summed in one fixed order on the device. So the pipelined gather is bit
for bit the unpipelined one (tests/test_gather_pipeline.py), for any batch size.

Two ray slots (double-buffered ray arrays of the backend, ``rays(slot, ...)`` /
``lookup(slot, ...)``): slot i mod 2 is read by the tracer while the other is looked up and then
rebuilt. The trace runs on one helper thread, which hands the rays to the visibility's own tracing
threads (every core); the host thread meanwhile drives the device, whose kernels wait in
pyopencl and embreex without the GIL.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..device.limits import RAY_BATCH


def batch_spans(n_points: int, lk: int, batch_rays: int = RAY_BATCH) -> list[tuple[int, int]]:
    """Consecutive [a, b) spans of points with at most ``batch_rays`` rays each (at least one
    point): K = 2^lk rays a point."""
    step = max(1, int(batch_rays) >> int(lk))
    return [(a, min(n_points, a + step)) for a in range(0, n_points, step)]


def overlaps(backend) -> bool:
    """Whether pipelining pays for ``backend``: only where its kernels run on other hardware than
    Embree's tracing threads (an OpenCL GPU). On a CPU device (PoCL) or the numpy twin both
    stages already keep every core busy, and overlapping them made the gather slower: on the
    2-core VM the pipelined batches took ~10 % more CPU time for no shorter wall time (the BVH
    traversal and the hit lookup's random reads of the triangle table and the atlas evict each
    other from the 2 MB L2; benchmarks/README.md, bounced light)."""
    runner = getattr(backend, "runner", None)
    if runner is None:
        return False
    return not (runner.device.type & runner.cl.device_type.CPU)


def gather_batches(out, backend, pos, geo, keys, bounce: int, eps: float, trace, lk: int, *,
                   batch_rays: int = RAY_BATCH, pipelined: bool | None = None, shift=None,
                   groups: bool = False) -> None:
    """``out`` (n, 8) float32 <- the backend's gather records of points (pos, geo, keys) (see
    indirect.gather.gather_points_into), in batches of at most ``batch_rays`` rays.

    pipelined : overlap the batches (trace of batch i on a helper thread while the host looks up
    batch i - 1 and builds batch i + 1); False runs each batch start to end with
    ``backend.gather``; None: :func:`overlaps`. Both give the same bits. shift : (3,) the
    tracer's centre (zero: the rays are in the scene frame). groups : ``out`` is (1 + G, n, 8),
    the total and then every light group's records over the same rays (backend ``groups=True``)."""
    shift = np.zeros(3) if shift is None else shift
    if pipelined is None:
        pipelined = overlaps(backend)
    spans = batch_spans(pos.shape[0], lk, batch_rays)
    if not pipelined or len(spans) < 2:
        for a, b in spans:
            out[..., a:b, :] = backend.gather(pos[a:b], geo[a:b], keys[a:b], bounce, eps, shift, trace, groups=groups)
        return

    def build(i):
        a, b = spans[i]
        return backend.rays(i & 1, pos[a:b], geo[a:b], keys[a:b], bounce, eps, shift)

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="ies_bake-gather") as helper:
        tracing = helper.submit(trace, *build(0))
        try:
            prim_prev = None
            for i in range(len(spans)):
                if prim_prev is not None:           # batch i - 1: look up while batch i traces
                    a, b = spans[i - 1]
                    out[..., a:b, :] = backend.lookup((i - 1) & 1, prim_prev, b - a, groups=groups)
                    prim_prev = None
                ahead = build(i + 1) if i + 1 < len(spans) else None   # its slot was just handed back
                prim = tracing.result()
                tracing = None
                if ahead is not None:
                    tracing = helper.submit(trace, *ahead)
                prim_prev = prim
            a, b = spans[-1]
            out[..., a:b, :] = backend.lookup((len(spans) - 1) & 1, prim_prev, b - a, groups=groups)
        finally:
            if tracing is not None:                 # an error: let the tracer finish with the
                tracing.exception()                 # slot before the caller hands it back

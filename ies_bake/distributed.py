"""The direct pass on a Dask cluster (optional extra ``ies_bake[distributed]``), bit-identical to
the local bake.

    client: scene --scatter(broadcast)--> every worker, once
            (instance, r0, r1) bands (layout.band_jobs) grouped into tasks of about equal samples
    worker: per scene (keyed by the scattered scene's key): EmbreeVisibility, OpenCL runner and
            backend, profile grids, triangle magnitudes, built once and reused by every task;
            per task: each band rasterised and baked by bake.bake_band (the local code path) into
            a Lightmap holding only the band's rows
    client: parts merged by (instance, rows) into each instance's lightmap, then finished (dilate,
            stats) in scene order exactly as locally

Why bit-identical: a texel's value depends only on its own samples (bake.py), every band is baked
by the same code on the same kind of device, and the client copies each part into its own rows:
neither the partition into tasks, the number of workers nor the order tasks finish in changes a
bit. A task lost with its worker is run again elsewhere by the scheduler (its result is the same).
Bounces run on the client, over the merged direct maps (see README "Baking on a Dask cluster").

dask is imported only here, and this module only when a client, ``--workers`` or ``--scheduler``
is used.
"""
from __future__ import annotations

from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
import importlib.metadata
import logging
import math
import os
from pathlib import Path
import pickle
import threading
import time

import dask
import distributed
import numpy as np

from .bake import Lightmap, TileRun, bake_band, finish_lightmap, tile_limit
from .device import make_backend, pack_lights
from .errors import BakeError, IesBakeError
from .layout import band_jobs
from .raster.spans import Rasterizer
from .timing import Stages
from .visibility import EmbreeVisibility, triangle_magnitudes

#: Tasks per worker the bands are grouped into: enough to balance the load and show progress,
#: few enough that the per-task overhead (a scheduler round trip, ~ms) stays invisible.
TASKS_PER_WORKER = 4
#: Scenes a worker keeps built (BVH, device, grids) at once; older ones are closed.
SCENES_KEPT = 2
#: Thread caps dask puts in a worker process's environment (distributed.nanny.pre-spawn-environ).
THREAD_CAPS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")

# ------------------------------------------------------------------------------------------------
# worker side


class _WorkerScene:
    """What every task of one scene shares on one worker, built on its first task."""

    def __init__(self, scene, settings):
        self.scene, self.settings = scene, settings
        self.lock = threading.Lock()       # a worker with several threads runs one task at a time
        self.vis = (EmbreeVisibility(scene, threads=settings.threads)
                    if settings.shadows or settings.inside_rays > 0 else None)
        grids: dict[int, object] = {}

        def grid_for(light):
            if id(light.profile) not in grids:
                grids[id(light.profile)] = light.profile.to_grid(settings.profile_resolution)
            return grids[id(light.profile)]

        pack = pack_lights(scene.lights, grid_for)
        runner = None
        if settings.device != "numpy":
            from .device.runner import Runner

            runner = Runner(settings.device)
        self.backend = make_backend(pack, settings.device, runner=runner)
        self.run = TileRun(settings, self.backend, self.vis, float(settings.shadow_bias or 0.0), pack.count,
                           tile_limit(settings, pack.count), Stages(), None)
        self.magnitudes: dict[int, np.ndarray] = {}
        self.raster: tuple | None = None    # (instance index, Rasterizer) of the last instance
        # rasterises a task's next band while its current one is lit and traced (as layout.bands)
        self.helper = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ies_bake-worker-raster")

    def rasterizer(self, i: int, W: int, H: int) -> Rasterizer:
        if self.raster is None or self.raster[0] != i:
            self.raster = (i, Rasterizer(self.scene.instances[i], W, H, self.settings.samples))
        return self.raster[1]

    def lightmap(self, i: int, W: int, H: int, r0: int, r1: int) -> Lightmap:
        inst = self.scene.instances[i]
        if i not in self.magnitudes:
            self.magnitudes[i] = triangle_magnitudes(inst.positions, inst.triangles)
        return Lightmap(i, inst, W, H, rows=(r0, r1), magnitudes=self.magnitudes[i])

    def close(self) -> None:
        self.helper.shutdown(wait=True)
        self.backend.close()
        if self.vis is not None:
            self.vis.close()


_SCENES: OrderedDict = OrderedDict()
_SCENES_LOCK = threading.Lock()


def _worker_scene(token: str, scene, settings) -> _WorkerScene:
    with _SCENES_LOCK:
        ws = _SCENES.get(token)
        if ws is None:
            ws = _SCENES[token] = _WorkerScene(scene, settings)
            while len(_SCENES) > SCENES_KEPT:
                _SCENES.popitem(last=False)[1].close()
        _SCENES.move_to_end(token)
        return ws


def bake_span(scene, settings, token: str, sizes: list, span: list) -> dict:
    """The task: bands ``span`` [(instance, r0, r1)] of the scene baked on this worker.

    Returns {"parts": [(i, r0, r1, img (rows*W, 3) float32 lux, cov (rows*W,) float32,
    counts)], "totals": this task's counters, "worker": address, "seconds": wall seconds,
    "device": the backend's description, "bytes": result array bytes}."""
    t0 = time.perf_counter()
    ws = _worker_scene(token, scene, settings)
    with ws.lock:
        run = ws.run
        before = dict(run.totals)
        parts = []

        def rasterise(j):        # never on two threads at once: band j + 1 starts after band j
            i, r0, r1 = span[j]
            return ws.rasterizer(i, *sizes[i]).rows(r0, r1)

        ahead = None
        for j, (i, r0, r1) in enumerate(span):
            tex = rasterise(j) if ahead is None else ahead.result()
            ahead = ws.helper.submit(rasterise, j + 1) if j + 1 < len(span) else None
            lm = ws.lightmap(i, *sizes[i], r0, r1)
            bake_band(run, tex, lm)
            parts.append((i, r0, r1, lm.img, lm.cov, dict(lm.counts)))
        totals = {k: run.totals[k] - before[k] for k in run.totals}
    try:
        worker = distributed.get_worker().address
    except ValueError:           # run outside a worker (the client's own thread)
        worker = "local"
    return {"parts": parts, "totals": totals, "worker": worker, "seconds": time.perf_counter() - t0,
            "device": dict(ws.backend.description), "bytes": int(sum(p[3].nbytes + p[4].nbytes for p in parts))}


# ------------------------------------------------------------------------------------------------
# client side


def plan_tasks(client, sizes: list, settings) -> list:
    """The bake's tasks: lists of consecutive (instance, r0, r1) bands, about
    total samples / (TASKS_PER_WORKER x workers) samples each (a band is never split)."""
    jobs = band_jobs(sizes, settings)
    workers = max(1, len(client.scheduler_info().get("workers", {})))
    S2 = settings.samples ** 2
    cost = [(r1 - r0) * sizes[i][0] * S2 for i, r0, r1 in jobs]
    target = max(1, math.ceil(sum(cost) / (TASKS_PER_WORKER * workers)))
    tasks, cur, n = [], [], 0
    for job, c in zip(jobs, cost):
        cur.append(job)
        n += c
        if n >= target:
            tasks.append(cur)
            cur, n = [], 0
    if cur:
        tasks.append(cur)
    return tasks


class _Device:
    """The workers' backend description, standing in for the backend in the report."""

    def __init__(self, description: dict):
        self.description = description


def bake_tasks(client, run: TileRun, scene, sizes: list, tasks: list) -> tuple[list, dict]:
    """Run ``tasks`` on the cluster and merge them: (every instance's InstanceResult in scene order,
    the report's ``distributed`` section plus ``"backend"``). ``run`` is the client's TileRun
    (settings, counters, bar, on_lightmap); its backend and vis are not used."""
    settings, stages = run.settings, run.stages
    with stages("scatter"):
        scene_bytes = len(pickle.dumps(scene, protocol=pickle.HIGHEST_PROTOCOL))
        scene_f = client.scatter(scene, broadcast=True, hash=False)
    token = scene_f.key
    arg_bytes = len(pickle.dumps((settings, token, sizes, tasks[0] if tasks else []), protocol=pickle.HIGHEST_PROTOCOL))
    futures = [client.submit(bake_span, scene_f, settings, token, sizes, span, pure=False,
                             key=f"ies-bake-span-{n}-{token}") for n, span in enumerate(tasks)]
    index = {f.key: n for n, f in enumerate(futures)}
    remaining = [0] * len(sizes)         # parts still missing per instance
    for span in tasks:
        for i, _, _ in span:
            remaining[i] += 1
    maps: dict[int, Lightmap] = {}
    results: list = []
    workers: dict[str, dict] = {}
    device, result_bytes = None, 0
    try:
        with stages("cluster"):
            for fut in distributed.as_completed(futures):
                res = _result(fut)
                fut.release()            # its arrays live on in the lightmaps only
                for i, r0, r1, img, cov, counts in res["parts"]:
                    lm = maps.get(i)
                    if lm is None:
                        W, H = sizes[i]
                        lm = maps[i] = Lightmap(i, scene.instances[i], W, H, magnitudes=np.empty(0, np.float32))
                    W = lm.W
                    lm.img[r0 * W:r1 * W] = img
                    lm.cov[r0 * W:r1 * W] = cov
                    for k, v in counts.items():
                        lm.counts[k] += v
                    remaining[i] -= 1
                for k, v in res["totals"].items():
                    run.totals[k] += v
                w = workers.setdefault(res["worker"], {"tasks": 0, "seconds": 0.0, "bytes": 0})
                w["tasks"] += 1
                w["seconds"] += res["seconds"]
                w["bytes"] += res["bytes"]
                result_bytes += res["bytes"]
                device = device or res["device"]
                if run.bar is not None:
                    run.bar.update(1)
                # finish in scene order, as soon as every part of the next instance is in
                while len(results) < len(sizes) and remaining[len(results)] == 0:
                    i = len(results)
                    lm = maps.pop(i, None) or Lightmap(i, scene.instances[i], *sizes[i],
                                                       magnitudes=np.empty(0, np.float32))
                    results.append(finish_lightmap(run, lm))
                del index[fut.key]
    finally:
        if index:                        # an error: the tasks still queued are of no use
            client.cancel([f for f in futures if f.key in index])
        client.cancel([scene_f])
    report = {"workers": dict(sorted(workers.items())), "tasks": len(tasks),
              "bytes_per_task": result_bytes / max(len(tasks), 1), "task_arg_bytes": arg_bytes, "scene_bytes": scene_bytes,
              "bounces_on": "client", "backend": _Device(device or {"backend": settings.device})}
    return results, report


def _result(fut) -> dict:
    """``fut``'s result; a task's IesBakeError comes back as it is (the local bake's error)."""
    try:
        return fut.result()
    except IesBakeError:
        raise
    except distributed.KilledWorker as exc:
        raise BakeError(None, "--scheduler", f"a bake task was lost with {exc.args[1] if len(exc.args) > 1 else 'its workers'} "
                        "several times; the workers are crashing (out of memory?)") from exc
    except ModuleNotFoundError as exc:
        raise BakeError(None, "--scheduler", f"a Dask worker cannot import {exc.name!r}: install ies_bake[distributed] "
                        "on every worker") from exc


# ------------------------------------------------------------------------------------------------
# connecting


@contextmanager
def cluster_client(workers: int | None = None, scheduler: str | None = None, connect_timeout: float = 30.0):
    """A ``distributed.Client`` for the bake, closed afterwards.

    workers : start a LocalCluster of that many worker processes (one thread each: a task keeps
              every core busy through Embree and OpenCL), shut down afterwards; or
    scheduler : ``tcp://HOST:PORT`` of a running ``dask scheduler``, or the path of its
              ``--scheduler-file``.
    connect_timeout : seconds to reach the scheduler and to see its first worker; past them a
              BakeError (the CLI: one line, exit 2), never a hang."""
    cluster = client = None
    logging.getLogger("distributed").setLevel(logging.ERROR)   # the CLI's stderr is for the bar and errors
    try:
        if workers is not None:
            # dask caps OpenMP/BLAS at one thread in worker processes, which halves Embree's speed
            # here (measured): a task is meant to keep every core busy, so the workers keep the
            # environment the user gave
            environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
                       if k not in THREAD_CAPS}
            with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
                cluster = distributed.LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                                   dashboard_address=None, silence_logs=logging.CRITICAL)
            client = distributed.Client(cluster, timeout=connect_timeout)
            where = f"the local cluster of {workers} workers"
        else:
            where = f"the Dask scheduler {scheduler}"
            kw = {"address": scheduler}
            if "://" not in scheduler:
                path = Path(scheduler)
                if not path.is_file():
                    raise BakeError(scheduler, "--scheduler", "no such scheduler file (expected tcp://HOST:PORT "
                                    "or the --scheduler-file of `dask scheduler`)")
                kw = {"scheduler_file": os.fspath(path)}
            try:
                client = distributed.Client(**kw, timeout=connect_timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise BakeError(None, "--scheduler", f"cannot reach {where} within {connect_timeout:g} s "
                                f"({type(exc).__name__}: {exc})") from None
        try:
            client.wait_for_workers(1, timeout=connect_timeout)
        except (TimeoutError, OSError) as exc:
            raise BakeError(None, "--scheduler", f"{where} has no workers after {connect_timeout:g} s") from exc
        check_workers(client)
        yield client
    finally:
        if client is not None:
            client.close(timeout=connect_timeout)
        if cluster is not None:
            cluster.close(timeout=connect_timeout)


def check_workers(client) -> None:
    """BakeError naming the workers that lack ies_bake (or carry another version of it)."""
    from . import __version__

    found = client.run(importlib.metadata.version, "ies_bake", on_error="return")
    missing = sorted(a for a, v in found.items() if isinstance(v, BaseException))
    if missing:
        raise BakeError(None, "--scheduler", f"{len(missing)} Dask worker(s) do not have ies_bake installed "
                        f"({', '.join(missing[:3])}): pip install \"ies_bake[distributed]\" on every worker")
    other = sorted(f"{a} ({v})" for a, v in found.items() if v != __version__)
    if other:
        raise BakeError(None, "--scheduler", f"Dask worker(s) run another ies_bake version than {__version__}: "
                        f"{', '.join(other[:3])}")

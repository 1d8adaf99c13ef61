"""The direct pass on a Dask cluster (optional extra ``ies_bake[distributed]``), bit-identical to
the local bake.

    client: scene --scatter(broadcast)--> every worker, once
            (instance, r0, r1) bands (layout.band_jobs) grouped into tasks of about equal samples
    worker: per scene (keyed by the scattered scene's key): EmbreeVisibility, OpenCL runner and
            backend, profile grids, triangle magnitudes, built once and reused by every task
            (the BVH on a helper thread while the program is built and the first band rasterised);
            per task: each band rasterised and baked by bake.bake_band (the local code path) into
            a Lightmap holding only the band's rows (and, with light groups, each group's rows:
            the worker's TileRun holds the groups as the local bake's does); then the
            statistics' texel areas of the task's rows (analysis.stats.texel_areas(rows=), bit
            for bit those rows of the whole map's)
            an instance wholly in one task is finished there (dilation, statistics, group layers)
    client: parts and areas merged by (instance, rows) as tasks finish, each instance then
            finished (dilate, area-weighted stats) in scene order exactly as locally, or handed
            on as the worker finished it

Why bit-identical: a texel's value depends only on its own samples (bake.py), every band is baked
by the same code on the same kind of device, and the client copies each part into its own rows:
neither the partition into tasks, the number of workers nor the order tasks finish in changes a
bit. A task lost with its worker is run again elsewhere by the scheduler (its result is the same).

Bounces: one pass over the cluster a bounce. The client makes the bounce's radiosity atlas from
the previous bounce's maps (indirect.gather, as locally) and broadcasts it; each gather's points
are split into spans run as :func:`gather_span` tasks by the same batch code
(indirect.gather.gather_points_into), whose points' records do not depend on their batch, and
joined in point order. With light groups every group's radiosity atlas is broadcast beside the
total's and a span returns the (1 + G, n, 8) records of indirect.gather.gather_groups_into (the
total first), as the local gather makes them.

Calculation grids: their points are split into spans run as :func:`grid_span` tasks
(analysis.grids.evaluate, the local code; a point's value does not depend on its span) and joined
in point order; with bounces each bounce also gathers the grid points (analysis.grids.GridGather)
through the same gather spans as the texels.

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

from .analysis.grids import evaluate, wanted as wants_grids
from .analysis.stats import texel_areas
from .bake import Lightmap, TileRun, bake_band, finish_lightmap, hand_on, tile_limit, visibility_and_culler
from .device import make_backend, pack_lights
from .errors import BakeError, IesBakeError
from .indirect.gather import bounce_backend, gather_groups_into, gather_points_into, triangle_tables
from .indirect.qmc import sobol_2d
from .layout import band_jobs
from .raster.spans import Rasterizer
from .scene.groups import light_groups
from .settings import check_rays
from .timing import Stages
from .visibility import triangle_magnitudes

#: Tasks per worker the bands are grouped into: enough to balance the load and show progress,
#: few enough that the per-task overhead (a scheduler round trip, ~ms) stays invisible.
TASKS_PER_WORKER = 4
#: Scenes a worker keeps built (BVH, device, grids) at once; older ones are closed.
SCENES_KEPT = 2
#: What --workers drops from the environment dask gives worker processes
#: (distributed.nanny.pre-spawn-environ): the thread caps, and the malloc trim threshold, which
#: also turns off glibc's adaptive mmap threshold, so every large numpy temporary is mapped and
#: faulted in afresh (texel areas: ~25 % more CPU, measured).
THREAD_CAPS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MALLOC_TRIM_THRESHOLD_")

# ------------------------------------------------------------------------------------------------
# worker side


class _WorkerScene:
    """What every task of one scene shares on one worker, built on its first task."""

    def __init__(self, scene, settings):
        self.scene, self.settings = scene, settings
        self.lock = threading.Lock()       # a worker with several threads runs one task at a time
        # builds the BVH while this thread resamples the profiles, builds the OpenCL program and
        # rasterises the first band (as the local bake overlaps them), then rasterises each
        # task's next band while its current one is lit and traced (as layout.bands)
        self.helper = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ies_bake-worker-raster")
        self.vis = None
        self.vis_job = (self.helper.submit(visibility_and_culler, scene, settings)
                        if settings.shadows or settings.inside_rays > 0 or settings.bounces > 0 else None)
        try:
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
            self.runner = runner
            self.backend = make_backend(pack, settings.device, runner=runner)
        except BaseException:
            self._drop_vis()
            raise
        self.bounce = None              # the gathers' backend, on the first bounce task
        self.atlas_key = None           # the radiosity atlas it holds
        self.run = TileRun(settings, self.backend, None, float(settings.shadow_bias or 0.0), pack.count,
                           tile_limit(settings, pack.count), Stages(), None)
        # the groups are a function of the scene and settings only: the client's, without sending them
        groups = light_groups(scene, settings.light_groups)
        if groups is not None:
            self.run.groups, self.run.members = groups, groups.members(pack)
        self.group_names = groups.names if groups is not None else ()
        self.magnitudes: dict[int, np.ndarray] = {}
        self.raster: tuple | None = None    # (instance index, Rasterizer) of the last instance

    def visibility(self):
        """The scene's EmbreeVisibility (None when nothing is traced), waiting for its build."""
        if self.vis_job is not None:
            # the same occluder groups as the local bake's, so exact culling proves the same pairs
            self.vis, self.run.culler = self.vis_job.result()
            self.run.vis = self.vis
            self.vis_job = None
        return self.vis

    def _drop_vis(self) -> None:
        """A failed set-up: the helper stops, and a BVH still being built is closed when done."""
        job, self.vis_job = self.vis_job, None
        if job is not None and not job.cancel():
            job.add_done_callback(lambda j: j.exception() is None and j.result()[0].close())
        self.helper.shutdown(wait=False, cancel_futures=True)

    def rasterizer(self, i: int, W: int, H: int) -> Rasterizer:
        if self.raster is None or self.raster[0] != i:
            self.raster = (i, Rasterizer(self.scene.instances[i], W, H, self.settings.samples))
        return self.raster[1]

    def lightmap(self, i: int, W: int, H: int, r0: int, r1: int) -> Lightmap:
        inst = self.scene.instances[i]
        if i not in self.magnitudes:
            self.magnitudes[i] = triangle_magnitudes(inst.positions, inst.triangles)
        return Lightmap(i, inst, W, H, rows=(r0, r1), magnitudes=self.magnitudes[i], group_names=self.group_names)

    def gather(self, atlas_key: str, info, atlases: list, pos, geo, keys, bounce: int, eps: float) -> np.ndarray:
        """Gather records of these points (indirect.gather, same code): (n, 8) against the total's
        atlas ``atlases[0]``, or with group atlases after it (1 + G, n, 8), the total first."""
        if self.bounce is None:
            lk = check_rays(self.settings.indirect_rays)
            self.lk = lk
            self.bounce = bounce_backend(self.runner, sobol_2d((1 << lk) // 2), lk)
            self.tables = triangle_tables(self.scene, self.visibility())
        if self.atlas_key != atlas_key:
            self.bounce.set_scene(*self.tables, info)
            self.bounce.set_atlas(atlases[0], atlases[1:])
            self.atlas_key = atlas_key
        if len(atlases) > 1:
            out = np.empty((len(atlases), pos.shape[0], 8), np.float32)
            gather_groups_into(out, self.bounce, pos, geo, keys, bounce, eps, self.vis.closest_shifted, self.lk)
            return out
        out = np.empty((pos.shape[0], 8), np.float32)
        gather_points_into(out, self.bounce, pos, geo, keys, bounce, eps, self.vis.closest_shifted, self.lk)
        return out

    def close(self) -> None:
        self.visibility()
        self.helper.shutdown(wait=True)
        if self.bounce is not None:
            self.bounce.close()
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
    counts, groups (G, rows*W, 3) float32 lux of each light group, or None without groups)], "areas": [(i, R0, R1, (R1 - R0, W) float64 m^2 texel areas of the span's rows of
    instance i)] for instances not finished here, "finished": [(i, InstanceResult)] of instances
    wholly in the span (dilated, with stats and group layers, not yet handed on), "totals": this task's counters,
    "worker": address, "seconds": wall seconds,
    "stages": worker stage seconds, "device": the backend's description, "bytes": result array bytes}."""
    t0 = time.perf_counter()
    ws = _worker_scene(token, scene, settings)
    setup = time.perf_counter() - t0             # > 0 on a worker's first task of the scene
    with ws.lock:
        run = ws.run
        before = dict(run.totals)
        stages_before = dict(run.stages.seconds)
        parts = []

        def rasterise(j):        # never on two threads at once: band j + 1 starts after band j
            i, r0, r1 = span[j]
            return ws.rasterizer(i, *sizes[i]).rows(r0, r1)

        first = rasterise(0) if span else None      # while the helper may still build the BVH
        with run.stages("bvh_build"):
            ws.visibility()
        ranges: dict[int, list] = {}
        for i, r0, r1 in span:
            ranges.setdefault(i, [r0, r1])[1] = r1
        # an instance whose every row is in this task is baked into one map and finished here
        # (dilation, statistics: the same code as the client's), so the client only hands it on
        whole = {i: ws.lightmap(i, *sizes[i], 0, sizes[i][1]) for i, (r0, r1) in ranges.items()
                 if (r0, r1) == (0, sizes[i][1])}
        ahead = None
        for j, (i, r0, r1) in enumerate(span):
            tex = first if j == 0 else ahead.result()
            ahead = ws.helper.submit(rasterise, j + 1) if j + 1 < len(span) else None
            lm = whole.get(i) or ws.lightmap(i, *sizes[i], r0, r1)
            bake_band(run, tex, lm)
            if i not in whole:
                parts.append((i, r0, r1, lm.img, lm.cov, dict(lm.counts), lm.groups))
        # the statistics' texel areas of the task's rows (geometry only): computed here they
        # spread over the cluster, and the client keeps only dilation and the weighted sums.
        # After the bands, not beside them: both threads would contend for the GIL (measured).
        with run.stages("areas"):
            areas = [(i, r0, r1, texel_areas(scene.instances[i], *sizes[i], rows=(r0, r1)))
                     for i, (r0, r1) in ranges.items()]
        finished = []
        for i, r0, r1, a in areas:
            if i in whole:
                finished.append((i, whole.pop(i).finish(run, a)))
        areas = [a for a in areas if a[0] not in dict(finished)]
        totals = {k: run.totals[k] - before[k] for k in run.totals}
        stages = {k: v - stages_before.get(k, 0.0) for k, v in run.stages.seconds.items()}
    nbytes = (sum(p[3].nbytes + p[4].nbytes + (p[6].nbytes if p[6] is not None else 0) for p in parts)
              + sum(a[3].nbytes for a in areas)
              + sum(r.irradiance.nbytes + r.coverage.nbytes + sum(v.nbytes for v in r.layers.values())
                    for _, r in finished))
    return {"parts": parts, "areas": areas, "finished": finished, "totals": totals, "worker": _address(),
            "seconds": time.perf_counter() - t0, "stages": {"setup": setup, **stages},
            "device": dict(ws.backend.description), "bytes": int(nbytes)}


def gather_span(scene, settings, token: str, atlas_key: str, info, atlases, pos, geo, keys, bounce: int,
                eps: float) -> dict:
    """The task of a bounce: gather records (n, 8) float32 of points [pos, geo, keys] against the
    bounce's radiosity atlas ``atlases[0]``, or (1 + G, n, 8) with the light groups' atlases
    after it (the total first); scattered once a bounce, ``atlas_key`` the first one's key."""
    t0 = time.perf_counter()
    ws = _worker_scene(token, scene, settings)
    with ws.lock:
        out = ws.gather(atlas_key, info, list(atlases), pos, geo, keys, bounce, eps)
    return {"out": out, "worker": _address(), "seconds": time.perf_counter() - t0, "bytes": int(out.nbytes)}


def grid_span(scene, settings, token: str, points, normals) -> dict:
    """The task of a calculation grid: (n, 3) float32 direct lux at ``points`` (n, 3) float64
    world metres facing ``normals``, by analysis.grids.evaluate on this worker's BVH and device."""
    t0 = time.perf_counter()
    ws = _worker_scene(token, scene, settings)
    with ws.lock:
        out = evaluate(scene, settings, ws.visibility(), ws.backend, points, normals)
    return {"out": out, "worker": _address(), "seconds": time.perf_counter() - t0, "bytes": int(out.nbytes)}


def _address() -> str:
    try:
        return distributed.get_worker().address
    except ValueError:           # run outside a worker (the client's own thread)
        return "local"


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
    areas: dict[int, np.ndarray] = {}    # (H, W) texel areas per instance, filled by row ranges
    finished: dict[int, object] = {}     # InstanceResults finished on the workers, not yet handed on
    on_workers = 0
    remaining = [0] * len(sizes)         # parts still missing per instance
    for span in tasks:
        for i, _, _ in span:
            remaining[i] += 1
    maps: dict[int, Lightmap] = {}
    names = run.groups.names if run.groups is not None else ()     # the workers' groups (the same function)
    results: list = []
    done = False
    workers: dict[str, dict] = {}
    device, result_bytes = None, 0
    try:
        with stages("cluster"):
            for fut in distributed.as_completed(futures):
                res = _result(fut)
                fut.release()            # its arrays live on in the lightmaps only
                for i, result in res["finished"]:
                    finished[i] = result
                    remaining[i] = 0
                    on_workers += 1
                for i, r0, r1, a in res["areas"]:
                    W, H = sizes[i]
                    if i not in areas:
                        areas[i] = np.zeros((H, W)) if (r0, r1) != (0, H) else a
                    if (r0, r1) != (0, H):
                        areas[i][r0:r1] = a
                for i, r0, r1, img, cov, counts, groups in res["parts"]:
                    lm = maps.get(i)
                    if lm is None:
                        W, H = sizes[i]
                        lm = maps[i] = Lightmap(i, scene.instances[i], W, H, magnitudes=np.empty(0, np.float32),
                                                group_names=names)
                    W = lm.W
                    lm.img[r0 * W:r1 * W] = img
                    lm.cov[r0 * W:r1 * W] = cov
                    if lm.groups is not None:
                        lm.groups[:, r0 * W:r1 * W] = groups
                    for k, v in counts.items():
                        lm.counts[k] += v
                    remaining[i] -= 1
                for k, v in res["totals"].items():
                    run.totals[k] += v
                w = workers.setdefault(res["worker"], {"tasks": 0, "seconds": 0.0, "bytes": 0, "stages": {}})
                w["tasks"] += 1
                w["seconds"] += res["seconds"]
                w["bytes"] += res["bytes"]
                for k, v in res["stages"].items():
                    w["stages"][k] = w["stages"].get(k, 0.0) + v
                result_bytes += res["bytes"]
                device = device or res["device"]
                if run.bar is not None:
                    run.bar.update(1)
                # finish in scene order, as soon as every part of the next instance is in
                while len(results) < len(sizes) and remaining[len(results)] == 0:
                    i = len(results)
                    if i in finished:
                        results.append(hand_on(run, finished.pop(i)))
                        continue
                    lm = maps.pop(i, None) or Lightmap(i, scene.instances[i], *sizes[i],
                                                       magnitudes=np.empty(0, np.float32), group_names=names)
                    results.append(finish_lightmap(run, lm, areas=areas.pop(i, None)))
                del index[fut.key]
        done = True
    finally:
        if index:                        # an error: the tasks still queued are of no use
            client.cancel([f for f in futures if f.key in index])
        if not (done and (settings.bounces > 0 or wants_grids(settings))):
            client.cancel([scene_f])
    report = {"workers": dict(sorted(workers.items())), "tasks": len(tasks), "finished_on_workers": on_workers,
              "bytes_per_task": result_bytes / max(len(tasks), 1), "task_arg_bytes": arg_bytes, "scene_bytes": scene_bytes,
              "backend": _Device(device or {"backend": settings.device})}
    if settings.bounces > 0 or wants_grids(settings):   # bounces and grids reuse the scene on the workers
        report["remote"] = RemoteGather(client, scene_f, settings, report)
    return results, report


class RemoteGather:
    """indirect.gather_indirect's ``remote``: each bounce's atlas (and light groups' atlases)
    broadcast once, each gather's points split into spans run as :func:`gather_span` tasks and
    joined in point order; and
    analysis.grids.bake_grids' ``direct``: grid points split the same way into :func:`grid_span`
    tasks."""

    #: Points a gather task holds at least (smaller gathers are one task).
    MIN_POINTS = 4096
    #: Grid points a grid task holds at least: a point costs a few microseconds a light, so even
    #: small grids are split (into at most TASKS_PER_WORKER tasks a worker)
    MIN_GRID_POINTS = 64

    def __init__(self, client, scene_f, settings, report: dict):
        self.client, self.scene_f, self.settings, self.report = client, scene_f, settings, report
        self.atlas_f: list = []          # futures of the total's atlas, then each group's
        self.info = None
        report["bounce_tasks"] = 0

    def set_atlas(self, info, atlas, groups=()) -> None:
        """The bounce's (texels, 4) float32 radiosity atlas of the total and ``groups``, one atlas
        of the same layout per light group (gather then returns (1 + G, n, 8)), broadcast."""
        old = self.atlas_f
        self.atlas_f = self.client.scatter([atlas, *groups], broadcast=True, hash=False)
        self.info = info
        if old:
            self.client.cancel(old)

    def gather(self, pos, geo, keys, bounce: int, eps: float) -> np.ndarray:
        """(n, 8) float32 gather records of the points, or (1 + G, n, 8) when the last
        :meth:`set_atlas` had G group atlases: the total first, as gather_groups_into."""
        key = self.atlas_f[0].key
        outs = self._spans(pos.shape[0], self.MIN_POINTS, lambda a, b: (
            gather_span, self.scene_f, self.settings, self.scene_f.key, key, self.info, self.atlas_f,
            pos[a:b], geo[a:b], keys[a:b], bounce, float(eps)))
        self.report["bounce_tasks"] += len(outs)
        ng = len(self.atlas_f) - 1
        if not outs:
            return np.empty((1 + ng, 0, 8) if ng else (0, 8), np.float32)
        return np.concatenate(outs, axis=-2)

    def evaluate(self, points, normals) -> np.ndarray:
        """(n, 3) float32 direct lux at grid points (analysis.grids.evaluate, on the workers)."""
        points, normals = np.ascontiguousarray(points, np.float64), np.ascontiguousarray(normals, np.float64)
        outs = self._spans(points.shape[0], self.MIN_GRID_POINTS, lambda a, b: (
            grid_span, self.scene_f, self.settings, self.scene_f.key, points[a:b], normals[a:b]))
        self.report["grid_tasks"] = self.report.get("grid_tasks", 0) + len(outs)
        return np.concatenate(outs) if outs else np.zeros((0, 3), np.float32)

    def _spans(self, n: int, least: int, task) -> list:
        """``task(a, b)`` -> (function, *args) for spans [a, b) of n points, at least ``least``
        points each, at most TASKS_PER_WORKER a worker; their "out" arrays in point order."""
        workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        parts = max(1, min(-(-n // least), TASKS_PER_WORKER * workers))
        cuts = [n * j // parts for j in range(parts + 1)]
        futures = [self.client.submit(*task(a, b), pure=False) for a, b in zip(cuts[:-1], cuts[1:]) if b > a]
        try:
            outs = [_result(f) for f in futures]          # in point order, whatever finished first
        finally:
            self.client.cancel(futures)
        workers_rep = self.report["workers"]
        for r in outs:
            w = workers_rep.setdefault(r["worker"], {"tasks": 0, "seconds": 0.0, "bytes": 0})
            w["tasks"] += 1
            w["seconds"] += r["seconds"]
            w["bytes"] += r["bytes"]
        return [r["out"] for r in outs]

    def close(self) -> None:
        self.client.cancel([self.scene_f, *self.atlas_f])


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
            # here (measured), and sets a malloc trim threshold that slows numpy (THREAD_CAPS): a
            # task is meant to keep every core busy, so the workers keep the environment the user gave
            environ = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
                       if k not in THREAD_CAPS}
            with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
                # the scheduler's HTTP server on a free port of the loopback interface: dask's
                # default 8787 may be taken (by another cluster), and its warning would reach the
                # CLI's stderr; ":0" alone would listen on every interface
                cluster = distributed.LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                                   dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL)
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

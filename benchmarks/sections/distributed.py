"""Section ``distributed``: the benchmark room baked on a local Dask cluster of 1 and 2 worker
processes against the plain local bake of the same scene and settings, and the bytes that travel.

- ``local_seconds``: ``bake(scene, settings)`` in this process, after one untimed warm-up bake
  (so the OpenCL program comes from the binary cache, as on a worker);
- ``workers_1_seconds`` / ``workers_2_seconds``: ``bake(scene, settings, client=...)`` on a fresh
  ``LocalCluster`` of ``--workers N`` (ies_bake.distributed.cluster_client), the first bake of the cluster: the worker
  side's BVH, OpenCL program and profile grids are built inside it (the cluster's start is not);
  ``overhead_1_worker`` = workers_1 / local - 1 (target <= 10 %), ``speedup_2_workers`` = local /
  workers_2 (2 cores are shared by both workers and the client, and each task already keeps every
  core busy through Embree and OpenCL: expect ~1);
- ``bit_identical``: every irradiance and coverage array of both cluster bakes equals the local one;
- bytes: ``scene_bytes`` (the pickled scene, broadcast once to each worker), ``task_arg_bytes``
  (what one task sends besides the scene future: settings, sizes, its bands), ``bytes_per_task``
  (what one task sends back: 16 bytes a texel of lightmap rows, plus 8 bytes a texel of texel
  areas for a map split over tasks; a map finished on its worker sends its dilated map and
  coverage instead), ``bytes_per_worker`` (2 workers: scene + arguments in, results out, mean over
  workers);
- light groups: the same bake on the 2 workers with ``light_groups="by-profile"``:
  ``groups`` (how many), ``groups_bytes_per_task`` (each task also sends 12 bytes a texel a group
  of its rows, or of the dilated layers of a map finished there), ``groups_seconds`` and
  ``groups_total_identical`` (its R, G, B equal the ungrouped local bake's: grouping never changes
  the total);
- per cluster: tasks, ``finished_on_workers`` (maps wholly in one task, dilated and with stats
  there) and per worker ``{tasks, seconds, bytes, stages}`` (the workers' stage seconds: setup,
  bvh_build (the wait not hidden by the program build), the tile stages, areas, dilate, stats).
"""
from __future__ import annotations

from dataclasses import replace
import pickle
import time

import numpy as np

from .. import scenes

NAME = "distributed"
TITLE = "Dask cluster: 1 and 2 local workers vs the local bake, bytes per task and per worker"
KEYS = ("distributed",)
TARGETS = {
    "distributed_overhead_1_worker": ("<", 0.10, "bake on a 1-worker LocalCluster over the local bake, minus 1 "
                                                 "(2048^2 room in full mode)"),
}
SUMMARY_ROWS = [
    ("distributed_local_seconds", "room bake, local", " s"),
    ("distributed_workers_1_seconds", "  on 1 Dask worker", " s"),
    ("distributed_workers_2_seconds", "  on 2 Dask workers", " s"),
    ("distributed_overhead_1_worker", "  overhead at 1 worker", "x"),
    ("distributed_speedup_2_workers", "  speed-up at 2 workers", "x"),
    ("distributed_bytes_per_task", "  bytes back per task", " B"),
    ("distributed_groups_bytes_per_task", "  bytes back per task, light groups by profile", " B"),
    ("distributed_scene_bytes", "  scene bytes per worker (once)", " B"),
]


def run(mode, ctx) -> dict:
    from ies_bake import bake
    from ies_bake.distributed import cluster_client
    from ies_bake.settings import BakeSettings

    ctx.log(TITLE)
    scene = scenes.benchmark_scene(mode.distributed_triangles, mode.distributed_lights)
    settings = BakeSettings(resolution=mode.distributed_resolution, samples=1, threads=ctx.threads,
                            previews=False, viewer=False)
    bake(scene, settings)                     # warm-up: PoCL's cache and the program binary
    t0 = time.perf_counter()
    local = bake(scene, settings)
    res = {"resolution": mode.distributed_resolution, "triangles": scenes.triangle_count(scene),
           "lights": mode.distributed_lights, "local_seconds": time.perf_counter() - t0,
           "scene_bytes": len(pickle.dumps(scene, protocol=pickle.HIGHEST_PROTOCOL)), "bit_identical": True}
    for n in (1, 2):
        with cluster_client(workers=n) as client:       # the LocalCluster of `--workers N`
            client.wait_for_workers(n, timeout=120)
            t0 = time.perf_counter()
            out = bake(scene, settings, client=client)
            res[f"workers_{n}_seconds"] = time.perf_counter() - t0
            if n == 2:                                  # the bytes light groups add, on the same cluster
                t0 = time.perf_counter()
                grouped = bake(scene, replace(settings, light_groups="by-profile"), client=client)
                res["groups_seconds"] = time.perf_counter() - t0
        d = out.report["distributed"]
        res[f"workers_{n}"] = {"tasks": d["tasks"], "workers": d["workers"], "bytes_per_task": d["bytes_per_task"],
                               "task_arg_bytes": d["task_arg_bytes"], "finished_on_workers": d["finished_on_workers"]}
        res["bit_identical"] &= all(np.array_equal(a.irradiance, b.irradiance) and np.array_equal(a.coverage, b.coverage)
                                    for a, b in zip(local.instances, out.instances))
        ctx.log(f"  {n} worker(s): {res[f'workers_{n}_seconds']:.2f} s vs local {res['local_seconds']:.2f} s")
    g = grouped.report["distributed"]
    res["groups"] = len(grouped.report["light_groups"])
    res["groups_bytes_per_task"] = g["bytes_per_task"]
    res["groups_total_identical"] = all(np.array_equal(a.irradiance, b.irradiance)
                                        for a, b in zip(local.instances, grouped.instances))
    ctx.log(f"  2 workers, {res['groups']} light groups: {res['groups_seconds']:.2f} s, "
            f"{g['bytes_per_task']:,.0f} B back per task")
    w2 = res["workers_2"]
    res["bytes_per_task"] = w2["bytes_per_task"]
    res["task_arg_bytes"] = w2["task_arg_bytes"]
    res["bytes_per_worker"] = float(np.mean([res["scene_bytes"] + w["tasks"] * w2["task_arg_bytes"] + w["bytes"]
                                             for w in w2["workers"].values()]))
    res["overhead_1_worker"] = res["workers_1_seconds"] / res["local_seconds"] - 1.0
    res["speedup_2_workers"] = res["local_seconds"] / res["workers_2_seconds"]
    return {"distributed": res}


def summary(res) -> dict:
    r = res.get("distributed") or {}
    return {key: r.get(key[len("distributed_"):]) for key, _, _ in SUMMARY_ROWS}

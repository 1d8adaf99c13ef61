"""Bakes on a Dask cluster (ies_bake.distributed): bit-identical to the local bake with a local
cluster, an external scheduler + workers and a worker killed mid-bake, light groups (every
group.* layer, bounces and relighting) included; clean errors for an unreachable scheduler, a
cluster without workers, a failing task and workers without ies_bake.

Real processes on 127.0.0.1 only, every one bounded by a timeout and killed in ``finally``."""
from __future__ import annotations

import json
import os
from pathlib import Path
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason="Dask is the optional extra ies_bake[distributed]")

from ies_bake.demo.room import build_demo_scene  # noqa: E402
from ies_bake.outputs.exr import read_exr  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
#: A small demo bake: ten lightmaps of 16..56 texels a side, a fraction of a second locally.
BAKE = ["--texel-density", "8", "--no-previews", "--no-viewer"]
BOUNCE = ["--bounces", "1", "--indirect-rays", "32"]
#: Light groups by profile (the demo's six) with two bounces: the groups' second bounce gathers
#: the radiosity of their first
GROUPS = ["--light-groups", "by-profile", "--bounces", "2", "--indirect-rays", "16"]


def _cli(*args, timeout=120):
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "ies_bake.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)
    return proc, time.perf_counter() - t0


def _bake(scene, out, *extra):
    proc, _ = _cli("bake", scene, "-o", out, *BAKE, *extra)
    assert proc.returncode == 0, proc.stderr
    return json.loads((Path(out) / "report.json").read_text())


def _assert_same_exrs(a: Path, b: Path):
    names = sorted(p.name for p in a.glob("*.exr"))
    assert names and names == sorted(p.name for p in b.glob("*.exr"))
    for name in names:
        x, y = read_exr(a / name), read_exr(b / name)
        assert np.array_equal(x.rgb, y.rgb) and np.array_equal(x.alpha, y.alpha), name
        assert x.layers.keys() == y.layers.keys()
        for layer in x.layers:
            assert np.array_equal(x.layers[layer], y.layers[layer]), f"{name} {layer} differs"
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo room and its local bakes: {"scene": path, "local": out, "local_bounce": out}."""
    root = tmp_path_factory.mktemp("dask_demo")
    scene = build_demo_scene(root / "scene" / "room.gltf")
    _bake(scene, root / "local")
    _bake(scene, root / "local_bounce", *BOUNCE)
    return {"scene": scene, "root": root, "local": root / "local", "local_bounce": root / "local_bounce"}


def test_importing_the_package_loads_no_dask():
    code = ("import sys, ies_bake, ies_bake.cli, ies_bake.bake; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60, cwd=REPO)


def test_local_cluster_cli_is_bit_identical(demo):
    root = demo["root"]
    rep = _bake(demo["scene"], root / "w2", "--workers", 2)
    _assert_same_exrs(demo["local"], root / "w2")
    d = rep["distributed"]
    assert sum(w["tasks"] for w in d["workers"].values()) == d["tasks"] > 1
    local = json.loads((demo["local"] / "report.json").read_text())
    for key in ("pairs", "pairs_culled", "rays", "inside_rays", "samples", "invalid_samples", "tiles",
                "rays_saved_by_exact_culling", "inside_samples_skipped"):
        assert rep[key] == local[key], key
    # every per-instance figure, the area-weighted ones included (texel areas come from the workers)
    assert rep["instances"] == local["instances"]
    assert all("areas" in w["stages"] for w in d["workers"].values())
    # the demo's maps are one band each: every instance is finished on a worker
    assert d["finished_on_workers"] == len(rep["instances"])
    # bounces: one pass over the cluster a bounce, gathering over the merged maps
    rep = _bake(demo["scene"], root / "w2_bounce", "--workers", 2, *BOUNCE)
    _assert_same_exrs(demo["local_bounce"], root / "w2_bounce")
    assert rep["distributed"]["bounce_tasks"] > 1
    local = json.loads((demo["local_bounce"] / "report.json").read_text())
    assert rep["gather_rays"] == local["gather_rays"] and rep["gather_points"] == local["gather_points"]


def test_light_groups_with_bounces_on_a_cluster_equal_the_local_bake(demo):
    from ies_bake import relight

    root = demo["root"]
    grid = ["--work-plane", "0.8", "--grid-spacing", "0.5"]      # its points gathered beside the groups'
    local = _bake(demo["scene"], root / "groups_local", *GROUPS, *grid)
    dist = _bake(demo["scene"], root / "groups_w2", "--workers", 2, *GROUPS, *grid)
    names = [g["name"] for g in local["light_groups"]]
    assert len(names) == 6
    # every layer (R, G, B, A, direct, indirect, group.<name>) bit for bit, and the files byte for byte
    _assert_same_exrs(root / "groups_local", root / "groups_w2")
    assert {f"group.{n}" for n in names} <= set(read_exr(root / "groups_w2" / dist["instances"][0]["exr"]).layers)
    assert dist["light_groups"] == local["light_groups"]
    assert dist["instances"] == local["instances"]          # stats["groups"] of every instance included
    assert all(sorted(i["groups"]) == sorted(names) for i in dist["instances"])
    d = dist["distributed"]
    assert d["finished_on_workers"] == len(dist["instances"]) and d["bounce_tasks"] > 1
    assert dist["gather_rays"] == local["gather_rays"]
    assert dist["grids"] == local["grids"] and d["grid_tasks"] > 1
    for suffix in (".csv", ".exr"):
        name = f"grids/work_plane{suffix}"
        assert (root / "groups_local" / name).read_bytes() == (root / "groups_w2" / name).read_bytes()
    factors = {names[0]: 0.0, names[2]: 3.0}
    a, b = relight(root / "groups_local", factors), relight(root / "groups_w2", factors)
    assert list(a) == list(b) and all(np.array_equal(a[n], b[n]) for n in a)
    moved = max(np.abs(a[i["name"]] - read_exr(root / "groups_local" / i["exr"]).rgb).max()
                for i in local["instances"])
    assert moved > 1.0                      # the factors really change the lightmaps (lux)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


def test_external_scheduler_and_workers(demo, tmp_path):
    """`dask scheduler` with no workers: a clean exit 2 in the timeout; with two `dask worker`s:
    the same EXRs as the local bake."""
    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen(dask + ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                      "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert sched_file.is_file(), "the scheduler did not start"
        proc, wall = _cli("bake", demo["scene"], "-o", tmp_path / "none", *BAKE, "--scheduler", sched_file,
                          "--connect-timeout", 2, timeout=30)
        assert proc.returncode == 2 and "no workers" in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and wall < 15
        for _ in range(2):
            procs.append(subprocess.Popen(dask + ["worker", "--scheduler-file", str(sched_file), "--nworkers", "1",
                                                  "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path))
        with distributed.Client(scheduler_file=str(sched_file), timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        rep = _bake(demo["scene"], tmp_path / "ext", "--scheduler", sched_file)
        _assert_same_exrs(demo["local"], tmp_path / "ext")
        assert sum(w["tasks"] for w in rep["distributed"]["workers"].values()) == rep["distributed"]["tasks"]
        # light groups on workers started by hand (they group the lights themselves)
        _bake(demo["scene"], tmp_path / "groups_local", "--light-groups", "by-node", *BOUNCE)
        rep = _bake(demo["scene"], tmp_path / "groups_ext", "--light-groups", "by-node", *BOUNCE, "--scheduler", sched_file)
        _assert_same_exrs(tmp_path / "groups_local", tmp_path / "groups_ext")
        assert len(rep["light_groups"]) == 7
    finally:
        _stop(procs[::-1])


class _KillingBar:
    """A tqdm-like bar (the protocol of ies_bake.progress.phase) that SIGKILLs one worker process
    when the first task is counted, while the other tasks are queued or running."""

    def __init__(self, pids):
        self.pids, self.killed, self.n = list(pids), None, 0

    def reset(self, total=None):
        self.total = total

    def set_description(self, desc, refresh=True):
        self.desc = desc

    def update(self, n=1):
        self.n += n
        if self.desc == "baking" and self.killed is None:
            self.killed = self.pids[-1]
            os.kill(self.killed, signal.SIGKILL)


def _lost_tasks(dask_scheduler) -> list:
    """On the scheduler: keys of bake tasks that left 'processing' other than by finishing."""
    return sorted({str(t[0]) for t in dask_scheduler.transition_log
                   if str(t[0]).startswith("ies-bake-span") and t[1] == "processing" and t[2] in ("released", "waiting")})


def test_worker_killed_mid_bake_gives_identical_output(demo, tmp_path):
    from ies_bake import bake
    from ies_bake.outputs.write import write_outputs
    from ies_bake.scene.build import load_scene
    from ies_bake.settings import BakeSettings

    settings = BakeSettings(texel_density=8.0, previews=False, viewer=False)
    scene = load_scene(demo["scene"])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                                  silence_logs=50) as cluster, distributed.Client(cluster) as client:
        pids = client.run(os.getpid)
        bar = _KillingBar(pids.values())
        result = bake(scene, settings, progress=bar, client=client)
        assert bar.killed is not None and bar.n == result.report["distributed"]["tasks"]
        with pytest.raises(ProcessLookupError):     # it really died (reaped by its nanny)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                os.kill(bar.killed, 0)
                time.sleep(0.05)
        # the tasks it was running went back from processing and ran again on another worker
        assert client.run_on_scheduler(_lost_tasks), "no task was lost with the killed worker"
    write_outputs(result, tmp_path / "killed")
    _assert_same_exrs(demo["local"], tmp_path / "killed")


def test_unreachable_scheduler_exits_2_within_the_timeout(demo, tmp_path):
    proc, wall = _cli("bake", demo["scene"], "-o", tmp_path / "out", "--scheduler",
                      f"tcp://127.0.0.1:{_free_port()}", "--connect-timeout", 3, timeout=30)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot reach" in lines[0] and "Traceback" not in proc.stderr
    assert wall < 10
    assert not (tmp_path / "out").exists()


def test_error_inside_a_task_is_the_local_error(demo, tmp_path):
    """A bad --device is found on the worker (the client builds no device without bounces): the
    user reads the line a local bake prints."""
    local, _ = _cli("bake", demo["scene"], "-o", tmp_path / "a", *BAKE, "--device", "9")
    remote, _ = _cli("bake", demo["scene"], "-o", tmp_path / "b", *BAKE, "--device", "9", "--workers", 1)
    assert local.returncode == remote.returncode == 2
    assert remote.stderr.strip() == local.stderr.strip() and len(local.stderr.strip().splitlines()) == 1
    assert "--device" in local.stderr


def test_workers_without_the_package_are_named():
    from importlib.metadata import PackageNotFoundError

    from ies_bake import __version__
    from ies_bake.distributed import check_workers
    from ies_bake.errors import BakeError

    class FakeClient:
        def __init__(self, answers):
            self.answers = answers

        def run(self, fn, *args, on_error="raise"):
            assert on_error == "return"
            return self.answers

    check_workers(FakeClient({"tcp://a:1": __version__, "tcp://b:2": __version__}))
    with pytest.raises(BakeError, match=r"1 Dask worker\(s\) do not have ies_bake installed \(tcp://b:2\)"):
        check_workers(FakeClient({"tcp://a:1": __version__, "tcp://b:2": PackageNotFoundError("ies_bake")}))
    with pytest.raises(BakeError, match="another ies_bake version"):
        check_workers(FakeClient({"tcp://a:1": "0.0.1"}))


@pytest.mark.parametrize("bounces", [[], BOUNCE], ids=["direct", "bounces"])
def test_calculation_grids_on_a_cluster_equal_the_local_grids(demo, bounces):
    # the grid points are split into tasks lit (and, with bounces, gathered) on the workers:
    # their files must equal the local bake's byte for byte
    root = demo["root"]
    tag = "bounce" if bounces else "direct"
    grid = ["--work-plane", "0.8", "--grid-spacing", "0.25", *bounces]
    local = _bake(demo["scene"], root / f"grid_local_{tag}", *grid)
    dist = _bake(demo["scene"], root / f"grid_w2_{tag}", "--workers", 2, *grid)
    _assert_same_exrs(root / f"grid_local_{tag}", root / f"grid_w2_{tag}")
    assert dist["distributed"]["grid_tasks"] > 1          # 357 points in several tasks
    assert local["grids"] and [g["lux_avg"] for g in dist["grids"]] == [g["lux_avg"] for g in local["grids"]]
    assert local["grids"][0]["light"] == ("direct+indirect" if bounces else "direct")
    for suffix in (".csv", ".exr"):
        a = (root / f"grid_local_{tag}" / "grids" / f"work_plane{suffix}").read_bytes()
        assert a == (root / f"grid_w2_{tag}" / "grids" / f"work_plane{suffix}").read_bytes()
    assert a and (root / f"grid_local_{tag}" / "grids" / "work_plane.csv").read_text().count("\n") > 4


def test_an_instance_split_over_tasks_equals_the_local_bake():
    """A map whose bands span several tasks is joined and finished on the client (rows and texel
    areas by row range), one in a single task on a worker: both equal the local bake's bit for bit."""
    from bake_helpers import instance, light, scene, unit_uv_quad
    from ies_bake import BakeSettings, bake
    from ies_bake.photometry import isotropic_profile

    big = instance(unit_uv_quad("floor", (-2, 0, 2), (4, 0, 0), (0, 0, -4)), node=0)
    small = instance(unit_uv_quad("tile", (-0.1, 0, -1.9), (0.2, 0, 0), (0, 0.2, 0)), node=1)
    sc = scene([big, small], [light(isotropic_profile(300.0), (0.3, 1.5, 0.2))])
    # the floor 128^2 texels in bands of 8 rows, the tile one band of its own
    settings = BakeSettings(texel_density=32, min_size=16, samples=2, tile_size=4096, previews=False, viewer=False)
    local = bake(sc, settings)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                                  silence_logs=50) as cluster, distributed.Client(cluster) as client:
        dist = bake(sc, settings, client=client)
    d = dist.report["distributed"]
    assert d["tasks"] > 2 and 0 < d["finished_on_workers"] < len(sc.instances)
    for a, b in zip(local.instances, dist.instances):
        assert np.array_equal(a.irradiance, b.irradiance) and np.array_equal(a.coverage, b.coverage), a.name
        assert a.stats == b.stats, a.name


def test_grouped_instance_split_over_tasks_with_emission_equals_the_local_bake(monkeypatch):
    """Group rows joined on the client (a map split over tasks), group atlases gathered on the
    workers, the ``emissive`` group: equal to the local bake bit for bit, and so is relight()."""
    from bake_helpers import instance, light, scene, unit_uv_quad
    from ies_bake import BakeSettings, bake, relight
    from ies_bake.photometry import isotropic_profile
    from ies_bake.scene import materials

    def emissive(scene_, index, texels, *, default_albedo=0.5, albedo=None):
        # the gathers' surface maps are made on the client, so the patch reaches both bakes
        k = len(texels)
        emi = np.full((k, 3), 15.0 if scene_.instances[index].name == "lamp_panel" else 0.0, np.float32)
        return np.full((k, 3), 0.6, np.float32), emi

    monkeypatch.setattr(materials, "surface_maps", emissive)
    big = instance(unit_uv_quad("floor", (-2, 0, 2), (4, 0, 0), (0, 0, -4)), node=0)
    wall = instance(unit_uv_quad("wall", (-0.5, 0, -1), (1, 0, 0), (0, 1, 0)), node=1)
    panel = instance(unit_uv_quad("lamp_panel", (-0.5, 1.5, -0.5), (1, 0, 0), (0, 0, 1)), node=2)
    lights = [light(isotropic_profile(300.0), (0.3, 1.2, 0.2), name="a"),
              light(isotropic_profile(120.0), (-1.0, 0.6, -0.4), name="b", color=(1.0, 0.5, 0.2))]
    lights[0].group, lights[1].group = "left", "right"
    sc = scene([big, wall, panel], lights)
    # the floor 128^2 texels in bands of 8 rows over several tasks, the others one band each
    settings = BakeSettings(texel_density=32, min_size=16, samples=2, tile_size=4096, bounces=2, indirect_rays=16,
                            previews=False, viewer=False)
    local = bake(sc, settings, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                                  silence_logs=50) as cluster, distributed.Client(cluster) as client:
        dist = bake(sc, settings, progress=False, client=client)
    d = dist.report["distributed"]
    assert d["tasks"] > 2 and 0 < d["finished_on_workers"] < len(sc.instances)
    assert [g["name"] for g in dist.report["light_groups"]] == ["left", "right", "emissive"]
    assert dist.report["light_groups"] == local.report["light_groups"]
    for a, b in zip(local.instances, dist.instances):
        assert np.array_equal(a.irradiance, b.irradiance) and np.array_equal(a.coverage, b.coverage), a.name
        assert a.layers.keys() == b.layers.keys() >= {"group.left", "group.right", "group.emissive"}
        for k in a.layers:
            assert np.array_equal(a.layers[k], b.layers[k]), (a.name, k)
        assert a.stats == b.stats, a.name
    assert local.instance("floor").stats["groups"]["emissive"]["lux_avg"] > 0
    factors = {"left": 0.5, "emissive": 2.0}
    x, y = relight(local, factors), relight(dist, factors)
    assert list(x) == list(y) and all(np.array_equal(x[n], y[n]) for n in x)

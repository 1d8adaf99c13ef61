"""Section ``process``: the benchmark room baked the way a user bakes it, one whole ``ies-bake bake``
process at a time, and where that process's wall time goes.

    ies-bake bake room.gltf -o OUT --resolution 1024 --samples 1

``room.gltf`` is the 8-light room of ``scenes.PROCESS_ROOM`` written with GltfBuilder (profiles
embedded). The kernel caches are warm the way a user's are after the documented first run: one
untimed ``ies-bake demo`` (which fills PoCL's cache and keeps the program binary) and one untimed
bake of the room, both in folders of this run. So is Python's bytecode: an installed ies_bake has
its ``.pyc`` files (pip compiles them), but a checkout run with ``PYTHONDONTWRITEBYTECODE`` set
compiles every ies_bake module from source in every process (~0.1-0.3 s here), so the children
write and read bytecode under a ``PYTHONPYCACHEPREFIX`` of this run (see BYTECODE). Then each timed
repeat is a new process; the split:

- ``interpreter``: a bare ``python -c pass`` (start-up and exit), median of the same repeats;
- ``imports_before_bake``: ``-X importtime`` of one extra bake process, minus that of ``python -c
  pass``: the imports that finish before ``bake()`` is called (see BAKE_ANCHOR); importtime's own
  overhead inflates it by a few per cent;
- ``load``, ``bake`` and ``write``: report.json ``seconds`` of the timed runs (medians; ``stages``
  holds every stage): ``bake`` = ``total`` - ``load`` - the files the CLI's streaming writer wrote
  while the bake ran (``write_seconds.streamed_during_bake``: each lightmap's EXR and previews as
  soon as it is finished), ``write`` = ``seconds.write`` (the rest: baked glTF, viewer, report.json,
  moving the streamed files in) + those streamed seconds; the modules a stage imports lazily
  (pyopencl and embreex in the bake, OpenEXR and the preview code in the write) are in its time;
- ``other``: the wall time left (argument parsing, thread and OpenCL teardown, exit).

Each timed room process starts after ``Mode.process_idle_s`` seconds of idle (3 s; 0 in
``--smoke``), as a user's single run does: on a VM with free page reporting (the benchmark VM's
guest kernel hands free memory back to the host after ~2 s), a process started right after another
reuses the memory the last one freed, while one started after a pause faults it in from the host
again. Back to back the room's process measured 1.15-1.17 s, after 3 s idle 1.23 s (and 1.67 s
with numpy's arrays on huge pages, ies_bake.process); ``idle_before_each_seconds`` records it.

``imports_seconds`` (the issue's imports budget) is every import of the process beyond a bare
interpreter's, wherever it ran, split by package in ``imports_by_package``.

``rebake``: the same command re-baking the room with ies_bake.reuse's disk cache on (one untimed
bake fills it), as a designer re-runs it after editing lights: the buried-sample test and the
texel areas are read, not computed. Every other figure is of cold processes (the children run
with ``IES_BAKE_GEOMETRY_CACHE=0``, common.child_env).

``numpy``: the same command with ``--device numpy`` (the plain-numpy twin) and with the default
OpenCL device on a small room, each a whole process: ``numpy_vs_opencl_process`` is the ratio of
their wall times, ``numpy_vs_opencl_bake`` of their bake totals.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .. import scenes
from ..common import child_env, cli_command, median, stage_medians

NAME = "process"
TITLE = "the room, whole `ies-bake bake` process: wall time and its split"
KEYS = ("process",)
#: Blender Cycles' best setting for the room took 4.43 s on the issue's VM; the target is 10x that.
CYCLES_ROOM_SECONDS = 4.43
TARGETS = {
    "room_process_seconds": ("<", CYCLES_ROOM_SECONDS / 10,
                             "`ies-bake bake room.gltf --resolution 1024 --samples 1` wall time, new process, warm "
                             "kernel caches, previews and baked glTF included (10x Cycles' 4.43 s)"),
    "room_imports_seconds": ("<", 0.1, "imports of that process beyond a bare interpreter's (-X importtime)"),
    "room_write_seconds": ("<", 0.1, "its output writing: EXR and previews (streamed while the bake runs), baked "
                                     "glTF, viewer, report (report.json seconds.write + streamed_during_bake)"),
}
SUMMARY_ROWS = [
    ("room_process_seconds", "room `ies-bake bake`, whole process", " s"),
    ("room_interpreter_seconds", "  bare interpreter start + exit", " s"),
    ("room_imports_seconds", "  imports, all (-X importtime)", " s"),
    ("room_imports_before_bake_seconds", "  imports before the bake starts", " s"),
    ("room_load_seconds", "  load (glTF, profiles)", " s"),
    ("room_bake_seconds", "  bake stages after load (with their imports)", " s"),
    ("room_write_seconds", "  write: EXR, previews, glTF (with imports)", " s"),
    ("room_other_seconds", "  rest (arguments, teardown, exit)", " s"),
    ("room_rebake_process_seconds", "room re-bake, geometry pass from the disk cache, whole process", " s"),
    ("room_numpy_vs_opencl_process", "small room: numpy twin / OpenCL, whole process", "x"),
    ("room_numpy_vs_opencl_bake", "small room: numpy twin / OpenCL, bake only", "x"),
]

_IMPORT_LINE = re.compile(r"import time:\s+(\d+)\s+\|\s+(\d+)\s+\|(\s*)(\S+)")
#: ``ies-bake bake`` imports this right before it calls ``bake()`` (cli._cmd_bake): imports that
#: finish up to it happen before the bake; later ones inside a stage (pyopencl, embreex in the
#: bake, OpenEXR and the preview code in the write), so their time is in that stage's seconds.
BAKE_ANCHOR = "ies_bake.outputs.write"
#: Environment of the timed children: bytecode kept under the run's own folder (``{work}``), as an
#: installed package keeps it; PYTHONDONTWRITEBYTECODE is removed (the untimed warm-ups write it).
BYTECODE = {"PYTHONPYCACHEPREFIX": "{work}/pycache"}
#: Packages under this many seconds of imports are summed as "other".
SMALL_IMPORT_S = 0.002


def import_profile(stderr: str) -> dict:
    """From ``-X importtime`` output: ``total`` seconds (the sum of every module's *self* time, so
    each microsecond counts once, under the package that spent it), ``before_bake`` (the part
    that finished by BAKE_ANCHOR; all of it when the anchor is absent) and ``by_package``
    (top-level package -> seconds; the standard library as "stdlib", small ones as "other")."""
    total, before, by, seen_anchor = 0.0, 0.0, {}, False
    stdlib = getattr(sys, "stdlib_module_names", frozenset())
    for line in stderr.splitlines():
        m = _IMPORT_LINE.match(line)
        if m is None:
            continue
        s = int(m.group(1)) * 1e-6
        name = m.group(4)
        root = name.split(".")[0]
        root = "stdlib" if root in stdlib or root.startswith("_") else root
        total += s
        if not seen_anchor:
            before += s
        seen_anchor = seen_anchor or name == BAKE_ANCHOR
        by[root] = by.get(root, 0.0) + s
    grouped = {k: v for k, v in by.items() if v >= SMALL_IMPORT_S}
    grouped["other"] = sum(v for v in by.values() if v < SMALL_IMPORT_S)
    return {"total": total, "before_bake": before if seen_anchor else total,
            "by_package": dict(sorted(grouped.items(), key=lambda kv: -kv[1]))}


def _run(cmd: list[str], env: dict, cwd: Path, timeout: float = 600) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=str(cwd))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    return wall, proc


def bake_args(scene: Path, out: Path, resolution: int, *extra: str) -> list[str]:
    return ["bake", str(scene), "-o", str(out), "--resolution", str(resolution), "--samples", "1", *extra]


def _timed_bakes(work: Path, env: dict, scene: Path, resolution: int, repeats: int, tag: str,
                 *extra: str, idle: float = 0.0) -> list[dict]:
    runs = []
    for i in range(repeats):
        out = work / f"{tag}_{i}"
        if idle > 0:
            time.sleep(idle)
        wall, _ = _run(cli_command(*bake_args(scene, out, resolution, *extra)), env, work)
        rep = json.loads((out / "report.json").read_text())
        streamed = rep.get("write_seconds", {}).get("streamed_during_bake", {})
        runs.append({"wall_seconds": wall, "seconds": rep["seconds"], "pairs": rep["pairs"],
                     "inside_samples_reused": rep.get("inside_samples_reused", 0), "samples": rep.get("samples", 0),
                     "streamed_write_seconds": float(sum(streamed.values())),
                     "rays": rep["rays"], "device": rep["device"].get("program", rep["device"].get("backend"))})
    return runs


def bench_process(mode, log) -> dict:
    with tempfile.TemporaryDirectory(prefix="ies_bake_process_") as tmp:
        work = Path(tmp)
        env = child_env(str(work / "pocl"), str(work / "programs"))
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env.update({k: v.format(work=work) for k, v in BYTECODE.items()})
        (work / "pocl").mkdir()
        room = work / "room.gltf"
        written = scenes.write_room_gltf(room)
        # warm caches as after the documented first run, then one untimed bake of the room
        _run(cli_command("demo", "-o", str(work / "demo"), "--texel-density", "4", "--no-previews"), env, work)
        _run(cli_command(*bake_args(room, work / "warm", mode.process_resolution)), env, work)
        runs, bare = [], []
        for i in range(mode.process_repeats):      # interleaved with the interpreter baseline
            runs += _timed_bakes(work, env, room, mode.process_resolution, 1, f"run{i}", idle=mode.process_idle_s)
            bare.append(_run([sys.executable, "-c", "pass"], env, work)[0])
        _, proc = _run([sys.executable, "-X", "importtime", "-m", "ies_bake.cli",
                        *bake_args(room, work / "importtime", mode.process_resolution)], env, work)
        imp = import_profile(proc.stderr)
        _, proc0 = _run([sys.executable, "-X", "importtime", "-c", "pass"], env, work)
        imp_bare = import_profile(proc0.stderr)["total"]
        bytecode_files = sum(1 for _ in (work / "pycache").rglob("*.pyc"))
        log(f"       room {mode.process_resolution}^2: {median(r['wall_seconds'] for r in runs):.3f} s per process")
        warm_env = {**env, "IES_BAKE_GEOMETRY_CACHE": "1"}
        _run(cli_command(*bake_args(room, work / "rebake_fill", mode.process_resolution)), warm_env, work)
        rebakes = _timed_bakes(work, warm_env, room, mode.process_resolution, max(1, mode.process_repeats // 2),
                               "rebake", idle=mode.process_idle_s)
        if any(r["inside_samples_reused"] != r["samples"] for r in rebakes) or any(
                r["inside_samples_reused"] for r in runs):
            raise RuntimeError("the re-bakes did not all reuse the geometry pass, or a cold run did")
        small = room                               # the same room at a small lightmap size
        n = max(1, mode.process_repeats // 2)
        numpy_runs, cl_runs = [], []
        for i in range(n):
            numpy_runs += _timed_bakes(work, env, small, mode.process_numpy_resolution, 1, f"np{i}",
                                       "--device", "numpy")
            cl_runs += _timed_bakes(work, env, small, mode.process_numpy_resolution, 1, f"cl{i}")
    stages = stage_medians([{"seconds": r["seconds"]} for r in runs])
    wall = median(r["wall_seconds"] for r in runs)
    interp = median(bare)
    imports = max(imp["total"] - imp_bare, 0.0)
    imports_before = max(imp["before_bake"] - imp_bare, 0.0)
    load = stages.get("load", 0.0)
    streamed = median(r["streamed_write_seconds"] for r in runs)
    bake = stages.get("total", 0.0) - load - streamed
    write = stages.get("write", 0.0) + streamed
    np_wall, cl_wall = median(r["wall_seconds"] for r in numpy_runs), median(r["wall_seconds"] for r in cl_runs)
    np_bake = median(r["seconds"]["total"] for r in numpy_runs)
    cl_bake = median(r["seconds"]["total"] for r in cl_runs)
    return {
        "command": cli_command(*bake_args(Path("room.gltf"), Path("OUT"), mode.process_resolution)),
        "scene": {**written, "resolution": mode.process_resolution},
        "runs": runs,
        "wall_seconds": wall,
        "wall_seconds_repeats": [r["wall_seconds"] for r in runs],
        "idle_before_each_seconds": mode.process_idle_s,
        "stages": stages,
        # sequential parts of the wall time: lazy imports inside the bake and the write are in
        # those two figures; "imports" counts every import, wherever it ran
        "split": {"interpreter": interp, "imports_before_bake": imports_before, "load": load, "bake": bake,
                  "write": write, "other": wall - interp - imports_before - load - bake - write},
        "write_streamed_during_bake_seconds": streamed,
        "bytecode_files": bytecode_files,        # .pyc the children read (written by the warm-ups)
        "imports_seconds": imports,
        "imports_inside_stages_seconds": imports - imports_before,
        "interpreter_seconds_repeats": bare,
        "imports_total_seconds": imp["total"], "imports_bare_interpreter_seconds": imp_bare,
        "imports_by_package": imp["by_package"],
        "rebake": {"runs": rebakes, "wall_seconds": median(r["wall_seconds"] for r in rebakes),
                   "stages": stage_medians([{"seconds": r["seconds"]} for r in rebakes])},
        "numpy": {
            "resolution": mode.process_numpy_resolution,
            "numpy_runs": numpy_runs, "opencl_runs": cl_runs,
            "numpy_wall_seconds": np_wall, "opencl_wall_seconds": cl_wall,
            "numpy_bake_seconds": np_bake, "opencl_bake_seconds": cl_bake,
            "numpy_vs_opencl_process": np_wall / cl_wall,
            "numpy_vs_opencl_bake": np_bake / cl_bake,
        },
    }


def run(mode, ctx) -> dict:
    return {"process": bench_process(mode, ctx.log)}


def summary(res: dict) -> dict:
    p = res["process"]
    sp = p["split"]
    return {
        "room_process_seconds": p["wall_seconds"],
        "room_interpreter_seconds": sp["interpreter"],
        "room_imports_seconds": p["imports_seconds"],
        "room_imports_before_bake_seconds": sp["imports_before_bake"],
        "room_load_seconds": sp["load"],
        "room_bake_seconds": sp["bake"],
        "room_write_seconds": sp["write"],
        "room_other_seconds": sp["other"],
        "room_rebake_process_seconds": p["rebake"]["wall_seconds"],
        "room_numpy_vs_opencl_process": p["numpy"]["numpy_vs_opencl_process"],
        "room_numpy_vs_opencl_bake": p["numpy"]["numpy_vs_opencl_bake"],
    }


def table_lines(res: dict) -> list[str]:
    p = res["process"]
    top = ", ".join(f"{k} {v:.3f}" for k, v in list(p["imports_by_package"].items())[:6])
    return [f"  room process ({p['scene']['triangles']:,} triangles, {p['scene']['lights']} lights, "
            f"{p['scene']['resolution']}^2): median of {len(p['runs'])}, {p['idle_before_each_seconds']:g} s idle "
            f"before each: {p['wall_seconds']:.3f} s; "
            f"imports by package (s, with importtime): {top}"]

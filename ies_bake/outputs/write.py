"""The outputs stage: EXR per instance, previews, baked glTF and report.json, as one folder.

Everything goes into a staging folder that replaces OUT in one step (:mod:`.folder`), so OUT is
always a complete set. Within it, :func:`plan_names` gives every file a distinct name, ignoring
case: ``report.json``, the folder marker and the baked glTF (+ ``.bin``) first, then per instance,
in order, the first stem ``s`` among ``<name>``, ``<name>_1``, ... whose ``s.exr``, ``s.png`` and
``s.lux.png`` are all free (so instances ``a`` and ``a.lux`` never share ``a.lux.png``); files the
glTF copies from the input (textures, IES) are renamed if they would land on any of these.

Speed: each instance's EXR and previews are one job on a thread pool (OpenEXR's ZIP and Pillow's
zlib release the GIL), and OpenEXR compresses blocks of scanlines on its own threads too; the
tone-mapped PNG uses zlib level 1 (see :mod:`.preview`). Nothing is written twice.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import json
import os
from pathlib import Path
import time
from typing import TYPE_CHECKING, Mapping

from .. import __version__, atomic
from ..progress import phase
from ..scene.gltf_baked import write_baked_gltf
from .exr import write_exr
from .folder import MARKER, OutputFolder
from .preview import lux_png, tonemap_png

if TYPE_CHECKING:
    from ..bake import BakeResult

REPORT = "report.json"
BAKED_SUFFIX = ".baked"


def baked_stem(stem: str) -> str:
    """``<stem>.baked`` without repeating the suffix: re-baking ``scene.baked.gltf`` gives
    ``scene.baked.gltf`` again, not ``scene.baked.baked.gltf``."""
    while stem.lower().endswith(BAKED_SUFFIX) and len(stem) > len(BAKED_SUFFIX):
        stem = stem[: -len(BAKED_SUFFIX)]
    return stem + BAKED_SUFFIX


def plan_names(instance_names, taken=()) -> list[tuple[str, str, str]]:
    """(exr, png, lux png) file names per instance, distinct from each other and from ``taken``
    (see the module docstring); deterministic in the instance order."""
    used = {t.lower() for t in taken}
    plan = []
    for name in instance_names:
        stem, k = name, 0
        while True:
            files = (f"{stem}.exr", f"{stem}.png", f"{stem}.lux.png")
            if not any(f.lower() in used for f in files):
                break
            k += 1
            stem = f"{name}_{k}"
        used.update(f.lower() for f in files)
        plan.append(files)
    return plan


def write_outputs(result: BakeResult, out_dir, *, scene_name: str | None = None,
                  extra: Mapping[str, bytes] | None = None, progress=None) -> dict:
    """Write ``OUT/<instance>.exr`` (R, G, B lux, A coverage), previews, ``OUT/<scene>.baked.gltf``
    and ``OUT/report.json`` as one unit replacing OUT (module docstring).

    extra : relative ``/``-separated name -> bytes, further files of the set (the demo's scene
        and profiles). progress : a tqdm-like bar (see :mod:`ies_bake.progress`), counted in files.
    Returns the report, with ``seconds.write`` (wall seconds from here to report.json, every EXR,
    PNG and glTF fsynced) and an ``outputs`` section listing the final paths.
    Raises BakeError when OUT is a file or a non-empty folder ies_bake did not write.
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    settings = result.settings
    report = dict(result.report)
    scene = result.scene
    asset = getattr(scene, "asset", None)
    gltf_name = None
    if asset is not None:
        stem = scene_name or (Path(scene.path).stem if scene.path else "scene")
        gltf_name = baked_stem(stem) + ".gltf"
    extra = dict(extra or {})
    taken = [REPORT, MARKER, *extra]
    if gltf_name:
        taken += [gltf_name, gltf_name[:-5] + ".bin"]
    plan = plan_names([r.name for r in result.instances], taken)
    reserved = [f for files in plan for f in files] + [REPORT, MARKER, *extra]
    n_files = len(result.instances) * (3 if settings.previews else 1) + bool(gltf_name) + len(extra) + 1
    phase(progress, "writing", n_files, "file")

    folder = OutputFolder(out_dir)
    out = folder.out
    times = {"exr": 0.0, "previews": 0.0, "gltf": 0.0}
    with folder:
        stage = folder.path
        for rel, data in extra.items():
            atomic.write_bytes(stage / rel, data)
            _done(folder, progress)

        def one(i):
            r, (exr, png, lux) = result.instances[i], plan[i]
            t = time.perf_counter()
            write_exr(stage / exr, r.irradiance, r.coverage, half=settings.half, layers=r.layers, attributes={
                "units": "lux (lm/m^2) per channel; A = texel coverage",
                "version": __version__,
                "instance": r.name,
                "node": int(r.node),
                "settings": settings.to_dict(),
                "uv_set": report["uv_set"],
                "lights": report["lights"],
            })
            te = time.perf_counter()
            if settings.previews:
                atomic.write_bytes(stage / png, tonemap_png(r.irradiance, r.coverage))
                atomic.write_bytes(stage / lux, lux_png(r.name, r.irradiance, r.coverage))
            return te - t, time.perf_counter() - te

        workers = settings.threads or os.cpu_count() or 1
        _exr_threads(workers)
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="ies_bake-write") as pool:
            for te, tp in pool.map(one, range(len(plan))):  # in order: the hook counts are deterministic
                times["exr"] += te
                times["previews"] += tp
                _done(folder, progress, 3 if settings.previews else 1)
        instances = [dict(inst) for inst in report["instances"]]
        for inst, (exr, png, lux) in zip(instances, plan):
            inst["exr"] = exr
            if settings.previews:
                inst["previews"] = [png, lux]
        report["instances"] = instances
        written = {"scene": getattr(scene, "path", None), "folder": str(out),
                   "exr": [str(out / f[0]) for f in plan],
                   "previews": [str(out / p) for f in plan for p in f[1:]] if settings.previews else [],
                   "gltf": None, "copied": [], "report": str(out / REPORT)}
        if gltf_name:
            t = time.perf_counter()
            files = write_baked_gltf(asset, stage / gltf_name, {
                int(r.node): {"uri": f[0], "texCoord": report["uv_set"]} for r, f in zip(result.instances, plan)
            }, reserved=reserved)
            times["gltf"] = time.perf_counter() - t
            written["gltf"] = str(out / gltf_name)
            written["copied"] = [str(out / f) for f in files if f != gltf_name]
            _done(folder, progress)
        # sums over the pool's jobs (they overlap): where the write time goes, not wall time
        report["write_seconds"] = times
        report["seconds"] = {**report["seconds"], "write": time.perf_counter() - t0}
        report["cpu_seconds"] = {**report.get("cpu_seconds", {}), "write": time.process_time() - c0}
        report["outputs"] = written
        atomic.write_text(stage / REPORT, json.dumps(report, indent=2))
        _done(folder, progress)
    result.report = report
    return report


def _done(folder: OutputFolder, progress, n: int = 1) -> None:
    folder.wrote(n)
    if progress is not None:
        progress.update(n)


def _exr_threads(n: int) -> None:
    """Let OpenEXR compress blocks of scanlines on ``n`` threads (its default is none): a
    2048^2 lightmap writes ~1.5x faster on 2 cores, byte for byte the same file."""
    import OpenEXR

    if OpenEXR.global_thread_count() != n:
        OpenEXR.set_global_thread_count(n)

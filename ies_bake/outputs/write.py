"""The outputs stage: EXR per instance, previews, baked glTF and report.json, as one folder.

Everything goes into a staging folder that replaces OUT in one step (:mod:`.folder`), so OUT is
always a complete set. Within it, :func:`plan_names` gives every file a distinct name, ignoring
case: ``report.json``, the folder marker and the baked glTF (+ ``.bin``) first, then per instance,
in order, the first stem ``s`` among ``<name>``, ``<name>_1``, ... whose ``s.exr``, ``s.png`` and
``s.lux.png`` are all free (so instances ``a`` and ``a.lux`` never share ``a.lux.png``); files the
glTF copies from the input (textures, IES) are renamed if they would land on any of these.

Speed: each instance's EXR and previews are one job on a thread pool (OpenEXR's ZIP and Pillow's
zlib release the GIL), and OpenEXR compresses blocks of scanlines on its own threads too; after
the EXR, the two previews are made side by side where a core is free (a streamed lightmap, or a
pool with fewer instances than threads); the tone-mapped PNG uses zlib level 1 (see
:mod:`.preview`). Nothing is written twice.

Streaming: a :class:`LightmapWriter` passed to the bake writes each instance's files the moment
its lightmap is finished, into a spill folder beside OUT, and drops the arrays, so a bake of many
instances holds one finished lightmap at a time; :func:`write_outputs` then moves those files into
the set (one rename each, same file system), so OUT still changes as one unit.

Nothing non-finite is ever written: a NaN or infinity in a lightmap or in the report is a
:class:`~ies_bake.errors.BakeError` (:mod:`.finite`), raised before OUT changes.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import os
from pathlib import Path
import shutil
import tempfile
import threading
import time
from typing import TYPE_CHECKING, Mapping

from .. import __version__, atomic
from ..progress import phase
from ..scene.gltf_baked import write_baked_gltf
from .exr import write_exr
from ..jsonutil import dumps
from .finite import check_lightmap, check_result
from .folder import MARKER, OutputFolder
from .preview import lux_png, tonemap_png
from .report import instance_entries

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


def _write_instance(folder: Path, names: tuple[str, str, str], r, settings, info: dict,
                    split_previews: bool = False) -> tuple[float, float]:
    """Write instance result ``r``'s EXR and (with ``settings.previews``) its two PNGs into
    ``folder`` under ``names`` (exr, png, lux png); ``info``: ``lights`` and ``uv_set`` for the EXR
    header; ``split_previews``: make the false-colour PNG on a thread of its own while this one
    makes the tone-mapped PNG (for a caller with an idle core). Returns the seconds spent on the
    EXR and on the previews."""
    exr, png, lux = names
    t = time.perf_counter()
    write_exr(folder / exr, r.irradiance, r.coverage, half=settings.half, layers=r.layers, attributes={
        "units": "lux (lm/m^2) per channel; A = texel coverage",
        "version": __version__,
        "instance": r.name,
        "node": int(r.node),
        "settings": settings.to_dict(),
        "uv_set": info["uv_set"],
        "lights": info["lights"],
    })
    te = time.perf_counter()
    # The previews follow the EXR: OpenEXR's own threads already compress it on every core, and
    # making the previews beside it was no faster (three A/Bs of whole room processes). After
    # it, the two previews are independent and each runs on one core (numpy's passes and zlib
    # release the GIL): together they took 0.076 s instead of 0.113 s for the room's map.
    if settings.previews:
        # the title's average is the report's, weighted by world area (not the texels' mean)
        avg = (r.stats or {}).get("lux_avg")
        if split_previews:
            tone, false_colour = _both(lambda: tonemap_png(r.irradiance, r.coverage),
                                       lambda: lux_png(r.name, r.irradiance, r.coverage, avg=avg))
        else:
            tone, false_colour = tonemap_png(r.irradiance, r.coverage), lux_png(r.name, r.irradiance, r.coverage, avg=avg)
        atomic.write_bytes(folder / png, tone)
        atomic.write_bytes(folder / lux, false_colour)
    return te - t, time.perf_counter() - te


def _both(here, there):
    """(here(), there()), with ``there`` on a new thread while ``here`` runs on this one; the first
    error (this thread's, then the other's) is raised once both have finished."""
    box: dict = {}

    def job():
        try:
            box["value"] = there()
        except BaseException as e:      # handed to the caller below
            box["error"] = e

    worker = threading.Thread(target=job, name="ies_bake-preview", daemon=True)
    worker.start()
    try:
        value = here()
    finally:
        worker.join()
    if "error" in box:
        raise box["error"]
    return value, box["value"]


class LightmapWriter:
    """``with LightmapWriter(out, settings) as w:`` ``bake(..., on_lightmap=w)`` then
    ``write_outputs(..., streamed=w)``: each finished lightmap's files are written at once into a
    spill folder beside ``out`` and the result is kept without its arrays (``irradiance`` and
    ``coverage`` None, no layers). Leaving the block removes the spill folder (whatever
    write_outputs did not take)."""

    def __init__(self, out_dir, settings):
        self.out = Path(os.path.realpath(os.fspath(out_dir)))
        self.settings = settings
        self.spill: Path | None = None
        self.files: dict[str, tuple[str, str, str]] = {}     # instance name -> spilled file names
        self.written: list[str] = []                          # every instance streamed, in order
        self.layers: dict[str, tuple[str, ...]] = {}          # instance name -> its EXR's extra layers
        self.seconds = {"exr": 0.0, "previews": 0.0}         # spent writing during the bake

    def __enter__(self) -> "LightmapWriter":
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.spill = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.spill-", dir=self.out.parent))
        return self

    def __exit__(self, *exc) -> None:
        if self.spill is not None:
            shutil.rmtree(self.spill, ignore_errors=True)

    def __call__(self, r, info: dict):
        from ..bake import InstanceResult

        if self.spill is None:
            raise RuntimeError("use LightmapWriter as a context manager (with LightmapWriter(...) as w)")
        check_lightmap(r.name, irradiance=r.irradiance, coverage=r.coverage,
                       **{f"layer {k!r}": v for k, v in (r.layers or {}).items()})
        # instance names are unique and file-safe (scene.model.safe_name); write_outputs renames
        # the files should they collide with another output
        names = (f"{r.name}.exr", f"{r.name}.png", f"{r.name}.lux.png")
        cores = _cores(self.settings)
        _exr_threads(cores)     # as write_outputs does
        try:
            # one lightmap at a time, on the bake's thread: another core is free for the previews
            te, tp = _write_instance(self.spill, names, r, self.settings, info, split_previews=cores > 1)
        except OSError as e:      # name the file the user will look for, not the spill folder's
            where = str(e.filename or "").replace(str(self.spill), str(self.out)) or str(self.out / names[0])
            raise OSError(e.errno, e.strerror or str(e), where) from None
        self.files[r.name] = names
        self.written.append(r.name)
        self.layers[r.name] = tuple(r.layers or {})      # the result handed back holds no arrays
        self.seconds["exr"] += te
        self.seconds["previews"] += tp
        return InstanceResult(r.name, r.node, r.width, r.height, None, None, r.stats, {})

    def take(self, name: str, names: tuple[str, str, str], folder: Path) -> bool:
        """Move instance ``name``'s spilled files into ``folder`` under ``names``; False if it was
        not streamed."""
        spilled = self.files.pop(name, None)
        if spilled is None:
            return False
        for src, dst in zip(spilled, names):
            if (self.spill / src).exists():
                os.replace(self.spill / src, folder / dst)
        return True


def write_outputs(result: BakeResult, out_dir, *, scene_name: str | None = None,
                  extra: Mapping[str, bytes] | None = None, progress=None,
                  streamed: LightmapWriter | None = None) -> dict:
    """Write ``OUT/<instance>.exr`` (R, G, B lux, A coverage), previews, ``OUT/<scene>.baked.gltf``
    and ``OUT/report.json`` as one unit replacing OUT (module docstring).

    extra : relative ``/``-separated name -> bytes, further files of the set (the demo's scene
        and profiles). progress : a tqdm-like bar (see :mod:`ies_bake.progress`), counted in files.
    streamed : the :class:`LightmapWriter` the bake handed its lightmaps to: their files are moved
        into the set instead of written.
    Returns the report, with ``seconds.write`` (wall seconds from here to report.json, every EXR,
    PNG and glTF fsynced) and an ``outputs`` section listing the final paths.
    Raises BakeError when OUT is a file or a non-empty folder ies_bake did not write.
    """
    check_result(result)                      # no NaN or infinity reaches a file
    t0 = time.perf_counter()
    c0 = time.process_time()
    settings = result.settings
    report = dict(result.report)
    scene = result.scene
    # the set that was baked (bake_report); a hand-built result falls back to its scene / settings
    report.setdefault("uv_set", int(getattr(scene, "uv_set", settings.uv_set)))
    asset = getattr(scene, "asset", None)
    gltf_name = None
    if asset is not None:
        stem = scene_name or (Path(scene.path).stem if scene.path else "scene")
        gltf_name = baked_stem(stem) + ".gltf"
    from ..analysis.files import GRIDS_DIR, REPORT_HTML, analysis_files

    analysis = analysis_files(result)                             # grids/, report.html
    extra = {**analysis, **dict(extra or {})}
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

        info = {"lights": report["lights"], "uv_set": report["uv_set"]}

        workers = _cores(settings)
        split = len(plan) < workers        # split the previews only while the pool leaves a core idle

        def one(i):
            r = result.instances[i]
            if streamed is not None and streamed.take(r.name, plan[i], stage):
                return 0.0, 0.0
            return _write_instance(stage, plan[i], r, settings, info, split_previews=split)

        _exr_threads(workers)
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="ies_bake-write") as pool:
            for te, tp in pool.map(one, range(len(plan))):  # in order: the hook counts are deterministic
                times["exr"] += te
                times["previews"] += tp
                _done(folder, progress, 3 if settings.previews else 1)
        instances = [dict(inst) for inst in report.get("instances") or instance_entries(result.instances)]
        for inst, (exr, png, lux) in zip(instances, plan):
            inst["exr"] = exr
            if settings.previews:
                inst["previews"] = [png, lux]
        report["instances"] = instances
        written = {"scene": getattr(scene, "path", None), "folder": str(out),
                   "exr": [str(out / f[0]) for f in plan],
                   "previews": [str(out / p) for f in plan for p in f[1:]] if settings.previews else [],
                   "gltf": None, "copied": [], "report": str(out / REPORT),
                   "report_html": str(out / REPORT_HTML) if REPORT_HTML in analysis else None,
                   "grids": [str(out / rel) for rel in analysis if rel.startswith(GRIDS_DIR + "/")]}
        if report.get("grids"):
            # each grid's files, relative to OUT as the instances' "exr" (analysis.files names them)
            report["grids"] = [{**g, "files": {ext: f"{GRIDS_DIR}/{g['name']}.{ext}" for ext in ("csv", "exr", "png")
                                               if f"{GRIDS_DIR}/{g['name']}.{ext}" in analysis}}
                               for g in report["grids"]]
        if gltf_name:
            t = time.perf_counter()
            files = write_baked_gltf(asset, stage / gltf_name, {
                int(r.node): {"uri": f[0], "texCoord": report["uv_set"]} for r, f in zip(result.instances, plan)
            }, reserved=reserved)
            times["gltf"] = time.perf_counter() - t
            written["gltf"] = str(out / gltf_name)
            written["copied"] = [str(out / f) for f in files if f != gltf_name]
            _done(folder, progress)
        if gltf_name and settings.viewer and not result.instances:
            # nothing to show (every mesh node skipped, see the warnings; grids may still hold
            # results): the viewer needs a lightmap
            report["warnings"] = [*report.get("warnings", []), "no lightmap was baked, so no viewer is written"]
        elif gltf_name and settings.viewer:
            from .viewer import write_viewer

            t = time.perf_counter()
            # the layers in the EXRs: a streamed result (LightmapWriter) no longer holds its arrays
            names = {name for r in result.instances for name in (r.layers or {})}
            if streamed is not None:
                names.update(n for r in result.instances for n in streamed.layers.get(r.name, ()))
            if names:
                report["layers"] = sorted(n for n in names if not n.startswith("group."))   # groups: light_groups
            pages = write_viewer(stage, {**report, "outputs": written})
            written["viewer"] = [str(out / Path(p).relative_to(stage)) for p in pages]
            times["viewer"] = time.perf_counter() - t
        # sums over the pool's jobs (they overlap): where the write time goes, not wall time;
        # files a LightmapWriter wrote while the bake ran are inside the bake's seconds, listed apart
        if streamed is not None:
            times["streamed_during_bake"] = dict(streamed.seconds)
        report["write_seconds"] = times
        report["seconds"] = {**report["seconds"], "write": time.perf_counter() - t0}
        report["cpu_seconds"] = {**report.get("cpu_seconds", {}), "write": time.process_time() - c0}
        report["outputs"] = written
        atomic.write_text(stage / REPORT, dumps(report, out / REPORT))
        _done(folder, progress)
    result.report = report
    return report


def _done(folder: OutputFolder, progress, n: int = 1) -> None:
    folder.wrote(n)
    if progress is not None:
        progress.update(n)


def _cores(settings) -> int:
    """The threads the writing may use: ``settings.threads``, else every core."""
    return settings.threads or os.cpu_count() or 1


def _exr_threads(n: int) -> None:
    """Let OpenEXR compress blocks of scanlines on ``n`` threads (its default is none): a
    2048^2 lightmap writes ~1.5x faster on 2 cores, byte for byte the same file."""
    import OpenEXR

    if OpenEXR.global_thread_count() != n:
        OpenEXR.set_global_thread_count(n)

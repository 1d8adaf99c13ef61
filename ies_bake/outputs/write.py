"""The outputs stage: EXR per instance, previews, baked glTF and report.json, each written atomically."""
from __future__ import annotations

from pathlib import Path
import time
from typing import TYPE_CHECKING

from .. import __version__, atomic
from ..scene.gltf_baked import write_baked_gltf
from .exr import write_exr
from .finite import check_lightmap, check_result, dumps
from .preview import write_previews

if TYPE_CHECKING:
    from ..bake import BakeResult


def _write_exr(out: Path, r, settings, lights: list) -> Path:
    path = out / f"{r.name}.exr"
    write_exr(path, r.irradiance, r.coverage, half=settings.half, layers=r.layers, attributes={
        "units": "lux (lm/m^2) per channel; A = texel coverage",
        "version": __version__,
        "instance": r.name,
        "node": int(r.node),
        "settings": settings.to_dict(),
        "lights": lights,
    })
    return path


class LightmapWriter:
    """``bake(..., on_lightmap=LightmapWriter(out, settings))`` writes each instance's EXR and
    previews the moment its lightmap is finished and keeps the result without its arrays
    (``irradiance``, ``coverage`` None, no layers), so a bake holds one finished lightmap at a time;
    pass it to :func:`write_outputs` as ``streamed`` to write the rest.

    written : instance name -> (EXR path, [preview paths]).
    """

    def __init__(self, out_dir, settings):
        self.out, self.settings = Path(out_dir), settings
        self.written: dict[str, tuple[str, list[str]]] = {}

    def __call__(self, r, lights: list):
        from ..bake import InstanceResult

        check_lightmap(r.name, irradiance=r.irradiance, coverage=r.coverage,
                       **{f"layer {k!r}": v for k, v in (r.layers or {}).items()})
        self.out.mkdir(parents=True, exist_ok=True)
        exr = str(_write_exr(self.out, r, self.settings, lights))
        previews = []
        if self.settings.previews:
            previews = [str(p) for p in write_previews(self.out, r.name, r.irradiance, r.coverage)]
        self.written[r.name] = (exr, previews)
        return InstanceResult(r.name, r.node, r.width, r.height, None, None, r.stats, {})


def write_outputs(result: BakeResult, out_dir, *, scene_name: str | None = None,
                  streamed: LightmapWriter | None = None) -> dict:
    """Write ``OUT/<instance>.exr`` (R, G, B lux, A coverage), previews, ``OUT/<scene>.baked.gltf``
    and ``OUT/report.json``; every file goes to a temporary name first and is renamed into place.
    Instances ``streamed`` already wrote during the bake are listed, not written again.
    Nothing non-finite is written: NaN or infinity in a lightmap or the report is a BakeError.
    Returns the report with an ``outputs`` section listing the paths written."""
    out = Path(out_dir)
    check_result(result)                      # no NaN or infinity reaches a file
    dumps(result.report, out / "report.json")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    settings = result.settings
    report = dict(result.report)
    written = {"scene": getattr(result.scene, "path", None), "exr": [], "previews": [], "gltf": None,
               "report": None}
    done = streamed.written if streamed is not None else {}
    for r in result.instances:
        if r.name in done:
            written["exr"].append(done[r.name][0])
        else:
            written["exr"].append(str(_write_exr(out, r, settings, report["lights"])))
    if settings.previews:
        for r in result.instances:
            if r.name in done:
                written["previews"] += done[r.name][1]
            else:
                written["previews"] += [str(p) for p in write_previews(out, r.name, r.irradiance, r.coverage)]
    scene = result.scene
    asset = getattr(scene, "asset", None)
    if asset is not None:
        stem = scene_name or (Path(scene.path).stem if scene.path else "scene")
        gpath = out / f"{stem}.baked.gltf"
        write_baked_gltf(asset, gpath, {
            int(r.node): {"uri": f"{r.name}.exr", "texCoord": settings.uv_set} for r in result.instances
        })
        written["gltf"] = str(gpath)
    report["seconds"] = {**report["seconds"], "write": time.perf_counter() - t0}
    rpath = out / "report.json"
    written["report"] = str(rpath)
    report["outputs"] = written
    atomic.write_text(rpath, dumps(report, rpath))
    result.report = report
    return report

"""The outputs stage: EXR per instance, previews, baked glTF and report.json, each written atomically."""
from __future__ import annotations

from pathlib import Path
import time
from typing import TYPE_CHECKING

from .. import __version__, atomic
from ..scene.gltf_baked import write_baked_gltf
from .exr import write_exr
from .finite import check_result, dumps
from .preview import write_previews

if TYPE_CHECKING:
    from ..bake import BakeResult


def write_outputs(result: BakeResult, out_dir, *, scene_name: str | None = None) -> dict:
    """Write ``OUT/<instance>.exr`` (R, G, B lux, A coverage), previews, ``OUT/<scene>.baked.gltf``
    and ``OUT/report.json``; every file goes to a temporary name first and is renamed into place.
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
    for r in result.instances:
        path = out / f"{r.name}.exr"
        write_exr(path, r.irradiance, r.coverage, half=settings.half, layers=r.layers, attributes={
            "units": "lux (lm/m^2) per channel; A = texel coverage",
            "version": __version__,
            "instance": r.name,
            "node": int(r.node),
            "settings": settings.to_dict(),
            "lights": report["lights"],
        })
        written["exr"].append(str(path))
    if settings.previews:
        for r in result.instances:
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

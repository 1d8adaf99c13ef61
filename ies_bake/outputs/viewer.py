"""The web viewer written into every bake folder, and the local server that shows it.

``write_viewer(OUT, report)`` writes::

    OUT/index.html                 the page (static; an importmap maps "three" to the vendored copy)
    OUT/viewer/viewer.js, .css     the viewer (three.js r170: GLTFLoader, EXRLoader, OrbitControls)
    OUT/viewer/three/...           three.js 0.170.0, only the modules the viewer imports (~1 MB)
    OUT/viewer/manifest.json       what the page needs beyond the baked glTF (below)
    OUT/viewer/layers/*.exr        one R, G, B lightmap per extra layer / light group (if any)

Pages opened from ``file://`` cannot fetch, so ``serve(OUT)`` (``ies-bake view OUT``) serves the
folder on 127.0.0.1. Nothing is fetched from the network: three.js is vendored.

What the page does: it loads ``OUT/<scene>.baked.gltf`` with GLTFLoader, reads each node's
``extensions.IESBAKE_lightmap`` (``uri``, ``texCoord``) through ``gltf.parser.json`` and
``gltf.parser.associations``, loads the EXR with EXRLoader and shows it in one of two views:
**lit** (radiance of a Lambertian surface, albedo x E / pi, albedo = the glTF base colour factor
x texture, white without a material; exposure in EV, then a tone map and sRGB) or **lux** (the
photopic lux (0.2126 R + 0.7152 G + 0.0722 B) in false colour on one log10 scale shared by every surface, with a legend). It
sets ``document.body.dataset.status`` to ``"ready"`` once every lightmap is loaded and the first
frame is drawn, or to ``"error: <reason>"`` (also shown on the page). The query string fixes a
view for screenshots: ``?camera=x,y,z&target=x,y,z&fov=50&view=lit|lux&layer=total&ev=0
&tonemap=neutral|aces|agx|reinhard|linear&g.<group>=0.5`` (metres, world frame, glTF +Y up;
``flipy=0`` shows the lightmaps upside down on purpose, so the browser test can prove that its
orientation check notices). ``window.iesbake.project([x, y, z])`` gives a world point's [x, y] in
CSS pixels (top-left origin), ``window.iesbake.visible([x, y, z])`` whether no surface hides it,
and ``window.iesbake.set({...})`` changes the view and resolves once it is drawn.

The report contract (what :func:`write_viewer` reads)
-----------------------------------------------------
- ``report["instances"]``: list of ``{"name", "node", "exr", "width", "height", "lux_max", ...}``
  (``node`` = glTF node index of the baked glTF, ``exr`` = file name in OUT, ``lux_max`` in lux);
- ``report["outputs"]["gltf"]``: path of the baked glTF; only its file name is used, and that
  file must be in OUT (the page is served from OUT alone);
- ``report["layers"]`` (optional): extra layer names, e.g. ``["direct", "indirect"]``; each
  instance EXR then holds channels ``<layer>.R``, ``<layer>.G``, ``<layer>.B`` (lux) beside the
  total in ``R``, ``G``, ``B``;
- ``report["light_groups"]`` (optional): group names; each instance EXR holds
  ``group.<name>.R/G/B``, that group's share of the total (lux). Groups need not cover every
  light: the page shows ``total + sum_g (f_g - 1) * E_g``, so lights in no group stay at 1 and all
  sliders at 1 give exactly the baked total. Sliders act on the total layer (not on direct /
  indirect alone: that would need per-group per-layer channels).

How the layers reach the page: three's EXRLoader decodes only R, G, B, A (it skips other
channels), so write_viewer copies each extra layer / group into its own small R, G, B EXR under
``OUT/viewer/layers/`` (same pixel type, ZIP) and the page loads every lightmap with the same
EXRLoader. That reuses three's decoder (every compression EXRLoader supports, tested upstream)
instead of a second, hand-written EXR channel parser in JavaScript; the cost is disk space
(one more RGB image per layer) and only when a bake has layers. The manifest (``version`` 1)::

    {"format": "ies_bake viewer manifest", "version": 1, "scene_name": "demo_room",
     "gltf": "demo_room.baked.gltf", "units": "lux", "mid_grey_lux": 200.0, "default_ev": 0.0,
     "lux_scale": {"kind": "log10", "min": 0.5, "max": 5000.0},
     "colormap": {"name": "inferno", "srgb": [[r, g, b], ...]},
     "layers": ["direct", ...], "light_groups": ["name", ...],
     "instances": [{"name", "node", "exr", "width", "height", "lux_max",
                    "layers": {"direct": "viewer/layers/floor.direct.exr"},
                    "groups": ["viewer/layers/floor.group0.exr", ...]}]}

URLs in it are relative to ``index.html`` and percent-encoded. The lux scale runs over four
decades up to the smallest 1/2/5 x 10^k at or above the largest ``lux_max`` (so every surface
shares it); zero lux is the colour map's first stop. Light maps are decoded as half floats in the
page (values above 65504 lux saturate).

The three.js recipe (the one this viewer uses, checked by ``tests/test_browser.py``)
-------------------------------------------------------------------------------------
``IESBAKE_lightmap`` EXRs are irradiance in lux in the UV set ``TEXCOORD_<texCoord>`` (1 unless
``--uv-set 0``); three.js r151 or later (``texture.channel``; r170 here)::

    import * as THREE from 'three';
    import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
    import { EXRLoader } from 'three/addons/loaders/EXRLoader.js';

    const gltf = await new GLTFLoader().loadAsync('demo_room.baked.gltf');
    const { json, associations } = gltf.parser;
    const exr = new EXRLoader().setDataType(THREE.HalfFloatType);
    gltf.scene.traverse(async (obj) => {
      const node = json.nodes[associations.get(obj)?.nodes];
      const ext = node?.extensions?.IESBAKE_lightmap;
      if (!ext || !obj.isMesh) return;   // multi-primitive meshes: apply to the node's child meshes
      const lightMap = await exr.loadAsync(ext.uri);
      lightMap.channel = ext.texCoord;     // TEXCOORD_1 is three's uv1
      lightMap.flipY = true;               // EXRLoader stores rows bottom-up; glTF v = 0 is the top row
      obj.material = new THREE.MeshBasicMaterial({
        color: obj.material.color, map: obj.material.map,   // albedo: base colour factor x texture
        lightMap, lightMapIntensity: 1 });                   // shows albedo * E / pi
    });
    renderer.toneMapping = THREE.NeutralToneMapping;
    renderer.toneMappingExposure = 0.18 * Math.PI / 200;   // 200 lux on white reads mid grey

``MeshBasicMaterial`` needs no lights: in r170 (vendored here) it shows
``albedo * lightMap * lightMapIntensity / pi``; check the release you use, since older ones did
not divide a basic material's light map by pi. ``ext.uri`` is relative to the glTF file. With ``MeshStandardMaterial`` the light map is also irradiance (the result is the
same albedo * E / pi) but set ``metalness = 0``: glTF's default material, and GLTFLoader's for a
primitive without one, is fully metallic, which has no diffuse term and renders a light map black.
Add no lights or environment for the baked lights, or they are counted twice.
"""
from __future__ import annotations

import json
import math
import re
from importlib import resources
from pathlib import Path
from urllib.parse import quote

import numpy as np

from .. import atomic
from ..errors import BakeError

THREE_VERSION = "0.170.0"
MANIFEST_VERSION = 1
MID_GREY_LUX = 200.0       # at 0 EV, a white surface under this many lux reads 18 % grey
LUX_DECADES = 4
MAX_GROUPS = 15            # viewer.js mixes at most this many groups (texture units)

#: (asset path under viewer_assets/, path under OUT/)
ASSETS = (
    ("index.html", "index.html"),
    ("viewer.js", "viewer/viewer.js"),
    ("viewer.css", "viewer/viewer.css"),
    ("three/three.module.min.js", "viewer/three/three.module.min.js"),
    ("three/jsm/loaders/GLTFLoader.js", "viewer/three/jsm/loaders/GLTFLoader.js"),
    ("three/jsm/loaders/EXRLoader.js", "viewer/three/jsm/loaders/EXRLoader.js"),
    ("three/jsm/controls/OrbitControls.js", "viewer/three/jsm/controls/OrbitControls.js"),
    ("three/jsm/utils/BufferGeometryUtils.js", "viewer/three/jsm/utils/BufferGeometryUtils.js"),
    ("three/jsm/libs/fflate.module.js", "viewer/three/jsm/libs/fflate.module.js"),
    ("three/LICENSE", "viewer/three/LICENSE"),
    ("three/README.md", "viewer/three/README.md"),
)
MANIFEST_PATH = "viewer/manifest.json"
LAYERS_DIR = "viewer/layers"

#: matplotlib's "inferno" at 17 evenly spaced points (sRGB): perceptually uniform, lightness rises
#: monotonically, so brighter always means more lux.
INFERNO_SRGB = (
    (0.0015, 0.0005, 0.0139), (0.0423, 0.0281, 0.1411), (0.1293, 0.0473, 0.2908),
    (0.2383, 0.0366, 0.3964), (0.3415, 0.0623, 0.4294), (0.4412, 0.0993, 0.4316),
    (0.5409, 0.1347, 0.4151), (0.6401, 0.1714, 0.3811), (0.7357, 0.2159, 0.3302),
    (0.8224, 0.2752, 0.2661), (0.8943, 0.3534, 0.1936), (0.9470, 0.4492, 0.1153),
    (0.9784, 0.5579, 0.0349), (0.9879, 0.6753, 0.0653), (0.9746, 0.7977, 0.2063),
    (0.9476, 0.9174, 0.4107), (0.9884, 0.9984, 0.6449),
)

MIME_TYPES = {
    ".html": "text/html; charset=utf-8", ".js": "text/javascript", ".mjs": "text/javascript",
    ".css": "text/css", ".json": "application/json", ".gltf": "model/gltf+json",
    ".glb": "model/gltf-binary", ".bin": "application/octet-stream", ".exr": "image/x-exr",
    ".png": "image/png", ".ies": "text/plain; charset=utf-8", ".md": "text/markdown; charset=utf-8",
}

_LAYER_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")


# ---------------------------------------------------------------------------------------------
# writing

def write_viewer(out_dir, report: dict) -> list[Path]:
    """Write ``OUT/index.html``, ``OUT/viewer/`` (vendored three.js, viewer.js, manifest.json) and,
    when the report names layers or light groups, one R, G, B EXR per layer under
    ``OUT/viewer/layers/``. Every file goes to a temporary name in its folder and is renamed into
    place; layer files of an earlier bake that this one no longer has are removed.

    ``report`` is the dict ``write_outputs`` returns (see the module docstring for the keys read).
    Returns the paths written. Raises :class:`BakeError` for a report the page could not show (no
    baked glTF in OUT, an instance EXR missing or without a layer's channels)."""
    out = Path(out_dir)
    if not out.is_dir():
        raise BakeError(out, None, "not a folder")
    manifest, layer_jobs = _manifest(out, report)
    written: list[Path] = []
    assets = resources.files(__package__) / "viewer_assets"
    for src, dst in ASSETS:
        path = out / dst
        atomic.write_bytes(path, (assets / src).read_bytes())
        written.append(path)
    for path, channels, rgb_of in layer_jobs:
        _write_layer(path, channels, rgb_of)
        written.append(path)
    keep = {p.name for p, _, _ in layer_jobs}
    layers_dir = out / LAYERS_DIR
    if layers_dir.is_dir():
        for stale in layers_dir.glob("*.exr"):
            if stale.name not in keep:
                stale.unlink()
    path = out / MANIFEST_PATH
    atomic.write_text(path, json.dumps(manifest, indent=1) + "\n")
    written.append(path)
    return written


def lux_scale(report: dict) -> tuple[float, float]:
    """(min, max) lux of the viewer's shared log10 scale: max is the smallest 1, 2 or 5 x 10^k at or
    above the largest finite ``lux_max`` of the instances (1 lux when all are dark), min is max
    over 10^4."""
    peaks = [float(i.get("lux_max", 0.0)) for i in report.get("instances", []) if isinstance(i, dict)]
    peak = max([p for p in peaks if math.isfinite(p) and p > 0] or [1.0])
    e = math.floor(math.log10(peak))
    hi = next(m * 10.0 ** e for m in (1, 2, 5, 10) if m * 10.0 ** e >= peak * (1 - 1e-9))
    return hi / 10 ** LUX_DECADES, hi


def _url(rel: str) -> str:
    return quote(rel, safe="/")


def _manifest(out: Path, report: dict):
    if not isinstance(report, dict):
        raise BakeError(None, "report", "must be a dict (the report write_outputs returns)")
    where = out / "report.json"
    gltf = (report.get("outputs") or {}).get("gltf")
    if not gltf:
        raise BakeError(where, "outputs.gltf", "the bake wrote no baked glTF; the viewer needs one")
    gname = Path(gltf).name
    gpath = out / gname
    if not gpath.is_file():
        raise BakeError(where, "outputs.gltf", f"{gname} is not in {out}")
    layers = report.get("layers") or []
    groups = report.get("light_groups") or []
    if isinstance(groups, list):        # a bake's report lists {name, lights, ...} per group
        groups = [g.get("name") if isinstance(g, dict) else g for g in groups]
    if not (isinstance(layers, list) and all(isinstance(x, str) and _LAYER_NAME.match(x) for x in layers)
            and len(set(layers)) == len(layers) and "total" not in layers):
        raise BakeError(where, "layers", f"must be distinct names of letters, digits, _ or - "
                                         f"(not 'total'), got {layers!r}")
    if not (isinstance(groups, list) and all(isinstance(g, str) and g for g in groups)
            and len(set(groups)) == len(groups)):
        raise BakeError(where, "light_groups", f"must be distinct non-empty names, got {groups!r}")
    if len(groups) > MAX_GROUPS:
        raise BakeError(where, "light_groups", f"{len(groups)} groups; the viewer mixes at most {MAX_GROUPS}")
    instances = report.get("instances")
    if not isinstance(instances, list) or not instances:
        raise BakeError(where, "instances", "no instances: nothing to show")
    lo, hi = lux_scale(report)
    entries, jobs = [], []
    for k, inst in enumerate(instances):
        try:
            name, node, exr = str(inst["name"]), int(inst["node"]), str(inst["exr"])
        except (KeyError, TypeError, ValueError) as e:
            raise BakeError(where, f"instances[{k}]", f"needs name, node and exr ({e})") from None
        if Path(exr).name != exr or not (out / exr).is_file():
            raise BakeError(where, f"instances[{k}].exr", f"{exr!r} is not a file in {out}")
        entry = {"name": name, "node": node, "exr": _url(exr), "width": inst.get("width"),
                 "height": inst.get("height"), "lux_max": inst.get("lux_max"),
                 "layers": {}, "groups": []}
        stem = Path(exr).stem
        wanted = [("layers", layer, f"{layer}.") for layer in layers] + \
                 [("groups", f"group{i}", f"group.{g}.") for i, g in enumerate(groups)]
        if wanted:
            channels = _read_channels(out / exr)
            for kind, key, prefix in wanted:
                names = [prefix + c for c in "RGB"]
                missing = [n for n in names if n not in channels]
                if missing:
                    raise BakeError(out / exr, "channels", f"missing {', '.join(missing)} (the report lists "
                                                           f"{prefix[:-1]}); found {', '.join(sorted(channels))}")
                rel = f"{LAYERS_DIR}/{stem}.{key}.exr"
                jobs.append((out / rel, channels, names))
                if kind == "groups":
                    entry["groups"].append(_url(rel))
                else:
                    entry["layers"][key] = _url(rel)
        entries.append(entry)
    manifest = {
        "format": "ies_bake viewer manifest", "version": MANIFEST_VERSION,
        "scene_name": gname.removesuffix(".gltf").removesuffix(".baked"),
        "gltf": _url(gname), "units": "lux",
        "mid_grey_lux": MID_GREY_LUX, "default_ev": 0.0,
        "lux_scale": {"kind": "log10", "min": lo, "max": hi},
        "colormap": {"name": "inferno", "srgb": [list(c) for c in INFERNO_SRGB]},
        "layers": list(layers), "light_groups": list(groups),
        "three": THREE_VERSION,
        "instances": entries,
    }
    return manifest, jobs


def _read_channels(path: Path) -> dict:
    """Every channel of an EXR as a numpy array (H, W), float16 or float32 as stored."""
    import OpenEXR

    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            return {name: np.array(c.pixels) for name, c in f.channels().items()}
    except Exception as e:  # the bindings raise RuntimeError/OSError/ValueError by case
        raise BakeError(path, None, f"not a readable OpenEXR file ({e})") from None


def _write_layer(path: Path, channels: dict, names: list[str]) -> None:
    import ies_bake   # the public write_exr (atomic, ZIP), wherever the package keeps it

    rgb = np.stack([channels[n] for n in names], axis=-1)
    half = all(channels[n].dtype == np.float16 for n in names)
    ies_bake.write_exr(path, rgb, half=half, attributes={"units": "lux (lm/m^2) per channel",
                                                         "layer_of": path.name})


#: Served by :mod:`.serve` (``ies-bake view``), imported only when asked for: the bake that
#: writes the viewer never loads http.server, socket or webbrowser.
_SERVING = ("start_server", "serve", "view_main")


def __getattr__(name: str):
    if name in _SERVING:
        from . import serve

        return getattr(serve, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

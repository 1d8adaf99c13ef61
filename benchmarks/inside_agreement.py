"""Buried-sample classification: the bake's test (6 rays, samples proven outside by exact culling
skipped) against the same test with every ray traced and against a 32-ray vote, sample by sample.

    python benchmarks/inside_agreement.py [--json]

The demo at its own settings (32 texels/m, 2 x 2 samples) and the benchmark room (1024^2, 1
sample); prints, per scene, the samples, how many exact culling skipped and how many disagree with
each reference. The skip is exact by construction (ies_bake.culling), so the first count must be 0.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path
import sys
import tempfile

HERE = Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

from ies_bake import BakeSettings  # noqa: E402
from ies_bake.culling import Blocks, ExactCuller  # noqa: E402
from ies_bake.demo import build_demo_scene  # noqa: E402
from ies_bake.device.opencl import OpenCLBackend  # noqa: E402
from ies_bake.device.pack import pack_lights  # noqa: E402
from ies_bake.layout import lightmap_size, tiles  # noqa: E402
from ies_bake.raster import Rasterizer  # noqa: E402
from ies_bake.scene.build import load_scene  # noqa: E402
from ies_bake.visibility import EmbreeVisibility, triangle_magnitudes  # noqa: E402


def _scenes_module():
    spec = importlib.util.spec_from_file_location("ies_bake_benchmark_scenes", HERE / "scenes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def agreement(scene, settings: BakeSettings, reference_rays: int = 32) -> dict:
    """Per-sample counts over every instance, tile by tile as the bake cuts them."""
    vis = EmbreeVisibility(scene)
    culler = ExactCuller(vis)
    backend = OpenCLBackend(pack_lights(scene.lights, lambda l: l.profile.to_grid(32)))
    n = skipped = vs_traced = vs_vote = 0
    try:
        for inst in scene.instances:
            W, H = lightmap_size(inst, settings)
            tex = Rasterizer(inst, W, H, settings.samples).rows(0, H)
            mags = triangle_magnitudes(inst.positions, inst.triangles)
            for a, b, _ in tiles(tex.pixel, settings.tile_size):
                mag = mags[tex.triangle[a:b]]
                backend.load_samples(tex.positions[a:b], tex.normals[a:b], tex.geo_normals[a:b], mag)
                blocks = Blocks(tex.positions[a:b], tex.geo_normals[a:b], tex.pixel[a:b], W, mag, 0.0)
                skip = culler.inside_skip(blocks, settings.inside_rays)[blocks.of]
                fast = backend.inside(vis, settings.inside_rays, skip=skip)
                traced = backend.inside(vis, settings.inside_rays)
                vote = backend.inside(vis, reference_rays)
                n += b - a
                skipped += int(skip.sum())
                vs_traced += int((fast != traced).sum())
                vs_vote += int((fast != vote).sum())
    finally:
        backend.close()
        vis.close()
    return {"samples": n, "skipped": skipped, "disagree_with_traced": vs_traced,
            f"disagree_with_{reference_rays}_ray_vote": vs_vote}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        demo = load_scene(build_demo_scene(Path(tmp) / "demo_room.glb"))
        out = {"demo": agreement(demo, BakeSettings(texel_density=32, samples=2))}
    room = _scenes_module().benchmark_scene(2_448, 8)
    out["room"] = agreement(room, BakeSettings(resolution=1024, samples=1))
    if args.json:
        print(json.dumps(out))
    else:
        for name, r in out.items():
            print(name, ", ".join(f"{k} {v:,}" for k, v in r.items()))


if __name__ == "__main__":
    main()

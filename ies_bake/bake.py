"""The bake: the only module that knows the order of the stages.

    Scene --layout--> lightmap sizes
          --raster.Rasterizer (bands of rows, the next one on a helper thread)--> Texels,
            split into tiles at texel boundaries
          per tile, the samples uploaded once and every (L, k) array kept on the device:
          --inside_rays kernel + Embree closest hit + inside_votes kernel--> valid samples
            (buried samples excluded, as Bakery/Lightmass do; visibility.inside is the rule)
          --contribution kernel--> (L, k) unshadowed lux per unit multiplier, 0 if invalid
          --count_pairs kernel--> zero pairs culled (back-facing, zero candela, invalid sample;
            dark lights never packed), the rest placed by a host prefix sum
          --compact_pairs + shadow_rays kernels, Embree occlusion--> occluded pairs zeroed by
            the tracing threads in the mapped contribution, in batches of rays
          --accumulate kernel--> per-texel mean RGB lux, coverage from sample weights
          --dilate--> gutter texels within the padding
    write_outputs: EXR per instance, PNG previews, baked glTF, report.json (all atomic)

Every light is summed exactly for every sample: there is no randomness anywhere, so lightmaps are
noise-free at any light count and two bakes are bit-identical. Each texel's value depends only on
its own samples, so results do not depend on the tile size.
"""
from __future__ import annotations

import itertools
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__, atomic
from .errors import BakeError
from .settings import BakeSettings

#: Upper bound on (light, sample) pairs held at once: the (L, k) contribution matrix is 4 bytes a
#: pair, so 2^24 pairs keep it at 64 MiB whatever the light count.
PAIR_BUDGET = 1 << 24
#: Shadow rays built and traced per batch: 28 bytes a ray, so 2^20 rays are 28 MiB.
RAY_BATCH = 1 << 20


@dataclass
class InstanceResult:
    """One instance's lightmap.

    irradiance : (H, W, 3) float32, lux per colour channel, dilated into the padding
    coverage : (H, W) float32 in [0, 1], the covered fraction of each texel (not dilated)
    stats : texels_covered, lux_min / lux_mean / lux_max (of the texel's mean over R, G, B, over
            covered texels), samples, invalid_samples, overlap_samples
    """

    name: str
    node: int
    width: int
    height: int
    irradiance: np.ndarray
    coverage: np.ndarray
    stats: dict


@dataclass
class BakeResult:
    scene: object
    settings: BakeSettings
    instances: list
    report: dict = field(default_factory=dict)

    def instance(self, name: str) -> InstanceResult:
        for r in self.instances:
            if r.name == name:
                return r
        raise KeyError(name)


class _Stages:
    """Wall time and process CPU time (every thread, OpenCL's included) per stage, seconds: CPU
    over wall is the number of cores a stage kept busy."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.cpu_seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
            self.cpu_seconds[name] = self.cpu_seconds.get(name, 0.0) + time.process_time() - c0


def lightmap_size(instance, settings: BakeSettings) -> tuple[int, int]:
    """(width, height) texels. Fixed ``resolution``, else from the texel density: the instance's
    world area over its UV area gives metres per UV unit; N = ceil(sqrt(ratio) * density) rounded up
    to a multiple of 4 and clamped to [min_size, max_size]."""
    if settings.resolution is not None:
        return settings.resolution, settings.resolution
    p = instance.positions.astype(np.float64)[instance.triangles]
    uv = instance.uvs.astype(np.float64)[instance.triangles]
    world = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    if not (uv_area > 0):
        raise BakeError(None, f"instance {instance.name!r}", "its lightmap UVs have zero area")
    n = math.ceil(math.sqrt(world / uv_area) * settings.texel_density)
    n = -(-n // 4) * 4
    n = int(min(max(n, settings.min_size), settings.max_size))
    return n, n


def _tiles(pixel: np.ndarray, limit: int):
    """Split samples sorted by pixel into [a, b) runs of <= limit samples at texel boundaries
    (a texel larger than the limit is kept whole). Yields (a, b, starts): starts (t,) int64 are
    the offsets, relative to a, of the tile's texels' first samples."""
    k = pixel.shape[0]
    if k == 0:
        return
    starts = np.flatnonzero(np.r_[True, pixel[1:] != pixel[:-1]])
    a, i0 = 0, 0
    while a < k:
        b = a + limit
        if b >= k:
            yield a, k, starts[i0:] - a
            return
        # last texel start <= b, so the tile ends on a boundary
        j = int(np.searchsorted(starts, b, side="right")) - 1
        if int(starts[j]) <= a:  # one texel holds more than `limit` samples
            j = i0 + 1
        cut = int(starts[j]) if j < starts.shape[0] else k
        yield a, cut, starts[i0:j] - a
        a, i0 = cut, j


def _lux_stats(img: np.ndarray, cov: np.ndarray) -> dict:
    covered = cov > 0
    if not covered.any():
        return {"texels_covered": 0, "lux_min": 0.0, "lux_mean": 0.0, "lux_max": 0.0}
    # per-texel illuminance as the mean of the RGB channels (white lights: all equal)
    lux = img[covered].mean(axis=1)
    return {
        "texels_covered": int(covered.sum()),
        "lux_min": float(lux.min()),
        "lux_mean": float(lux.mean()),
        "lux_max": float(lux.max()),
    }


@dataclass
class _Run:
    """What every tile of one bake shares: settings, backends, buffers, counters."""

    settings: BakeSettings
    backend: object
    vis: object | None
    eps: float
    lights: int
    tile_limit: int
    stages: _Stages
    helper: ThreadPoolExecutor
    bar: object | None
    totals: dict = field(default_factory=lambda: {"pairs": 0, "pairs_culled": 0, "rays": 0, "inside_rays": 0,
                                                  "samples": 0, "invalid_samples": 0, "tiles": 0})

    def __post_init__(self):
        # Ray arrays reused by every tile (and, with a pooled OpenCL runner, by later bakes):
        # fresh multi-megabyte arrays cost a page fault per 4 KiB.
        runner = getattr(self.backend, "runner", None)
        new = runner.host_array if runner is not None else (lambda name, n, dtype: np.empty(n, dtype))
        self.ray_bufs = (new("ray_org", RAY_BATCH * 3, np.float32), new("ray_dir", RAY_BATCH * 3, np.float32),
                         new("ray_tfar", RAY_BATCH, np.float32), new("ray_code", RAY_BATCH, np.int32))


def _bands(scene, sizes, settings: BakeSettings, stages: _Stages, helper: ThreadPoolExecutor):
    """Yield (instance index, r0, r1, Texels) for every band of texel rows of every instance, in
    order. The first band is rasterised on the calling thread (while the helper builds the BVH);
    from then on the next band, of this instance or the next (Rasterizer setup included), is
    rasterised on the helper thread while the caller lights and traces the current one. One band
    ahead at most, so memory holds two bands."""
    from .raster import Rasterizer

    S = settings.samples
    jobs = []
    for i, (W, H) in enumerate(sizes):
        band = max(1, settings.tile_size // max(1, W * S * S))
        # the very first band is a quarter band: nothing else can start before it exists
        r0 = 0
        while r0 < H:
            r1 = min(H, r0 + (max(1, band // 4) if not jobs else band))
            jobs.append((i, r0, r1))
            r0 = r1
    prepared: dict[int, Rasterizer] = {}

    def rasterise(j):            # never runs on two threads at once: job j + 1 starts after job j
        i, r0, r1 = jobs[j]
        if i not in prepared:
            prepared.clear()     # the previous instance is done
            prepared[i] = Rasterizer(scene.instances[i], *sizes[i], S)
        return prepared[i].rows(r0, r1)

    ahead = None
    for j, (i, r0, r1) in enumerate(jobs):
        with stages("rasterise"):
            tex = rasterise(j) if ahead is None else ahead.result()
        ahead = helper.submit(rasterise, j + 1) if j + 1 < len(jobs) else None
        yield i, r0, r1, tex


class _Lightmap:
    """One instance's lightmap while its bands are baked: (H*W, 3) lux, (H*W,) coverage, counts."""

    def __init__(self, index: int, inst, W: int, H: int):
        self.index, self.inst, self.W, self.H = index, inst, W, H
        self.img = np.zeros((H * W, 3), np.float32)
        self.cov = np.zeros(H * W, np.float32)
        self.counts = {"samples": 0, "invalid": 0, "overlap": 0}

    def finish(self, run: _Run) -> InstanceResult:
        from .dilate import dilate

        np.clip(self.cov, 0.0, 1.0, out=self.cov)
        img = self.img.reshape(self.H, self.W, 3)
        cov = self.cov.reshape(self.H, self.W)
        with run.stages("dilate"):
            out = dilate(img, cov, run.settings.padding)
        c = self.counts
        stats = _lux_stats(img, cov)
        stats.update(samples=c["samples"], invalid_samples=c["invalid"], overlap_samples=c["overlap"])
        run.totals["samples"] += c["samples"]
        run.totals["invalid_samples"] += c["invalid"]
        return InstanceResult(self.inst.name, self.inst.node, self.W, self.H, out, cov, stats)


def _bake_bands(run: _Run, scene, sizes, bands) -> list:
    """Every instance's :class:`InstanceResult`, from the band source ``bands`` (see _bands)."""
    results, current = [], None
    for i, r0, r1, tex in bands:
        if current is None or current.index != i:
            if current is not None:
                results.append(current.finish(run))
            current = _Lightmap(i, scene.instances[i], *sizes[i])
        current.counts["overlap"] += int(tex.overlap_samples)
        with run.stages("tiles"):
            tiles = list(_tiles(tex.pixel, run.tile_limit))
        for a, b, starts in tiles:
            _bake_tile(run, tex, a, b, starts, current.img, current.cov, current.counts)
        if run.bar is not None:
            run.bar.update((r1 - r0) * current.W)
    if current is not None:
        results.append(current.finish(run))
    return results


def _bake_tile(run: _Run, tex, a: int, b: int, starts: np.ndarray, img: np.ndarray, cov: np.ndarray,
               counts: dict) -> None:
    """Samples [a, b) of a band (whole texels, whose first samples are at a + ``starts``): inside
    test, contribution, cull, shadows, accumulation into ``img`` (H*W, 3) / ``cov`` (H*W,)."""
    settings, stages, backend, vis, totals = run.settings, run.stages, run.backend, run.vis, run.totals
    L, eps = run.lights, run.eps
    totals["tiles"] += 1
    pos, nrm, geo = tex.positions[a:b], tex.normals[a:b], tex.geo_normals[a:b]
    pixel, weight = tex.pixel[a:b], tex.weight[a:b]
    k = b - a
    counts["samples"] += k
    with stages("contribution"):
        backend.load_samples(pos, nrm, geo)
    if settings.inside_rays > 0 and vis is not None:
        with stages("inside"):
            before = vis.rays_traced
            valid = ~backend.inside(vis, settings.inside_rays, eps, out=run.ray_bufs[:2])
        totals["inside_rays"] += vis.rays_traced - before
    else:
        valid = np.ones(k, bool)
    counts["invalid"] += int(k - valid.sum())
    with stages("contribution"):
        backend.contribution(valid=valid, host=False)
    with stages("cull"):
        ends = backend.cull()      # rays per block of pairs, running total; culled pairs get none
    n_rays = int(ends[-1]) if ends.shape[0] else 0
    totals["pairs"] += L * k
    totals["pairs_culled"] += L * k - n_rays
    if settings.shadows and n_rays:
        b0, done = 0, 0
        while b0 < ends.shape[0]:
            # whole blocks, at most RAY_BATCH rays (a block holds far fewer)
            b1 = max(b0 + 1, int(np.searchsorted(ends, done + RAY_BATCH, side="right")))
            with stages("shadow_rays"):
                codes, org, dirs, tfar = backend.block_rays(b0, b1, eps, out=run.ray_bufs, shift=vis.centre)
                flat = backend.map_contribution()

            def zero(s, occluded, codes=codes, flat=flat):
                # on the tracing thread, right after its chunk: occluded pairs contribute nothing
                flat[codes[s][occluded]] = 0.0

            with stages("trace"):
                vis.occluded_shifted(org, dirs, tfar, each=zero)
            totals["rays"] += codes.shape[0]
            done = int(ends[b1 - 1])
            b0 = b1
    with stages("accumulate"):
        start = np.r_[starts, k].astype(np.int32)
        e = backend.accumulate(start, valid, weight=weight)
        texel = pixel[starts]
        img[texel] = e[:, :3]
        cov[texel] = e[:, 3]


def bake(scene, settings: BakeSettings | None = None, *, progress: bool | None = None) -> BakeResult:
    """Bake direct irradiance lightmaps.

    scene : a :class:`ies_bake.scene.Scene`, or a path to a .gltf/.glb (loaded with the settings'
            uv_set / generate_uvs / allow_external).
    settings : :class:`BakeSettings` (defaults if None).
    progress : show a tqdm bar on stderr; None = only when stderr is a terminal.

    Returns a :class:`BakeResult`; nothing is written (see :func:`write_outputs`).
    """
    from .irradiance import make_backend, pack_lights
    from .scene import Scene, load_scene

    settings = settings or BakeSettings()
    stages = _Stages()
    t_start, c_start = time.perf_counter(), time.process_time()
    if not isinstance(scene, Scene):
        with stages("load"):
            scene = load_scene(scene, uv_set=settings.uv_set, generate_uvs=settings.generate_uvs,
                               allow_external=settings.allow_external)

    # One helper thread takes the single-threaded work that can overlap the main thread's: the
    # BVH build while the profiles are resampled, the kernels built and the first band
    # rasterised, then each next band's rasterisation while the current band is lit and traced
    # (see _bands). A stage's time is the main thread's wait for it, i.e. the part the overlap
    # did not hide.
    helper = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ies_bake-helper")
    vis = backend = None
    bar = None
    exits = ExitStack()
    try:
        vis_job = None
        if settings.shadows or settings.inside_rays > 0:
            from .visibility import EmbreeVisibility

            vis_job = helper.submit(EmbreeVisibility, scene, threads=settings.threads)
        with stages("profiles"):
            grid_cache: dict[int, object] = {}

            def grid_for(light):
                key = id(light.profile)
                if key not in grid_cache:
                    grid_cache[key] = light.profile.to_grid(settings.profile_resolution)
                return grid_cache[key]

            pack = pack_lights(scene.lights, grid_for)
        with stages("kernel_build"):
            runner = None
            if settings.device != "numpy":
                from .runner import pooled_runner

                runner = exits.enter_context(pooled_runner(settings.device))
            backend = make_backend(pack, settings.device, runner=runner)
        sizes = [lightmap_size(inst, settings) for inst in scene.instances]
        bands = _bands(scene, sizes, settings, stages, helper)
        first = next(bands, None)              # rasterised here, while the helper builds the BVH
        eps = settings.shadow_bias
        if vis_job is not None:
            from .visibility import scene_epsilon

            with stages("bvh_build"):
                vis = vis_job.result()
            if eps is None:
                eps = scene_epsilon(scene)
        eps = float(eps if eps is not None else 1e-5)

        L = pack.count
        S = settings.samples
        try:
            from tqdm import tqdm

            bar = tqdm(total=sum(w * h for w, h in sizes), unit="texel", unit_scale=True, desc="baking",
                       disable=(None if progress is None else not progress), leave=False)
        except ImportError:  # progress is a nicety; the bake does not depend on it
            bar = None
        run = _Run(settings, backend, vis, eps, L, max(S * S, min(settings.tile_size, PAIR_BUDGET // max(L, 1))),
                   stages, helper, bar)
        results = _bake_bands(run, scene, sizes, itertools.chain([first] if first else [], bands))
        kernel_times, reused = {}, False
        if runner is not None:     # read before the runner goes back to the pool
            kernel_times = {"build": runner.times.build_seconds, **runner.times.kernel_seconds}
            reused = runner.reused
    finally:
        helper.shutdown(wait=True)
        if bar is not None:
            bar.close()
        if vis is not None:
            vis.close()
        if backend is not None:
            backend.close()
        exits.close()
    totals = run.totals

    packed = set(int(i) for i in pack.source_index)
    lights = []
    for i, l in enumerate(scene.lights):
        flux = float(l.profile.total_flux())
        lights.append({
            "name": l.name, "node": int(l.node), "multiplier": float(l.multiplier),
            "color": [float(c) for c in l.color], "position": [float(x) for x in l.position],
            "profile_flux_lm": flux,
            "emitted_flux_lm": flux * float(l.multiplier) * float(np.mean(l.color)),
            "culled": i not in packed,
        })
    report = {
        "tool": "ies_bake", "version": __version__,
        "scene": scene.path,
        "instances": [{"name": r.name, "node": int(r.node), "exr": f"{r.name}.exr", "width": r.width,
                       "height": r.height, **r.stats} for r in results],
        "lights": lights,
        "lights_culled": len(scene.lights) - L,
        "pairs": totals["pairs"], "pairs_culled": totals["pairs_culled"],
        "rays": totals["rays"], "inside_rays": totals["inside_rays"],
        "samples": totals["samples"], "invalid_samples": totals["invalid_samples"],
        "tiles": totals["tiles"], "shadow_bias_m": eps,
        "device": {**backend.description, "program_reused": bool(reused)},
        "kernel_seconds": kernel_times,
        "seconds": {**stages.seconds, "total": time.perf_counter() - t_start},
        "cpu_seconds": {**stages.cpu_seconds, "total": time.process_time() - c_start},
        "settings": settings.to_dict(),
        "warnings": list(getattr(scene, "warnings", [])),
    }
    overlaps = [r.name for r in results if r.stats["overlap_samples"]]
    if overlaps:
        report["warnings"].append("overlapping lightmap UVs in: " + ", ".join(overlaps))
    return BakeResult(scene, settings, results, report)



def write_outputs(result: BakeResult, out_dir, *, scene_name: str | None = None) -> dict:
    """Write ``OUT/<instance>.exr`` (R, G, B lux, A coverage), previews, ``OUT/<scene>.baked.gltf``
    and ``OUT/report.json``; every file goes to a temporary name first and is renamed into place.
    Returns the report with an ``outputs`` section listing the paths written."""
    from .exr import write_exr

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    settings = result.settings
    report = dict(result.report)
    written = {"scene": getattr(result.scene, "path", None), "exr": [], "previews": [], "gltf": None,
               "report": None}
    for r in result.instances:
        path = out / f"{r.name}.exr"
        write_exr(path, r.irradiance, r.coverage, half=settings.half, attributes={
            "units": "lux (lm/m^2) per channel; A = texel coverage",
            "version": __version__,
            "instance": r.name,
            "node": int(r.node),
            "settings": settings.to_dict(),
            "lights": report["lights"],
        })
        written["exr"].append(str(path))
    if settings.previews:
        from .preview import write_previews

        for r in result.instances:
            written["previews"] += [str(p) for p in write_previews(out, r.name, r.irradiance, r.coverage)]
    scene = result.scene
    asset = getattr(scene, "asset", None)
    if asset is not None:
        from .gltf_write import write_baked_gltf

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
    atomic.write_text(rpath, json.dumps(report, indent=2))
    result.report = report
    return report

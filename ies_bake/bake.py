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

from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
import itertools
import sys
import time

import numpy as np

from .device import make_backend
from .device.limits import PAIR_BUDGET, RAY_BATCH
from .device.pack import pack_lights
from .device.runner import pooled_runner
from .layout import bands, lightmap_size, tiles
from .outputs.dilate import dilate
from .outputs.report import bake_report, lux_stats
from .scene.build import load_scene
from .scene.model import Scene
from .settings import BakeSettings
from .timing import Stages
from .visibility import EmbreeVisibility, scene_epsilon


@dataclass
class InstanceResult:
    """One instance's lightmap.

    irradiance : (H, W, 3) float32, lux per colour channel, dilated into the padding
    coverage : (H, W) float32 in [0, 1], the covered fraction of each texel (not dilated)
    stats : texels_covered, lux_min / lux_mean / lux_max (of the texel's mean over R, G, B, over
            covered texels), samples, invalid_samples, overlap_samples
    layers : name -> (H, W, 3) float32 lux, stored in the EXR beside R, G, B as ``<name>.R/G/B``
             (``direct`` and ``indirect`` with bounces; ``group.<name>`` per light group)
    """

    name: str
    node: int
    width: int
    height: int
    irradiance: np.ndarray
    coverage: np.ndarray
    stats: dict
    layers: dict = field(default_factory=dict)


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





@dataclass
class _Run:
    """What every tile of one bake shares: settings, backends, buffers, counters."""

    settings: BakeSettings
    backend: object
    vis: object | None
    eps: float
    lights: int
    tile_limit: int
    stages: Stages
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



class _Lightmap:
    """One instance's lightmap while its bands are baked: (H*W, 3) lux, (H*W,) coverage, counts."""

    def __init__(self, index: int, inst, W: int, H: int):
        self.index, self.inst, self.W, self.H = index, inst, W, H
        self.img = np.zeros((H * W, 3), np.float32)
        self.cov = np.zeros(H * W, np.float32)
        self.counts = {"samples": 0, "invalid": 0, "overlap": 0}

    def finish(self, run: _Run) -> InstanceResult:
        np.clip(self.cov, 0.0, 1.0, out=self.cov)
        img = self.img.reshape(self.H, self.W, 3)
        cov = self.cov.reshape(self.H, self.W)
        with run.stages("dilate"):
            out = dilate(img, cov, run.settings.padding)
        c = self.counts
        stats = lux_stats(img, cov)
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
            spans = list(tiles(tex.pixel, run.tile_limit))
        for a, b, starts in spans:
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
    settings = settings or BakeSettings()
    stages = Stages()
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
                runner = exits.enter_context(pooled_runner(settings.device))
            backend = make_backend(pack, settings.device, runner=runner)
        sizes = [lightmap_size(inst, settings) for inst in scene.instances]
        band_source = bands(scene, sizes, settings, stages, helper)
        first = next(band_source, None)              # rasterised here, while the helper builds the BVH
        eps = settings.shadow_bias
        if vis_job is not None:
            with stages("bvh_build"):
                vis = vis_job.result()
            if eps is None:
                eps = scene_epsilon(scene)
        eps = float(eps if eps is not None else 1e-5)

        L = pack.count
        S = settings.samples
        bar = None
        # tqdm is imported only when a bar will show (~20 ms of imports otherwise wasted)
        if progress or (progress is None and sys.stderr is not None and sys.stderr.isatty()):
            try:
                from tqdm import tqdm

                bar = tqdm(total=sum(w * h for w, h in sizes), unit="texel", unit_scale=True, desc="baking",
                           leave=False)
            except ImportError:  # progress is a nicety; the bake does not depend on it
                bar = None
        run = _Run(settings, backend, vis, eps, L, max(S * S, min(settings.tile_size, PAIR_BUDGET // max(L, 1))),
                   stages, bar)
        results = _bake_bands(run, scene, sizes, itertools.chain([first] if first else [], band_source))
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

    report = bake_report(scene, settings, pack, results, run.totals, eps, backend, kernel_times, reused,
                         stages, t_start, c_start)
    return BakeResult(scene, settings, results, report)

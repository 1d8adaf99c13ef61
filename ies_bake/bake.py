"""The bake: the only module that knows the order of the stages.

    Scene --layout--> lightmap sizes
          --raster.Rasterizer (bands of rows, the next one on a helper thread)--> Texels,
            split into tiles at texel boundaries
          per tile, the samples uploaded once and every (L, k) array kept on the device:
          --inside_rays kernel + Embree closest hit + inside_votes kernel--> valid samples
            (buried samples excluded, as Bakery/Lightmass do; visibility.inside is the rule;
            samples culling.py proves outside cast no rays)
          --contribution kernel--> (L, k) unshadowed lux per unit multiplier, 0 if invalid
          --pair_flags + count_flags kernels--> zero pairs culled (back-facing, zero candela,
            invalid sample; dark lights never packed) and pairs exact culling proved unoccluded
            (culling.py: per block of texels and light), the rest placed by a host prefix sum
          --compact_flags + shadow_rays kernels, Embree occlusion--> occluded pairs zeroed by
            the tracing threads in the mapped contribution, in batches of rays
          --accumulate kernel--> per-texel mean RGB lux, coverage from sample weights
          --dilate--> gutter texels within the padding
    write_outputs: EXR per instance, PNG previews, baked glTF, report.json (all atomic)

Every light is summed exactly for every sample: there is no randomness anywhere, so lightmaps are
noise-free at any light count and two bakes are bit-identical. Each texel's value depends only on
its own samples, so results do not depend on the tile size.
"""
from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
import itertools
import time

import numpy as np

from .device import make_backend
from .device.limits import PAIR_BUDGET, RAY_BATCH
from .device.pack import pack_lights
from .device.runner import pooled_runner
from .analysis.grids import GridGather, bake_grids, grid_specs
from .analysis.stats import area_stats, texel_areas
from .culling import Blocks, ExactCuller
from .layout import bands, lightmap_size, tiles
from .errors import BakeError
from .guards import MIB, LIGHTMAP_BYTES_PER_TEXEL, LoadLimits
from .outputs.dilate import dilate
from .outputs.finite import check_lightmap
from .outputs.report import bake_report, light_entries
from . import reuse
from .progress import phase, wants_bar
from .scene.build import load_scene
from .scene.groups import check_groups, light_groups
from .scene.model import Scene
from .settings import BakeSettings
from .timing import Stages
from .visibility import EmbreeVisibility, triangle_magnitudes


@dataclass
class InstanceResult:
    """One instance's lightmap.

    irradiance : (H, W, 3) float32, lux per colour channel, dilated into the padding
    coverage : (H, W) float32 in [0, 1], the covered fraction of each texel (not dilated)
    stats : texels_covered, lux_avg (world-area-weighted), lux_min / lux_max, u0, area_m2, lux_mean
            (the plain texel mean), all photopic lux (ies_bake.analysis.stats), samples,
            invalid_samples, overlap_samples; with light groups ``groups``: {name: the same
            figures of that group's layer}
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
    grids: list = field(default_factory=list)      # ies_bake.analysis.grids.Grid per calculation grid

    def instance(self, name: str) -> InstanceResult:
        for r in self.instances:
            if r.name == name:
                return r
        raise KeyError(name)





@dataclass
class TileRun:
    """What every tile of one bake shares: settings, backends, buffers, counters."""

    settings: BakeSettings
    backend: object
    vis: object | None
    shadow_bias: float          # metres, or 0: each ray's own error bound (visibility.offset_ray_origin)
    lights: int
    tile_limit: int
    stages: Stages
    bar: object | None
    on_lightmap: object | None = None     # callable(InstanceResult, info) -> InstanceResult, see bake()
    light_info: dict = field(default_factory=dict)    # {"lights": report light list, "uv_set": int}
    totals: dict = field(default_factory=lambda: {"pairs": 0, "pairs_culled": 0, "rays": 0, "inside_rays": 0,
                                                  "samples": 0, "invalid_samples": 0, "tiles": 0,
                                                  "rays_saved_by_exact_culling": 0,
                                                  "inside_samples_skipped": 0, "inside_samples_reused": 0})
    groups: object = None       # ies_bake.scene.groups.LightGroups, or None
    members: tuple = ()         # groups.members(pack): each group's packed lights, for accumulate_groups
    culler: object | None = None      # ies_bake.culling.ExactCuller from visibility_and_culler, or None
    helper: object | None = None      # the bake's helper ThreadPoolExecutor: texel areas overlap the tiles
    geometry: bytes | None = None     # reuse.geometry_key of the scene: results kept for re-bakes (None: off)
    device_label: str = ""            # reuse.device_label of the backend, once per bake (~0.1 ms a call)

    def __post_init__(self):
        # Ray arrays reused by every tile (and, with a pooled OpenCL runner, by later bakes):
        # fresh multi-megabyte arrays cost a page fault per 4 KiB.
        runner = getattr(self.backend, "runner", None)
        new = runner.host_array if runner is not None else (lambda name, n, dtype: np.empty(n, dtype))
        self.ray_bufs = (new("ray_org", RAY_BATCH * 3, np.float32), new("ray_dir", RAY_BATCH * 3, np.float32),
                         new("ray_tfar", RAY_BATCH, np.float32), new("ray_code", RAY_BATCH, np.int32))



class Lightmap:
    """One instance's lightmap while its bands are baked: (H*W, 3) lux, (H*W,) coverage, counts.

    rows : (r0, r1) to hold only texel rows r0..r1-1 (a distributed task's part; ``offset`` =
           r0 * W is subtracted from the band's pixel indices), or None for the whole map.
    magnitudes : the instance's :func:`triangle_magnitudes` when the caller already has them.
    group_names : light group names: ``groups`` (G, H*W, 3) then holds each group's lux."""

    def __init__(self, index: int, inst, W: int, H: int, rows=None, magnitudes=None, group_names=()):
        self.index, self.inst, self.W, self.H = index, inst, W, H
        r0, r1 = rows if rows is not None else (0, H)
        self.offset = r0 * W
        # (m,) float32 metres per triangle: the ray offsets' error bound needs each sample's
        self.magnitudes = triangle_magnitudes(inst.positions, inst.triangles) if magnitudes is None else magnitudes
        self.img = np.zeros(((r1 - r0) * W, 3), np.float32)
        self.cov = np.zeros((r1 - r0) * W, np.float32)
        self.counts = {"samples": 0, "invalid": 0, "overlap": 0}
        self.group_names = tuple(group_names)
        self.groups = np.zeros((len(self.group_names), (r1 - r0) * W, 3), np.float32) if self.group_names else None
        self.areas_job = None      # a future of this map's texel_areas (no coverage), see areas_ahead

    def areas_ahead(self, helper, geometry: bytes | None = None) -> None:
        """Compute the whole map's texel areas on ``helper`` while its tiles are baked: they
        depend on the geometry and UVs only (the coverage mask is applied in :meth:`finish`), and
        the helper thread is idle between bands (rasterising one band takes less than lighting
        it), so the statistics no longer wait for them at the end. With ``geometry`` (a
        reuse.geometry_key) they are kept for, or taken from, an earlier bake of the same geometry."""
        if self.offset != 0 or self.img.shape[0] != self.W * self.H:
            return
        key = reuse.areas_key(geometry, self.index, self.W, self.H) if geometry is not None else None
        kept = reuse.MEMO.get(key) if key is not None else None
        if kept is not None:
            self.areas_job = Future()
            self.areas_job.set_result(kept.copy())      # finish() zeroes the uncovered texels in place
            return

        def areas():
            found = reuse.load(key) if key is not None else None       # from disk: off the main thread
            if found is not None:
                return found.copy()
            a = texel_areas(self.inst, self.W, self.H)
            if key is not None:
                reuse.keep(key, a.copy())
            return a

        self.areas_job = helper.submit(areas)

    def finish(self, run: TileRun, areas=None) -> InstanceResult:
        """Dilated and with its statistics; ``areas`` : the instance's (H, W) texel_areas when
        computed elsewhere (ies_bake.distributed), the same weights surface_stats computes."""
        np.clip(self.cov, 0.0, 1.0, out=self.cov)
        img = self.img.reshape(self.H, self.W, 3)
        cov = self.cov.reshape(self.H, self.W)
        check_lightmap(self.inst.name, irradiance=img, coverage=cov)
        with run.stages("dilate"):
            out = dilate(img, cov, run.settings.padding)
        c = self.counts
        layers = {}
        with run.stages("stats"):
            if areas is None and self.areas_job is not None:
                # texel_areas(inst, W, H, cov), computed without the coverage while the tiles ran
                areas = self.areas_job.result()
                areas.reshape(-1)[cov.reshape(-1) <= 0] = 0.0
            area = texel_areas(self.inst, self.W, self.H, cov) if areas is None else areas
            stats = area_stats(img, cov, area)
        self.areas_job = None
        if self.groups is not None:      # each group's share, dilated like the total
            with run.stages("dilate"):
                both = dilate(np.moveaxis(self.groups, 0, 1).reshape(self.H, self.W, -1), cov, run.settings.padding)
            layers = {f"group.{n}": np.ascontiguousarray(both[..., 3 * g:3 * g + 3])
                      for g, n in enumerate(self.group_names)}
            with run.stages("stats"):
                stats["groups"] = {n: area_stats(layers[f"group.{n}"], cov, area) for n in self.group_names}
        stats.update(samples=c["samples"], invalid_samples=c["invalid"], overlap_samples=c["overlap"])
        run.totals["samples"] += c["samples"]
        run.totals["invalid_samples"] += c["invalid"]
        # the dilated copy is the result: the raw buffers go now, before the result is handed on
        # (a streaming writer then holds one lightmap, not two)
        self.img = self.cov = self.groups = None
        return InstanceResult(self.inst.name, self.inst.node, self.W, self.H, out, cov, stats, layers)


def tile_limit(settings: BakeSettings, lights: int) -> int:
    """Samples per tile: ``settings.tile_size``, within the pair budget of ``lights`` lights."""
    return max(settings.samples ** 2, min(settings.tile_size, PAIR_BUDGET // max(lights, 1)))


def bake_band(run: TileRun, tex, lm: Lightmap, rows: tuple[int, int] | None = None) -> None:
    """One band of texel rows (``tex``, from Rasterizer.rows) into ``lm``, tile by tile: the work
    the local loop and a distributed task (ies_bake.distributed) share. ``rows`` : the band's
    (r0, r1), with ``run.geometry`` set: its buried-sample masks are kept for, or taken from, an
    earlier bake of the same geometry (ies_bake.reuse)."""
    lm.counts["overlap"] += int(tex.overlap_samples)
    with run.stages("tiles"):
        spans = list(tiles(tex.pixel, run.tile_limit))
    s = run.settings
    key = kept = record = None
    if rows is not None and run.geometry is not None and s.inside_rays > 0 and run.vis is not None:
        key = reuse.inside_key(run.geometry, lm.index, lm.W, lm.H, s.samples, rows, s.inside_rays,
                               run.device_label)
        kept = reuse.load(key)
        if kept is not None and kept.shape[0] != tex.pixel.shape[0]:
            kept = None     # cannot happen for equal keys; a mismatch is recomputed, never used
        if kept is None:
            record = np.empty(tex.pixel.shape[0], bool)
    for a, b, starts in spans:
        _bake_tile(run, tex, a, b, starts, lm, None if kept is None else kept[a:b], record)
    if record is not None:
        reuse.keep(key, record)


def finish_lightmap(run: TileRun, lm: Lightmap, areas=None) -> InstanceResult:
    """``lm`` finished (dilated, stats; see :meth:`Lightmap.finish`) and handed on (see bake's
    ``on_lightmap``)."""
    return _handed_on(run, lm.finish(run, areas))


def hand_on(run: TileRun, result: InstanceResult) -> InstanceResult:
    """A result finished elsewhere (a distributed task's :meth:`Lightmap.finish`) handed on as
    :func:`finish_lightmap` hands on its own."""
    return _handed_on(run, result)


def _bake_bands(run: TileRun, scene, sizes, bands) -> list:
    """Every instance's :class:`InstanceResult`, from the band source ``bands`` (see _bands)."""
    results, current = [], None
    for i, r0, r1, tex in bands:
        if current is None or current.index != i:
            if current is not None:
                results.append(finish_lightmap(run, current))
            current = Lightmap(i, scene.instances[i], *sizes[i], group_names=run.groups.names if run.groups else ())
            if run.helper is not None:
                current.areas_ahead(run.helper, run.geometry)
        bake_band(run, tex, current, (r0, r1))
        if run.bar is not None:
            run.bar.update((r1 - r0) * current.W)
    if current is not None:
        results.append(finish_lightmap(run, current))
    return results


def _handed_on(run: TileRun, result: InstanceResult) -> InstanceResult:
    """The result kept for the BakeResult: ``run.on_lightmap``'s (e.g. written and its arrays
    dropped, so finished lightmaps do not pile up in memory) or the result itself."""
    if run.on_lightmap is None:
        return result
    return run.on_lightmap(result, run.light_info)


def _cull_pool(vis):
    """The thread pool for the exact-culling tests, or None to run them on this thread. The
    tests are numpy passes over small arrays, mostly under the GIL; with fewer than 4 tracing
    threads the helper thread's texel areas hold the other core, so a second culling thread only
    contends: on 2 cores, serial took exact_cull 0.18 -> 0.13 s on the 1024^2 room, 0.50 -> 0.41 s at
    2048^2, 0.154 -> 0.120 s on the 80k room (in-process A/B, medians of 6). The decisions are the
    same either way (each light and normal is tested on its own)."""
    return vis.parallel if vis.threads >= 4 else None


def _bake_tile(run: TileRun, tex, a: int, b: int, starts: np.ndarray, lm: Lightmap,
               kept: np.ndarray | None = None, record: np.ndarray | None = None) -> None:
    """Samples [a, b) of a band (whole texels, whose first samples are at a + ``starts``): inside
    test, contribution, cull, shadows, accumulation into the lightmap ``lm``. ``kept`` : (b - a,)
    bool, the samples' valid mask from an earlier bake (no inside test); ``record`` : the band's
    (n,) bool array to write this tile's valid mask into (for ies_bake.reuse)."""
    settings, stages, backend, vis, totals = run.settings, run.stages, run.backend, run.vis, run.totals
    L, img, cov, counts = run.lights, lm.img, lm.cov, lm.counts
    totals["tiles"] += 1
    pos, nrm, geo = tex.positions[a:b], tex.normals[a:b], tex.geo_normals[a:b]
    pixel, weight = tex.pixel[a:b], tex.weight[a:b]
    k = b - a
    counts["samples"] += k
    mags = lm.magnitudes[tex.triangle[a:b]]
    with stages("contribution"):
        backend.load_samples(pos, nrm, geo, mags)
    blocks = None
    if run.culler is not None and run.culler.enabled:
        with stages("exact_cull"):
            blocks = Blocks(pos, geo, pixel, lm.W, mags, run.shadow_bias)
    if kept is not None:
        valid = kept
        totals["inside_samples_reused"] += k
    elif settings.inside_rays > 0 and vis is not None:
        skip = None
        if blocks is not None:
            with stages("exact_cull"):
                skip = run.culler.inside_skip(blocks, settings.inside_rays, _cull_pool(vis))[blocks.of]
            totals["inside_samples_skipped"] += int(skip.sum())
        with stages("inside"):
            before = vis.rays_traced
            valid = ~backend.inside(vis, settings.inside_rays, out=run.ray_bufs[:2], skip=skip)
        totals["inside_rays"] += vis.rays_traced - before
    else:
        valid = np.ones(k, bool)
    if record is not None:
        record[a:b] = valid
    counts["invalid"] += int(k - valid.sum())
    with stages("contribution"):
        backend.contribution(valid=valid, host=False)
    exact = None
    if blocks is not None and settings.shadows:
        with stages("exact_cull"):
            exact = (blocks.of, run.culler.clear_pairs(blocks, backend.pack.position, _cull_pool(vis)))
    with stages("cull"):
        # rays per block of pairs, running total: zero pairs, and pairs proven unoccluded, get none
        ends = backend.cull(exact)
    n_rays = int(ends[-1]) if ends.shape[0] else 0
    saved = backend.rays_saved if exact is not None else 0
    totals["pairs"] += L * k
    totals["pairs_culled"] += L * k - n_rays - saved
    totals["rays_saved_by_exact_culling"] += saved
    if settings.shadows and n_rays:
        b0, done = 0, 0
        with stages("shadow_rays"):
            flat = backend.map_contribution()     # held across the batches: no ray kernel reads it
        while b0 < ends.shape[0]:
            # whole blocks, at most RAY_BATCH rays (a block holds far fewer)
            b1 = max(b0 + 1, int(np.searchsorted(ends, done + RAY_BATCH, side="right")))
            with stages("shadow_rays"):
                codes, org, dirs, tfar = backend.block_rays(b0, b1, run.shadow_bias, out=run.ray_bufs)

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
        texel = pixel[starts] - lm.offset if lm.offset else pixel[starts]
        img[texel] = e[:, :3]
        cov[texel] = e[:, 3]
        if lm.groups is not None:
            lm.groups[:, texel] = backend.accumulate_groups(start, valid, run.members)


def _stop_helper(helper: ThreadPoolExecutor, vis_state: dict) -> None:
    """Stop the helper thread at the end of a bake. A bake that failed before it took the BVH
    (a device-setup error, a bad profile) does not wait for the build: the job is cancelled if
    it has not started, else the visibility object is closed by the helper when it finishes."""
    job, vis = vis_state["job"], vis_state["vis"]
    if job is not None and vis is None:
        if not job.cancel():
            job.add_done_callback(_close_built)
        helper.shutdown(wait=False, cancel_futures=True)
        return
    helper.shutdown(wait=True)
    if vis is not None:
        vis.close()


def _close_built(job) -> None:
    if not job.cancelled() and job.exception() is None:
        job.result()[0].close()


def visibility_and_culler(scene, settings: BakeSettings):
    """(EmbreeVisibility, ExactCuller or None): the helper thread's first job, so the occluder
    groups of exact culling are built while the main thread prepares the kernels, like the BVH."""
    vis = EmbreeVisibility(scene, threads=settings.threads)
    try:
        return vis, (ExactCuller(vis) if settings.exact_culling else None)
    except BaseException:
        vis.close()            # nobody else will: the job's result is the pair
        raise


def _check_lightmap_budget(scene, sizes, settings: BakeSettings) -> None:
    """BakeError before anything is baked when the lightmaps would need more host memory than
    ``settings.max_lightmap_mb`` (LIGHTMAP_BYTES_PER_TEXEL per texel, every instance together)."""
    texels = sum(w * h for w, h in sizes)
    need = texels * LIGHTMAP_BYTES_PER_TEXEL
    if need > settings.max_lightmap_mb * MIB:
        raise BakeError(getattr(scene, "path", None), None,
                        f"{len(sizes)} lightmaps of {texels:,} texels in all need about {need / MIB:,.0f} MiB, "
                        f"over the budget of {settings.max_lightmap_mb} MiB; lower --resolution / --texel-density "
                        "or raise the budget with --max-lightmap-mb")


def bake(scene, settings: BakeSettings | None = None, *, progress=None,
         on_lightmap=None, client=None) -> BakeResult:
    """Bake direct irradiance lightmaps.

    scene : a :class:`ies_bake.scene.Scene`, or a path to a .gltf/.glb (loaded with the settings'
            uv_set / generate_uvs / allow_external and budgets).
    settings : :class:`BakeSettings` (defaults if None).
    progress : show a tqdm bar on stderr; None = only when stderr is a terminal. Or a tqdm-like
               bar the caller owns (the CLI's one bar over load, bake and write): the bake shows
               its load and texel phases on it (:func:`ies_bake.progress.phase`) and leaves it open.
    on_lightmap : optional ``callable(InstanceResult, info) -> InstanceResult``, called as each
            instance's lightmap is finished (after the bounces, when there are any; ``info``:
            ``{"lights": the report's light list, "uv_set": the baked TEXCOORD set}``); what it returns
            is kept in the result. :class:`ies_bake.outputs.write.LightmapWriter` writes the files
            there and drops the arrays, so memory holds one finished lightmap, not all of them.
    client : a ``distributed.Client``: the direct pass runs as tasks on its cluster
            (:mod:`ies_bake.distributed`), bit-identical to the local bake; so do the bounces' gathers, one
            pass a bounce (the maps between them are made here), and the calculation grids' points.

    Returns a :class:`BakeResult`; nothing is written (see :func:`write_outputs`).
    """
    settings = settings or BakeSettings()
    stages = Stages()
    t_start, c_start = time.perf_counter(), time.process_time()
    shared_bar = progress if progress is not None and not isinstance(progress, bool) else None
    if not isinstance(scene, Scene):
        phase(shared_bar, "loading", 1, "scene")
        with stages("load"):
            scene = load_scene(scene, uv_set=settings.uv_set, generate_uvs=settings.generate_uvs,
                               allow_external=settings.allow_external, limits=LoadLimits.from_settings(settings))
        if shared_bar is not None:
            shared_bar.update(1)
    sizes = [lightmap_size(inst, settings) for inst in scene.instances]
    _check_lightmap_budget(scene, sizes, settings)
    groups = light_groups(scene, settings.light_groups)
    if groups is not None:
        check_groups(scene, groups, settings, sizes)

    # One helper thread takes the single-threaded work that can overlap the main thread's: the
    # BVH build while the profiles are resampled, the kernels built and the first band
    # rasterised, then each next band's rasterisation while the current band is lit and traced
    # (see layout.bands). A stage's time is the main thread's wait for it, i.e. the part the
    # overlap did not hide.
    helper = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ies_bake-helper")
    vis_state: dict = {"job": None, "vis": None, "culler": None}
    # ExitStack, not try/finally: the exception reaches pooled_runner, which then discards the
    # runner instead of pooling it. Callbacks run last-registered first, so the backend hands its
    # mappings back before the runner is released, and the helper is stopped last.
    # on a cluster the workers trace and light the direct pass and the calculation grids: the
    # BVH and the device are needed here only for the bounces
    local = client is None or settings.bounces > 0
    specs = grid_specs(scene, settings)     # a bad grids.json fails before the bake, not after
    with ExitStack() as exits:
        exits.callback(_stop_helper, helper, vis_state)
        if (settings.shadows or settings.inside_rays > 0) and local:
            vis_state["job"] = helper.submit(visibility_and_culler, scene, settings)
        with stages("profiles"):
            grid_cache: dict[int, object] = {}

            def grid_for(light):
                key = id(light.profile)
                if key not in grid_cache:
                    grid_cache[key] = light.profile.to_grid(settings.profile_resolution)
                return grid_cache[key]

            pack = pack_lights(scene.lights, grid_for)
            light_info = light_entries(scene, pack) if on_lightmap is not None else []
        runner = backend = tasks = None
        if local:
            with stages("kernel_build"):
                if settings.device != "numpy":
                    runner = exits.enter_context(pooled_runner(settings.device))
                backend = make_backend(pack, settings.device, runner=runner)
                exits.callback(backend.close)
        if client is None:
            band_source = bands(scene, sizes, settings, stages, helper)
            first = next(band_source, None)          # rasterised here, while the helper builds the BVH
        else:
            from .distributed import plan_tasks

            tasks = plan_tasks(client, sizes, settings)
        vis = None
        if vis_state["job"] is not None:
            with stages("bvh_build"):
                vis, vis_state["culler"] = vis_state["job"].result()
                vis_state["vis"] = vis

        L = pack.count
        bar = None
        total, unit = (sum(w * h for w, h in sizes), "texel") if tasks is None else (len(tasks), "task")
        if shared_bar is not None:
            phase(shared_bar, "baking", total, unit)
        elif wants_bar(progress):
            from tqdm import tqdm     # imported only when a bar will show (~20 ms of imports otherwise)

            bar = tqdm(total=total, unit=unit, unit_scale=True, desc="baking", leave=False)
            exits.callback(bar.close)
        # with bounces every direct map is still needed by the gathers: they are handed on after
        hand_on = on_lightmap if settings.bounces == 0 else None
        run = TileRun(settings, backend, vis, float(settings.shadow_bias or 0.0), L,
                   tile_limit(settings, L), stages,
                   shared_bar if shared_bar is not None else bar, hand_on,
                   {"lights": light_info, "uv_set": int(scene.uv_set)}, culler=vis_state["culler"],
                   helper=helper if tasks is None else None,
                   geometry=reuse.geometry_key(scene) if tasks is None and reuse.enabled() else None)
        if run.geometry is not None:
            run.device_label = reuse.device_label(backend)
        if groups is not None:
            run.groups, run.members = groups, groups.members(pack)
        cluster = remote = None
        if tasks is None:
            results = _bake_bands(run, scene, sizes, itertools.chain([first] if first else [], band_source))
        else:
            from .distributed import bake_tasks

            results, cluster = bake_tasks(client, run, scene, sizes, tasks)
            workers_device = cluster.pop("backend")
            backend = backend or workers_device         # the workers' device, for the report
            remote = cluster.pop("remote", None)        # the bounces' gathers run on the cluster too
            if remote is not None:
                exits.callback(remote.close)
        indirect = gathered = None
        if settings.bounces > 0:       # bounced light on top of the finished direct maps, and at grid points
            from .indirect.gather import gather_indirect

            gathered = GridGather(scene, specs) if specs else None
            indirect = gather_indirect(scene, results, settings, vis, runner, None, stages,
                                       remote=remote if cluster is not None else None,
                                       groups=groups.names if groups is not None else (), points=gathered)
            if on_lightmap is not None:
                run.on_lightmap = on_lightmap
                results = [_handed_on(run, r) for r in results]
        grids = bake_grids(scene, settings, vis, backend, stages, specs=specs, gathered=gathered,
                           direct=remote.evaluate if remote is not None else None)
        kernel_times, reused = {}, False
        if runner is not None:     # read before the runner goes back to the pool
            kernel_times = {"build": runner.times.build_seconds, **runner.times.kernel_seconds}
            reused = runner.reused

    reuse.flush(run.geometry)          # this bake's kept geometry pass, as one file on disk
    report = bake_report(scene, settings, pack, results, run.totals, settings.shadow_bias, backend, kernel_times, reused,
                         stages, t_start, c_start)
    if groups is not None:
        report["light_groups"] = groups.entries(scene, report["lights"], emissive=bool((indirect or {}).get("emissive_group")))
    if indirect is not None:
        report.update({k: v for k, v in indirect.items() if k != "emissive_group"})
    report["grids"] = [g.entry() for g in grids]
    report["warnings"] = report.get("warnings", []) + [w for w in (g.warning() for g in grids) if w]
    if cluster is not None:
        report["distributed"] = cluster
    return BakeResult(scene, settings, results, report, grids)

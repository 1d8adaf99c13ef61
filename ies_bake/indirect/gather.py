"""Bounced light after the direct pass: Lambertian radiosity gathered bounce by bounce.

Physics. Radiosity (exitance) B_k(q) = rho(q) E_k(q) lm/m^2, radiance L_k = B_k / pi. A
cosine-weighted gather over the hemisphere of a point's geometric normal estimates

    E_{k+1}(p) = integral  L_k(q(p, w)) cos(theta) dw  ~=  (1 / K) sum_j B_k(q_j)        [lux]

(the pi of the cosine pdf cancels L = B / pi). q_j is Embree's closest hit of ray j; its
barycentrics give its lightmap UV, and B_k is read there bilinearly from the hit instance's map.
Back faces and misses bring nothing. Emissive surfaces (radiance L_e, nits) enter the first gather
as B_0 += pi L_e. The total is E = E_0 + E_1 + ... + E_N; E_0 (the direct bake) is untouched.

Where it is gathered. Indirect light is smooth, so each bounce is gathered at gather points, one
per covered texel of a lightmap 1/f the size per axis (``indirect_scale``), and interpolated up to
every covered full-resolution texel bilinearly in UV; a coarse point serves a texel only when it
lies on the same surface (maps.TAP_*), and texels that would need a rejected tap (the rim of each
chart, thin parts) are gathered directly: interpolation only, never extrapolation. Gather points whose rays mostly meet back faces are buried in geometry (the
bake's inside rule) and serve no texel. B_k maps are full resolution: B_0 from the exact direct
bake, B_k (k >= 1) from the interpolated E_k, dilated like the lightmaps so bilinear taps at
chart borders read gutter values.

Determinism: every ray is keyed by (instance, texel, bounce, half) (qmc.py), each point's K rays
are summed in one fixed order on the device, and batches are cut only between points, so results
are bit-identical across runs, tile sizes, thread counts and batch sizes, pipelined or not
(indirect.pipeline: Embree traces batch i while the device builds batch i + 1 and looks up i - 1).

Memory: rays go in batches of RAY_BATCH (2^20 rays, ~85 MB with the second ray slot of the
pipeline and the hit records); the radiosity
atlas holds every instance's full map as float4 (16 bytes a texel: a 4096^2 map is 256 MiB, the
budget 2 GiB); per instance the surface maps keep ~60 bytes a full-resolution texel while it is
processed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import time

import numpy as np

from ..device.limits import RAY_BATCH
from ..outputs.dilate import dilate
from ..analysis.stats import area_stats
from ..scene import materials
from ..scene.groups import EMISSIVE
from ..settings import check_rays
from ..visibility import EmbreeVisibility
from .maps import build_atlas, gather_points, surface_maps_of, upsample_weights
from .pipeline import gather_batches
from .qmc import point_keys, sobol_2d


@dataclass
class _Inst:
    """One instance during the bounces."""

    fine: object                  # SurfaceMaps
    pts: object                   # GatherPoints (coarse)
    texels: np.ndarray            # (m,) covered full-resolution texels (direct coverage > 0)
    taps: np.ndarray = None       # (m, 4) into pts, -1 none
    wts: np.ndarray = None        # (m, 4)
    direct_rows: np.ndarray = None  # rows of texels gathered directly (no tap)
    usable: np.ndarray = None     # (n,) coarse points that serve texels
    indirect: np.ndarray = None   # (m, 3) float64 running sum of E_1 .. E_k at texels
    group_indirect: np.ndarray = None   # (m, 3 G) float64, the same per light group (channels 3g..3g+2)
    var: np.ndarray = None        # (m,) sum over bounces of the squared half-difference


@dataclass
class IndirectReport:
    bounces: list = field(default_factory=list)
    rays: int = 0
    gather_points: int = 0

    def as_dict(self) -> dict:
        return {"bounces": self.bounces, "gather_rays": self.rays, "gather_points": self.gather_points}


def triangle_tables(scene, vis):
    """(F, 16) float32 triangle records in the tracer's frame, (F,) int32 instance (map) index."""
    tri = np.zeros((vis.n_triangles, 16), np.float32)
    owner = np.zeros(vis.n_triangles, np.int32)
    f = 0
    rows = []
    for i, inst in enumerate(scene.instances):
        t = np.asarray(inst.triangles).astype(np.int64).reshape(-1, 3)
        if t.size:
            owner[f:f + t.shape[0]] = i
            rows.append(inst.uvs.astype(np.float32)[t])
            f += t.shape[0]
    p = vis.positions[vis.indices]                         # (F, 3, 3) float64, scene frame
    v0 = p[:, 0].astype(np.float32)
    tri[:, 0:3] = v0
    tri[:, 4:7] = p[:, 1].astype(np.float32) - v0
    tri[:, 8:11] = p[:, 2].astype(np.float32) - v0
    if rows:
        uv = np.concatenate(rows)
        tri[:, 3], tri[:, 7] = uv[:, 0, 0], uv[:, 0, 1]
        tri[:, 11:13], tri[:, 13:15] = uv[:, 1], uv[:, 2]
    return tri, owner


def bounce_backend(runner, sobol, lk):
    if runner is None:
        from ..device.bounce_twin import BounceTwin

        return BounceTwin(sobol, lk)
    from ..device.bounce import OpenCLBounce

    return OpenCLBounce(runner, sobol, lk)


def gather_points_into(out, backend, pos, geo, keys, bounce: int, eps: float, trace, lk: int, *,
                       batch_rays: int = RAY_BATCH, pipelined: bool | None = None) -> None:
    """``out`` (n, 8) float32 <- the bounce backend's gather of points (pos, geo, keys), in batches
    of at most ``batch_rays`` rays cut between points (a point's result does not depend on its
    batch). ``pipelined``: Embree traces one batch (from a helper thread) while the device builds
    the next and looks up the last; False runs them one after the other, None picks
    (indirect.pipeline.overlaps: pipelined on a GPU, not on the CPU Embree traces on). Same bits
    either way. ``trace(org, dirs)`` is the closest-hit query."""
    gather_batches(out, backend, pos, geo, keys, bounce, eps, trace, lk, batch_rays=batch_rays,
                   pipelined=pipelined)


def gather_groups_into(out, backend, pos, geo, keys, bounce: int, eps: float, trace, lk: int) -> None:
    """:func:`gather_points_into` for the total and every group atlas over the same rays:
    ``out`` (1 + G, n, 8) float32 (the total first)."""
    gather_batches(out, backend, pos, geo, keys, bounce, eps, trace, lk, groups=True)


def gather_offset(shadow_bias: float | None) -> float:
    """Gather-ray origin offset along the geometric normal, metres: ``shadow_bias`` when the user
    fixed one, else 0, which tells the ray kernel to move each point by its own floating-point
    error bound (the shadow rays' rule, visibility.offset_ray_origin, at a bound on the magnitude
    of the point's triangle: ``ib_gather_origin`` in kernels/bounce.cl)."""
    return float(shadow_bias) if shadow_bias else 0.0


def gather_indirect(scene, results, settings, vis, runner, eps: float | None, stages, *, surface_maps=None,
                    remote=None, groups=(), points=None) -> dict:
    """Add ``settings.bounces`` bounces to the direct ``results`` (list of InstanceResult, in
    scene order) in place: ``irradiance`` becomes the total, ``layers`` gets ``direct`` and
    ``indirect`` (lux), ``stats`` the total's lux figures plus ``indirect_share`` (indirect over
    total energy) and ``indirect_error_rms_rel`` (RMS standard error of the gathered indirect,
    from the two independent half-estimates, over its mean). Returns the report's bounce section.

    vis : the bake's EmbreeVisibility, or None (one is built); runner : an OpenCL Runner, or None
    for the numpy twin; eps : ray-origin offset along the geometric normal, metres, or None for
    :func:`gather_offset`. remote : None, or an object whose ``set_atlas(info, atlas, groups)`` takes
    each bounce's radiosity atlas (and, with light groups, one atlas per group; else ``()``) and
    ``gather(pos, geo, keys, bounce, eps)`` returns the (n, 8) records of :meth:`gather` for those
    points, or with group atlases the (1 + G, n, 8) records of :func:`gather_groups_into`,
    computed elsewhere by the same code (ies_bake.distributed: one pass over the cluster a bounce). points : None, or extra gather points gathered at every
    bounce against the same atlas as the texels (calculation grids: analysis.grids.GridGather):
    ``pos``, ``geo``, ``keys`` as :meth:`gather` takes them, and ``add(records)`` called with each
    bounce's (n, 8) records of the total (not of the groups).

    groups : light group names whose direct share each result holds as layer ``group.<name>``:
    each group's bounces are gathered from its own radiosity over the same rays, taps and usable
    points as the total (light is linear), and its layer becomes its direct + indirect share, with
    ``stats["groups"][name]`` updated. Emitted light of emissive surfaces is then the group
    ``emissive`` (returned ``emissive_group``: True)."""
    surface_maps = surface_maps or materials.surface_maps
    lk = check_rays(settings.indirect_rays)
    K = 1 << lk
    f = settings.indirect_scale
    own_vis = vis is None
    if own_vis:
        with stages("bvh_build"):
            vis = EmbreeVisibility(scene, threads=settings.threads)
    if eps is None:
        eps = gather_offset(settings.shadow_bias)
    rep = IndirectReport()
    backend = bounce_backend(runner, sobol_2d(K // 2), lk)
    try:
        with stages("indirect_setup"):
            insts = []
            for i, r in enumerate(results):
                fine = surface_maps_of(scene, i, r.width, r.height, settings, surface_maps)
                pts = gather_points(scene.instances[i], -(-r.width // f), -(-r.height // f))
                texels = np.flatnonzero(r.coverage.reshape(-1) > 0)
                texels = texels[np.isin(texels, fine.idx, assume_unique=True)]
                insts.append(_Inst(fine, pts, texels, indirect=np.zeros((texels.shape[0], 3)),
                                   var=np.zeros(texels.shape[0])))
            tri, owner = triangle_tables(scene, vis)
            backend.set_scene(tri, owner, np.zeros((max(len(results), 1), 4), np.int32))
            gnames = list(groups)
            emissive = bool(gnames) and any(it.fine.emission is not None for it in insts)
            if emissive:
                gnames.append(EMISSIVE)
            ng = len(gnames)
            # each group's E_k per instance, dilated lux, the groups side by side as (H, W, 3 G)
            # (dilation and the maps treat channels alike, so one pass serves every group): the
            # direct shares first; emission has none
            G_prev = [np.concatenate([r.layers[f"group.{n}"] if n != EMISSIVE else np.zeros_like(r.irradiance)
                                      for n in gnames], axis=2) if ng else None for r in results]
            for it in insts:
                it.group_indirect = np.zeros((it.texels.shape[0], 3 * ng))
        def trace(org, dirs):
            with stages("gather_trace"):
                return vis.closest_shifted(org, dirs)

        def run(pos, geo, keys, bounce):
            # "gather_points": every gather (the coarse points in "gather", the texels gathered
            # directly inside "upsample"), the time the gather's rays/s is measured over
            with stages("gather_points"):
                rep.rays += pos.shape[0] * K
                if remote is not None:
                    return remote.gather(pos, geo, keys, bounce, eps)
                if ng:
                    out = np.empty((1 + ng, pos.shape[0], 8), np.float32)
                    gather_groups_into(out, backend, pos, geo, keys, bounce, eps, trace, lk)
                    return out
                out = np.empty((pos.shape[0], 8), np.float32)
                gather_points_into(out, backend, pos, geo, keys, bounce, eps, trace, lk)
                return out

        E_prev = [r.irradiance for r in results]          # dilated E_0, lux
        for k in range(1, settings.bounces + 1):
            t0 = time.perf_counter()
            with stages("indirect_maps"):
                maps = []
                for i, (r, it) in enumerate(zip(results, insts)):
                    B = np.zeros((r.height * r.width, 3), np.float32)
                    idx = it.texels
                    B[idx] = it.fine.albedo[idx] * E_prev[i].reshape(-1, 3)[idx]
                    if k == 1 and it.fine.emission is not None:
                        B[idx] += np.float32(np.pi) * it.fine.emission[idx]
                    maps.append(dilate(B.reshape(r.height, r.width, 3), r.coverage, max(2, settings.padding)))
                atlas, info = build_atlas(maps)
                del maps
                gm = []
                for i, (r, it) in enumerate(zip(results, insts)):
                    if not ng:
                        break
                    B = np.zeros((r.height * r.width, 3 * ng), np.float32)
                    idx = it.texels
                    B[idx] = np.tile(it.fine.albedo[idx], ng) * G_prev[i].reshape(-1, 3 * ng)[idx]
                    if k == 1 and emissive and it.fine.emission is not None:
                        B[idx, -3:] += np.float32(np.pi) * it.fine.emission[idx]
                    gm.append(dilate(B.reshape(r.height, r.width, 3 * ng), r.coverage, max(2, settings.padding)))
                group_atlases = [build_atlas([m[..., 3 * g:3 * g + 3] for m in gm])[0] for g in range(ng)]
                del gm
                if remote is not None:
                    remote.set_atlas(info, atlas, group_atlases)
                else:
                    backend.set_scene(tri, owner, info)
                    backend.set_atlas(atlas, group_atlases)
                del atlas, group_atlases
            with stages("gather"):
                coarse = [run(it.pts.pos, it.pts.geo, point_keys(2 * i, it.pts.pix), k) for i, it in enumerate(insts)]
                if points is not None and points.pos.shape[0]:
                    recs = run(points.pos, points.geo, points.keys, k)
                    points.add(recs[0] if ng else recs)
            coarse_groups = [None] * len(insts)
            if ng:          # (1 + G, n, 8): the total first
                coarse_groups = [c[1:] for c in coarse]
                coarse = [c[0] for c in coarse]
            energy = 0.0
            with stages("upsample"):
                for i, (r, it) in enumerate(zip(results, insts)):
                    if k == 1:              # taps fixed once: the bounce-1 vote marks buried points
                        it.usable = coarse[i][:, 3] <= 0.5
                        it.taps, it.wts = upsample_weights(it.fine, it.pts, it.usable, it.texels)
                        it.direct_rows = np.flatnonzero(it.wts.sum(axis=1) == 0)
                    c = coarse[i].astype(np.float64)
                    e = np.einsum("mk,mkc->mc", it.wts.astype(np.float64), c[np.maximum(it.taps, 0), :3])
                    d2 = np.einsum("mk,mk->m", it.wts.astype(np.float64),
                                   (c[np.maximum(it.taps, 0), 4:7] ** 2).mean(axis=2))
                    if ng:       # (m, 3 G): every group's upsampling with the total's taps and weights
                        cg = np.moveaxis(coarse_groups[i][:, :, :3], 0, 1).reshape(-1, 3 * ng).astype(np.float64)
                        eg = np.einsum("mk,mkc->mc", it.wts.astype(np.float64), cg[np.maximum(it.taps, 0)])
                    if it.direct_rows.size:
                        rows = it.direct_rows
                        row = np.searchsorted(it.fine.idx, it.texels[rows])
                        g = run(it.fine.pos[row], it.fine.geo[row], point_keys(2 * i + 1, it.texels[rows]), k)
                        if ng:
                            eg[rows] = np.moveaxis(g[1:, :, :3], 0, 1).reshape(-1, 3 * ng)
                            g = g[0]
                        e[rows] = g[:, :3]
                        d2[rows] = (g[:, 4:7].astype(np.float64) ** 2).mean(axis=1)
                    it.indirect += e
                    it.var += d2
                    if ng:
                        it.group_indirect += eg
                        gimg = np.zeros((r.height * r.width, 3 * ng), np.float32)
                        gimg[it.texels] = eg
                        G_prev[i] = dilate(gimg.reshape(r.height, r.width, 3 * ng), r.coverage, max(2, settings.padding))
                    img = np.zeros((r.height * r.width, 3), np.float32)
                    img[it.texels] = e
                    energy += float((e.mean(axis=1) * it.fine.area[it.texels]).sum())
                    # the next radiosity map reads E_k at it.texels only (it dilates B itself)
                    E_prev[i] = img.reshape(r.height, r.width, 3)
            rep.bounces.append({"bounce": k, "energy_lm": energy, "seconds": time.perf_counter() - t0})
        rep.gather_points = int(sum(it.pts.pix.shape[0] + it.direct_rows.shape[0] for it in insts))
        with stages("dilate"):
            for r, it in zip(results, insts):
                img = np.zeros((r.height * r.width, 3), np.float32)
                img[it.texels] = it.indirect
                ind = dilate(img.reshape(r.height, r.width, 3), r.coverage, settings.padding)
                direct = r.irradiance
                r.layers = {**r.layers, "direct": direct, "indirect": ind}
                r.irradiance = direct + ind
                gstats = {}
                if ng:
                    img = np.zeros((r.height * r.width, 3 * ng), np.float32)
                    img[it.texels] = it.group_indirect
                    gall = dilate(img.reshape(r.height, r.width, 3 * ng), r.coverage, settings.padding)
                for gi, n in enumerate(gnames):       # each group: its direct share + its bounces
                    gind = gall[..., 3 * gi:3 * gi + 3]
                    layer = np.ascontiguousarray(gind) if n == EMISSIVE else r.layers[f"group.{n}"] + gind
                    r.layers[f"group.{n}"] = layer
                    gstats[n] = area_stats(layer, r.coverage, it.fine.area)
                area = it.fine.area[it.texels].astype(np.float64)
                e_ind = it.indirect.mean(axis=1)
                e_dir = direct.reshape(-1, 3)[it.texels].astype(np.float64).mean(axis=1)
                tot = float((area * (e_ind + e_dir)).sum())
                mean_ind = float((area * e_ind).sum() / max(area.sum(), 1e-300))
                stats = area_stats(r.irradiance, r.coverage, it.fine.area)
                stats["indirect_share"] = float((area * e_ind).sum() / tot) if tot > 0 else 0.0
                stats["indirect_error_rms_rel"] = (float(np.sqrt(np.average(it.var, weights=area)) / mean_ind)
                                                   if mean_ind > 0 and area.sum() > 0 else 0.0)
                r.stats.update(stats)
                if gnames:
                    r.stats["groups"] = gstats
    finally:
        backend.close()
        if own_vis:
            vis.close()
    out = rep.as_dict()
    if ng:
        out["emissive_group"] = emissive
    return out

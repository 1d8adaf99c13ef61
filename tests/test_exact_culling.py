"""Exact culling (ies_bake.culling): every ray it skips would have given the answer it assumes.

Two kinds of test: soundness against the tracer itself (every (light, sample) pair proven clear
gets its shadow ray built by the kernel and traced by Embree: none may be occluded; every sample
whose inside test is skipped gets its first-pass rays traced: none may end on a back face), and
bit-identity of whole bakes with culling on and off (``BakeSettings.exact_culling``), on scenes with
occluders near and far. Counts are checked where the answer is known from the geometry alone: an
open floor under a light proves every pair, a floor under a full-width slab proves none.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from bake_helpers import instance, light, scene
from ies_bake import BakeSettings, bake
from ies_bake.culling import Blocks, ExactCuller
from ies_bake.device.opencl import OpenCLBackend
from ies_bake.device.numpy_twin import NumpyBackend
from ies_bake.device.pack import pack_lights
from ies_bake.photometry import isotropic_profile
from ies_bake.raster import Rasterizer
from ies_bake.scene.shapes import box, panel
from ies_bake.device.limits import PAIR_BLOCK
from ies_bake.visibility import (EmbreeVisibility, hemisphere_directions, offset_ray_origin, position_error,
                                 triangle_magnitudes)

REPO = Path(__file__).resolve().parents[1]
ISO = isotropic_profile(300.0)


def _room_scene():
    spec = importlib.util.spec_from_file_location("ies_bake_bench_scenes", REPO / "benchmarks" / "scenes.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("ies_bake_bench_scenes", mod)
    spec.loader.exec_module(mod)
    return mod.benchmark_scene(600, 4)


def _floor(n=4):
    return instance(panel("floor", (-2.0, 0.0, 2.0), (4.0, 0.0, 0.0), (0.0, 0.0, -4.0), n, n))


def _settings(**kw):
    base = dict(resolution=64, samples=1, padding=0, device="auto", previews=False)
    base.update(kw)
    return BakeSettings(**base)


def _bake_pair(sc, **kw):
    on = bake(sc, _settings(exact_culling=True, **kw), progress=False)
    off = bake(sc, _settings(exact_culling=False, **kw), progress=False)
    for a, b in zip(on.instances, off.instances):
        assert np.array_equal(a.irradiance, b.irradiance), a.name
        assert np.array_equal(a.coverage, b.coverage), a.name
        assert a.stats["invalid_samples"] == b.stats["invalid_samples"], a.name
    r_on, r_off = on.report, off.report
    assert r_off["rays_saved_by_exact_culling"] == 0 and r_off["inside_samples_skipped"] == 0
    # every positive pair is either traced or proven; the zero pairs are the same
    assert r_on["rays"] + r_on["rays_saved_by_exact_culling"] == r_off["rays"]
    assert r_on["pairs_culled"] == r_off["pairs_culled"]
    assert r_on["inside_rays"] <= r_off["inside_rays"]
    return r_on, r_off


def _box_on_floor_scene():
    """A floor, a box standing on it (buried floor samples under it), a box floating above,
    a box poking through the floor (interpenetrating), a rotated box (not axis-aligned) and
    lights at different heights, one below the floating box's top."""
    rot = np.array([[np.cos(0.5), 0, np.sin(0.5)], [0, 1, 0], [-np.sin(0.5), 0, np.cos(0.5)]])
    parts = [_floor(6),
             instance(box("standing", (0.5, 0.25, 0.3), (0.6, 0.5, 0.4)), name="standing", node=1),
             instance(box("floating", (-0.8, 1.0, -0.6), (0.5, 0.2, 0.5)), name="floating", node=2),
             instance(box("poking", (1.2, 0.1, -1.2), (0.3, 0.6, 0.3)), name="poking", node=3),
             instance(box("turned", (0.0, 0.0, 0.0), (0.4, 0.4, 0.4)), name="turned", node=4,
                      rotation=rot, offset=(-1.2, 0.3, 1.1))]
    lights = [light(ISO, (0.1, 2.0, 0.2), name="high", key=0), light(ISO, (-1.5, 0.9, -1.4), name="low", key=0),
              light(ISO, (1.6, 0.35, 1.5), name="grazing", key=0)]
    return scene(parts, lights)


def _wall_scene():
    """A floor cut by a wall with a light behind it: the far side is shadowed, the near side
    open; a second light in front."""
    wall = instance(panel("wall", (0.0, 0.0, 2.0), (0.0, 0.0, -4.0), (0.0, 1.5, 0.0), 4, 2), name="wall", node=1)
    back = instance(panel("wall_back", (0.0, 0.0, -2.0), (0.0, 0.0, 4.0), (0.0, 1.5, 0.0), 4, 2), name="wall_back",
                    node=2)
    return scene([_floor(4), wall, back], [light(ISO, (-1.0, 1.0, 0.3), name="behind", key=0),
                                           light(ISO, (1.2, 2.2, -0.4), name="front", key=0)])


def _tangent_frame(n):
    """Duff et al. 2017's orthonormal basis around unit normals n (k, 3) float32 (the frame the
    kernels build the inside-test rays in), written out here from the paper."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    s = np.where(z >= 0, 1.0, -1.0).astype(np.float32)
    a = np.float32(-1.0) / (s + z)
    b = x * y * a
    return (np.stack([1 + s * x * x * a, s * b, -s * x], axis=1).astype(np.float32),
            np.stack([b, s + y * y * a, -y], axis=1).astype(np.float32))


# -- soundness against the tracer ------------------------------------------------------------------
def _check_sound(sc, S=1, res=48, n_rays=6):
    """For every instance: every pair clear_pairs proves gets its kernel-built shadow ray traced
    (none occluded), every sample inside_skip proves gets its first-pass rays traced (no back-face
    hit). Returns (proven pairs, positive pairs, skipped samples, samples)."""
    vis = EmbreeVisibility(sc)
    culler = ExactCuller(vis)
    pack = pack_lights(sc.lights, lambda l: l.profile.to_grid(32))
    backend = OpenCLBackend(pack)
    proven = positive = skipped = total = 0
    local = hemisphere_directions(n_rays).astype(np.float32)[: (n_rays + 1) // 2]
    face = vis.face_normals.astype(np.float32)
    try:
        for inst in sc.instances:
            tex = Rasterizer(inst, res, res, S).rows(0, res)
            mag = triangle_magnitudes(inst.positions, inst.triangles)[tex.triangle]
            blocks = Blocks(tex.positions, tex.geo_normals, tex.pixel, res, mag, 0.0)
            backend.load_samples(tex.positions, tex.normals, tex.geo_normals, mag)
            contrib = backend.contribution()
            clear = culler.clear_pairs(blocks, pack.position)
            k = len(tex)
            mask = clear[:, blocks.of] & (contrib > 0)
            codes = np.flatnonzero(mask).astype(np.int32)
            proven += codes.size
            positive += int((contrib > 0).sum())
            if codes.size:
                o, d, t = backend.shadow_rays(codes)
                hit = vis.occluded(np.ascontiguousarray(o), np.ascontiguousarray(d), np.ascontiguousarray(t))
                assert not hit.any(), f"{inst.name}: {int(hit.sum())} proven pairs are occluded"
            skip = culler.inside_skip(blocks, n_rays)[blocks.of]
            skipped += int(skip.sum())
            total += k
            idx = np.flatnonzero(skip)
            if idx.size:
                p = tex.positions[idx]
                g = tex.geo_normals[idx]
                org = offset_ray_origin(p, position_error(p, mag[idx]), g)
                tb, bb = _tangent_frame(g)
                dirs = (local[None, :, :1] * tb[:, None] + local[None, :, 1:2] * bb[:, None]
                        + local[None, :, 2:3] * g[:, None]).reshape(-1, 3).astype(np.float32)
                prim = vis.closest(np.repeat(org, local.shape[0], axis=0), dirs)
                back = (prim >= 0) & (np.einsum("ij,ij->i", dirs, face[np.maximum(prim, 0)]) > 0)
                assert not back.any(), f"{inst.name}: {int(back.sum())} skipped rays end on a back face"
    finally:
        backend.close()
        vis.close()
    return proven, positive, skipped, total


def test_proven_pairs_and_skipped_samples_are_what_the_tracer_says():
    proven, positive, skipped, total = _check_sound(_box_on_floor_scene())
    assert 0 < proven < positive and 0 < skipped < total


def test_wall_scene_is_sound_and_proves_only_the_open_side():
    proven, positive, _, _ = _check_sound(_wall_scene(), S=2, res=32)
    assert 0 < proven < positive


def test_benchmark_room_is_sound():
    proven, positive, skipped, total = _check_sound(_room_scene(), res=512)
    assert 0 < proven < positive and 0 < skipped < total


# -- counts where the geometry decides ------------------------------------------------------------
def test_open_floor_proves_every_pair_and_skips_every_inside_test():
    sc = scene([_floor(3)], [light(ISO, (0.3, 1.5, -0.2)), light(ISO, (-1.0, 0.8, 1.0), key=0)])
    on, off = _bake_pair(sc)
    assert on["rays"] == 0 and on["rays_saved_by_exact_culling"] == off["rays"] > 0
    assert on["inside_rays"] == 0 and on["inside_samples_skipped"] == on["samples"]


def test_nothing_proven_under_a_full_slab_or_on_a_tilted_floor():
    slab = instance(box("slab", (0.0, 1.0, 0.0), (5.0, 0.1, 5.0)), name="slab", node=1)
    on, _ = _bake_pair(scene([_floor(3), slab], [light(ISO, (0.2, 2.0, 0.1))]))
    # the floor sees the light only through the slab; the slab's top is open (its own pairs)
    floor_pairs = 64 * 64
    assert on["rays"] >= floor_pairs
    c, s = np.cos(0.3), np.sin(0.3)
    tilted = instance(panel("floor", (-2.0, 0.0, 2.0), (4.0, 0.0, 0.0), (0.0, 0.0, -4.0), 3, 3),
                      rotation=[[1, 0, 0], [0, c, -s], [0, s, c]])
    on, off = _bake_pair(scene([tilted], [light(ISO, (0.3, 1.5, -0.2))]))
    assert on["rays_saved_by_exact_culling"] == 0 and on["inside_samples_skipped"] == 0


# -- bit-identity of whole bakes ------------------------------------------------------------------
@pytest.mark.parametrize("device", ["auto", "numpy"])
def test_box_on_floor_bakes_bit_identical(device):
    on, _ = _bake_pair(_box_on_floor_scene(), device=device, resolution=96, samples=1 if device == "numpy" else 2)
    assert on["rays_saved_by_exact_culling"] > 0 and on["invalid_samples"] > 0


def test_wall_and_fixed_bias_bake_bit_identical():
    on, _ = _bake_pair(_wall_scene(), shadow_bias=1e-3)
    assert on["rays_saved_by_exact_culling"] > 0


def test_benchmark_room_bakes_bit_identical_at_any_tile_size():
    sc = _room_scene()
    on, _ = _bake_pair(sc, resolution=384, tile_size=16384)
    assert on["rays_saved_by_exact_culling"] > 0 and on["inside_samples_skipped"] > 0
    again, _ = _bake_pair(sc, resolution=384)
    assert again["pairs"] == on["pairs"]


def test_demo_bakes_bit_identical(tmp_path):
    from ies_bake.demo import build_demo_scene

    path = build_demo_scene(tmp_path / "demo_room.glb")
    on, _ = _bake_pair(path, resolution=None, texel_density=8, samples=1)
    assert on["rays_saved_by_exact_culling"] > 0


# -- the kernels against their twin ---------------------------------------------------------------
def _expected_ends(contrib, proven):
    """Rays per culling block (PAIR_BLOCK samples of one light, a light's last block the rest),
    running total in light-major order, written from the definition."""
    need = (np.asarray(contrib) > 0) & ~proven
    counts = [int(row[s:s + PAIR_BLOCK].sum()) for row in need for s in range(0, row.size, PAIR_BLOCK)]
    return np.cumsum(counts), need.reshape(-1)


def test_count_and_compact_with_proven_blocks_match_the_definition():
    sc = _box_on_floor_scene()
    vis = EmbreeVisibility(sc)
    culler = ExactCuller(vis)
    pack = pack_lights(sc.lights, lambda l: l.profile.to_grid(32))
    inst = sc.instances[0]
    tex = Rasterizer(inst, 40, 40, 2).rows(0, 40)
    mag = triangle_magnitudes(inst.positions, inst.triangles)[tex.triangle]
    blocks = Blocks(tex.positions, tex.geo_normals, tex.pixel, 40, mag, 0.0)
    exact = (blocks.of, culler.clear_pairs(blocks, pack.position))
    assert exact[1].any() and not exact[1].all()
    proven = exact[1][:, blocks.of]                       # (L, k) per pair
    cl_b, np_b = OpenCLBackend(pack), NumpyBackend(pack)
    try:
        for b in (cl_b, np_b):
            b.load_samples(tex.positions, tex.normals, tex.geo_normals, mag)
            c = np.array(b.contribution())
            ends = b.cull(exact)
            expect, need = _expected_ends(c, proven)
            assert np.array_equal(ends, expect), b.name
            assert b.rays_saved == int(((c.reshape(-1) > 0) & proven.reshape(-1)).sum()) > 0, b.name
            codes, _, _, _ = b.block_rays(0, ends.shape[0])
            assert np.array_equal(codes, np.flatnonzero(need)), b.name
            assert np.array_equal(b.cull(None), _expected_ends(c, np.zeros_like(proven))[0]), b.name
    finally:
        cl_b.close()
        vis.close()

"""The bake's device-side tile pipeline against host references: the inside-test kernels against
the numpy rule (visibility.inside), device culling and ray building against a host compaction,
zeroing occluded pairs, weighted coverage, and the pooled OpenCL runner."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ies_bake.photometry import isotropic_profile
from ies_bake.device.opencl import PAIR_BLOCK, OpenCLBackend
from ies_bake.device.pack import pack_lights
from ies_bake.device.numpy_twin import NumpyBackend
from ies_bake.visibility import BruteForceVisibility, EmbreeVisibility
from test_kernels import DEVICES, _backends, _scene
from test_visibility import box, make_scene, quad


@pytest.fixture(scope="module", params=DEVICES)
def device(request):
    return request.param


def _one_light_pack():
    grid = isotropic_profile(100.0).to_grid(16)
    light = SimpleNamespace(position=np.array([0.0, 0.0, 2.5]), world_from_light=np.eye(3),
                            multiplier=1.0, color=np.ones(3), profile=None)
    return pack_lights([light], lambda l: grid)


def _inside_scene():
    """A one-sided floor (z = 0, facing +z), a cube standing on it (x, y in [0, 1]), a closed box
    floating elsewhere and a one-sided wall showing its back to part of the floor."""
    return make_scene(quad([-3, -3, 0], [6, 0, 0], [0, 6, 0]), box([0, 0, 0], [1, 1, 1]),
                      box([-2.5, 1.0, 0.5], [-1.5, 2.0, 1.5]), quad([-1, -3, 0], [0, 2, 0], [0, 0, 2]))


def _inside_samples(rng):
    g = np.linspace(-2.9, 2.9, 59)
    X, Y = np.meshgrid(g, g)
    floor = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    up = np.tile([0.0, 0.0, 1.0], (floor.shape[0], 1))
    n = 500
    free = rng.uniform([-2.9, -2.9, 0.05], [2.9, 2.9, 2.0], (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    pos = np.concatenate([floor, free]).astype(np.float32)
    return pos, np.concatenate([up, nrm]).astype(np.float32), floor


@pytest.mark.parametrize("n_rays", [1, 4, 7, 8])
def test_inside_kernels_match_the_numpy_rule(device, n_rays):
    rng = np.random.default_rng(n_rays)
    sc = _inside_scene()
    pos, geo, floor = _inside_samples(rng)
    mag = rng.uniform(0, 5e3, pos.shape[0]).astype(np.float32)     # error bounds up to ~2 cm
    for cls in (EmbreeVisibility, BruteForceVisibility):
        vis = cls(sc)
        ref = vis.inside(pos, geo, n_rays, magnitudes=mag)
        traced_ref = vis.rays_traced
        b = OpenCLBackend(_one_light_pack(), device)
        b.load_samples(pos, geo[::-1].copy(), geo, mag)     # shading normals that must not be used
        # a small ray buffer, so that both passes run in several batches
        out = (np.empty(3 * 700, np.float32), np.empty(3 * 700, np.float32))
        got = b.inside(vis, n_rays, out=out)
        assert np.array_equal(got, ref), (cls.__name__, np.flatnonzero(got != ref))
        # the same rays in both passes, up to the kernel's fused p + d n (an ulp of the origin),
        # which may flip a grazing first-pass hit without changing any vote's outcome
        assert abs(vis.rays_traced - 2 * traced_ref) <= 1e-3 * traced_ref
        vis.close()
    # the analytic part of the rule: floor points under the cube are buried; floor points clear of
    # the cube and on the open side of the wall are not (for a proper hemisphere vote)
    if n_rays >= 4:
        f = got[:floor.shape[0]]
        x, y = floor[:, 0], floor[:, 1]
        under = (x > 0.02) & (x < 0.98) & (y > 0.02) & (y < 0.98)
        clear = ((x < -0.1) | (x > 1.1) | (y < -0.1) | (y > 1.1)) & (x > -0.9)
        assert f[under].all() and not f[clear].any()


def test_numpy_twin_inside_is_the_visibility_rule():
    """The twin votes around the geometric normals, not the shading ones (which differ here)."""
    sc = _inside_scene()
    rng = np.random.default_rng(3)
    pos, geo, _ = _inside_samples(rng)
    shading = rng.normal(size=geo.shape).astype(np.float32)
    shading /= np.linalg.norm(shading, axis=1, keepdims=True)
    vis = EmbreeVisibility(sc)
    nb = NumpyBackend(_one_light_pack())
    mag = np.full(pos.shape[0], 10.0, np.float32)
    nb.load_samples(pos, shading, geo, mag)
    assert not np.array_equal(vis.inside(pos, shading, 8, magnitudes=mag), vis.inside(pos, geo, 8, magnitudes=mag))
    assert np.array_equal(nb.inside(vis, 8), vis.inside(pos, geo, 8, magnitudes=mag))


def _host_blocks(contrib):
    """Positive pairs per culling block (PAIR_BLOCK samples of one light, a light's last block the
    rest), running total, block by block in light-major order."""
    counts = [int((row[s:s + PAIR_BLOCK] > 0).sum()) for row in contrib for s in range(0, row.size, PAIR_BLOCK)]
    return np.cumsum(counts)


@pytest.mark.parametrize("seed", [0, 1])
def test_device_culling_and_ray_batches_match_a_host_compaction(device, seed):
    rng = np.random.default_rng(seed)
    L, k = 5, 3001                                # k not a multiple of PAIR_BLOCK: short last blocks
    pack, pos, nrm, geo = _scene(rng, L, k)
    valid = rng.random(k) > 0.3
    cl_b, np_b = _backends(pack, device, pos, nrm, geo)
    host = cl_b.contribution(valid=valid)
    assert np.all(host[:, ~valid] == 0) and (host[:, valid] > 0).any()
    ref = np_b.contribution(valid=valid)
    assert np.all(ref[:, ~valid] == 0)
    ends = cl_b.cull()
    assert np.array_equal(ends, _host_blocks(host))
    codes_all = np.flatnonzero(host.reshape(-1) > 0)
    assert ends[-1] == codes_all.size
    # batches cut at random block boundaries, built into caller buffers, in pair order
    cuts = np.unique(np.r_[0, rng.choice(np.arange(1, ends.size), 6, replace=False), ends.size])
    bufs = (np.empty(3 * ends[-1], np.float32), np.empty(3 * ends[-1], np.float32),
            np.empty(ends[-1], np.float32), np.empty(ends[-1], np.int32))
    got_codes = []
    for b0, b1 in zip(cuts[:-1], cuts[1:]):
        codes, o, d, t = cl_b.block_rays(int(b0), int(b1), 1e-3, out=bufs)
        first = ends[b0 - 1] if b0 else 0
        assert codes.shape[0] == ends[b1 - 1] - first
        # the same rays as the pair-list kernel builds for those codes
        o2, d2, t2 = cl_b.shadow_rays(codes.copy(), 1e-3)
        assert np.array_equal(o, o2) and np.array_equal(d, d2) and np.array_equal(t, t2)
        got_codes.append(codes.copy())
    assert np.array_equal(np.concatenate(got_codes), codes_all)
    # the numpy twin cuts the same blocks
    np_ends = np_b.cull()
    assert np.array_equal(np_ends, _host_blocks(ref))


def test_zeroing_through_the_mapped_contribution_and_weighted_coverage(device):
    rng = np.random.default_rng(11)
    L, k = 4, 2000
    pack, pos, nrm, geo = _scene(rng, L, k)
    valid = rng.random(k) > 0.2
    weight = rng.uniform(0.05, 1.0, k).astype(np.float32)
    counts = rng.integers(1, 6, size=k)
    start = np.r_[0, np.cumsum(counts)]
    start = np.r_[start[start < k], k].astype(np.int32)
    cl_b = OpenCLBackend(pack, device)
    cl_b.load_samples(pos, nrm, geo)
    cl_b.contribution(valid=valid, host=False)           # the bake's call: the result stays put
    contrib = cl_b.map_contribution().copy()
    assert np.all(contrib.reshape(L, k)[:, ~valid] == 0) and (contrib > 0).any()
    ends = cl_b.cull()
    half = int(np.searchsorted(ends, ends[-1] // 2))
    expect = contrib.reshape(-1).copy()
    for b0, b1 in ((0, half), (half, ends.size)):
        codes, _, _, _ = cl_b.block_rays(b0, b1, 1e-3)
        occluded = rng.random(codes.shape[0]) > 0.5
        flat = cl_b.map_contribution()         # as the bake's tracing threads zero them
        assert np.array_equal(flat, expect)    # the device's own values, occlusion of earlier batches kept
        flat[codes[occluded]] = 0.0
        expect[codes[occluded]] = 0.0
    got = cl_b.accumulate(start, valid, weight=weight)
    c = expect.reshape(L, k).astype(np.float64)
    for t in range(start.size - 1):
        s = np.arange(start[t], start[t + 1])
        s = s[valid[s]]
        lux = (c[:, s].T @ pack.rgb[:, :3]).sum(0) / max(len(s), 1)
        assert np.allclose(got[t, :3], lux, rtol=1e-5, atol=1e-6)
        assert np.isclose(got[t, 3], weight[s].astype(np.float64).sum(), rtol=1e-6, atol=1e-7)
    ref = NumpyBackend(pack)
    ref.load_samples(pos, nrm, geo)
    assert np.allclose(ref.accumulate(start, valid, c.astype(np.float32), weight=weight), got, rtol=1e-5, atol=1e-6)


def test_later_bakes_reuse_the_pooled_program_with_identical_results():
    from bake_helpers import light, scene
    from test_bake_physics import _floor

    from ies_bake import BakeSettings, bake

    sc = scene([_floor()], [light(isotropic_profile(500.0), [0.0, 2.0, 0.0])])
    st = BakeSettings(resolution=32, samples=2, previews=False)
    first = bake(sc, st, progress=False)
    second = bake(sc, st, progress=False)
    assert second.report["device"]["program_reused"] is True
    assert second.report["kernel_seconds"]["build"] == 0.0
    assert np.array_equal(first.instances[0].irradiance, second.instances[0].irradiance)
    assert np.array_equal(first.instances[0].coverage, second.instances[0].coverage)


@pytest.mark.parametrize("limit", [1, 3, 7, 64, 10_000])
def test_tiles_cut_at_texel_boundaries_with_their_texel_starts(limit):
    from ies_bake.bake import tiles as _tiles

    rng = np.random.default_rng(limit)
    runs = rng.integers(1, 9, size=300)                   # samples per texel, texels ascending
    pixel = np.repeat(np.sort(rng.choice(10_000, runs.size, replace=False)), runs)
    firsts = np.r_[0, np.cumsum(runs)[:-1]]
    tiles = list(_tiles(pixel, limit))
    assert tiles[0][0] == 0 and tiles[-1][1] == pixel.size
    for (a, b, starts), nxt in zip(tiles, tiles[1:] + [(pixel.size, None, None)]):
        assert b == nxt[0] and b > a
        assert a in firsts and (b in firsts or b == pixel.size)
        assert b - a <= limit or np.unique(pixel[a:b]).size == 1
        assert np.array_equal(starts, firsts[(firsts >= a) & (firsts < b)] - a)

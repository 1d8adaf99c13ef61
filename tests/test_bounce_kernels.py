"""The bounce kernels (kernels/bounce.cl) against their numpy twins (device/bounce_twin.py), and
the twins against independent closed forms (cosine-weighted directions, barycentric lookups).

Tolerances: both sides run in float32; the kernel may fuse multiply-adds and uses OpenCL's cos/sin
(4 ulp), so directions agree to 2e-6, origins to 1e-6 m, looked-up radiosity to 1e-4 of the
atlas range, accumulated means to 1e-5.
"""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake.device import bounce_twin as twin
from ies_bake.device.bounce import OpenCLBounce
from ies_bake.device.runner import Runner
from ies_bake.indirect.qmc import point_keys, sobol_2d
from ies_bake.settings import check_rays


@pytest.fixture(scope="module")
def runner():
    return Runner("auto")


def _points(rng, n):
    pos = rng.uniform(-3, 3, (n, 3)).astype(np.float32)
    g = rng.normal(size=(n, 3))
    g[:3] = [[0, 0, 1], [0, 0, -1], [1, 0, 0]]          # the frame's pole cases
    geo = (g / np.linalg.norm(g, axis=1)[:, None]).astype(np.float32)
    return pos, geo


def _scene_tables(rng, F=40, maps=((8, 6), (5, 9))):
    v0 = rng.uniform(-1, 1, (F, 3))
    e1, e2 = rng.uniform(-1, 1, (F, 3)), rng.uniform(-1, 1, (F, 3))
    uv = rng.uniform(0, 1, (F, 3, 2))
    tri = np.zeros((F, 16), np.float32)
    tri[:, 0:3], tri[:, 4:7], tri[:, 8:11] = v0, e1, e2
    tri[:, 3], tri[:, 7] = uv[:, 0, 0], uv[:, 0, 1]
    tri[:, 11:13], tri[:, 13:15] = uv[:, 1], uv[:, 2]
    tri_map = (np.arange(F) % len(maps)).astype(np.int32)
    info, off = [], 0
    for W, H in maps:
        info.append((off, W, H, 0))
        off += W * H
    atlas = rng.uniform(0, 10, (off, 4)).astype(np.float32)
    return tri, tri_map, np.array(info, np.int32), atlas


def test_sobol_net_is_stratified():
    # the first 2^m points put exactly one point in every elementary box of area 2^-m
    m = 8
    s = sobol_2d(1 << m).astype(np.float64) / 2**32
    for a in range(m + 1):
        cell = (np.floor(s[:, 0] * 2**a) * 2**(m - a) + np.floor(s[:, 1] * 2**(m - a))).astype(int)
        assert np.unique(cell).size == 1 << m


def test_check_rays_refuses_bad_counts():
    assert check_rays(256) == 8
    for bad in (8, 100, 8192):
        with pytest.raises(ValueError):
            check_rays(bad)


def test_gather_rays_match_twin_and_are_cosine_distributed(runner):
    rng = np.random.default_rng(1)
    lk = 6
    pos, geo = _points(rng, 300)
    key = point_keys(3, np.arange(300))
    sob = sobol_2d(1 << (lk - 1))
    shift = np.array([0.5, -1.0, 2.0])
    cl = OpenCLBounce(runner, sob, lk)
    got = {}

    def trace(org, dirs):
        got["o"], got["d"] = np.array(org), np.array(dirs)
        return np.full(org.shape[0], -1, np.int32)

    cl.set_scene(*_scene_tables(rng)[:3])
    cl.set_atlas(np.zeros((4, 4), np.float32))
    out = cl.gather(pos, geo, key, 2, 1e-3, shift, trace)
    o, d = twin.gather_rays(pos, geo, key, sob, lk, 2, 1e-3, shift)
    np.testing.assert_allclose(got["o"], o, atol=1e-6)
    np.testing.assert_allclose(got["d"], d, atol=2e-6)
    assert not out[:, :4].any()                               # every ray missed
    # origins: the point plus eps along the normal, minus the shift (independent of the twin)
    np.testing.assert_allclose(o[::1 << lk], pos + 1e-3 * geo - shift, atol=1e-6)
    # directions: unit, above the surface, and cos(theta) = sqrt(1 - u1) has E[cos] = 2/3 and
    # E[cos^2] = 1/2 for a cosine-weighted hemisphere
    c = np.einsum("ij,ij->i", d, np.repeat(geo, 1 << lk, axis=0)).reshape(300, -1)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    assert c.min() > 0
    assert abs(c.mean() - 2 / 3) < 3e-3 and abs((c**2).mean() - 0.5) < 3e-3
    # the two halves of one point are scrambled differently, and so are two bounces
    assert not np.allclose(d[:32], d[32:64])
    o2, d2 = twin.gather_rays(pos, geo, key, sob, lk, 3, 1e-3, shift)
    assert not np.allclose(d, d2)


def test_gather_hits_match_twin_and_closed_form(runner):
    rng = np.random.default_rng(2)
    tri, tri_map, maps, atlas = _scene_tables(rng)
    F, n = tri.shape[0], 4000
    f = rng.integers(-1, F, n).astype(np.int32)
    # rays aimed at a known barycentric point of their triangle, from either side
    b = rng.uniform(0, 1, (n, 2))
    b[b.sum(1) > 1] = 1 - b[b.sum(1) > 1]
    ff = np.maximum(f, 0)
    target = tri[ff, 0:3] + b[:, :1] * tri[ff, 4:7] + b[:, 1:] * tri[ff, 8:11]
    org = (target + rng.normal(size=(n, 3))).astype(np.float32)
    d = target - org
    d = (d / np.linalg.norm(d, axis=1)[:, None]).astype(np.float32)
    ref = twin.gather_hits(f, org, d, tri, tri_map, maps, atlas)
    # closed form: bilinear lookup at the UV of the barycentric point, front faces only
    nrm = np.cross(tri[ff, 4:7], tri[ff, 8:11])
    front = np.einsum("ij,ij->i", d, nrm) < 0
    uv0, uv1, uv2 = tri[ff][:, [3, 7]], tri[ff, 11:13], tri[ff, 13:15]
    uv = uv0 + b[:, :1] * (uv1 - uv0) + b[:, 1:] * (uv2 - uv0)
    m = tri_map[ff]
    off, W, H = maps[m, 0], maps[m, 1], maps[m, 2]
    x = np.clip(uv[:, 0] * W - 0.5, 0, W - 1)
    y = np.clip(uv[:, 1] * H - 0.5, 0, H - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    exp = ((1 - fx) * (1 - fy) * atlas[off + y0 * W + x0, :3] + fx * (1 - fy) * atlas[off + y0 * W + x1, :3]
           + (1 - fx) * fy * atlas[off + y1 * W + x0, :3] + fx * fy * atlas[off + y1 * W + x1, :3])
    exp[~front | (f < 0)] = 0
    well = np.abs(np.einsum("ij,ij->i", d, nrm / np.linalg.norm(nrm, axis=1)[:, None])) > 0.05
    np.testing.assert_allclose(ref[well, :3], exp[well], rtol=2e-3, atol=2e-3)
    np.testing.assert_array_equal(ref[:, 3], ((~front) & (f >= 0)).astype(np.float32))
    # the kernel, through the OpenCL wrapper's hit stage (rays given, trace returns f)
    r = runner
    nr = n
    bo, bd = r.to_device(np.ascontiguousarray(org.T)), r.to_device(np.ascontiguousarray(d.T))
    out = r.empty(16 * nr)
    rec = tri.copy()
    rec[:, 15] = tri_map.view(np.float32)                  # the map index rides in word 15
    r.launch("gather_hits", nr, np.int32(nr), np.int32(0), np.int32(nr), np.int32(1), np.int32(1), r.to_device(f),
             bo, bd, r.to_device(rec), r.to_device(maps), r.to_device(atlas), out)
    got = r.read(out, np.empty((4, nr), np.float32)).T
    # barycentrics agree to float32 rounding (fused multiply-adds in the kernel); a random atlas
    # steps by up to 10 between texels, so lookups agree to 1e-4 of its range
    np.testing.assert_allclose(got[:, :3], ref[:, :3], rtol=0, atol=1e-3)
    np.testing.assert_array_equal(got[:, 3], ref[:, 3])


def test_gather_accumulate_matches_twin_and_halves(runner):
    rng = np.random.default_rng(3)
    lk, n = 5, 700
    hits = rng.uniform(0, 5, (n << lk, 4)).astype(np.float32)
    hits[:, 3] = rng.integers(0, 2, n << lk)
    ref = twin.gather_accumulate(hits, lk)
    h = hits.astype(np.float64).reshape(n, 32, 4)
    np.testing.assert_allclose(ref[:, :3], h[:, :, :3].mean(1), rtol=1e-6)
    np.testing.assert_allclose(ref[:, 4:7], 0.5 * (h[:, :16, :3].mean(1) - h[:, 16:, :3].mean(1)), atol=1e-5)
    np.testing.assert_allclose(ref[:, 3], h[:, :, 3].mean(1), rtol=1e-6)
    r = runner
    out = r.empty(32 * n)
    r.launch("gather_accumulate", n, np.int32(n), np.int32(lk), r.to_device(np.ascontiguousarray(hits.T)), out)
    got = r.read(out, np.empty((n, 8), np.float32))
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)


def test_gather_origins_carry_each_points_own_error_bound(runner):
    # eps = 0: each point moves off its surface by its own bound, pbrt's rule as the shadow rays
    # use it: d = dot(|n|, err), err_c = 2^-23 |p_c| + 2^-18 m, with m bounding the corners of the
    # point's triangle by min(max_c |p_c| + extent, mag_max)
    rng = np.random.default_rng(4)
    lk = 4
    n = 400
    scale = np.repeat([1.0, 30.0, 1000.0, 4e5], n // 4)[:, None]        # metres from the scene centre
    pos = (rng.uniform(-1, 1, (n, 3)) * scale).astype(np.float32)
    _, geo = _points(rng, n)
    key = point_keys(0, np.arange(n))
    tri = np.zeros((1, 16), np.float32)
    tri[0, 0:3], tri[0, 4:7], tri[0, 8:11] = [-5e5, 0, 0], [0.5, 0, 0], [0, 0.25, 0]
    extent, mag_max = twin.scene_magnitudes(tri)
    assert (extent, mag_max) == (0.5, 5e5)            # every point lies within mag_max
    cl = OpenCLBounce(runner, sobol_2d(1 << (lk - 1)), lk)
    try:
        cl.set_scene(tri, np.zeros(1, np.int32), np.zeros((1, 4), np.int32))
        org, _ = cl.rays(0, pos, geo, key, 1, 0.0, np.zeros(3))
        o = np.array(org)[::1 << lk].astype(np.float64)
    finally:
        cl.close()
    o_twin, _ = twin.gather_rays(pos, geo, key, sobol_2d(1 << (lk - 1)), lk, 1, 0.0, np.zeros(3), extent, mag_max)
    p, g = pos.astype(np.float64), geo.astype(np.float64)
    mag = np.minimum(np.abs(p).max(axis=1) + extent, mag_max)
    bound = (np.abs(g) * (2.0 ** -23 * np.abs(p) + 2.0 ** -18 * mag[:, None])).sum(axis=1)
    along = np.einsum("ij,ij->i", o - p, g)
    ulp = np.spacing(np.abs(p).max(axis=1).astype(np.float32)).astype(np.float64)
    assert (along >= bound * (1 - 1e-5)).all()                  # never inside the bound
    assert (along <= bound * (1 + 1e-5) + 4 * ulp).all()        # and no farther than rounding
    np.testing.assert_allclose(o_twin[::1 << lk], o, rtol=1e-6, atol=0, err_msg="kernel and twin")
    # per point: 1000x farther from the centre is ~1000x the offset (not one scene-wide bound)
    ratio = np.median(bound[n // 2:3 * n // 4]) / np.median(bound[:n // 4])
    assert 300 < ratio < 3000


@pytest.mark.parametrize("n_groups, n", [(0, 300), (2, 300), (9, 7000)])   # 7000: two chunks of hits
def test_stacked_lookup_is_each_atlas_on_its_own_bit_for_bit(runner, n_groups, n):
    # one lookup of the total and every group atlas (each hit's record and taps found once)
    # against one lookup per atlas, as the bake ran them before: the same bits; and against the
    # twin (float64 sums) to float32 rounding
    rng = np.random.default_rng(6)
    tri, tri_map, maps, atlas = _scene_tables(rng)
    lk = 4
    pos, geo = _points(rng, n)
    # random hit triangles for the rays of random points: misses, front faces and back faces
    f = rng.integers(-3, tri.shape[0], n << lk).astype(np.int32)
    atlases = [atlas] + [rng.uniform(0, 10, atlas.shape).astype(np.float32) for _ in range(n_groups)]
    rays = {}

    def trace(org, dirs):
        rays["o"], rays["d"] = np.array(org), np.array(dirs)
        return f

    key = point_keys(0, np.arange(n))
    cl = OpenCLBounce(runner, sobol_2d(1 << (lk - 1)), lk)
    try:
        cl.set_scene(tri, tri_map, maps)
        cl.set_atlas(atlas, atlases[1:])
        got = cl.gather(pos, geo, key, 1, 1e-3, np.zeros(3), trace, groups=True)
        total = cl.gather(pos, geo, key, 1, 1e-3, np.zeros(3), trace)
        want = []
        for a in atlases:
            cl.set_atlas(a)
            want.append(cl.gather(pos, geo, key, 1, 1e-3, np.zeros(3), trace))
    finally:
        cl.close()
    want = np.stack(want)
    assert 0 < want[0, :, 3].mean() < 0.5 and (want[0, :, :3] > 0).mean() > 0.5   # both kinds of hit
    assert got.shape == (1 + n_groups, n, 8)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(total, want[0])
    ref = twin.gather_lookup(f, rays["o"], rays["d"], tri, tri_map, maps, atlases, lk)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-3)


def test_stacked_atlases_over_the_largest_buffer_are_refused_cleanly():
    from types import SimpleNamespace

    from ies_bake.errors import BakeError

    class SmallDevice:                 # a runner whose device takes buffers of at most 1 KiB
        device = SimpleNamespace(max_mem_alloc_size=1024)

        def to_device(self, a):
            return np.array(a)

    be = OpenCLBounce(SmallDevice(), sobol_2d(8), 4)
    atlas = np.zeros((16, 4), np.float32)          # 256 bytes an atlas
    be.set_atlas(atlas, [atlas] * 3)               # 4 atlases: exactly 1 KiB, allowed
    with pytest.raises(BakeError, match="light groups"):
        be.set_atlas(atlas, [atlas] * 4)

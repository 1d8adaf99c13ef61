"""The gather's batch pipeline (indirect/pipeline.py) gives the bits of the unpipelined gather,
for every batch size, on the OpenCL device and on the numpy twin; the 8-wide ``gather_rays``
kernel gives the bits of the one-ray-per-work-item formulation it replaced."""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake.device.bounce import OpenCLBounce
from ies_bake.device.bounce_twin import BounceTwin, scene_magnitudes
from ies_bake.device.runner import BUILD_OPTIONS, Runner, kernel_source
from ies_bake.indirect.gather import gather_offset, gather_points_into, triangle_tables
from ies_bake.indirect.maps import gather_points
from ies_bake.indirect.pipeline import batch_spans
from ies_bake.indirect.qmc import point_keys, sobol_2d
from ies_bake.photometry import isotropic_profile
from ies_bake.scene import shapes
from ies_bake.visibility import EmbreeVisibility

from bake_helpers import instance, light, scene, unit_uv_quad

ROOM = (4.0, 3.0, 5.0)


@pytest.fixture(scope="module")
def runner():
    return Runner("auto")


@pytest.fixture(scope="module")
def room():
    """A closed room with a box: every gather ray hits something, front or back faces."""
    X, Y, Z = ROOM
    insts = [instance(unit_uv_quad(f"wall{i}", *q), node=i)
             for i, q in enumerate(shapes.box_quads((0, Y / 2, 0), ROOM, inward=True))]
    insts.append(instance(shapes.box("box", (0.8, 0.4, -0.5), (0.8, 0.8, 0.8), skip=("-y",)), node=9))
    sc = scene(insts, [light(isotropic_profile(100.0), (0.7, 1.9, -0.4))])
    vis = EmbreeVisibility(sc, threads=2)
    yield sc, vis
    vis.close()


def _setup(sc, vis, backend):
    """Points of every instance at 12 x 12, one atlas of random radiosity (any values do)."""
    pos, geo, keys = [], [], []
    for i, inst in enumerate(sc.instances):
        p = gather_points(inst, 12, 12)
        pos.append(p.pos), geo.append(p.geo), keys.append(point_keys(2 * i, p.pix))
    tri, owner = triangle_tables(sc, vis)
    info = np.array([(16 * 16 * i, 16, 16, 0) for i in range(len(sc.instances))], np.int32)
    backend.set_scene(tri, owner, info)
    rng = np.random.default_rng(5)
    backend.set_atlas(rng.uniform(0, 3, (16 * 16 * len(sc.instances), 4)).astype(np.float32))
    return np.concatenate(pos), np.concatenate(geo), np.concatenate(keys)


def _bits(a):
    return np.ascontiguousarray(a).view(np.uint32)


@pytest.mark.parametrize("device", ["opencl", "numpy"])
def test_pipelined_gather_is_the_unpipelined_one_bit_for_bit(room, runner, device):
    sc, vis = room
    lk = 5
    K = 1 << lk
    be = OpenCLBounce(runner, sobol_2d(K // 2), lk) if device == "opencl" else BounceTwin(sobol_2d(K // 2), lk)
    try:
        pos, geo, keys = _setup(sc, vis, be)
        n = pos.shape[0]
        eps = gather_offset(None)
        # the reference: every point in one batch, start to end
        ref = np.empty((n, 8), np.float32)
        gather_points_into(ref, be, pos, geo, keys, 1, eps, vis.closest_shifted, lk, batch_rays=n * K,
                           pipelined=False)
        assert (ref[:, :3] > 0).any() and (ref[:, 3] > 0).any()    # front and back faces were hit
        calls = []

        def trace(org, dirs):
            calls.append(org.shape[0])
            return vis.closest_shifted(org, dirs)

        for batch_points in (1, 7, 64, n - 1, n):
            for pipelined in (False, True):
                calls.clear()
                got = np.full((n, 8), np.nan, np.float32)
                gather_points_into(got, be, pos, geo, keys, 1, eps, trace, lk, batch_rays=batch_points * K,
                                   pipelined=pipelined)
                assert calls == [(b - a) * K for a, b in batch_spans(n, lk, batch_points * K)]
                np.testing.assert_array_equal(_bits(got), _bits(ref), err_msg=f"{batch_points} {pipelined}")
    finally:
        be.close()


def test_batch_spans_cut_between_points():
    spans = batch_spans(10, 4, 3 * 16 + 5)          # 3 points of 16 rays fit a batch
    assert spans == [(0, 3), (3, 6), (6, 9), (9, 10)]
    assert batch_spans(5, 6, 10) == [(a, a + 1) for a in range(5)]    # never less than one point
    assert batch_spans(0, 4) == []


def test_a_failing_trace_is_raised_after_the_tracer_is_done(room, runner):
    sc, vis = room
    lk = 4
    be = OpenCLBounce(runner, sobol_2d(8), lk)
    try:
        pos, geo, keys = _setup(sc, vis, be)
        seen = []

        def trace(org, dirs):
            seen.append(len(seen))
            if len(seen) == 3:
                raise RuntimeError("tracer failed")
            return vis.closest_shifted(org, dirs)

        out = np.empty((pos.shape[0], 8), np.float32)
        with pytest.raises(RuntimeError, match="tracer failed"):
            gather_points_into(out, be, pos, geo, keys, 1, 1e-5, trace, lk, batch_rays=16 * 16)
        assert len(seen) == 3                       # nothing traced after the failure
        # the backend is still usable: its ray slots were handed back in order
        gather_points_into(out, be, pos, geo, keys, 1, 1e-5, vis.closest_shifted, lk, batch_rays=16 * 16)
    finally:
        be.close()


#: The kernel as it was, one ray per work-item with scalar sin and cos: the reference the 8-wide
#: kernel must reproduce bit for bit.
_SCALAR = r"""
kernel void gather_rays_scalar(const int n_rays, const int lk, const uint bounce, const float eps,
                               const float extent, const float mag_max, const float4 shift, global const float *pos, global const float *geo,
                               global const uint *key, global const uint *sobol,
                               global float *org, global float *dir)
{
    int q = get_global_id(0);
    if (q >= n_rays)
        return;
    int n = n_rays >> lk;
    int i = q >> lk;
    int j = q & ((1 << lk) - 1);
    int half_k = 1 << (lk - 1);
    uint h = (uint)(j >> (lk - 1));
    int s = j & (half_k - 1);
    uint seed = ib_mix32(key[i] ^ ib_mix32(2u * bounce + h + 0x9e3779b9U));
    uint sx = seed;
    uint sy = ib_mix32(seed ^ 0x68e31da4U);
    float u1 = (float)((sobol[2 * s] ^ sx) >> 8) * 5.9604644775390625e-8f + 2.98023223876953125e-8f;
    float u2 = (float)((sobol[2 * s + 1] ^ sy) >> 8) * 5.9604644775390625e-8f + 2.98023223876953125e-8f;
    float r = sqrt(u1);
    float phi = 6.283185307179586f * u2;
    float lx = r * cos(phi);
    float ly = r * sin(phi);
    float lz = sqrt(fmax(0.0f, 1.0f - u1));
    float nx = geo[i], ny = geo[n + i], nz = geo[2 * n + i];
    float3 o = ib_gather_origin((float3)(pos[i], pos[n + i], pos[2 * n + i]), (float3)(nx, ny, nz), eps,
                                extent, mag_max);
    org[q] = o.x - shift.x;
    org[n_rays + q] = o.y - shift.y;
    org[2 * n_rays + q] = o.z - shift.z;
    float dx, dy, dz;
    frame_to_world(nx, ny, nz, lx, ly, lz, &dx, &dy, &dz);
    dir[q] = dx;
    dir[n_rays + q] = dy;
    dir[2 * n_rays + q] = dz;
}
"""


@pytest.mark.parametrize("lk,eps", [(4, 0.0), (8, 3e-5), (12, 0.0)])
def test_eight_wide_gather_rays_are_the_scalar_kernel_bit_for_bit(runner, lk, eps):
    if "portable" not in runner.device.platform.name.lower():
        pytest.skip("the bit-for-bit claim is about PoCL's vector sincos (other devices: the twin test)")
    cl = runner.cl
    prog = cl.Program(runner.context, kernel_source() + _SCALAR).build(options=BUILD_OPTIONS)
    scalar = cl.Kernel(prog, "gather_rays_scalar")
    rng = np.random.default_rng(lk)
    n = max(3, (1 << 16) >> lk)
    pos = rng.uniform(-50, 50, (n, 3)).astype(np.float32)
    g = rng.normal(size=(n, 3))
    g[:3] = [[0, 0, 1], [0, 0, -1], [1, 0, 0]]
    geo = (g / np.linalg.norm(g, axis=1)[:, None]).astype(np.float32)
    key = point_keys(1, np.arange(n))
    sob = sobol_2d(1 << (lk - 1))
    be = OpenCLBounce(runner, sob, lk)
    tri = np.zeros((2, 16), np.float32)
    tri[:, 0:3], tri[:, 4:7], tri[:, 8:11] = [[-60, 0, 0], [5, 5, 5]], [[1, 2, 0], [0, 0, 3]], [[0, 1, 1], [2, 0, 0]]
    be.set_scene(tri, np.zeros(2, np.int32), np.zeros((1, 4), np.int32))
    extent, mag_max = scene_magnitudes(tri)
    assert (extent, mag_max) == (3.0, 60.0)
    try:
        org, dirs = be.rays(0, pos, geo, key, 2, eps, np.array([0.25, -1.0, 4.0]))
        got_o, got_d = np.array(org), np.array(dirs)
    finally:
        be.close()
    nr = n << lk
    mf = cl.mem_flags
    bufs = [cl.Buffer(runner.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
            for a in (pos.T, geo.T, key, sob)]
    o_buf, d_buf = (cl.Buffer(runner.context, mf.READ_WRITE, size=12 * nr) for _ in range(2))
    sh = np.array([0.25, -1.0, 4.0, 0.0], np.float32)
    scalar(runner.queue, (-(-nr // 256) * 256,), (256,), np.int32(nr), np.int32(lk), np.uint32(2),
           np.float32(eps), np.float32(extent), np.float32(mag_max), sh, *bufs, o_buf, d_buf).wait()
    ref_o, ref_d = np.empty((3, nr), np.float32), np.empty((3, nr), np.float32)
    cl.enqueue_copy(runner.queue, ref_o, o_buf)
    cl.enqueue_copy(runner.queue, ref_d, d_buf)
    np.testing.assert_array_equal(_bits(got_o), _bits(ref_o.T))
    np.testing.assert_array_equal(_bits(got_d), _bits(ref_d.T))


def test_batches_overlap_only_where_the_kernels_do_not_share_embrees_cores(runner):
    from types import SimpleNamespace

    from ies_bake.indirect.pipeline import overlaps

    cl = runner.cl
    assert not overlaps(BounceTwin(sobol_2d(8), 4))                      # numpy on the same cores
    assert overlaps(OpenCLBounce(runner, sobol_2d(8), 4)) == (not runner.device.type & cl.device_type.CPU)
    gpu = SimpleNamespace(runner=SimpleNamespace(cl=cl, device=SimpleNamespace(type=cl.device_type.GPU)))
    cpu = SimpleNamespace(runner=SimpleNamespace(cl=cl, device=SimpleNamespace(type=cl.device_type.CPU)))
    assert overlaps(gpu) and not overlaps(cpu)

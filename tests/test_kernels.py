"""The OpenCL kernels against their numpy twins (reference.py), on every OpenCL device found.

Tolerances: the kernels run in float32 with rsqrt/mad; the twin in float64. Contribution values agree
to 2e-4 relative to the per-light maximum (a few float32 ulps amplified by the 1/r^2 and bilinear
weights); ray origins/directions to 1e-5 m / 1e-5 (error-bounded origins to two ulps of the origin
and of its offset: the kernel may fuse p + d n); accumulated texels to 1e-5 relative.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ies_bake.photometry import isotropic_profile, make_profile
from ies_bake.device.opencl import OpenCLBackend
from ies_bake.device.pack import pack_lights
from ies_bake.device.numpy_twin import NumpyBackend
from ies_bake.visibility import POSITION_ERROR, TRACER_ERROR

CONTRIB_RTOL = 2e-4


def _devices():
    try:
        import pyopencl as cl

        specs = []
        for pi, plat in enumerate(cl.get_platforms()):
            for di, _ in enumerate(plat.get_devices()):
                specs.append(f"{pi}:{di}")
        return specs or ["auto"]
    except Exception:  # no OpenCL at all: the test below reports it instead of passing quietly
        return ["auto"]


DEVICES = _devices()


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def _random_profile(rng, kind):
    if kind == "iso":
        return isotropic_profile(float(rng.uniform(10, 1000)))
    v = np.linspace(0, 180, 37)
    if kind == "C360":
        h = np.linspace(0, 360, 25)
    elif kind == "C90":
        h = np.linspace(0, 90, 7)
    else:
        h = np.array([0.0])
    cd = rng.uniform(0, 500, size=(h.size, v.size))
    if kind == "C360":
        cd[-1] = cd[0]
    return make_profile(v, h, cd, photometric_type="C")


def _scene(rng, n_lights, k):
    kinds = ["iso", "C360", "C90", "sym"]
    profiles = [_random_profile(rng, kinds[i % 4]) for i in range(4)]
    lights = [SimpleNamespace(position=rng.uniform(-2, 2, 3), world_from_light=_random_rotation(rng),
                              multiplier=float(rng.uniform(0.2, 3)), color=rng.uniform(0, 1, 3),
                              profile=profiles[i % 4]) for i in range(n_lights)]
    grids = {id(p): p.to_grid(64) for p in profiles}
    pack = pack_lights(lights, lambda l: grids[id(l.profile)])
    pos = rng.uniform(-3, 3, (k, 3)).astype(np.float32)
    nrm = rng.normal(size=(k, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1)[:, None]).astype(np.float32)
    geo = rng.normal(size=(k, 3))
    geo = (geo / np.linalg.norm(geo, axis=1)[:, None]).astype(np.float32)
    return pack, pos, nrm, geo


def _backends(pack, device, pos, nrm, geo):
    """(OpenCL backend on ``device``, numpy twin) of ``pack``, both loaded with the same samples."""
    cl_b, np_b = OpenCLBackend(pack, device), NumpyBackend(pack)
    for b in (cl_b, np_b):
        b.load_samples(pos, nrm, geo)
    return cl_b, np_b


@pytest.fixture(scope="module", params=DEVICES)
def device(request):
    return request.param


def test_opencl_device_present():
    import pyopencl as cl

    assert any(p.get_devices() for p in cl.get_platforms()), "no OpenCL device (PoCL should be installed)"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_contribution_matches_numpy_twin(device, seed):
    rng = np.random.default_rng(seed)
    pack, pos, nrm, geo = _scene(rng, 9, 5000)
    cl_b, np_b = _backends(pack, device, pos, nrm, geo)
    got, ref = cl_b.contribution(), np_b.contribution()
    assert got.shape == ref.shape == (9, 5000)
    scale = ref.max(axis=1, keepdims=True)
    assert np.all(np.abs(got - ref) <= CONTRIB_RTOL * scale + 1e-6)
    # back-facing pairs are exactly zero in both (the culling relies on it)
    d = pack.position[:, None, :3] - pos[None]
    back = np.einsum("ljk,jk->lj", d, nrm) < -1e-3
    assert np.all(got[back] == 0) and np.all(ref[back] == 0)
    assert (ref > 0).mean() > 0.2


def test_shadow_rays_match_numpy_twin(device):
    rng = np.random.default_rng(5)
    pack, pos, nrm, geo = _scene(rng, 4, 3000)
    cl_b, np_b = _backends(pack, device, pos, nrm, geo)
    pairs = rng.choice(4 * 3000, size=5000, replace=False).astype(np.int32)
    light, sample = pairs // 3000, pairs % 3000
    x = pack.position[light, :3].astype(np.float64)
    to_light = np.einsum("ij,ij->i", x - pos[sample], geo[sample])
    side = np.where(to_light >= 0, 1.0, -1.0)
    # the fixed shadow bias: origin + (tfar + bias) * dir lands on the light
    bias = 1e-3
    o1, d1, t1 = cl_b.shadow_rays(pairs, bias)
    o2, d2, t2 = np_b.shadow_rays(pairs, bias)
    assert np.allclose(o1, o2, atol=1e-5) and np.allclose(d1, d2, atol=1e-5) and np.allclose(t1, t2, atol=1e-5)
    end = o2.astype(np.float64) + (t2.astype(np.float64) + bias)[:, None] * d2
    assert np.allclose(end, x, atol=1e-4)
    moved = np.einsum("ij,ij->i", (o1 - pos[sample]).astype(np.float64), geo[sample]) * side
    assert np.allclose(moved, bias, rtol=1e-3)                 # bias metres, towards the light's side
    # the error-bounded offset (bias 0), with triangle magnitudes of up to 1e4 m: kernel and twin
    # agree to an ulp of the origin, and the origin clears the sample's error box (float64 check)
    mag = rng.uniform(0, 1e4, 3000).astype(np.float32)
    for b in (cl_b, np_b):
        b.load_samples(pos, nrm, geo, mag)
    o1, d1, t1 = cl_b.shadow_rays(pairs, 0.0)
    o2, d2, t2 = np_b.shadow_rays(pairs, None)
    # -cl-mad-enable may fuse p + d n into one rounding: two ulps of the origin and of the offset
    ulp = np.spacing(np.abs(o2)) + np.spacing(np.abs(o2 - pos[sample]))
    assert np.all(np.abs(o1 - o2) <= 2 * ulp) and np.allclose(d1, d2, atol=1e-5) and np.allclose(t1, t2, atol=1e-5)
    ap = np.abs(pos[sample].astype(np.float64))
    err = POSITION_ERROR * ap + TRACER_ERROR * np.maximum(mag[sample], ap.max(axis=1))[:, None]
    d = np.einsum("ij,ij->i", np.abs(geo[sample].astype(np.float64)), err)
    moved = np.einsum("ij,ij->i", (o1 - pos[sample]).astype(np.float64), geo[sample].astype(np.float64)) * side
    assert np.all(moved >= d * (1 - 1e-5)) and np.all(moved <= 2 * d + 1e-6)
    # tfar ends the light's own error bound short of it (the sum of its per-axis bounds)
    ax = np.abs(pack.position[light, :3].astype(np.float64))
    short = (POSITION_ERROR * ax + TRACER_ERROR * ax.max(axis=1)[:, None]).sum(axis=1)
    end = o1.astype(np.float64) + (t1.astype(np.float64) + short)[:, None] * d1
    assert np.allclose(end, x, atol=1e-4)


def test_accumulate_matches_numpy_twin(device):
    rng = np.random.default_rng(9)
    pack, pos, nrm, geo = _scene(rng, 6, 4000)
    cl_b, np_b = _backends(pack, device, pos, nrm, geo)
    contrib = np_b.contribution()
    counts = rng.integers(1, 9, size=1000)
    start = np.r_[0, np.cumsum(counts)]
    start = start[start <= 4000]
    start = np.r_[start, 4000] if start[-1] != 4000 else start
    valid = rng.random(4000) > 0.2
    got = cl_b.accumulate(start.astype(np.int32), valid, contrib)
    ref = np_b.accumulate(start, valid, contrib)
    assert np.allclose(got, ref, rtol=1e-5, atol=1e-6)
    # independent loop for a few texels
    for t in rng.choice(start.size - 1, 10, replace=False):
        s = np.arange(start[t], start[t + 1])
        s = s[valid[s]]
        expect = (contrib[:, s].T.astype(np.float64) @ pack.rgb[:, :3]).sum(0) / max(len(s), 1)
        assert np.allclose(got[t, :3], expect, rtol=1e-5, atol=1e-6)
        assert got[t, 3] == len(s)


def test_shadow_rays_split_pair_codes_exactly_at_light_boundaries(device):
    """The kernel splits code = light * k + sample without an integer division (float estimate
    plus correction): check every code next to a light boundary at a pair count near 2^24."""
    rng = np.random.default_rng(17)
    L, k = 256, 65521                      # 16.8 M codes, k prime
    lights = [SimpleNamespace(position=np.array([i * 0.01, 3.0, -i * 0.02]), world_from_light=np.eye(3),
                              multiplier=1.0, color=np.ones(3), profile=None) for i in range(L)]
    grid = isotropic_profile(1.0).to_grid(8)
    pack = pack_lights(lights, lambda l: grid)
    pos = rng.uniform(-3, 3, (k, 3)).astype(np.float32)
    geo = np.tile(np.float32([0, 1, 0]), (k, 1))
    b = OpenCLBackend(pack, device)
    b.load_samples(pos, geo, geo)
    edges = np.arange(1, L) * k
    pairs = np.unique(np.concatenate([edges - 1, edges, edges + 1, [0, L * k - 1]])).astype(np.int32)
    o, d, t = b.shadow_rays(pairs, 0.0)
    light, sample = np.divmod(pairs.astype(np.int64), k)
    assert np.allclose(o, pos[sample], rtol=0, atol=1e-5)     # the sample, offset by its error bound
    end = o.astype(np.float64) + t[:, None].astype(np.float64) * d
    assert np.allclose(end, pack.position[light, :3], atol=1e-4)

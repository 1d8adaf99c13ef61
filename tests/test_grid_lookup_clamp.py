"""The profile lookup's cell index is clamped to R - 1 as a float before its int conversion (so that
PoCL vectorises the contribution kernel). Held bit for bit against the same kernel source with the
earlier rule (convert, then clamp the int), on random pairs and on directions that land exactly on
the grid's last node row and column (u or v = 1, where the clamp acts)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from ies_bake.device import runner as runner_mod
from ies_bake.device.opencl import OpenCLBackend
from ies_bake.device.pack import pack_lights
from ies_bake.photometry import make_profile
from test_kernels import _scene

NEW = '''    int i0 = (int)IB_FMIN(fx, (float)(R - 1));
    int j0 = (int)IB_FMIN(fy, (float)(R - 1));
'''
OLD = '''    int i0 = (int)fx;
    int j0 = (int)fy;
    i0 = i0 > R - 1 ? R - 1 : i0;
    j0 = j0 > R - 1 ? R - 1 : j0;
'''


def _old_rule_backend(pack):
    """An OpenCLBackend whose kernels are built from the source with the int clamp."""
    import pyopencl as cl

    source = runner_mod.kernel_source()
    assert source.count(NEW) == 1, "grid_lookup's clamp changed: update this test"
    backend = OpenCLBackend(pack)
    r = backend.runner
    program = cl.Program(r.context, source.replace(NEW, OLD)).build(options=runner_mod.BUILD_OPTIONS)
    r.kernels = {k.function_name: k for k in program.all_kernels()}
    return backend


def _edge_case():
    """One light with an identity frame and a profile varying in both angles, samples at
    light-frame directions (+-1, 0, 0), (0, +-1, 0) (the octahedral map's u or v = +-1) and
    diagonals of the lower hemisphere, every normal facing the light."""
    v = np.linspace(0, 180, 19)
    h = np.linspace(0, 360, 13)
    cd = 100.0 + np.add.outer(np.cos(np.radians(h)) * 30.0, v)
    cd[-1] = cd[0]
    profile = make_profile(v, h, cd)
    light = SimpleNamespace(position=np.zeros(3), world_from_light=np.eye(3), multiplier=1.0,
                            color=np.ones(3), profile=profile)
    pack = pack_lights([light], lambda l: l.profile.to_grid(16))
    d = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [1, 1, 0], [1, -1, 0], [-1, 1, 0],
                  [1, 0, -1], [0, 1, -1], [0.5, 0.5, -1], [0, 0, -1], [1, 0, 1e-7], [0, 1, 1e-7]], np.float64)
    pos = (2.0 * d / np.linalg.norm(d, axis=1)[:, None]).astype(np.float32)
    nrm = (-pos / np.linalg.norm(pos, axis=1)[:, None]).astype(np.float32)
    return pack, pos, nrm


def test_float_clamp_gives_the_int_clamps_contributions_bit_for_bit():
    rng = np.random.default_rng(5)
    pack, pos, nrm, geo = _scene(rng, 6, 4000)
    edge_pack, edge_pos, edge_nrm = _edge_case()
    for pk, p, n in ((pack, pos, nrm), (edge_pack, edge_pos, edge_nrm)):
        new, old = OpenCLBackend(pk), _old_rule_backend(pk)
        try:
            for b in (new, old):
                b.load_samples(p, n, n)
            got, ref = np.array(new.contribution()), np.array(old.contribution())
            assert (ref > 0).sum() >= min(ref.size // 4, 10)
            assert np.array_equal(got.view(np.uint32), ref.view(np.uint32))
        finally:
            new.close()
            old.close()

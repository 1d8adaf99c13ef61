"""Visibility: Embree conventions, Embree vs brute force, threads, buried-sample detection."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ies_bake.visibility import (POSITION_ERROR, TRACER_ERROR, BruteForceVisibility, EmbreeVisibility,
                                 end_offset, hemisphere_directions, offset_ray_origin, position_error,
                                 scene_triangles, triangle_magnitudes)

BACKENDS = [EmbreeVisibility, BruteForceVisibility]


def make_scene(*meshes):
    """meshes: (positions (n,3), triangles (m,3)) pairs -> a Scene stand-in."""
    insts = [SimpleNamespace(positions=np.asarray(p, np.float32), triangles=np.asarray(t, np.uint32),
                             normals=None, uvs=None, name=f"m{i}") for i, (p, t) in enumerate(meshes)]

    def bounds():
        allp = np.concatenate([np.asarray(i.positions, np.float64) for i in insts])
        return allp.min(axis=0), allp.max(axis=0)
    return SimpleNamespace(instances=insts, bounds=bounds)


def quad(corner, e1, e2):
    c, e1, e2 = (np.asarray(x, np.float64) for x in (corner, e1, e2))
    return np.array([c, c + e1, c + e1 + e2, c + e2]), np.array([[0, 1, 2], [0, 2, 3]])


def box(lo, hi, inward=False):
    """Closed axis-aligned box, 12 triangles, counter-clockwise seen from outside (or inside)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    # vertex index = 4*ix + 2*iy + iz
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    tri = []
    for a, b, c, d in faces:
        tri += [[a, b, c], [a, c, d]]
    tri = np.array(tri)
    # check orientation: face normals point away from the centre
    ctr = v.mean(axis=0)
    n = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    out = np.einsum("ij,ij->i", n, v[tri[:, 0]] - ctr) > 0
    tri[~out] = tri[~out][:, [0, 2, 1]]
    if inward:
        tri = tri[:, [0, 2, 1]]
    return v, tri


def test_embreex_occluded_convention_is_zero_blocked_minus_one_clear():
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh
    s = rtcs.EmbreeScene()
    TriangleMesh(s, np.array([[[-1, -1, 1], [1, -1, 1], [0, 1, 1]]], np.float32))
    o = np.zeros((2, 3), np.float32)
    d = np.array([[0, 0, 1], [0, 0, -1]], np.float32)
    res = s.run(o, d, dists=np.array([5, 5], np.float32), query="OCCLUDED")
    assert res.dtype == np.int32
    assert res.tolist() == [0, -1]
    # tnear is 0: a ray starting exactly on the surface reports a hit even pointing away
    on = np.array([[0, 0, 1]], np.float32)
    assert s.run(on, np.array([[0, 0, 1]], np.float32), dists=np.array([5], np.float32),
                 query="OCCLUDED").tolist() == [0]


@pytest.mark.parametrize("cls", BACKENDS)
def test_wall_blocks_and_short_ray_is_clear(cls):
    vis = cls(make_scene(quad([-1, -1, 1], [2, 0, 0], [0, 2, 0])))
    o = np.zeros((5, 3), np.float32)
    o[4] = [3, 0, 0]                                               # beside the wall
    d = np.array([[0, 0, 1], [0, 0, 1], [0, 0, -1], [0, 0, 1], [0, 0, 1]], np.float32)
    tfar = np.array([2.0, 0.999, 2.0, 1e30, 2.0], np.float32)
    assert vis.occluded(o, d, tfar).tolist() == [True, False, False, True, False]
    assert vis.rays_traced == 5
    assert vis.closest(o[:3], d[:3]).tolist() in ([0, 0, -1], [1, 1, -1])


def random_scene(rng, n_tri):
    c = rng.uniform(-1, 1, (n_tri, 1, 3))
    v = c + rng.normal(0, 0.35, (n_tri, 3, 3))
    return make_scene((v.reshape(-1, 3), np.arange(3 * n_tri).reshape(-1, 3)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_embree_matches_brute_force_on_random_rays(seed):
    rng = np.random.default_rng(seed)
    scene = random_scene(rng, 80)
    emb, ref = EmbreeVisibility(scene), BruteForceVisibility(scene)
    n = 3000
    o = rng.uniform(-1.5, 1.5, (n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    tfar = rng.uniform(0.05, 3.0, n).astype(np.float32)
    # distance of every hit along each ray (float64 reference), to drop borderline rays
    th = np.concatenate([ref._hits(o[i:i + 500], d[i:i + 500]) for i in range(0, n, 500)])
    near_end = (np.abs(th - tfar[:, None].astype(np.float64)) < 1e-4).any(axis=1)
    a = emb.occluded(o, d, tfar)
    b = ref.occluded(o, d, tfar)
    assert 0.15 < b.mean() < 0.85                               # both outcomes well represented
    assert np.array_equal(a[~near_end], b[~near_end])
    # closest hit: same triangle unless two hits are nearly tied
    srt = np.sort(th, axis=1)
    tie = np.isfinite(srt[:, 1])
    tie[tie] = srt[tie, 1] - srt[tie, 0] < 1e-4
    ca, cb = emb.closest(o, d), ref.closest(o, d)
    assert (cb >= 0).mean() > 0.2
    assert np.array_equal(ca[~tie], cb[~tie])


def test_thread_count_does_not_change_results():
    rng = np.random.default_rng(7)
    scene = random_scene(rng, 200)
    n = 300_000                                                  # several chunks
    o = rng.uniform(-1.5, 1.5, (n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tfar = rng.uniform(0.05, 3.0, n).astype(np.float32)
    one = EmbreeVisibility(scene, threads=1)
    four = EmbreeVisibility(scene, threads=4)
    r1, r4 = one.occluded(o, d, tfar), four.occluded(o, d, tfar)
    assert np.array_equal(r1, r4)
    assert 0.05 < r1.mean() < 0.95
    assert np.array_equal(one.closest(o[:100_000], d[:100_000]), four.closest(o[:100_000], d[:100_000]))
    assert one.rays_traced == four.rays_traced == n + 100_000


def test_offset_ray_origin_clears_the_error_box_on_the_side_the_ray_leaves():
    """pbrt's OffsetRayOrigin, checked in float64: d = dot(|n|, err); the origin lies at least d
    off the surface (whatever the rounding: every coordinate is pushed one ulp further), on the
    side of the direction, and the error bound grows with the coordinates, not a scene size."""
    rng = np.random.default_rng(4)
    n_pts = 4000
    scale = np.repeat([1.0, 1e3, 1e5], n_pts // 3 + 1)[:n_pts, None]
    p = (rng.uniform(-1, 1, (n_pts, 3)) * scale).astype(np.float32)
    mag = (np.abs(p).max(axis=1) * rng.uniform(1, 3, n_pts)).astype(np.float32)
    nrm = rng.normal(size=(n_pts, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    w = rng.normal(size=(n_pts, 3)).astype(np.float32)
    err = position_error(p, mag)
    ap = np.abs(p.astype(np.float64))
    expect = POSITION_ERROR * ap + TRACER_ERROR * np.maximum(mag, ap.max(axis=1))[:, None]
    np.testing.assert_allclose(err, expect, rtol=1e-6)
    o = offset_ray_origin(p, err, nrm, w)
    assert o.dtype == np.float32
    d = np.einsum("ij,ij->i", np.abs(nrm.astype(np.float64)), err.astype(np.float64))
    side = np.where(np.einsum("ij,ij->i", nrm, w) < 0, -1.0, 1.0)
    moved = np.einsum("ij,ij->i", o.astype(np.float64) - p, nrm.astype(np.float64)) * side
    assert np.all(moved >= d * (1 - 1e-6))                   # outside the error box's slab
    assert np.all(moved <= 4 * d + 4 * np.spacing(np.abs(o)).max(axis=1))   # and not much further
    # one ulp further than the rounded sum, coordinate by coordinate (-0 counts as +0)
    plain = p + (d * side).astype(np.float32)[:, None] * nrm
    off = np.sign((d * side)[:, None] * nrm)
    np.testing.assert_array_equal(o, np.where(off > 0, np.nextafter(plain, np.float32(np.inf)),
                                              np.where(off < 0, np.nextafter(plain, np.float32(-np.inf)), plain)))
    # a fixed bias replaces d; no direction means the normal's side
    o2 = offset_ray_origin(p[:2], err[:2], nrm[:2], bias=0.25)
    np.testing.assert_allclose(np.einsum("ij,ij->i", o2 - p[:2], nrm[:2]), 0.25, rtol=1e-4, atol=1e-5)
    # the shadow rays' far end: the light's own bound summed over the axes
    x = np.float32([[1e5, 2.0, -3.0]])
    e = position_error(x, [1e5])
    assert end_offset(x)[0] == np.float32(e.sum())
    assert end_offset(x)[0] == pytest.approx(3 * TRACER_ERROR * 1e5 + POSITION_ERROR * (1e5 + 5), rel=1e-6)
    assert triangle_magnitudes(np.float32([[0, 0, 0], [5, -7, 1], [0, 2, 0], [-9, 0, 0]]),
                               [[0, 1, 2], [0, 2, 3]]).tolist() == [7.0, 9.0]


@pytest.mark.parametrize("base", [0.0, 1e3, 3e4])
def test_error_bounded_origins_never_hit_their_own_triangle(base):
    """Rays leaving random triangles (scene-frame coordinates up to base + 100 m) from random points
    on them, offset by the error bound, in every direction of the outgoing hemisphere: Embree
    never reports the own triangle as the closest hit. The same rays from
    the bare float32 points do hit it, so the offset is what keeps them clear."""
    rng = np.random.default_rng(int(base) + 1)
    m = 300
    corners = base + rng.uniform(-100, 100, (m, 3, 3))
    tris = [(c, np.array([[0, 1, 2]])) for c in corners]
    vis = EmbreeVisibility(make_scene(*tris))
    v = vis.positions[vis.indices]                                   # (m, 3, 3) float32 exactly
    reps = 200
    b = rng.dirichlet(np.ones(3), (m, reps))
    p = np.einsum("trk,tkc->trc", b, v).reshape(-1, 3).astype(np.float32)
    tri = np.repeat(np.arange(m), reps)
    n = np.repeat(vis.face_normals, reps, axis=0)
    w = rng.normal(size=p.shape)
    w *= np.where(np.einsum("ij,ij->i", w, n) < 0, -1.0, 1.0)[:, None]
    w = (w / np.linalg.norm(w, axis=1, keepdims=True)).astype(np.float32)
    mag = triangle_magnitudes(vis.positions, vis.indices)[tri]
    o = offset_ray_origin(p, position_error(p, mag), n.astype(np.float32), w)
    assert not np.any(vis.closest(o, w) == tri)
    assert np.sum(vis.closest(p, w) == tri) > 0.01 * p.shape[0]      # unoffset: self-hits
    vis.close()


def test_rejects_mismatched_lengths():
    vis = EmbreeVisibility(make_scene(quad([0, 0, 1], [1, 0, 0], [0, 1, 0])))
    o = np.zeros((4, 3), np.float32)
    with pytest.raises(ValueError, match="tfar"):
        vis.occluded(o, o + [0, 0, 1], np.ones(3, np.float32))
    with pytest.raises(ValueError, match="directions"):
        vis.occluded(o, np.zeros((3, 3), np.float32), np.ones(4, np.float32))
    with pytest.raises(ValueError):
        vis.inside(o, o, 0)


def test_hemisphere_directions_are_unit_and_cover_the_hemisphere():
    d = hemisphere_directions(64)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert d[:, 2].min() > 0
    assert np.allclose(d.mean(axis=0), [0, 0, 0.5], atol=1e-12)    # equal solid angle: mean z = 1/2
    assert len(hemisphere_directions(7)) == 7 and np.allclose(hemisphere_directions(7)[-1], [0, 0, 1])


@pytest.mark.parametrize("n", [2, 4, 5, 6, 8, 16])
def test_no_plane_through_the_normal_holds_a_strict_majority_of_directions(n):
    d = hemisphere_directions(n)
    for phi in np.linspace(0, np.pi, 721):
        side = d[:, 0] * np.cos(phi) + d[:, 1] * np.sin(phi)
        assert max((side > 0).sum(), (side < 0).sum()) <= n // 2


@pytest.mark.parametrize("n", [4, 6, 8])
@pytest.mark.parametrize("azimuth", np.linspace(0, 2 * np.pi, 13)[:-1])
def test_floor_beside_a_wall_of_any_azimuth_is_not_inside(n, azimuth):
    """Two coincident opposite-facing quads (a zero-thickness two-sided wall) standing on the floor
    through the sample's neighbourhood: whichever copy a ray hits first, at most half the rays can
    meet the wall, so no floor point beside it is buried."""
    c, s_ = np.cos(azimuth), np.sin(azimuth)
    along, base = np.array([c, s_, 0.0]), np.array([-s_, c, 0.0]) * 0.02
    floor = quad([-5, -5, 0], [10, 0, 0], [0, 10, 0])
    w1 = quad(base - 3 * along, 6 * along, [0, 0, 2])
    w2 = quad(base + 3 * along, -6 * along, [0, 0, 2])
    vis = EmbreeVisibility(make_scene(floor, w1, w2))
    p = np.array([[0.0, 0.0, 0.0], [0.3 * s_, -0.3 * c, 0.0]])
    assert not vis.inside(p, np.tile([0.0, 0.0, 1.0], (2, 1)), n).any()


@pytest.mark.parametrize("cls", BACKENDS)
def test_inside_closed_box(cls):
    v, t = box([0, 0, 0], [1, 2, 1])
    vis = cls(make_scene((v, t)))
    rng = np.random.default_rng(5)
    n = 40
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    inner = rng.uniform([0.1, 0.1, 0.1], [0.9, 1.9, 0.9], (n, 3))
    assert vis.inside(inner, nrm, 16).all()
    outer = rng.uniform([1.5, -1, -1], [3, 3, 2], (n, 3))
    assert not vis.inside(outer, nrm, 16).any()
    # samples on the outer faces, normal pointing out: not inside
    tri = scene_triangles(make_scene((v, t)))
    c = tri.mean(axis=1)
    fn = vis.face_normals
    assert not vis.inside(c, fn, 16).any()
    c32, fn32 = c.astype(np.float32), fn.astype(np.float32)
    assert not vis.inside(offset_ray_origin(c32, position_error(c32, np.zeros(len(c))), fn32, bias=1e-3),
                          fn, 16, offset=0.0).any()
    # the same points with the normal pointing into the box are buried
    assert vis.inside(c, -fn, 16).all()
    # a room (faces pointing inward): its interior is not buried
    room = cls(make_scene(box([0, 0, 0], [1, 2, 1], inward=True)))
    assert not room.inside(inner, nrm, 16).any()
    # no back face among the first half of the rays decides "not inside": the rest is never cast
    assert room.rays_traced == n * 8


@pytest.mark.parametrize("cls", BACKENDS)
def test_floor_beside_a_one_sided_wall_showing_its_back_is_not_inside(cls):
    """A wall (one quad) at x = 1 facing +x shows its back to the floor at x < 1. The wall fills at
    most half the floor's hemisphere, so no floor point reaches a back-face majority."""
    floor = quad([-5, -5, 0], [10, 0, 0], [0, 10, 0])
    wall = quad([1, -5, 0], [0, 10, 0], [0, 0, 3])
    vis = cls(make_scene(floor, wall))
    assert np.allclose(vis.face_normals[-1], [1, 0, 0])
    x = np.array([0.99, 0.9, 0.5, -2.0])
    p = np.stack([x, np.zeros(4), np.zeros(4)], 1)
    up = np.tile([0.0, 0.0, 1.0], (4, 1))
    assert not vis.inside(p, up, 16).any()
    # the same floor points in a closed box (every upward ray meets a back face) are inside
    closed = cls(make_scene(floor, box([-3, -3, -0.5], [2, 3, 2])))
    assert closed.inside(p, up, 16).all()


@pytest.mark.parametrize("cls", BACKENDS)
def test_inside_floor_under_a_box(cls):
    floor = quad([-5, -5, 0], [10, 0, 0], [0, 10, 0])
    cube = box([0, 0, 0], [1, 1, 1])
    vis = cls(make_scene(floor, cube))
    p = np.array([[0.5, 0.5, 0.0], [0.05, 0.9, 0.0], [3.0, 3.0, 0.0], [-0.2, 0.5, 0.0]])
    up = np.tile([0.0, 0.0, 1.0], (4, 1))
    assert vis.inside(p, up, 32).tolist() == [True, True, False, False]


def test_inside_empty_scene_and_no_triangles():
    vis = EmbreeVisibility(SimpleNamespace(instances=[], bounds=lambda: (np.zeros(3), np.zeros(3))))
    o = np.zeros((3, 3), np.float32)
    assert not vis.occluded(o, o + [0, 0, 1], np.ones(3, np.float32)).any()
    assert not vis.inside(o, o + [0, 0, 1], 8).any()


@pytest.mark.parametrize("cls", BACKENDS)
def test_occluded_shifted_equals_occluded(cls):
    """The bake's fast path takes the kernels' float32 scene-frame rays in place; same answers."""
    v, t = box([2.0, 1.0, -1.0], [3.0, 2.5, 0.5])
    floor = quad([-5, -5, 0], [10, 0, 0], [0, 10, 0])
    vis = cls(make_scene((v, t), floor))
    rng = np.random.default_rng(11)
    o = rng.uniform([-4, -4, 0.01], [4, 4, 3], (2000, 3)).astype(np.float32)
    target = rng.uniform([-4, -4, -1.0], [4, 4, 3], (2000, 3))   # a quarter end below the floor
    d = target - o
    dist = np.linalg.norm(d, axis=1)
    d = (d / dist[:, None]).astype(np.float32)
    tfar = (dist * 0.999).astype(np.float32)
    ref = vis.occluded(o, d, tfar)
    got = vis.occluded_shifted(o.copy(), d.copy(), tfar.copy())
    assert 0.05 < ref.mean() < 0.95
    assert np.array_equal(got, ref)


def test_occluded_shifted_hands_every_chunk_to_each_once():
    """The per-chunk callback (the bake zeroes occluded pairs in it) sees every ray exactly once,
    with the same answers the call returns, also when the rays span several chunks."""
    from ies_bake.visibility import _CHUNK_RAYS

    floor = quad([-5, -5, 0], [10, 0, 0], [0, 10, 0])
    vis = EmbreeVisibility(make_scene(box([-1, -1, 0.5], [1, 1, 1.5]), floor), threads=2)
    rng = np.random.default_rng(2)
    n = 3 * _CHUNK_RAYS + 17
    world = rng.uniform([-4, -4, 2.0], [4, 4, 3], (n, 3))
    o = world.astype(np.float32)
    d = np.tile(np.float32([0, 0, -1]), (n, 1))
    tfar = (world[:, 2] - 0.1).astype(np.float32)           # stop above the floor
    seen = np.zeros(n, np.int64)
    answers = np.zeros(n, bool)

    def each(s, occluded):
        seen[s] += 1
        answers[s] = occluded

    got = vis.occluded_shifted(o, d, tfar, each=each)
    assert np.all(seen == 1) and np.array_equal(answers, got)
    under_box = (np.abs(world[:, 0]) < 1) & (np.abs(world[:, 1]) < 1)
    assert np.array_equal(got, under_box)        # only the box (x, y in [-1, 1]) is in the way
    vis.close()

"""Ray visibility against every instance's triangles, in the scene frame.

Two backends with one interface (``occluded``, ``closest``, ``inside``, ``rays_traced``):

* :class:`EmbreeVisibility` -- embreex (Embree 4). All instances go into ONE Embree geometry
  (primID = index into the concatenated triangle list), built from the instances' float32
  scene-frame vertices as they are (``Scene.origin`` already keeps large world coordinates out of
  float32: see ``scene.model``), so the Embree triangles are exactly the rasterised ones and ray
  origins written by the kernels need no conversion. embreex's ``run`` is a serial loop that
  releases the GIL, so rays are split into chunks traced by a thread pool (every core by
  default). Results never depend on the thread count or chunking: every ray is independent.
* :class:`BruteForceVisibility` -- Moller-Trumbore in float64 numpy against every triangle,
  chunked; for tests and tiny scenes.

Ray origins (checked by tests): embreex's ``OCCLUDED`` query returns 0 for a blocked ray and -1 for
a clear one, and its near distance is fixed at 0, so every ray starts off its own surface by that
sample's own floating-point error bound (pbrt-v4's ``OffsetRayOrigin``), never by a scene-wide
epsilon: :func:`position_error` bounds the error of a float32 sample position and of Embree's
float32 hit test near it, :func:`offset_ray_origin` moves the origin past that bound along the
geometric normal on the side the ray leaves and rounds it away from the surface. A shadow ray's
tfar is shortened by the light's own bound (:func:`end_offset`) so that a light flush on a surface
is not shadowed by it. The kernels ``shadow_rays`` / ``inside_rays`` (``kernels/irradiance.cl``,
``offset_ray_origin`` there) apply the same rule. There is no back-face culling.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
import os

import numpy as np

from .scene.geometry import face_normals



# Rays per embreex call: large enough to amortise the ~1 us call overhead (>= 1k rays reach full
# speed), small enough that the per-chunk float32 copies stay a few MB.
_CHUNK_RAYS = 1 << 16
# Chunks per worker thread in one traced call (see _chunk).
_SPLITS = 4
# Ray-triangle pairs per brute-force block (float64 temporaries of ~(pairs x 3 x 8) bytes each).
_BRUTE_PAIRS = 1 << 18
# Rays per inside() block (origins x n_rays), bounds the direction array.
_INSIDE_RAYS = 1 << 20


def _chunk(n: int, threads: int) -> int:
    """Rays per traced chunk for a call of n rays: _SPLITS chunks per thread (at least
    _CHUNK_RAYS rays each). One chunk per thread left a core idle at the end of every call while
    the other finished its slower half (4 % of the trace time over a bake's calls); 4 per thread
    balance it, and the hand-offs cost less than that."""
    return max(_CHUNK_RAYS, -(-n // (threads * _SPLITS)))


#: Relative bound on each coordinate's error in a float32 sample position: the rasteriser
#: interpolates in float64 (error ~1e-16 relative) and rounds to float32 (half an ulp, 2^-24
#: relative); 2^-23 doubles that for margin.
POSITION_ERROR = 2.0 ** -23
#: Embree's float32 hit test against a triangle, relative to the largest coordinate magnitude of
#: the triangle's corners and the ray origin (scene frame). Moller-Trumbore (Embree's default)
#: decides a hit on the sign of T = Ng . (v0 - o): the rounding of v0 - o, of the stored edges
#: and Ng, and of the dot product put the computed plane within ~8 ulps of |v0 - o| <= 2 sqrt(3)
#: max|coordinate| of the origin, i.e. ~28 * 2^-24 of the magnitude; 2^-18 (64 ulps) leaves a
#: factor two (slivers, whose Ng is less exact, take the rest).
TRACER_ERROR = 2.0 ** -18


def triangle_magnitudes(positions, triangles) -> np.ndarray:
    """Largest coordinate magnitude of each triangle's corners, (m,) float32 metres, scene frame.

    positions : (n, 3) scene-frame metres; triangles : (m, 3) int indices into them."""
    p = np.abs(np.asarray(positions, np.float32))
    t = np.asarray(triangles).astype(np.int64).reshape(-1, 3)
    if t.shape[0] == 0:
        return np.zeros(0, np.float32)
    corner = p.max(axis=1)
    return np.maximum(np.maximum(corner[t[:, 0]], corner[t[:, 1]]), corner[t[:, 2]]).astype(np.float32)


def position_error(positions, magnitudes) -> np.ndarray:
    """Per-coordinate error bound of float32 surface points, (n, 3) float32 metres, scene frame:

        err_c = POSITION_ERROR * |p_c| + TRACER_ERROR * max(m, max_c |p_c|)

    positions : (n, 3) float32 scene-frame metres, points on triangles (texel samples);
    magnitudes : (n,) float32 metres, :func:`triangle_magnitudes` of each point's triangle. The
    first term is the point's own rounding (pbrt's pError of an interpolated point), the second
    Embree's error deciding whether a ray from near the point hits that triangle. Evaluated in
    float32 in this order, as the kernels' ``position_error`` does."""
    p = np.abs(np.asarray(positions, np.float32))
    m = np.maximum(np.asarray(magnitudes, np.float32), p.max(axis=1))
    return (np.float32(POSITION_ERROR) * p + (np.float32(TRACER_ERROR) * m)[:, None]).astype(np.float32)


def end_offset(points) -> np.ndarray:
    """How much a shadow ray ending at ``points`` (n, 3) float32 scene-frame metres (the lights)
    is shortened, (n,) float32 metres: the sum of :func:`position_error` of the point taken as
    its own magnitude. The surface a light may sit on is unknown, so the sum (dot(|n|, err) for
    the worst normal direction, rounded up) stands for the offset it would get there."""
    p = np.asarray(points, np.float32)
    e = position_error(p, np.abs(p).max(axis=1))
    return (e[:, 0] + e[:, 1] + e[:, 2]).astype(np.float32)


def _next_away(x: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """x (float32) moved one ulp towards the sign of ``direction`` where it is non-zero (pbrt's
    NextFloatUp / NextFloatDown, -0 treated as +0)."""
    x = np.where(x == 0, np.float32(0.0), x).astype(np.float32)
    up = np.nextafter(x, np.float32(np.inf))
    down = np.nextafter(x, np.float32(-np.inf))
    return np.where(direction > 0, up, np.where(direction < 0, down, x)).astype(np.float32)


def offset_distance(err, geo_normals) -> np.ndarray:
    """dot(|n_g|, err), (n,) float32 metres: how far the true surface through an error box
    ``err`` (n, 3) can lie from its point along the unit geometric normal ``geo_normals`` (n, 3)."""
    e = np.asarray(err, np.float32)
    n = np.abs(np.asarray(geo_normals, np.float32))
    return (n[:, 0] * e[:, 0] + n[:, 1] * e[:, 1] + n[:, 2] * e[:, 2]).astype(np.float32)


def offset_ray_origin(positions, err, geo_normals, directions=None, bias=None) -> np.ndarray:
    """pbrt-v4's ``OffsetRayOrigin`` in float32: ray origins off their own surface, (n, 3) float32
    metres, scene frame (the twin of the kernels' ``offset_ray_origin``).

    positions : (n, 3) float32 surface points; err : (n, 3) their :func:`position_error`;
    geo_normals : (n, 3) unit geometric normals; directions : (n, 3) or None, where the rays go:
    the offset goes to the side they leave (dot(d, n_g) >= 0 keeps n_g; None: always n_g);
    bias : None for the error-bounded distance d = dot(|n_g|, err) (:func:`offset_distance`), or a
    fixed distance in metres (the user's ``--shadow-bias``). o = p + d n_g (flipped), then each
    coordinate is rounded one ulp further in the offset's direction, so the rounding of the sum can
    never bring the origin back inside the bound."""
    p = np.asarray(positions, np.float32)
    n = np.asarray(geo_normals, np.float32)
    if p.shape != n.shape or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions {p.shape} and geo_normals {n.shape} must both be (n, 3)")
    d = offset_distance(err, n) if bias is None else np.full(p.shape[0], bias, np.float32)
    if directions is not None:
        w = np.asarray(directions, np.float32)
        if w.shape != p.shape:
            raise ValueError(f"directions {w.shape} must match positions {p.shape}")
        d = np.where((n[:, 0] * w[:, 0] + n[:, 1] * w[:, 1] + n[:, 2] * w[:, 2]) < 0, -d, d).astype(np.float32)
    off = d[:, None] * n
    return _next_away((p + off).astype(np.float32), off)


def hemisphere_directions(n_rays: int) -> np.ndarray:
    """Fixed set of ``n_rays`` unit directions over the +Z hemisphere, (n_rays, 3) float64, equal
    solid angle each, in azimuthally opposite pairs: ray 2i + 1 is ray 2i turned by 180 degrees
    about +Z (pair i at z = 1 - (i + 1/2) / pairs, azimuths by the golden angle); an odd count adds
    the pole last. So every plane through +Z leaves at most half the rays on one side: a one-sided
    wall standing on the surface can never collect a strict majority of back-face hits, whatever
    its azimuth (a spherical-Fibonacci set does not promise that). The highest pairs come first,
    so the first ceil(n/2) rays, the inside test's first pass, stay spread around the normal."""
    n_rays = int(n_rays)
    pairs = n_rays // 2
    i = np.arange(pairs, dtype=np.float64)
    z = 1.0 - (i + 0.5) / max(pairs, 1)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * (np.pi * (3.0 - np.sqrt(5.0)))       # golden angle
    a = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    b = a * np.array([-1.0, -1.0, 1.0])
    out = np.stack([a, b], axis=1).reshape(-1, 3)
    if n_rays % 2:
        out = np.concatenate([out, [[0.0, 0.0, 1.0]]])
    return out


def _frames(normals: np.ndarray):
    """Orthonormal tangent frames (t, b) around unit normals (n, 3) (Duff et al. 2017), in the
    normals' dtype."""
    x, y, z = normals[:, 0], normals[:, 1], normals[:, 2]
    s = np.where(z >= 0.0, 1.0, -1.0).astype(normals.dtype)
    a = -1.0 / (s + z)
    b = x * y * a
    t = np.stack([1.0 + s * x * x * a, s * b, -s * x], axis=1)
    bt = np.stack([b, s + y * y * a, -y], axis=1)
    return t, bt


def scene_mesh(scene) -> tuple[np.ndarray, np.ndarray]:
    """Every instance's world mesh concatenated: positions (V, 3) float64 metres and triangles
    (F, 3) int64 into them (CCW = front), in :func:`scene_triangles` order. Instances without
    triangles contribute nothing."""
    pos, idx, base = [], [], 0
    for inst in scene.instances:
        t = np.asarray(inst.triangles).astype(np.int64)
        if t.size:
            p = np.asarray(inst.positions, np.float64)
            pos.append(p)
            idx.append(t.reshape(-1, 3) + base)
            base += p.shape[0]
    if not pos:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(pos), np.concatenate(idx)


def scene_triangles(scene) -> np.ndarray:
    """Every instance's world triangles concatenated, (F, 3, 3) float64 metres (CCW = front)."""
    tris = []
    for inst in scene.instances:
        pos = np.asarray(inst.positions, np.float64)
        idx = np.asarray(inst.triangles).astype(np.int64)
        if idx.size:
            tris.append(pos[idx])
    return np.concatenate(tris) if tris else np.zeros((0, 3, 3))


def _check_rays(origins, directions, tfar=None):
    o = np.asarray(origins)
    d = np.asarray(directions)
    if o.ndim != 2 or o.shape[1] != 3:
        raise ValueError(f"origins must be (n, 3), got {o.shape}")
    if d.shape != o.shape:
        raise ValueError(f"directions {d.shape} must match origins {o.shape}")
    if tfar is None:
        return o, d, None
    t = np.asarray(tfar)
    if t.shape != (o.shape[0],):   # embreex reads past a short dists array without a word
        raise ValueError(f"tfar must be ({o.shape[0]},), got {t.shape}")
    return o, d, t


def majority_inside(n: int, n_rays: int, back_hits, skip=None) -> np.ndarray:
    """The inside rule of :meth:`_Visibility.inside` in two passes, (n,) bool: inside iff more than
    ``n_rays / 2`` of a sample's rays hit a back face. ``back_hits(idx, j0, j1)`` returns the
    back-face hit counts (len(idx),) of rays j0 .. j1 - 1 of the direction set for samples ``idx``
    (int64). The first ceil(n_rays / 2) rays are cast for every sample; a sample with no back-face
    hit among them cannot reach the majority, so only the others cast the rest. Exactly equivalent
    to casting every ray, and most samples stop after the first pass. ``skip`` : optional (n,)
    bool, samples proven to get no back-face hit in the first pass (ies_bake.culling.inside_skip):
    they cast nothing and are outside, as casting would decide."""
    first = (n_rays + 1) // 2
    all_idx = np.arange(n)
    backs = np.zeros(n, np.int64)
    cast = all_idx if skip is None else all_idx[~np.asarray(skip, bool)]
    if cast.size:
        backs[cast] = np.asarray(back_hits(cast, 0, first), np.int64)
    more = all_idx[backs > 0]
    if first < n_rays and more.size:
        backs[more] += np.asarray(back_hits(more, first, n_rays), np.int64)
    return 2 * backs > n_rays


class _Visibility:
    """Shared logic; subclasses provide ``_occluded_block`` and ``_closest_block``."""

    def __init__(self, scene, threads: int | None):
        # From the indexed mesh, not the (F, 3, 3) soup: a third of the memory traffic, and this
        # setup runs while the bake is waiting for it.
        self.positions, self.indices = scene_mesh(scene)        # (V, 3) float64, (F, 3) int64
        self.n_triangles = int(self.indices.shape[0])
        self._triangles = None
        p = self.positions
        # (F, 3) unit, the rasteriser's rule exactly (scene.geometry), so both agree bit for bit
        self.face_normals = face_normals(p, self.indices)
        self._face_normals32 = self.face_normals.astype(np.float32)
        # largest scene-frame coordinate magnitude: the error bound of points whose triangle is unknown
        # (a mask, not np.unique: unique sorts, and imports numpy.ma)
        used = np.zeros(p.shape[0], bool)
        used[self.indices.reshape(-1)] = True
        self.magnitude = float(np.abs(p[used]).max()) if self.n_triangles else 0.0
        if threads is None:
            threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        self.threads = max(1, int(threads or 1))
        self.rays_traced = 0
        self._pool = None

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 scene-frame triangles (the :func:`scene_triangles` soup), built on first use."""
        if self._triangles is None:
            self._triangles = self.positions[self.indices]
        return self._triangles

    # -- public interface ---------------------------------------------------------------------
    def occluded(self, origins, directions, tfar) -> np.ndarray:
        """Shadow rays. origins (n, 3) metres, scene frame (already offset off their surface),
        directions (n, 3) unit, tfar (n,) metres. Returns (n,) bool, True where any triangle is
        hit at 0 <= t <= tfar."""
        return self._occlusion(origins, directions, tfar, self._occluded_block)

    def occluded_shifted(self, origins, directions, tfar, *, each=None) -> np.ndarray:
        """:meth:`occluded` for float32 scene-frame rays as the shadow-ray kernel writes them: the
        bake's fast path, with no per-ray conversion, and the arrays may be used as scratch by the
        tracer. ``each(s, occluded)``, if given, runs on the worker thread right after the chunk
        ``s`` (a slice of the rays) is traced, with that chunk's (m,) bool answers: the bake zeroes
        the occluded pairs there, in parallel. (The name is older than the scene frame: these
        origins were once shifted to a tracer-side centre, which the scene origin replaced.)"""
        return self._occlusion(origins, directions, tfar, self._occluded_shifted_block, each)

    def _occlusion(self, origins, directions, tfar, block, each=None) -> np.ndarray:
        o, d, t = _check_rays(origins, directions, tfar)
        n = o.shape[0]
        self.rays_traced += n
        out = np.zeros(n, dtype=bool)
        if n == 0 or self.n_triangles == 0:
            return out

        def work(s):
            block(o[s], d[s], t[s], out, s)
            if each is not None:
                each(s, out[s])

        self.parallel(work, n, _chunk(n, self.threads))
        return out

    def _occluded_shifted_block(self, o, d, t, out, s):
        self._occluded_block(o, d, t, out, s)

    def _closest_shifted(self, o, d) -> np.ndarray:
        """Closest-hit triangle per ray for float32 scene-frame rays; (n,) int64."""
        out = np.full(o.shape[0], -1, np.int64)
        self._closest_block(o, d, out, slice(None))
        return out

    def closest_shifted(self, origins, directions) -> np.ndarray:
        """:meth:`closest` for float32 scene-frame rays as the inside-ray kernel writes them, traced
        in chunks on the worker threads; (n,) int32."""
        return self._closest(origins, directions, shifted=True)

    def closest(self, origins, directions) -> np.ndarray:
        """Closest-hit triangle index (into :attr:`triangles`) per ray, -1 for a miss; (n,) int64."""
        return self._closest(origins, directions, shifted=False)

    def _closest(self, origins, directions, *, shifted: bool) -> np.ndarray:
        o, d, _ = _check_rays(origins, directions)
        n = o.shape[0]
        self.rays_traced += n
        out = np.full(n, -1, dtype=np.int32 if shifted else np.int64)
        if n == 0 or self.n_triangles == 0:
            return out
        if shifted:
            def work(s):
                out[s] = self._closest_shifted(o[s], d[s])
        else:
            def work(s):
                self._closest_block(o[s], d[s], out, s)
        self.parallel(work, n, _chunk(n, self.threads) if shifted else _CHUNK_RAYS)
        return out

    def inside(self, origins, normals, n_rays: int, *, magnitudes=None,
               offset: float | None = None, skip=None) -> np.ndarray:
        """Which samples are buried inside geometry. (n,) bool.

        origins : (n, 3) metres, scene frame, sample positions; normals : (n, 3) unit normals of
        the sample's surface (geometric normals); magnitudes : (n,) metres, the
        :func:`triangle_magnitudes` of each sample's triangle (None: the scene's largest, which is
        conservative). Each origin is moved off its surface along its normal by the inside-test
        offset, :func:`offset_ray_origin` with the sample's :func:`position_error` (``offset``
        metres instead when given, e.g. 0 for origins the caller already offset), and casts the
        fixed :func:`hemisphere_directions` set of ``n_rays`` rays around the normal.
        A ray whose closest hit is a triangle's back face (dot(ray, face normal) > 0) votes
        "inside"; front-face hits and misses vote "outside". Rule: inside iff back-face hits >
        n_rays / 2, a strict majority of all rays. So a texel under a box standing on the floor,
        or inside a wall that pokes through another, is inside (every ray meets a back face),
        while a texel in an open or closed room is not, and neither is a floor texel beside a
        one-sided wall that shows it its back: the direction set puts at most half its rays on
        either side of any plane through the normal, so such a wall never gets a majority.
        This is the back-face test of Unity's "backface tolerance", Bakery and Godot's
        LightmapperRD. Deterministic (no randomness).

        Two passes, exactly equivalent to casting every ray (:func:`majority_inside`; ``skip``
        as there). The
        OpenCL backend builds and scores the same rays in kernels
        (``irradiance.OpenCLBackend.inside``); this is its numpy twin.
        """
        o, nrm, _ = _check_rays(origins, normals)
        n_rays = int(n_rays)
        if n_rays < 1:
            raise ValueError(f"n_rays must be >= 1, got {n_rays}")
        n = o.shape[0]
        result = np.zeros(n, dtype=bool)
        if n == 0 or self.n_triangles == 0:
            return result
        local = hemisphere_directions(n_rays).astype(np.float32)
        nrm64 = np.asarray(nrm, np.float64)
        nrm64 = nrm64 / np.maximum(np.linalg.norm(nrm64, axis=1, keepdims=True), 1e-30)
        p32 = np.asarray(o, np.float32)
        if magnitudes is None:
            magnitudes = np.full(n, self.magnitude, np.float32)
        # per sample once: the origin off its surface, float32 like the rays
        org = offset_ray_origin(p32, position_error(p32, magnitudes), nrm64.astype(np.float32),
                                bias=None if offset is None else float(offset))
        nrm32 = nrm64.astype(np.float32)
        face32 = self._face_normals32

        def back_hits(idx, dirs_local):
            """Back-face hit counts (len(idx),) for the rays ``dirs_local`` (m, 3) around normals.
            Each chunk of samples builds, traces and scores its rays inside one worker thread, so
            the numpy work is spread over the cores along with the tracing (float32 throughout)."""
            m = dirs_local.shape[0]
            counts = np.zeros(idx.shape[0], np.int64)
            block = max(1, min(_INSIDE_RAYS, _CHUNK_RAYS) // m)

            def work(s):
                sel = idx[s]
                nb = nrm32[sel]
                t, bt = _frames(nb)
                # one (b, 3) multiply-add per direction: 5x faster than a (b, m, 3) broadcast
                dirs = np.empty((sel.shape[0], m, 3), np.float32)
                for j, (a, b, c) in enumerate(dirs_local):
                    np.multiply(t, a, out=dirs[:, j])
                    dirs[:, j] += b * bt
                    dirs[:, j] += c * nb
                dirs = dirs.reshape(-1, 3)
                prim = self._closest_shifted(np.repeat(org[sel], m, axis=0), dirs)
                hit = prim >= 0
                # a miss (-1) gathers the last face; the hit mask discards it
                facing = np.einsum("ij,ij->i", dirs, face32[prim])
                counts[s] = (hit & (facing > 0.0)).reshape(-1, m).sum(axis=1)

            self.parallel(work, idx.shape[0], block)
            self.rays_traced += idx.shape[0] * m
            return counts

        result[:] = majority_inside(n, n_rays, lambda idx, j0, j1: back_hits(idx, local[j0:j1]), skip)
        return result

    # -- helpers ------------------------------------------------------------------------------
    def parallel(self, work, n: int, chunk: int = _CHUNK_RAYS) -> None:
        """Call ``work(slice)`` for consecutive slices of at most ``chunk`` of range(n) on the
        worker threads (every core), returning when all are done; worker errors are re-raised.
        For tracing, and for the bake's numpy passes over ray and pair arrays (numpy releases the
        GIL in its inner loops, so they spread over the cores too)."""
        chunks = [slice(i, min(n, i + chunk)) for i in range(0, n, chunk)]
        if self.threads == 1 or len(chunks) == 1:
            for s in chunks:
                work(s)
            return
        if self._pool is None:   # one pool for the object's life: a bake makes hundreds of calls
            self._pool = ThreadPoolExecutor(max_workers=self.threads, thread_name_prefix="ies_bake-trace")
        for f in [self._pool.submit(work, s) for s in chunks]:
            f.result()                                       # re-raise worker errors

    def close(self) -> None:
        """Stop the worker threads (also done when the object is garbage collected)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)


class EmbreeVisibility(_Visibility):
    """Embree-backed visibility for a ``scene`` (uses ``scene.instances[*].positions/triangles``,
    float32 scene frame). threads : worker threads tracing ray chunks (None: every core)."""

    def __init__(self, scene, *, threads: int | None = None):
        super().__init__(scene, threads)
        from embreex import rtcore_scene as rtcs           # optional backend: fail late, loudly
        from embreex.mesh_construction import TriangleMesh
        self._scene = None
        if self.n_triangles:
            self._scene = rtcs.EmbreeScene()
            # Indexed, with each instance's shared vertices: embreex copies vertices one by one,
            # so a (F, 3, 3) triangle soup costs 3x the vertices (0.1 s at 80k triangles). The
            # index order keeps primID = index into scene_triangles, and the float32 vertices are
            # the instances' own scene-frame vertices (float64 holds them exactly).
            TriangleMesh(self._scene, np.ascontiguousarray(self.positions, dtype=np.float32),
                         np.ascontiguousarray(self.indices, dtype=np.int32))
            # Commit (BVH build) happens lazily on the first query; do it now, outside threads.
            z = np.zeros((1, 3), np.float32)
            self._scene.run(z, np.array([[0, 0, 1]], np.float32), dists=np.zeros(1, np.float32),
                            query="OCCLUDED")

    def _origins(self, o):
        return np.ascontiguousarray(o, dtype=np.float32)

    def _occluded_block(self, o, d, t, out, s):
        res = self._scene.run(self._origins(o), np.ascontiguousarray(d, dtype=np.float32),
                              dists=np.array(t, dtype=np.float32, copy=True), query="OCCLUDED")
        out[s] = res == 0                                    # embreex: 0 = occluded, -1 = clear

    def _occluded_shifted_block(self, o, d, t, out, s):
        res = self._scene.run(o, d, dists=t, query="OCCLUDED")
        out[s] = res == 0

    def _closest_block(self, o, d, out, s):
        out[s] = self._closest_shifted(self._origins(o), np.ascontiguousarray(d, dtype=np.float32))

    def _closest_shifted(self, o, d) -> np.ndarray:
        return self._scene.run(o, d, query="INTERSECT")


class BruteForceVisibility(_Visibility):
    """Moller-Trumbore against every triangle, float64 numpy; same interface as Embree's."""

    def __init__(self, scene, *, threads: int | None = None):
        super().__init__(scene, threads if threads is not None else 1)
        tri = self.triangles
        self._v0 = tri[:, 0]
        self._e1 = tri[:, 1] - tri[:, 0]
        self._e2 = tri[:, 2] - tri[:, 0]

    def _hits(self, o, d):
        """(r, F) ray parameter t of each ray-triangle hit, inf where none."""
        o = np.asarray(o, np.float64)[:, None, :]
        d = np.asarray(d, np.float64)[:, None, :]
        p = np.cross(d, self._e2[None])
        det = np.einsum("rfc,fc->rf", p, self._e1)
        ok = np.abs(det) > 1e-300
        inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
        tv = o - self._v0[None]
        u = np.einsum("rfc,rfc->rf", tv, p) * inv
        q = np.cross(tv, self._e1[None])
        v = np.einsum("rfc,rfc->rf", np.broadcast_to(d, q.shape), q) * inv
        t = np.einsum("rfc,fc->rf", q, self._e2) * inv
        hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t >= 0.0)
        return np.where(hit, t, np.inf)

    def _blocks(self, n):
        step = max(1, _BRUTE_PAIRS // max(1, self.n_triangles))
        return range(0, n, step), step

    def _occluded_block(self, o, d, t, out, s):
        rng, step = self._blocks(o.shape[0])
        res = np.zeros(o.shape[0], dtype=bool)
        for i in rng:
            th = self._hits(o[i:i + step], d[i:i + step])
            res[i:i + step] = (th <= np.asarray(t[i:i + step], np.float64)[:, None]).any(axis=1)
        out[s] = res

    def _closest_block(self, o, d, out, s):
        rng, step = self._blocks(o.shape[0])
        res = np.full(o.shape[0], -1, dtype=np.int64)
        for i in rng:
            th = self._hits(o[i:i + step], d[i:i + step])
            best = th.argmin(axis=1)
            res[i:i + step] = np.where(np.isfinite(th[np.arange(th.shape[0]), best]), best, -1)
        out[s] = res

"""Procedural meshes with lightmap UVs (planar quads, boxes, subdivided panels).

Used by the demo, the tests and the benchmarks, so that nothing large is committed. Every mesh gets
``uv1`` laid out by a shelf packer: each quad is its own chart, scaled uniformly (1 UV unit = the
atlas side in metres, so texel density is uniform across a mesh) with a gutter between charts.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class MeshData:
    """positions (n, 3) float32 metres (mesh frame); normals (n, 3) float32 unit; uv0, uv1 (n, 2)
    float32 (glTF convention, v down); indices (m, 3) uint32, counter-clockwise seen from the front."""

    name: str
    positions: np.ndarray
    normals: np.ndarray
    uv0: np.ndarray
    uv1: np.ndarray
    indices: np.ndarray

    @property
    def triangle_count(self) -> int:
        return int(self.indices.shape[0])


def _shelf_pack(sizes: np.ndarray, gutter: float) -> tuple[np.ndarray, float]:
    """Place rectangles (w, h) in metres on shelves inside a square of side ``side`` metres.
    Returns the lower-left offsets (n, 2) and the side; gutter metres between and around charts."""
    area = float(np.sum((sizes[:, 0] + gutter) * (sizes[:, 1] + gutter)))
    side = max(np.sqrt(area) * 1.05, float(sizes.max()) + 2 * gutter)
    order = np.argsort(-sizes[:, 1], kind="stable")
    while True:
        offsets = np.zeros_like(sizes)
        x = y = gutter
        shelf = 0.0
        ok = True
        for i in order:
            w, h = sizes[i]
            if x + w + gutter > side:
                x, y = gutter, y + shelf + gutter
                shelf = 0.0
            if y + h + gutter > side or x + w + gutter > side:
                ok = False
                break
            offsets[i] = (x, y)
            x += w + gutter
            shelf = max(shelf, h)
        if ok:
            return offsets, side
        side *= 1.08


def quads(name: str, quad_list, *, gutter: float = 0.15, subdivisions=None) -> MeshData:
    """A mesh of planar parallelogram quads.

    quad_list : iterable of (origin, edge_u, edge_v) in metres; corners o, o+eu, o+eu+ev, o+ev. The
        front face (normal = normalize(eu x ev)) is the counter-clockwise side.
    gutter : metres between UV charts (at texel density D that is gutter * D texels).
    subdivisions : optional list of (nu, nv) per quad to tessellate it (benchmarks, smooth lighting).
    """
    qs = [tuple(np.asarray(v, np.float64) for v in q) for q in quad_list]
    sizes = np.array([[np.linalg.norm(eu), np.linalg.norm(ev)] for _, eu, ev in qs])
    offsets, side = _shelf_pack(sizes, gutter)
    pos, nrm, uv0, uv1, idx = [], [], [], [], []
    base = 0
    for qi, (o, eu, ev) in enumerate(qs):
        nu, nv = (1, 1) if subdivisions is None else subdivisions[qi]
        a = np.linspace(0.0, 1.0, nu + 1)
        b = np.linspace(0.0, 1.0, nv + 1)
        A, B = np.meshgrid(a, b, indexing="xy")  # (nv+1, nu+1)
        A, B = A.ravel(), B.ravel()
        p = o + A[:, None] * eu + B[:, None] * ev
        n = np.cross(eu, ev)
        n = n / np.linalg.norm(n)
        # UV v runs down the image; chart v grows with edge_v, so flip inside the chart's box
        u1 = (offsets[qi, 0] + A * sizes[qi, 0]) / side
        v1 = (offsets[qi, 1] + (1.0 - B) * sizes[qi, 1]) / side
        pos.append(p)
        nrm.append(np.repeat(n[None], p.shape[0], 0))
        uv0.append(np.stack([A, 1.0 - B], 1))
        uv1.append(np.stack([u1, v1], 1))
        row = nu + 1
        i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="xy")
        v00 = (j * row + i).ravel() + base
        v10, v01, v11 = v00 + 1, v00 + row, v00 + row + 1
        idx.append(np.stack([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)], 1).reshape(-1, 3))
        base += p.shape[0]
    return MeshData(
        name,
        np.concatenate(pos).astype(np.float32),
        np.concatenate(nrm).astype(np.float32),
        np.concatenate(uv0).astype(np.float32),
        np.concatenate(uv1).astype(np.float32),
        np.concatenate(idx).astype(np.uint32),
    )


def box_quads(center, size, *, inward: bool = False, skip=()):
    """The six faces of an axis-aligned box as (origin, edge_u, edge_v) quads, outward facing
    (inward=True flips them, for rooms). ``skip`` names faces to leave out: '+x', '-x', '+y', ..."""
    c = np.asarray(center, np.float64)
    h = np.asarray(size, np.float64) / 2
    X, Y, Z = np.eye(3)
    faces = {
        "+x": (c + [h[0], -h[1], h[2]], -2 * h[2] * Z, 2 * h[1] * Y),
        "-x": (c + [-h[0], -h[1], -h[2]], 2 * h[2] * Z, 2 * h[1] * Y),
        "+y": (c + [-h[0], h[1], h[2]], 2 * h[0] * X, -2 * h[2] * Z),
        "-y": (c + [-h[0], -h[1], -h[2]], 2 * h[0] * X, 2 * h[2] * Z),
        "+z": (c + [-h[0], -h[1], h[2]], 2 * h[0] * X, 2 * h[1] * Y),
        "-z": (c + [h[0], -h[1], -h[2]], -2 * h[0] * X, 2 * h[1] * Y),
    }
    out = []
    for key, (o, eu, ev) in faces.items():
        if key in skip:
            continue
        out.append((o + ev, eu, -ev) if inward else (o, eu, ev))
    return out


def box(name: str, center, size, *, gutter: float = 0.15, skip=()) -> MeshData:
    """A closed (unless ``skip``) axis-aligned box with outward normals."""
    return quads(name, box_quads(center, size, skip=skip), gutter=gutter)


def panel(name: str, origin, edge_u, edge_v, nu: int, nv: int, *, gutter: float = 0.15) -> MeshData:
    """One quad tessellated into nu x nv cells (2 nu nv triangles), one UV chart."""
    return quads(name, [(origin, edge_u, edge_v)], gutter=gutter, subdivisions=[(nu, nv)])

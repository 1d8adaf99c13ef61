"""Build Scenes directly from arrays for bake tests (no glTF round trip needed)."""
from __future__ import annotations

import numpy as np

from ies_bake.scene import Instance, Light, Scene
from ies_bake.scene.shapes import MeshData


def instance(mesh: MeshData, *, name=None, node=0, rotation=None, offset=None) -> Instance:
    """World instance of a mesh, optionally rotated (3x3) then offset (3,)."""
    rot = np.eye(3) if rotation is None else np.asarray(rotation, np.float64)
    off = np.zeros(3) if offset is None else np.asarray(offset, np.float64)
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, off
    pos = (mesh.positions.astype(np.float64) @ rot.T + off).astype(np.float32)
    nrm = (mesh.normals.astype(np.float64) @ rot.T).astype(np.float32)
    return Instance(name or mesh.name, node, 0, m, pos, nrm, mesh.uv1.copy(), mesh.indices.copy())


def unit_uv_quad(name, origin, edge_u, edge_v) -> MeshData:
    """One quad whose lightmap UVs fill [0, 1]^2 exactly: u along edge_u, v along -edge_v
    (UV (0, 0) is the image top-left, at origin + edge_v)."""
    o, eu, ev = (np.asarray(a, np.float64) for a in (origin, edge_u, edge_v))
    p = np.array([o, o + eu, o + eu + ev, o + ev])
    n = np.cross(eu, ev)
    n /= np.linalg.norm(n)
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float64)
    return MeshData(name, p.astype(np.float32), np.repeat(n[None], 4, 0).astype(np.float32),
                    uv.astype(np.float32), uv.astype(np.float32), np.array([[0, 1, 2], [0, 2, 3]], np.uint32))


def texel_centres(origin, edge_u, edge_v, width, height):
    """World positions (H, W, 3) of texel centres of a unit_uv_quad lightmap."""
    o, eu, ev = (np.asarray(a, np.float64) for a in (origin, edge_u, edge_v))
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(height) + 0.5) / height
    U, V = np.meshgrid(u, v, indexing="xy")
    return o + U[..., None] * eu + (1.0 - V)[..., None] * ev


def light(profile, position, world_from_light=None, *, multiplier=1.0, color=(1, 1, 1), name="light", key=0):
    r = np.eye(3) if world_from_light is None else np.asarray(world_from_light, np.float64)
    return Light(name, 0, 0, np.asarray(position, np.float64), r, profile, key, float(multiplier),
                 np.asarray(color, np.float64))


def scene(instances, lights) -> Scene:
    profiles = []
    for l in lights:
        if all(p is not l.profile for p in profiles):
            profiles.append(l.profile)
    return Scene(None, list(instances), list(lights), profiles)


DOWN_FRAME = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
"""world_from_light of a light aimed down (-Y): light X -> world +X, light Y -> world -Z,
light Z -> world +Y. Columns are the light axes in world coordinates."""


def zero_accessor_asset(path, *, n_acc: int, count: int, nodes: int = 1):
    """A tiny glTF whose meshes read zero-filled POSITION accessors (no bufferView) of ``count``
    elements each: a few hundred bytes that decode to ``n_acc x count x 12`` bytes."""
    import json

    doc = {"asset": {"version": "2.0"}, "accessors": [], "meshes": [], "nodes": [], "scenes": [{"nodes": []}]}
    for i in range(n_acc):
        doc["accessors"].append({"componentType": 5126, "count": count, "type": "VEC3"})
        doc["meshes"].append({"primitives": [{"attributes": {"POSITION": i, "TEXCOORD_1": i}}]})
    for k in range(nodes):
        doc["nodes"].append({"mesh": k % n_acc})
        doc["scenes"][0]["nodes"].append(k)
    path.write_text(json.dumps(doc))
    return path

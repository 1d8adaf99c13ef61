"""Procedural benchmark scenes: a furnished room of tessellated panels lit by a grid of IES lights.

Nothing here is committed as data; every scene is rebuilt from a seed in well under a second
(a few seconds at 1M triangles).

Room (Y up, metres): floor y = 0, ceiling y = ROOM[1], x in [-ROOM[0]/2, ROOM[0]/2], z likewise.
Furniture: a grid of tables (top slab + four legs), cabinets along the walls and loose cubes, all
axis-aligned boxes. Every surface goes into ONE instance (one mesh, one lightmap atlas from
``ies_bake.scene.shapes.quads``), so a fixed ``BakeSettings.resolution`` of N gives exactly N x N texels
and the lightmap-size scaling curve measures what it says. Each quad is tessellated into a grid of
cells of roughly equal size so the triangle count hits a requested target (1k .. 1M) without
changing the shape of the scene: the shadows, culling and texel counts stay the same while only
the geometry's density changes.

Lights hang 0.3 m under the ceiling on a regular grid, aimed straight down, each turned about the
vertical by a different angle, cycling through the six demo profiles (``ies_bake/data/profiles``).
"""
from __future__ import annotations

import math

import numpy as np

from ies_bake.scene import shapes
from ies_bake.demo.profiles import profile_dir
from ies_bake.photometry import read_ies
from ies_bake.scene import Instance, Light, Scene

#: Room extent (x, y, z), metres.
ROOM = (8.0, 3.0, 6.0)
#: Light height under the ceiling, metres.
LIGHT_DROP = 0.3
#: world_from_light of a light aimed down (-Y world): light X -> +X, light Y -> -Z, light Z -> +Y.
DOWN_FRAME = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def furniture_boxes(seed: int = 0) -> list[tuple[tuple, tuple, tuple]]:
    """(center, size, skip) per box, metres. Deterministic in ``seed``."""
    rng = np.random.default_rng(seed)
    X, _, Z = ROOM[0] / 2, ROOM[1], ROOM[2] / 2
    boxes = []
    top, leg, height = (1.4, 0.05, 0.8), 0.06, 0.75
    for cx in (-2.4, 0.0, 2.4):
        for cz in (-1.3, 1.3):
            boxes.append(((cx, height - top[1] / 2, cz), top, ()))
            for sx in (-1, 1):
                for sz in (-1, 1):
                    lx, lz = cx + sx * (top[0] / 2 - 0.08), cz + sz * (top[2] / 2 - 0.08)
                    h = height - top[1]
                    boxes.append(((lx, h / 2, lz), (leg, h, leg), ("-y",)))
    for i, x in enumerate(np.linspace(-X + 0.8, X - 0.8, 4)):
        h = 1.2 + 0.5 * (i % 2)
        boxes.append(((float(x), h / 2, -Z + 0.25), (1.0, h, 0.45), ("-y",)))
    for _ in range(6):
        s = float(rng.uniform(0.25, 0.6))
        cx = float(rng.uniform(-X + 0.5, X - 0.5))
        cz = float(rng.choice([-1.0, 1.0]) * rng.uniform(2.2, Z - 0.4))
        boxes.append(((cx, s / 2, cz), (s, s, s), ("-y",)))
    return boxes


def room_quads(seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Every surface as (origin, edge_u, edge_v) quads, metres, world: the room shell facing in,
    then the furniture facing out."""
    X, Y, Z = ROOM
    quads = shapes.box_quads((0.0, Y / 2, 0.0), (X, Y, Z), inward=True)
    for center, size, skip in furniture_boxes(seed):
        quads += shapes.box_quads(center, size, skip=skip)
    return [tuple(np.asarray(v, np.float64) for v in q) for q in quads]


def _cells(quads, h: float) -> list[tuple[int, int]]:
    return [(max(1, round(float(np.linalg.norm(eu)) / h)), max(1, round(float(np.linalg.norm(ev)) / h)))
            for _, eu, ev in quads]


def tessellation(quads, triangles: int) -> list[tuple[int, int]]:
    """(nu, nv) per quad giving about ``triangles`` triangles (2 nu nv each) with cells of
    roughly equal size h metres; never fewer than 2 per quad."""
    area = sum(float(np.linalg.norm(np.cross(eu, ev))) for _, eu, ev in quads)
    h = math.sqrt(2.0 * area / max(triangles, 1))
    best = None
    for _ in range(12):  # the count is a step function of h: a few multiplicative corrections
        cells = _cells(quads, h)
        count = 2 * sum(a * b for a, b in cells)
        if best is None or abs(count - triangles) < abs(best[0] - triangles):
            best = (count, cells)
        if abs(count - triangles) <= 0.02 * triangles:
            break
        h *= math.sqrt(count / triangles)
    return best[1]


def room_mesh(triangles: int = 60_000, seed: int = 0) -> shapes.MeshData:
    """The whole room as one mesh of about ``triangles`` triangles with one lightmap atlas."""
    quads = room_quads(seed)
    return shapes.quads("bench_room", quads, gutter=0.12, subdivisions=tessellation(quads, triangles))


def demo_profiles() -> list:
    """The six demo IES profiles (package data), sorted by file name."""
    return [read_ies(p) for p in sorted(profile_dir().glob("*.ies"))]


def _yaw(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def light_grid(count: int) -> np.ndarray:
    """(count, 3) float64 light positions, metres, world: the first ``count`` cells of a grid
    with cols/rows matching the room's aspect, LIGHT_DROP under the ceiling."""
    X, Y, Z = ROOM
    cols = max(1, math.ceil(math.sqrt(count * X / Z)))
    rows = max(1, math.ceil(count / cols))
    xs = (np.arange(cols) + 0.5) / cols * (X - 0.4) - (X - 0.4) / 2
    zs = (np.arange(rows) + 0.5) / rows * (Z - 0.4) - (Z - 0.4) / 2
    gx, gz = np.meshgrid(xs, zs, indexing="xy")
    pos = np.stack([gx.ravel(), np.full(gx.size, Y - LIGHT_DROP), gz.ravel()], axis=1)
    return pos[:count]


def room_lights(count: int, profiles=None) -> list[Light]:
    """``count`` lights on :func:`light_grid`, aimed down, profile i % len(profiles), each yawed by
    i x 37 degrees so asymmetric profiles point different ways."""
    profiles = profiles if profiles is not None else demo_profiles()
    lights = []
    for i, p in enumerate(light_grid(count)):
        key = i % len(profiles)
        lights.append(Light(f"light_{i}", i + 1, i, p.astype(np.float64),
                            _yaw(math.radians(37.0 * i)) @ DOWN_FRAME, profiles[key], key, 1.0,
                            np.ones(3)))
    return lights


def instance_from_mesh(mesh: shapes.MeshData, node: int = 0) -> Instance:
    """An untransformed world instance of ``mesh`` using its ``uv1`` as lightmap UVs."""
    return Instance(mesh.name, node, node, np.eye(4), mesh.positions, mesh.normals, mesh.uv1,
                    mesh.indices)


def benchmark_scene(triangles: int = 60_000, lights: int = 8, seed: int = 0, profiles=None) -> Scene:
    """The furnished room: one instance of about ``triangles`` triangles, ``lights`` IES lights."""
    profiles = profiles if profiles is not None else demo_profiles()
    inst = instance_from_mesh(room_mesh(triangles, seed))
    return Scene(None, [inst], room_lights(lights, profiles), list(profiles))


def triangle_count(scene: Scene) -> int:
    return int(sum(i.triangles.shape[0] for i in scene.instances))


#: The whole-process benchmark room of issue 14: 8 lights, a 1024^2 atlas, about 2.4k triangles
#: (the request for 2,448 lands on 2,352: the count is a step function of the cell size).
PROCESS_ROOM = {"triangles": 2_448, "lights": 8}


def write_room_gltf(path, triangles: int = PROCESS_ROOM["triangles"], lights: int = PROCESS_ROOM["lights"],
                    seed: int = 0) -> dict:
    """Write :func:`benchmark_scene`'s room as a ``.gltf``/``.glb`` with ``EXT_lights_ies`` lights
    (profiles embedded as bufferViews), so the CLI can bake it as a user would.

    One mesh node (untransformed, TEXCOORD_1 = the atlas) and one node per light: translation =
    the light position (metres), rotation = its ``world_from_light`` as a quaternion (the light
    frame's -Z is photometric nadir). Returns {"triangles", "lights"} as written."""
    from ies_bake.demo.room import frame_quaternion
    from ies_bake.scene.gltf_builder import GltfBuilder

    profiles = demo_profiles()
    mesh = room_mesh(triangles, seed)
    b = GltfBuilder(generator="ies_bake benchmarks")
    roots = [b.add_node(b.add_mesh(mesh.positions, mesh.normals, uv0=mesh.uv0, uv1=mesh.uv1,
                                   indices=mesh.indices, name=mesh.name), name=mesh.name)]
    ids = [b.add_ies_profile(p, embed="bufferView", name=f"profile_{k}") for k, p in enumerate(profiles)]
    for light in room_lights(lights, profiles):
        m = light.world_from_light
        rot = frame_quaternion(m @ [0.0, 0.0, -1.0], m @ [0.0, 1.0, 0.0])
        roots.append(b.add_node(name=light.name, translation=light.position, rotation=rot,
                                light=ids[light.profile_key]))
    b.add_scene(roots, name="bench_room")
    b.write(path)
    return {"triangles": mesh.triangle_count, "lights": lights}

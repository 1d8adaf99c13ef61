"""The built-in demo: a furnished room lit by seven luminaires with six IES profiles, baked.

Room (glTF is Y-up, metres): floor y = 0, ceiling y = 2.8, x in [-3, 3], z in [-2.5, 2.5], an open
doorway in the south wall (z = +2.5, x in [0.8, 1.8], up to 2.1 m). Furniture: a table under the
pendant, three boxes. Every surface is one instance with its own lightmap (TEXCOORD_1 from
``shapes``). The profiles are package data written by ``demo_profiles`` (see its docstring).

    luminaire        profile                      case it exercises
    downlight_1, _2  downlight_round.ies          Type C, rotationally symmetric
    pendant          pendant_bilateral.ies        Type C, bilateral 0-180, H0 along the table
    wallwasher       wallwasher_asymmetric.ies    Type C 0-360 (LM-63-2019), lobe towards the east wall
    sconce           sconce_90_270.ies            LM-63-1995 90-270, on the west wall
    flood            flood_type_b.ies             Type B, aimed up the north wall from the floor
    downlight_door   downlight_quadrant.ies       Type C, quadrant symmetric

Materials (matte: metallic 0, roughness 1; linear ``baseColorFactor``, mean albedo in brackets):
floor warm grey-brown (0.3), walls light grey (0.7), ceiling white-ish (0.8), table and boxes
mid grey (0.5). They do not change the direct bake; the baked glTF keeps them, so a viewer shows
them, and bounced light uses them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..scene import shapes

ROOM_X, ROOM_Y, ROOM_Z = 3.0, 2.8, 2.5
DOOR_X = (0.8, 1.8)
DOOR_TOP = 2.1
TABLE_CENTER = (-0.5, 0.0, 0.0)
TABLE_TOP = (1.6, 0.05, 0.9)   # size, metres
TABLE_HEIGHT = 0.75


def frame_quaternion(aim, h0) -> tuple[float, float, float, float]:
    """Node rotation (x, y, z, w) whose light frame points -Z along ``aim`` (world) with light +Y
    (Type C H0, Type B V90) as close to ``h0`` as orthogonality allows."""
    z = -np.asarray(aim, np.float64)
    z /= np.linalg.norm(z)
    y = np.asarray(h0, np.float64) - np.dot(h0, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    m = np.stack([x, y, z], axis=1)  # world_from_light, columns = light axes
    return _quat_from_matrix(m)


def _quat_from_matrix(m: np.ndarray) -> tuple[float, float, float, float]:
    t = np.trace(m)
    if t > 0:
        s = 0.5 / np.sqrt(t + 1.0)
        q = (0.25 / s, (m[2, 1] - m[1, 2]) * s, (m[0, 2] - m[2, 0]) * s, (m[1, 0] - m[0, 1]) * s)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    w, x, y, z = q
    n = np.sqrt(w * w + x * x + y * y + z * z)
    return (x / n, y / n, z / n, w / n)


DOWN = (0.0, -1.0, 0.0)

#: material name -> linear base colour (RGB); the mean is the albedo the demo documents
MATERIALS = {
    "floor": (0.36, 0.30, 0.24),
    "wall": (0.70, 0.70, 0.70),
    "ceiling": (0.80, 0.80, 0.80),
    "furniture": (0.50, 0.50, 0.50),
}


def material_of(mesh_name: str) -> str:
    """The :data:`MATERIALS` key of a demo mesh."""
    if mesh_name in ("floor", "ceiling"):
        return mesh_name
    return "wall" if mesh_name.startswith("wall_") else "furniture"

#: name -> (profile file, position (m), aim, light +Y direction, multiplier)
LUMINAIRES = {
    "downlight_1": ("downlight_round.ies", (1.5, 2.78, -1.3), DOWN, (0, 0, -1), 1.0),
    "downlight_2": ("downlight_round.ies", (-1.8, 2.78, -1.3), DOWN, (0, 0, -1), 1.0),
    "pendant": ("pendant_bilateral.ies", (-0.5, 1.9, 0.0), DOWN, (1, 0, 0), 1.0),
    "wallwasher": ("wallwasher_asymmetric.ies", (2.05, 2.78, 0.3), DOWN, (0, 0, 1), 1.0),
    "sconce": ("sconce_90_270.ies", (-2.88, 1.9, 1.2), DOWN, (0, 0, 1), 1.0),
    "flood": ("flood_type_b.ies", (2.3, 0.15, -2.05), (-0.15, 1.0, -0.45), (0, 0, -1), 1.0),
    "downlight_door": ("downlight_quadrant.ies", (1.3, 2.78, 1.6), DOWN, (0, 0, -1), 1.0),
}


def room_meshes() -> list[shapes.MeshData]:
    """The room's surfaces and furniture, world-space metres (nodes are untransformed)."""
    X, Y, Z = ROOM_X, ROOM_Y, ROOM_Z
    ex, ey, ez = np.eye(3)
    d0, d1 = DOOR_X
    meshes = [
        shapes.quads("floor", [((-X, 0, Z), 2 * X * ex, -2 * Z * ez)]),
        shapes.quads("ceiling", [((-X, Y, -Z), 2 * X * ex, 2 * Z * ez)]),
        shapes.quads("wall_north", [((-X, 0, -Z), 2 * X * ex, Y * ey)]),
        shapes.quads("wall_east", [((X, 0, -Z), 2 * Z * ez, Y * ey)]),
        shapes.quads("wall_west", [((-X, 0, Z), -2 * Z * ez, Y * ey)]),
        shapes.quads("wall_south", [  # facing -Z, with the doorway cut out
            ((X, 0, Z), -(X - d1) * ex, Y * ey),
            ((d0, 0, Z), -(d0 + X) * ex, Y * ey),
            ((d1, DOOR_TOP, Z), -(d1 - d0) * ex, (Y - DOOR_TOP) * ey),
        ]),
    ]
    cx, _, cz = TABLE_CENTER
    tw, tt, td = TABLE_TOP
    leg = 0.06
    table = shapes.box_quads((cx, TABLE_HEIGHT - tt / 2, cz), (tw, tt, td))
    for sx in (-1, 1):
        for sz in (-1, 1):
            lx, lz = cx + sx * (tw / 2 - 0.08), cz + sz * (td / 2 - 0.08)
            h = TABLE_HEIGHT - tt
            table += shapes.box_quads((lx, h / 2, lz), (leg, h, leg), skip=("-y",))
    meshes.append(shapes.quads("table", table, gutter=0.08))
    meshes.append(shapes.box("box_1", (-2.2, 0.3, -1.6), (0.6, 0.6, 0.6), skip=("-y",)))
    meshes.append(shapes.box("box_2", (2.2, 0.2, 1.2), (0.4, 0.4, 0.8), skip=("-y",)))
    meshes.append(shapes.box("box_3", (-2.2, 0.75, -1.6), (0.3, 0.3, 0.3), skip=("-y",)))
    return meshes


def build_demo_scene(path, *, profiles_dir=None) -> Path:
    """Write the demo scene as .glb (or .gltf) with every profile embedded as a bufferView."""
    from ..scene.gltf_builder import GltfBuilder
    from .profiles import profile_dir

    folder = Path(profiles_dir) if profiles_dir is not None else profile_dir()
    b = GltfBuilder(generator="ies_bake demo")
    roots = []
    material_index = {name: b.add_material((*rgb, 1.0), metallic=0.0, roughness=1.0, name=name)
                      for name, rgb in MATERIALS.items()}
    for m in room_meshes():
        mi = b.add_mesh(m.positions, m.normals, uv0=m.uv0, uv1=m.uv1, indices=m.indices, name=m.name,
                        material=material_index[material_of(m.name)])
        roots.append(b.add_node(mi, name=m.name))
    light_index: dict[str, int] = {}
    for name, (fname, pos, aim, h0, mult) in LUMINAIRES.items():
        if fname not in light_index:
            light_index[fname] = b.add_ies_profile((folder / fname).read_bytes(), embed="bufferView",
                                                   name=fname.removesuffix(".ies"))
        roots.append(b.add_node(name=name, translation=pos, rotation=frame_quaternion(aim, h0),
                                light=light_index[fname], multiplier=mult))
    b.add_scene(roots, name="demo_room")
    path = Path(path)
    b.write(path)
    return path


def run_demo(out_dir, settings=None, *, progress=None) -> dict:
    """Build the demo scene, bake it and write it with every output into ``out_dir`` as one set
    (``demo_room.glb`` and ``profiles/`` beside the lightmaps); returns the report (with
    ``outputs.scene`` the .glb and ``outputs.profiles`` the folder of its profiles).
    progress : a tqdm-like bar (:mod:`ies_bake.progress`) or None."""
    import tempfile

    from ..bake import bake
    from ..outputs.folder import check_target
    from ..outputs.write import LightmapWriter, write_outputs
    from ..settings import BakeSettings
    from .profiles import DEMO_PROFILES, profile_dir

    out = check_target(out_dir)            # before the bake: a bad -o fails at once
    with tempfile.TemporaryDirectory(prefix="ies_bake-demo-") as tmp:
        built = build_demo_scene(Path(tmp) / "demo_room.glb")
        settings = settings or BakeSettings(bounces=3, indirect_rays=128)
        with LightmapWriter(out, settings) as writer:      # finished lightmaps go to disk at once
            result = bake(built, settings, progress=progress, on_lightmap=writer)
            # the scene and its profiles are part of the set (so `ies-bake ies info` can be tried
            # on them); the report names the scene where it ends up
            extra = {"demo_room.glb": built.read_bytes()}
            extra.update({f"profiles/{name}": (profile_dir() / name).read_bytes() for name in DEMO_PROFILES})
            result.scene.path = str(out / "demo_room.glb")
            result.report["scene"] = result.scene.path
            report = write_outputs(result, out, scene_name="demo_room", extra=extra, progress=progress,
                                   streamed=writer)
    if settings.device != "numpy":
        # the demo is the documented first run: keep the built kernels (now launched, so their
        # machine code is in the binary) for every later process, whatever PoCL's cache holds
        from ..device.program_cache import prebuild

        prebuild(settings.device)
    report["outputs"]["profiles"] = str(out / "profiles")
    return report

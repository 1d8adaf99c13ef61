"""Mesh files other than glTF (``.obj .ply .stl .off .dae .3mf``) read with trimesh, lit by a
``lights.json`` file: ``ies-bake bake model.obj --lights lights.json -o OUT``.

Geometry
--------
``trimesh.load(file, force="scene", process=False)`` (vertices neither merged nor reordered):
each node of its scene graph that holds a triangle mesh gives one :class:`Instance`, named after
the node (filesystem-safe and unique, as for glTF) with the graph's transform applied. Mesh files
carry no units: coordinates are metres, in the file's own axes (lights.json uses the same ones;
glTF's +Y up is not imposed). Normals: those stored in the file where it has them; otherwise the
mesh is taken as faceted (every triangle flat, its vertices split), since averaging normals
across a box's 90 degree edges would light its faces wrongly. Lightmap UVs: the file's UV set
(flipped to glTF's convention, v down) where it has one with non-zero area, else generated with
xatlas (:mod:`.uvgen`, cached). There is no baked glTF for these inputs: OUT holds the EXRs,
previews and report.json. ``.dae`` needs pycollada and ``.3mf`` needs lxml and networkx
(``pip install "ies_bake[formats]"``); a clear error says so.

lights.json
-----------
The node form of ``EXT_lights_ies``, one object per light::

    {"lights": [{"name": "down", "position": [0, 2.5, 0], "rotation": [0, 0, 0, 1],
                 "profile": "profiles/down.ies", "multiplier": 1.0, "color": [1, 1, 1]}]}

``position`` (metres, required), ``rotation`` (unit quaternion x, y, z, w; default identity, so
the light aims down -Z like a glTF light node), ``profile`` (an IES file, resolved in the lights
file's folder with the glTF URI rules: no network, nothing outside the folder unless
``allow_external``), ``multiplier`` (>= 0, default 1), ``color`` (linear RGB in [0, 1], default
white), ``name`` (default ``light<i>``). Unknown keys are errors (a typo must not pass silently).
Every error names the lights file, the JSON pointer and the problem.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import BakeError, GltfError, IESParseError
from ..photometry.lm63_read import read_ies
from .gltf_read import resolve_uri_path
from .lights import light_rotation
from .model import Instance, Light, Scene, UniqueNames, safe_name
from .nodes import quaternion_matrix

GLTF_SUFFIXES = (".gltf", ".glb")
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".dae", ".3mf")
#: trimesh's optional packages per format
_FORMAT_NEEDS = {".dae": ("collada",), ".3mf": ("lxml", "networkx")}
#: OBJ: one mesh per ``o`` object (trimesh's default merges objects into one mesh per material);
#: trimesh 5 spells the option ``split_objects``, 4.x ``split_object``, each ignores the other
_LOAD_OPTIONS = {".obj": {"split_objects": True, "split_object": True, "group_material": False}}
_LIGHT_KEYS = {"name", "position", "rotation", "profile", "multiplier", "color"}


def supported_formats() -> str:
    return (f"{', '.join(GLTF_SUFFIXES)} (lights from EXT_lights_ies / KHR_lights_punctual) or "
            f"{', '.join(MESH_SUFFIXES)} with --lights lights.json")


def check_scene_format(path, lights) -> str:
    """``"gltf"`` or ``"mesh"`` for the file name ``path``, or a BakeError in one line that names
    the supported formats (also when a mesh file comes without ``lights`` or glTF with them)."""
    suffix = Path(path).suffix.lower()
    if suffix in GLTF_SUFFIXES:
        if lights is not None:
            raise BakeError(lights, "--lights", f"glTF scenes carry their own lights; --lights is for "
                                                f"{', '.join(MESH_SUFFIXES)} files")
        return "gltf"
    if suffix in MESH_SUFFIXES:
        if lights is None:
            raise BakeError(path, None, f"{suffix} files hold no lights; add --lights lights.json "
                                        "(name, position, rotation, profile, multiplier, color per light)")
        return "mesh"
    shown = f"'{suffix}'" if suffix else "a file without an extension"
    raise BakeError(path, None, f"{shown} is not a supported scene format; supported: {supported_formats()}")


# --------------------------------------------------------------------------------------------
# lights.json


def _number(path, value, ptr, *, minimum=None, maximum=None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise BakeError(path, ptr, f"expected a finite number, found {json.dumps(value)}")
    if minimum is not None and value < minimum:
        raise BakeError(path, ptr, f"must be >= {minimum}, found {value}")
    if maximum is not None and value > maximum:
        raise BakeError(path, ptr, f"must be <= {maximum}, found {value}")
    return float(value)


def _numbers(path, value, ptr, n, **limits) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise BakeError(path, ptr, f"expected an array of {n} numbers, found {json.dumps(value)[:60]}")
    return np.array([_number(path, v, f"{ptr}/{i}", **limits) for i, v in enumerate(value)], np.float64)


def read_lights(path, *, allow_external: bool = False) -> tuple[list[Light], list, list[str]]:
    """(lights, profiles, warnings) of a lights.json file (schema in the module docstring).
    Lights sharing a profile file share one parsed profile (``Light.profile_key``)."""
    from ..guards import read_json_file

    path = Path(path)
    doc = read_json_file(path, "lights file")
    if not isinstance(doc, dict) or not isinstance(doc.get("lights"), list):
        raise BakeError(path, "/lights", 'expected {"lights": [ ... ]} with an array of light objects')
    extra = sorted(set(doc) - {"lights"})
    if extra:
        raise BakeError(path, f"/{extra[0]}", "unknown key; the file holds only 'lights'")
    warnings: list[str] = []
    lights, profiles, keys = [], [], {}
    names = UniqueNames()
    for i, entry in enumerate(doc["lights"]):
        ptr = f"/lights/{i}"
        if not isinstance(entry, dict):
            raise BakeError(path, ptr, "expected a JSON object")
        unknown = sorted(set(entry) - _LIGHT_KEYS)
        if unknown:
            raise BakeError(path, f"{ptr}/{unknown[0]}", f"unknown key; allowed: {', '.join(sorted(_LIGHT_KEYS))}")
        if "position" not in entry:
            raise BakeError(path, ptr + "/position", "required: the light's position in metres")
        if "profile" not in entry:
            raise BakeError(path, ptr + "/profile", "required: the IES file, relative to the lights file")
        position = _numbers(path, entry["position"], ptr + "/position", 3)
        q = _numbers(path, entry.get("rotation", [0, 0, 0, 1]), ptr + "/rotation", 4)
        if np.linalg.norm(q) < 1e-12:
            raise BakeError(path, ptr + "/rotation", "rotation quaternion has zero length")
        rot, _ = light_rotation(quaternion_matrix(q / np.linalg.norm(q)))
        multiplier = _number(path, entry.get("multiplier", 1.0), ptr + "/multiplier", minimum=0.0)
        color = _numbers(path, entry.get("color", [1, 1, 1]), ptr + "/color", 3, minimum=0.0, maximum=1.0)
        raw_name = entry.get("name")
        if raw_name is not None and not isinstance(raw_name, str):
            raise BakeError(path, ptr + "/name", f"expected a string, found {json.dumps(raw_name)}")
        try:
            file = resolve_uri_path(entry["profile"], path=str(path), base_dir=str(path.parent),
                                    allow_external=allow_external, pointer=ptr + "/profile")
        except GltfError as e:
            raise BakeError(path, ptr + "/profile", e.reason) from None
        key = os.path.realpath(file)
        if key not in keys:
            if not os.path.isfile(file):
                raise BakeError(path, ptr + "/profile", f"IES file {entry['profile']!r} not found")
            try:
                profile = read_ies(file)
            except IESParseError as e:      # the IES file's own line, and where it was named
                raise BakeError(path, ptr + "/profile", str(e)) from None
            keys[key] = len(profiles)
            profiles.append(profile)
        k = keys[key]
        lights.append(Light(name=names(safe_name(raw_name, f"light{i}")), node=-1, index=i,
                            position=position, world_from_light=rot, profile=profiles[k], profile_key=k,
                            multiplier=multiplier, color=color))
    return lights, profiles, warnings


# --------------------------------------------------------------------------------------------
# Geometry


def _import_trimesh(path, suffix):
    import importlib.util

    missing = [m for m in _FORMAT_NEEDS.get(suffix, ()) if importlib.util.find_spec(m) is None]
    if missing:
        pkgs = {"collada": "pycollada"}
        raise BakeError(path, None, f"reading {suffix} needs {', '.join(pkgs.get(m, m) for m in missing)}: "
                                    'pip install "ies_bake[formats]"')
    import trimesh

    return trimesh


def _flat(positions, triangles):
    """Split every triangle's vertices: (positions (3m, 3), triangles (m, 3), vertex map (3m,))."""
    vmap = triangles.reshape(-1)
    return positions[vmap], np.arange(vmap.size, dtype=np.uint32).reshape(-1, 3), vmap


def _has_file_normals(mesh) -> bool:
    # trimesh computes vertex_normals on first access when the file had none; only its cache
    # tells the two apart (and computing them would need scipy)
    cache = getattr(mesh, "_cache", None)
    try:
        return cache is not None and "vertex_normals" in cache
    except TypeError:
        return False


def _uv_area(uv, tri) -> float:
    a, b, c = uv[tri[:, 0]], uv[tri[:, 1]], uv[tri[:, 2]]
    e1, e2 = b - a, c - a
    return float(np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum() / 2)


def load_mesh_scene(path, lights_path, *, allow_external: bool = False) -> Scene:
    """A :class:`Scene` from a mesh file read with trimesh and a lights.json (module docstring).
    Raises BakeError (file, place, problem) for unreadable files and bad lights."""
    path = Path(path)
    suffix = path.suffix.lower()
    check_scene_format(path, lights_path)
    lights, profiles, warnings = read_lights(lights_path, allow_external=allow_external)
    if not path.is_file():
        raise BakeError(path, None, "mesh file not found")
    trimesh = _import_trimesh(path, suffix)
    try:
        tscene = trimesh.load(str(path), force="scene", process=False, **_LOAD_OPTIONS.get(suffix, {}))
    except BakeError:
        raise
    except Exception as e:  # trimesh raises many types for malformed files
        raise BakeError(path, None, f"trimesh cannot read it as {suffix}: {type(e).__name__}: {e}") from None
    instances, names = [], UniqueNames()
    for node_index, node in enumerate(tscene.graph.nodes_geometry):
        world, geom_name = tscene.graph[node]
        mesh = tscene.geometry[geom_name]
        if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
            warnings.append(f"{path.name}: node {node!r} has no triangles; nothing to bake")
            continue
        world = np.asarray(world, np.float64)
        pos = np.asarray(mesh.vertices, np.float64)
        tri = np.asarray(mesh.faces, np.int64)
        bad = ~np.isfinite(pos).all(axis=1)
        if bad.any():       # as the glTF reader refuses them: a NaN reached the lightmap sizing
            k = int(np.argmax(bad))
            raise BakeError(path, f"node {node!r}, vertex {k}",
                            f"non-finite position {pos[k].tolist()} ({int(bad.sum())} such vertices)")
        if not np.isfinite(world).all():
            raise BakeError(path, f"node {node!r}", "non-finite transform")
        uv_raw = getattr(mesh.visual, "uv", None)
        if uv_raw is not None and len(uv_raw) == len(pos) and not np.isfinite(np.asarray(uv_raw, np.float64)).all():
            raise BakeError(path, f"node {node!r}", "non-finite texture coordinates")
        uv = getattr(mesh.visual, "uv", None)
        uv = None if uv is None or len(uv) != len(pos) else np.asarray(uv, np.float64)
        if uv is not None and _uv_area(uv, tri) <= 0:
            uv = None
        nrm = np.asarray(mesh.vertex_normals, np.float64) if _has_file_normals(mesh) else None
        if uv is None:                      # chart the welded mesh: split vertices would make one chart each
            from .uvgen import generate_lightmap_uvs     # only for meshes without UVs

            part = generate_lightmap_uvs([(pos.astype(np.float32), tri.astype(np.uint32))])[0]
            vm = part.vmapping.astype(np.int64)
            pos, tri, uvs = pos[vm], part.triangles.astype(np.int64), part.uvs.astype(np.float32)
            nrm = None if nrm is None else nrm[vm]
            warnings.append(f"{path.name}: lightmap UVs generated with xatlas for {node!r}")
        else:
            uvs = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32)   # v up -> glTF v down
        if nrm is None:
            pos, tri, vmap = _flat(pos, tri)
            uvs = uvs[vmap]
        lin = world[:3, :3]
        wpos = pos @ lin.T + world[:3, 3]
        if np.linalg.det(lin) < 0:          # mirrored: keep counter-clockwise the front face
            tri = tri[:, ::-1]
        if nrm is None:                     # faceted: each vertex takes its triangle's normal
            a, b, c = wpos[tri[:, 0]], wpos[tri[:, 1]], wpos[tri[:, 2]]
            fn = np.cross(b - a, c - a)
            wn = np.zeros_like(wpos)
            for k in range(3):
                np.add.at(wn, tri[:, k], fn)
        else:
            wn = nrm @ np.linalg.inv(lin)   # inverse transpose, row vectors
        length = np.linalg.norm(wn, axis=1, keepdims=True)
        wn = np.where(length > 0, wn / np.where(length > 0, length, 1.0), np.array([0.0, 0.0, 1.0]))
        instances.append(Instance(name=names(safe_name(str(node), f"node{node_index}")), node=node_index,
                                  mesh=node_index, world_from_node=world, positions=wpos.astype(np.float32),
                                  normals=wn.astype(np.float32), uvs=uvs, triangles=tri.astype(np.uint32)))
    if not instances:
        raise BakeError(path, None, "no triangle meshes in the file")
    return Scene(path=str(path), instances=instances, lights=lights, profiles=profiles, asset=None,
                 warnings=warnings)

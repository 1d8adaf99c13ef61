"""glTF asset -> :class:`Scene`: the node walk that ties meshes and lights together."""
from __future__ import annotations

import os

import numpy as np

from ..errors import BakeError, GltfError
from ..guards import LoadLimits
from ..photometry.profile import IESProfile
from .gltf_format import UNDERSTOOD_EXTENSIONS
from .gltf_read import GltfAsset, as_object, get_index, get_int, get_number, read_asset
from .lights import check_multiplier, ies_profile, light_color, light_group, light_list, light_rotation, punctual_profile
from .materials import read_materials
from .meshes import Primitive, check_triangle_budget, decode_mesh, mesh_instance, mesh_with_uvs, singular
from .model import Instance, Light, Scene, UniqueNames, recentre, safe_name
from .nodes import scene_nodes

# --------------------------------------------------------------------------------------------
# Scene


def _note_extensions(asset: GltfAsset, warnings: list[str]) -> None:
    doc = asset.json
    for key in ("extensionsRequired", "extensionsUsed"):
        for i, name in enumerate(doc.get(key) or []):
            if key == "extensionsUsed" and name in (doc.get("extensionsRequired") or []):
                continue
            if name in ("KHR_draco_mesh_compression", "EXT_meshopt_compression"):
                warnings.append(f"/{key}/{i}: {name} is used optionally; ies_bake reads the uncompressed fallback")
            elif name not in UNDERSTOOD_EXTENSIONS and not name.startswith(("KHR_materials_", "KHR_texture_",
                                                                           "EXT_texture_", "MSFT_texture_")):
                warnings.append(f"/{key}/{i}: {name} is not understood by ies_bake; geometry and lights are read without it")


def _node_light(path, exts: dict, name: str, nptr: str, lights: list) -> tuple[str, dict, int]:
    """(pointer, extension object, light index) of a node's ``name`` light extension, with the
    index checked against the asset's ``lights`` array of that extension."""
    lptr = nptr + f"/extensions/{name}"
    ext = as_object(path, exts[name], lptr)
    li = get_int(path, ext, "light", lptr)
    if li >= len(lights):
        raise GltfError(path, lptr + "/light",
                        f"light index {li} is out of range: the asset defines {len(lights)} {name} lights")
    return lptr, ext, li


def load_scene(path: str | os.PathLike, *, uv_set: int = 1, generate_uvs: bool = False,
               allow_external: bool = False, limits: LoadLimits | None = None) -> Scene:
    """Load a .gltf/.glb into a :class:`Scene` (rules in the module docstring).

    uv_set : n of the ``TEXCOORD_n`` set holding lightmap UVs. generate_uvs : chart meshes without
    a usable set with xatlas. allow_external : allow URIs outside the asset's folder (the network is
    never used). limits : decoded-bytes, world-triangle and IES-table budgets (defaults of
    :mod:`ies_bake.guards`). Raises GltfError (file, JSON pointer, reason) for malformed or unsafe input.
    """
    if isinstance(uv_set, bool) or not isinstance(uv_set, int) or uv_set < 0:
        raise BakeError(None, "uv_set", f"must be an integer >= 0, found {uv_set!r}")
    asset = read_asset(path, allow_external=allow_external, limits=limits)
    return build_scene(asset, uv_set=uv_set, generate_uvs=generate_uvs)


def build_scene(asset: GltfAsset, *, uv_set: int = 1, generate_uvs: bool = False) -> Scene:
    """The :class:`Scene` of an already parsed asset (see :func:`load_scene`)."""
    asset.uv_set = uv_set
    asset.generated_uvs = {}
    path, doc = asset.path, asset.json
    warnings: list[str] = []
    _note_extensions(asset, warnings)
    visited = scene_nodes(asset)
    check_triangle_budget(asset, visited)      # instances x triangles, before any is built
    ies_lights = light_list(asset, "EXT_lights_ies")
    khr_lights = light_list(asset, "KHR_lights_punctual")

    meshes: dict[int, list[Primitive]] = {}
    profiles: list[IESProfile] = []
    profile_keys: dict[tuple[str, int], int] = {}
    khr_extra: dict[int, tuple] = {}
    instance_names, light_names = UniqueNames(), UniqueNames()
    instances: list[Instance] = []
    lights: list[Light] = []

    for node_index, world in visited:
        nptr = f"/nodes/{node_index}"
        node = doc["nodes"][node_index]
        exts = node.get("extensions") or {}
        if not isinstance(exts, dict):
            raise GltfError(path, nptr + "/extensions", "expected a JSON object")
        if "EXT_mesh_gpu_instancing" in exts:
            raise GltfError(path, nptr + "/extensions/EXT_mesh_gpu_instancing",
                            "GPU instancing is not supported; expand the instances into nodes first")
        raw_name = node.get("name")
        fallback = f"node{node_index}"
        n_lights = len(lights)
        if "mesh" in node:
            m = get_index(path, doc, node, "mesh", nptr, "meshes")
            if "skin" in node:
                warnings.append(f"{nptr}: skinned mesh baked with the node transform in its bind pose (skinning ignored)")
            if m not in meshes:
                meshes[m] = mesh_with_uvs(asset, m, decode_mesh(asset, m, uv_set, warnings), uv_set,
                                           generate_uvs, warnings)
            prims = meshes[m]
            if prims:
                inst = mesh_instance(asset, node_index, world, m, prims, "", warnings)
                if inst is not None:
                    inst.name = instance_names(safe_name(raw_name, fallback))
                    instances.append(inst)
            else:
                warnings.append(f"{nptr}: mesh {m} has no triangles; nothing to bake")
        if "EXT_lights_ies" in exts:
            lptr, ext, li = _node_light(path, exts, "EXT_lights_ies", nptr, ies_lights)
            multiplier = get_number(path, ext, "multiplier", lptr, 1.0, minimum=0.0)
            color = light_color(path, ext, lptr, warnings)
            key = ("ies", li)
            if key not in profile_keys:
                profile_keys[key] = len(profiles)
                profiles.append(ies_profile(asset, li, warnings))
            check_multiplier(path, lptr, multiplier, profiles[profile_keys[key]])
            entry_name = ies_lights[li].get("name") if isinstance(ies_lights[li], dict) else None
            lights += _make_light(world, node_index, li, raw_name or entry_name, fallback, profiles,
                                  profile_keys[key], multiplier, color, light_names, warnings)
        if "KHR_lights_punctual" in exts:
            lptr, ext, li = _node_light(path, exts, "KHR_lights_punctual", nptr, khr_lights)
            key = ("khr", li)
            if li not in khr_extra:
                profile, color, multiplier = punctual_profile(asset, li, warnings)
                khr_extra[li] = (color, multiplier)
                if profile is not None:
                    profile_keys[key] = len(profiles)
                    profiles.append(profile)
            if key in profile_keys:
                color, multiplier = khr_extra[li]
                entry_name = khr_lights[li].get("name") if isinstance(khr_lights[li], dict) else None
                lights += _make_light(world, node_index, -1, raw_name or entry_name, fallback, profiles,
                                      profile_keys[key], multiplier, color, light_names, warnings)
        if len(lights) > n_lights:
            group = light_group(path, node, nptr)
            for light in lights[n_lights:]:
                light.group = group
    origin = recentre(path, instances, lights)
    materials = read_materials(asset, instances, warnings)
    return Scene(path=path, instances=instances, lights=lights, profiles=profiles, asset=asset, warnings=warnings,
                 uv_set=uv_set, materials=materials, origin=origin)


def _make_light(world, node_index, index, raw_name, fallback, profiles, key, multiplier, color, names,
                warnings) -> list[Light]:
    """[the node's Light], or [] with a warning when its world transform is singular: a zero
    scale leaves no aim (the polar decomposition of a zero matrix is any rotation) and, on a
    parent, collapses the position, so such a light is not baked, as such a mesh node is not."""
    a = world[:3, :3]
    if singular(a) or not np.isfinite(world).all():
        warnings.append(f"/nodes/{node_index}: light node has a singular transform (zero scale): its aim is "
                        "undefined; not baked")
        return []
    rot, mirrored = light_rotation(a)
    if mirrored:
        warnings.append(f"/nodes/{node_index}: light node has a mirroring transform; its frame keeps the node's "
                        "-Z (aim) and +Y axes and flips X, so the distribution is not mirrored")
    return [Light(name=names(safe_name(raw_name, fallback)), node=node_index, index=index,
                  position=world[:3, 3].astype(np.float64).copy(), world_from_light=rot, profile=profiles[key],
                  profile_key=key, multiplier=float(multiplier), color=np.asarray(color, np.float64).copy())]

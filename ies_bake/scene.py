"""glTF asset + IES profiles -> a :class:`Scene` of world-space numpy arrays and lights.

Geometry
--------
Nodes of the default ``scene`` (else the first scene, else every root node) are visited depth-first.
Each node with a ``mesh`` gives one :class:`Instance`: all its triangle primitives (mode 4; strips
5 and fans 6 converted with the glTF spec's vertex order, index-degenerate triangles dropped; points
and lines skipped with a warning) concatenated, positions transformed by ``world_from_node``,
normals by its inverse transpose and renormalised, winding reversed where the determinant is
negative so that counter-clockwise stays the front face. Where a primitive has no NORMAL,
area-weighted vertex normals of the world-space triangles are used (also for zero-length normals
in the file). Default morph-target weights (node ``weights``, else mesh ``weights``) are applied to
POSITION and NORMAL. A mesh used by several nodes gives several instances: they share UVs, not
lightmaps. Nodes with a singular transform (a zero scale) are skipped with a warning.

Lightmap UVs
------------
``TEXCOORD_<uv_set>`` (1 by default). A mesh's set is usable when every triangle primitive has it
and its UV area is non-zero. Otherwise, with ``generate_uvs=True`` all primitives of the mesh are
charted into one atlas by xatlas (:mod:`ies_bake.uvgen`, cached by mesh content) and the vertex
split is applied to every attribute; without it a GltfError names the primitive's attributes.

Instance names
--------------
The node's ``name``, else ``node<index>``, made filesystem-safe because the bake writes
``<name>.exr``: Unicode is folded to ASCII (NFKD, accents dropped), every run of characters other
than ``A-Z a-z 0-9 . _ -`` becomes one ``_``, leading dots become ``_``, trailing dots are dropped,
Windows device names (CON, NUL, COM1, ...) get a trailing ``_``, names are cut to 100 characters,
and a result that is empty or only underscores falls back to ``node<index>``. Names are then made unique, ignoring case (for
case-insensitive file systems), in visiting order: the first keeps its name, later ones get
``_1``, ``_2``, ... Light names follow the same rules (node name, else the light's name, else
``node<index>``).

Lights
------
``EXT_lights_ies``: a light sits at its node's world origin; ``world_from_light`` is the rotation
``R = U V^T`` of the polar decomposition (SVD ``U S V^T``) of the node's world 3x3, so scale and
shear never change intensity or aim. A mirroring node (``det < 0``) has no rotation that matches
it; ies_bake then uses ``R diag(-1, 1, 1)``: the light's -Z (aim) and +Y axes follow the mirrored
node and X is flipped to keep the frame right-handed, so an asymmetric distribution is *not*
mirrored. A warning says so. Profiles are parsed once per light index (``Scene.profiles``,
``Light.profile_key``), and only when a node of the scene uses them.

``KHR_lights_punctual`` is read too, as equivalent IES profiles (``Light.index`` = -1): ``point``
is isotropic at ``intensity`` cd; ``spot`` is a rotationally symmetric Type C profile following the
spec's recommended falloff ``I(theta) = intensity * clamp((cos theta - cos outer) * s, 0, 1)^2``
with ``s = 1 / max(0.001, cos inner - cos outer)``, sampled every (outer - inner) / 64 across the
penumbra so the profile's angle-linear interpolation is within ~1e-4 of it. ``color`` is clamped
below at 0; a colour above 1 is folded into ``multiplier`` (``multiplier = max(color)``, ``color /=
max``) so the product is unchanged and ``color`` stays in [0, 1]. ``range`` is ignored with a warning
(ies_bake keeps the physical inverse-square law); ``directional`` lights are skipped with a warning.
"""
from __future__ import annotations

import math
import os
import re
import unicodedata
import urllib.parse
from dataclasses import dataclass, field

import numpy as np

from .errors import BakeError, GltfError, IESParseError
from .gltf import (IES_MIME, UNDERSTOOD_EXTENSIONS, GltfAsset, accessor_info, as_object, buffer_view_bytes,
                   get_index, get_int, get_list, get_number, get_numbers, read_accessor, read_asset, scene_nodes)
from .ies import IESProfile, isotropic_profile, make_profile, read_ies

_MODE_NAMES = {0: "POINTS", 1: "LINES", 2: "LINE_LOOP", 3: "LINE_STRIP", 4: "TRIANGLES",
               5: "TRIANGLE_STRIP", 6: "TRIANGLE_FAN"}
_INDEX_TYPES = (5121, 5123, 5125)
# A world 3x3 whose |det| is below this fraction of the product of its column norms is singular.
_SINGULAR_RTOL = 1e-12
#: Penumbra samples of a KHR spot profile (interpolation error ~ 1 / (4 N^2) of the intensity).
SPOT_PENUMBRA_SAMPLES = 64
_UV_RANGE_TOL = 1e-6


@dataclass
class Instance:
    """One node's mesh in world space (one lightmap).

    name : str, unique and filesystem-safe (see module docstring); node, mesh : glTF indices
    world_from_node : (4, 4) float64
    positions : (n, 3) float32, metres, world
    normals : (n, 3) float32, unit, world
    uvs : (n, 2) float32, lightmap UV, glTF convention ((0, 0) = image top-left)
    triangles : (m, 3) uint32, counter-clockwise seen from the front (winding fixed for det < 0)
    """

    name: str
    node: int
    mesh: int
    world_from_node: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    triangles: np.ndarray


@dataclass
class Light:
    """A photometric point light.

    name : str; node : glTF node index
    index : index into the ``EXT_lights_ies`` lights array (-1 for KHR_lights_punctual)
    position : (3,) float64, metres, world
    world_from_light : (3, 3) float64, orthonormal, det +1 (light frame: photometric (0, 0) = -Z)
    profile : the IESProfile; profile_key : index into ``Scene.profiles`` (shared profiles share it)
    multiplier : float >= 0; color : (3,) float64 in [0, 1], linear RGB
    """

    name: str
    node: int
    index: int
    position: np.ndarray
    world_from_light: np.ndarray
    profile: IESProfile
    profile_key: int
    multiplier: float
    color: np.ndarray


@dataclass
class Scene:
    """Everything a bake needs, as plain arrays. ``asset`` is the parsed document (for writing the
    baked glTF); ``warnings`` are human-readable notes, each starting with a JSON pointer."""

    path: str | None
    instances: list[Instance]
    lights: list[Light]
    profiles: list[IESProfile]
    asset: GltfAsset | None = None
    warnings: list[str] = field(default_factory=list)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World AABB (lo, hi), (3,) float64 metres, of all instance positions (zeros if none)."""
        if not self.instances:
            return np.zeros(3), np.zeros(3)
        lo = np.min([i.positions.min(axis=0) for i in self.instances], axis=0).astype(np.float64)
        hi = np.max([i.positions.max(axis=0) for i in self.instances], axis=0).astype(np.float64)
        return lo, hi


# --------------------------------------------------------------------------------------------
# Names

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
_DEVICE_NAMES = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)), *(f"LPT{i}" for i in range(1, 10))}
_MAX_NAME = 100


def safe_name(raw, fallback: str) -> str:
    """A filesystem-safe version of ``raw`` (rules in the module docstring)."""
    s = raw if isinstance(raw, str) else ""
    s = unicodedata.normalize("NFKD", s).encode("ascii", "ignore").decode("ascii")
    s = _UNSAFE.sub("_", s)
    s = re.sub(r"^\.+", lambda m: "_" * len(m.group()), s)
    s = s.rstrip(".")[:_MAX_NAME].rstrip(".")
    if not s.strip("_"):
        s = fallback
    if s.split(".")[0].upper() in _DEVICE_NAMES:
        s += "_"
    return s


class _UniqueNames:
    def __init__(self):
        self.used: set[str] = set()

    def __call__(self, name: str) -> str:
        out, k = name, 0
        while out.lower() in self.used:
            k += 1
            out = f"{name}_{k}"
        self.used.add(out.lower())
        return out


# --------------------------------------------------------------------------------------------
# Meshes


@dataclass
class _Prim:
    index: int                    # primitive index in the mesh
    positions: np.ndarray         # (n, 3) float32, mesh-local metres
    normals: np.ndarray | None    # (n, 3) float32, mesh-local
    uvs: np.ndarray | None        # (n, 2) float32
    triangles: np.ndarray         # (m, 3) uint32
    targets: list                 # [(position delta (n, 3) or None, normal delta (n, 3) or None)]


def _finite(asset, acc: int, values: np.ndarray, what: str) -> None:
    if values.dtype.kind == "f":
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            raise GltfError(asset.path, f"/accessors/{acc}",
                            f"{what} has a non-finite value (element {int(np.flatnonzero(bad)[0])})")


def _attribute(asset, attrs: dict, sem: str, ptr: str, type_: str, count: int | None) -> tuple[int, np.ndarray]:
    a = get_index(asset.path, asset.json, attrs, sem, ptr, "accessors")
    info = accessor_info(asset, a)
    if info.type != type_:
        raise GltfError(asset.path, f"{ptr}/{sem}", f"{sem} accessor {a} must be {type_}, found {info.type}")
    if count is not None and info.count != count:
        raise GltfError(asset.path, f"{ptr}/{sem}", f"{sem} accessor {a} has {info.count} elements but POSITION has {count}")
    v = read_accessor(asset, a).astype(np.float32)
    _finite(asset, a, v, sem)
    return a, v


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    """(m, 3) vertex indices of the triangles of ``mode`` 4, 5 or 6 (glTF spec vertex order)."""
    if mode == 4:
        return idx.reshape(-1, 3)
    k = idx.size - 2
    if k < 1:
        return np.zeros((0, 3), idx.dtype)
    i = np.arange(k)
    if mode == 5:  # p_i = {v_i, v_(i + 1 + i%2), v_(i + 2 - i%2)}
        tri = np.stack([idx[i], idx[i + 1 + i % 2], idx[i + 2 - i % 2]], axis=1)
    else:  # p_i = {v_(i+1), v_(i+2), v_0}
        tri = np.stack([idx[i + 1], idx[i + 2], np.full(k, idx[0])], axis=1)
    # Strips and fans use repeated indices to restart; those triangles have no area.
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    return tri[keep]


def _decode_mesh(asset: GltfAsset, m: int, uv_set: int, warnings: list[str]) -> list[_Prim]:
    path, doc = asset.path, asset.json
    mptr = f"/meshes/{m}"
    mesh = as_object(path, doc["meshes"][m], mptr)
    prims = get_list(path, mesh, "primitives", mptr)
    out = []
    for j, prim in enumerate(prims):
        ptr = f"{mptr}/primitives/{j}"
        prim = as_object(path, prim, ptr)
        mode = get_int(path, prim, "mode", ptr, 4, maximum=6)
        if mode < 4:
            warnings.append(f"{ptr}: mode {mode} ({_MODE_NAMES[mode]}) skipped; only triangles are baked")
            continue
        attrs = as_object(path, prim.get("attributes"), ptr + "/attributes")
        aptr = ptr + "/attributes"
        if "POSITION" not in attrs:
            warnings.append(f"{aptr}: no POSITION; primitive skipped")
            continue
        pos_acc, pos = _attribute(asset, attrs, "POSITION", aptr, "VEC3", None)
        if "bufferView" not in doc["accessors"][pos_acc] and "sparse" not in doc["accessors"][pos_acc] \
                and "KHR_draco_mesh_compression" in (prim.get("extensions") or {}):
            raise GltfError(path, ptr + "/extensions/KHR_draco_mesh_compression",
                            "Draco-compressed primitive without uncompressed data; Draco is not supported")
        n = pos.shape[0]
        normals = _attribute(asset, attrs, "NORMAL", aptr, "VEC3", n)[1] if "NORMAL" in attrs else None
        uv_key = f"TEXCOORD_{uv_set}"
        uvs = _attribute(asset, attrs, uv_key, aptr, "VEC2", n)[1] if uv_key in attrs else None
        if "indices" in prim:
            ia = get_index(path, doc, prim, "indices", ptr, "accessors")
            info = accessor_info(asset, ia)
            if info.type != "SCALAR" or info.component_type not in _INDEX_TYPES:
                raise GltfError(path, ptr + "/indices", f"indices accessor {ia} must be SCALAR unsigned byte/short/int, "
                                                        f"found {info.type} componentType {info.component_type}")
            idx = read_accessor(asset, ia)[:, 0]
            top = int(idx.max())
            if top >= n:
                k = int(np.argmax(idx))
                raise GltfError(path, ptr + "/indices", f"index {top} (element {k}) is out of range for {n} vertices")
            idx = idx.astype(np.uint32)
        else:
            idx = np.arange(n, dtype=np.uint32)
        if mode == 4 and idx.size % 3:
            where = ptr + "/indices" if "indices" in prim else aptr + "/POSITION"
            raise GltfError(path, where, f"{idx.size} vertices is not a multiple of 3 for TRIANGLES")
        tri = _triangles(idx, mode).astype(np.uint32)
        if tri.shape[0] == 0:
            warnings.append(f"{ptr}: no triangles; primitive skipped")
            continue
        targets = []
        for t, target in enumerate(get_list(path, prim, "targets", ptr, default=[])):
            tptr = f"{ptr}/targets/{t}"
            target = as_object(path, target, tptr)
            dp = _attribute(asset, target, "POSITION", tptr, "VEC3", n)[1] if "POSITION" in target else None
            dn = _attribute(asset, target, "NORMAL", tptr, "VEC3", n)[1] if "NORMAL" in target else None
            targets.append((dp, dn))
        out.append(_Prim(j, pos, normals, uvs, tri, targets))
    return out


def _uv_problem(prims: list[_Prim], uv_set: int) -> tuple[int, str] | None:
    """(primitive index, reason) when the mesh's lightmap UVs are unusable, else None."""
    for p in prims:
        if p.uvs is None:
            return p.index, f"has no TEXCOORD_{uv_set} for lightmap UVs"
    area = 0.0
    for p in prims:
        a, b, c = (p.uvs[p.triangles[:, k]].astype(np.float64) for k in range(3))
        area += float(np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]).sum())
    if area <= 1e-12:
        return prims[0].index, f"has TEXCOORD_{uv_set} but its UV area is zero"
    return None


def _mesh_with_uvs(asset: GltfAsset, m: int, prims: list[_Prim], uv_set: int, generate: bool,
                   warnings: list[str]) -> list[_Prim]:
    if not prims:
        return prims
    problem = _uv_problem(prims, uv_set)
    mptr = f"/meshes/{m}"
    mesh_name = asset.json["meshes"][m].get("name")
    label = f"mesh {m}" + (f" ({mesh_name!r})" if isinstance(mesh_name, str) else "")
    if problem is None:
        uv = np.concatenate([p.uvs for p in prims])
        if (uv < -_UV_RANGE_TOL).any() or (uv > 1 + _UV_RANGE_TOL).any():
            warnings.append(f"{mptr}: TEXCOORD_{uv_set} lies partly outside [0, 1]; those texels fall outside the lightmap")
        return prims
    j, reason = problem
    if not generate:
        alt = ""
        if uv_set != 0 and all("TEXCOORD_0" in (asset.json["meshes"][m]["primitives"][p.index].get("attributes") or {})
                               for p in prims):
            alt = ", or uv_set=0 (CLI --uv-set 0) to use TEXCOORD_0"
        raise GltfError(asset.path, f"{mptr}/primitives/{j}/attributes",
                        f"{label} primitive {j} {reason}; pass generate_uvs=True (CLI --generate-uvs) to "
                        f"generate them with xatlas{alt}")
    from .uvgen import generate_lightmap_uvs

    if any(p.uvs is not None for p in prims):
        warnings.append(f"{mptr}: primitive {j} {reason}; lightmap UVs of the whole mesh were generated with xatlas")
    try:
        parts = generate_lightmap_uvs([(p.positions, p.triangles) for p in prims])
    except RuntimeError as e:
        raise GltfError(asset.path, mptr, f"xatlas could not generate lightmap UVs for {label}: {e}") from None
    n_prims = len(asset.json["meshes"][m]["primitives"])
    per_prim = [None] * n_prims
    out = []
    for p, part in zip(prims, parts):
        vm = part.vmapping.astype(np.int64)
        per_prim[p.index] = part
        out.append(_Prim(p.index, p.positions[vm], None if p.normals is None else p.normals[vm], part.uvs,
                         part.triangles, [(None if dp is None else dp[vm], None if dn is None else dn[vm])
                                          for dp, dn in p.targets]))
    asset.generated_uvs[m] = per_prim
    return out


def vertex_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals.

    positions : (n, 3) float64; triangles : (m, 3) int, counter-clockwise = front.
    Returns (n, 3) float64: the normalised sum of the adjacent faces' cross products (twice their
    area times their unit normal); rows of vertices with no area stay zero.
    """
    p0, p1, p2 = (positions[triangles[:, k]] for k in range(3))
    face = np.cross(p1 - p0, p2 - p0)
    n = positions.shape[0]
    acc = np.zeros((n, 3))
    for k in range(3):
        for c in range(3):
            acc[:, c] += np.bincount(triangles[:, k], weights=face[:, c], minlength=n)
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


def _weights(asset: GltfAsset, node_index: int, m: int, n_targets: int) -> np.ndarray | None:
    node = asset.json["nodes"][node_index]
    mesh = asset.json["meshes"][m]
    for obj, ptr in ((node, f"/nodes/{node_index}"), (mesh, f"/meshes/{m}")):
        if "weights" in obj:
            w = obj["weights"]
            if not isinstance(w, list):
                raise GltfError(asset.path, ptr + "/weights", "expected an array of numbers")
            arr = get_numbers(asset.path, obj, "weights", ptr, len(w))
            if arr.size != n_targets:
                raise GltfError(asset.path, ptr + "/weights", f"{arr.size} weights for {n_targets} morph targets")
            return arr if np.any(arr) else None
    return None


def _instance(asset: GltfAsset, node_index: int, world: np.ndarray, m: int, prims: list[_Prim],
              name: str, warnings: list[str]) -> Instance | None:
    a = world[:3, :3]
    det = float(np.linalg.det(a))
    if abs(det) <= _SINGULAR_RTOL * float(np.prod(np.linalg.norm(a, axis=0))) or not np.isfinite(det):
        warnings.append(f"/nodes/{node_index}: singular transform (zero scale); mesh {m} not baked for this node")
        return None
    n_targets = max((len(p.targets) for p in prims), default=0)
    weights = _weights(asset, node_index, m, n_targets) if n_targets else None
    normal_from_local = np.linalg.inv(a)  # row vectors: n_world = n_local @ inv(A) = (inv(A)^T n)^T
    pos_parts, nrm_parts, uv_parts, tri_parts, need = [], [], [], [], []
    offset = 0
    for p in prims:
        pos = p.positions.astype(np.float64)
        nrm = None if p.normals is None else p.normals.astype(np.float64)
        if weights is not None:
            for w, (dp, dn) in zip(weights, p.targets):
                if dp is not None:
                    pos = pos + w * dp
                if dn is not None and nrm is not None:
                    nrm = nrm + w * dn
        pos_parts.append(pos @ a.T + world[:3, 3])
        if nrm is None:
            nrm_parts.append(np.zeros_like(pos))
            need.append(np.ones(pos.shape[0], bool))
        else:
            nw = nrm @ normal_from_local
            length = np.linalg.norm(nw, axis=1, keepdims=True)
            nrm_parts.append(np.divide(nw, length, out=np.zeros_like(nw), where=length > 0))
            need.append(length[:, 0] <= 0)
        uv_parts.append(p.uvs)
        tri_parts.append(p.triangles.astype(np.int64) + offset)
        offset += pos.shape[0]
    positions = np.concatenate(pos_parts)
    normals = np.concatenate(nrm_parts)
    tris = np.concatenate(tri_parts)
    if det < 0:
        tris = tris[:, [0, 2, 1]]
    need_all = np.concatenate(need)
    if need_all.any():
        computed = vertex_normals(positions, tris)
        normals[need_all] = computed[need_all]
        still = need_all & (np.linalg.norm(normals, axis=1) == 0)
        normals[still] = (0.0, 0.0, 1.0)  # vertices no triangle with area touches
    pos32 = positions.astype(np.float32)
    if not np.all(np.isfinite(pos32)):
        raise GltfError(asset.path, f"/nodes/{node_index}", "world positions overflow float32")
    return Instance(name=name, node=node_index, mesh=m, world_from_node=world.copy(), positions=pos32,
                    normals=normals.astype(np.float32), uvs=np.concatenate(uv_parts).astype(np.float32),
                    triangles=tris.astype(np.uint32))


# --------------------------------------------------------------------------------------------
# Lights


def light_rotation(linear: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(world_from_light (3, 3) float64 rotation, mirrored)`` of a node's world 3x3.

    The polar decomposition's orthogonal factor R = U V^T (SVD) removes scale and shear. If it is a
    reflection (det < 0), returns R @ diag(-1, 1, 1): -Z (aim) and +Y follow the node, X flips.
    """
    u, _, vt = np.linalg.svd(np.asarray(linear, dtype=np.float64))
    r = u @ vt
    mirrored = bool(np.linalg.det(r) < 0)
    if mirrored:
        r = r @ np.diag([-1.0, 1.0, 1.0])
    return r, mirrored


def _ies_profile(asset: GltfAsset, i: int, warnings: list[str]) -> IESProfile:
    path = asset.path
    ptr = f"/extensions/EXT_lights_ies/lights/{i}"
    entry = as_object(path, asset.json["extensions"]["EXT_lights_ies"]["lights"][i], ptr)
    has_uri, has_view = "uri" in entry, "bufferView" in entry
    if has_uri and has_view:
        raise GltfError(path, ptr, "defines both 'uri' and 'bufferView'; exactly one is allowed")
    if not (has_uri or has_view):
        raise GltfError(path, ptr, "defines neither 'uri' nor 'bufferView'; exactly one is required")
    if has_view and "mimeType" not in entry:
        raise GltfError(path, ptr + "/mimeType", f"required with bufferView (must be {IES_MIME!r})")
    if "mimeType" in entry and entry["mimeType"] != IES_MIME:
        raise GltfError(path, ptr + "/mimeType", f"must be {IES_MIME!r}, found {entry['mimeType']!r}")
    if has_view:
        k = get_index(path, asset.json, entry, "bufferView", ptr, "bufferViews")
        data = buffer_view_bytes(asset, k, ptr + "/bufferView")
        label = f"bufferView {k}"
    else:
        uri = entry["uri"]
        data = asset.read_uri(uri, ptr + "/uri")
        label = "data URI" if uri[:5].lower() == "data:" else urllib.parse.unquote(uri)
    try:
        profile = read_ies(data, name=label)
    except IESParseError as e:
        where = f" line {e.line}" if e.line is not None else ""
        raise GltfError(path, ptr, f"IES profile {label!r}{where}: {e.reason}") from None
    warnings.extend(f"{ptr}: {w}" for w in profile.warnings)
    return profile


def spot_profile(intensity: float, inner: float, outer: float, *, name: str | None = None) -> IESProfile:
    """Type C rotationally symmetric profile of a KHR_lights_punctual spot.

    intensity : candela on the axis; inner, outer : cone angles in radians (0 <= inner < outer <= pi/2).
    I(theta) = intensity * clamp((cos theta - cos outer) * s, 0, 1)^2, s = 1 / max(1e-3, cos inner - cos outer),
    sampled at 0, every (outer - inner) / SPOT_PENUMBRA_SAMPLES from inner to outer, and 180 degrees.
    """
    ci, co = math.cos(inner), math.cos(outer)
    s = 1.0 / max(1e-3, ci - co)
    edge = np.linspace(inner, outer, SPOT_PENUMBRA_SAMPLES + 1)
    theta = np.unique(np.concatenate([[0.0], edge, [math.pi]]))
    t = np.clip((np.cos(theta) - co) * s, 0.0, 1.0)
    cd = float(intensity) * t * t
    cd[theta >= outer] = 0.0  # exactly zero past the cone, whatever cos rounding does
    return make_profile(np.degrees(theta), [0.0], cd[None, :], name=name,
                        keywords=[("TEST", "KHR_lights_punctual spot"), ("_INNER_CONE_RAD", repr(float(inner))),
                                  ("_OUTER_CONE_RAD", repr(float(outer)))])


def _punctual_profile(asset: GltfAsset, i: int, warnings: list[str]):
    """(profile or None for skipped lights, color (3,), multiplier) of KHR_lights_punctual light i."""
    path = asset.path
    ptr = f"/extensions/KHR_lights_punctual/lights/{i}"
    entry = as_object(path, asset.json["extensions"]["KHR_lights_punctual"]["lights"][i], ptr)
    kind = entry.get("type")
    if "type" not in entry:
        raise GltfError(path, ptr + "/type", "required property is missing")
    if kind not in ("point", "spot", "directional"):
        raise GltfError(path, ptr + "/type", f"unknown light type {kind!r}")
    intensity = get_number(path, entry, "intensity", ptr, 1.0, minimum=0.0)
    color = np.clip(get_numbers(path, entry, "color", ptr, 3, np.ones(3)), 0.0, None)
    multiplier = 1.0
    if color.max() > 1.0:
        multiplier = float(color.max())
        color = color / multiplier
    if "range" in entry:
        rng = get_number(path, entry, "range", ptr)
        if rng <= 0:
            raise GltfError(path, ptr + "/range", f"must be > 0, found {rng}")
        warnings.append(f"{ptr}/range: ignored; ies_bake keeps the physical inverse-square falloff")
    if kind == "directional":
        warnings.append(f"{ptr}: directional lights are not supported (ies_bake bakes point sources); skipped")
        return None, color, multiplier
    if kind == "point":
        return isotropic_profile(intensity), color, multiplier
    sptr = ptr + "/spot"
    spot = as_object(path, entry.get("spot", {}), sptr)
    inner = get_number(path, spot, "innerConeAngle", sptr, 0.0, minimum=0.0)
    outer = get_number(path, spot, "outerConeAngle", sptr, math.pi / 4)
    if not (inner < outer):
        raise GltfError(path, sptr + "/innerConeAngle", f"must be less than outerConeAngle ({inner} >= {outer})")
    if not (0.0 < outer <= math.pi / 2 + 1e-9):
        raise GltfError(path, sptr + "/outerConeAngle", f"must be in (0, pi/2], found {outer}")
    return spot_profile(intensity, inner, min(outer, math.pi / 2), name=f"KHR_lights_punctual light {i}"), color, multiplier


def _light_list(asset: GltfAsset, ext: str) -> list:
    top = asset.json.get("extensions")
    if not isinstance(top, dict) or ext not in top:
        return []
    block = as_object(asset.path, top[ext], f"/extensions/{ext}")
    return get_list(asset.path, block, "lights", f"/extensions/{ext}", default=[])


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
               allow_external: bool = False) -> Scene:
    """Load a .gltf/.glb into a :class:`Scene` (rules in the module docstring).

    uv_set : n of the ``TEXCOORD_n`` set holding lightmap UVs. generate_uvs : chart meshes without
    a usable set with xatlas. allow_external : allow URIs outside the asset's folder (the network is
    never used). Raises GltfError (file, JSON pointer, reason) for malformed or unsafe input.
    """
    if isinstance(uv_set, bool) or not isinstance(uv_set, int) or uv_set < 0:
        raise BakeError(None, "uv_set", f"must be an integer >= 0, found {uv_set!r}")
    asset = read_asset(path, allow_external=allow_external)
    return build_scene(asset, uv_set=uv_set, generate_uvs=generate_uvs)


def build_scene(asset: GltfAsset, *, uv_set: int = 1, generate_uvs: bool = False) -> Scene:
    """The :class:`Scene` of an already parsed asset (see :func:`load_scene`)."""
    asset.uv_set = uv_set
    asset.generated_uvs = {}
    path, doc = asset.path, asset.json
    warnings: list[str] = []
    _note_extensions(asset, warnings)
    visited = scene_nodes(asset)
    ies_lights = _light_list(asset, "EXT_lights_ies")
    khr_lights = _light_list(asset, "KHR_lights_punctual")

    meshes: dict[int, list[_Prim]] = {}
    profiles: list[IESProfile] = []
    profile_keys: dict[tuple[str, int], int] = {}
    khr_extra: dict[int, tuple] = {}
    instance_names, light_names = _UniqueNames(), _UniqueNames()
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
        if "mesh" in node:
            m = get_index(path, doc, node, "mesh", nptr, "meshes")
            if "skin" in node:
                warnings.append(f"{nptr}: skinned mesh baked with the node transform in its bind pose (skinning ignored)")
            if m not in meshes:
                meshes[m] = _mesh_with_uvs(asset, m, _decode_mesh(asset, m, uv_set, warnings), uv_set,
                                           generate_uvs, warnings)
            prims = meshes[m]
            if prims:
                inst = _instance(asset, node_index, world, m, prims, "", warnings)
                if inst is not None:
                    inst.name = instance_names(safe_name(raw_name, fallback))
                    instances.append(inst)
            else:
                warnings.append(f"{nptr}: mesh {m} has no triangles; nothing to bake")
        if "EXT_lights_ies" in exts:
            lptr, ext, li = _node_light(path, exts, "EXT_lights_ies", nptr, ies_lights)
            multiplier = get_number(path, ext, "multiplier", lptr, 1.0, minimum=0.0)
            color = np.clip(get_numbers(path, ext, "color", lptr, 3, np.ones(3)), 0.0, 1.0)
            key = ("ies", li)
            if key not in profile_keys:
                profile_keys[key] = len(profiles)
                profiles.append(_ies_profile(asset, li, warnings))
            entry_name = ies_lights[li].get("name") if isinstance(ies_lights[li], dict) else None
            lights.append(_make_light(world, node_index, li, raw_name or entry_name, fallback, profiles,
                                      profile_keys[key], multiplier, color, light_names, warnings))
        if "KHR_lights_punctual" in exts:
            lptr, ext, li = _node_light(path, exts, "KHR_lights_punctual", nptr, khr_lights)
            key = ("khr", li)
            if li not in khr_extra:
                profile, color, multiplier = _punctual_profile(asset, li, warnings)
                khr_extra[li] = (color, multiplier)
                if profile is not None:
                    profile_keys[key] = len(profiles)
                    profiles.append(profile)
            if key in profile_keys:
                color, multiplier = khr_extra[li]
                entry_name = khr_lights[li].get("name") if isinstance(khr_lights[li], dict) else None
                lights.append(_make_light(world, node_index, -1, raw_name or entry_name, fallback, profiles,
                                          profile_keys[key], multiplier, color, light_names, warnings))
    return Scene(path=path, instances=instances, lights=lights, profiles=profiles, asset=asset, warnings=warnings)


def _make_light(world, node_index, index, raw_name, fallback, profiles, key, multiplier, color, names,
                warnings) -> Light:
    rot, mirrored = light_rotation(world[:3, :3])
    if mirrored:
        warnings.append(f"/nodes/{node_index}: light node has a mirroring transform; its frame keeps the node's "
                        "-Z (aim) and +Y axes and flips X, so the distribution is not mirrored")
    return Light(name=names(safe_name(raw_name, fallback)), node=node_index, index=index,
                 position=world[:3, 3].astype(np.float64).copy(), world_from_light=rot, profile=profiles[key],
                 profile_key=key, multiplier=float(multiplier), color=np.asarray(color, np.float64).copy())

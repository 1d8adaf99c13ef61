"""glTF meshes -> world-space :class:`Instance` arrays (primitives, morph weights, normals, lightmap UVs)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import GltfError
from .accessors import accessor_info, read_accessor
from .geometry import uv_area
from .gltf_read import GltfAsset, as_object, get_index, get_int, get_list, get_numbers
from .materials import material_texcoord_sets
from .model import Instance

_MODE_NAMES = {0: "POINTS", 1: "LINES", 2: "LINE_LOOP", 3: "LINE_STRIP", 4: "TRIANGLES",
               5: "TRIANGLE_STRIP", 6: "TRIANGLE_FAN"}
_INDEX_TYPES = (5121, 5123, 5125)
# A world 3x3 whose |det| is below this fraction of the product of its column norms is singular.
_SINGULAR_RTOL = 1e-12
_UV_RANGE_TOL = 1e-6

def singular(linear: np.ndarray) -> bool:
    """Whether a node's world 3x3 is singular (a zero scale) or not finite: |det| at most
    _SINGULAR_RTOL of the product of its column norms. Such a mesh node, or light node, is skipped."""
    a = np.asarray(linear, np.float64)
    det = float(np.linalg.det(a))
    return not np.isfinite(det) or abs(det) <= _SINGULAR_RTOL * float(np.prod(np.linalg.norm(a, axis=0)))


# --------------------------------------------------------------------------------------------
# Meshes


@dataclass
class Primitive:
    index: int                    # primitive index in the mesh
    positions: np.ndarray         # (n, 3) float32, mesh-local metres
    normals: np.ndarray | None    # (n, 3) float32, mesh-local
    uvs: np.ndarray | None        # (n, 2) float32
    triangles: np.ndarray         # (m, 3) uint32
    targets: list                 # [(position delta (n, 3) or None, normal delta (n, 3) or None)]
    material: int = -1            # glTF material index, -1 for none
    texcoords: dict = field(default_factory=dict)   # {n: (n, 2) float32} sets the material samples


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


def declared_triangles(asset: GltfAsset, m: int) -> int:
    """Triangles mesh ``m`` declares (from accessor counts, nothing decoded); malformed parts
    count 0 here and raise their own error when the mesh is decoded."""
    doc = asset.json
    mesh = doc["meshes"][m] if 0 <= m < len(doc.get("meshes", [])) else {}
    total = 0
    for prim in mesh.get("primitives", []) if isinstance(mesh.get("primitives"), list) else []:
        if not isinstance(prim, dict) or not isinstance(prim.get("attributes"), dict):
            continue
        mode = prim.get("mode", 4)
        key = prim.get("indices", prim["attributes"].get("POSITION"))
        if mode not in (4, 5, 6) or not isinstance(key, int) or not 0 <= key < len(doc.get("accessors", [])):
            continue
        count = accessor_info(asset, key).count
        total += count // 3 if mode == 4 else max(count - 2, 0)
    return total


def check_triangle_budget(asset: GltfAsset, visited) -> None:
    """GltfError before any instance is built when the nodes of the scene (``visited``, from
    scene_nodes) instance more world triangles than ``asset.limits.max_triangles``."""
    per_mesh: dict[int, int] = {}
    total = 0
    for node_index, _ in visited:
        m = asset.json["nodes"][node_index].get("mesh")
        if not isinstance(m, int) or isinstance(m, bool):
            continue
        if m not in per_mesh:
            per_mesh[m] = declared_triangles(asset, m)
        total += per_mesh[m]
        if total > asset.limits.max_triangles:
            raise GltfError(asset.path, f"/nodes/{node_index}",
                            f"the scene's mesh instances up to this node declare {total} world triangles, over the "
                            f"limit of {asset.limits.max_triangles}; raise it with --max-triangles")


def decode_mesh(asset: GltfAsset, m: int, uv_set: int, warnings: list[str]) -> list[Primitive]:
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
        material = get_index(path, doc, prim, "material", ptr, "materials", default=-1)
        texcoords = {}
        for t in (material_texcoord_sets(asset, material) if material >= 0 else []):
            if f"TEXCOORD_{t}" not in attrs:
                raise GltfError(path, aptr, f"material {material} samples a texture with TEXCOORD_{t}, "
                                            "which this primitive does not have")
            texcoords[t] = _attribute(asset, attrs, f"TEXCOORD_{t}", aptr, "VEC2", n)[1]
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
        out.append(Primitive(j, pos, normals, uvs, tri, targets, material, texcoords))
    return out


def _uv_problem(prims: list[Primitive], uv_set: int) -> tuple[int, str] | None:
    """(primitive index, reason) when the mesh's lightmap UVs are unusable, else None."""
    for p in prims:
        if p.uvs is None:
            return p.index, f"has no TEXCOORD_{uv_set} for lightmap UVs"
    area = sum(uv_area(p.uvs, p.triangles) for p in prims)
    if area <= 0.5e-12:
        return prims[0].index, f"has TEXCOORD_{uv_set} but its UV area is zero"
    return None


def mesh_with_uvs(asset: GltfAsset, m: int, prims: list[Primitive], uv_set: int, generate: bool,
                   warnings: list[str]) -> list[Primitive]:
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
        out.append(Primitive(p.index, p.positions[vm], None if p.normals is None else p.normals[vm], part.uvs,
                         part.triangles, [(None if dp is None else dp[vm], None if dn is None else dn[vm])
                                          for dp, dn in p.targets],
                         p.material, {t: tc[vm] for t, tc in p.texcoords.items()}))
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


def mesh_instance(asset: GltfAsset, node_index: int, world: np.ndarray, m: int, prims: list[Primitive],
              name: str, warnings: list[str]) -> Instance | None:
    triangles = sum(int(p.triangles.shape[0]) for p in prims)
    total = asset.world_triangles + triangles
    if total > asset.limits.max_triangles:  # before the world-space copies are allocated
        raise GltfError(asset.path, f"/nodes/{node_index}",
                        f"instancing mesh {m} ({triangles} triangles) brings the scene to {total} world triangles, "
                        f"over the limit of {asset.limits.max_triangles}; raise it with --max-triangles")
    asset.world_triangles = total
    a = world[:3, :3]
    if singular(a):
        warnings.append(f"/nodes/{node_index}: singular transform (zero scale); mesh {m} not baked for this node")
        return None
    det = float(np.linalg.det(a))             # its sign: a mirroring transform flips the winding
    n_targets = max((len(p.targets) for p in prims), default=0)
    weights = _weights(asset, node_index, m, n_targets) if n_targets else None
    normal_from_local = np.linalg.inv(a)  # row vectors: n_world = n_local @ inv(A) = (inv(A)^T n)^T
    pos_parts, nrm_parts, uv_parts, tri_parts, need, mat_parts = [], [], [], [], [], []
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
        mat_parts.append(np.full(p.triangles.shape[0], p.material, np.int32))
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
    if not np.all(np.isfinite(positions)):
        raise GltfError(asset.path, f"/nodes/{node_index}", "world positions are not finite")
    # float64 world metres until build_scene knows the scene origin (see recentre)
    material = np.concatenate(mat_parts)
    sets = sorted({t for p in prims for t in p.texcoords})
    # a set is zero on primitives whose material does not sample it (never read there)
    texcoords = {t: np.concatenate([p.texcoords.get(t, np.zeros((p.positions.shape[0], 2), np.float32))
                                    for p in prims]).astype(np.float32) for t in sets}
    return Instance(name=name, node=node_index, mesh=m, world_from_node=world.copy(), positions=positions,
                    normals=normals.astype(np.float32), uvs=np.concatenate(uv_parts).astype(np.float32),
                    triangles=tris.astype(np.uint32), material=material if (material >= 0).any() else None,
                    texcoords=texcoords)



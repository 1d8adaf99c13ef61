"""The node hierarchy: local matrices and each node's ``world_from_node``."""
from __future__ import annotations

import numpy as np

from ..errors import GltfError
from .gltf_read import GltfAsset, as_object, get_int, get_list, get_numbers

# --------------------------------------------------------------------------------------------
# Node hierarchy


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) float64 rotation of the unit quaternion ``q = (x, y, z, w)`` (glTF order)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def node_local_matrix(asset: GltfAsset, index: int) -> np.ndarray:
    """(4, 4) float64 ``parent_from_node``: ``matrix`` (column-major in JSON) or T @ R @ S."""
    path = asset.path
    ptr = f"/nodes/{index}"
    node = asset.json["nodes"][index]
    trs = [k for k in ("translation", "rotation", "scale") if k in node]
    if "matrix" in node:
        if trs:
            raise GltfError(path, ptr, f"node has both 'matrix' and {trs[0]!r}; glTF allows one or the other")
        return get_numbers(path, node, "matrix", ptr, 16).reshape(4, 4).T.copy()
    m = np.eye(4)
    t = get_numbers(path, node, "translation", ptr, 3, None)
    r = get_numbers(path, node, "rotation", ptr, 4, None)
    s = get_numbers(path, node, "scale", ptr, 3, None)
    if r is not None:
        if np.linalg.norm(r) < 1e-12:
            raise GltfError(path, ptr + "/rotation", "rotation quaternion has zero length")
        m[:3, :3] = quaternion_matrix(r)
    if s is not None:
        m[:3, :3] = m[:3, :3] * s[None, :]
    if t is not None:
        m[:3, 3] = t
    return m


def scene_nodes(asset: GltfAsset) -> list[tuple[int, np.ndarray]]:
    """Nodes of the default ``scene`` (else ``scenes[0]``, else every root node), in depth-first
    pre-order, each with its (4, 4) float64 ``world_from_node``.

    The whole node graph is checked first: child indices in range, one parent per node, no cycles.
    """
    path, doc = asset.path, asset.json
    nodes = get_list(path, doc, "nodes", "", default=[])
    n = len(nodes)
    parent = [-1] * n
    children: list[list[int]] = []
    for i, node in enumerate(nodes):
        node = as_object(path, node, f"/nodes/{i}")
        ch = get_list(path, node, "children", f"/nodes/{i}", default=[])
        for k, c in enumerate(ch):
            cp = f"/nodes/{i}/children/{k}"
            if isinstance(c, bool) or not isinstance(c, int) or not (0 <= c < n):
                raise GltfError(path, cp, f"{c!r} is not a node index (the asset has {n} nodes)")
            if parent[c] != -1:
                raise GltfError(path, cp, f"node {c} is already a child of node {parent[c]}; "
                                          "a node may have only one parent")
            parent[c] = i
        children.append(list(ch))

    world: dict[int, np.ndarray] = {}
    stack = [(r, np.eye(4)) for r in reversed(range(n)) if parent[r] == -1]
    while stack:
        i, parent_world = stack.pop()
        w = parent_world @ node_local_matrix(asset, i)
        if not np.all(np.isfinite(w)):
            raise GltfError(path, f"/nodes/{i}", "world transform overflows (non-finite values)")
        world[i] = w
        stack.extend((c, w) for c in reversed(children[i]))
    if len(world) < n:
        u = min(set(range(n)) - set(world))
        seen = []
        while u not in seen:
            seen.append(u)
            u = parent[u]
        cycle = seen[seen.index(u):][::-1]  # parent -> child order
        start = cycle.index(min(cycle))
        cycle = cycle[start:] + cycle[:start]
        raise GltfError(path, f"/nodes/{cycle[0]}/children",
                        "the node hierarchy has a cycle: " + " -> ".join(map(str, cycle + [cycle[0]])))

    scenes = get_list(path, doc, "scenes", "", default=[])
    if "scene" in doc:
        s = get_int(path, doc, "scene", "")
        if s >= len(scenes):
            raise GltfError(path, "/scene", f"scene {s} does not exist ({len(scenes)} scenes)")
    else:
        s = 0 if scenes else None
    if s is None:
        starts = [i for i in range(n) if parent[i] == -1]
    else:
        sc = as_object(path, scenes[s], f"/scenes/{s}")
        starts = get_list(path, sc, "nodes", f"/scenes/{s}", default=[])
        for k, r in enumerate(starts):
            if isinstance(r, bool) or not isinstance(r, int) or not (0 <= r < n):
                raise GltfError(path, f"/scenes/{s}/nodes/{k}", f"{r!r} is not a node index (the asset has {n} nodes)")
    out, visited = [], set()
    for r in starts:
        stack = [r]
        while stack:
            i = stack.pop()
            if i in visited:
                continue
            visited.add(i)
            out.append((i, world[i]))
            stack.extend(reversed(children[i]))
    return out

"""The :class:`Scene` record the bake reads: instances and lights as plain arrays, and their names.

Frames: glTF world coordinates can be large (buildings exported at map coordinates, 1e5-1e6 m),
where float32 steps are centimetres. So a Scene keeps a float64 ``origin`` (world metres) and holds
every position relative to it, in the **scene frame**: ``p_world = origin + p_scene`` (a pure
translation, ``world_from_scene``). Every stage after loading (rasteriser, kernels, Embree, the
inside test) works in the scene frame; outputs that name world positions add the origin back in
float64.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import re
import unicodedata

import numpy as np

from ..errors import GltfError
from ..photometry.profile import IESProfile
from .gltf_read import GltfAsset


@dataclass
class Instance:
    """One node's mesh in the scene frame (one lightmap).

    name : str, unique and filesystem-safe (see module docstring); node, mesh : glTF indices
    world_from_node : (4, 4) float64, world (not scene) frame, as in the glTF
    positions : (n, 3) float32, metres, scene frame (world minus ``Scene.origin``, subtracted in
        float64 before the cast)
    normals : (n, 3) float32, unit, world (= scene frame: the frames differ by a translation)
    uvs : (n, 2) float32, lightmap UV, glTF convention ((0, 0) = image top-left)
    triangles : (m, 3) uint32, counter-clockwise seen from the front (winding fixed for det < 0)
    material : (m,) int32 per triangle, index into ``Scene.materials`` (-1: no material), or None
        (no triangle has a material)
    texcoords : {n: (n_vertices, 2) float32}, the ``TEXCOORD_n`` sets the materials' textures
        sample (glTF UV, untransformed; zeros on primitives whose material does not use the set)
    """

    name: str
    node: int
    mesh: int
    world_from_node: np.ndarray
    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    triangles: np.ndarray
    material: np.ndarray | None = None
    texcoords: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class Light:
    """A photometric point light.

    name : str; node : glTF node index
    index : index into the ``EXT_lights_ies`` lights array (-1 for KHR_lights_punctual)
    position : (3,) float64, metres, scene frame (world minus ``Scene.origin``)
    world_from_light : (3, 3) float64, orthonormal, det +1 (light frame: photometric (0, 0) = -Z)
    profile : the IESProfile; profile_key : index into ``Scene.profiles`` (shared profiles share it)
    multiplier : float >= 0; color : (3,) float64 in [0, 1], linear RGB
    group : the node's ``extras.light_group`` (a non-empty string, as written), or None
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
    group: str | None = None


@dataclass
class Scene:
    """Everything a bake needs, as plain arrays. ``asset`` is the parsed document (for writing the
    baked glTF); ``warnings`` are human-readable notes, each starting with a JSON pointer.
    ``uv_set`` is the n of the ``TEXCOORD_n`` set the instances' ``uvs`` came from: the outputs
    name it, whatever the bake's settings say. ``materials`` holds the
    :class:`~ies_bake.scene.materials.Material` of every glTF material an
    instance uses (``Instance.material`` indexes it).

``origin`` : (3,) float64, metres, world: the scene frame's origin (``load_scene`` puts it at
    the centre of the world AABB of every instance position; zeros for scenes built by hand, whose
    arrays are then world coordinates)."""

    path: str | None
    instances: list[Instance]
    lights: list[Light]
    profiles: list[IESProfile]
    asset: GltfAsset | None = None
    warnings: list[str] = field(default_factory=list)
    uv_set: int = 1
    materials: list = field(default_factory=list)
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def world_from_scene(self) -> np.ndarray:
        """(4, 4) float64: the translation by ``origin`` taking scene-frame points to world."""
        m = np.eye(4)
        m[:3, 3] = self.origin
        return m

    @property
    def scene_from_world(self) -> np.ndarray:
        """(4, 4) float64: the inverse of :attr:`world_from_scene`."""
        m = np.eye(4)
        m[:3, 3] = -np.asarray(self.origin, np.float64)
        return m

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Scene-frame AABB (lo, hi), (3,) float64 metres, of all instance positions (zeros if none)."""
        if not self.instances:
            return np.zeros(3), np.zeros(3)
        lo = np.min([i.positions.min(axis=0) for i in self.instances], axis=0).astype(np.float64)
        hi = np.max([i.positions.max(axis=0) for i in self.instances], axis=0).astype(np.float64)
        return lo, hi


def recentre(path, instances: list[Instance], lights: list[Light]) -> np.ndarray:
    """Move float64 world ``instances`` positions and ``lights`` positions into the scene frame, in
    place, and return its origin: (3,) float64 world metres, the centre of the world AABB of every
    instance position (zeros without instances). Positions are subtracted in float64 and only then
    rounded to float32, so their precision depends on the scene's extent, not on where it sits.
    Raises GltfError (the node's pointer) where a scene-frame position overflows float32."""
    origin = np.zeros(3)
    if instances:
        lo = np.min([np.asarray(i.positions, np.float64).min(axis=0) for i in instances], axis=0)
        hi = np.max([np.asarray(i.positions, np.float64).max(axis=0) for i in instances], axis=0)
        origin = 0.5 * (lo + hi)
    for inst in instances:
        p = (np.asarray(inst.positions, np.float64) - origin).astype(np.float32)
        if not np.all(np.isfinite(p)):
            raise GltfError(path, f"/nodes/{inst.node}", "scene-frame positions overflow float32 "
                            "(the scene is too large)")
        inst.positions = p
    for light in lights:
        light.position = np.asarray(light.position, np.float64) - origin
    return origin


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


class UniqueNames:
    def __init__(self):
        self.used: set[str] = set()

    def __call__(self, name: str) -> str:
        out, k = name, 0
        while out.lower() in self.used:
            k += 1
            out = f"{name}_{k}"
        self.used.add(out.lower())
        return out



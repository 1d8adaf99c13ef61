"""The scene stage: glTF asset + IES profiles -> a :class:`Scene` of world-space numpy arrays and lights.

Modules: :mod:`.gltf_read` (containers, JSON checks, URIs), :mod:`.accessors`, :mod:`.nodes`
(hierarchy), :mod:`.meshes`, :mod:`.lights`, :mod:`.materials` (diffuse albedo and emission at surface
samples) and :mod:`.textures` (Pillow decoding, samplers), :mod:`.model` (the records), :mod:`.build` (the node walk),
:mod:`.uvgen` (xatlas), :mod:`.gltf_format` (constants shared with the writers), :mod:`.gltf_builder`
and :mod:`.gltf_baked` (writing), :mod:`.shapes` (meshes for demos and tests).

Geometry
--------
Nodes of the default ``scene`` (else the first scene, else every root node) are visited depth-first.
Each node with a ``mesh`` gives one :class:`Instance`: all its triangle primitives (mode 4; strips
5 and fans 6 converted with the glTF spec's vertex order, index-degenerate triangles dropped; points
and lines skipped with a warning) concatenated, positions transformed by ``world_from_node`` (in
float64, then made relative to ``Scene.origin`` and rounded to float32: see :mod:`.model`),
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
penumbra so the profile's angle-linear interpolation is within ~1e-4 of it. ``color`` follows
the same rule as EXT_lights_ies: each component is clamped to [0, 1], as both specs say, with a
warning naming the pointer when a file's colour was outside (``lights.light_color``). ``range`` is ignored with a warning
(ies_bake keeps the physical inverse-square law); ``directional`` lights are skipped with a warning.
"""
from __future__ import annotations

from .build import build_scene, load_scene
from .model import Instance, Light, Scene, safe_name

__all__ = ["Scene", "Instance", "Light", "load_scene", "build_scene", "safe_name"]

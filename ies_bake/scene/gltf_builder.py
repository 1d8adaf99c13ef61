"""glTF 2.0 writing: a small builder and the baked-scene writer.

Writing
-------
:class:`GltfBuilder` builds a small glTF from numpy arrays (meshes, nodes with TRS or matrix,
``EXT_lights_ies`` profiles, ``KHR_lights_punctual`` lights, ``pbrMetallicRoughness`` materials with
PNG textures, ``KHR_texture_transform`` and ``KHR_materials_emissive_strength``) and writes ``.gltf``
(external ``.bin`` or an embedded data URI) or ``.glb``. It is used by the tests, the demo and the benchmarks.
:func:`write_baked_gltf` writes a loaded asset back out next to its lightmaps. All files are written
atomically (temporary file in the target folder, then ``os.replace``).

The ``IESBAKE_lightmap`` convention
-----------------------------------
No ratified glTF extension carries lightmaps or EXR images, so the baked glTF names each lit node's
sidecar EXR in a node-level extension, declared in ``extensionsUsed`` and never in
``extensionsRequired`` (every viewer still opens the file)::

    "nodes": [{"mesh": 0, "name": "Floor",
               "extensions": {"IESBAKE_lightmap": {"uri": "Floor.exr", "texCoord": 1,
                                                   "units": "lux", "encoding": "linear"}},
               "extras": {"ies_bake_lightmap": "Floor.exr"}}]

- ``uri``: the EXR, relative to the glTF file (percent-encoded). Channels R, G, B hold direct
  irradiance in lux, A the texel coverage in [0, 1].
- ``texCoord``: the ``TEXCOORD_n`` set of the node's mesh the lightmap is laid out in. glTF UV
  (0, 0) is the image's top-left corner (EXR row 0).
- ``units``: ``"lux"``; ``encoding``: ``"linear"`` (scene-referred values, no transfer curve).
- Extra keys the baker passes (e.g. ``width``, ``height``) are copied into the object.
- Instances of one mesh share its UVs; each node has its own lightmap. Where lightmap UVs were
  generated with xatlas, the baked glTF carries them: the affected primitives get new accessors
  (every attribute remapped through xatlas's vertex split, new indices, ``mode`` 4) appended to the
  buffer; accessors shared with other primitives are never edited. glTF requires ``TEXCOORD_n`` sets
  to be numbered from 0 without gaps, so a primitive that had no ``TEXCOORD_0`` gets a copy of the
  generated set there as well when the lightmap set is ``TEXCOORD_1``.
- The node's ``extras.ies_bake_lightmap`` repeats the file name for tools that only read extras.
- ``EXT_lights_ies`` (and ``KHR_lights_punctual``) are preserved unchanged; IES files and images
  referenced by relative URI are copied beside the output under the same relative path (external
  ones, where they were allowed, under their file name), so the output folder is self-contained.
"""
from __future__ import annotations

import base64
import copy
import json
import os
from pathlib import Path
import struct
from typing import Any, Mapping, Sequence
import urllib.parse

import numpy as np

from .. import atomic
from ..jsonutil import json_default
from .gltf_format import (
    ARRAY_BUFFER,
    CHUNK_BIN,
    CHUNK_JSON,
    COMPONENT_DTYPES,
    DTYPE_TO_COMPONENT,
    ELEMENT_ARRAY_BUFFER,
    GLB_MAGIC,
    IES_MIME,
    TYPE_OF_WIDTH,
    TYPE_SHAPES,
)


def dump_json(doc: dict, *, compact: bool = False) -> bytes:
    """UTF-8 JSON of a glTF document (numpy scalars and arrays allowed; NaN refused)."""
    if compact:
        return json.dumps(doc, separators=(",", ":"), allow_nan=False, default=json_default).encode("utf-8")
    return json.dumps(doc, indent=1, allow_nan=False, default=json_default).encode("utf-8")


def pack_glb(doc: dict, blob: bytes) -> bytes:
    """GLB bytes of ``doc`` (whose buffer 0, if any, must be the BIN chunk) and ``blob``."""
    j = dump_json(doc, compact=True)
    j += b" " * (-len(j) % 4)
    parts = [struct.pack("<II", len(j), CHUNK_JSON), j]
    if blob:
        b = bytes(blob) + b"\x00" * (-len(blob) % 4)
        parts += [struct.pack("<II", len(b), CHUNK_BIN), b]
    body = b"".join(parts)
    return struct.pack("<4sII", GLB_MAGIC, 2, 12 + len(body)) + body


def _component_type_of(values: np.ndarray) -> int:
    dt = values.dtype
    if dt == np.float64:
        return 5126
    try:
        return DTYPE_TO_COMPONENT[dt.newbyteorder("<").str]
    except KeyError:
        raise ValueError(f"no glTF component type for dtype {dt}") from None


class BinaryWriter:
    """Appends bufferViews and accessors to a document ``doc`` whose buffer ``buffer`` is ``blob``."""

    def __init__(self, doc: dict, blob: bytearray, buffer: int = 0):
        self.doc, self.blob, self.buffer = doc, blob, buffer

    def add_buffer_view(self, data: bytes, *, target: int | None = None, byte_stride: int | None = None) -> int:
        self.blob.extend(b"\x00" * (-len(self.blob) % 4))
        bv: dict[str, Any] = {"buffer": self.buffer, "byteOffset": len(self.blob), "byteLength": len(data)}
        if byte_stride is not None:
            bv["byteStride"] = int(byte_stride)
        if target is not None:
            bv["target"] = int(target)
        self.blob.extend(data)
        views = self.doc.setdefault("bufferViews", [])
        views.append(bv)
        return len(views) - 1

    @staticmethod
    def _prep_values(values, component_type, type_) -> tuple[np.ndarray, int, str]:
        a = np.asarray(values)
        if a.ndim == 1:
            a = a[:, None]
        a = a.reshape(a.shape[0], -1)
        ct = _component_type_of(a) if component_type is None else int(component_type)
        a = np.ascontiguousarray(a, dtype=COMPONENT_DTYPES[ct])
        t = type_ or TYPE_OF_WIDTH[a.shape[1]]
        cols, rows = TYPE_SHAPES[t]
        if cols * rows != a.shape[1]:
            raise ValueError(f"values of width {a.shape[1]} do not fit accessor type {t}")
        if cols > 1 and (rows * a.dtype.itemsize) % 4:
            raise ValueError("matrices with padded columns are not written by this writer")
        return a, ct, t

    @staticmethod
    def _element_bytes(a: np.ndarray, stride: int) -> bytes:
        """Rows of ``a`` laid out ``stride`` bytes apart (zero padding)."""
        raw = a.view(np.uint8).reshape(a.shape[0], -1)
        if raw.shape[1] == stride:
            return raw.tobytes()
        out = np.zeros((a.shape[0], stride), np.uint8)
        out[:, :raw.shape[1]] = raw
        return out.tobytes()

    def add_accessor(self, values, *, component_type: int | None = None, type: str | None = None,
                     normalized: bool = False, target: int | None = None, min_max: bool = False,
                     sparse: tuple[np.ndarray, np.ndarray] | None = None, buffer_view: bool = True,
                     sparse_index_type: int | None = None) -> int:
        a, ct, t = self._prep_values(values, component_type, type)
        acc: dict[str, Any] = {"componentType": ct, "count": int(a.shape[0]), "type": t}
        if normalized:
            acc["normalized"] = True
        effective = a if buffer_view else np.zeros_like(a)
        if buffer_view:
            elem = a.shape[1] * a.dtype.itemsize
            stride = elem
            if target == ARRAY_BUFFER and elem % 4:
                stride = (elem + 3) & ~3  # vertex attributes must be 4-byte aligned
            acc["bufferView"] = self.add_buffer_view(self._element_bytes(a, stride), target=target,
                                                     byte_stride=stride if stride != elem else None)
        if sparse is not None:
            sidx = np.asarray(sparse[0]).reshape(-1)
            svals, _, _ = self._prep_values(sparse[1], ct, t)
            if sidx.size != svals.shape[0]:
                raise ValueError("sparse indices and values differ in length")
            ict = sparse_index_type or (5121 if sidx.max() < 256 else 5123 if sidx.max() < 65536 else 5125)
            ib = self.add_buffer_view(np.ascontiguousarray(sidx, COMPONENT_DTYPES[ict]).tobytes())
            vb = self.add_buffer_view(svals.tobytes())
            acc["sparse"] = {"count": int(sidx.size),
                             "indices": {"bufferView": ib, "componentType": ict},
                             "values": {"bufferView": vb}}
            if min_max:
                effective = effective.copy()
                effective[sidx] = svals
        if min_max:
            acc["min"] = [_json_number(v) for v in effective.min(axis=0)]
            acc["max"] = [_json_number(v) for v in effective.max(axis=0)]
        accessors = self.doc.setdefault("accessors", [])
        accessors.append(acc)
        return len(accessors) - 1

    def add_interleaved(self, arrays: Sequence[np.ndarray], *, component_types: Sequence[int | None] | None = None,
                        normalized: Sequence[bool] | None = None, min_max: Sequence[bool] | None = None) -> list[int]:
        prepared = [self._prep_values(v, (component_types or [None] * len(arrays))[i], None)
                    for i, v in enumerate(arrays)]
        count = prepared[0][0].shape[0]
        if any(p[0].shape[0] != count for p in prepared):
            raise ValueError("interleaved arrays differ in count")
        offsets, stride = [], 0
        for a, _, _ in prepared:
            offsets.append(stride)
            stride += (a.shape[1] * a.dtype.itemsize + 3) & ~3
        record = np.zeros((count, stride), np.uint8)
        for (a, _, _), off in zip(prepared, offsets):
            raw = a.view(np.uint8).reshape(count, -1)
            record[:, off:off + raw.shape[1]] = raw
        view = self.add_buffer_view(record.tobytes(), target=ARRAY_BUFFER, byte_stride=stride)
        out = []
        for i, ((a, ct, t), off) in enumerate(zip(prepared, offsets)):
            acc: dict[str, Any] = {"bufferView": view, "byteOffset": off, "componentType": ct,
                                   "count": int(count), "type": t}
            if normalized and normalized[i]:
                acc["normalized"] = True
            if min_max and min_max[i]:
                acc["min"] = [_json_number(v) for v in a.min(axis=0)]
                acc["max"] = [_json_number(v) for v in a.max(axis=0)]
            self.doc.setdefault("accessors", []).append(acc)
            out.append(len(self.doc["accessors"]) - 1)
        return out


def _json_number(v) -> int | float:
    return int(v) if np.issubdtype(type(v), np.integer) else float(v)


def add_used(doc: dict, name: str, required: bool = False) -> None:
    used = doc.setdefault("extensionsUsed", [])
    if name not in used:
        used.append(name)
    if required:
        req = doc.setdefault("extensionsRequired", [])
        if name not in req:
            req.append(name)


_CORE_ATTRIBUTE_TYPES = {"POSITION": {5126}, "NORMAL": {5126}, "TANGENT": {5126}}
_CORE_TEXCOORD_TYPES = {5126, 5121, 5123}


class GltfBuilder:
    """Build a glTF 2.0 document from numpy arrays and write it as ``.gltf`` or ``.glb``.

    ``builder.json`` is the document being built (tests may edit it before :meth:`write`); all
    binary data goes to one buffer, written as ``<stem>.bin``, a data URI or the GLB BIN chunk.

    Example::

        b = GltfBuilder()
        m = b.add_mesh(positions, normals, uv1=uv1, indices=tris, name="Floor")
        b.add_node(m, name="Floor")
        lamp = b.add_ies_profile(profile, embed="bufferView", name="downlight")
        b.add_node(translation=(0, 0, 2.5), light=lamp, multiplier=2.0)
        b.write("room.glb")

    Frames: positions are node-local metres; ``matrix`` arguments are (4, 4) ``parent_from_node``
    in the usual column-vector layout (written column-major); ``rotation`` is a quaternion
    (x, y, z, w).
    """

    def __init__(self, *, generator: str = "ies_bake"):
        self.json: dict[str, Any] = {"asset": {"version": "2.0", "generator": generator}}
        self._blob = bytearray()
        self._bin = BinaryWriter(self.json, self._blob)
        self._files: dict[str, bytes] = {}

    # -- low level ------------------------------------------------------------------------
    def use_extension(self, name: str, *, required: bool = False) -> None:
        """List ``name`` in ``extensionsUsed`` (and ``extensionsRequired`` when ``required``)."""
        add_used(self.json, name, required)

    def add_buffer_view(self, data: bytes, *, target: int | None = None, byte_stride: int | None = None) -> int:
        """Append raw bytes (4-byte aligned) as a bufferView; returns its index."""
        return self._bin.add_buffer_view(bytes(data), target=target, byte_stride=byte_stride)

    def add_accessor(self, values, *, component_type: int | None = None, type: str | None = None,
                     normalized: bool = False, target: int | None = None, min_max: bool = False,
                     sparse: tuple[np.ndarray, np.ndarray] | None = None, buffer_view: bool = True,
                     sparse_index_type: int | None = None) -> int:
        """Append an accessor holding ``values`` ((count,) or (count, n)); returns its index.

        component_type : 5120..5126, default from the dtype (float64 -> FLOAT). Values are stored
            as given (``normalized`` only sets the flag; pass integer codes).
        target : bufferView target; ARRAY_BUFFER elements are padded to 4 bytes (byteStride set).
        min_max : write ``min``/``max`` (of the values after sparse substitution).
        sparse : (indices (k,), values (k, n)) substituted on top of the base.
        buffer_view : False writes no bufferView: the base is zeros (``values`` gives count/type).
        """
        return self._bin.add_accessor(values, component_type=component_type, type=type, normalized=normalized,
                                      target=target, min_max=min_max, sparse=sparse, buffer_view=buffer_view,
                                      sparse_index_type=sparse_index_type)

    def add_interleaved(self, arrays: Sequence[np.ndarray], *, component_types: Sequence[int | None] | None = None,
                        normalized: Sequence[bool] | None = None, min_max: Sequence[bool] | None = None) -> list[int]:
        """Vertex attributes interleaved in one ARRAY_BUFFER bufferView (byteStride = padded record)."""
        return self._bin.add_interleaved(arrays, component_types=component_types, normalized=normalized,
                                         min_max=min_max)

    # -- meshes -----------------------------------------------------------------------------
    def add_primitive(self, positions=None, normals=None, uv0=None, uv1=None, indices=None, *,
                      mode: int = 4, attributes: Mapping[str, int] | None = None,
                      index_component_type: int | None = None, targets: Sequence[Mapping[str, int]] | None = None,
                      material: int | None = None) -> dict:
        """A primitive dict (not yet in a mesh). Arrays become new accessors; ``attributes`` maps
        semantics to existing accessor indices. positions (n, 3) metres, normals (n, 3) unit,
        uv0/uv1 (n, 2) glTF UV, indices (m, 3) or (k,) vertex indices."""
        attrs: dict[str, int] = {}
        if positions is not None:
            attrs["POSITION"] = self.add_accessor(np.asarray(positions, np.float32), target=ARRAY_BUFFER, min_max=True)
        if normals is not None:
            attrs["NORMAL"] = self.add_accessor(np.asarray(normals, np.float32), target=ARRAY_BUFFER)
        if uv0 is not None:
            attrs["TEXCOORD_0"] = self.add_accessor(np.asarray(uv0, np.float32), target=ARRAY_BUFFER)
        if uv1 is not None:
            attrs["TEXCOORD_1"] = self.add_accessor(np.asarray(uv1, np.float32), target=ARRAY_BUFFER)
        attrs.update(attributes or {})
        prim: dict[str, Any] = {"attributes": attrs, "mode": int(mode)}
        if indices is not None:
            idx = np.asarray(indices).reshape(-1)
            if index_component_type is None:
                top = int(idx.max()) if idx.size else 0
                index_component_type = 5123 if top < 65535 else 5125
            prim["indices"] = self.add_accessor(idx, component_type=index_component_type, target=ELEMENT_ARRAY_BUFFER)
        if targets:
            prim["targets"] = [dict(t) for t in targets]
        if material is not None:
            prim["material"] = int(material)
        self._note_quantization(attrs)
        return prim

    def _note_quantization(self, attrs: Mapping[str, int]) -> None:
        for sem, a in attrs.items():
            ct = self.json["accessors"][a]["componentType"]
            base = sem.split("_")[0]
            core = _CORE_ATTRIBUTE_TYPES.get(sem) or (_CORE_TEXCOORD_TYPES if base == "TEXCOORD" else None)
            if core is not None and ct not in core:
                self.use_extension("KHR_mesh_quantization", required=True)

    def add_mesh(self, positions=None, normals=None, uv0=None, uv1=None, indices=None, *,
                 name: str | None = None, mode: int = 4, primitives: Sequence[Mapping] | None = None,
                 weights: Sequence[float] | None = None, material: int | None = None) -> int:
        """Append a mesh; returns its index. Either one primitive from the array arguments (with
        ``material``, an index from :meth:`add_material`), or ``primitives``: each a primitive dict
        from :meth:`add_primitive` (has "attributes") or a dict of :meth:`add_primitive` keyword
        arguments."""
        if primitives is None:
            prims = [self.add_primitive(positions, normals, uv0, uv1, indices, mode=mode, material=material)]
        else:
            prims = [dict(p) if "attributes" in p else self.add_primitive(**p) for p in primitives]
        mesh: dict[str, Any] = {"primitives": prims}
        if name is not None:
            mesh["name"] = name
        if weights is not None:
            mesh["weights"] = [float(w) for w in weights]
        meshes = self.json.setdefault("meshes", [])
        meshes.append(mesh)
        return len(meshes) - 1

    # -- materials --------------------------------------------------------------------------
    def add_image(self, image, *, name: str | None = None) -> int:
        """Append a PNG image stored in a bufferView; returns its index. ``image``: PNG bytes, or
        an (h, w, 3 | 4) uint8 array (row 0 = top, glTF UV v = 0), encoded with Pillow."""
        if isinstance(image, (bytes, bytearray, memoryview)):
            data = bytes(image)
        else:
            import io

            from PIL import Image

            a = np.asarray(image)
            if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4):
                raise ValueError(f"image must be (h, w, 3|4) uint8, got {a.shape} {a.dtype}")
            buf = io.BytesIO()
            Image.fromarray(a, "RGB" if a.shape[2] == 3 else "RGBA").save(buf, format="PNG")
            data = buf.getvalue()
        entry: dict[str, Any] = {"bufferView": self.add_buffer_view(data), "mimeType": "image/png"}
        if name is not None:
            entry["name"] = name
        images = self.json.setdefault("images", [])
        images.append(entry)
        return len(images) - 1

    def add_material(self, base_color=(1.0, 1.0, 1.0, 1.0), *, metallic: float = 0.0, roughness: float = 1.0,
                     emissive=(0.0, 0.0, 0.0), emissive_strength: float | None = None, base_color_texture=None,
                     texcoord: int = 0, texture_transform: Mapping | None = None, sampler: Mapping | None = None,
                     name: str | None = None) -> int:
        """Append a ``pbrMetallicRoughness`` material; returns its index.

        base_color : linear RGBA ``baseColorFactor``; metallic, roughness : factors in [0, 1].
        emissive : ``emissiveFactor`` (linear RGB); emissive_strength : written as
            ``KHR_materials_emissive_strength`` when given (emitted radiance = factor x strength, nits).
        base_color_texture : PNG bytes or an (h, w, 3 | 4) uint8 sRGB array (see :meth:`add_image`),
            sampled at ``TEXCOORD_<texcoord>`` with ``texture_transform`` (a ``KHR_texture_transform``
            object: offset, rotation, scale, texCoord) and ``sampler`` (a glTF sampler object:
            wrapS, wrapT, magFilter, minFilter) when given.
        """
        pbr: dict[str, Any] = {"baseColorFactor": [float(c) for c in base_color],
                               "metallicFactor": float(metallic), "roughnessFactor": float(roughness)}
        if base_color_texture is not None:
            tex: dict[str, Any] = {"source": self.add_image(base_color_texture)}
            if sampler is not None:
                samplers = self.json.setdefault("samplers", [])
                samplers.append(dict(sampler))
                tex["sampler"] = len(samplers) - 1
            textures = self.json.setdefault("textures", [])
            textures.append(tex)
            info: dict[str, Any] = {"index": len(textures) - 1}
            if texcoord:
                info["texCoord"] = int(texcoord)
            if texture_transform is not None:
                info["extensions"] = {"KHR_texture_transform": dict(texture_transform)}
                self.use_extension("KHR_texture_transform")
            pbr["baseColorTexture"] = info
        mat: dict[str, Any] = {"pbrMetallicRoughness": pbr}
        if any(float(e) != 0.0 for e in emissive):
            mat["emissiveFactor"] = [float(e) for e in emissive]
        if emissive_strength is not None:
            mat["extensions"] = {"KHR_materials_emissive_strength": {"emissiveStrength": float(emissive_strength)}}
            self.use_extension("KHR_materials_emissive_strength")
        if name is not None:
            mat["name"] = name
        materials = self.json.setdefault("materials", [])
        materials.append(mat)
        return len(materials) - 1

    # -- nodes, scenes, lights ------------------------------------------------------------
    def add_node(self, mesh: int | None = None, *, translation=None, rotation=None, scale=None, matrix=None,
                 children: Sequence[int] | None = None, name: str | None = None, light: int | None = None,
                 multiplier: float | None = None, color=None, punctual_light: int | None = None,
                 weights: Sequence[float] | None = None, extras: Any = None) -> int:
        """Append a node; returns its index. ``light`` is an EXT_lights_ies light index (with
        optional ``multiplier`` and ``color``), ``punctual_light`` a KHR_lights_punctual index."""
        node: dict[str, Any] = {}
        if name is not None:
            node["name"] = name
        if mesh is not None:
            node["mesh"] = int(mesh)
        if matrix is not None:
            node["matrix"] = [float(v) for v in np.asarray(matrix, np.float64).reshape(4, 4).T.reshape(-1)]
        if translation is not None:
            node["translation"] = [float(v) for v in translation]
        if rotation is not None:
            node["rotation"] = [float(v) for v in rotation]
        if scale is not None:
            node["scale"] = [float(v) for v in scale]
        if children:
            node["children"] = [int(c) for c in children]
        if weights is not None:
            node["weights"] = [float(w) for w in weights]
        if light is not None:
            ext: dict[str, Any] = {"light": int(light)}
            if multiplier is not None:
                ext["multiplier"] = float(multiplier)
            if color is not None:
                ext["color"] = [float(c) for c in color]
            node.setdefault("extensions", {})["EXT_lights_ies"] = ext
            self.use_extension("EXT_lights_ies")
        if punctual_light is not None:
            node.setdefault("extensions", {})["KHR_lights_punctual"] = {"light": int(punctual_light)}
            self.use_extension("KHR_lights_punctual")
        if extras is not None:
            node["extras"] = extras
        nodes = self.json.setdefault("nodes", [])
        nodes.append(node)
        return len(nodes) - 1

    def add_scene(self, nodes: Sequence[int], *, name: str | None = None) -> int:
        """Append a scene of root ``nodes``; the first scene added becomes the default ``scene``."""
        sc: dict[str, Any] = {"nodes": [int(n) for n in nodes]}
        if name is not None:
            sc["name"] = name
        scenes = self.json.setdefault("scenes", [])
        scenes.append(sc)
        self.json.setdefault("scene", 0)
        return len(scenes) - 1

    def add_ies_profile(self, profile_or_bytes, *, embed: str = "bufferView", name: str | None = None,
                        filename: str | None = None) -> int:
        """Append an ``EXT_lights_ies`` light profile; returns its light index.

        profile_or_bytes : an :class:`~ies_bake.photometry.IESProfile` (written as LM-63-2002, also
            when it was read from a .ldt file), or the bytes/str of an LM-63 or EULUMDAT file
            (EULUMDAT is converted: EXT_lights_ies carries IES only).
        embed : "bufferView" (with mimeType), "data_uri" (base64) or "file" (``filename``, default
            ``light<i>.ies``, written beside the glTF by :meth:`write`).
        """
        data = _ies_bytes(profile_or_bytes)
        lights = self.json.setdefault("extensions", {}).setdefault("EXT_lights_ies", {}).setdefault("lights", [])
        entry: dict[str, Any] = {}
        if embed == "bufferView":
            entry = {"bufferView": self.add_buffer_view(data), "mimeType": IES_MIME}
        elif embed == "data_uri":
            entry = {"uri": f"data:{IES_MIME};base64," + base64.b64encode(data).decode("ascii")}
        elif embed == "file":
            fname = filename or f"light{len(lights)}.ies"
            self._files[fname] = data
            entry = {"uri": urllib.parse.quote(fname)}
        else:
            raise ValueError(f"embed must be 'bufferView', 'data_uri' or 'file', not {embed!r}")
        if name is not None:
            entry["name"] = name
        lights.append(entry)
        self.use_extension("EXT_lights_ies")
        return len(lights) - 1

    def add_punctual_light(self, type: str, *, intensity: float | None = None, color=None,
                           inner_cone_angle: float | None = None, outer_cone_angle: float | None = None,
                           range: float | None = None, name: str | None = None) -> int:
        """Append a ``KHR_lights_punctual`` light (type "point", "spot" or "directional");
        intensity in candela (lux for directional), cone angles in radians."""
        light: dict[str, Any] = {"type": type}
        if intensity is not None:
            light["intensity"] = float(intensity)
        if color is not None:
            light["color"] = [float(c) for c in color]
        if type == "spot":
            spot = {}
            if inner_cone_angle is not None:
                spot["innerConeAngle"] = float(inner_cone_angle)
            if outer_cone_angle is not None:
                spot["outerConeAngle"] = float(outer_cone_angle)
            light["spot"] = spot
        if range is not None:
            light["range"] = float(range)
        if name is not None:
            light["name"] = name
        lights = self.json.setdefault("extensions", {}).setdefault("KHR_lights_punctual", {}).setdefault("lights", [])
        lights.append(light)
        self.use_extension("KHR_lights_punctual")
        return len(lights) - 1

    # -- output -----------------------------------------------------------------------------
    def document(self) -> dict:
        """A copy of the document with a default scene (all root nodes) if none was added."""
        doc = copy.deepcopy(self.json)
        nodes = doc.get("nodes") or []
        if nodes and "scenes" not in doc:
            kids = {c for nd in nodes for c in nd.get("children", [])}
            doc["scenes"] = [{"nodes": [i for i in range(len(nodes)) if i not in kids]}]
            doc["scene"] = 0
        return doc

    def write(self, path: str | os.PathLike, *, embed_buffers: bool = False) -> None:
        """Write ``.glb`` (one BIN chunk) or ``.gltf`` (``<stem>.bin`` beside it, or a base64 data
        URI when ``embed_buffers``); IES files added with ``embed="file"`` are written beside it."""
        path = Path(path)
        doc = self.document()
        blob = bytes(self._blob)
        glb = path.suffix.lower() == ".glb"
        for fname, data in self._files.items():
            atomic.write_bytes(path.parent / fname, data)
        if blob:
            buf: dict[str, Any] = {"byteLength": len(blob)}
            if not glb:
                if embed_buffers:
                    buf["uri"] = "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii")
                else:
                    bin_name = path.stem + ".bin"
                    atomic.write_bytes(path.parent / bin_name, blob)
                    buf["uri"] = urllib.parse.quote(bin_name)
            doc["buffers"] = [buf]
        if glb:
            atomic.write_bytes(path, pack_glb(doc, blob))
        else:
            atomic.write_bytes(path, dump_json(doc))


def _ies_bytes(profile_or_bytes) -> bytes:
    """LM-63 bytes to embed. EXT_lights_ies carries IES only, so EULUMDAT content (bytes or str,
    told apart by content) and profiles read from .ldt files are converted (LM-63-2002)."""
    from ..photometry.eulumdat import looks_like_ldt, read_ldt
    from ..photometry.lm63_write import format_ies  # only the writer needs the IES module

    if isinstance(profile_or_bytes, str):
        profile_or_bytes = profile_or_bytes.encode("utf-8")
    if isinstance(profile_or_bytes, (bytes, bytearray, memoryview)):
        data = bytes(profile_or_bytes)
        if not looks_like_ldt(data):
            return data
        profile_or_bytes = read_ldt(data, name="EULUMDAT profile")
    return format_ies(profile_or_bytes).encode("utf-8")



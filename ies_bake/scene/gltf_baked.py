"""The baked glTF: the input asset written back with each lit node naming its lightmap (see gltf_builder)."""
from __future__ import annotations

import base64
import copy
import os
from pathlib import Path
import posixpath
from typing import Any, Iterable, Mapping
import urllib.parse

import numpy as np

from .. import atomic
from ..errors import GltfError
from .accessors import accessor_info, read_accessor
from .gltf_builder import BinaryWriter, add_used, dump_json, pack_glb
from .gltf_format import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, LIGHTMAP_EXTENSION
from .gltf_read import URI_SCHEME, GltfAsset, resolve_uri_path

# --------------------------------------------------------------------------------------------
# The baked glTF


def write_baked_gltf(asset: GltfAsset, out_path: str | os.PathLike, lightmaps: Mapping[int, Mapping[str, Any]],
                     *, embed_limit: int = 4096, reserved: Iterable[str] = ()) -> list[str]:
    """Write ``asset`` as ``out_path`` (.gltf, or .glb) with each lit node naming its lightmap.

    lightmaps : node index -> {"uri": "<instance>.exr" (a relative file path, not yet
        percent-encoded), optional "texCoord" (default ``asset.uv_set``), "units" (default "lux"),
        "encoding" (default "linear"), and any extra keys, copied}.
    embed_limit : the merged binary data is embedded as a data URI when it is at most this many
        bytes, else written as ``<stem>.bin`` beside the glTF.
    reserved : file names (relative to the output folder, ``/``-separated) that other outputs use;
        a copied image or IES file that would land on one (or on the glTF or .bin) is renamed
        ``<stem>_<k><suffix>`` instead, compared ignoring case.

    Returns the files written, relative to the glTF's folder (``/``-separated).

    See the module docstring for the ``IESBAKE_lightmap`` convention. All input buffers are merged
    into one (bufferViews rebased); external images and IES files are copied beside the output.
    """
    out_path = Path(out_path)
    out_dir = out_path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = copy.deepcopy(asset.json)
    nodes = doc.get("nodes") or []
    for node_index, info in lightmaps.items():
        if not (isinstance(node_index, (int, np.integer)) and 0 <= int(node_index) < len(nodes)):
            raise ValueError(f"lightmaps key {node_index!r} is not a node index")
        if "mesh" not in nodes[int(node_index)]:
            raise ValueError(f"node {node_index} has no mesh, so it cannot carry a lightmap")
        if not isinstance(info.get("uri"), str) or not info["uri"]:
            raise ValueError(f"lightmaps[{node_index}] needs a 'uri' string")

    blob = bytearray()
    offsets = []
    for data in asset.buffers:
        blob.extend(b"\x00" * (-len(blob) % 4))
        offsets.append(len(blob))
        blob.extend(data)
    for bv in doc.get("bufferViews") or []:
        old = int(bv.get("buffer", 0))
        bv["buffer"] = 0
        bv["byteOffset"] = offsets[old] + int(bv.get("byteOffset", 0))
    writer = BinaryWriter(doc, blob)
    _write_generated_uvs(asset, doc, writer)

    bin_name = out_path.stem + ".bin"
    copier = _ResourceCopier(asset, out_dir, {out_path.name.lower(), bin_name.lower(),
                                              *(posixpath.normpath(r).lower() for r in reserved)})
    for i, img in enumerate(doc.get("images") or []):
        if isinstance(img, dict) and "uri" in img:
            img["uri"] = copier(img["uri"], f"/images/{i}/uri")
    ies_lights = ((doc.get("extensions") or {}).get("EXT_lights_ies") or {}).get("lights") or []
    for i, light in enumerate(ies_lights):
        if isinstance(light, dict) and "uri" in light:
            light["uri"] = copier(light["uri"], f"/extensions/EXT_lights_ies/lights/{i}/uri")

    for node_index, info in lightmaps.items():
        node = nodes[int(node_index)]
        ext = {"uri": urllib.parse.quote(info["uri"]), "texCoord": int(info.get("texCoord", asset.uv_set)),
               "units": info.get("units", "lux"), "encoding": info.get("encoding", "linear")}
        for k, v in info.items():
            ext.setdefault(k, v)
        exts = node.get("extensions")
        if not isinstance(exts, dict):
            exts = node["extensions"] = {}
        exts[LIGHTMAP_EXTENSION] = ext
        extras = node.get("extras")
        if "extras" in node and not isinstance(extras, dict):
            extras = {"value": extras}
        extras = dict(extras or {})
        extras["ies_bake_lightmap"] = info["uri"]
        node["extras"] = extras
    if lightmaps:
        add_used(doc, LIGHTMAP_EXTENSION)

    glb = out_path.suffix.lower() == ".glb"
    if blob:
        buf: dict[str, Any] = {"byteLength": len(blob)}
        if not glb:
            if len(blob) <= embed_limit:
                buf["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(blob)).decode("ascii")
            else:
                atomic.write_bytes(out_dir / bin_name, bytes(blob))
                copier.written.append(bin_name)
                buf["uri"] = urllib.parse.quote(bin_name)
        doc["buffers"] = [buf]
    else:
        doc.pop("buffers", None)
    if glb:
        atomic.write_bytes(out_path, pack_glb(doc, bytes(blob)))
    else:
        atomic.write_bytes(out_path, dump_json(doc))
    return copier.written + [out_path.name]


class _ResourceCopier:
    """Copies the files URIs name beside the output; each source file is copied once."""

    def __init__(self, asset: GltfAsset, out_dir: Path, used: set[str]):
        self.asset, self.out_dir, self.used = asset, out_dir, used
        self.done: dict[str, str] = {}
        self.written: list[str] = []

    def __call__(self, uri: Any, pointer: str) -> Any:
        """The uri to write for ``uri`` (data: URIs unchanged), after copying its file."""
        asset = self.asset
        if isinstance(uri, str) and uri[:5].lower() == "data:":
            return uri
        src = resolve_uri_path(uri, path=asset.path, base_dir=asset.base_dir, allow_external=asset.allow_external,
                               pointer=pointer)
        key = os.path.realpath(src)
        if key in self.done:
            return self.done[key]
        try:
            data = src.read_bytes()
        except OSError as e:
            raise GltfError(asset.path, pointer, f"cannot read {uri!r}: {e.strerror or e}") from None
        rel = posixpath.normpath(urllib.parse.unquote(uri).replace("\\", "/"))
        inside = (not URI_SCHEME.match(uri) and not rel.startswith("/") and rel != ".."
                  and not rel.startswith("../") and not os.path.isabs(rel))
        if inside and rel.lower() not in self.used:  # same relative place: the URI string stays as it was
            new_uri, dest = uri, self.out_dir / rel
        else:
            stem, suffix = os.path.splitext(src.name)
            name, k = src.name, 0
            while name.lower() in self.used:
                k += 1
                name = f"{stem}_{k}{suffix}"
            new_uri, dest = urllib.parse.quote(name), self.out_dir / name
        self.used.add(posixpath.normpath(str(dest.relative_to(self.out_dir)).replace(os.sep, "/")).lower())
        try:
            same = dest.exists() and os.path.samefile(dest, src)
        except OSError:
            same = False
        if not same:
            atomic.write_bytes(dest, data)
            self.written.append(posixpath.normpath(str(dest.relative_to(self.out_dir)).replace(os.sep, "/")))
        self.done[key] = new_uri
        return new_uri


def _write_generated_uvs(asset: GltfAsset, doc: dict, writer: BinaryWriter) -> None:
    """Give every primitive whose lightmap UVs were generated new, vertex-split accessors."""
    uv_key = f"TEXCOORD_{asset.uv_set}"
    for mesh_index, parts in sorted(asset.generated_uvs.items()):
        prims = doc["meshes"][mesh_index]["primitives"]
        for j, part in enumerate(parts):
            if part is None:
                continue
            prim = prims[j]
            vm = np.asarray(part.vmapping, dtype=np.int64)

            def remap(acc_index: int, is_position: bool) -> int:
                info = accessor_info(asset, acc_index)
                raw = np.asarray(read_accessor(asset, acc_index, raw=True))[vm]
                return writer.add_accessor(raw, component_type=info.component_type, type=info.type,
                                           normalized=info.normalized, target=ARRAY_BUFFER, min_max=is_position)

            attrs = {sem: remap(a, sem == "POSITION") for sem, a in prim["attributes"].items()
                     if sem != uv_key}
            uv_acc = writer.add_accessor(np.asarray(part.uvs, np.float32), target=ARRAY_BUFFER)
            attrs[uv_key] = uv_acc
            for k in range(asset.uv_set):
                attrs.setdefault(f"TEXCOORD_{k}", uv_acc)
            prim["attributes"] = attrs
            if prim.get("targets"):
                prim["targets"] = [{sem: remap(a, sem == "POSITION") for sem, a in t.items()}
                                   for t in prim["targets"]]
            tris = np.asarray(part.triangles).reshape(-1)
            ct = 5123 if tris.size == 0 or int(tris.max()) < 65535 else 5125
            prim["indices"] = writer.add_accessor(tris, component_type=ct, target=ELEMENT_ARRAY_BUFFER)
            prim["mode"] = 4

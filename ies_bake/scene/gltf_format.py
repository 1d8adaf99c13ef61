"""glTF 2.0 constants shared by the reader and the writers (container magic, enums, extension names)."""
from __future__ import annotations

import numpy as np

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
IES_MIME = "application/x-ies-lm-63"
LIGHTMAP_EXTENSION = "IESBAKE_lightmap"

#: Extensions whose data ies_bake cannot decode; refused when required.
UNDECODABLE_EXTENSIONS = {
    "KHR_draco_mesh_compression": "Draco-compressed meshes",
    "EXT_meshopt_compression": "meshopt-compressed buffers",
}
#: Extensions ies_bake reads or that do not change geometry or lighting.
UNDERSTOOD_EXTENSIONS = {
    "EXT_lights_ies", "KHR_lights_punctual", "KHR_mesh_quantization", "KHR_texture_transform",
    "KHR_materials_emissive_strength", "KHR_materials_unlit", "KHR_texture_basisu",
    "EXT_texture_webp", "KHR_materials_variants", LIGHTMAP_EXTENSION,
}

COMPONENT_DTYPES = {5120: np.dtype("<i1"), 5121: np.dtype("<u1"), 5122: np.dtype("<i2"),
                    5123: np.dtype("<u2"), 5125: np.dtype("<u4"), 5126: np.dtype("<f4")}
#: accessor type -> (columns, rows); a VECn is one column of n components.
TYPE_SHAPES = {"SCALAR": (1, 1), "VEC2": (1, 2), "VEC3": (1, 3), "VEC4": (1, 4),
               "MAT2": (2, 2), "MAT3": (3, 3), "MAT4": (4, 4)}
TYPE_OF_WIDTH = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
DTYPE_TO_COMPONENT = {np.dtype(v).str: k for k, v in COMPONENT_DTYPES.items()}


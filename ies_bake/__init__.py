"""ies_bake: direct-irradiance lightmaps (lux) for glTF scenes lit by IES photometric lights.

Public API (imported lazily so that ``ies-bake ies info`` never loads OpenCL or Embree):

    read_ies, write_ies, IESProfile          -- LM-63 profiles (ies.py)
    load_scene, Scene                        -- glTF/GLB + EXT_lights_ies (scene.py)
    bake, BakeSettings, BakeResult           -- the bake (bake.py, settings.py)
    write_exr, read_exr                      -- OpenEXR lightmaps (exr.py)
    IESParseError, GltfError, BakeError      -- bad input, with file and place (errors.py)
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

from .errors import BakeError, GltfError, IESParseError, IesBakeError
from .settings import BakeSettings

# Imported eagerly (it is light: numpy only at import time) because the function shares its name
# with the module ``ies_bake.bake``: importing the module later must not shadow the function.
from .bake import BakeResult, bake, write_outputs

_LAZY = {
    "read_ies": "ies",
    "write_ies": "ies",
    "IESProfile": "ies",
    "load_scene": "scene",
    "Scene": "scene",
    "write_exr": "exr",
    "read_exr": "exr",
}

__all__ = sorted(
    ["BakeError", "GltfError", "IESParseError", "IesBakeError", "BakeSettings", "BakeResult", "bake",
     "write_outputs", "__version__", *_LAZY]
)


def __getattr__(name):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'ies_bake' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{mod}", __name__), name)

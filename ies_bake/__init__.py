"""ies_bake: irradiance lightmaps (lux) for glTF scenes lit by IES photometric lights.

The folders name the stages of the one-way data flow::

    photometry/  IES files -> IESProfile -> ProfileGrid     scene/   glTF -> Scene (arrays, lights)
    layout.py    lightmap sizes, bands, tiles               raster/  Scene instance -> Texels
    device/      OpenCL kernels + numpy twins (irradiance)  visibility.py  Embree rays
    bake.py      the stage order (the only module that knows it)
    outputs/     dilation, EXR, previews, baked glTF, report.json

Public API, every name imported lazily on first use, so that ``import ies_bake`` (and the CLI
before it has parsed its arguments) loads neither numpy nor OpenCL, Embree or matplotlib:

    read_ies, write_ies, make_profile, IESProfile  -- LM-63 profiles (photometry/)
    read_profile, write_ldt                        -- IES or EULUMDAT by content; .ldt writing
    load_scene, Scene, GltfBuilder                 -- glTF/GLB + EXT_lights_ies (scene/)
    bake, BakeSettings, BakeResult, write_outputs  -- the bake and its outputs
    write_exr, read_exr                            -- OpenEXR lightmaps (outputs/exr.py)
    relight                                        -- light groups recombined without baking again
    reuse.clear / reuse.set_enabled                -- the geometry pass kept for re-bakes (ies_bake.reuse)
    ProfileError (IESParseError, LDTParseError), GltfError, BakeError -- bad input, with file and place
"""
from __future__ import annotations

import importlib
import sys
import types

__version__ = "0.1.0"

from .errors import BakeError, GltfError, IESParseError, IesBakeError, LDTParseError, ProfileError
from .settings import BakeSettings

_LAZY = {
    "bake": "bake",
    "BakeResult": "bake",
    "read_ies": "photometry",
    "read_profile": "photometry",
    "write_ldt": "photometry",
    "write_ies": "photometry",
    "make_profile": "photometry",
    "isotropic_profile": "photometry",
    "IESProfile": "photometry",
    "load_scene": "scene",
    "Scene": "scene",
    "GltfBuilder": "scene.gltf_builder",
    "write_exr": "outputs.exr",
    "read_exr": "outputs.exr",
    "write_outputs": "outputs.write",
    "relight": "outputs.relight",
}

__all__ = sorted(
    ["BakeError", "GltfError", "IESParseError", "IesBakeError", "LDTParseError", "ProfileError", "BakeSettings", "BakeResult", "bake",
     "__version__", *_LAZY]
)


def __getattr__(name):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'ies_bake' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{mod}", __name__), name)


class _Package(types.ModuleType):
    """The function ``bake`` shares its name with the module ``ies_bake.bake``. Whoever imports
    that module first (``from .bake import ...`` anywhere, or ``ies_bake.bake`` through
    ``__getattr__``), the import system then binds the submodule on the package; this keeps the
    package attribute the function, as ``from ies_bake import bake`` promises."""

    def __setattr__(self, name, value):
        if name == "bake" and isinstance(value, types.ModuleType):
            value = value.bake
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

"""The bounce stage: Lambertian indirect light gathered after the direct pass.

- :mod:`.gather`: :func:`gather_indirect`, the bounces over every instance (physics, sampling,
  interpolation, determinism and memory in its docstring).
- :mod:`.maps`: surface maps (albedo, emission, texel areas), gather points, upsampling taps, the
  radiosity atlas.
- :mod:`.qmc`: the (0, 2)-sequence and the keys of its per-texel scrambles.
Kernels: ``kernels/bounce.cl`` (host side ``ies_bake.device.bounce``, twin ``ies_bake.device.bounce_twin``).
"""
from __future__ import annotations

__all__ = ["gather_indirect"]


def __getattr__(name):
    # the gather (and the materials and textures behind it) loads only when bounces are baked:
    # analysis.grids needs just .qmc's keys
    if name == "gather_indirect":
        from .gather import gather_indirect

        return gather_indirect
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

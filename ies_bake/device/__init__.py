"""The device stage: OpenCL kernels (``kernels/*.cl``) behind thin host wrappers, and their numpy twins.

- :mod:`.runner`: the OpenCL context, queue, built program and buffers (pooled per process).
- :mod:`.pack`: scene lights -> flat float32 arrays (:class:`LightsPack`).
- :mod:`.opencl`: :class:`OpenCLBackend`, the per-tile kernel pipeline.
- :mod:`.numpy_twin`: :class:`NumpyBackend`, the same interface in float64 numpy (``--device numpy``).
- :mod:`.limits`: pair and ray budgets and the invariants between them.
"""
from __future__ import annotations

from .pack import LightsPack, pack_lights


def make_backend(pack: LightsPack, device: str = "auto", runner=None):
    """``device == "numpy"`` gives the numpy twin, anything else an OpenCL device selector
    (``runner``: an existing Runner for it, e.g. from runner.pooled_runner)."""
    if device == "numpy":
        from .numpy_twin import NumpyBackend

        return NumpyBackend(pack)
    from .opencl import OpenCLBackend

    return OpenCLBackend(pack, device, runner=runner)


__all__ = ["LightsPack", "pack_lights", "make_backend"]

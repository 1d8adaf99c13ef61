"""No NaN or infinity ever becomes an output: lightmaps and report.json are checked before writing.

Every input is bounded (profile peaks, multipliers, coordinates), so a non-finite value here means
an input combination the bounds missed; it is reported as a :class:`~ies_bake.errors.BakeError`
naming the instance instead of being written as a lightmap that looks normal.
"""
from __future__ import annotations

import numpy as np

from ..errors import BakeError


def check_lightmap(name: str, **arrays) -> None:
    """BakeError naming instance ``name`` when any of ``arrays`` (name -> ndarray, e.g. lux and
    coverage) holds a NaN or an infinity."""
    for what, a in arrays.items():
        a = np.asarray(a)
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            bad = int(np.count_nonzero(~np.isfinite(a)))
            raise BakeError(None, f"instance {name!r}",
                            f"the {what} has {bad} non-finite values (NaN or infinity); a light's intensity "
                            "times its multiplier overflows float32 lux")


def check_result(result) -> None:
    """Check every instance's arrays (irradiance, coverage, layers) of a bake result."""
    for r in result.instances:
        if r.irradiance is None:  # written and checked while the bake ran (LightmapWriter)
            continue
        layers = {f"layer {k!r}": v for k, v in (r.layers or {}).items()}
        check_lightmap(r.name, irradiance=r.irradiance, coverage=r.coverage, **layers)

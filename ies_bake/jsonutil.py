"""The one JSON encoding of ies_bake's records (reports, EXR attributes, glTF documents)."""
from __future__ import annotations

import os

import numpy as np


def json_default(o):
    """``json.dumps(default=...)`` for numpy scalars and arrays and paths; anything else is refused
    (TypeError), so no object is ever written as its repr."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")

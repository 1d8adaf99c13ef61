"""The one JSON encoding of ies_bake's records (reports, EXR attributes, glTF documents).

numpy is not imported here: the CLI prints JSON before anything has loaded it, and an object of
a type numpy defines cannot exist before numpy is loaded."""
from __future__ import annotations

import json
import os
import sys

from .errors import BakeError


def json_default(o):
    """``json.dumps(default=...)`` for numpy scalars and arrays and paths; anything else is refused
    (TypeError), so no object is ever written as its repr."""
    np = sys.modules.get("numpy")
    if np is not None:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def dumps(report: dict, path=None) -> str:
    """``json.dumps(report, indent=2)`` that refuses NaN and infinity (JSON has neither; a bare
    ``NaN`` breaks every strict reader) with a BakeError naming ``path``."""
    try:
        return json.dumps(report, indent=2, allow_nan=False)
    except ValueError as e:
        raise BakeError(None if path is None else str(path), None,
                        f"the report holds a non-finite number ({e}); nothing was written") from None

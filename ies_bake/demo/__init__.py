"""The built-in demo: a furnished room with seven luminaires and six IES profiles (``ies-bake demo``).

:mod:`.room` builds the glTF and runs the bake; :mod:`.profiles` makes the demo's IES files.
"""
from __future__ import annotations

from .room import LUMINAIRES, TABLE_CENTER, build_demo_scene, run_demo

__all__ = ["LUMINAIRES", "TABLE_CENTER", "build_demo_scene", "run_demo"]

"""Photometric profiles: the first stage of the data flow (files -> :class:`IESProfile`).

One :class:`IESProfile` per file. It keeps the file's numbers exactly as written (angles in degrees,
candela before any factor) and evaluates them on demand:

* :meth:`IESProfile.intensity` -- candela towards unit directions of the glTF *light frame*
  (photometric (0, 0) is light-space -Z), with every symmetry unfolded to the whole sphere and
  bilinear interpolation (:func:`light_from_photometric` for the frame, :mod:`.unfold` for the
  interpolant).
* :meth:`IESProfile.total_flux` -- lumens, the exact integral of that same interpolant.
* :meth:`IESProfile.to_grid` -- the kernel-ready octahedral :class:`ProfileGrid`.

Modules: :mod:`.profile` (the record, :func:`make_profile`), :mod:`.lm63_read` (parse),
:mod:`.lm63_write` (:func:`format_ies`, :func:`write_ies`), :mod:`.frames` (the photometric
convention), :mod:`.unfold` (symmetry, interpolant, flux), :mod:`.grid` (octahedral resampling),
:mod:`.validate` (in-memory checks), :mod:`.report` (``ies info`` text, JSON and polar plot).

Versions read: LM-63-1986 (no version line), -1991 (``IESNA91``), -1995, -2002 and -2019, plus the
non-standard first lines real files carry (``IESNA95``, free-text label lines). Written: -1995, -2002
and -2019. Every malformed input raises :class:`~ies_bake.errors.IESParseError` with the file, the
1-based line and the reason.
"""
from __future__ import annotations

from .constants import FILE_GENERATION_TYPES, VERSIONS
from .frames import light_from_photometric, photometric_from_light
from .grid import ProfileGrid, direction_from_octahedral, octahedral_from_direction
from .lm63_read import read_ies
from .lm63_write import format_ies, write_ies
from .profile import IESProfile, TiltData, isotropic_profile, make_profile

__all__ = ["VERSIONS", "FILE_GENERATION_TYPES", "TiltData", "IESProfile", "ProfileGrid", "read_ies", "write_ies",
           "format_ies", "make_profile", "isotropic_profile", "photometric_from_light", "light_from_photometric",
           "octahedral_from_direction", "direction_from_octahedral"]

"""Photometric profiles: the first stage of the data flow (files -> :class:`IESProfile`).

One :class:`IESProfile` per file. It keeps the file's numbers exactly as written (angles in degrees,
candela before any factor) and evaluates them on demand:

* :meth:`IESProfile.intensity` -- candela towards unit directions of the glTF *light frame*
  (photometric (0, 0) is light-space -Z), with every symmetry unfolded to the whole sphere and
  bilinear interpolation (:func:`light_from_photometric` for the frame, :mod:`.unfold` for the
  interpolant).
* :meth:`IESProfile.total_flux` -- lumens, the exact integral of that same interpolant.
* :meth:`IESProfile.to_grid` -- the kernel-ready octahedral :class:`ProfileGrid`.

EULUMDAT (.ldt) files read into the same record (Type C, C planes = H, gamma = V) and write back
(:mod:`.eulumdat`); :func:`read_profile` picks the format from the content, not the name.
:mod:`.sanity` words the warnings for physically impossible tables (varying poles, negative
candela, stated lumens off the integral).

Modules: :mod:`.profile` (the record, :func:`make_profile`), :mod:`.lm63_read` (parse),
:mod:`.lm63_write` (:func:`format_ies`, :func:`write_ies`), :mod:`.frames` (the photometric
convention), :mod:`.unfold` (symmetry, interpolant, flux), :mod:`.grid` (octahedral resampling),
:mod:`.validate` (in-memory checks), :mod:`.report` (``ies info`` text, JSON and polar plot).

Versions read: LM-63-1986 (no version line), -1991 (``IESNA91``), -1995, -2002 and -2019, plus the
non-standard first lines real files carry (``IESNA95``, free-text label lines). Written: -1995, -2002
and -2019. Every malformed input raises :class:`~ies_bake.errors.IESParseError` with the file, the
1-based line and the reason (EULUMDAT: :class:`~ies_bake.errors.LDTParseError`; both are
:class:`~ies_bake.errors.ProfileError`).
"""
from __future__ import annotations

from ..guards import DEFAULT_MAX_IES_VALUES
from .constants import FILE_GENERATION_TYPES, VERSIONS
from .eulumdat import format_ldt, looks_like_ldt, read_ldt, write_ldt
from .frames import light_from_photometric, photometric_from_light
from .grid import ProfileGrid, direction_from_octahedral, octahedral_from_direction
from .lm63_read import read_ies
from .lm63_write import format_ies, write_ies
from .profile import IESProfile, TiltData, isotropic_profile, make_profile
from .sanity import profile_warnings
from .source import profile_bytes

__all__ = ["VERSIONS", "FILE_GENERATION_TYPES", "TiltData", "IESProfile", "ProfileGrid", "read_ies", "write_ies",
           "format_ies", "make_profile", "read_profile", "read_ldt", "write_ldt", "format_ldt", "profile_warnings", "isotropic_profile", "photometric_from_light", "light_from_photometric",
           "octahedral_from_direction", "direction_from_octahedral"]


def read_profile(source, *, name: str | None = None, max_values: int = DEFAULT_MAX_IES_VALUES) -> IESProfile:
    """Read an IES LM-63 or a EULUMDAT file, told apart by the content (the name only for a
    ``.ldt`` file too broken to tell, which is read as EULUMDAT).

    source : path (str or os.PathLike) or the file's bytes; name, max_values : as for
    :func:`read_ies`. Returns an :class:`IESProfile` (``source_format`` says which); raises
    ProfileError (IESParseError or LDTParseError) with the file, line and reason.
    """
    data, label = profile_bytes(source, name, max_values)
    # a .ldt whose header lines 2-7 are not all numbers is a broken EULUMDAT file, not an IES
    # one, unless it has IES's TILT= line: read it as EULUMDAT so the error names the bad line
    named_ldt = str(label or "").lower().endswith(".ldt") and b"TILT" not in data[:1 << 16].upper()
    reader = read_ldt if looks_like_ldt(data) or named_ldt else read_ies
    return reader(data, name=label, max_values=max_values)

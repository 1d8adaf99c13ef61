"""``EXT_lights_ies`` and ``KHR_lights_punctual`` -> :class:`Light` records (frames, profiles, colour)."""
from __future__ import annotations

import math
import urllib.parse

import numpy as np

from ..errors import GltfError, IESParseError
from ..guards import ies_byte_limit
from ..photometry.constants import MAX_CANDELA
from ..photometry.lm63_read import read_ies
from ..photometry.profile import IESProfile, isotropic_profile, make_profile
from .accessors import buffer_view_bytes
from .gltf_format import IES_MIME
from .gltf_read import GltfAsset, as_object, get_index, get_list, get_number, get_numbers

#: Penumbra samples of a KHR spot profile (interpolation error ~ 1 / (4 N^2) of the intensity).
SPOT_PENUMBRA_SAMPLES = 64

# --------------------------------------------------------------------------------------------
# Lights


def light_rotation(linear: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(world_from_light (3, 3) float64 rotation, mirrored)`` of a node's world 3x3.

    The polar decomposition's orthogonal factor R = U V^T (SVD) removes scale and shear. If it is a
    reflection (det < 0), returns R @ diag(-1, 1, 1): -Z (aim) and +Y follow the node, X flips.
    """
    u, _, vt = np.linalg.svd(np.asarray(linear, dtype=np.float64))
    r = u @ vt
    mirrored = bool(np.linalg.det(r) < 0)
    if mirrored:
        r = r @ np.diag([-1.0, 1.0, 1.0])
    return r, mirrored


def ies_profile(asset: GltfAsset, i: int, warnings: list[str]) -> IESProfile:
    path = asset.path
    ptr = f"/extensions/EXT_lights_ies/lights/{i}"
    entry = as_object(path, asset.json["extensions"]["EXT_lights_ies"]["lights"][i], ptr)
    has_uri, has_view = "uri" in entry, "bufferView" in entry
    if has_uri and has_view:
        raise GltfError(path, ptr, "defines both 'uri' and 'bufferView'; exactly one is allowed")
    if not (has_uri or has_view):
        raise GltfError(path, ptr, "defines neither 'uri' nor 'bufferView'; exactly one is required")
    if has_view and "mimeType" not in entry:
        raise GltfError(path, ptr + "/mimeType", f"required with bufferView (must be {IES_MIME!r})")
    if "mimeType" in entry and entry["mimeType"] != IES_MIME:
        raise GltfError(path, ptr + "/mimeType", f"must be {IES_MIME!r}, found {entry['mimeType']!r}")
    if has_view:
        k = get_index(path, asset.json, entry, "bufferView", ptr, "bufferViews")
        data = buffer_view_bytes(asset, k, ptr + "/bufferView")
        label = f"bufferView {k}"
    else:
        uri = entry["uri"]
        data = asset.read_uri(uri, ptr + "/uri", max_bytes=ies_byte_limit(asset.limits.max_ies_values) + 1)
        label = "data URI" if uri[:5].lower() == "data:" else urllib.parse.unquote(uri)
    try:
        profile = read_ies(data, name=label, max_values=asset.limits.max_ies_values)
    except IESParseError as e:
        where = f" line {e.line}" if e.line is not None else ""
        raise GltfError(path, ptr, f"IES profile {label!r}{where}: {e.reason}") from None
    warnings.extend(f"{ptr}: {w}" for w in profile.warnings)
    return profile


def check_multiplier(path, pointer: str, multiplier: float, profile: IESProfile) -> None:
    """GltfError at ``pointer``/multiplier when the node's ``multiplier`` times the profile's peak
    intensity exceeds MAX_CANDELA (1e15 cd): beyond that the float32 lux overflow to infinity."""
    peak = float(np.max(profile.candela)) * profile.scale if profile.candela.size else 0.0
    if not (multiplier * peak <= MAX_CANDELA):
        raise GltfError(path, pointer + "/multiplier", f"multiplier {multiplier:g} x peak intensity {peak:g} cd "
                                                       f"is not plausible (limit {MAX_CANDELA:g} cd)")


def spot_profile(intensity: float, inner: float, outer: float, *, name: str | None = None) -> IESProfile:
    """Type C rotationally symmetric profile of a KHR_lights_punctual spot.

    intensity : candela on the axis; inner, outer : cone angles in radians (0 <= inner < outer <= pi/2).
    I(theta) = intensity * clamp((cos theta - cos outer) * s, 0, 1)^2, s = 1 / max(1e-3, cos inner - cos outer),
    sampled at 0, every (outer - inner) / SPOT_PENUMBRA_SAMPLES from inner to outer, and 180 degrees.
    """
    ci, co = math.cos(inner), math.cos(outer)
    s = 1.0 / max(1e-3, ci - co)
    edge = np.linspace(inner, outer, SPOT_PENUMBRA_SAMPLES + 1)
    theta = np.unique(np.concatenate([[0.0], edge, [math.pi]]))
    t = np.clip((np.cos(theta) - co) * s, 0.0, 1.0)
    cd = float(intensity) * t * t
    cd[theta >= outer] = 0.0  # exactly zero past the cone, whatever cos rounding does
    return make_profile(np.degrees(theta), [0.0], cd[None, :], name=name,
                        keywords=[("TEST", "KHR_lights_punctual spot"), ("_INNER_CONE_RAD", repr(float(inner))),
                                  ("_OUTER_CONE_RAD", repr(float(outer)))])


def light_color(path, obj: dict, ptr: str, warnings: list[str]) -> np.ndarray:
    """The ``color`` of a light object, (3,) float64 linear RGB in [0, 1] (default white).

    Both EXT_lights_ies and KHR_lights_punctual define the colour as a per-channel factor in
    [0, 1]; components outside are clamped to it (as the specs say) and a warning names the
    pointer, so a colour never changes a light's energy silently."""
    raw = get_numbers(path, obj, "color", ptr, 3, np.ones(3))
    color = np.clip(raw, 0.0, 1.0)
    if not np.array_equal(color, raw):
        warnings.append(f"{ptr}/color: {[float(c) for c in raw]} clamped to [0, 1] as the spec says; "
                        "use the multiplier (EXT_lights_ies) or intensity for brighter lights")
    return color


def punctual_profile(asset: GltfAsset, i: int, warnings: list[str]):
    """(profile or None for skipped lights, color (3,), multiplier) of KHR_lights_punctual light i."""
    path = asset.path
    ptr = f"/extensions/KHR_lights_punctual/lights/{i}"
    entry = as_object(path, asset.json["extensions"]["KHR_lights_punctual"]["lights"][i], ptr)
    kind = entry.get("type")
    if "type" not in entry:
        raise GltfError(path, ptr + "/type", "required property is missing")
    if kind not in ("point", "spot", "directional"):
        raise GltfError(path, ptr + "/type", f"unknown light type {kind!r}")
    intensity = get_number(path, entry, "intensity", ptr, 1.0, minimum=0.0)
    color = light_color(path, entry, ptr, warnings)
    multiplier = 1.0
    if not (intensity <= MAX_CANDELA):
        raise GltfError(path, ptr + "/intensity", f"peak intensity {intensity:g} cd "
                                                  f"is not plausible (limit {MAX_CANDELA:g} cd)")
    if "range" in entry:
        rng = get_number(path, entry, "range", ptr)
        if rng <= 0:
            raise GltfError(path, ptr + "/range", f"must be > 0, found {rng}")
        warnings.append(f"{ptr}/range: ignored; ies_bake keeps the physical inverse-square falloff")
    if kind == "directional":
        warnings.append(f"{ptr}: directional lights are not supported (ies_bake bakes point sources); skipped")
        return None, color, multiplier
    if kind == "point":
        return _profile_at(path, ptr, lambda: isotropic_profile(intensity)), color, multiplier
    sptr = ptr + "/spot"
    spot = as_object(path, entry.get("spot", {}), sptr)
    inner = get_number(path, spot, "innerConeAngle", sptr, 0.0, minimum=0.0)
    outer = get_number(path, spot, "outerConeAngle", sptr, math.pi / 4)
    if not (inner < outer):
        raise GltfError(path, sptr + "/innerConeAngle", f"must be less than outerConeAngle ({inner} >= {outer})")
    if not (0.0 < outer <= math.pi / 2 + 1e-9):
        raise GltfError(path, sptr + "/outerConeAngle", f"must be in (0, pi/2], found {outer}")
    profile = _profile_at(path, ptr, lambda: spot_profile(intensity, inner, min(outer, math.pi / 2),
                                                         name=f"KHR_lights_punctual light {i}"))
    return profile, color, multiplier


def _profile_at(path, ptr: str, make) -> IESProfile:
    """``make()``, with a profile error re-raised at the light's file and JSON pointer."""
    try:
        return make()
    except IESParseError as e:
        raise GltfError(path, ptr, e.reason) from None


def light_list(asset: GltfAsset, ext: str) -> list:
    top = asset.json.get("extensions")
    if not isinstance(top, dict) or ext not in top:
        return []
    block = as_object(asset.path, top[ext], f"/extensions/{ext}")
    return get_list(asset.path, block, "lights", f"/extensions/{ext}", default=[])




def light_group(path, node: dict, nptr: str) -> str | None:
    """The light node's ``extras.light_group``: a non-empty string (its light group, see
    :mod:`ies_bake.scene.groups`), or None when absent. ``extras`` that is not an object carries
    no group (glTF leaves extras free); a ``light_group`` that is not a non-empty string is a
    GltfError at its JSON pointer."""
    extras = node.get("extras")
    if not isinstance(extras, dict) or "light_group" not in extras:
        return None
    g = extras["light_group"]
    if not isinstance(g, str) or not g.strip():
        raise GltfError(path, nptr + "/extras/light_group", f"must be a non-empty string, found {g!r}")
    return g

"""Light groups: which lights are switched and dimmed together (``--light-groups``).

Light is linear in every light's strength, bounces included, so a bake that stores each group's
share of the lightmap (EXR layers ``group.<name>.R/G/B``) can be relit later by any factor per
group without baking again (:func:`ies_bake.relight`).

Modes (``BakeSettings.light_groups``):

- ``None`` (default): ``"extras"`` when any light node has ``extras.light_group``, else no groups.
- ``"extras"``: the light node's ``extras.light_group`` string; lights without one form the group
  ``ungrouped``.
- ``"by-profile"``: one group per distinct profile, named by the profile's file stem
  (``profiles/downlight.ies`` -> ``downlight``) or its name (``bufferView 3`` -> ``bufferView_3``).
- ``"by-node"``: one group per light node, named by the node's ``name``, else ``node<index>``.
- ``"none"``: no groups, whatever the extras say.

Every light belongs to exactly one group, so the groups' layers sum to the total (to float32
rounding). With bounces, light emitted by emissive surfaces is the group ``emissive``.

Names are safe as EXR layer names and depend only on the raw names: NFKD-folded to ASCII, every
run of characters outside ``A-Z a-z 0-9 _ -`` replaced by one ``_``, ``_`` trimmed from both ends,
cut to 48 characters; an empty result takes the fallback (``group<k>``). Groups are ordered by
their first light in the scene's light order (the node walk); a name already taken (ignoring
case; ``emissive`` is always taken) gets ``_2``, ``_3``, ... in that order.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import PurePosixPath
import re
import unicodedata
import urllib.parse

import numpy as np

from ..errors import BakeError

MODES = ("extras", "by-profile", "by-node", "none")
#: The group of the light emitted by emissive surfaces (it only exists with bounces).
EMISSIVE = "emissive"
#: The group of lights without ``extras.light_group`` in the ``extras`` mode.
UNGROUPED = "ungrouped"
_MAX_NAME = 48
_UNSAFE = re.compile(r"[^A-Za-z0-9_\-]+")


def group_name(raw, fallback: str) -> str:
    """``raw`` made safe as an EXR layer name (the module's rule), or ``fallback`` if nothing is left."""
    s = raw if isinstance(raw, str) else ""
    s = unicodedata.normalize("NFKD", s).encode("ascii", "ignore").decode("ascii")
    s = _UNSAFE.sub("_", s).strip("_")[:_MAX_NAME].strip("_")
    return s or fallback


@dataclass(frozen=True)
class LightGroups:
    """The light groups of a bake.

    mode : the mode that made them (``extras``, ``by-profile``, ``by-node``)
    names : group names, in order (safe EXR layer names, distinct ignoring case)
    of_light : (len(scene.lights),) int64, each light's index into ``names``
    """

    mode: str
    names: tuple
    of_light: np.ndarray

    @property
    def count(self) -> int:
        return len(self.names)

    def members(self, pack) -> tuple[np.ndarray, np.ndarray]:
        """The packed lights of each group, for the device's ``accumulate_groups``: (start (G+1,)
        int32, lights (n,) int32 indices into the pack), group g's lights being
        ``lights[start[g]:start[g+1]]`` in pack order (so each group sums in the total's order)."""
        g = self.of_light[np.asarray(pack.source_index, np.int64)] if len(pack.source_index) else np.zeros(0, np.int64)
        order = np.argsort(g, kind="stable").astype(np.int32)
        start = np.searchsorted(g[order], np.arange(self.count + 1)).astype(np.int32)
        return start, order

    def entries(self, scene, light_entries: list, emissive: bool = False) -> list:
        """The report's ``light_groups``: [{name, lights (names), flux_lm (emitted, the sum of
        the lights' ``emitted_flux_lm``), source}] in group order, then the ``emissive`` group
        (lights [], flux_lm None) when ``emissive`` (the bounces found emissive surfaces)."""
        out = []
        for k, name in enumerate(self.names):
            idx = np.flatnonzero(self.of_light == k)
            out.append({"name": name, "lights": [scene.lights[i].name for i in idx],
                        "flux_lm": float(sum(light_entries[i]["emitted_flux_lm"] for i in idx)),
                        "source": self.mode})
        if emissive:
            out.append({"name": EMISSIVE, "lights": [], "flux_lm": None, "source": "emission"})
        return out


#: Host bytes per texel per group on top of the total's: the raw and the dilated share (float32
#: RGB each), and with bounces its radiosity map and atlas, its E_k and its running sum.
GROUP_BYTES_PER_TEXEL, GROUP_BOUNCE_BYTES_PER_TEXEL = 24, 64


def check_groups(scene, groups: LightGroups, settings, sizes=()) -> None:
    """BakeError before anything is baked when ``groups`` cannot be delivered: more groups than
    the viewer mixes while it is written (one more is counted for ``emissive`` with bounces), or
    lightmaps (``sizes``: (W, H) each) whose group layers with the total's would not fit
    ``settings.max_lightmap_mb``."""
    from ..guards import LIGHTMAP_BYTES_PER_TEXEL, MIB
    from ..outputs.viewer import MAX_GROUPS

    where = getattr(scene, "path", None)
    n = groups.count + (settings.bounces > 0)
    if settings.viewer and n > MAX_GROUPS:
        raise BakeError(where, "--light-groups", f"{n} light groups{' (with emissive)' if settings.bounces else ''}; "
                        f"the viewer mixes at most {MAX_GROUPS}: pass --no-viewer, or group the lights more coarsely")
    texels = sum(w * h for w, h in sizes)
    per = GROUP_BYTES_PER_TEXEL + (GROUP_BOUNCE_BYTES_PER_TEXEL if settings.bounces else 0)
    need = texels * (LIGHTMAP_BYTES_PER_TEXEL + n * per)
    if need > settings.max_lightmap_mb * MIB:
        raise BakeError(where, "--light-groups", f"{n} light groups over {texels:,} texels need about "
                        f"{need / MIB:,.0f} MiB, over the budget of {settings.max_lightmap_mb} MiB; use fewer "
                        "groups, lower --resolution / --texel-density or raise --max-lightmap-mb")


def profile_label(doc: dict, light) -> str | None:
    """A profile's group name before sanitising: the stem of its file (EXT_lights_ies ``uri``),
    else the EXT_lights_ies entry's ``name``, else the profile's own label."""
    ext = (doc.get("extensions") or {}).get("EXT_lights_ies") if isinstance(doc, dict) else None
    entries = ext.get("lights") if isinstance(ext, dict) else None
    if light.index >= 0 and isinstance(entries, list) and light.index < len(entries) \
            and isinstance(entries[light.index], dict):
        entry = entries[light.index]
        uri = entry.get("uri")
        if isinstance(uri, str) and not uri[:5].lower() == "data:":
            return PurePosixPath(urllib.parse.unquote(uri)).stem
        if isinstance(entry.get("name"), str):
            return entry["name"]
    label = getattr(light.profile, "path", None)
    return PurePosixPath(str(label)).stem if label else None


def light_groups(scene, mode: str | None) -> LightGroups | None:
    """The :class:`LightGroups` of ``scene`` in ``mode`` (module docstring), or None for none."""
    lights = scene.lights
    if mode is None:
        mode = "extras" if any(getattr(l, "group", None) is not None for l in lights) else "none"
    if mode not in MODES:
        raise BakeError(None, "--light-groups", f"must be one of {', '.join(MODES)}, got {mode!r}")
    if mode == "none" or not lights:
        return None
    keys, raws = [], []
    doc = getattr(getattr(scene, "asset", None), "json", None) or {}
    nodes = doc.get("nodes") if isinstance(doc, dict) else None
    for l in lights:
        if mode == "extras":
            key = raw = l.group if l.group is not None else UNGROUPED
            if l.group is None:
                key = (UNGROUPED,)          # never the same group as a light whose extras say "ungrouped"
        elif mode == "by-profile":
            key = l.profile_key
            raw = profile_label(doc, l)
        else:
            key = l.node if l.node >= 0 else ("light", l.name)
            node = nodes[l.node] if isinstance(nodes, list) and 0 <= l.node < len(nodes) else None
            raw = node.get("name") if isinstance(node, dict) else None
            if raw is None:
                raw = f"node{l.node}" if l.node >= 0 else l.name
        keys.append(key)
        raws.append(raw)
    index: dict = {}
    names: list[str] = []
    taken = {EMISSIVE}
    of_light = np.zeros(len(lights), np.int64)
    for i, (key, raw) in enumerate(zip(keys, raws)):
        if key not in index:
            base = group_name(raw, f"group{len(names)}")
            name, n = base, 1
            while name.lower() in taken:
                n += 1
                name = f"{base}_{n}"
            taken.add(name.lower())
            index[key] = len(names)
            names.append(name)
        of_light[i] = index[key]
    return LightGroups(mode, tuple(names), of_light)

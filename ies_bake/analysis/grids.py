"""Calculation grids: virtual surfaces of points where illuminance is computed, not meshes.

A grid is a rectangle of rows x cols points in world metres (glTF frame, +Y up)::

    p(i, j) = origin + j su u + i sv v        i = 0..rows-1, j = 0..cols-1

with unit axes u, v, spacings su, sv (m) and a unit normal n (the side the illuminance is
measured on; any direction, e.g. tilted for a sloped desk). Every point gets the direct illuminance on a surface
facing n there, E = sum_l V I_l(w) m_l c_l max(0, n . d) / r^2 (lux per channel), shadowed by
all geometry. Grids come from:

- ``--work-plane H``: ``work_plane``, horizontal at world height H (normal +Y) over the scene's
  X/Z bounds inset by ``--grid-border B``, points every ``--grid-spacing S``, centred in the
  inset rectangle (both edges get a point when its side is a multiple of S);
- ``--grids grids.json``: ``{"grids": [{"name": "desk", "origin": [x, y, z], "u": [1, 0, 0],
  "v": [0, 0, -1], "size": [Lu, Lv], "spacing": 0.1 or [su, sv], "normal": [0, 1, 0]}]}``,
  size in metres (points along u: floor(Lu / su) + 1), or ``"cols"`` / ``"rows"`` instead of
  ``size``; ``spacing`` defaults to ``--grid-spacing``; ``normal`` is required.

Evaluation reuses the bake's per-tile device pipeline on the grid points (one sample per
"texel"): load_samples, contribution, cull, block_rays + Embree occlusion, accumulate. There is
no buried-sample test (a virtual surface may lie inside furniture on purpose: its points are then
shadowed, as a light meter there would be). Ray origins are offset by each point's floating-point
error bound (visibility.position_error with the larger of the point's and the scene's coordinate
magnitude: the point may lie on any triangle) or ``--shadow-bias``.

Bounced light (``--bounces N``): every grid point is gathered like a texel, at every bounce k,
with the same cosine-weighted QMC gather over the hemisphere of its normal against bounce k's
radiosity atlas (indirect.gather: B_{k-1} = rho E_{k-1}, plus pi L_e at k = 1), so it sees N
bounces as a texel does; its rays are keyed by (:data:`GRID_KEY` + grid index, point index).
A grid then holds direct + indirect (``rgb``, ``lux``) and each part (``direct``, ``indirect``);
report.json ``grids[].light`` says ``"direct"`` or ``"direct+indirect"``.

On a Dask cluster the points are split into chunks run as tasks (ies_bake.distributed) by the
same :func:`evaluate` and gather code: a point's value does not depend on its chunk.
"""
from __future__ import annotations

from dataclasses import dataclass
import json
import math
import re

import numpy as np

from ..device.limits import PAIR_BUDGET, RAY_BATCH
from ..errors import BakeError
from ..indirect.qmc import point_keys
from .stats import illuminance

WORK_PLANE = "work_plane"
#: gather-key ids of grid points: GRID_KEY + grid index (instances use 2 i and 2 i + 1)
GRID_KEY = 0x47520000
#: points of one grid at most (a 2000 x 2000 m floor at 1 m): bounds memory, catches unit slips
MAX_POINTS = 4_000_000
_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}$")


@dataclass(frozen=True)
class GridSpec:
    """A calculation grid (module docstring): world metres, unit vectors, metres."""

    name: str
    origin: tuple       # (3,) world metres, point (0, 0)
    u: tuple            # (3,) unit, along the columns
    v: tuple            # (3,) unit, along the rows
    spacing: tuple      # (su, sv) metres
    cols: int
    rows: int
    normal: tuple       # (3,) unit

    def points(self) -> np.ndarray:
        """(rows, cols, 3) float64 world metres."""
        o, u, v = (np.asarray(a, np.float64) for a in (self.origin, self.u, self.v))
        j = np.arange(self.cols, dtype=np.float64) * self.spacing[0]
        i = np.arange(self.rows, dtype=np.float64) * self.spacing[1]
        return o + i[:, None, None] * v + j[None, :, None] * u


@dataclass
class Grid:
    """A grid's result. rgb : (rows, cols, 3) float32 lux per channel (direct + indirect with
    bounces); lux : (rows, cols) float64 photopic lux of rgb (stats.illuminance); points :
    (rows, cols, 3) float64 world metres. With bounces, direct / indirect : (rows, cols, 3)
    float32 lux per channel, the two parts of rgb, and indirect_error_rms_rel the RMS standard
    error of the gathered indirect (from the two half-estimates) over its mean; else None."""

    spec: GridSpec
    rgb: np.ndarray
    lux: np.ndarray
    points: np.ndarray
    direct: np.ndarray | None = None
    indirect: np.ndarray | None = None
    indirect_error_rms_rel: float | None = None

    def entry(self) -> dict:
        """report.json ``grids[]`` entry: U0 = Emin / Eavg, Ud = Emin / Emax (0 when dark),
        ``points_dark`` the points reading exactly 0 lx (see :meth:`warning`); with bounces also
        ``lux_avg_direct``, ``lux_avg_indirect`` and ``indirect_error_rms_rel``."""
        s, e = self.spec, self.lux
        avg, lo, hi = float(e.mean()), float(e.min()), float(e.max())
        out = {"name": s.name, "origin": list(s.origin), "u": list(s.u), "v": list(s.v),
               "normal": list(s.normal), "spacing": list(s.spacing), "rows": s.rows, "cols": s.cols,
               "lux_avg": avg, "lux_min": lo, "lux_max": hi,
               "u0": lo / avg if avg > 0 else 0.0, "ud": lo / hi if hi > 0 else 0.0,
               "light": "direct" if self.indirect is None else "direct+indirect",
               "points_dark": int(np.count_nonzero(e == 0.0))}
        if self.indirect is not None:
            out.update(lux_avg_direct=float(illuminance(self.direct).mean()),
                       lux_avg_indirect=float(illuminance(self.indirect).mean()),
                       indirect_error_rms_rel=self.indirect_error_rms_rel)
        return out


    def warning(self) -> str | None:
        """A line for report.json ``warnings`` when some points read exactly 0 lx while the grid
        is lit: typically points inside furniture or under a solid object (a light meter there
        reads 0), which set Emin, U0 and Ud to 0. They stay in the statistics, as measured."""
        dark = int(np.count_nonzero(self.lux == 0.0))
        if not dark or not float(self.lux.max()) > 0:
            return None
        return (f"grid {self.spec.name!r}: {dark} of {self.lux.size} points read 0 lx (inside or under solid "
                "geometry?), which sets its Emin, U0 and Ud to 0; move or resize the grid to leave them out")


class GridGather:
    """Every grid's points as gather points of the bounces (indirect.gather_indirect's
    ``points``): pos (n, 3) float32 scene frame metres, geo (n, 3) float32 unit normals, keys
    (n,) uint32, the grids' points one after the other in row-major order. :meth:`add` sums each
    bounce's records: indirect (n, 3) float64 lux, var (n,) float64 lux^2 (squared standard error)."""

    def __init__(self, scene, specs: list):
        origin = np.asarray(getattr(scene, "origin", np.zeros(3)), np.float64)
        pts = [s.points().reshape(-1, 3) for s in specs]
        self.sizes = [p.shape[0] for p in pts]
        n = sum(self.sizes)
        self.pos = (np.concatenate(pts) - origin).astype(np.float32) if pts else np.zeros((0, 3), np.float32)
        self.geo = (np.concatenate([np.broadcast_to(np.asarray(s.normal, np.float32), p.shape)
                                    for s, p in zip(specs, pts)]) if pts else np.zeros((0, 3), np.float32))
        self.keys = (np.concatenate([point_keys(GRID_KEY + g, np.arange(m)) for g, m in enumerate(self.sizes)])
                     if pts else np.zeros(0, np.uint32))
        self.indirect = np.zeros((n, 3))
        self.var = np.zeros(n)

    def add(self, records: np.ndarray) -> None:
        """One bounce's (n, 8) gather records (indirect.gather): E in 0:3, half-differences in 4:7."""
        self.indirect += records[:, :3]
        self.var += (records[:, 4:7].astype(np.float64) ** 2).mean(axis=1)

    def parts(self):
        """Per grid: (indirect (m, 3) float64 lux, var (m,))."""
        a = 0
        for m in self.sizes:
            yield self.indirect[a:a + m], self.var[a:a + m]
            a += m


def wanted(settings) -> bool:
    """Whether the settings ask for any calculation grid."""
    return settings.work_plane is not None or settings.grids is not None


def _unit(x, path, where, what) -> tuple:
    a = _vec3(x, path, where, what)
    n = math.sqrt(sum(c * c for c in a))
    if not n > 0:
        raise BakeError(path, where, f"{what} must not be zero")
    return tuple(c / n for c in a)


def _vec3(x, path, where, what) -> tuple:
    if (not isinstance(x, list) or len(x) != 3
            or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in x)):
        raise BakeError(path, where, f"{what} must be an array of 3 finite numbers, got {json.dumps(x)[:60]}")
    return tuple(float(c) for c in x)


def _positive(x, path, where, what) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not (math.isfinite(x) and x > 0):
        raise BakeError(path, where, f"{what} must be a finite number > 0, got {json.dumps(x)[:60]}")
    return float(x)


def _count(length: float, step: float) -> int:
    """Points every ``step`` along ``length`` metres, both ends included when it divides."""
    return int(math.floor(length / step + 1e-9)) + 1


def _checked(spec: GridSpec, path, where) -> GridSpec:
    if spec.rows * spec.cols > MAX_POINTS:
        raise BakeError(path, where, f"grid {spec.name!r} has {spec.rows} x {spec.cols} points, over "
                        f"{MAX_POINTS:,}; use a larger spacing")
    return spec


def work_plane(scene, height: float, border: float, spacing: float) -> GridSpec:
    """The ``--work-plane`` grid (module docstring) over ``scene``'s world X/Z bounds."""
    lo, hi = scene.bounds()
    origin = np.asarray(getattr(scene, "origin", np.zeros(3)), np.float64)
    lo, hi = lo + origin, hi + origin
    x0, x1, z0, z1 = lo[0] + border, hi[0] - border, lo[2] + border, hi[2] - border
    if not (x1 >= x0 and z1 >= z0):
        raise BakeError(None, "--grid-border", f"a border of {border:g} m leaves no work plane inside the scene's "
                        f"X/Z bounds ({hi[0] - lo[0]:.3g} x {hi[2] - lo[2]:.3g} m)")
    cols, rows = _count(x1 - x0, spacing), _count(z1 - z0, spacing)
    # centred in the inset rectangle: the remainder split between both sides
    ox = x0 + 0.5 * ((x1 - x0) - (cols - 1) * spacing)
    oz = z0 + 0.5 * ((z1 - z0) - (rows - 1) * spacing)
    return _checked(GridSpec(WORK_PLANE, (float(ox), float(height), float(oz)), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0),
                             (spacing, spacing), cols, rows, (0.0, 1.0, 0.0)), None, "--work-plane")


def read_grids(path, default_spacing: float) -> list[GridSpec]:
    """The grids of a grids.json file (module docstring); BakeError naming the file and the JSON
    pointer of anything wrong."""
    from ..guards import read_json_file

    doc = read_json_file(path, "grids file")
    if not isinstance(doc, dict) or not isinstance(doc.get("grids"), list):
        raise BakeError(path, "/grids", 'expected {"grids": [...]}')
    specs, names = [], set()
    for k, g in enumerate(doc["grids"]):
        at = f"/grids/{k}"
        if not isinstance(g, dict):
            raise BakeError(path, at, "a grid must be an object")
        known = {"name", "origin", "u", "v", "size", "cols", "rows", "spacing", "normal"}
        extra = sorted(set(g) - known)
        if extra:
            raise BakeError(path, f"{at}/{extra[0]}", f"unknown member (known: {', '.join(sorted(known))})")
        name = g.get("name")
        if not isinstance(name, str) or not _NAME.match(name) or name.lower() in names:
            raise BakeError(path, f"{at}/name", "each grid needs a distinct name of letters, digits, '_', '-' and "
                            f"'.' (at most 64, not starting with '.'), got {json.dumps(name)[:60]}")
        names.add(name.lower())
        for key in ("origin", "u", "v"):
            if key not in g:
                raise BakeError(path, f"{at}/{key}", "missing")
        origin = _vec3(g["origin"], path, f"{at}/origin", "origin")
        u = _unit(g["u"], path, f"{at}/u", "u")
        v = _unit(g["v"], path, f"{at}/v", "v")
        if abs(sum(a * b for a, b in zip(u, v))) > 1e-6:
            raise BakeError(path, f"{at}/v", "u and v must be perpendicular")
        sp = g.get("spacing", default_spacing)
        if isinstance(sp, list):
            if len(sp) != 2:
                raise BakeError(path, f"{at}/spacing", "spacing must be a number or [su, sv]")
            su, sv = (_positive(s, path, f"{at}/spacing/{i}", "spacing") for i, s in enumerate(sp))
        else:
            su = sv = _positive(sp, path, f"{at}/spacing", "spacing")
        if "size" in g:
            if "cols" in g or "rows" in g:
                raise BakeError(path, f"{at}/size", "give either size or cols and rows, not both")
            size = g["size"]
            if not isinstance(size, list) or len(size) != 2:
                raise BakeError(path, f"{at}/size", "size must be [Lu, Lv] metres")
            lu, lv = (_positive(s, path, f"{at}/size/{i}", "size") for i, s in enumerate(size))
            cols, rows = _count(lu, su), _count(lv, sv)
        else:
            counts = []
            for key in ("cols", "rows"):
                c = g.get(key)
                if isinstance(c, bool) or not isinstance(c, int) or c < 1:
                    raise BakeError(path, f"{at}/{key}", f"{key} must be an integer >= 1 (or give size), got "
                                    f"{json.dumps(c)[:60]}")
                counts.append(c)
            cols, rows = counts
        if "normal" not in g:       # required: u x v would face down for u = +X, v = +Z
            raise BakeError(path, f"{at}/normal", "missing (the side the illuminance is measured on)")
        normal = _unit(g["normal"], path, f"{at}/normal", "normal")
        specs.append(_checked(GridSpec(name, origin, u, v, (su, sv), cols, rows, tuple(float(c) for c in normal)),
                              path, at))
    return specs


def grid_specs(scene, settings) -> list[GridSpec]:
    """Every grid the settings ask for: the work plane first, then grids.json's, names distinct."""
    specs = []
    if settings.work_plane is not None:
        specs.append(work_plane(scene, settings.work_plane, settings.grid_border, settings.grid_spacing))
    if settings.grids is not None:
        more = read_grids(settings.grids, settings.grid_spacing)
        if specs and any(s.name.lower() == WORK_PLANE for s in more):
            raise BakeError(settings.grids, "/grids", f"the name {WORK_PLANE!r} is taken by --work-plane")
        specs += more
    return specs


def evaluate(scene, settings, vis, backend, points: np.ndarray, normals: np.ndarray, stages=None) -> np.ndarray:
    """(n, 3) float32 direct lux per channel at ``points`` (n, 3) float64 world metres facing the
    unit ``normals`` (n, 3), through ``backend`` (the bake's device backend, lights packed) and
    ``vis`` (its Embree visibility, or None when unshadowed)."""
    from contextlib import nullcontext

    stage = stages if stages is not None else (lambda name: nullcontext())
    origin = np.asarray(getattr(scene, "origin", np.zeros(3)), np.float64)
    pos_all = (np.asarray(points, np.float64) - origin).astype(np.float32)
    nrm_all = np.asarray(normals, np.float32)
    n = pos_all.shape[0]
    out = np.zeros((n, 3), np.float32)
    L = backend.pack.count
    if L == 0 or n == 0:
        return out
    bias = float(settings.shadow_bias or 0.0)
    # The error bound of a ray leaving a point needs the magnitude of the triangle it may lie on
    # (Embree's hit test near the point): a grid point may lie on any surface (a work plane on the
    # floor, a grid on a wall), so the scene's largest coordinate magnitude stands for it, or the
    # point's own where larger. A point at the scene-frame origin still gets a positive offset.
    mag = np.float32(max([float(np.abs(i.positions).max()) for i in scene.instances if len(i.positions)] or [0.0]))
    step = max(1, min(settings.tile_size, PAIR_BUDGET // L))
    for a in range(0, n, step):
        b = min(n, a + step)
        pos, nrm = pos_all[a:b], nrm_all[a:b]
        k = b - a
        valid = np.ones(k, bool)
        with stage("grid_contribution"):
            backend.load_samples(pos, nrm, nrm, np.maximum(np.abs(pos).max(axis=1), mag).astype(np.float32))
            backend.contribution(valid=valid, host=False)
            ends = backend.cull()
        if settings.shadows and vis is not None and ends.shape[0] and int(ends[-1]):
            b0, done = 0, 0
            while b0 < ends.shape[0]:
                b1 = max(b0 + 1, int(np.searchsorted(ends, done + RAY_BATCH, side="right")))
                with stage("grid_trace"):
                    codes, org, dirs, tfar = backend.block_rays(b0, b1, bias)
                    flat = backend.map_contribution()

                    def zero(s, occluded, codes=codes, flat=flat):
                        flat[codes[s][occluded]] = 0.0

                    vis.occluded_shifted(org, dirs, tfar, each=zero)
                done = int(ends[b1 - 1])
                b0 = b1
        with stage("grid_contribution"):
            e = backend.accumulate(np.arange(k + 1, dtype=np.int32), valid, weight=np.ones(k, np.float32))
        out[a:b] = e[:, :3]
    return out


def bake_grids(scene, settings, vis, backend, stages=None, *, specs=None, direct=None,
               gathered: GridGather | None = None) -> list[Grid]:
    """Every grid of ``specs`` (default :func:`grid_specs`), evaluated; [] when none is asked for.

    direct : ``callable(points, normals) -> (n, 3) float32 lux`` in place of :func:`evaluate`
             with ``vis`` and ``backend`` (a cluster's tasks, ies_bake.distributed);
    gathered : the grids' :class:`GridGather` after the bounces: each grid gets its indirect."""
    if specs is None:
        specs = grid_specs(scene, settings)
    if direct is None:
        def direct(points, normals):
            return evaluate(scene, settings, vis, backend, points, normals, stages)
    parts = gathered.parts() if gathered is not None else None
    grids = []
    for spec in specs:
        pts = spec.points()
        flat = pts.reshape(-1, 3)
        nrm = np.broadcast_to(np.asarray(spec.normal, np.float64), flat.shape)
        rgb = direct(flat, nrm).reshape(spec.rows, spec.cols, 3)
        if parts is None:
            grids.append(Grid(spec, rgb, illuminance(rgb), pts))
            continue
        e, var = next(parts)
        ind = e.astype(np.float32).reshape(spec.rows, spec.cols, 3)
        mean = float(e.mean())
        err = float(np.sqrt(var.mean()) / mean) if mean > 0 else 0.0
        total = rgb + ind
        grids.append(Grid(spec, total, illuminance(total), pts, rgb, ind, err))
    return grids

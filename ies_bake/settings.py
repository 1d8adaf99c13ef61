"""The one settings object of a bake, with units and defaults.

The CLI turns its arguments into exactly one :class:`BakeSettings`; the API takes the same object.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from .errors import BakeError
from .guards import DEFAULT_MAX_DECODED_MB, DEFAULT_MAX_IES_VALUES, DEFAULT_MAX_LIGHTMAP_MB, DEFAULT_MAX_TRIANGLES


#: ``indirect_rays`` bounds. A power of two: the gather splits each point's rays into two
#: independently scrambled halves of a (0, 2)-net, and rays -> points by a shift.
MIN_RAYS, MAX_RAYS = 16, 4096


def check_rays(k: int) -> int:
    """log2 of a valid ``indirect_rays`` count K (a power of two in MIN_RAYS..MAX_RAYS), else ValueError."""
    k = int(k)
    if not (MIN_RAYS <= k <= MAX_RAYS) or k & (k - 1):
        raise ValueError(f"must be a power of two in {MIN_RAYS}..{MAX_RAYS}, got {k}")
    return k.bit_length() - 1


@dataclass(frozen=True)
class BakeSettings:
    """How to bake. Every field has a unit or a meaning stated here.

    Lightmap size (per instance, one lightmap each):
      resolution : int or None
          Fixed N x N texels for every instance. Overrides ``texel_density``.
      texel_density : float
          Texels per metre along each axis: N = sqrt(world area / UV area) * density, rounded up
          to a multiple of 4 and clamped to [min_size, max_size]. Used when ``resolution`` is None.
      min_size, max_size : int
          Clamp for the density-derived size, texels.
      padding : int
          Gutter texels around UV charts filled by dilation (covered texels never change).

    Sampling:
      samples : int
          S gives S x S stratified sub-samples per texel; 1 is exactly the texel centre.
      inside_rays : int
          Rays per sample used to detect samples buried inside geometry (most hits are back
          faces); such samples are excluded from the mean and the coverage. 0 disables. A
          sample is cleared after ceil(n/2) rays without a back-face hit, so the cost is about
          n/2 closest-hit rays per sample. The default 6 (three opposite pairs) classifies the
          demo's samples exactly as a 32-ray vote does and all but 5 of the benchmark room's
          708,892.
      exact_culling : bool
          Skip the rays whose answer is proven in advance (ies_bake.culling): a block of texels
          on an axis-aligned surface traces no shadow rays to a light that no triangle can
          block, and no inside-test rays where no back face can be reached. The lightmaps are
          bit-identical either way; False traces every ray (the reference path).
      shadows : bool
          Trace Embree occlusion rays. False gives unshadowed direct irradiance.
      shadow_bias : float or None
          A fixed shadow-ray origin offset along the geometric normal (and tfar shortening at
          the light), metres: a user override. None: each ray is offset by its own sample's
          floating-point error bound (visibility.offset_ray_origin), whatever the scene's size.
          The inside test always uses the error bound.

    Execution (never changes results beyond float rounding documented in tests):
      device : str
          "auto" (first OpenCL CPU device, PoCL preferred), "numpy" (the reference twin), or an
          OpenCL selector "PLATFORM[:DEVICE]" (indices or case-insensitive name substrings).
      tile_size : int
          Texel samples processed per tile (at most 2^24 / lights); bounds peak memory, 33 MB
          of contributions at 32 lights by default. Results do not depend on it.
      threads : int or None
          Threads for Embree tracing; None uses every core.
      profile_resolution : int
          Octahedral grid size R (R x R cells, sampled at the (R+1)^2 nodes; R even, so nodes lie
          on the light frame's x = 0 and y = 0 planes) each profile is resampled to for the kernels.

    Materials (diffuse albedo of the surfaces light bounces off; see ies_bake.scene.materials):
      default_albedo : float
          Grey diffuse albedo in [0, 1] of primitives without a glTF material.
      albedo : float or None
          When given, this grey albedo in [0, 1] for every surface instead of the materials'
          (emission is kept). None uses the materials.
    Bounced light (Lambertian surfaces; see ies_bake.indirect):
      bounces : int
          Indirect bounces N gathered after the direct pass, 0..16; 0 is the direct bake, bit
          for bit.
      indirect_rays : int
          K cosine-weighted quasi-Monte Carlo rays per gather point, a power of two in 16..4096.
      indirect_scale : int
          Indirect light is gathered on a lightmap 1/f the size per axis (f = 1..16) and
          interpolated up to the full map; 1 gathers at every texel.

    Output:
      half : bool
          Write EXR channels as half floats instead of float32.
      previews : bool
          Write PNG previews (tone-mapped and false-colour lux with legend).
      viewer : bool
          Write ``OUT/index.html``, a three.js viewer of the baked glTF with its lightmaps
          (``ies-bake view OUT`` serves it); needs a baked glTF (glTF input).
      report_html : bool
          Write ``OUT/report.html`` (luminaire schedule, surface statistics, grids, warnings).

    Light groups (see ies_bake.scene.groups):
      light_groups : str or None
          How lights are grouped; each group's share of every lightmap is stored as EXR layers
          ``group.<name>`` for :func:`ies_bake.relight`. None: by the light nodes'
          ``extras.light_group`` when any has one, else no groups; ``"extras"``, ``"by-profile"``,
          ``"by-node"`` or ``"none"`` force a mode.

    Calculation grids (virtual surfaces; see ies_bake.analysis.grids):
      work_plane : float or None
          Height in world metres (+Y up) of a horizontal grid ``work_plane`` over the scene's
          X/Z bounds; None: none.
      grid_border : float
          Inset of the work plane from the scene's X/Z bounds, metres (>= 0).
      grid_spacing : float
          Point spacing of the work plane (and the default of grids.json), metres (> 0).
      grids : str or None
          A grids.json file of named rectangles (origin, axes, size, spacing, normal).

    Scene loading:
      uv_set : int
          Which TEXCOORD_n holds lightmap UVs (1 by default; 0 when the user asks).
      generate_uvs : bool
          Generate lightmap UVs with xatlas where the chosen set is missing.
      allow_external : bool
          Allow URIs outside the asset's folder (never the network).

    Budgets (checked before the memory is allocated; see :mod:`ies_bake.guards`):
      max_decoded_mb : int
          MiB of glTF accessor data decoded, all accessors together.
      max_triangles : int
          World triangles, every mesh instance together.
      max_lightmap_mb : int
          MiB of host memory for the lightmaps (32 bytes per texel, every instance together).
      max_ies_values : int
          Candela values of one IES table (files above 32 bytes per allowed value are not read).
    """

    resolution: int | None = None
    texel_density: float = 16.0
    min_size: int = 16
    max_size: int = 4096
    padding: int = 2
    samples: int = 2
    inside_rays: int = 6
    exact_culling: bool = True
    shadows: bool = True
    shadow_bias: float | None = None
    device: str = "auto"
    tile_size: int = 262144
    threads: int | None = None
    profile_resolution: int = 256
    bounces: int = 0
    indirect_rays: int = 256
    indirect_scale: int = 4
    default_albedo: float = 0.5
    albedo: float | None = None
    half: bool = False
    previews: bool = True
    viewer: bool = True
    report_html: bool = True
    work_plane: float | None = None
    grid_border: float = 0.5
    grid_spacing: float = 0.25
    grids: str | None = None
    light_groups: str | None = None
    uv_set: int = 1
    generate_uvs: bool = False
    allow_external: bool = False
    max_decoded_mb: int = DEFAULT_MAX_DECODED_MB
    max_triangles: int = DEFAULT_MAX_TRIANGLES
    max_lightmap_mb: int = DEFAULT_MAX_LIGHTMAP_MB
    max_ies_values: int = DEFAULT_MAX_IES_VALUES

    def __post_init__(self):
        def bad(name, why):
            raise BakeError(None, f"--{name.replace('_', '-')}", why)

        if self.resolution is not None and not (1 <= self.resolution <= 16384):
            bad("resolution", f"must be in 1..16384, got {self.resolution}")
        if not (0 < self.texel_density <= 1e6):     # NaN and infinity fail too
            bad("texel_density", f"must be a number in (0, 1e6] texels per metre, got {self.texel_density}")
        if not (1 <= self.min_size <= self.max_size <= 16384):
            bad("min_size", f"need 1 <= min-size <= max-size <= 16384, got {self.min_size}, {self.max_size}")
        if not (0 <= self.padding <= 64):
            bad("padding", f"must be in 0..64 texels, got {self.padding}")
        if not (1 <= self.samples <= 16):
            bad("samples", f"must be in 1..16, got {self.samples}")
        if not (0 <= self.inside_rays <= 64):
            bad("inside_rays", f"must be in 0..64, got {self.inside_rays}")
        if self.shadow_bias is not None and not (0 < self.shadow_bias <= 1e3):
            bad("shadow_bias", f"must be a number in (0, 1000] metres, got {self.shadow_bias}")
        if not (256 <= self.tile_size <= 1 << 24):
            bad("tile_size", f"must be in 256..16777216 samples, got {self.tile_size}")
        if self.threads is not None and not (1 <= self.threads <= 256):
            bad("threads", f"must be in 1..256, got {self.threads}")
        if not (8 <= self.profile_resolution <= 2048) or self.profile_resolution % 2:
            bad("profile_resolution", f"must be an even number in 8..2048, got {self.profile_resolution}")
        for name in ("default_albedo", "albedo"):
            v = getattr(self, name)
            if v is None and name == "albedo":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 1.0):  # NaN fails too
                bad(name, f"must be a number in [0, 1], got {v!r}")
        if not (0 <= self.bounces <= 16):
            bad("bounces", f"must be in 0..16, got {self.bounces}")
        try:
            check_rays(self.indirect_rays)
        except ValueError as exc:
            bad("indirect_rays", str(exc))
        if not (1 <= self.indirect_scale <= 16):
            bad("indirect_scale", f"must be in 1..16, got {self.indirect_scale}")
        if self.work_plane is not None and not (isinstance(self.work_plane, (int, float))
                                                and not isinstance(self.work_plane, bool) and abs(self.work_plane) < 1e7):
            bad("work_plane", f"must be a finite height in metres, got {self.work_plane!r}")
        if isinstance(self.grid_border, bool) or not isinstance(self.grid_border, (int, float)) or not (0 <= self.grid_border < 1e7):
            bad("grid_border", f"must be a finite number >= 0 metres, got {self.grid_border!r}")
        if isinstance(self.grid_spacing, bool) or not isinstance(self.grid_spacing, (int, float)) or not (1e-4 <= self.grid_spacing < 1e7):
            bad("grid_spacing", f"must be a finite number >= 0.0001 metres, got {self.grid_spacing!r}")
        if self.light_groups not in (None, "extras", "by-profile", "by-node", "none"):
            bad("light_groups", f"must be extras, by-profile, by-node or none, got {self.light_groups!r}")
        if self.uv_set not in (0, 1):
            bad("uv_set", f"must be 0 or 1, got {self.uv_set}")
        for name in ("max_decoded_mb", "max_triangles", "max_lightmap_mb", "max_ies_values"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                bad(name, f"must be an integer >= 1, got {v!r}")

    def to_dict(self) -> dict:
        return asdict(self)

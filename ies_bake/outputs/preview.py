"""PNG previews of a lightmap: a tone-mapped picture and a false-colour illuminance map with a
legend. Uses matplotlib's object API (``matplotlib.figure.Figure``), never pyplot, so no global
state or GUI backend is touched."""
from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from .. import atomic

# Rec. 709 / sRGB luminance weights: the photometric (Y) part of linear RGB irradiance, so that
# white light gives Y = R = G = B = illuminance in lux.
_LUMA = np.array([0.2126, 0.7152, 0.0722])
# Reinhard x / (1 + x) maps x = 4 to 0.8: the 99th percentile of covered luminance lands there.
_KEY = 4.0
_UNCOVERED_GREY = 38                   # 8-bit sRGB value of texels no chart covers
_LUX_FIG_INCHES = (6.4, 4.8)           # false-colour figure size at _LUX_DPI -> 640 x 480 px
_LUX_DPI = 100
_LUX_MAX_TEXELS = 1024                 # false-colour map subsampled to at most this per side
_LOG_RANGE = 100.0                     # max / 5th percentile above which the scale is logarithmic


def _illuminance(rgb: np.ndarray) -> np.ndarray:
    y = np.asarray(rgb, np.float64) @ _LUMA
    return np.where(np.isfinite(y), np.maximum(y, 0.0), 0.0)


def tonemap(rgb: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """Tone-map linear RGB lux (H, W, 3) to 8-bit sRGB (H, W, 3) uint8.

    Exposure puts the 99th percentile of covered luminance at 0.8 after the Reinhard curve
    L / (1 + L), applied to luminance so hues are kept; uncovered texels are dark grey.
    """
    rgb = np.asarray(rgb, np.float64)
    rgb = np.where(np.isfinite(rgb), np.maximum(rgb, 0.0), 0.0)
    covered = np.asarray(coverage) > 0
    y = rgb @ _LUMA
    p99 = float(np.percentile(y[covered], 99)) if covered.any() else 0.0
    k = _KEY / p99 if p99 > 0 else 1.0
    scale = k / (1.0 + k * y)                       # Reinhard on luminance, per-texel factor
    lin = np.clip(rgb * scale[..., None], 0.0, 1.0)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
    out = np.rint(srgb * 255.0).astype(np.uint8)
    out[~covered] = _UNCOVERED_GREY
    return out


def _atomic(path: Path, write) -> None:
    """Render with ``write(file)`` into memory, then write the bytes atomically."""
    buf = io.BytesIO()
    write(buf)
    atomic.write_bytes(path, buf.getvalue())


def write_previews(out_dir, name: str, rgb, coverage) -> list[Path]:
    """Write ``<name>.png`` (tone-mapped, one pixel per texel) and ``<name>.lux.png``
    (false-colour illuminance in lux with a colour bar, 800 x 600 px) into ``out_dir``.

    rgb : (H, W, 3) float32 irradiance, lux per channel; coverage : (H, W) float32 in [0, 1].
    Returns the two paths. Both files are written atomically.
    """
    import matplotlib
    from matplotlib import colors
    from matplotlib.figure import Figure
    from matplotlib.image import imsave

    rgb = np.asarray(rgb)
    coverage = np.asarray(coverage)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
    if coverage.shape != rgb.shape[:2]:
        raise ValueError(f"coverage {coverage.shape} must match rgb {rgb.shape[:2]}")
    name = str(name)
    if not name or "/" in name or os.sep in name or name in (".", ".."):
        raise ValueError(f"preview name must be a plain file stem, got {name!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    png = out_dir / f"{name}.png"
    tm = tonemap(rgb, coverage)
    _atomic(png, lambda fh: imsave(fh, tm, format="png"))

    covered = coverage > 0
    lux = _illuminance(rgb)
    vals = lux[covered]
    if vals.size:
        lo, mean, hi = float(vals.min()), float(vals.mean()), float(vals.max())
    else:
        lo = mean = hi = 0.0
    pos = vals[vals > 0]
    if hi > 0 and pos.size and hi / max(np.percentile(pos, 5), 1e-30) > _LOG_RANGE:
        vmin = max(float(np.percentile(pos, 1)), hi * 1e-4)
        norm = colors.LogNorm(vmin=vmin, vmax=hi)
        shown = np.maximum(lux, vmin)               # zeros would be "bad" on a log scale
        scale = "log"
    else:
        norm = colors.Normalize(vmin=0.0, vmax=hi if hi > 0 else 1.0)
        shown = lux
        scale = "linear"
    step = max(1, -(-max(lux.shape) // _LUX_MAX_TEXELS))
    shown = np.ma.masked_array(shown, mask=~covered)[::step, ::step]
    cmap = matplotlib.colormaps["inferno"].with_extremes(bad=(0.35, 0.35, 0.35))

    fig = Figure(figsize=_LUX_FIG_INCHES, dpi=_LUX_DPI)
    ax = fig.add_subplot()
    im = ax.imshow(shown, cmap=cmap, norm=norm, interpolation="nearest",
                   extent=(0, lux.shape[1], lux.shape[0], 0))
    # no tick labels on the image: the legend and the title carry the numbers, and axis text was
    # most of the drawing time (previews of a 10-instance scene took longer than its bake)
    ax.set_axis_off()
    ax.set_title(f"{name}: min {lo:.4g} / mean {mean:.4g} / max {hi:.4g} lx ({scale} scale)",
                 fontsize=10)
    fig.colorbar(im, ax=ax, label="illuminance [lx]")
    lux_png = out_dir / f"{name}.lux.png"
    _atomic(lux_png, lambda fh: fig.savefig(fh, format="png", dpi=_LUX_DPI))
    return [png, lux_png]

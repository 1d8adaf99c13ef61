"""PNG previews of a lightmap: a tone-mapped picture and a false-colour illuminance map with a
legend, drawn with numpy and Pillow (matplotlib is not imported: its figure machinery took more
than half the demo's run time). The colour map is matplotlib's 'inferno', stored as a table in
:mod:`.colormap`; the lookup is the same as matplotlib's, so the maps look as before."""
from __future__ import annotations

import io
import math
import os
from pathlib import Path

import numpy as np

from .. import atomic
from ..analysis.stats import luma    # Rec. 709 weights: white light gives Y = R = G = B = lux
from .colormap import INFERNO

# Reinhard x / (1 + x) maps x = 4 to 0.8: the 99th percentile of covered luminance lands there.
_KEY = 4.0
_UNCOVERED_GREY = 38                   # 8-bit sRGB value of texels no chart covers
_BAD_GREY = 89                         # 8-bit value of uncovered texels in the false-colour map
_LUX_SIZE = (640, 480)                 # false-colour picture, px
_MAP_BOX = (10, 30, 540, 440)          # x, y, width, height the lightmap is fitted into, px
_BAR_BOX = (566, 40, 18, 400)          # colour bar x, y, width, height, px
# zlib levels: 1 writes a 2048^2 tone-mapped PNG ~4x faster than the default 6 for a file about
# 10 % larger; the 640 x 480 false-colour picture takes level 3 (the room's: 42 ms and 86 KB,
# level 6 51 ms and 72 KB, level 1 40 ms and 96 KB)
_TONEMAP_ZLIB = 1
_LUX_ZLIB = 3
_LUX_MAX_TEXELS = 1024                 # false-colour map subsampled to at most this per side
_LOG_RANGE = 100.0                     # max / 5th percentile above which the scale is logarithmic


def _nonnegative_finite(a: np.ndarray) -> np.ndarray:
    """``a`` with negatives, NaN and infinities set to 0, in place (no image-sized temporary
    unless some value is not finite: fresh pages are dear, see tonemap). The float64 sum cannot
    overflow for float32 or lux-sized float64 values, so it is finite exactly when every value is."""
    np.maximum(a, 0.0, out=a)
    if not np.isfinite(a.sum(dtype=np.float64)):
        a[~np.isfinite(a)] = 0.0
    return a


def _illuminance(rgb: np.ndarray) -> np.ndarray:
    """float64 photopic lux, negatives and non-finite values 0."""
    return _nonnegative_finite(luma(rgb, np.float64))


def _srgb_to_linear(v: np.ndarray) -> np.ndarray:
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


# Linear values at which the 8-bit sRGB code steps up: code k (1..255) starts where the encoded
# value reaches (k - 0.5) / 255, so the number of edges at or below a value is rint(255 *
# sRGB(value)) without a power per pixel. The count is read from a table over 2^16 buckets of
# [0, 1]: the code at a bucket's start, plus one past the edge inside it (edges are >= 3e-4 apart,
# buckets 1.5e-5 wide, so a bucket holds at most one).
_SRGB_EDGES = _srgb_to_linear((np.arange(1, 256) - 0.5) / 255.0).astype(np.float32)
_BUCKETS = 1 << 16
_starts = np.arange(_BUCKETS + 1, dtype=np.float64) / _BUCKETS
_BUCKET_CODE = np.searchsorted(_SRGB_EDGES, _starts.astype(np.float32), side="right").astype(np.uint8)
_BUCKET_EDGE = np.full(_BUCKETS + 1, np.inf, np.float32)
_inside = np.searchsorted(_starts, _SRGB_EDGES, side="left") - 1    # bucket holding each edge
_BUCKET_EDGE[_inside] = _SRGB_EDGES
del _starts, _inside


def srgb8(lin: np.ndarray) -> np.ndarray:
    """rint(255 * sRGB(lin)) as uint8 for float32 ``lin`` in [0, 1] (sRGB transfer function)."""
    # the float32 product truncated straight into int32, as astype(np.int32) truncates it, without
    # a float temporary the size of the image
    q = np.empty(lin.shape, np.int32)
    np.multiply(lin, np.float32(_BUCKETS), out=q, casting="unsafe")
    out = _BUCKET_CODE[q]
    out += lin >= _BUCKET_EDGE[q]
    return out


def percentile(values: np.ndarray, q: float):
    """``np.percentile(values, q)`` (its default 'linear' method) of a non-empty array of finite
    values, bit for bit, as a numpy scalar of the array's dtype: the same two order statistics
    and the same interpolation arithmetic. np.percentile calls np.unique, which imports numpy.ma
    (~16 ms of every bake's process) for this one lookup."""
    v = np.asarray(values).reshape(-1)
    n = v.shape[0]
    if n == 0:
        raise ValueError("percentile of an empty array")
    virtual = (n - 1) * np.true_divide(q, 100)         # float64 index into the sorted values
    if virtual >= n - 1:
        return np.partition(v, n - 1)[n - 1]
    i = int(np.floor(virtual))
    gamma = float(virtual - i)
    part = np.partition(v, [i, i + 1])
    a, b = part[i], part[i + 1]
    diff = b - a
    # numpy's _lerp: from the nearer end, in the array's dtype (a Python float weight stays weak)
    return b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma


#: Texels a tone-map chunk holds: its float32 working copy (768 KiB) and temporaries stay in the
#: core's cache and are the same pages chunk after chunk.
_TONEMAP_CHUNK = 1 << 16


def tonemap(rgb: np.ndarray, coverage: np.ndarray) -> np.ndarray:
    """Tone-map linear RGB lux (H, W, 3) to 8-bit sRGB (H, W, 3) uint8.

    Exposure puts the 99th percentile of covered luminance at 0.8 after the Reinhard curve
    L / (1 + L), applied to luminance so hues are kept; uncovered texels are dark grey.
    Computed in float32, in two passes of :data:`_TONEMAP_CHUNK` texels: the luminance of every
    texel (for the percentile), then the curve (a 1024^2 map in ~0.04 s).
    """
    # Each chunk's float32 copy is made non-negative and finite, as the whole map's once was, and
    # every per-texel step works in place on it: the same arithmetic in the same order, so the
    # same bits, without image-sized temporaries (fresh pages cost more than the arithmetic here;
    # one whole-image copy took 0.057 s where the chunks take 0.043 s).
    rgb = np.asarray(rgb)
    covered = np.asarray(coverage) > 0
    flat, cov = rgb.reshape(-1, 3), covered.reshape(-1)
    n = flat.shape[0]
    step = _TONEMAP_CHUNK
    work = np.empty((min(n, step), 3), np.float32)

    def chunk(a, b):
        lin = work[:b - a]
        lin[...] = flat[a:b]
        return _nonnegative_finite(lin)

    y = np.empty(n, np.float32)
    for a in range(0, n, step):
        b = min(n, a + step)
        y[a:b] = luma(chunk(a, b), np.float32)
    p99 = float(percentile(y[cov], 99)) if cov.any() else 0.0
    k = np.float32(_KEY / p99 if p99 > 0 else 1.0)
    out = np.empty((n, 3), np.uint8)
    for a in range(0, n, step):
        b = min(n, a + step)
        lin = chunk(a, b)
        scale = np.multiply(y[a:b], k)              # Reinhard on luminance, per-texel factor:
        scale += np.float32(1.0)
        np.divide(k, scale, out=scale)              # k / (1 + k y)
        np.multiply(lin, scale[:, None], out=lin)
        np.clip(lin, 0.0, 1.0, out=lin)
        out[a:b] = srgb8(lin)
    out[~cov] = _UNCOVERED_GREY
    return out.reshape(rgb.shape)


def _png(image, compress_level: int) -> bytes:
    buf = io.BytesIO()
    image.save(buf, format="PNG", compress_level=compress_level)
    return buf.getvalue()


def check_name(name) -> str:
    name = str(name)
    if not name or "/" in name or os.sep in name or name in (".", ".."):
        raise ValueError(f"preview name must be a plain file stem, got {name!r}")
    return name


def _check(rgb, coverage):
    rgb = np.asarray(rgb)
    coverage = np.asarray(coverage)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
    if coverage.shape != rgb.shape[:2]:
        raise ValueError(f"coverage {coverage.shape} must match rgb {rgb.shape[:2]}")
    return rgb, coverage


def tonemap_png(rgb, coverage) -> bytes:
    """The tone-mapped preview (:func:`tonemap`, one pixel per texel) as PNG bytes."""
    from PIL import Image

    rgb, coverage = _check(rgb, coverage)
    return _png(Image.fromarray(tonemap(rgb, coverage), "RGB"), _TONEMAP_ZLIB)


def lux_scale(lux: np.ndarray, covered: np.ndarray, vals: np.ndarray | None = None) -> tuple[str, float, float]:
    """(``"linear"`` or ``"log"``, vmin, vmax) lux of the false-colour map: logarithmic when the
    covered maximum exceeds :data:`_LOG_RANGE` times the 5th percentile of the positive values
    (then vmin is their 1st percentile, at least 1e-4 x max), else linear from 0. ``vals``:
    ``lux[covered]`` where the caller has it already."""
    vals = lux[covered] if vals is None else vals
    hi = float(vals.max()) if vals.size else 0.0
    pos = vals[vals > 0]
    if hi > 0 and pos.size and hi / max(percentile(pos, 5), 1e-30) > _LOG_RANGE:
        return "log", max(float(percentile(pos, 1)), hi * 1e-4), hi
    return "linear", 0.0, hi if hi > 0 else 1.0


def colour_index(lux: np.ndarray, scale: str, vmin: float, vmax: float) -> np.ndarray:
    """Row of :data:`INFERNO` for each lux value: the value normalised to [0, 1] on the scale
    (clipped), times 256, floored, at most 255 (matplotlib's ListedColormap lookup)."""
    lux = np.asarray(lux, np.float64)
    if scale == "log":
        t = np.log(np.maximum(lux, vmin) / vmin) / np.log(vmax / vmin)
    else:
        t = (lux - vmin) / (vmax - vmin)
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)
    return np.minimum((t * 256).astype(np.int64), 255)


def _ticks(scale: str, vmin: float, vmax: float) -> list[float]:
    if scale == "log":
        lo, hi = math.ceil(math.log10(vmin) - 1e-9), math.floor(math.log10(vmax) + 1e-9)
        ticks = [10.0 ** e for e in range(lo, hi + 1)]
        if len(ticks) > 6:
            ticks = ticks[::-(-len(ticks) // 6)]
        return ticks or [vmin, vmax]
    return [vmin + (vmax - vmin) * k / 4 for k in range(5)]


def lux_png(name: str, rgb, coverage, *, avg: float | None = None) -> bytes:
    """The false-colour illuminance map (640 x 480 px): the lightmap in 'inferno' (uncovered
    texels grey), a colour bar with lux labels, and min / avg / max lux in the title. ``avg`` :
    the surface's area-weighted average (the report's ``lux_avg``); without it the title shows
    the plain mean over covered texels, labelled "mean"."""
    from PIL import Image, ImageDraw, ImageFont

    rgb, coverage = _check(rgb, coverage)
    covered = coverage > 0
    lux = _illuminance(rgb)
    vals = lux[covered]
    lo, mean, hi = (float(vals.min()), float(vals.mean()), float(vals.max())) if vals.size else (0.0, 0.0, 0.0)
    scale, vmin, vmax = lux_scale(lux, covered, vals)

    step = max(1, -(-max(lux.shape) // _LUX_MAX_TEXELS))
    sub, sub_cov = lux[::step, ::step], covered[::step, ::step]
    h, w = sub.shape
    fit = min(_MAP_BOX[2] / w, _MAP_BOX[3] / h)
    size = (max(1, round(w * fit)), max(1, round(h * fit)))
    # Only the texels the nearest-neighbour resize keeps are coloured: resizing an image of
    # texel indices the same way says which (the mapping does not depend on the pixel mode), so
    # the picture is the one resizing the whole coloured map gives, for a fraction of the work.
    keep = np.asarray(Image.fromarray(np.arange(h * w, dtype=np.int32).reshape(h, w), "I")
                      .resize(size, Image.Resampling.NEAREST)).reshape(-1)
    pixels = INFERNO[colour_index(sub.reshape(-1)[keep], scale, vmin, vmax)]
    pixels[~sub_cov.reshape(-1)[keep]] = _BAD_GREY
    img = Image.fromarray(np.ascontiguousarray(pixels.reshape(size[1], size[0], 3)), "RGB")

    canvas = Image.new("RGB", _LUX_SIZE, (255, 255, 255))
    x0 = _MAP_BOX[0] + (_MAP_BOX[2] - size[0]) // 2
    y0 = _MAP_BOX[1] + (_MAP_BOX[3] - size[1]) // 2
    canvas.paste(img, (x0, y0))
    # colour bar: top row is vmax, bottom row vmin, each row the colour of its value
    bx, by, bw, bh = _BAR_BOX
    rows = np.arange(bh)[::-1] / max(bh - 1, 1)
    values = vmin * (vmax / vmin) ** rows if scale == "log" else vmin + (vmax - vmin) * rows
    bar = np.repeat(INFERNO[colour_index(values, scale, vmin, vmax)][:, None, :], bw, axis=1)
    canvas.paste(Image.fromarray(np.ascontiguousarray(bar), "RGB"), (bx, by))

    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default()
    draw.rectangle((bx - 1, by - 1, bx + bw, by + bh), outline=(0, 0, 0))
    for v in _ticks(scale, vmin, vmax):
        frac = (math.log(v / vmin) / math.log(vmax / vmin)) if scale == "log" else (v - vmin) / (vmax - vmin)
        y = by + round((1.0 - frac) * (bh - 1))
        draw.line((bx + bw, y, bx + bw + 4, y), fill=(0, 0, 0))
        draw.text((bx + bw + 7, y), f"{v:.4g}", fill=(0, 0, 0), font=font, anchor="lm")
    draw.text((bx + bw // 2, by - 6), "lx", fill=(0, 0, 0), font=font, anchor="ms")
    middle = f"mean {mean:.4g}" if avg is None else f"avg {avg:.4g}"
    title = f"{name}: min {lo:.4g} / {middle} / max {hi:.4g} lx ({scale} scale)"
    draw.text((_LUX_SIZE[0] // 2, 14), title, fill=(0, 0, 0), font=font, anchor="mm")
    return _png(canvas, _LUX_ZLIB)


def write_previews(out_dir, name: str, rgb, coverage, *, names: tuple[str, str] | None = None,
                   avg: float | None = None) -> list[Path]:
    """Write ``<name>.png`` (tone-mapped, one pixel per texel) and ``<name>.lux.png``
    (false-colour illuminance in lux with a colour bar, 640 x 480 px) into ``out_dir``, or the
    two file names given as ``names``.

    rgb : (H, W, 3) float32 irradiance, lux per channel; coverage : (H, W) float32 in [0, 1].
    avg : the area-weighted average lux for the false-colour title (see :func:`lux_png`).
    Returns the two paths. Both files are written atomically (:mod:`ies_bake.atomic`).
    """
    rgb, coverage = _check(rgb, coverage)
    name = check_name(name)
    out_dir = Path(out_dir)
    png_name, lux_name = names or (f"{name}.png", f"{name}.lux.png")
    png, lux = out_dir / check_name(png_name), out_dir / check_name(lux_name)
    atomic.write_bytes(png, tonemap_png(rgb, coverage))
    atomic.write_bytes(lux, lux_png(name, rgb, coverage, avg=avg))
    return [png, lux]

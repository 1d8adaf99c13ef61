"""The isolux map of a calculation grid: false colour, contour lines at round lux levels, the
values at the points, a colour bar, and Eavg / Emin / U0 in the title (numpy + Pillow only).

Image rows follow the grid's v axis (row 0 at the top), columns its u axis: the work plane
(u = +X, v = +Z) is seen from above with +X to the right and +Z down.
"""
from __future__ import annotations

import io
import math

import numpy as np

from ..outputs.colormap import INFERNO
from ..outputs.preview import colour_index

SIZE = (720, 560)
_MAP = (20, 40, 580, 500)          # x, y, w, h of the map area
_BAR = (630, 60, 20, 440)
_MAX_LABELS = 24                    # value labels along each axis at most


def contour_levels(lo: float, hi: float, n: int = 6) -> list[float]:
    """Round lux levels strictly inside (lo, hi): steps of 1, 2 or 5 x 10^k, about ``n`` of them."""
    if not (hi > lo) or not math.isfinite(hi - lo):
        return []
    raw = (hi - lo) / n
    p = 10.0 ** math.floor(math.log10(raw))
    step = min((m * p for m in (1, 2, 5, 10) if m * p >= raw), default=10 * p)
    first = math.floor(lo / step + 1) * step
    levels, x = [], first
    while x < hi and len(levels) < 4 * n:
        if x > lo:
            levels.append(round(x, 10))
        x += step
    return levels


def contour_segments(values: np.ndarray, level: float) -> list[tuple[float, float, float, float]]:
    """Marching squares: line segments (x0, y0, x1, y1) in point coordinates (x = column, y = row)
    where the bilinear field ``values`` (rows, cols) crosses ``level``; a saddle joins the sides
    by the cell centre's value."""
    v = np.asarray(values, np.float64)
    segs = []
    R, C = v.shape
    for i in range(R - 1):
        for j in range(C - 1):
            c = (v[i, j], v[i, j + 1], v[i + 1, j + 1], v[i + 1, j])      # corners clockwise from top-left
            pts = ((j, i), (j + 1, i), (j + 1, i + 1), (j, i + 1))
            cross = []
            for e in range(4):
                a, b = c[e], c[(e + 1) % 4]
                if (a < level) != (b < level):
                    t = (level - a) / (b - a)
                    (xa, ya), (xb, yb) = pts[e], pts[(e + 1) % 4]
                    cross.append((xa + t * (xb - xa), ya + t * (yb - ya)))
            if len(cross) == 2:
                segs.append((*cross[0], *cross[1]))
            elif len(cross) == 4:
                centre_low = (sum(c) / 4) < level
                first_low = c[0] < level
                # join around the corner whose side the centre is not on
                if centre_low == first_low:
                    segs += [(*cross[0], *cross[1]), (*cross[2], *cross[3])]
                else:
                    segs += [(*cross[3], *cross[0]), (*cross[1], *cross[2])]
    return segs


def isolux_png(name: str, lux: np.ndarray) -> bytes:
    """PNG bytes of the isolux map of ``lux`` (rows, cols) photopic lux (module docstring)."""
    from PIL import Image, ImageDraw, ImageFont

    lux = np.asarray(lux, np.float64)
    R, C = lux.shape
    lo, hi, avg = float(lux.min()), float(lux.max()), float(lux.mean())
    vmax = hi if hi > 0 else 1.0
    fit = min(_MAP[2] / C, _MAP[3] / R)
    w, h = max(1, round(C * fit)), max(1, round(R * fit))
    x0, y0 = _MAP[0] + (_MAP[2] - w) // 2, _MAP[1] + (_MAP[3] - h) // 2
    # each point is the centre of its cell of the picture
    colours = INFERNO[colour_index(lux, "linear", 0.0, vmax)]
    img = Image.fromarray(np.ascontiguousarray(colours), "RGB").resize((w, h), Image.Resampling.NEAREST)
    canvas = Image.new("RGB", SIZE, (255, 255, 255))
    canvas.paste(img, (x0, y0))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default()

    def px(x, y):
        return x0 + (x + 0.5) * w / C, y0 + (y + 0.5) * h / R

    labels = []
    for level in contour_levels(lo, hi):
        segs = contour_segments(lux, level)
        for xa, ya, xb, yb in segs:
            draw.line((*px(xa, ya), *px(xb, yb)), fill=(0, 200, 255), width=2)
        if segs:      # the level's value on its middle segment, drawn after every line
            xa, ya, xb, yb = segs[len(segs) // 2]
            labels.append((px(0.5 * (xa + xb), 0.5 * (ya + yb)), f"{level:g}"))
    si, sj = max(1, -(-R // _MAX_LABELS)), max(1, -(-C // _MAX_LABELS))
    if w / C * sj >= 22:                # room for a label
        for i in range(0, R, si):
            for j in range(0, C, sj):
                x, y = px(j, i)
                fill = (0, 0, 0) if colour_index(np.array([lux[i, j]]), "linear", 0.0, vmax)[0] > 160 else (255, 255, 255)
                draw.text((x, y), f"{lux[i, j]:.0f}" if vmax >= 100 else f"{lux[i, j]:.3g}", fill=fill,
                          font=font, anchor="mm")
    for (x, y), text in labels:
        box = draw.textbbox((x, y), text, font=font, anchor="mm")
        draw.rectangle((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1), fill=(0, 200, 255))
        draw.text((x, y), text, fill=(0, 0, 0), font=font, anchor="mm")
    bx, by, bw, bh = _BAR
    rows = np.arange(bh)[::-1] / max(bh - 1, 1)
    bar = np.repeat(INFERNO[colour_index(rows * vmax, "linear", 0.0, vmax)][:, None, :], bw, axis=1)
    canvas.paste(Image.fromarray(np.ascontiguousarray(bar), "RGB"), (bx, by))
    draw.rectangle((bx - 1, by - 1, bx + bw, by + bh), outline=(0, 0, 0))
    for k in range(5):
        v = vmax * k / 4
        y = by + round((1 - k / 4) * (bh - 1))
        draw.line((bx + bw, y, bx + bw + 4, y), fill=(0, 0, 0))
        draw.text((bx + bw + 7, y), f"{v:.4g}", fill=(0, 0, 0), font=font, anchor="lm")
    draw.text((bx + bw // 2, by - 8), "lx", fill=(0, 0, 0), font=font, anchor="ms")
    u0 = lo / avg if avg > 0 else 0.0
    draw.text((SIZE[0] // 2, 16), f"{name}: Eavg {avg:.4g} lx, Emin {lo:.4g}, Emax {hi:.4g}, U0 {u0:.3f} "
              f"({R} x {C} points)", fill=(0, 0, 0), font=font, anchor="mm")
    buf = io.BytesIO()
    canvas.save(buf, "PNG", compress_level=6)
    return buf.getvalue()

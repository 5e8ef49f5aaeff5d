"""Evaluation reports: JSON, plain-text tables, contact sheets and line plots (PNG).

Drawing uses Pillow (installed with pyrender/trimesh) with its built-in
bitmap font, so reports need no system fonts and are byte-identical between
runs. Every file is written atomically.
"""

import json
from pathlib import Path

import numpy as np

from .atomic import write_text
from .images import write_image

__all__ = ["write_json", "json_ready", "format_table", "to_pil", "from_pil", "fit_height", "contact_sheet", "line_plot",
           "write_contact_sheet", "write_plot"]


def write_json(path, obj):
    """Write ``obj`` as indented JSON (atomically); NaN becomes null."""
    write_text(path, json.dumps(json_ready(obj), indent=2) + "\n")


def json_ready(obj):
    """``obj`` with JSON-ready values: string keys, lists for tuples and arrays, numpy scalars as Python
    numbers, floats rounded to 6 decimals, NaN and infinities as None."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return None if not np.isfinite(v) else round(v, 6)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def format_table(header, rows):
    """A plain-text table with aligned columns (floats to 2 decimals)."""
    cells = [[_fmt(c) for c in r] for r in [header] + list(rows)]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(r, widths))) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"


def _fmt(v):
    if isinstance(v, (float, np.floating)):
        return "nan" if not np.isfinite(v) else f"{v:.2f}"
    return str(v)


def to_pil(img):
    """An RGB Pillow image of ``img`` ((H, W, 3) or (H, W) float in [0, 1], clipped; 8-bit, rounded)."""
    from PIL import Image

    a = np.clip(np.rint(np.clip(np.asarray(img, dtype=np.float32), 0, 1) * 255), 0, 255).astype(np.uint8)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    return Image.fromarray(a[:, :, :3], "RGB")


def from_pil(im):
    """A Pillow image as (H, W, C) float32 in [0, 1]."""
    return np.asarray(im, dtype=np.float32) / 255.0


def fit_height(img, height):
    """``img`` (H, W, 3) float32 resized (bilinear, through 8 bits) to ``height`` rows, aspect kept;
    returned as is when it has that height already."""
    from PIL import Image

    if img.shape[0] == height:
        return img
    w = max(1, int(round(img.shape[1] * height / img.shape[0])))
    return from_pil(to_pil(img).resize((w, height), Image.BILINEAR))


def contact_sheet(rows, column_labels=None, row_labels=None, scale=0.5, pad=4):
    """Tile images into a grid with text labels.

    Parameters
    ----------
    rows : list of list of (H, W, 3) float32
        Images in [0, 1]; all of one size.
    column_labels : list of str or None
    row_labels : list of str or None
        Drawn in each row's first tile.
    scale : float
        Tile size relative to the images.

    Returns
    -------
    (H', W', 3) float32
    """
    from PIL import Image, ImageDraw

    h, w = rows[0][0].shape[:2]
    th, tw = max(1, int(round(h * scale))), max(1, int(round(w * scale)))
    ncol = max(len(r) for r in rows)
    top = 16 if column_labels else 0
    sheet = Image.new("RGB", (ncol * (tw + pad) + pad, top + len(rows) * (th + pad) + pad), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    for j, lab in enumerate(column_labels or []):
        draw.text((pad + j * (tw + pad) + 2, 3), str(lab), fill=(235, 235, 235))
    for i, row in enumerate(rows):
        for j, img in enumerate(row):
            tile = to_pil(img).resize((tw, th), Image.BILINEAR)
            sheet.paste(tile, (pad + j * (tw + pad), top + pad + i * (th + pad)))
        if row_labels:
            x, y = pad + 2, top + pad + i * (th + pad) + 2
            draw.rectangle([x - 1, y - 1, x + 6 * len(str(row_labels[i])) + 2, y + 11], fill=(0, 0, 0))
            draw.text((x, y), str(row_labels[i]), fill=(255, 255, 0))
    return from_pil(sheet)


_COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14), (23, 190, 207)]


def line_plot(series, hlines=None, title="", xlabel="", ylabel="", size=(640, 420), log_y=False):
    """Draw a line plot.

    Parameters
    ----------
    series : dict str -> (k,) float
        Curves over x = 1..k.
    hlines : dict str -> float or None
        Horizontal reference lines (dashed), e.g. baselines.
    log_y : bool

    Returns
    -------
    (H, W, 3) float32
    """
    from PIL import Image, ImageDraw

    W, H = size
    left, right, top, bottom = 64, 170, 40, 44
    im = Image.new("RGB", (W, H), (255, 255, 255))
    d = ImageDraw.Draw(im)
    vals = [np.asarray(v, dtype=np.float64) for v in series.values()]
    allv = np.concatenate(vals + [np.asarray(list((hlines or {}).values()), dtype=np.float64)])
    allv = allv[np.isfinite(allv)]
    kmax = max(len(v) for v in vals)
    if log_y:
        allv = allv[allv > 0]
    lo, hi = (float(allv.min()), float(allv.max())) if allv.size else (0.0, 1.0)
    if not log_y:
        lo = min(0.0, lo)
    if hi <= lo:
        hi = lo + 1.0

    def fy(v):
        if log_y:
            t = (np.log10(max(v, 1e-12)) - np.log10(lo)) / max(np.log10(hi) - np.log10(lo), 1e-12)
        else:
            t = (v - lo) / (hi - lo)
        return top + (1 - t) * (H - top - bottom)

    def fx(i):
        return left + (i - 1) / max(kmax - 1, 1) * (W - left - right)

    d.rectangle([left, top, W - right, H - bottom], outline=(0, 0, 0))
    for t in np.linspace(0, 1, 6):
        v = 10 ** (np.log10(lo) + t * (np.log10(hi) - np.log10(lo))) if log_y else lo + t * (hi - lo)
        y = fy(v)
        d.line([left - 4, y, left, y], fill=(0, 0, 0))
        d.text((4, y - 5), f"{v:.3g}", fill=(0, 0, 0))
    for t in np.linspace(0, 1, 6):
        i = 1 + t * (kmax - 1)
        x = fx(i)
        d.line([x, H - bottom, x, H - bottom + 4], fill=(0, 0, 0))
        d.text((x - 6, H - bottom + 7), f"{int(round(i))}", fill=(0, 0, 0))
    d.text((4, 4), title, fill=(0, 0, 0))
    d.text(((left + W - right) // 2 - 3 * len(xlabel), H - 16), xlabel, fill=(0, 0, 0))
    d.text((4, top - 16), ylabel, fill=(0, 0, 0))
    legend_y = top
    for c, (name, v) in enumerate(series.items()):
        col = _COLOURS[c % len(_COLOURS)]
        pts = [(fx(i + 1), fy(float(x))) for i, x in enumerate(v) if np.isfinite(x)]
        if len(pts) > 1:
            d.line(pts, fill=col, width=2)
        d.line([W - right + 10, legend_y + 5, W - right + 30, legend_y + 5], fill=col, width=2)
        d.text((W - right + 34, legend_y), str(name), fill=(0, 0, 0))
        legend_y += 14
    for c, (name, v) in enumerate((hlines or {}).items()):
        col = _COLOURS[(c + len(series)) % len(_COLOURS)]
        y = fy(float(v))
        for x0 in range(left, W - right, 12):
            d.line([x0, y, min(x0 + 6, W - right), y], fill=col, width=1)
        d.line([W - right + 10, legend_y + 5, W - right + 16, legend_y + 5], fill=col)
        d.line([W - right + 22, legend_y + 5, W - right + 30, legend_y + 5], fill=col)
        d.text((W - right + 34, legend_y), str(name), fill=(0, 0, 0))
        legend_y += 14
    return from_pil(im)


def write_contact_sheet(path, rows, column_labels=None, row_labels=None, scale=0.5):
    """:func:`contact_sheet` written as an image file."""
    return write_image(Path(path), contact_sheet(rows, column_labels, row_labels, scale))


def write_plot(path, series, hlines=None, **kw):
    """:func:`line_plot` written as an image file."""
    return write_image(Path(path), line_plot(series, hlines, **kw))

"""The contact sheet: labelled thumbnails of the examples and some held-out renders."""

import numpy as np

#: Held-out images shown on the sheet (after all examples).
SHEET_HELDOUT = 10
COLUMNS = 6


def contact_sheet(rendered, cfg):
    """Tile ``rendered`` {(folder, name): (H, W, 3) uint8} -> (h, w, 3) float32 image.

    Examples first (in order), then up to :data:`SHEET_HELDOUT` held-out images;
    each labelled with its folder and name.
    """
    from PIL import Image, ImageDraw

    items = [k for k in rendered if k[0] == "examples"] + [k for k in rendered if k[0] == "heldout"][:SHEET_HELDOUT]
    tw = 150
    th = int(round(tw * cfg.height / cfg.width))
    label_h = 14
    rows = (len(items) + COLUMNS - 1) // COLUMNS
    sheet = Image.new("RGB", (COLUMNS * tw, rows * (th + label_h)), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    for i, key in enumerate(items):
        img = Image.fromarray(rendered[key]).resize((tw, th), Image.Resampling.LANCZOS)
        x, y = (i % COLUMNS) * tw, (i // COLUMNS) * (th + label_h)
        sheet.paste(img, (x, y))
        tag = "ex" if key[0] == "examples" else "held-out"
        draw.text((x + 3, y + th + 1), f"{tag}: {key[1]}"[:26], fill=(230, 230, 230))
    return np.asarray(sheet, dtype=np.float32) / 255.0

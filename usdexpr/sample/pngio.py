"""Fast deterministic PNG writing for the many rendered frames (8-bit RGB, atomic)."""

import numpy as np

from ..errors import ImageReadError
from ..io.atomic import atomic_path

#: zlib level of the rendered PNGs: lower than OpenImageIO's default (6), which writes the many
#: frames several times slower for files only a little smaller.
PNG_COMPRESSION = 3


def write_png(path, rgb):
    """Write ``rgb`` (H, W, 3) uint8 to ``path`` as PNG, atomically, through OpenImageIO."""
    import OpenImageIO as oiio

    arr = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w, c = arr.shape
    spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
    spec.attribute("png:compressionLevel", PNG_COMPRESSION)
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise ImageReadError(f"{path}: cannot open for writing ({oiio.geterror().strip()})")
        ok = out.write_image(arr)
        out.close()
        if not ok:
            raise ImageReadError(f"{path}: write failed ({out.geterror()})")

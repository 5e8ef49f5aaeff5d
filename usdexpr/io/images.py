"""Image reading and writing through OpenImageIO.

Arrays are ``(H, W, C) float32``. 8-bit and 16-bit files are scaled to
[0, 1]; EXR and other float files are returned as stored (linear). Writes are
atomic and deterministic (no timestamps are written into the files). A fourth
channel is data, not coverage: colour is never premultiplied by it or divided
by it on the way in or out (OpenImageIO's ``oiio:UnassociatedAlpha``), so
RGB under a zero alpha survives a PNG round trip.
"""

from pathlib import Path

import numpy as np

from ..errors import ImageReadError
from .atomic import atomic_path

#: Extensions usdexpr reads as images, in the order used to look beside a points file.
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr")


def read_image(path, channels=3):
    """Read an image file.

    Parameters
    ----------
    path : str or Path
    channels : int or None
        Keep this many channels (3 drops alpha; grey is repeated). None keeps all.

    Returns
    -------
    image : (H, W, C) float32
    """
    import OpenImageIO as oiio

    path = Path(path)
    if not path.is_file():
        raise ImageReadError(f"{path}: image file does not exist")
    inp = _open_input(path)
    try:
        pixels = inp.read_image(format=oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise ImageReadError(f"{path}: image data is unreadable ({oiio.geterror().strip()})")
    img = np.asarray(pixels, dtype=np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if channels is not None:
        if img.shape[2] == 1:
            img = np.repeat(img, channels, axis=2)
        elif img.shape[2] < channels:
            raise ImageReadError(f"{path}: has {img.shape[2]} channels, need {channels}")
        img = img[:, :, :channels]
    return np.ascontiguousarray(img)


def _open_input(path):
    """An open OpenImageIO ``ImageInput`` of ``path``, or an :class:`ImageReadError`."""
    import OpenImageIO as oiio

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise ImageReadError(f"{path}: cannot read image ({oiio.geterror().strip() or 'unknown format'}); "
                             f"valid: any format OpenImageIO reads, e.g. {', '.join(IMAGE_EXTENSIONS)}")
    return inp


def _spec(path):
    inp = _open_input(path)
    try:
        return inp.spec()
    finally:
        inp.close()


def image_size(path):
    """Return ``(width, height)`` of an image file without reading its pixels."""
    return image_spec(path)[:2]


def image_spec(path):
    """``(width, height, channels)`` of an image file without reading its pixels."""
    spec = _spec(path)
    return spec.width, spec.height, spec.nchannels


def image_bits(path):
    """Bits per channel of an image file: 8, 16, or 32 (any other format), without reading its pixels."""
    fmt = str(_spec(path).format)
    return 8 if fmt in ("uint8", "int8") else 16 if fmt in ("uint16", "int16") else 32


def write_image(path, image, bits=None):
    """Write ``image`` atomically; the format follows the extension.

    Parameters
    ----------
    path : str or Path
    image : (H, W, C) or (H, W) float array
        [0, 1] for integer formats; linear values for EXR.
    bits : {8, 16, None}
        Integer depth for PNG/TIFF; None means 8 for PNG/JPEG/TIFF and half
        float for EXR.
    """
    import OpenImageIO as oiio

    path = Path(path)
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    h, w, c = img.shape
    ext = path.suffix.lower()
    if ext == ".exr":
        fmt = oiio.HALF if bits is None else oiio.FLOAT
        data = img
    else:
        fmt = oiio.UINT16 if bits == 16 else oiio.UINT8
        scale = 65535.0 if bits == 16 else 255.0
        dtype = np.uint16 if bits == 16 else np.uint8
        data = np.clip(np.rint(np.clip(img, 0.0, 1.0) * scale), 0, scale).astype(dtype)
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    if ext == ".exr":
        spec.attribute("compression", "zip")
        # OpenImageIO stamps EXRs with the current time (capDate) unless DateTime
        # is set; an empty value omits it, so the same pixels give the same bytes.
        spec.attribute("DateTime", "")
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise ImageReadError(f"{path}: cannot write images of this format ({oiio.geterror().strip()})")
        if not out.open(str(tmp), spec):
            raise ImageReadError(f"{path}: cannot open for writing ({out.geterror()})")
        ok = out.write_image(data)
        out.close()
        if not ok:
            raise ImageReadError(f"{path}: write failed ({out.geterror()})")
    return path

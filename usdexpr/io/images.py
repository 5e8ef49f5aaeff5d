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

from ..errors import ImageReadError, OutputError
from .atomic import atomic_path

#: Largest image file read (bytes): a 16384 x 16384 float RGBA EXR is 4 GiB uncompressed.
MAX_IMAGE_FILE_BYTES = 4 << 30

#: Most pixel values an image may hold to be read (width x height x channels): 16384 x 16384 x 4.
MAX_IMAGE_VALUES = 16384 * 16384 * 4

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
    if path.stat().st_size > MAX_IMAGE_FILE_BYTES:
        raise ImageReadError(f"{path}: image file is {path.stat().st_size} bytes; at most {MAX_IMAGE_FILE_BYTES} "
                             "are read")
    inp = _open_input(path)
    try:
        spec = inp.spec()
        if spec.width * spec.height * max(spec.nchannels, 1) > MAX_IMAGE_VALUES:
            raise ImageReadError(f"{path}: image is {spec.width}x{spec.height} with {spec.nchannels} channels; "
                                 f"at most {MAX_IMAGE_VALUES} values are read")
        pixels = inp.read_image(format=oiio.FLOAT)
        reason = "" if pixels is not None else (inp.geterror() or oiio.geterror())
    finally:
        inp.close()
    if pixels is None:
        reason = " ".join(str(reason).split()) or "the file is truncated or its data is corrupt"
        raise ImageReadError(f"{path}: image data is unreadable ({reason}); valid: a complete image file")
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


#: How a complete file of a format ends (PNG's IEND chunk, JPEG's end-of-image marker): OpenImageIO's
#: PNG writer does not report a failed write, so a truncated file is recognised by its missing end.
_TRAILERS = {".png": b"IEND\xaeB`\x82", ".jpg": b"\xff\xd9", ".jpeg": b"\xff\xd9"}

#: Free space a JPEG write needs, at most, against its raw pixels (JPEG of noise at high quality can
#: exceed the raw size). libjpeg ends the process on a failed write instead of reporting it, so the space
#: is checked before its encoder runs; the other formats' failed writes are caught after the fact.
IMAGE_SPACE_FACTOR = 2.0

#: Bytes of headers and metadata an image file carries beyond its pixels, at most.
IMAGE_SPACE_OVERHEAD = 1 << 16


def _require_space(path, raw_bytes):
    """Raise :class:`OutputError` when ``path``'s file system has less free space than a JPEG of
    ``raw_bytes`` pixel bytes may need (checked before encoding; see :data:`IMAGE_SPACE_FACTOR`)."""
    import os

    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):
        return  # no statvfs (Windows) or an unreadable folder: atomic_path reports what fails
    free = st.f_bavail * st.f_frsize
    need = int(IMAGE_SPACE_FACTOR * raw_bytes) + IMAGE_SPACE_OVERHEAD
    if free < need:
        raise OutputError(f"{path}: cannot write (no space left on device: {free} bytes free, the image may need "
                          f"{need})" + ("; the previous file is unchanged" if path.exists() else ""))


def _ends_with(path, trailer):
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        if size < len(trailer):
            return False
        f.seek(size - len(trailer))
        return f.read() == trailer


def _clean(message, tmp, path):
    """An OpenImageIO message on one line, with the temporary file's name replaced by the target's."""
    return " ".join(str(message).replace(str(tmp), str(path)).split())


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
    # OpenImageIO stamps EXRs (capDate) and TIFFs (DateTime) with the current time unless
    # DateTime is set; an empty value omits it, so the same pixels give the same bytes.
    spec.attribute("DateTime", "")
    if ext in (".jpg", ".jpeg"):
        _require_space(path, data.nbytes)
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            oiio.geterror()
            raise OutputError(f"{path}: cannot write images of this format {ext or '(no extension)'!r}; "
                              f"valid: {', '.join(IMAGE_EXTENSIONS)}")
        if not out.open(str(tmp), spec):
            raise OutputError(f"{path}: cannot open for writing ({_clean(out.geterror(), tmp, path)})")
        ok = out.write_image(data)
        err = "" if ok else out.geterror()
        closed = out.close()
        if not closed and not err:
            err = out.geterror()
        if not (ok and closed):
            raise OutputError(f"{path}: write failed ({_clean(err, tmp, path) or 'the file could not be completed'})"
                              + ("; the previous file is unchanged" if path.exists() else ""))
        trailer = _TRAILERS.get(ext)
        if trailer is not None and not _ends_with(tmp, trailer):
            raise OutputError(f"{path}: write failed (the {ext} file came out truncated: no space left on device?)"
                              + ("; the previous file is unchanged" if path.exists() else ""))
    return path

"""Image reading and writing through OpenImageIO (PNG encoding through OpenCV's libpng).

Arrays are ``(H, W, C) float32``. 8-bit and 16-bit files are scaled to
[0, 1]; EXR and other float files are returned as stored (linear). Writes are
atomic and deterministic (no timestamps are written into the files). A fourth
channel is data, not coverage: colour is never premultiplied by it or divided
by it on the way in or out (OpenImageIO's ``oiio:UnassociatedAlpha``), so
RGB under a zero alpha survives a PNG round trip.

PNG files are encoded by OpenCV's libpng with zlib's run-length strategy by
default (:data:`PNG_COMPRESSION`): several times faster than zlib's level 6 at
about its size (``docs/measurements.md``). :class:`BackgroundWriter` runs such writes on a
worker thread so a sequence's next frame is computed while the last one is
encoded (zlib and OpenCV release the GIL).
"""

import threading
from collections import deque
from pathlib import Path

import numpy as np

from ..errors import ImageReadError, InputError, OutputError
from .atomic import atomic_path, write_bytes

#: Largest image file read (bytes): a 16384 x 16384 float RGBA EXR is 4 GiB uncompressed.
MAX_IMAGE_FILE_BYTES = 4 << 30

#: Most pixel values an image may hold to be read (width x height x channels): 16384 x 16384 x 4.
MAX_IMAGE_VALUES = 16384 * 16384 * 4

#: Extensions usdexpr reads as images, in the order used to look beside a points file.
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr")


def read_image(path, channels=3, dtype=np.float32):
    """Read an image file.

    Parameters
    ----------
    path : str or Path
    channels : int or None
        Keep this many channels (3 drops alpha; grey is repeated). None keeps all.
    dtype : numpy dtype
        ``np.float32`` (scaled as the module says) or ``np.uint8`` (the file's
        values quantized by OpenImageIO to 0..255: an 8-bit file's own values).

    Returns
    -------
    image : (H, W, C) float32 or uint8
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
        as_bytes = np.dtype(dtype) == np.uint8
        pixels = inp.read_image(format=oiio.UINT8 if as_bytes else oiio.FLOAT)
        reason = "" if pixels is not None else (inp.geterror() or oiio.geterror())
    finally:
        inp.close()
    if pixels is None:
        reason = " ".join(str(reason).split()) or "the file is truncated or its data is corrupt"
        raise ImageReadError(f"{path}: image data is unreadable ({reason}); valid: a complete image file")
    img = np.asarray(pixels, dtype=np.uint8 if as_bytes else np.float32)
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


#: The default PNG compression: zlib's run-length strategy (``Z_RLE``) with libpng's adaptive row filters.
#: On 600x800 photos and renders it is as fast as level 1 and about as small as level 6.
PNG_COMPRESSION = "rle"

#: The default EXR compression (lossless, zlib over 16-row blocks).
EXR_COMPRESSION = "zip"

#: The lossless OpenEXR compressions :func:`write_image` accepts.
EXR_COMPRESSIONS = ("none", "rle", "zips", "zip", "piz")


def _png_params(compression, path):
    """OpenCV ``imencode`` parameters of a PNG ``compression`` ('rle' or a zlib level 0-9)."""
    import cv2

    if compression is None:
        compression = PNG_COMPRESSION
    if compression == "rle":
        return [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    if compression == "rle-avg":   # the same with libpng's Average filter on every row: about half the time
        return [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_AVG]
    if isinstance(compression, (int, np.integer)) and not isinstance(compression, bool) and 0 <= compression <= 9:
        return [cv2.IMWRITE_PNG_COMPRESSION, int(compression),
                cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_DEFAULT]
    raise InputError(f"{path}: PNG compression {compression!r}; valid: 'rle', 'rle-avg' or a zlib level 0-9")


def write_image(path, image, bits=None, compression=None):
    """Write ``image`` atomically; the format follows the extension.

    Parameters
    ----------
    path : str or Path
    image : (H, W, C) or (H, W) float array, or uint8 array
        [0, 1] for integer formats; linear values for EXR. A uint8 array is
        taken as 8-bit values (0..255) and written as they are to an 8-bit file.
    bits : {8, 16, None}
        Integer depth for PNG/TIFF; None means 8 for PNG/JPEG/TIFF and half
        float for EXR.
    compression : str or int or None
        PNG: ``'rle'`` (zlib's run-length strategy, :data:`PNG_COMPRESSION`, the
        default), ``'rle-avg'`` (the same with the Average row filter on every row instead of
        libpng's adaptive choice: about half the time, a few percent larger) or a zlib level
        0-9 with zlib's default strategy (6 is libpng's usual default). EXR: one of
        :data:`EXR_COMPRESSIONS` (default :data:`EXR_COMPRESSION`). Other formats take None. Every choice is
        lossless and deterministic: the same pixels give the same bytes.

    Raises
    ------
    InputError
        ``compression`` is not valid for the format.
    OutputError
        The file cannot be written (the previous file, if any, is unchanged).
    """
    path = Path(path)
    ext = path.suffix.lower()
    image = np.asarray(image)
    if image.dtype == np.uint8 and ext != ".exr" and bits in (None, 8):
        img = image[:, :, None] if image.ndim == 2 else image
    else:
        img = np.asarray(image, dtype=np.float32)
        if img.ndim == 2:
            img = img[:, :, None]
        if image.dtype == np.uint8:
            img = img / np.float32(255.0)
    h, w, c = img.shape
    if ext == ".exr":
        data = img
        exr = EXR_COMPRESSION if compression is None else compression
        if exr not in EXR_COMPRESSIONS:
            raise InputError(f"{path}: EXR compression {compression!r}; valid: {', '.join(EXR_COMPRESSIONS)}")
    else:
        if compression is not None and ext != ".png":
            raise InputError(f"{path}: compression {compression!r} is for PNG and EXR files; valid for "
                             f"{ext or '(no extension)'}: None")
        scale = 65535.0 if bits == 16 else 255.0
        dtype = np.uint16 if bits == 16 else np.uint8
        if img.dtype == np.uint8:
            data = img
        else:
            # rint(clip(v, 0, 1) * scale) in one float32 buffer (NaN stays NaN, as before): already in 0..scale
            data = np.clip(img, 0.0, 1.0)
            data *= scale
            np.rint(data, out=data)
            data = data.astype(dtype)
    if ext == ".png" and c in (1, 3, 4):
        return _write_png(path, data, _png_params(compression, path))
    import OpenImageIO as oiio   # every other format (a PNG needs OpenCV alone)

    if ext == ".exr":
        fmt = oiio.HALF if bits is None else oiio.FLOAT
    else:
        fmt = oiio.UINT16 if bits == 16 else oiio.UINT8
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    if ext == ".exr":
        spec.attribute("compression", exr)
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


def _write_png(path, data, params):
    """Encode ``data`` ((H, W, 1|3|4) uint8 or uint16, RGB order) as PNG in memory and write it atomically."""
    import cv2

    if data.shape[2] == 3:
        data = data[:, :, ::-1]
    elif data.shape[2] == 4:
        data = data[:, :, [2, 1, 0, 3]]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(data), params)
    if not ok:
        raise OutputError(f"{path}: write failed (the PNG encoder refused a {data.shape[1]}x{data.shape[0]} "
                          f"{data.dtype} image with {data.shape[2]} channels)")
    write_bytes(path, buf.data)
    return path


class BackgroundWriter:
    """Run write jobs on worker threads, in submission order, while the caller computes the next frame.

    A job is any callable (typically an encode and an atomic write:
    :func:`write_image`); its bytes do not depend on the thread or on when it
    runs, so outputs stay byte-identical run to run. At most ``max_pending``
    jobs are queued or running: :meth:`submit` waits beyond that, which bounds
    the frames held in memory. A job's error is raised in the caller at the
    next :meth:`submit`, :meth:`wait` or :meth:`close`.

    Parameters
    ----------
    workers : int
        Worker threads (1: jobs run one after another, in order).
    max_pending : int
        Jobs queued or running at most (>= 1).
    """

    def __init__(self, workers=1, max_pending=2):
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(max_workers=max(1, int(workers)), thread_name_prefix="usdexpr-write")
        self._pending = deque()
        self._max = max(1, int(max_pending))
        self._lock = threading.Lock()

    def submit(self, fn, *args, **kwargs):
        """Queue ``fn(*args, **kwargs)``; returns its ``concurrent.futures.Future``.

        Waits while ``max_pending`` jobs are outstanding; raises the error of a finished job.
        """
        with self._lock:
            if self._pool is None:
                raise OutputError("the background writer is closed")
            self._reap(block=False)
            while len(self._pending) >= self._max:
                self._pending.popleft().result()
            fut = self._pool.submit(fn, *args, **kwargs)
            self._pending.append(fut)
            return fut

    def _reap(self, block):
        while self._pending and (block or self._pending[0].done()):
            self._pending.popleft().result()

    def wait(self):
        """Wait for every queued job; raise the first error among them."""
        with self._lock:
            try:
                self._reap(block=True)
            except BaseException:
                self._cancel()
                raise

    def _cancel(self):
        for fut in self._pending:
            fut.cancel()
        for fut in self._pending:
            if not fut.cancelled():
                fut.exception()
        self._pending.clear()

    def close(self, abort=False):
        """Finish (``abort=False``: every job, raising the first error) or drop (``abort=True``: jobs not
        started are cancelled, running ones finish, errors are ignored) the queue; stop the threads."""
        if self._pool is None:
            return
        try:
            if abort:
                with self._lock:
                    self._cancel()
            else:
                self.wait()
        finally:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(abort=exc_type is not None)
        return False

"""Decoding the frames of a video and of a folder of photos, as 8-bit sRGB arrays for a face tracker.

A video is anything OpenCV's FFmpeg backend (in the opencv-contrib-python
wheel) decodes: mp4, mov, mkv, avi, webm, ... Frames are numbered from 0,
the source's frame index in decoding order. A folder of photos is its ``NAME.png|jpg|jpeg|tif|tiff|exr`` files
(OpenImageIO), sorted by name; linear EXR is encoded with the sRGB curve
and 16-bit files are rounded to 8 bits, since trackers take 8-bit sRGB.

Every array is ``(H, W, 3) uint8``, RGB, row 0 at the top. Decoding is
deterministic: the same file gives the same arrays.
"""

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .images import IMAGE_EXTENSIONS, read_image

__all__ = ["VIDEO_EXTENSIONS", "VideoInfo", "is_photo", "list_photos", "quiet_native_stderr", "read_photo_rgb8",
           "video_info", "video_frames"]

#: Usual video file endings, for messages; any file that is not a photo is tried as a video.
VIDEO_EXTENSIONS = (".mp4", ".mov", ".m4v", ".mkv", ".avi", ".webm", ".mpg", ".mpeg", ".wmv", ".flv")


@dataclass(frozen=True)
class VideoInfo:
    """What a video's container says about it.

    Attributes
    ----------
    path : Path
    fps : float
        Frames per second (the container's average rate).
    size : (int, int)
        (width, height) in pixels.
    frame_count : int or None
        The container's frame count (an estimate for some formats), None when it gives none.
    """

    path: Path
    fps: float
    size: tuple
    frame_count: object


def is_photo(path):
    """Whether ``path``'s extension is one of the image formats usdexpr reads (``IMAGE_EXTENSIONS``)."""
    return Path(path).suffix.lower() in IMAGE_EXTENSIONS


def list_photos(folder):
    """The photos of a folder: its ``NAME.png|jpg|jpeg|tif|tiff|exr`` files (not hidden), sorted by name.

    Raises
    ------
    InputError
        When ``folder`` is not a folder or holds no photo.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of photos")
    photos = [p for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".") and is_photo(p)]
    if not photos:
        raise InputError(f"{folder}: no photos in the folder; valid: NAME" + "|".join(IMAGE_EXTENSIONS))
    stems = {}
    for p in photos:
        if p.stem in stems:
            raise InputError(f"{p}: a second photo named {p.stem!r} (already {stems[p.stem].name}); "
                             "each photo's points go to NAME.json, so keep one")
        stems[p.stem] = p
    return photos


def read_photo_rgb8(path):
    """One photo as ``(H, W, 3) uint8`` sRGB.

    8-bit files are returned as stored; 16-bit and float files are rounded
    to 8 bits; EXR, which holds linear values, is encoded with the sRGB
    transfer curve first. Grey is repeated into three channels, alpha dropped.
    """
    path = Path(path)
    img = read_image(path, channels=3)
    if path.suffix.lower() == ".exr":
        lin = np.clip(img, 0.0, 1.0)
        img = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
    return np.clip(np.rint(np.clip(img, 0.0, 1.0) * 255.0), 0, 255).astype(np.uint8)


@contextlib.contextmanager
def quiet_native_stderr():
    """Silence file descriptor 2 for the block: native libraries' log lines (FFmpeg's, MediaPipe's).

    Python's own ``sys.stderr`` goes to the same descriptor, so nothing
    should be printed in the block; where the descriptor cannot be
    duplicated, nothing is silenced.
    """
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _not_a_video(path, why):
    return InputError(f"{path}: cannot decode it as a video ({why}); valid: a video file OpenCV's FFmpeg decodes "
                      f"({', '.join(VIDEO_EXTENSIONS[:4])}, ...) or a folder of photos")


def _open_cv(path):
    """An opened ``cv2.VideoCapture`` of ``path`` (FFmpeg's complaints silenced), or an InputError."""
    import cv2

    with quiet_native_stderr():
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        raise _not_a_video(path, "OpenCV's FFmpeg backend opens no video stream in it")
    return cap


def video_info(path):
    """The frame rate, size and frame count of a video (:class:`VideoInfo`), without decoding its frames.

    Raises
    ------
    InputError
        When the file does not exist, is a photo, or OpenCV's FFmpeg backend does not decode it.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    if is_photo(path):
        raise InputError(f"{path}: a photo, not a video; valid: a video, or a folder of photos")
    cap = _open_cv(path)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    if w <= 0 or h <= 0:
        raise _not_a_video(path, f"its video stream reports a {w}x{h} frame")
    return VideoInfo(path, fps if fps > 0 else None, (w, h), n if n > 0 else None)


def video_frames(path, first=0, last=None):
    """Decode a video's frames ``first..last`` (inclusive, 0-based), in order.

    Frames before ``first`` are skipped without conversion. Decoding stops
    at ``last`` or at the end of the file, whichever comes first; the
    caller sees from the last number yielded where the file ended.

    Parameters
    ----------
    path : str or Path
    first : int
        >= 0.
    last : int or None
        None: to the end.

    Yields
    ------
    (int, (H, W, 3) uint8)
        The frame number and the frame, RGB.

    Raises
    ------
    InputError
        When OpenCV's FFmpeg backend does not decode the file.
    """
    path = Path(path)
    video_info(path)
    yield from _frames_cv(path, first, last)


def _frames_cv(path, first, last):
    import cv2

    cap = _open_cv(path)
    try:
        n = 0
        while last is None or n <= last:
            if n < first:
                if not cap.grab():
                    return
            else:
                ok, frame = cap.read()
                if not ok:
                    return
                if frame.ndim == 2:
                    frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
                else:
                    frame = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                yield n, np.ascontiguousarray(frame)
            n += 1
    finally:
        cap.release()

"""H.264 movies through imageio-ffmpeg (the ffmpeg binary it ships on PyPI; no system ffmpeg).

Bit-exact encoder flags keep the bytes free of timestamps and version strings,
so the same frames give the same file.
"""

import re
from pathlib import Path

import numpy as np

from ..errors import InputError, StageError
from .atomic import atomic_path

__all__ = ["MovieWriter", "write_movie", "read_movie"]


class MovieWriter:
    """Stream frames into an H.264 movie with imageio-ffmpeg (its bundled ffmpeg); atomic.

    The movie appears at ``path`` only when the writer closes without error.
    Odd frame sizes are padded by one edge row/column (yuv420p needs even sizes).

    Parameters
    ----------
    path : path
    fps : float
    """

    def __init__(self, path, fps):
        self.path = Path(path)
        self.size, self.count = None, 0
        self._ctx = atomic_path(self.path)
        tmp = self._ctx.__enter__()
        try:
            import imageio.v2 as imageio

            self._w = imageio.get_writer(str(tmp), format="FFMPEG", mode="I", fps=float(fps), codec="libx264",
                                         pixelformat="yuv420p", macro_block_size=1, quality=8,
                                         ffmpeg_log_level="error",
                                         ffmpeg_params=["-threads", "1", "-fflags", "+bitexact", "-flags:v", "+bitexact"])
        except Exception as exc:
            self._ctx.__exit__(type(exc), exc, None)
            raise StageError(f"{self.path}: cannot start the movie encoder ({exc}); "
                              "pip install imageio imageio-ffmpeg") from None

    def append(self, frame):
        """Add one frame: (H, W, 3) uint8, or float in [0, 1]. Every frame must have the first one's size."""
        f = np.asarray(frame)
        if f.dtype != np.uint8:
            f = np.clip(np.rint(f.astype(np.float32)[..., :3] * 255), 0, 255).astype(np.uint8)
        if self.size is None:
            self.size = f.shape[:2]
        elif f.shape[:2] != self.size:
            raise InputError(f"{self.path}: frame {self.count} is {f.shape[1]}x{f.shape[0]}, the first was "
                             f"{self.size[1]}x{self.size[0]}; a movie needs one size")
        self.count += 1
        if f.shape[0] % 2 or f.shape[1] % 2:
            f = np.pad(f, ((0, f.shape[0] % 2), (0, f.shape[1] % 2), (0, 0)), mode="edge")
        self._w.append_data(f)

    def close(self, exc=None):
        self._w.close()
        if exc is None:
            self._ctx.__exit__(None, None, None)
        else:
            self._ctx.__exit__(type(exc), exc, None)

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        self.close(ev)


def write_movie(frames, path, fps):
    """Encode an iterable of frames (uint8, or float in [0, 1]) to an H.264 movie at ``path``, atomically.

    Returns
    -------
    int
        Number of frames written.
    """
    with MovieWriter(path, fps) as mw:
        for f in frames:
            mw.append(f)
        if mw.count == 0:
            raise InputError(f"{path}: no frames to write")
    return mw.count


def read_movie(path):
    """Decode a movie to (F, H, W, 3) uint8 (for tests and measurements; small movies only)."""
    import subprocess

    import imageio_ffmpeg

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    probe = subprocess.run([exe, "-i", str(path)], capture_output=True, text=True)
    m = re.search(r"Video:.*?(\d{2,5})x(\d{2,5})", probe.stderr)
    if not m:
        raise StageError(f"{path}: not a readable movie")
    w, h = int(m.group(1)), int(m.group(2))
    raw = subprocess.run([exe, "-loglevel", "error", "-i", str(path), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                         capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, h, w, 3)

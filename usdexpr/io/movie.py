"""H.264 movies through imageio-ffmpeg (the ffmpeg binary it ships on PyPI; no system ffmpeg).

Bit-exact encoder flags keep the bytes free of timestamps and version strings,
so the same frames give the same file.
"""

import re
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError, StageError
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
        self._tmp = tmp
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
        try:
            self._w.append_data(f)
        except Exception as exc:  # the encoder died: a full disk, a killed ffmpeg
            raise OutputError(f"{self.path}: cannot write the movie at frame {self.count - 1} "
                              f"({_one_line(exc)})") from None

    def close(self, exc=None):
        """Finish the movie: on success (``exc`` None) it appears at ``path``; otherwise the partial file
        is removed. Raises :class:`OutputError` when the encoder fails to finish."""
        failure = None
        try:
            self._w.close()
        except Exception as e:  # ffmpeg could not finish the file (no space left, ...)
            failure = OutputError(f"{self.path}: cannot write the movie ({_one_line(e)})"
                                  + ("; the previous file is unchanged" if self.path.exists() else ""))
        if exc is None and failure is None:
            problem = mp4_problem(self._tmp)
            if problem is None:
                self._ctx.__exit__(None, None, None)
                return
            # ffmpeg reports a failed write on its stderr and exits 0 through imageio: the file tells
            failure = OutputError(f"{self.path}: cannot write the movie ({problem}; no space left on device?)"
                                  + ("; the previous file is unchanged" if self.path.exists() else ""))
        err = exc if exc is not None else failure
        self._ctx.__exit__(type(err), err, None)
        if exc is None:
            raise failure

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        self.close(ev)


def mp4_problem(path):
    """Why the MP4 at ``path`` is incomplete, or None: its top-level boxes must tile the file exactly and
    include the ``moov`` index that ffmpeg writes last."""
    import struct

    try:
        size = Path(path).stat().st_size
        types = []
        with open(path, "rb") as f:
            pos = 0
            while pos < size:
                f.seek(pos)
                head = f.read(8)
                if len(head) < 8:
                    return f"a truncated box at byte {pos}"
                n, kind = struct.unpack(">I4s", head)
                if n == 1:
                    big = f.read(8)
                    if len(big) < 8:
                        return f"a truncated box at byte {pos}"
                    n = struct.unpack(">Q", big)[0]
                elif n == 0:
                    n = size - pos
                if n < 8 or pos + n > size:
                    return f"box {kind!r} at byte {pos} runs past the end of the file"
                types.append(kind)
                pos += n
    except OSError as exc:
        return f"unreadable ({exc.strerror})"
    if b"moov" not in types:
        return "no moov index: the encoder did not finish the file"
    return None


def _one_line(exc):
    """The last non-empty line of an exception's text (ffmpeg's own error), or its type's name."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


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

"""Real-face tracking: MediaPipe Face Mesh (478 points with irises) on a video or a folder of photos.

The raw inputs of DESIGN.md from real captures:

- A video is tracked in MediaPipe's video mode (each frame's face region
  follows from the previous frame's points; the face detector runs where no
  face is followed), through every frame of ``frames`` (A..B inclusive,
  0-based source frame numbers); ``every`` thins what is written, so a
  frame's points do not depend on it. It gives a JSON sequence
  ``{"layout": "mediapipe478", "fps": F, "frame_numbers": [...], "frames": [[[x, y], ...] | null, ...]}``
  (``frame_numbers``, which readers need not read, says which source frame
  each entry is) and, with ``images_out``, the raw example format that
  ``usdexpr select-examples`` and ``usdexpr build`` read: ``frame.NNNN.png``
  beside ``frame.NNNN.json`` for each frame with a face.
- A folder of photos is tracked in static mode (each photo on its own) and
  gives ``NAME.json`` (``{"layout": "mediapipe478", "points": [...]}``)
  beside each photo, or in ``out`` when it is given.

Points are pixels, x right, y down, origin at the top-left pixel's corner
(the layouts' convention). MediaPipe's normalized ``x * width`` puts the
first pixel's centre at 0 (measured: rescaling a frame exactly, 3x by pixel
replication and 1/2 by 2x2 averaging, moves its points by +1.0 and -0.25 px
beyond the scale, as that convention predicts), so half a pixel is added.
MediaPipe's z is not written: the layouts and the points readers of the
synthesis are 2D.

One face per frame: where MediaPipe finds several, the largest (by the area
of its points' bounding box) is kept and the frame is listed in
``TrackSummary.multiple_faces``. Nothing is written unless the whole input
tracks: a photo without a face, a video without any face or a file that
cannot be decoded raise before the first output appears; the frames of
``images_out`` are written into a hidden sibling folder that is renamed into
place at the end.
"""

import contextlib
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DependencyError, InputError, LayoutError, OutputError
from ..io.atomic import check_output_path, fsync_folder, write_text
from ..io.images import write_image
from ..io.points import write_points
from ..io.video import list_photos, quiet_native_stderr, read_photo_rgb8, video_frames, video_info

__all__ = ["LAYOUTS", "MAX_FACES", "TrackSummary", "FaceMeshTracker", "track", "mediapipe_to_pixels"]

#: The layouts a tracker here gives: MediaPipe Face Mesh with the refined irises.
LAYOUTS = ("mediapipe478",)

#: Faces MediaPipe looks for per frame; more than one found is reported, the largest kept.
MAX_FACES = 4

#: Decimals of the JSON sequence's coordinates (1/10000 px; the per-frame files keep 6).
SEQUENCE_DECIMALS = 4

MISSING_MEDIAPIPE = "tracking needs MediaPipe: pip install 'usdexpr[track]'"


@dataclass
class TrackSummary:
    """What :func:`track` did.

    Attributes
    ----------
    out : Path
        The JSON sequence written (video), or the folder the photos' points files went to.
    images_out : Path or None
        The folder of ``frame.NNNN.png`` and ``frame.NNNN.json`` (video with ``images_out``).
    frames : int
        Frames (or photos) tracked and reported: those kept by ``frames`` and ``every``.
    tracked : int
        Of those, the ones with a face.
    null_frames : list of int
        Frame numbers without a face (null in the sequence; no files in ``images_out``).
    multiple_faces : list of int or str
        Frame numbers (video) or photo names where more than one face was found.
    fps : float or None
        The video's frame rate (None for photos).
    size : (int, int) or None
        (width, height) of the frames; for photos, when all have one size.
    seconds : float
    kind : {'video', 'photos'}
    frame_numbers : list of int
        The source frame number of each reported frame (video; empty for photos).
    written : list of Path
        Every file written.
    """

    out: Path
    images_out: object
    frames: int
    tracked: int
    null_frames: list
    multiple_faces: list
    fps: object
    size: object
    seconds: float
    kind: str = "video"
    frame_numbers: list = field(default_factory=list)
    written: list = field(default_factory=list)


def mediapipe_to_pixels(normalized, size):
    """MediaPipe's normalized landmarks -> pixels, x right, y down, origin at the top-left pixel's corner.

    Parameters
    ----------
    normalized : (n, 2) float
        ``landmark.x, landmark.y`` (0..1 across the image; the first pixel's centre at 0).
    size : (int, int)
        (width, height) of the image.

    Returns
    -------
    (n, 2) float64
    """
    w, h = size
    return np.asarray(normalized, dtype=np.float64) * np.array([w, h], dtype=np.float64) + 0.5


class FaceMeshTracker:
    """MediaPipe Face Mesh with refined irises: 478 points of the largest face in an RGB frame.

    Parameters
    ----------
    static : bool
        True: every frame on its own (photos); False: video mode, a frame's
        face region follows from the previous frame's points.

    Raises
    ------
    DependencyError
        When MediaPipe is not installed.
    """

    def __init__(self, static):
        try:
            from mediapipe.python.solutions import face_mesh
        except ImportError:
            raise DependencyError(MISSING_MEDIAPIPE) from None
        with quiet_native_stderr():
            self._mesh = face_mesh.FaceMesh(static_image_mode=static, max_num_faces=MAX_FACES,
                                            refine_landmarks=True, min_detection_confidence=0.5,
                                            min_tracking_confidence=0.5)
            # The graph loads its models on its own threads, logging as it goes; a blank frame waits for them.
            self._mesh.process(np.zeros((64, 64, 3), np.uint8))
        self._face_seen = False

    def __call__(self, rgb):
        """Track one frame.

        Parameters
        ----------
        rgb : (H, W, 3) uint8

        Returns
        -------
        points : (478, 2) float64 or None
            The largest face's points in pixels (corner origin), None without a face.
        faces : int
            How many faces MediaPipe found.
        """
        rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        if not self._face_seen:
            # The first face starts the landmark models, which log once more.
            with quiet_native_stderr():
                result = self._mesh.process(rgb)
        else:
            result = self._mesh.process(rgb)
        faces = result.multi_face_landmarks or []
        self._face_seen = self._face_seen or bool(faces)
        if not faces:
            return None, 0
        h, w = rgb.shape[:2]
        best, best_area = None, -1.0
        for face in faces:
            pts = mediapipe_to_pixels([(lm.x, lm.y) for lm in face.landmark], (w, h))
            area = float(np.prod(pts.max(axis=0) - pts.min(axis=0)))
            if area > best_area:
                best, best_area = pts, area
        return best, len(faces)

    def close(self):
        self._mesh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _identity(it, total):
    return it


def track(input, out, images_out=None, layout="mediapipe478", frames=None, every=1, progress=None):
    """Track the face of a video or of a folder of photos and write the points (see the module docstring).

    Parameters
    ----------
    input : str or Path
        A video file, or a folder of photos.
    out : str or Path or None
        Video: the JSON sequence to write (``.json``). Photos: the folder the
        ``NAME.json`` files go to; None puts each beside its photo.
    images_out : str or Path or None
        Video only: a folder (absent or empty) for ``frame.NNNN.png`` and
        ``frame.NNNN.json`` of every kept frame with a face.
    layout : str
        One of :data:`LAYOUTS`.
    frames : (int, int) or None
        Video only: source frames A..B, inclusive, 0-based; None: all.
    every : int
        Video only: keep every ``every``-th frame from A (>= 1).
    progress : callable or None
        ``progress(iterable, total)`` wraps the loop over frames (a tqdm bar in the CLI).

    Returns
    -------
    TrackSummary

    Raises
    ------
    InputError
        A photo without a face (named), a video without any face, a file
        that cannot be decoded, an empty folder, a frame range outside the video.
    DependencyError
        MediaPipe is not installed.
    """
    if layout not in LAYOUTS:
        raise LayoutError(f"layout {layout!r}: MediaPipe Face Mesh does not give it; valid: {', '.join(LAYOUTS)}")
    if int(every) != every or every < 1:
        raise InputError(f"every {every!r}: keep every N-th frame needs an integer N >= 1")
    progress = progress or _identity
    src = Path(input)
    t0 = time.perf_counter()
    if src.is_dir():
        if images_out is not None:
            raise InputError(f"{src}: a folder of photos; images_out is for videos (the photos are the images)")
        if frames is not None or every != 1:
            raise InputError(f"{src}: a folder of photos; frames and every select frames of a video")
        summary = _track_photos(src, out, layout, progress)
    else:
        if out is None:
            raise InputError(f"{src}: a video needs an output file for its JSON sequence (OUT.json)")
        summary = _track_video(src, Path(out), images_out, layout, frames, int(every), progress)
    summary.seconds = time.perf_counter() - t0
    return summary


def _track_photos(folder, out, layout, progress):
    photos = list_photos(folder)
    out_dir = folder if out is None else Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"{out_dir}: the output for a folder of photos must be a folder, and this is a file")
    targets = [out_dir / f"{p.stem}.json" for p in photos]
    for t in targets:
        check_output_path(t, (".json",), "points file")
    results, sizes, multiple, missing = [], set(), [], []
    with FaceMeshTracker(static=True) as mesh:
        for photo in progress(photos, len(photos)):
            rgb = read_photo_rgb8(photo)
            sizes.add((rgb.shape[1], rgb.shape[0]))
            pts, faces = mesh(rgb)
            if pts is None:
                missing.append(photo)
            if faces > 1:
                multiple.append(photo.stem)
            results.append(pts)
    if missing:
        more = f" ({len(missing) - 1} more photos without one)" if len(missing) > 1 else ""
        raise InputError(f"{missing[0]}: no face found in the photo{more}; valid: photos that show a face; "
                         "nothing was written")
    for t, pts in zip(targets, results):
        write_points(t, pts, layout=layout)
    return TrackSummary(out=out_dir, images_out=None, frames=len(photos), tracked=len(photos), null_frames=[],
                        multiple_faces=multiple, fps=None, size=sizes.pop() if len(sizes) == 1 else None,
                        seconds=0.0, kind="photos", written=list(targets))


@contextlib.contextmanager
def _staging_folder(target):
    """A hidden empty folder beside ``target`` that becomes ``target`` when the block succeeds.

    ``target`` must be absent or an empty folder. On an exception the
    staging folder, and the parent folders this made, are removed.
    """
    target = Path(target)
    if target.exists():
        if not target.is_dir():
            raise OutputError(f"{target}: the images folder is a file; valid: a new or empty folder")
        if any(target.iterdir()):
            raise OutputError(f"{target}: the images folder is not empty; valid: a new or empty folder "
                              "(frames of an earlier run would mix with this one's)")
    made = []
    parent = target.parent
    while not parent.exists():
        made.append(parent)
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{target}: cannot write the images: {parent} is a file, not a folder")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        holder = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
        staging = holder / target.name  # made by mkdir, so with a plain folder's permissions (mkdtemp's are 0700)
        staging.mkdir()
    except OSError as exc:
        raise OutputError(f"{target}: cannot create the images folder ({exc.strerror or exc})") from None
    try:
        yield staging
        if target.is_dir():
            target.rmdir()
        os.replace(staging, target)
        holder.rmdir()
        fsync_folder(target.parent)
    except BaseException:
        shutil.rmtree(holder, ignore_errors=True)
        for d in made:
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


def _track_video(src, out, images_out, layout, frames, every, progress):
    check_output_path(out, (".json",), "--out sequence")
    if images_out is not None and Path(images_out).resolve() in Path(out).resolve().parents:
        raise OutputError(f"{out}: the sequence would be written into the images folder {images_out}; "
                          "valid: a path outside it")
    info = video_info(src)
    first, last = (0, None) if frames is None else (int(frames[0]), int(frames[1]))
    if first < 0 or (last is not None and last < first):
        raise InputError(f"{src}: frames {first}-{last}: valid: 0 <= A <= B (0-based source frame numbers)")
    n = info.frame_count
    if n is not None and first >= n:
        raise InputError(f"{src}: frames {first}-{last}: the video has {n} frames; valid: A-B within 0-{n - 1}")
    end = last if last is not None else (n - 1 if n is not None else None)
    staging = _staging_folder(images_out) if images_out is not None else contextlib.nullcontext()
    with staging as stage:
        numbers, rows, null, multiple, written = [], [], [], [], []
        size, seen = None, None
        with FaceMeshTracker(static=False) as mesh:
            total = None if end is None else end - first + 1
            for num, rgb in progress(video_frames(src, first, last), total):
                seen = num
                # Every frame is tracked, so that the face region follows the motion; every N-th is kept.
                pts, faces = mesh(rgb)
                if (num - first) % every:
                    continue
                size = size or (rgb.shape[1], rgb.shape[0])
                numbers.append(num)
                rows.append(pts)
                if pts is None:
                    null.append(num)
                    continue
                if faces > 1:
                    multiple.append(num)
                if stage is not None:
                    name = f"frame.{num:04d}"
                    write_image(stage / f"{name}.png", rgb.astype(np.float32) / 255.0)
                    write_points(stage / f"{name}.json", pts, layout=layout)
                    written += [Path(images_out) / f"{name}.png", Path(images_out) / f"{name}.json"]
        if seen is None:
            if first == 0:
                raise InputError(f"{src}: no frame could be decoded; valid: a video file OpenCV's FFmpeg backend decodes")
            raise InputError(f"{src}: frames {first}-{last}: the video ends before frame {first}")
        if last is not None and seen < last:
            raise InputError(f"{src}: frames {first}-{last}: the video has {seen + 1} frames; "
                             f"valid: A-B within 0-{seen}")
        if len(null) == len(numbers):
            raise InputError(f"{src}: no face found in any of the {len(numbers)} frames "
                             f"({numbers[0]}-{numbers[-1]}); valid: a video showing a face; nothing was written")
        write_text(out, _sequence_json(rows, layout, info.fps, numbers))
    return TrackSummary(out=out, images_out=None if images_out is None else Path(images_out), frames=len(numbers),
                        tracked=len(numbers) - len(null), null_frames=null, multiple_faces=multiple, fps=info.fps,
                        size=size, seconds=0.0, kind="video", frame_numbers=numbers, written=[out, *written])


def _sequence_json(rows, layout, fps, numbers):
    """The JSON sequence text: one line, every frame's points rounded to :data:`SEQUENCE_DECIMALS`, null without a face."""
    import json

    frames = [None if pts is None else [[round(float(x), SEQUENCE_DECIMALS), round(float(y), SEQUENCE_DECIMALS)]
                                        for x, y in pts] for pts in rows]
    payload = {"layout": layout, "fps": fps, "frame_numbers": [int(v) for v in numbers], "frames": frames}
    return json.dumps(payload, separators=(",", ":")) + "\n"

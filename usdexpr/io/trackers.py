"""Driving sequences from any tracker: one reader per source, one result type.

A driving sequence is a performer's tracked feature points over frames
(DESIGN.md, "Raw inputs"). :func:`read_track` reads any of

- a folder of per-frame points files (any format :func:`usdexpr.io.points.read_points`
  reads), ordered by the frame number in the file name (the last run of digits;
  a missing number is a lost frame);
- an ``.npy`` array of shape ``(frames, points, 2 or 3)`` (NaN = lost);
- an OpenFace 2.0 CSV (``frame``, ``timestamp``, ``confidence``, ``success``,
  ``x_0..x_67``, ``y_0..y_67``; rows with ``success`` 0 are lost frames; the
  points are ibug68);
- a JSON sequence (:func:`usdexpr.io.points.read_sequence`)

(:func:`usdexpr.io.driver.read_driving_sequence` reads these and USD driver
stages). :func:`to_layout` re-indexes a track into a target layout (the
subject's): a source layout that is a subset of the target maps through the
target's named correspondence (``layout.correspondences[source]["indices"]``:
ict134 has ``ibug68``, its points 0-67, and ``mediapipe478``, MediaPipe Face
Mesh's 478 points onto 112 of ict134's, derived by ``tools/make_correspondence.py``).
:func:`fill_lost` fills lost frames and points by linear interpolation over
time (edges held) and refuses a sequence that is mostly lost.
"""

import csv
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputError, LayoutError, PointsFormatError
from ..tolerances import MAX_LOST_FRACTION
from .points import (MAX_POINT_ROWS, MAX_SEQUENCE_FRAMES, POINTS_EXTENSIONS, check_fps, load_npy, read_npy_header,
                     read_points, read_sequence)

#: Frame rate assumed when a source carries none and ``--fps`` is not given.
DEFAULT_FPS = 24.0

#: Extensions read as USD driver stages.
USD_EXTENSIONS = (".usda", ".usdc", ".usd")

#: Point count of the iBUG/Multi-PIE 68-point markup (OpenFace, dlib, face-alignment).
IBUG68_N = 68

#: Point counts of MediaPipe Face Mesh with the irises (refine_landmarks) and without.
MEDIAPIPE_N = 478
MEDIAPIPE_MESH_N = 468


@dataclass
class Track:
    """A driving sequence.

    Attributes
    ----------
    frames : (F, k, d) float64
        Tracked points per frame, d = 2 or 3 (pixels; x right, y down,
        corner origin). NaN where the tracker lost a point or a frame.
    indices : (k,) int64
        Which layout point each row is: indices into ``layout`` when it is
        set (after :func:`to_layout`, and for driver stages), else into
        ``source_layout``.
    fps : float
    frame_numbers : (F,) int64
        The source's frame numbers (time codes of the driver stage).
    source_layout : str or None
        Layout the tracker's rows are numbered in (kept as provenance after
        :func:`to_layout`).
    layout : str or None
        Layout ``indices`` refer to (after :func:`to_layout`, the target's).
    source : str
        The file or folder read, for messages.
    fps_given : bool
        False when ``fps`` is :data:`DEFAULT_FPS` because the source had none.
    lost_frames : int
        Frames with no tracked point, filled by :func:`fill_lost` (0 before).
    lost_points : int
        Point samples (frame, point) filled by :func:`fill_lost`, lost frames included.
    filled : (F, k) bool or None
        Which samples :func:`fill_lost` filled.
    neutral_points : (k, d) float64 or None
        The performer's neutral, when the source carries one (driver stages).
    neutral_frame : int or None
        Its frame number, when known.
    """

    frames: np.ndarray
    indices: np.ndarray
    fps: float
    frame_numbers: np.ndarray
    source_layout: str = None
    layout: str = None
    source: str = ""
    fps_given: bool = True
    lost_frames: int = 0
    lost_points: int = 0
    filled: np.ndarray = None
    neutral_points: np.ndarray = None
    neutral_frame: int = None
    extra: dict = field(default_factory=dict)

    @property
    def n_frames(self):
        return self.frames.shape[0]


def read_track(source, fps=None, source_layout=None):
    """Read a driving sequence from a tracker's output (see module docstring).

    Parameters
    ----------
    source : str or Path
        A folder of per-frame points files, ``.npy``, OpenFace ``.csv`` or
        JSON sequence ``.json``.
    fps : float or None
        Overrides the source's frame rate.
    source_layout : str or None
        The layout the source's rows are numbered in, for sources that do not
        say (``.npy``, folders of non-JSON files). OpenFace is always ibug68.

    Returns
    -------
    Track
        Lost samples are NaN (not yet filled).
    """
    path = Path(source)
    if path.is_dir():
        track = _read_folder(path)
    elif not path.exists():
        raise InputError(f"{path}: driving sequence does not exist; valid: a folder of per-frame points files, "
                         "a .npy, an OpenFace .csv, a JSON sequence or a USD driver stage")
    else:
        ext = path.suffix.lower()
        if ext == ".npy":
            track = _read_npy(path)
        elif ext == ".csv":
            track = read_openface_csv(path)
        elif ext == ".json":
            track = _read_json(path)
        elif ext in USD_EXTENSIONS:
            raise InputError(f"{path}: a USD driver stage, not a tracker's file; read it with "
                             "usdexpr.io.driver.read_driving_sequence")
        else:
            raise InputError(f"{path}: unknown driving sequence format {ext!r}; valid: a folder, .npy, "
                             f".csv (OpenFace 2.0), .json (sequence), {', '.join(USD_EXTENSIONS)}")
    return with_overrides(track, path, fps=fps, source_layout=source_layout)


def with_overrides(track, path, fps=None, source_layout=None):
    """``track`` with the caller's frame rate and source layout applied, checked; it must have frames.

    Parameters
    ----------
    track : Track
        Changed in place and returned.
    path : str or Path
        The source, for messages.
    fps : float or None
        Overrides the source's frame rate (> 0).
    source_layout : str or None
        The layout of the source's rows; must agree with the one the file names.
    """
    if source_layout is not None:
        if track.source_layout is not None and track.source_layout != source_layout:
            raise LayoutError(f"{path}: the file says its layout is {track.source_layout!r}, "
                              f"but {source_layout!r} was given")
        track.source_layout = source_layout
    if fps is not None:
        track.fps = check_fps(fps, "--fps")
        track.fps_given = True
    if track.frames.shape[0] == 0:
        raise InputError(f"{path}: the driving sequence has no frames")
    return track


def _frame_number(name):
    digits = re.findall(r"\d+", Path(name).stem)
    return int(digits[-1]) if digits else None


def _read_folder(path):
    files = [p for p in path.iterdir() if p.is_file() and p.suffix.lower() in POINTS_EXTENSIONS]
    if not files:
        raise InputError(f"{path}: folder has no points files; valid: per-frame files NAME.####"
                         f"{{{','.join(POINTS_EXTENSIONS)}}}")
    numbered = []
    for p in files:
        num = _frame_number(p.name)
        if num is None:
            raise InputError(f"{path}: {p.name} has no frame number in its name; valid: e.g. frame.0001.json")
        numbered.append((num, p))
    numbered.sort()
    nums = [n for n, _ in numbered]
    dup = sorted({n for n in nums if nums.count(n) > 1})
    if dup:
        raise InputError(f"{path}: frame number {dup[0]} appears in more than one file; each frame needs one file")
    first, last = nums[0], nums[-1]
    if last - first + 1 > len(nums):  # gaps: the lost frames are allocated too
        pts, _ = read_points(numbered[0][1])
        check_frame_span(path, first, last, len(nums), pts.nbytes)
    layouts = set()
    pts0 = None
    frames = None
    for num, p in numbered:
        pts, lay = read_points(p)
        if lay is not None:
            layouts.add(lay)
        if pts0 is None:
            pts0 = pts
            frames = np.full((last - first + 1, pts.shape[0], pts.shape[1]), np.nan)
        if pts.shape != pts0.shape:
            raise PointsFormatError(f"{p}: has {pts.shape[0]} points of dimension {pts.shape[1]}, the first frame "
                                    f"{numbered[0][1].name} has {pts0.shape[0]} of dimension {pts0.shape[1]}")
        frames[num - first] = pts
    if len(layouts) > 1:
        raise LayoutError(f"{path}: the files name different layouts {sorted(layouts)}; one sequence has one layout")
    k = frames.shape[1]
    return Track(frames=frames, indices=np.arange(k, dtype=np.int64), fps=DEFAULT_FPS,
                 frame_numbers=np.arange(first, last + 1, dtype=np.int64),
                 source_layout=layouts.pop() if layouts else None, source=str(path), fps_given=False)


#: Bytes of lost frames a reader allocates before refusing a sequence that :func:`fill_lost` would refuse
#: anyway (more than MAX_LOST_FRACTION of it lost): frame numbers 1 and 1000000 in one folder must not
#: make the reader fill a gigabyte with NaN first. Below this a mostly lost sequence is still read.
MAX_LOST_BYTES = 64 << 20


def check_frame_span(path, first, last, tracked, frame_bytes):
    """Refuse, before anything is allocated, frame numbers ``first..last`` of which only ``tracked`` frames
    are in the source: more than :data:`~usdexpr.io.points.MAX_SEQUENCE_FRAMES` frames, or more than
    :data:`~usdexpr.tolerances.MAX_LOST_FRACTION` of the span lost (what :func:`fill_lost` refuses) where
    the lost frames (``frame_bytes`` each) would take more than :data:`MAX_LOST_BYTES`."""
    span = last - first + 1
    if span > MAX_SEQUENCE_FRAMES:
        raise InputError(f"{path}: frame numbers {first}..{last} span {span} frames; at most "
                         f"{MAX_SEQUENCE_FRAMES} are read")
    lost = span - tracked
    if lost > MAX_LOST_FRACTION * span and lost * frame_bytes > MAX_LOST_BYTES:
        raise InputError(f"{path}: frame numbers {first}..{last} span {span} frames, {tracked} of them in the "
                         f"source: {lost} ({100 * lost / span:.0f}%) are lost; at most "
                         f"{100 * MAX_LOST_FRACTION:.0f}% may be lost for interpolation to be meaningful")


def _read_npy(path):
    shape, _ = read_npy_header(path, MAX_SEQUENCE_FRAMES * 3 * 478, "driving sequence")
    if len(shape) != 3 or shape[2] not in (2, 3) or shape[1] > MAX_POINT_ROWS:
        raise PointsFormatError(f"{path}: a .npy driving sequence must have shape (frames, points, 2 or 3), "
                                f"got {shape}")
    if shape[0] == 0 or shape[1] == 0:
        raise PointsFormatError(f"{path}: the .npy driving sequence is empty (shape {shape})")
    frames = load_npy(path, MAX_SEQUENCE_FRAMES * 3 * 478, "driving sequence")
    return Track(frames=frames, indices=np.arange(frames.shape[1], dtype=np.int64), fps=DEFAULT_FPS,
                 frame_numbers=np.arange(1, frames.shape[0] + 1, dtype=np.int64), source=str(path),
                 fps_given=False)


def _read_json(path):
    seq = read_sequence(path)
    frames = seq["frames"]
    k = frames.shape[1]
    indices = seq["indices"]
    given = indices is not None
    if indices is None:
        indices = np.arange(k, dtype=np.int64)
    elif len(indices) != k:
        raise PointsFormatError(f"{path}: 'indices' lists {len(indices)} points but the frames have {k} rows")
    fps = seq["fps"]
    return Track(frames=frames, indices=np.asarray(indices, dtype=np.int64),
                 fps=float(fps) if fps else DEFAULT_FPS,
                 frame_numbers=np.arange(1, frames.shape[0] + 1, dtype=np.int64),
                 source_layout=seq["layout"], source=str(path), fps_given=bool(fps),
                 extra={"indices_given": given})


def read_openface_csv(path, face_id=None):
    """Read an OpenFace 2.0 ``FeatureExtraction`` CSV.

    Uses the 2D landmark columns ``x_0..x_67``, ``y_0..y_67`` (pixels) of one
    face (``face_id``, default the first one in the file). Rows with
    ``success`` 0 are lost frames; frame numbers come from ``frame`` (gaps
    are lost frames); the frame rate from the ``timestamp`` span.

    Returns
    -------
    Track
        With ``source_layout`` "ibug68".
    """
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            rows = [r for r in csv.reader(fh) if r]
    except (OSError, UnicodeDecodeError) as exc:
        raise PointsFormatError(f"{path}: cannot read CSV ({exc})") from None
    if not rows:
        raise PointsFormatError(f"{path}: empty CSV")
    header = [h.strip() for h in rows[0]]
    col = {h: i for i, h in enumerate(header)}
    xs = [f"x_{i}" for i in range(IBUG68_N)]
    ys = [f"y_{i}" for i in range(IBUG68_N)]
    missing = [c for c in xs + ys if c not in col]
    if missing:
        raise PointsFormatError(f"{path}: not an OpenFace 2.0 CSV: no column {missing[0]!r} "
                                f"(needs x_0..x_67 and y_0..y_67 landmark columns)")
    xi = [col[c] for c in xs]
    yi = [col[c] for c in ys]
    body = rows[1:]
    if face_id is None and "face_id" in col and body:
        face_id = body[0][col["face_id"]].strip()
    if face_id is not None and "face_id" in col:
        body = [r for r in body if r[col["face_id"]].strip() == str(face_id)]
    if not body:
        raise PointsFormatError(f"{path}: the CSV has no data rows")

    if len(body) > MAX_SEQUENCE_FRAMES:
        raise PointsFormatError(f"{path}: has {len(body)} rows; at most {MAX_SEQUENCE_FRAMES} frames are read")

    def num(row, c, line):
        try:
            v = float(row[c])
        except (ValueError, IndexError):
            raise PointsFormatError(f"{path}: row {line}: column {header[c]!r} is not a number: "
                                    f"{row[c][:40] if c < len(row) else '(missing)'!r}") from None
        if not np.isfinite(v):
            raise PointsFormatError(f"{path}: row {line}: column {header[c]!r} is {row[c].strip()[:40]!r}; "
                                    "valid: a finite number")
        return v

    def frame_number(row, line):
        v = num(row, col["frame"], line)
        if v != int(v) or not 0 <= v <= MAX_SEQUENCE_FRAMES:
            raise PointsFormatError(f"{path}: row {line}: frame {row[col['frame']].strip()[:40]!r}; valid: a "
                                    f"whole number 0..{MAX_SEQUENCE_FRAMES}")
        return int(v)

    if "frame" in col:
        nums = [frame_number(r, i + 2) for i, r in enumerate(body)]
    else:
        nums = list(range(1, len(body) + 1))
    if len(set(nums)) != len(nums):
        raise PointsFormatError(f"{path}: frame numbers repeat; pass one face per file or a face_id")
    order = np.argsort(nums, kind="stable")
    first, last = min(nums), max(nums)
    check_frame_span(path, first, last, len(nums), IBUG68_N * 2 * 8)
    frames = np.full((last - first + 1, IBUG68_N, 2), np.nan)
    stamps = []
    for j in order:
        r = body[j]
        if "success" in col and num(r, col["success"], j + 2) == 0:
            continue
        f = nums[j] - first
        frames[f, :, 0] = [num(r, c, j + 2) for c in xi]
        frames[f, :, 1] = [num(r, c, j + 2) for c in yi]
        if "timestamp" in col:
            stamps.append((nums[j], num(r, col["timestamp"], j + 2)))
    fps, fps_given = DEFAULT_FPS, False
    if len(stamps) >= 2:
        st = np.array(stamps)
        # over the whole span: OpenFace rounds timestamps to milliseconds
        span = (st[-1, 1] - st[0, 1]) / (st[-1, 0] - st[0, 0])
        if span > 0:
            fps, fps_given = check_fps(round(1.0 / span, 3), f"{path}: the frame rate of its timestamps"), True
    return Track(frames=frames, indices=np.arange(IBUG68_N, dtype=np.int64), fps=fps,
                 frame_numbers=np.arange(first, last + 1, dtype=np.int64), source_layout="ibug68",
                 source=str(path), fps_given=fps_given)


def correspondence(target, source_name):
    """Indices into ``target`` of each point of layout ``source_name``.

    Parameters
    ----------
    target : Layout
    source_name : str

    Returns
    -------
    (m,) int64
        Row i of a ``source_name`` file is point ``result[i]`` of ``target``;
        -1 where a source point has no counterpart.
    """
    if source_name == target.name:
        return np.arange(target.n, dtype=np.int64)
    corr = target.correspondences.get(source_name)
    if corr is None:
        raise LayoutError(f"layout {target.name!r} has no correspondence from {source_name!r}; valid source "
                          f"layouts: {', '.join(sorted([target.name, *target.correspondences]))}")
    idx = corr["indices"] if isinstance(corr, dict) else corr
    return np.array([-1 if i is None else int(i) for i in idx], dtype=np.int64)


def to_layout(track, layout):
    """Re-index ``track`` into ``layout`` (the subject's), through a named correspondence.

    The source layout is the track's own (from its file), else ``layout``
    itself when the point count matches, else ibug68 for 68 rows and
    mediapipe478 for 478 (or 468, without the irises) rows. Source
    points without a counterpart in ``layout`` are dropped.

    Parameters
    ----------
    track : Track
    layout : Layout

    Returns
    -------
    Track
        ``indices`` into ``layout``, ``layout`` set to its name.
    """
    # a track whose indices already refer to a layout (a driver stage) is re-indexed from that layout
    src = track.layout or track.source_layout
    k = track.frames.shape[1]
    if src is None:
        if k == layout.n:
            src = layout.name
        elif k == IBUG68_N and (layout.name == "ibug68" or "ibug68" in layout.correspondences):
            src = "ibug68"
        elif k in (MEDIAPIPE_N, MEDIAPIPE_MESH_N) and "mediapipe478" in layout.correspondences:
            src = "mediapipe478"
        else:
            raise LayoutError(f"{track.source}: cannot tell which layout its {k} points are in; pass the source "
                              f"layout (--source-layout); valid: {', '.join(sorted([layout.name, *layout.correspondences]))}")
    corr = correspondence(layout, src)
    if track.layout is None and not track.extra.get("indices_given"):
        # rows numbered 0..k-1 without 'indices': the file must hold every point of its layout
        valid = {len(corr)}
        if src == layout.name and layout.derived is not None:
            valid.add(int(layout.derived["given"]))
        if k not in valid:
            raise LayoutError(f"{track.source}: has {k} points per frame, layout {src!r} has "
                              f"{' or '.join(str(v) for v in sorted(valid))}; valid: every point of the layout, "
                              "or a JSON sequence with 'indices' naming its rows")
    if track.indices.size and (track.indices.min() < 0 or track.indices.max() >= len(corr)):
        bad = int(track.indices[(track.indices < 0) | (track.indices >= len(corr))][0])
        raise LayoutError(f"{track.source}: point index {bad} is outside layout {src!r} "
                          f"(valid: 0..{len(corr) - 1})")
    mapped = corr[track.indices]
    keep = mapped >= 0
    if not keep.any():
        raise LayoutError(f"{track.source}: none of its points of layout {src!r} exist in layout {layout.name!r}")
    if len(set(mapped[keep].tolist())) != int(keep.sum()):
        raise LayoutError(f"{track.source}: two tracked rows map to the same {layout.name!r} point")
    if (mapped[keep] >= layout.n).any():
        raise LayoutError(f"{track.source}: correspondence {src!r} -> {layout.name!r} gives indices beyond "
                          f"{layout.n - 1}")
    out = replace(track, frames=track.frames[:, keep], indices=mapped[keep], layout=layout.name,
                  source_layout=track.source_layout or src)
    if track.filled is not None:
        out.filled = track.filled[:, keep]
    if track.neutral_points is not None:
        out.neutral_points = track.neutral_points[keep]
    return out


def fill_lost(track, max_lost_fraction=MAX_LOST_FRACTION):
    """Fill lost frames and points by linear interpolation over time; hold the edges.

    A frame is lost when none of its points is finite. The sequence is
    refused (:class:`InputError`) when more than ``max_lost_fraction`` of its
    frames are lost, or any single point is lost in more than that fraction
    of the frames.

    Parameters
    ----------
    track : Track

    Returns
    -------
    Track
        A copy with finite ``frames``, ``filled`` (F, k) bool, ``lost_frames``
        and ``lost_points`` counts.
    """
    frames = np.array(track.frames, dtype=np.float64)
    F, k, _ = frames.shape
    lost = ~np.isfinite(frames).all(axis=2)  # (F, k)
    lost_frames = lost.all(axis=1)
    frac = lost_frames.mean()
    if frac > max_lost_fraction:
        raise InputError(f"{track.source}: {int(lost_frames.sum())} of {F} frames are lost ({100 * frac:.0f}%); "
                         f"at most {100 * max_lost_fraction:.0f}% may be lost for interpolation to be meaningful")
    per_point = lost.mean(axis=0)
    worst = int(np.argmax(per_point))
    if per_point[worst] > max_lost_fraction:
        raise InputError(f"{track.source}: point {int(track.indices[worst])} is lost in {int(lost[:, worst].sum())} "
                         f"of {F} frames; at most {100 * max_lost_fraction:.0f}% may be lost")
    t = np.arange(F, dtype=np.float64)
    for j in np.flatnonzero(lost.any(axis=0)):
        ok = ~lost[:, j]
        for c in range(frames.shape[2]):
            frames[:, j, c] = np.interp(t, t[ok], frames[ok, j, c])  # np.interp holds the edge values
    return replace(track, frames=frames, filled=lost, lost_frames=int(lost_frames.sum()),
                   lost_points=int(lost.sum()))

"""Feature point files: JSON, iBUG ``.pts``, CSV, ``.npy`` and JSON sequences.

Coordinates are pixels, x right, y down, origin at the top-left pixel's
corner. Single-expression files give ``(n, 2)`` or ``(n, 3)`` float64 arrays;
sequences give ``(frames, k, 2|3)`` float64 arrays with NaN for lost points.
"""

import csv
import json
from pathlib import Path

import numpy as np

from ..errors import PointsFormatError
from .layouts import complete_points
from .atomic import write_text

#: Points file extensions, in the order they are looked for beside an image.
POINTS_EXTENSIONS = (".json", ".pts", ".csv", ".npy")


def read_points(path):
    """Read one expression's points.

    Returns
    -------
    points : (n, 2) or (n, 3) float64
    layout : str or None
        The layout named in the file (JSON only), else None.
    """
    path = Path(path)
    if not path.is_file():
        raise PointsFormatError(f"{path}: points file does not exist")
    ext = path.suffix.lower()
    layout = None
    try:
        if ext == ".json":
            data = json.loads(path.read_text())
            if isinstance(data, dict):
                layout = data.get("layout")
                if "points" not in data:
                    raise PointsFormatError(f"{path}: JSON has no 'points' key; valid: "
                                            '{"layout": NAME, "points": [[x, y], ...]}')
                rows = data["points"]
            else:
                rows = data
            pts = np.array([[np.nan, np.nan] if r is None else r for r in rows], dtype=np.float64)
        elif ext == ".pts":
            pts = _read_pts(path)
        elif ext == ".csv":
            pts = _read_csv(path)
        elif ext == ".npy":
            pts = np.load(path, allow_pickle=False).astype(np.float64)
        else:
            raise PointsFormatError(f"{path}: unknown points format {ext!r}; valid: {', '.join(POINTS_EXTENSIONS)}")
    except PointsFormatError:
        raise
    except (ValueError, OSError, json.JSONDecodeError) as exc:
        raise PointsFormatError(f"{path}: cannot parse points ({exc})") from None
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise PointsFormatError(f"{path}: points must be an (n, 2) or (n, 3) array, got shape {pts.shape}")
    return pts, layout


def _read_pts(path):
    lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    try:
        start = lines.index("{") + 1
        end = lines.index("}")
    except ValueError:
        raise PointsFormatError(f"{path}: not an iBUG .pts file (needs 'version', 'n_points', '{{' ... '}}')") from None
    n_decl = None
    for ln in lines[:start]:
        if ln.startswith("n_points"):
            n_decl = int(ln.split(":")[1])
    pts = np.array([[float(v) for v in ln.split()] for ln in lines[start:end]], dtype=np.float64)
    if n_decl is not None and len(pts) != n_decl:
        raise PointsFormatError(f"{path}: declares n_points: {n_decl} but lists {len(pts)} points")
    # iBUG .pts is 1-based (the first pixel's centre is 1.0); ours is corner-origin 0-based.
    return pts - 0.5


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r]
    if rows and not _is_number(rows[0][0]):
        rows = rows[1:]  # header
    return np.array([[float(v) if v.strip() else np.nan for v in r] for r in rows], dtype=np.float64)


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def write_points(path, points, layout=None):
    """Write ``(n, 2|3)`` points as JSON (atomically); NaN rows become null."""
    pts = np.asarray(points, dtype=np.float64)
    rows = [None if np.isnan(p).any() else [round(float(v), 6) for v in p] for p in pts]
    payload = {"layout": layout, "points": rows} if layout else {"points": rows}
    write_text(path, json.dumps(payload, indent=None, separators=(",", ":")) + "\n")


def check_points(points, path, n_expected, image_size=None, allow_nan=False):
    """Raise :class:`PointsFormatError` unless ``points`` fits the layout and image.

    Parameters
    ----------
    points : (n, 2|3) float64
    path : str or Path
        Named in the message.
    n_expected : int
        The layout's point count.
    image_size : (width, height) or None
        When given, 2D points must lie inside the image, give or take
        ``tolerances.POINTS_OFF_IMAGE_FRACTION`` (a face cropped by the frame).
    """
    pts = np.asarray(points)
    if pts.shape[0] != n_expected:
        raise PointsFormatError(f"{path}: has {pts.shape[0]} points, the layout needs {n_expected}")
    bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if len(bad) and not allow_nan:
        raise PointsFormatError(f"{path}: point {int(bad[0])} is NaN or infinite "
                                f"({len(bad)} such points); every point must be finite")
    if image_size is not None and pts.shape[1] == 2:
        from ..tolerances import POINTS_OFF_IMAGE_FRACTION as frac

        w, h = image_size
        mx, my = frac * w, frac * h
        fin = np.isfinite(pts).all(axis=1)
        out = np.flatnonzero(fin & ((pts[:, 0] < -mx) | (pts[:, 0] > w + mx) | (pts[:, 1] < -my) | (pts[:, 1] > h + my)))
        if len(out):
            i = int(out[0])
            raise PointsFormatError(
                f"{path}: point {i} at ({pts[i, 0]:.1f}, {pts[i, 1]:.1f}) is outside the {w}x{h} image "
                f"({len(out)} such points); valid: {-mx:g} <= x <= {w + mx:g}, {-my:g} <= y <= {h + my:g} "
                f"(the image plus {100 * frac:g}% for faces cropped by the frame)")


def read_sequence(path):
    """Read a JSON points sequence (DESIGN.md).

    Returns
    -------
    dict with ``frames`` : (F, k, 2|3) float64 (NaN where lost), ``indices`` :
    (k,) int64 or None, ``layout`` : str or None, ``fps`` : float or None.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise PointsFormatError(f"{path}: cannot read JSON sequence ({exc})") from None
    if not isinstance(data, dict) or "frames" not in data:
        raise PointsFormatError(f"{path}: a JSON sequence needs a 'frames' key: "
                                '{"layout": NAME, "indices": [...], "fps": 24, "frames": [[[x, y], ...], ...]}')
    frames = data["frames"]
    k = None
    for fr in frames:
        if fr is not None:
            k = len(fr)
            break
    if k is None:
        raise PointsFormatError(f"{path}: every frame is null; nothing was tracked")
    dim = 2
    for fr in frames:
        for p in fr or []:
            if p is not None:
                dim = len(p)
                break
        else:
            continue
        break
    out = np.full((len(frames), k, dim), np.nan)
    for f, fr in enumerate(frames):
        if fr is None:
            continue
        if len(fr) != k:
            raise PointsFormatError(f"{path}: frame {f} has {len(fr)} points, frame 0 has {k}")
        for i, p in enumerate(fr):
            if p is not None:
                out[f, i] = p
    indices = data.get("indices")
    return {
        "frames": out,
        "indices": None if indices is None else np.asarray(indices, dtype=np.int64),
        "layout": data.get("layout"),
        "fps": data.get("fps"),
    }


def write_sequence(path, frames, layout=None, indices=None, fps=None):
    """Write a JSON points sequence atomically; NaN points become null."""
    frames = np.asarray(frames, dtype=np.float64)
    rows = [[None if np.isnan(p).any() else [round(float(v), 4) for v in p] for p in fr] for fr in frames]
    payload = {"layout": layout}
    if indices is not None:
        payload["indices"] = [int(i) for i in indices]
    if fps is not None:
        payload["fps"] = fps
    payload["frames"] = rows
    write_text(path, json.dumps(payload, separators=(",", ":")) + "\n")


def _file_indices(path):
    """The ``indices`` of a JSON points file, or None."""
    if Path(path).suffix.lower() != ".json":
        return None
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if isinstance(data, dict) and data.get("indices") is not None:
        return np.asarray(data["indices"], dtype=np.int64)
    return None


def read_known_points(path, layout, known=None):
    """Read full or partial points of ``layout``.

    Parameters
    ----------
    path : str or Path
    layout : Layout
    known : (k,) int or None
        Which points the caller says are known.

    Returns
    -------
    idx : (k,) int64
        Known layout indices (ascending file order kept).
    pts : (k, 2) float64
        Their positions.

    Raises
    ------
    PointsFormatError
        When the row count fits neither the layout, nor ``known``, nor a named subset.
    """
    pts, named = read_points(path)
    if pts.shape[1] != 2:
        raise PointsFormatError(f"{path}: needs 2D points, got {pts.shape[1]} coordinates per point")
    fidx = _file_indices(path)
    if named is not None and named != layout.name:
        corr = (layout.correspondences or {}).get(named)
        if corr is None:
            raise PointsFormatError(f"{path}: points are for layout {named!r}, the subject's layout is "
                                    f"{layout.name!r}; valid: {layout.name!r}"
                                    + "".join(f" or {k!r}" for k in sorted(layout.correspondences or {})))
        rows = np.asarray(corr["indices"], dtype=np.int64)
        if fidx is not None:          # a subset of the other layout's points
            fidx = rows[fidx]
        elif len(pts) == len(rows):
            fidx = rows
        else:
            raise PointsFormatError(f"{path}: layout {named!r} has {len(rows)} points, the file {len(pts)}")
    if fidx is not None:
        if len(fidx) != len(pts):
            raise PointsFormatError(f"{path}: 'indices' lists {len(fidx)} points but the file has {len(pts)} rows")
        idx = fidx
    elif len(pts) == layout.n:
        idx = np.arange(layout.n)
    elif known is not None and len(pts) == len(known):
        idx = np.asarray(known, dtype=np.int64)
        known = None
    elif layout.derived is not None and len(pts) == int(layout.derived["given"]):
        pts = complete_points(layout, pts)
        idx = np.arange(layout.n)
    else:
        names = [k for k, v in layout.subsets.items() if len(v) == len(pts)]
        if len(names) == 1:
            idx = np.asarray(layout.subsets[names[0]], dtype=np.int64)
        else:
            raise PointsFormatError(
                f"{path}: has {len(pts)} rows; valid: all {layout.n} points of layout {layout.name!r}, the "
                f"points named by --known, a JSON file with 'indices', or a named subset "
                f"({', '.join(f'{k} = {len(v)}' for k, v in layout.subsets.items())})")
    if idx.min(initial=0) < 0 or idx.max(initial=0) >= layout.n or len(np.unique(idx)) != len(idx):
        raise PointsFormatError(f"{path}: point indices must be distinct and in 0..{layout.n - 1}")
    fin = np.isfinite(pts).all(axis=1)
    idx, pts = idx[fin], pts[fin]
    if known is not None:
        want = np.asarray(known, dtype=np.int64)
        pos = {int(i): r for r, i in enumerate(idx)}
        missing = [int(i) for i in want if int(i) not in pos]
        if missing:
            raise PointsFormatError(f"{path}: known point(s) {missing[:8]} are missing or null in the file")
        rows = np.array([pos[int(i)] for i in want])
        idx, pts = want, pts[rows]
    if len(idx) == 0:
        raise PointsFormatError(f"{path}: no finite points")
    return idx, pts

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

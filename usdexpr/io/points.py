"""Feature point files: JSON, iBUG ``.pts``, CSV, ``.npy`` and JSON sequences.

Coordinates are pixels, x right, y down, origin at the top-left pixel's
corner. Single-expression files give ``(n, 2)`` or ``(n, 3)`` float64 arrays;
sequences give ``(frames, k, 2|3)`` float64 arrays with NaN for lost points.
"""

import json
from pathlib import Path

import numpy as np

from ..errors import PointsFormatError
from .layouts import complete_points
from .atomic import write_text

#: Points file extensions, in the order they are looked for beside an image.
POINTS_EXTENSIONS = (".json", ".pts", ".csv", ".npy")


#: Largest single-expression points file read (bytes): the largest layout's points as JSON are about
#: 20 kB, so 16 MiB is far beyond any real file and refuses a huge one before it is parsed.
MAX_POINTS_FILE_BYTES = 16 << 20

#: Largest JSON sequence read (bytes): 472 frames of 478 MediaPipe points are about 4.5 MB; 512 MiB
#: holds some 50 000 such frames and refuses a file that would exhaust memory when parsed.
MAX_SEQUENCE_FILE_BYTES = 512 << 20

#: Most rows a points file may have: the largest layout has 478 points.
MAX_POINT_ROWS = 100_000

#: Deepest JSON nesting accepted: a sequence is 4 deep (object, frames, frame, point); deeper
#: input is malformed and would otherwise exhaust the parser's recursion.
MAX_JSON_DEPTH = 32


def _fmt(v):
    """A number as a short text for messages (1e+300, not 300 digits)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return repr(v)[:40]
    try:
        return f"{float(v):.6g}"
    except OverflowError:
        return f"an integer of {len(str(abs(v)))} digits"


def _check_input_file(path, what, limit):
    """Raise :class:`PointsFormatError` unless ``path`` is a readable file of at most ``limit`` bytes."""
    if path.is_dir():
        raise PointsFormatError(f"{path}: is a folder, not a {what}; valid: a file ({', '.join(POINTS_EXTENSIONS)})")
    if not path.is_file():
        raise PointsFormatError(f"{path}: {what} does not exist")
    size = path.stat().st_size
    if size > limit:
        raise PointsFormatError(f"{path}: {what} is {size} bytes; at most {limit} are read")


def _json_depth_ok(text, limit=MAX_JSON_DEPTH):
    """Whether brackets in JSON ``text`` nest at most ``limit`` deep (strings skipped); linear, no recursion."""
    import re

    depth = 0
    for tok in re.finditer(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', text):
        t = tok.group()
        if t in "[{":
            depth += 1
            if depth > limit:
                return False
        elif t in "]}":
            depth -= 1
    return True


def load_json(path, what, limit=MAX_POINTS_FILE_BYTES):
    """Parse the JSON file at ``path`` with the readers' checks: size, encoding, nesting depth, syntax.

    ``NaN`` and ``Infinity`` literals are refused (they are not JSON); numbers beyond float range
    parse as infinite and are refused by the callers' finiteness checks.

    Raises
    ------
    PointsFormatError
        Naming ``path`` and what is wrong.
    """
    path = Path(path)
    _check_input_file(path, what, limit)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise PointsFormatError(f"{path}: {what} is not UTF-8 text (byte {exc.start}); valid: a JSON file") from None
    except OSError as exc:
        raise PointsFormatError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    if not _json_depth_ok(text):
        raise PointsFormatError(f"{path}: {what} nests deeper than {MAX_JSON_DEPTH} levels; valid: "
                                '{"layout": NAME, "points": [[x, y], ...]}')

    def constant(name):
        raise ValueError(f"{name} is not a JSON number; write null for a lost point")

    try:
        return json.loads(text, parse_constant=constant)
    except RecursionError:
        raise PointsFormatError(f"{path}: {what} nests too deep") from None
    except ValueError as exc:  # JSONDecodeError is a ValueError
        raise PointsFormatError(f"{path}: {what} is not valid JSON ({exc})") from None


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _point_rows(rows, path, where, dim=None, allow_null=True):
    """``rows`` (a JSON list of ``[x, y]`` / ``[x, y, z]`` or null) as ``(n, d)`` float64, NaN for null.

    Every coordinate must be a finite JSON number (not a string, not true/false); every row
    the same length, 2 or 3 (``dim`` when given).
    """
    if not isinstance(rows, list):
        raise PointsFormatError(f"{path}: {where} must be a list of [x, y] points, got "
                                f"{json.dumps(rows)[:40] if not _is_num(rows) else _fmt(rows)}")
    if len(rows) > MAX_POINT_ROWS:
        raise PointsFormatError(f"{path}: {where} has {len(rows)} points; at most {MAX_POINT_ROWS}")
    for r in rows:
        if isinstance(r, list):
            dim = dim or len(r)
            break
    dim = dim or 2
    if dim not in (2, 3):
        raise PointsFormatError(f"{path}: {where}: points need 2 or 3 coordinates, got {dim}")
    out = np.full((len(rows), dim), np.nan)
    for i, r in enumerate(rows):
        if r is None:
            if not allow_null:
                raise PointsFormatError(f"{path}: {where} point {i} is null; every point must be given")
            continue
        if not isinstance(r, list) or len(r) != dim:
            raise PointsFormatError(f"{path}: {where} point {i} is {json.dumps(r)[:60]}; valid: "
                                    f"[x, y{', z' if dim == 3 else ''}] (numbers) or null for a lost point")
        for c, v in enumerate(r):
            if not _is_num(v):
                kind = ("null" if v is None else "a string" if isinstance(v, str) else
                        "true/false" if isinstance(v, bool) else type(v).__name__)
                shown = "" if v is None else f" ({json.dumps(v)[:40]})"
                raise PointsFormatError(f"{path}: {where} point {i} coordinate {'xyz'[c]} is {kind}{shown}; "
                                        "valid: a finite number (a lost point is null as a whole)")
            try:
                f = float(v)
            except OverflowError:
                f = np.inf
            if not np.isfinite(f):
                raise PointsFormatError(f"{path}: {where} point {i} coordinate {'xyz'[c]} is {_fmt(v)}, not "
                                        "finite; valid: a finite number, or null for a lost point")
            out[i, c] = f
    return out


def _index_list(value, path, where="'indices'"):
    """A JSON list of point indices as ``(k,) int64``: integers >= 0 (not strings, not 0.5, not true)."""
    if not isinstance(value, list):
        raise PointsFormatError(f"{path}: {where} must be a list of point indices (integers), got "
                                f"{json.dumps(value)[:40]}")
    if len(value) > MAX_POINT_ROWS:
        raise PointsFormatError(f"{path}: {where} lists {len(value)} indices; at most {MAX_POINT_ROWS}")
    for j, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_POINT_ROWS:
            raise PointsFormatError(f"{path}: {where}[{j}] is {json.dumps(v)[:40]}; valid: an integer "
                                    f"0..{MAX_POINT_ROWS}")
    return np.asarray(value, dtype=np.int64)


def _layout_name(value, path):
    if value is not None and not isinstance(value, str):
        raise PointsFormatError(f"{path}: 'layout' must be a layout name (a string) or null, got "
                                f"{json.dumps(value)[:40]}")
    return value


def read_points(path):
    """Read one expression's points.

    Every format is checked before use: the file's size (:data:`MAX_POINTS_FILE_BYTES`), its
    syntax, every coordinate a finite number (null / an empty CSV cell / NaN in ``.npy`` is a
    lost point, infinity is refused), the row count (:data:`MAX_POINT_ROWS`) and shape.

    Returns
    -------
    points : (n, 2) or (n, 3) float64
        NaN rows where a point is lost.
    layout : str or None
        The layout named in the file (JSON only), else None.

    Raises
    ------
    PointsFormatError
        Naming the file, the bad value and what would be valid.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in POINTS_EXTENSIONS:
        raise PointsFormatError(f"{path}: unknown points format {ext or '(no extension)'!r}; "
                                f"valid: {', '.join(POINTS_EXTENSIONS)}")
    _check_input_file(path, "points file", MAX_POINTS_FILE_BYTES)
    layout = None
    if ext == ".json":
        data = load_json(path, "points file")
        if isinstance(data, dict):
            layout = _layout_name(data.get("layout"), path)
            if "points" not in data:
                raise PointsFormatError(f"{path}: JSON has no 'points' key; valid: "
                                        '{"layout": NAME, "points": [[x, y], ...]}')
            pts = _point_rows(data["points"], path, "'points'")
            if data.get("indices") is not None:
                _index_list(data["indices"], path)
        else:
            pts = _point_rows(data, path, "the points list")
    elif ext == ".pts":
        pts = _read_pts(path)
    elif ext == ".csv":
        pts = _read_csv(path)
    else:
        pts = _read_npy(path)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise PointsFormatError(f"{path}: points must be an (n, 2) or (n, 3) array, got shape {pts.shape}")
    if len(pts) == 0:
        raise PointsFormatError(f"{path}: has no points")
    return pts, layout


def _text(path):
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise PointsFormatError(f"{path}: is not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise PointsFormatError(f"{path}: cannot read ({exc.strerror})") from None


def _number(text, path, where):
    """A finite float from a text cell, or a PointsFormatError naming the cell."""
    try:
        v = float(text)
    except ValueError:
        raise PointsFormatError(f"{path}: {where} is {text.strip()[:40]!r}, not a number") from None
    if not np.isfinite(v):
        raise PointsFormatError(f"{path}: {where} is {text.strip()[:40]!r}, not finite; valid: a finite number")
    return v


def _read_pts(path):
    lines = [ln.strip() for ln in _text(path).splitlines() if ln.strip()]
    try:
        start = lines.index("{") + 1
        end = lines.index("}")
    except ValueError:
        raise PointsFormatError(f"{path}: not an iBUG .pts file (needs 'version', 'n_points', '{{' ... '}}')") from None
    if end < start:
        raise PointsFormatError(f"{path}: not an iBUG .pts file ('}}' before '{{')")
    n_decl = None
    for ln in lines[:start]:
        if ln.startswith("n_points"):
            value = ln.split(":", 1)[1].strip() if ":" in ln else ""
            if not value.isdigit():
                raise PointsFormatError(f"{path}: n_points is {value[:40]!r}; valid: a whole number")
            n_decl = int(value)
    rows = lines[start:end]
    if len(rows) > MAX_POINT_ROWS:
        raise PointsFormatError(f"{path}: lists {len(rows)} points; at most {MAX_POINT_ROWS}")
    pts = np.zeros((len(rows), 2))
    for i, ln in enumerate(rows):
        cells = ln.split()
        if len(cells) != 2:
            raise PointsFormatError(f"{path}: point {i} is {ln[:60]!r}; valid: 'x y' (two numbers)")
        pts[i] = [_number(c, path, f"point {i}") for c in cells]
    if n_decl is not None and len(pts) != n_decl:
        raise PointsFormatError(f"{path}: declares n_points: {n_decl} but lists {len(pts)} points")
    # iBUG .pts is 1-based (the first pixel's centre is 1.0); ours is corner-origin 0-based.
    return pts - 0.5


def _read_csv(path):
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r]
    except UnicodeDecodeError as exc:
        raise PointsFormatError(f"{path}: is not UTF-8 text (byte {exc.start})") from None
    except csv.Error as exc:
        raise PointsFormatError(f"{path}: is not a readable CSV ({exc})") from None
    if rows and not _is_number(rows[0][0]):
        rows = rows[1:]  # header
    if len(rows) > MAX_POINT_ROWS:
        raise PointsFormatError(f"{path}: has {len(rows)} rows; at most {MAX_POINT_ROWS}")
    if not rows:
        return np.zeros((0, 2))
    dim = len(rows[0])
    if dim not in (2, 3):
        raise PointsFormatError(f"{path}: rows have {dim} columns; valid: x,y or x,y,z")
    pts = np.full((len(rows), dim), np.nan)
    for i, r in enumerate(rows):
        if len(r) != dim:
            raise PointsFormatError(f"{path}: row {i} has {len(r)} columns, the first has {dim}")
        if all(not v.strip() for v in r):
            continue  # a lost point
        pts[i] = [_number(v, path, f"row {i} column {c + 1}") for c, v in enumerate(r)]
    return pts


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_npy_header(path, max_items, what="array"):
    """Shape and dtype of an ``.npy`` file (without loading it), checked.

    The dtype must be real numbers (integers or floats; not complex, bool, strings or objects),
    and the array at most ``max_items`` values.

    Returns
    -------
    shape : tuple of int
    dtype : numpy.dtype
    """
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
    except (ValueError, OSError, EOFError, SyntaxError) as exc:
        raise PointsFormatError(f"{path}: not a readable .npy {what} ({exc})") from None
    if dtype.kind not in "iuf" or dtype.fields is not None:
        raise PointsFormatError(f"{path}: .npy {what} has dtype {dtype}; valid: real numbers (integers or floats)")
    items = int(np.prod(shape, dtype=np.float64)) if shape else 1
    if items > max_items:
        raise PointsFormatError(f"{path}: .npy {what} has shape {shape} ({items} values); at most {max_items}")
    return tuple(int(v) for v in shape), dtype


def load_npy(path, max_items, what="array"):
    """An ``.npy`` file as float64 after :func:`read_npy_header`'s checks; infinities are refused
    (NaN stays: a lost point)."""
    read_npy_header(path, max_items, what)
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise PointsFormatError(f"{path}: not a readable .npy {what} ({exc})") from None
    arr = arr.astype(np.float64)
    if np.isinf(arr).any():
        i = np.argwhere(np.isinf(arr))[0]
        raise PointsFormatError(f"{path}: value at {tuple(int(v) for v in i)} is infinite; valid: finite "
                                "numbers, NaN for a lost point")
    return arr


def _read_npy(path):
    shape, _ = read_npy_header(path, 3 * MAX_POINT_ROWS, "points array")
    if len(shape) != 2 or shape[1] not in (2, 3):
        raise PointsFormatError(f"{path}: points must be an (n, 2) or (n, 3) array, got shape {shape}")
    return load_npy(path, 3 * MAX_POINT_ROWS, "points array")


def write_points(path, points, layout=None):
    """Write ``(n, 2|3)`` points as JSON (atomically); NaN rows become null."""
    pts = np.asarray(points, dtype=np.float64)
    rows = [None if np.isnan(p).any() else [round(float(v), 6) for v in p] for p in pts]
    payload = {"layout": layout, "points": rows} if layout else {"points": rows}
    write_text(path, json.dumps(payload, indent=None, separators=(",", ":")) + "\n")


def point_bounds(image_size):
    """Where 2D points of an image of ``image_size`` (width, height) may lie: ``((xmin, ymin), (xmax, ymax))``,
    the image give or take ``tolerances.POINTS_OFF_IMAGE_FRACTION`` (a face cropped by the frame). Every
    reader and the editor use these bounds."""
    from ..tolerances import POINTS_OFF_IMAGE_FRACTION as frac

    w, h = image_size
    return (-frac * w, -frac * h), (w + frac * w, h + frac * h)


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
        (x0, y0), (x1, y1) = point_bounds(image_size)
        mx, my = -x0, -y0
        fin = np.isfinite(pts).all(axis=1)
        out = np.flatnonzero(fin & ((pts[:, 0] < -mx) | (pts[:, 0] > w + mx) | (pts[:, 1] < -my) | (pts[:, 1] > h + my)))
        if len(out):
            i = int(out[0])
            raise PointsFormatError(
                f"{path}: point {i} at ({_fmt(pts[i, 0])}, {_fmt(pts[i, 1])}) is outside the {w}x{h} image "
                f"({len(out)} such points); valid: {-mx:g} <= x <= {w + mx:g}, {-my:g} <= y <= {h + my:g} "
                f"(the image plus {100 * frac:g}% for faces cropped by the frame)")


#: Most frames a JSON sequence may have: at 24 fps about seven hours.
MAX_SEQUENCE_FRAMES = 600_000


def read_sequence(path):
    """Read a JSON points sequence (DESIGN.md), checked before use.

    ``frames`` is a non-empty list of frames, each null (lost) or a list of the same number of
    points (each ``[x, y]``, ``[x, y, z]`` or null); coordinates finite numbers; ``indices``, when
    given, distinct integers >= 0, one per point; ``fps``, when given, a finite number > 0;
    ``layout`` a name or null.

    Returns
    -------
    dict with ``frames`` : (F, k, 2|3) float64 (NaN where lost), ``indices`` :
    (k,) int64 or None, ``layout`` : str or None, ``fps`` : float or None.

    Raises
    ------
    PointsFormatError
        Naming the file, the bad value and what would be valid.
    """
    path = Path(path)
    data = load_json(path, "JSON sequence", MAX_SEQUENCE_FILE_BYTES)
    if not isinstance(data, dict) or "frames" not in data:
        raise PointsFormatError(f"{path}: a JSON sequence needs a 'frames' key: "
                                '{"layout": NAME, "indices": [...], "fps": 24, "frames": [[[x, y], ...], ...]}')
    frames = data["frames"]
    if not isinstance(frames, list):
        raise PointsFormatError(f"{path}: 'frames' must be a list of frames (each a list of [x, y] points or "
                                f"null), got {json.dumps(frames)[:40]}")
    if not frames:
        raise PointsFormatError(f"{path}: 'frames' is empty; a sequence needs at least one frame")
    if len(frames) > MAX_SEQUENCE_FRAMES:
        raise PointsFormatError(f"{path}: has {len(frames)} frames; at most {MAX_SEQUENCE_FRAMES}")
    layout = _layout_name(data.get("layout"), path)
    k = dim = None
    for fr in frames:
        if fr is not None:
            if not isinstance(fr, list):
                break
            k = len(fr)
            for p in fr:
                if isinstance(p, list):
                    dim = len(p)
                    break
            if dim is not None:
                break
    if k is None and all(fr is None for fr in frames):
        raise PointsFormatError(f"{path}: every frame is null (all {len(frames)}); nothing was tracked" if frames
                                else f"{path}: 'frames' is empty; a sequence needs at least one frame")
    dim = dim or 2
    if dim not in (2, 3):
        raise PointsFormatError(f"{path}: points need 2 or 3 coordinates, got {dim}")
    out = np.full((len(frames), k or 0, dim), np.nan)
    for f, fr in enumerate(frames):
        if fr is None:
            continue
        if not isinstance(fr, list):
            raise PointsFormatError(f"{path}: frame {f} is {json.dumps(fr)[:40]}; valid: a list of points or null")
        if len(fr) != k:
            raise PointsFormatError(f"{path}: frame {f} has {len(fr)} points, the first tracked frame has {k}")
        out[f] = _point_rows(fr, path, f"frame {f}", dim=dim)
    if k == 0:
        raise PointsFormatError(f"{path}: the frames have no points")
    indices = data.get("indices")
    if indices is not None:
        indices = _index_list(indices, path)
        if len(indices) != k:
            raise PointsFormatError(f"{path}: 'indices' lists {len(indices)} points but the frames have {k}")
        if not _distinct(indices):
            raise PointsFormatError(f"{path}: 'indices' repeats a point; each row is a different point")
    fps = data.get("fps")
    if fps is not None:
        fps = check_fps(fps, f"{path}: 'fps'")
    return {"frames": out, "indices": indices, "layout": layout, "fps": fps}


#: Highest frame rate accepted (frames per second): high-speed capture reaches a few thousand.
MAX_FPS = 10_000.0


def check_fps(value, what="fps"):
    """``value`` as a frame rate: a finite number, 0 < fps <= :data:`MAX_FPS`; else a PointsFormatError
    naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise PointsFormatError(f"{what} is {json.dumps(value)[:40] if isinstance(value, str) else repr(value)[:40]};"
                                f" valid: a number of frames per second, 0 < fps <= {MAX_FPS:g}")
    try:
        v = float(value)
    except OverflowError:
        v = np.inf
    if not (np.isfinite(v) and 0 < v <= MAX_FPS):
        raise PointsFormatError(f"{what} is {_fmt(value)}; valid: a finite number of frames per second, "
                                f"0 < fps <= {MAX_FPS:g}")
    return v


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


def _distinct(indices):
    """Whether the integers ``indices`` ((k,) array or list) are all different.

    By sorting (not ``np.unique``, whose first call imports ``numpy.ma``: milliseconds of a
    one-frame command's start-up)."""
    s = np.sort(np.asarray(indices, dtype=np.int64).reshape(-1))
    return not bool((s[1:] == s[:-1]).any())


def _file_indices(path):
    """The ``indices`` of a JSON points file (checked), or None."""
    if Path(path).suffix.lower() != ".json":
        return None
    data = load_json(path, "points file")
    if isinstance(data, dict) and data.get("indices") is not None:
        return _index_list(data["indices"], path)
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
        rows = np.asarray(corr["indices"], dtype=np.int64)   # -1: a point without a counterpart
        if fidx is not None:          # a subset of the other layout's points
            fidx = rows[fidx]
        elif len(pts) == len(rows):
            fidx = rows
        else:
            raise PointsFormatError(f"{path}: layout {named!r} has {len(rows)} points, the file {len(pts)}")
        mapped = fidx >= 0
        fidx, pts = fidx[mapped], pts[mapped]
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
    if idx.min(initial=0) < 0 or idx.max(initial=0) >= layout.n or not _distinct(idx):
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

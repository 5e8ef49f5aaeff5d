"""Opening a subject asset after its cheap structural checks.

:func:`open_subject` is how the commands (synth, infer, map, inspect, edit, ...)
open a subject: before anything is read it runs the structural validators of
:mod:`usdexpr.io.validation` (structure, examples, PCA bases, asset paths) and
the checks that indexing needs (the recorded layout's indices in range, every
point array of the layout's size, the image size, the maps present at that
size), so a corrupted subject gives ``usdexpr validate``'s findings as one
:class:`~usdexpr.errors.StageError` instead of a traceback deep in synthesis.
The costly checks (the mask against the layout's regions, the weight map's
bands) stay with ``usdexpr validate``.

A subject opened with its textures is kept in its cache
(:mod:`usdexpr.io.cache`, written by the second open of the same files): from
then on :func:`open_subject` of the unchanged asset maps the decoded arrays
instead of opening the stage, checking and decoding again (the checks passed
on exactly these files), and imports no USD.
"""

import numpy as np

from ..errors import StageError, UsdExprError

__all__ = ["STRUCTURAL_CHECKS", "MAX_IMAGE_SIDE", "structural_errors", "open_subject"]

#: The validators of :data:`usdexpr.io.validation.SUBJECT_CHECKS` run whenever a subject is opened:
#: each reads attributes and image headers only (a few milliseconds for the 600x800 sample).
STRUCTURAL_CHECKS = ("usdExpr:SubjectStructure", "usdExpr:SubjectExamples", "usdExpr:SubjectBases",
                     "usdExpr:SubjectAssetPaths")

#: Largest subject image side (pixels) opened: 16384 x 16384 RGB float textures are 3 GiB each, far
#: beyond a face photo; a larger recorded size is a corrupted attribute.
MAX_IMAGE_SIDE = 16384


class _Findings:
    """Collects ``(severity, message, prim path)`` rows as the validators report them."""

    def __init__(self):
        self.rows = []

    def error(self, msg, path="/"):
        self.rows.append(("error", msg, path))

    def warn(self, msg, path="/"):
        self.rows.append(("warning", msg, path))


def _index_checks(stage, out):
    """The recorded layout reads and its indices are in range; the point arrays and the image size
    fit it; the maps exist at the subject's size (image headers only)."""
    from .images import image_spec
    from .layouts import check_layout
    from .subject import read_layout_prim
    from .usdattrs import get, stage_folder
    from .validation import subject_maps

    root = stage.GetDefaultPrim()
    if not root or not root.HasAPI("ExprSubjectAPI"):
        return
    try:
        layout = read_layout_prim(root.GetChild("Layout"), "/Subject/Layout")
        check_layout(layout, "/Subject/Layout", hierarchy=False)
    except UsdExprError as exc:
        out.error(str(exc), "/Subject/Layout")
        return
    size = get(root, "expr:imageSize")
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        out.error(f"expr:imageSize is {size!r}; valid: (width, height)", "/Subject")
        return
    if not (1 <= w <= MAX_IMAGE_SIDE and 1 <= h <= MAX_IMAGE_SIDE):
        out.error(f"expr:imageSize is {w}x{h}; valid: 1..{MAX_IMAGE_SIDE} pixels a side", "/Subject")
        return
    for name in ("expr:standard", "expr:trainingNeutral"):
        v = get(root, name)
        pts = np.asarray(v if v is not None else [], np.float64).reshape(-1, 2)
        if len(pts) != layout.n:
            out.error(f"{name} has {len(pts)} points, the layout has {layout.n}", "/Subject")
        elif not np.isfinite(pts).all():
            out.error(f"{name} has NaN or infinite points", "/Subject")
    neutral = get(root, "expr:neutral")
    if not isinstance(neutral, str) or not neutral:
        out.error("expr:neutral is not set (the name of the neutral example)", "/Subject")
    base = stage_folder(stage)
    subject_maps(root, base, (w, h), out, lambda p: (None, image_spec(p)[:2]))  # headers only: cheap
    fs_root = root.GetChild("FeatureSets")
    for p in (fs_root.GetChildren() if fs_root else []):
        if get(p, "expr:mean") is None:
            continue
        c = get(p, "expr:components", 0)
        if isinstance(c, bool) or not isinstance(c, int) or c < 0:
            out.error(f"feature set {p.GetName()}: expr:components is {c!r}; valid: an integer >= 0",
                      str(p.GetPath()))
            continue
        for attr in ("expr:mean", "expr:basis", "expr:variance"):
            v = np.asarray(get(p, attr, []), np.float64)
            if not np.isfinite(v).all():
                out.error(f"feature set {p.GetName()}: {attr} has NaN or infinite values", str(p.GetPath()))


def structural_errors(stage):
    """The error messages of the structural checks of a subject stage (empty when it may be opened).

    Runs :data:`STRUCTURAL_CHECKS` (the validators ``usdexpr validate`` runs, same messages) and the
    index checks; a check that itself fails is a finding, never an exception.

    Parameters
    ----------
    stage : Usd.Stage

    Returns
    -------
    list of str
    """
    from .validation import SUBJECT_CHECKS

    out = _Findings()
    for name in STRUCTURAL_CHECKS:
        try:
            SUBJECT_CHECKS[name](stage, out)
        except Exception as exc:  # a check that crashes on a corrupted attribute is itself a finding
            out.error(f"[{name}] check failed on a malformed value: {type(exc).__name__}: {exc}")
        if any(sev == "error" for sev, _, _ in out.rows) and name == "usdExpr:SubjectStructure":
            break  # not a subject: the other checks have nothing to look at
    if not any(sev == "error" for sev, _, _ in out.rows):
        try:
            _index_checks(stage, out)
        except Exception as exc:
            out.error(f"check failed on a malformed value: {type(exc).__name__}: {exc}")
    return [msg for sev, msg, _ in out.rows if sev == "error"]


def open_subject(path, load_textures=True, cache=True):
    """Read the subject asset at ``path`` after its structural checks.

    Parameters
    ----------
    path : str or Path
    load_textures : bool
        As :func:`usdexpr.io.subject.read_subject`.
    cache : bool
        With ``load_textures``: take the subject from its fresh cache beside
        the stage when there is one, else read it and record it in the cache
        (:func:`usdexpr.io.cache.store_subject`: the second read of the same
        files writes the data; ``USDEXPR_SUBJECT_CACHE=0`` turns it off
        everywhere). The subject is the same either way.

    Returns
    -------
    usdexpr.core.model.Subject

    Raises
    ------
    StageError
        ``"{path}: not a usable subject asset: FIRST FINDING (and N more; usdexpr validate PATH lists
        them)"`` when a structural check fails, or when the file is not a USD stage.
    """
    from . import cache as subject_cache

    cache = cache and load_textures and subject_cache.cache_enabled()
    if cache:
        subject = subject_cache.load_subject(path)
        if subject is not None:
            return subject
    from .stages import open_stage
    from .subject import read_subject, stage_kind

    stage = open_stage(path, "subject asset")
    root = stage.GetDefaultPrim()
    if not root or not root.HasAPI("ExprSubjectAPI"):
        raise StageError(f"{path}: the default prim is not a subject (needs ExprSubjectAPI on /Subject); "
                         f"is this a {stage_kind(stage)} stage? valid: a subject asset from usdexpr build")
    errors = structural_errors(stage)
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise StageError(f"{path}: not a usable subject asset: {errors[0]}{more}; `usdexpr validate {path}` "
                         "lists every finding")
    try:
        subject = read_subject(path, load_textures=load_textures)
    except UsdExprError:
        raise
    except (ValueError, TypeError, IndexError, KeyError) as exc:
        raise StageError(f"{path}: not a usable subject asset: a malformed value ({type(exc).__name__}: {exc}); "
                         f"`usdexpr validate {path}` lists the findings") from None
    if cache:
        subject_cache.store_subject(path, subject, stage)
    return subject

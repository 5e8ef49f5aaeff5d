"""Infer every feature point from a tracked subset by hierarchical PCA motion propagation (paper sec. 10).

The known points are the layout indices given by --known: a named subset of the
subject's layout (track17, interior27, track40, ibug68, ...) or comma-separated
indices. POINTS holds either all layout points (the known rows are used) or just
the known points, in --known order; a JSON file with an "indices" key says
itself which points its rows are (then --known is optional), and a file of
another layout with a correspondence into the subject's (ibug68 into ict134)
is mapped by it. The 2D similarity
between the known points and the subject's neutral is removed first (sec. 12)
and put back after, so head motion does not leak into the expression. The
output has every point; the known ones exactly as given.

--inference prior uses the subject's shape prior instead (one PCA of all
points over the training expressions; the Gaussian of the training
expressions weighted by their nearness to the known points, its conditional
mean given them, the head similarity re-estimated with it; --prior-noise is
the known points' error variance, the tracker's). Not the paper's method: from
17 points on the sample (2000 training expressions) 0.45 px of error against
2.15, but a point's change moves every point it correlates with (no
hierarchy).
"""

import json
import sys
from pathlib import Path

import numpy as np

from .. import tolerances
from ..core.propagation import INFERENCE, infer_points, prior_neighbours
from ..errors import InputError, PointsFormatError
from ..io.points import read_points, write_points

NAME = "infer"
HELP = "infer all feature points from a tracked subset (hierarchical PCA propagation)"
ORDER = 45
EXAMPLES = (
    "usdexpr infer subject/subject.usda tracked.json --known track17 --out full.json",
    "usdexpr infer subject/subject.usda frame.pts --known 17,19,21,22,24,26,36,39,42,45 --out full.json "
    "--iterations 100 --tolerance 1e-4",
    "usdexpr infer subject/subject.usda tracked.json --known track17 --inference prior --out full.json",
)


def add_arguments(parser):
    parser.add_argument("subject", metavar="SUBJECT", help="subject asset (subject.usda from usdexpr build)")
    parser.add_argument("points", metavar="POINTS", help="points file (.json, .pts, .csv, .npy)")
    parser.add_argument("--known", metavar="INDICES|SUBSET", default=None,
                        help="which layout points are known: a subset name or comma-separated indices "
                             "(default: the file's own 'indices', or its non-null rows)")
    parser.add_argument("--out", required=True, metavar="FULL_POINTS", help="output points file (JSON)")
    parser.add_argument("--iterations", type=int, default=tolerances.PROPAGATION_MAX_ITER, metavar="N",
                        help="maximum propagation iterations (default %(default)s)")
    parser.add_argument("--tolerance", type=float, default=tolerances.PROPAGATION_TOL, metavar="T",
                        help="stop when the known points' mean progress per iteration is below T px "
                             "(default %(default)s)")
    add_inference_argument(parser)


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
    from ..io.layouts import complete_points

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


def add_inference_argument(parser):
    """``--inference {hierarchical,prior}`` for the commands that complete partial points."""
    parser.add_argument("--inference", choices=INFERENCE, default="hierarchical",
                        help="how missing points are inferred: the paper's hierarchical PCA propagation, or the "
                             "subject's shape prior (the Gaussian of the training expressions nearest the known "
                             "points; lower error from few points, no hierarchy; default %(default)s)")
    add_prior_noise_argument(parser, "with --inference prior: the known points' error variance in px^2, i.e. "
                                     "the tracker's noise (default %(default)s)")


def add_prior_noise_argument(parser, help):
    """``--prior-noise PX2`` (> 0, default ``tolerances.PRIOR_NOISE_PX2``)."""
    from ._common import positive_float

    parser.add_argument("--prior-noise", type=positive_float, default=tolerances.PRIOR_NOISE_PX2, metavar="PX2",
                        help=help)


def complete_subject_points(subject, idx, pts, iterations=tolerances.PROPAGATION_MAX_ITER,
                            tolerance=tolerances.PROPAGATION_TOL, source="points", inference="hierarchical",
                            prior_noise=tolerances.PRIOR_NOISE_PX2, subject_source="the subject"):
    """All layout points of ``subject`` from known ``(idx, pts)``; unchanged when all are known.

    Returns ``(full (n, 2) float64, result or None)``.
    """
    from ..io.points import check_points

    n = subject.layout.n
    check_points(pts, source, len(pts), image_size=subject.size)
    if len(idx) == n and np.array_equal(np.sort(idx), np.arange(n)):
        full = np.empty((n, 2))
        full[idx] = pts
        return full, None
    if not subject.bases:
        raise InputError(f"{source}: only {len(idx)} of {n} points are given and the subject has no PCA bases "
                         f"to infer the rest; build it with --training")
    if inference == "prior":
        from ..io.subject import require_prior

        require_prior(subject, subject_source)
    full, res, _ = infer_points(idx, pts, subject.layout, subject.bases, subject.training_neutral,
                                max_iter=iterations, tol=tolerance, inference=inference, prior=subject.prior,
                                noise=prior_noise)
    return full, res


def main(args):
    from ..io.layouts import subset_indices
    from ..io.subject import read_subject

    if args.iterations < 1:
        args._parser.error("--iterations must be at least 1")
    if not args.tolerance >= 0:
        args._parser.error("--tolerance must be >= 0")
    subject = read_subject(args.subject, load_textures=False)
    known = subset_indices(subject.layout, args.known) if args.known else None
    idx, pts = read_known_points(args.points, subject.layout, known)
    full, res = complete_subject_points(subject, idx, pts, args.iterations, args.tolerance, source=args.points,
                                        subject_source=args.subject,
                                        inference=args.inference, prior_noise=args.prior_noise)
    write_points(args.out, full, layout=subject.layout.name)
    if res is None:
        print(f"all {subject.layout.n} points given; wrote {args.out}", file=sys.stderr)
    elif args.inference == "prior":
        k = prior_neighbours(subject.prior)
        local = ("global" if k is None else
                 f"local: kernel width the {k}th nearest of {len(subject.prior.samples)} training expressions")
        print(f"inferred {subject.layout.n - len(idx)} points from {len(idx)} with the shape prior "
              f"({subject.prior.basis.shape[1]} components, {local}; {res.iterations} head-similarity steps, "
              f"{'converged' if res.converged else 'iteration limit'}); wrote {args.out}", file=sys.stderr)
    else:
        print(f"inferred {subject.layout.n - len(idx)} points from {len(idx)} in {res.iterations} iterations "
              f"({'converged' if res.converged else 'iteration limit'}; known-point error "
              f"{res.history_known_err[-1]:.3f} px); wrote {args.out}", file=sys.stderr)
    return 0

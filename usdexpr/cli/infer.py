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

import sys

from ..core.propagation import prior_neighbours
from ._common import add_inference_arguments, add_propagation_arguments, settings_from_args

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
    add_propagation_arguments(parser)
    add_inference_arguments(parser)


def main(args):
    from ..io.layouts import subset_indices
    from ..io.points import read_known_points, write_points
    from ..io.atomic import check_output_path
    from ..io.checks import open_subject
    from ..pipeline.complete import Completer

    settings = settings_from_args(args)
    check_output_path(args.out, (".json",), "--out points file")
    subject = open_subject(args.subject, load_textures=False)
    known = subset_indices(subject.layout, args.known) if args.known else None
    idx, pts = read_known_points(args.points, subject.layout, known)
    completer = Completer(subject, settings, source=args.subject)
    full, res = completer.points(idx, pts, source=args.points)
    write_points(args.out, full, layout=subject.layout.name)
    if res is None:
        print(f"all {subject.layout.n} points given; wrote {args.out}", file=sys.stderr)
    elif completer.inference == "prior":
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

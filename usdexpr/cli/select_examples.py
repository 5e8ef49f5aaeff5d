"""Choose the example expressions of a capture session (paper sec. 14).

CAPTURE_DIR holds the captured expressions of one subject, NAME.png|jpg|tif|exr
beside NAME.json|pts|csv|npy, the neutral among them. The paper captures 30-40
and keeps 10-15 as examples, "sufficiently different from each other while
covering all the expressions in the captured images"; the rest are ground
truth. Here the cover is measured per face subregion, as synthesis uses it:
every captured expression's distance to each subregion's convex hull of the
chosen examples (:mod:`usdexpr.core.selection`), after removing the head
motion (the 2D similarity of the layout's stable points to the neutral).
--cover DIR adds expressions to cover that are not candidates: points only,
such as the subject's tracked performance (the training points of ``usdexpr
build --training``), so that the examples span what the subject does, not only
what was photographed.

Prints the chosen names in pick order, the neutral first, and how much of the
capture's motion (with --cover's) is left uncovered after each pick. --teeth K also chooses K
teeth examples (sec. 8) among the open mouths (an opening over
``tolerances.OPEN_MOUTH_AREA_FRACTION`` of the face): those that best cover the
teeth region, whose hull they share with the chosen examples. --out DIR copies
the chosen expressions to DIR/examples (and DIR/teeth) and the others to
DIR/heldout, ready for ``usdexpr build DIR/examples --teeth DIR/teeth`` and
``usdexpr eval SUBJECT DIR/heldout``.
"""

import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InputError

NAME = "select-examples"
HELP = "choose a capture's example expressions by subregion cover (sec. 14)"
ORDER = 15
EXAMPLES = (
    "usdexpr select-examples capture/ --layout ict134 --count 15",
    "usdexpr select-examples capture/ --layout ict134 --count 12 --neutral rest --out session/",
    "usdexpr select-examples capture/ --layout ict134 --count 15 --teeth 5 --out session/",
    "usdexpr select-examples capture/ --layout ict134 --count 15 --cover performance/ --out session/",
)


def add_arguments(parser):
    parser.add_argument("capture", metavar="CAPTURE_DIR", help="folder of captured photos and their points files")
    parser.add_argument("--layout", default=None, metavar="NAME|FILE",
                        help="feature point layout (default: the one named in the points files)")
    parser.add_argument("--count", type=int, default=15, metavar="K",
                        help="examples to choose, the neutral included (default %(default)s; the paper: 10-15)")
    parser.add_argument("--neutral", default="neutral", help="name of the neutral expression (default: neutral)")
    parser.add_argument("--teeth", type=int, default=0, metavar="K",
                        help="also choose K teeth examples among the open mouths (default 0)")
    parser.add_argument("--cover", default=None, metavar="DIR",
                        help="points files of more expressions the examples must cover (not candidates), e.g. the "
                             "subject's tracked performance")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write DIR/examples (chosen) and DIR/heldout (the rest); DIR must not exist")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")


def main(args):
    from ..core.selection import select_examples
    from ..io.layouts import load_layout
    from ..io.subject import read_layout_points, aligned_displacements, find_examples
    from ._common import layout_from_files

    capture = Path(args.capture)
    layout = load_layout(args.layout or layout_from_files(capture))
    items = find_examples(capture, images=args.out is not None)
    names = [n for n, _, _ in items]
    if args.neutral not in names:
        raise InputError(f"{capture}: no neutral expression {args.neutral!r} (names: {', '.join(names[:8])}"
                         f"{', ...' if len(names) > 8 else ''}); pass --neutral NAME")
    if not 2 <= args.count <= len(names):
        raise InputError(f"--count {args.count}: {capture} has {len(names)} expressions; valid: 2..{len(names)}")
    if args.out is not None and Path(args.out).exists():
        raise InputError(f"--out {args.out}: already exists; give a new folder")
    points = [read_layout_points(p, layout) for _, p, _ in items]
    k0 = names.index(args.neutral)
    disp = aligned_displacements(layout, points[k0], points)
    if args.cover is not None:
        more = [read_layout_points(p, layout) for _, p, _ in find_examples(Path(args.cover), images=False)]
        if not more:
            raise InputError(f"--cover {args.cover}: no points files (NAME.json|pts|csv|npy)")
        disp = np.concatenate([disp, aligned_displacements(layout, points[k0], more)])
    regions = [r.points for r in layout.regions if not r.teeth]
    picks, left = select_examples(disp, regions, args.count, start=k0, candidates=np.arange(len(names)),
                                  with_uncovered=True)
    teeth = _teeth_picks(layout, points, disp, picks, args.teeth, capture) if args.teeth else []
    taken = set(picks) | set(teeth)
    rest = [n for i, n in enumerate(names) if i not in taken]
    if args.out is not None:
        _write_split(Path(args.out), items, picks, teeth)
    if args.json:
        print(json.dumps({"layout": layout.name, "examples": [names[i] for i in picks],
                          "teeth": [names[i] for i in teeth], "heldout": rest, "uncovered": left}, indent=1))
    else:
        for i, u in zip(picks, left):
            print(f"{names[i]}\t{100 * u:.1f}% uncovered")
        for i in teeth:
            print(f"{names[i]}\tteeth example")
        print(f"{len(picks)} examples{f' and {len(teeth)} teeth examples' if teeth else ''} of {len(names)}; "
              f"{len(rest)} left as held-out ground truth" + (f"; wrote {args.out}" if args.out else ""), file=sys.stderr)
    return 0


def _teeth_picks(layout, points, disp, picks, count, capture):
    """Indices of ``count`` teeth examples: open mouths covering the teeth region with ``picks``."""
    from .. import tolerances
    from ..core.regions import polygon_area
    from ..core.selection import select_examples

    teeth = [r for r in layout.regions if r.teeth]
    if not teeth:
        raise InputError(f"--teeth {count}: layout {layout.name!r} has no teeth region")
    if count < 0:
        raise InputError(f"--teeth {count}: must be >= 0")
    opening = np.array([polygon_area(layout.with_margin(p)[teeth[0].polygon])
                        / max(polygon_area(p[layout.outline]), 1e-12) for p in points])
    chosen = set(picks)
    cand = [i for i in np.flatnonzero(opening > tolerances.OPEN_MOUTH_AREA_FRACTION) if i not in chosen]
    if len(cand) < count:
        raise InputError(f"--teeth {count}: {capture} has {len(cand)} open-mouth expressions besides the chosen "
                         f"examples (opening over {100 * tolerances.OPEN_MOUTH_AREA_FRACTION:g}% of the face); "
                         f"valid: --teeth 0..{len(cand)}")
    regions = [r.points for r in teeth]
    return select_examples(disp, regions, len(picks) + count, picks, candidates=cand)[len(picks):]


def _write_split(out, items, picks, teeth=()):
    """Copy the chosen expressions to out/examples (out/teeth), the others to out/heldout; all or nothing."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        chosen, teeth = set(picks), set(teeth)
        for i, (_, pts, img) in enumerate(items):
            dst = tmp / ("examples" if i in chosen else "teeth" if i in teeth else "heldout")
            dst.mkdir(exist_ok=True)
            for f in (pts, img):
                shutil.copy2(f, dst / Path(f).name)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

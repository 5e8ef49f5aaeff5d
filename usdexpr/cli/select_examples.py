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

On the tracked frames of a video (``usdexpr track``'s ``frame.NNNN.png`` +
``.json``, a *frame sequence*): --exclude 64-231,300 (ranges and frame
numbers, or @FILE of them) leaves out frames a person rules out, such as hands
over the face; without a frame named ``neutral`` the neutral is the frame
closest to the sequence's median shape (copied as DIR/examples/neutral.*).
Neighbouring frames are near-copies, so a held-out frame is more than
--heldout-gap N frames (default 2) from every example; --heldout K keeps K of
those, spread over the video, and the frames more than N from every held-out
one go to DIR/training as points-only training expressions (``usdexpr build
--training``). In mediapipe478 and ibug68 the teeth examples are the open
mouths by the inner lip's area (no teeth points).
"""

import json
import sys
from pathlib import Path

NAME = "select-examples"
HELP = "choose a capture's example expressions by subregion cover (sec. 14)"
ORDER = 15
EXAMPLES = (
    "usdexpr select-examples capture/ --layout ict134 --count 15",
    "usdexpr select-examples capture/ --layout ict134 --count 12 --neutral rest --out session/",
    "usdexpr select-examples capture/ --layout ict134 --count 15 --teeth 5 --out session/",
    "usdexpr select-examples capture/ --layout ict134 --count 15 --cover performance/ --out session/",
    "usdexpr select-examples tracked/ --count 15 --teeth 5 --exclude 64-231 --heldout 40 --out session/",
)


def add_arguments(parser):
    parser.add_argument("capture", metavar="CAPTURE_DIR", help="folder of captured photos and their points files")
    parser.add_argument("--layout", default=None, metavar="NAME|FILE",
                        help="feature point layout (default: the one named in the points files)")
    parser.add_argument("--count", type=int, default=15, metavar="K",
                        help="examples to choose, the neutral included (default %(default)s; the paper: 10-15)")
    parser.add_argument("--neutral", default=None,
                        help="name of the neutral expression (default: neutral; in a frame sequence without one, "
                             "the frame closest to the median shape)")
    parser.add_argument("--teeth", type=int, default=0, metavar="K",
                        help="also choose K teeth examples among the open mouths (default 0)")
    parser.add_argument("--cover", default=None, metavar="DIR",
                        help="points files of more expressions the examples must cover (not candidates), e.g. the "
                             "subject's tracked performance")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write DIR/examples (chosen) and DIR/heldout (the rest); DIR must not exist")
    parser.add_argument("--exclude", default=None, metavar="FRAMES",
                        help="frame numbers to leave out of a frame sequence, e.g. 64-231,300 or @FILE")
    parser.add_argument("--heldout-gap", type=int, default=None, metavar="N",
                        help="held-out frames are more than N frames from every example (default 2 for a frame "
                             "sequence, else 0)")
    parser.add_argument("--heldout", type=int, default=None, metavar="K",
                        help="keep K held-out frames spread over the sequence, the far rest as DIR/training "
                             "(default: all eligible frames held out)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")


def main(args):
    from ..io.layouts import load_layout
    from ..pipeline.select import parse_frames, select_capture
    from ._common import layout_from_files

    capture = Path(args.capture)
    layout = load_layout(args.layout or layout_from_files(capture))
    sel = select_capture(capture, layout, count=args.count, neutral=args.neutral, teeth=args.teeth,
                         cover=args.cover, out=args.out, exclude=parse_frames(args.exclude),
                         heldout_gap=args.heldout_gap, heldout=args.heldout)
    names, picks, teeth, left = sel.names, sel.examples, sel.teeth, sel.uncovered
    rest = [names[i] for i in sel.heldout()]
    if args.json:
        print(json.dumps({"layout": layout.name, "neutral": sel.neutral, "examples": [names[i] for i in picks],
                          "teeth": [names[i] for i in teeth], "heldout": rest,
                          "training": [names[i] for i in sel.training], "excluded": sel.excluded,
                          "uncovered": left}, indent=1))
    else:
        for i, u in zip(picks, left):
            print(f"{names[i]}\t{100 * u:.1f}% uncovered")
        for i in teeth:
            print(f"{names[i]}\tteeth example")
        extra = (f", {len(sel.training)} training frames" if sel.training else "") + \
            (f", {len(sel.excluded)} excluded" if sel.excluded else "")
        print(f"{len(picks)} examples{f' and {len(teeth)} teeth examples' if teeth else ''} of {len(names)}; "
              f"{len(rest)} left as held-out ground truth{extra}" + (f"; wrote {args.out}" if args.out else ""),
              file=sys.stderr)
    return 0

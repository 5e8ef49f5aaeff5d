"""Evaluate synthesis against ground truth: usdexpr vs warp_only vs global (paper Figs. 10, 11).

For every held-out image and its points (HELDOUT_DIR/NAME.png + NAME.json, as
`usdexpr sample` writes them): synthesize with the paper's method (usdexpr),
with traditional expression mapping (warp_only: the neutral photo warped to
the points) and with one convex combination over all points (global:
Pighin-style, no subregions; the same convex-weight solver, with the same
--locality), all warped to the same geometry, and compare
with the real image inside the face and per region
(:func:`usdexpr.core.evaluation.evaluate` says how).
--json prints one object; --report DIR writes eval.json, eval.txt and
contact_sheet.png (ground truth | usdexpr | warp_only | global | error x4).
"""

import json
import sys

from ..core.synthesis import TEETH_FROM
from ..pipeline.settings import DEFAULTS
from ._common import add_synthesis_arguments, settings_from_args

NAME = "eval"
HELP = "compare synthesis with held-out ground truth (PSNR, SSIM; usdexpr vs warp_only vs global)"
ORDER = 50
EXAMPLES = (
    "usdexpr eval subject/subject.usda sample/heldout --json",
    "usdexpr eval subject/subject.usda sample/heldout --report out/eval",
)


def add_arguments(parser):
    parser.add_argument("subject", metavar="SUBJECT", help="subject asset (subject.usda from usdexpr build)")
    parser.add_argument("heldout", metavar="HELDOUT_DIR", help="folder of NAME.png + NAME.json ground truth")
    parser.add_argument("--report", metavar="DIR", default=None, help="write eval.json, eval.txt, contact_sheet.png")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    parser.add_argument("--teeth-from", choices=TEETH_FROM, default=DEFAULTS.teeth_from,
                        help="examples of the mouth interior: teeth examples only (the paper's sec. 8) or all "
                             "(teeth and face examples; default %(default)s)")
    parser.add_argument("--sheet-frames", type=int, default=6, metavar="N",
                        help="frames in the contact sheet (default %(default)s)")
    add_synthesis_arguments(parser)


def main(args):
    from tqdm import tqdm

    from ..io.examples import read_heldout
    from ..io.report import json_ready
    from ..io.checks import open_subject
    from ..pipeline.evaluate import evaluate_synthesis, synthesis_table, write_synthesis_report

    if args.sheet_frames < 0:
        args._parser.error("--sheet-frames must be >= 0")
    settings = settings_from_args(args)
    subject = open_subject(args.subject)
    frames = read_heldout(args.heldout, subject.layout, subject.size)
    with tqdm(total=len(frames), desc="eval", unit="frame", file=sys.stderr, disable=None) as bar:
        summary, sheet = evaluate_synthesis(subject, frames, settings, args.sheet_frames if args.report else 0,
                                            progress=bar)
    if args.report:
        write_synthesis_report(args.report, summary, sheet)
    if args.json:
        print(json.dumps(json_ready(summary)))
    else:
        print(synthesis_table(summary), end="")
    return 0

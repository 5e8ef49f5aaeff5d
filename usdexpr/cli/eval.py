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
from pathlib import Path

from ..core.evaluation import evaluate
from ..core.synthesis import METHODS
from ..io.atomic import write_text
from ..io.subject import read_heldout
from ._common import add_synthesis_arguments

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
    parser.add_argument("--teeth-from", choices=("all", "teeth"), default="all",
                        help="examples of the mouth interior: teeth examples only (the paper's sec. 8) or all "
                             "(teeth and face examples; default %(default)s)")
    parser.add_argument("--sheet-frames", type=int, default=6, metavar="N",
                        help="frames in the contact sheet (default %(default)s)")
    add_synthesis_arguments(parser)


def _table(summary):
    from ..io.report import format_table

    lines = [f"{summary['frames']} frames, {summary['seconds_per_frame'] * 1000:.0f} ms per usdexpr frame\n"]
    rows = [[m, v["psnr"], v["ssim"]] for m, v in summary["methods"].items()]
    lines.append(format_table(["method", "psnr_dB", "ssim"], rows))
    names = list(summary["methods"]["usdexpr"]["regions"])
    rows = [[n] + [summary["methods"][m]["regions"][n]["psnr"] for m in METHODS] for n in names]
    lines.append("\nper-region PSNR (dB)\n" + format_table(["region"] + list(METHODS), rows))
    mis = summary["misalignment"]
    lines.append(f"\nmisalignment: align-and-unwarp PSNR {mis['roundtrip_psnr']:.2f} dB; it accounts for "
                 f"{100 * mis['explained_fraction_of_usdexpr_mse']:.0f}% of usdexpr's mean squared error\n")
    return "".join(lines)


def write_report(folder, summary, sheet):
    from ..io.report import write_contact_sheet, write_json

    folder = Path(folder)
    write_json(folder / "eval.json", summary)
    write_text(folder / "eval.txt", _table(summary))
    if sheet:
        r0 = min(b[0] for _, _, b in sheet)
        r1 = max(b[1] for _, _, b in sheet)
        c0 = min(b[2] for _, _, b in sheet)
        c1 = max(b[3] for _, _, b in sheet)
        rows = [[im[r0:r1, c0:c1] for im in ims] for _, ims, _ in sheet]
        scale = min(1.0, 260.0 / max(1, c1 - c0))
        write_contact_sheet(folder / "contact_sheet.png", rows,
                            ["ground truth", "usdexpr", "warp_only", "global", "|usdexpr - gt| x4"],
                            [n for n, _, _ in sheet], scale=scale)


def main(args):
    from tqdm import tqdm

    from ..io.subject import read_subject

    if args.sheet_frames < 0:
        args._parser.error("--sheet-frames must be >= 0")
    subject = read_subject(args.subject)
    frames = read_heldout(args.heldout, subject.layout, subject.size)
    with tqdm(total=len(frames), desc="eval", unit="frame", file=sys.stderr, disable=None) as bar:
        summary, sheet = evaluate(subject, frames, args.sheet_frames if args.report else 0, progress=bar,
                                  teeth_from=args.teeth_from, locality=args.locality,
                                  interpolation=args.interpolation)
    if args.report:
        write_report(args.report, summary, sheet)
    if args.json:
        from ..io.report import _clean

        print(json.dumps(_clean(summary)))
    else:
        print(_table(summary), end="")
    return 0

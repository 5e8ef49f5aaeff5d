"""Compare rendered images with reference images, as OpenImageIO's idiff does.

RESULT and REFERENCE are two images, or two folders of numbered frames matched
by file name without extension (a frame in only one of them fails, named as
missing or extra); an image RESULT with a folder REFERENCE compares with the
frame of the same name there. Values are compared as float ([0, 1] for 8-bit
files, read as OpenImageIO reads them). With the default metric `abs` a pixel
fails where any channel differs by more than --fail, and a frame fails when more
than --failpercent percent of its pixels fail or any value differs by more than
--hardfail (idiff's rule, same verdicts). A frame with failing pixels within
--failpercent passes with a warning (idiff's exit 1; here it passes).
`--metric psnr|ssim|flip` decides by PSNR (dB, at least --threshold), mean SSIM
(at least) or mean FLIP error (at most) instead. One statistics line per frame,
one summary line last. Exit 0 all frames pass, 1 any fails, 2 usage error or
unreadable input.
"""

import json
import math
import sys
from pathlib import Path

from .. import tolerances
from ..compare.frames import compare_paths, format_frame, summarize
from ..compare.imagediff import METRICS, Thresholds, flip_available
from ..errors import InputError

NAME = "compare"
HELP = "compare images or frame folders with references (idiff thresholds, PSNR, SSIM, FLIP)"
ORDER = 80
EXAMPLES = (
    "usdexpr compare out/frames ref/frames --diff-out out/diffs",
    "usdexpr compare out/face.png ref/face.png --fail 0.004 --failpercent 2 --hardfail 0.012",
    "usdexpr compare out/frames ref/frames --metric ssim --threshold 0.98 --json",
)


def add_arguments(parser):
    parser.add_argument("result", metavar="RESULT", help="image or folder of frames to check")
    parser.add_argument("reference", metavar="REFERENCE", help="reference image or folder")
    g = parser.add_argument_group("thresholds (idiff's meaning)")
    g.add_argument("--fail", type=float, default=tolerances.COMPARE_FAIL,
                   help="a pixel fails where any channel differs by more than this (default %(default)s)")
    g.add_argument("--failpercent", type=float, default=tolerances.COMPARE_FAILPERCENT,
                   help="a frame fails when more than this percent of pixels fail (default %(default)s)")
    g.add_argument("--hardfail", type=float, default=tolerances.COMPARE_HARDFAIL,
                   help="a frame fails when any value differs by more than this (default %(default)s)")
    g.add_argument("--failrelative", type=float, default=0.0,
                   help="a pixel fails only where the error relative to the mean value also exceeds this")
    g.add_argument("--allowfailures", type=int, default=0, metavar="N",
                   help="a frame with at most N failing pixels passes whatever their error (default 0)")
    g.add_argument("--warn", type=float, default=1e-6,
                   help="warning threshold per value (default %(default)s)")
    g.add_argument("--warnpercent", type=float, default=0.0,
                   help="warn when more than this percent of pixels are over --warn (default 0)")
    g.add_argument("--hardwarn", type=float, default=math.inf,
                   help="warn when any value differs by more than this (default inf)")
    parser.add_argument("--metric", choices=METRICS, default="abs",
                        help="what decides the verdict (default abs: the thresholds above)")
    parser.add_argument("--threshold", type=float, default=None,
                        help=f"limit of --metric psnr (min dB, default {tolerances.COMPARE_MIN_PSNR:g}), ssim "
                             f"(min, default {tolerances.COMPARE_MIN_SSIM:g}) or flip (max mean error, default "
                             f"{tolerances.COMPARE_MAX_FLIP:g})")
    parser.add_argument("--diff-out", metavar="DIR", type=Path,
                        help="write NAME.diff.png (amplified error in heat colours) for each failing frame")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of lines")


def main(args):
    if args.threshold is not None and args.metric == "abs":  # usage errors exit 2
        args._parser.error("--threshold applies to --metric psnr, ssim or flip; with abs use --fail/--hardfail")
    try:
        thresholds = Thresholds(fail=args.fail, failpercent=args.failpercent, hardfail=args.hardfail,
                                failrelative=args.failrelative, allowfailures=args.allowfailures, warn=args.warn,
                                warnpercent=args.warnpercent, hardwarn=args.hardwarn, metric=args.metric,
                                threshold=args.threshold)
    except InputError as exc:
        args._parser.error(str(exc))
    if args.metric == "flip" and not flip_available():
        args._parser.error("--metric flip needs the optional package flip-evaluator (pip install flip-evaluator)")
    try:
        frames = compare_paths(args.result, args.reference, thresholds, args.diff_out)
    except InputError as exc:  # unreadable or unusable input: exit 2, as idiff's file errors
        print(f"usdexpr compare: error: {exc}", file=sys.stderr)
        return 2
    summary = summarize(frames)
    if args.json:
        out = {"passed": summary["passed"], "result": str(args.result), "reference": str(args.reference),
               "thresholds": thresholds.to_dict(), "frames": [f.to_dict() for f in frames],
               "summary": {k: v for k, v in summary.items() if k != "passed"}}
        print(json.dumps(out, indent=1, sort_keys=True, allow_nan=False))
    else:
        for fr in frames:
            print(format_frame(fr))
        print(summary["line"])
    return 0 if summary["passed"] else 1

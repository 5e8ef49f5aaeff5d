"""Compare rendered images with reference images, as OpenImageIO's idiff does, with idiff's exit codes.

RESULT and REFERENCE are two images, or two folders of numbered frames matched
by file name without extension (a frame in only one of them fails, named as
missing or extra); an image RESULT with a folder REFERENCE compares with the
frame of the same name there. The numbers come from OpenImageIO's
ImageBufAlgo.compare, idiff's own code: values compared as float ([0, 1] for
8-bit files), a pixel fails where any channel differs by more than -fail, and a
frame fails when more than -failpercent percent of its pixels fail or any
value differs by more than -hardfail; a frame with failing pixels within
-failpercent warns (idiff's rule and flag names; the --long spellings work
too). `--metric psnr|ssim|flip` decides by PSNR (dB, at least --threshold), mean
SSIM (at least) or mean FLIP error (at most) instead. One statistics line per
frame, one summary line last; --json prints one object instead.

What idiff does not do: folders of frames, --diff-out DIR writes NAME.diff.png
for each failing frame, the error in heat colours (black, red, yellow, white
at 1/-scale) with a legend strip naming the scale.

Exit status (idiff's): 0 every frame passes, 1 some warn and none fails, 2 some
fail (or are missing or extra), 3 images differ in size, 4 an input cannot be
read; 64 a usage error (bad flags; idiff's own usage errors exit 1, its warning).
"""

import math
import sys
from pathlib import Path

from .. import tolerances
from ._common import set_usage_status

NAME = "compare"
HELP = "compare images or frame folders with references (idiff's thresholds and exit codes, PSNR, SSIM, FLIP)"
ORDER = 80
EXAMPLES = (
    "usdexpr compare out/frames ref/frames --diff-out out/diffs",
    "usdexpr compare out/face.png ref/face.png -fail 0.004 -failpercent 2 -hardfail 0.012",
    "usdexpr compare out/frames ref/frames -warn 0.002 -warnpercent 0.5 --diff-out diffs -scale 50",
    "usdexpr compare out/frames ref/frames --metric ssim --threshold 0.98 --json",
)


def add_arguments(parser):
    from ._common import EXIT_USAGE_COMPARE

    set_usage_status(parser, EXIT_USAGE_COMPARE)
    parser.add_argument("result", metavar="RESULT", help="image or folder of frames to check")
    parser.add_argument("reference", metavar="REFERENCE", help="reference image or folder")
    g = parser.add_argument_group("thresholds (idiff's flags and meaning; --long spellings are the same)")
    g.add_argument("-fail", "--fail", dest="fail", type=float, default=tolerances.COMPARE_FAIL,
                   help="a pixel fails where any channel differs by more than this (default %(default)s)")
    g.add_argument("-failpercent", "--failpercent", dest="failpercent", type=float,
                   default=tolerances.COMPARE_FAILPERCENT,
                   help="a frame fails when more than this percent of pixels fail (default %(default)s)")
    g.add_argument("-hardfail", "--hardfail", dest="hardfail", type=float, default=tolerances.COMPARE_HARDFAIL,
                   help="a frame fails when any value differs by more than this (default %(default)s)")
    g.add_argument("-failrelative", "--failrelative", dest="failrelative", type=float, default=0.0,
                   help="a pixel fails only where the error relative to the mean value also exceeds this")
    g.add_argument("-allowfailures", "--allowfailures", dest="allowfailures", type=int, default=0, metavar="N",
                   help="a frame with at most N failing pixels passes whatever their error (default 0)")
    g.add_argument("-warn", "--warn", dest="warn", type=float, default=1e-6,
                   help="warning threshold per value (default %(default)s)")
    g.add_argument("-warnpercent", "--warnpercent", dest="warnpercent", type=float, default=0.0,
                   help="warn when more than this percent of pixels are over -warn (default 0)")
    g.add_argument("-hardwarn", "--hardwarn", dest="hardwarn", type=float, default=math.inf,
                   help="warn when any value differs by more than this (default inf)")
    parser.add_argument("--metric", choices=("abs", "psnr", "ssim", "flip"), default="abs",
                        help="what decides the verdict (default abs: the thresholds above)")
    parser.add_argument("--threshold", type=float, default=None,
                        help=f"limit of --metric psnr (min dB, default {tolerances.COMPARE_MIN_PSNR:g}), ssim "
                             f"(min, default {tolerances.COMPARE_MIN_SSIM:g}) or flip (max mean error, default "
                             f"{tolerances.COMPARE_MAX_FLIP:g})")
    parser.add_argument("--diff-out", metavar="DIR", type=Path,
                        help="write NAME.diff.png (the error in heat colours, with a legend) for each failing frame")
    parser.add_argument("-scale", "--scale", dest="scale", type=float, default=None, metavar="FACTOR",
                        help="diff images amplify the error by FACTOR: white is an error of 1/FACTOR "
                             f"(default {1 / tolerances.COMPARE_HARDFAIL:.4g}, white at -hardfail's default)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of lines")


def main(args):
    import json

    from ..compare.frames import EXIT_FILE, compare_paths, exit_status, format_frame, summarize
    from ..compare.imagediff import Thresholds, flip_available
    from ..errors import InputError
    from ._common import refuse_stdio

    refuse_stdio(args, "result", "reference", "diff_out")
    if args.threshold is not None and args.metric == "abs":
        args._parser.error("--threshold applies to --metric psnr, ssim or flip; with abs use -fail/-hardfail")
    if args.scale is not None and not (args.scale > 0 and math.isfinite(args.scale)):
        args._parser.error(f"-scale {args.scale}: valid: a finite number > 0")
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
        frames = compare_paths(args.result, args.reference, thresholds, args.diff_out,
                               diff_scale=None if args.scale is None else 1.0 / args.scale)
    except InputError as exc:  # unreadable or unusable input: idiff's file error
        print(f"usdexpr compare: error: {exc}", file=sys.stderr)
        return EXIT_FILE
    summary = summarize(frames)
    status = exit_status(frames)
    if args.json:
        out = {"passed": summary["passed"], "exit_status": status, "result": str(args.result),
               "reference": str(args.reference), "thresholds": thresholds.to_dict(),
               "frames": [f.to_dict() for f in frames], "summary": {k: v for k, v in summary.items() if k != "passed"}}
        print(json.dumps(out, indent=1, sort_keys=True, allow_nan=False))
    else:
        for fr in frames:
            print(format_frame(fr))
        print(summary["line"])
    return status

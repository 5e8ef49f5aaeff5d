"""``usdexpr demo``: the whole pipeline on the bundled sample (see :mod:`usdexpr.pipeline.demo`).

--quick uses a small sample (240x320, 24 performer frames) for a first look;
the default is 360x480, 72 frames.
"""

import sys

from ._common import size_type

NAME = "demo"
HELP = "the whole pipeline on the sample: shot.usda, shot.mp4, side_by_side.mp4, report.html"
ORDER = 5
EXAMPLES = (
    "usdexpr demo --out out/demo --quick",
    "usdexpr demo --out out/demo",
    "usdexpr demo --out out/demo --size 600x800 --frames 240",
)


def add_arguments(p):
    p.add_argument("--out", default="out/demo", metavar="DIR", help="output folder (default out/demo)")
    p.add_argument("--quick", action="store_true", help="small and fast: 240x320, 24 frames")
    p.add_argument("--size", type=size_type(32, 4096), default=None, metavar="WxH",
                   help="sample image size (default 360x480; quick 240x320)")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="performer frames (default 72; quick 24)")
    p.add_argument("--smooth", type=float, default=1.5, metavar="SIGMA",
                   help="Gaussian smoothing of the track and the head pose, sigma in frames (default 1.5)")


def main(args):
    from tqdm import tqdm

    from ..pipeline.demo import DemoConfig, run_demo

    cfg = DemoConfig.quick() if args.quick else DemoConfig()
    if args.size is not None:
        cfg = cfg.with_sample(width=args.size[0], height=args.size[1])
    if args.frames is not None:
        if args.frames < 2:
            args._parser.error(f"--frames must be at least 2, got {args.frames}")
        cfg = cfg.with_sample(performer_frames=args.frames)
    if args.smooth < 0:
        args._parser.error(f"--smooth must be >= 0, got {args.smooth}")
    cfg.smooth = args.smooth

    bars = {}

    def progress(phase, it, total):
        bars[phase] = tqdm(it, total=total, desc=phase, unit="frame", file=sys.stderr, disable=None, leave=False)
        return bars[phase]

    def log(msg):
        print(msg, file=sys.stderr)

    res = run_demo(args.out, cfg, progress=progress, log=log)
    t = res["timings"]
    print(f"{res['out']}: shot.usda, shot.mp4, side_by_side.mp4, report.html in {t['total']:.1f} s "
          f"({', '.join(f'{k} {v:.1f}' for k, v in t.items() if k != 'total')})")
    return 0

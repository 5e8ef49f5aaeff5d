"""``usdexpr demo``: the whole pipeline on the bundled sample (see :mod:`usdexpr.pipeline.demo`).

--quick uses a small sample (240x320, 24 performer frames) for a first look;
the default is 360x480, 72 frames.

--real runs on real faces instead (:func:`usdexpr.pipeline.demo.run_real_demo`):
it tracks the actress and the webcam performer clips of --data (default
../shared/data/real beside the repository) with MediaPipe, builds the actress
subject from 15 + 5 of her frames (the hands-over-face frames 64-231 left
out), measures it on 40 held-out frames, maps the performer onto her and
renders shot.usda, shot.mp4, side_by_side.mp4 and report.html (about three
minutes on two cores).
"""

import sys

from ._common import size_type, smooth_type

NAME = "demo"
HELP = "the whole pipeline on the sample: shot.usda, shot.mp4, side_by_side.mp4, report.html"
ORDER = 5
EXAMPLES = (
    "usdexpr demo --out out/demo --quick",
    "usdexpr demo --out out/demo",
    "usdexpr demo --out out/demo --size 600x800 --frames 240",
    "usdexpr demo --real --out out/real",
)


def add_arguments(p):
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default out/demo; --real: out/real)")
    p.add_argument("--quick", action="store_true", help="small and fast: 240x320, 24 frames")
    p.add_argument("--size", type=size_type(32, 4096), default=None, metavar="WxH",
                   help="sample image size (default 360x480; quick 240x320)")
    p.add_argument("--frames", type=int, default=None, metavar="N",
                   help="performer frames (default 72; quick 24)")
    p.add_argument("--real", action="store_true",
                   help="real faces: track the actress and performer clips of --data, build, map, render")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="with --real: the folder of WolfgangLanger_Pexels.mp4 and single_face.mp4 "
                        "(default ../shared/data/real beside the repository)")
    p.add_argument("--smooth", type=smooth_type, default=1.5, metavar="SIGMA",
                   help="Gaussian smoothing of the track and the head pose, sigma in frames (default 1.5)")


def main(args):
    from tqdm import tqdm

    from ..pipeline.demo import DemoConfig, default_real_data, run_demo, run_real_demo

    if args.real and (args.quick or args.size is not None or args.frames is not None):
        args._parser.error("--real runs on the real clips; --quick, --size and --frames are for the sample")
    if args.data is not None and not args.real:
        args._parser.error("--data is for --real")
    bars = {}

    def progress(phase, it, total):
        bars[phase] = tqdm(it, total=total, desc=phase, unit="frame", file=sys.stderr, disable=None, leave=False)
        return bars[phase]

    def log(msg):
        print(msg, file=sys.stderr)

    if args.out is None:
        args.out = "out/real" if args.real else "out/demo"
    if args.real:
        res = run_real_demo(args.out, args.data or default_real_data(), smooth=args.smooth, progress=progress,
                            log=log)
        t = res["timings"]
        b = res["benchmark"]
        print(f"{res['out']}: shot.usda, shot.mp4, side_by_side.mp4, report.html in {t['total']:.1f} s "
              f"({', '.join(f'{k} {v:.1f}' for k, v in t.items() if k != 'total')}); held-out face PSNR "
              f"usdexpr {b['methods']['usdexpr']['face']['psnr']:.2f} dB, warp_only "
              f"{b['methods']['warp_only']['face']['psnr']:.2f} dB")
        return 0
    cfg = DemoConfig.quick() if args.quick else DemoConfig()
    if args.size is not None:
        cfg = cfg.with_sample(width=args.size[0], height=args.size[1])
    if args.frames is not None:
        if args.frames < 2:
            args._parser.error(f"--frames must be at least 2, got {args.frames}")
        cfg = cfg.with_sample(performer_frames=args.frames)
    cfg.smooth = args.smooth

    res = run_demo(args.out, cfg, progress=progress, log=log)
    t = res["timings"]
    print(f"{res['out']}: shot.usda, shot.mp4, side_by_side.mp4, report.html in {t['total']:.1f} s "
          f"({', '.join(f'{k} {v:.1f}' for k, v in t.items() if k != 'total')})")
    return 0

"""Generate the sample subject: an ICT-FaceKit face rendered headless with pyrender.

Writes examples/, teeth/, training/, heldout/ (images and ict134 points), heldout_novel/
(held-out expressions whose upper face comes from one expression and lower face from another:
combinations no single example shows, the paper's case for subregions), meshes/ (USD meshes
with the ICT vertex numbering, camera.json), performer/ (a second identity's 10 s animation with
head motion: frames, points, a noisy 40-point track, true pose), manifest.json and
contact_sheet.png. Wrinkles follow the skin compression of each deformation. Same arguments give
byte-identical files.
"""

import sys

from ._common import size_type

NAME = "sample"
HELP = "generate the rendered sample subject with ground truth"
ORDER = 10
EXAMPLES = (
    "usdexpr sample --out out/sample",
    "usdexpr sample --out /tmp/small --size 150x200 --heldout 6 --novel 4 --training 20 --performer-frames 12",
    "usdexpr sample --out /tmp/plain --no-wrinkles --identity 3 --seed 1",
)


def _count(minimum):
    import argparse

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid count {text!r}; valid: an integer >= {minimum}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"invalid count {v}; valid: an integer >= {minimum}")
        return v

    return parse


def add_arguments(p):
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--size", type=size_type(32, 4096), default=(600, 800), metavar="WxH", help="image size (default 600x800)")
    p.add_argument("--identity", type=_count(0), default=0, help="subject identity (0 = mean face; default 0)")
    p.add_argument("--seed", type=_count(0), default=0, help="seed of every random choice (default 0)")
    p.add_argument("--examples", type=_count(2), default=15, help="face examples incl. neutral (default 15)")
    p.add_argument("--teeth", type=_count(0), default=5, help="open-mouth teeth examples (default 5)")
    p.add_argument("--training", type=_count(0), default=2000,
                   help="points-only training expressions for the PCA bases and the shape prior (default 2000, "
                        "about 80 s of a tracked performance; drawn apart from the examples and held-out ones; the "
                        "examples are chosen to cover them, the held-out set does not change with it)")
    p.add_argument("--heldout", type=_count(1), default=30, help="held-out ground-truth expressions (default 30)")
    p.add_argument("--novel", type=_count(0), default=20,
                   help="held-out recombined expressions, upper and lower face from two others (default 20)")
    p.add_argument("--performer-frames", type=_count(0), default=240,
                   help="performer frames at 24 fps (default 240 = 10 s; 0 = no performer)")
    p.add_argument("--no-wrinkles", action="store_true", help="render without the expression wrinkles")


def main(args):
    from tqdm import tqdm

    from ..sample.generate import SampleConfig, generate_sample

    w, h = args.size
    cfg = SampleConfig(width=w, height=h, identity=args.identity, seed=args.seed, examples=args.examples,
                       teeth=args.teeth, training=args.training, heldout=args.heldout, novel=args.novel,
                       performer_frames=args.performer_frames, wrinkles=not args.no_wrinkles)
    bars = {}

    def progress(stage, done, total):
        if stage not in bars:
            bars[stage] = tqdm(total=total, desc=stage, file=sys.stderr, disable=None, leave=False)
        bar = bars[stage]
        bar.n = done
        bar.refresh()

    try:
        generate_sample(args.out, cfg, progress)
    finally:
        for bar in bars.values():
            bar.close()
    print(f"usdexpr sample: wrote {args.out}", file=sys.stderr)
    return 0

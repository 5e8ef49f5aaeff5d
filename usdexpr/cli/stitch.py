"""Assemble the chunks of a shot (usdexpr map --frames A-B) into one shot stage.

Chunks are OUT.A-B.usda files beside OUT (or listed explicitly). Their time
samples are merged into one stage written atomically to OUT (sublayers cannot
be used: USD does not combine time samples of one attribute across layers).
Chunks must not overlap; a gap between chunks is an error unless
--allow-gaps.
"""

from pathlib import Path

NAME = "stitch"
HELP = "merge shot chunks (map --frames A-B) into one shot stage"
ORDER = 51
EXAMPLES = (
    "usdexpr stitch shot/shot.usda",
    "usdexpr stitch shot/shot.usda shot/shot.1-48.usda shot/shot.49-96.usda",
)


def add_arguments(p):
    p.add_argument("out", help="shot stage to write")
    p.add_argument("chunks", nargs="*", help="chunk stages (default: every OUT.A-B.usda beside OUT)")
    p.add_argument("--allow-gaps", action="store_true", help="accept frames missing between chunks")


def main(args):
    from ..errors import InputError
    from ..io.shot import find_chunks, stitch

    chunks = [Path(c) for c in args.chunks] or find_chunks(args.out)
    if not chunks:
        raise InputError(f"{args.out}: no chunks found (expected {Path(args.out).stem}.A-B{Path(args.out).suffix} "
                         "files beside it, written by usdexpr map --frames A-B)")
    r = stitch(chunks, args.out, allow_gaps=args.allow_gaps)
    print(f"{args.out}: {r['frames']} frames ({r['start']}-{r['end']}) from {len(r['chunks'])} chunks")
    return 0

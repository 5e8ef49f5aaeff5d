"""Assemble the chunks of a shot (usdexpr map --frames SPEC) into one shot stage.

Chunks are OUT.A-B.usda files beside OUT (or listed explicitly). By default
OUT is a value-clip stage: it sublayers OUT.topology.usda (the first chunk
without its time samples) and names the chunks as clips, with
OUT.manifest.usda listing the time-sampled attributes. The time samples stay
in the chunks, so a chunk mapped again (same frames) is what the shot shows
at once, without stitching again; keep the chunks beside OUT. --flatten
writes one self-contained stage instead, every chunk's time samples copied
into it (what to hand on when the chunks go away). Both give the same value
for every attribute at every frame.

Chunks must not hold a frame in common (interleaved ones, 1-47x2 and 2-48x2,
are fine); a frame between the first and the last that no chunk holds is an
error unless --allow-gaps. --json prints one object on stdout: the files
written, the mode, frames, gaps and seconds.
"""

from pathlib import Path

NAME = "stitch"
HELP = "assemble shot chunks (map --frames SPEC) into one shot stage: value clips, or --flatten"
ORDER = 51
EXAMPLES = (
    "usdexpr stitch shot/shot.usda",
    "usdexpr stitch shot/shot.usda shot/shot.1-48.usda shot/shot.49-96.usda",
    "usdexpr stitch shot/shot.usda --flatten --json",
)


def add_arguments(p):
    from ._common import add_json_argument

    p.add_argument("out", help="shot stage to write (.usda, .usdc or .usd)")
    p.add_argument("chunks", nargs="*", help="chunk stages (default: every OUT.A-B.usda beside OUT)")
    p.add_argument("--allow-gaps", action="store_true", help="accept frames missing between chunks")
    p.add_argument("--flatten", action="store_true",
                   help="write one self-contained stage with every time sample copied, not value clips")
    add_json_argument(p, "the files written, the mode, frames, gaps and seconds")


def main(args):
    import time

    from ..errors import InputError
    from ..io.shot import find_chunks, stitch
    from ._common import print_json, refuse_stdio, require_usd_out

    refuse_stdio(args, "out")
    if "-" in args.chunks:
        args._parser.error("chunks -: chunks are files beside OUT, not standard input; valid: chunk file names")
    require_usd_out(args)
    chunks = [Path(c) for c in args.chunks] or find_chunks(args.out)
    if not chunks:
        raise InputError(f"{args.out}: no chunks found (expected {Path(args.out).stem}.A-B{Path(args.out).suffix} "
                         "files beside it, written by usdexpr map --frames SPEC)")
    t0 = time.perf_counter()
    r = stitch(chunks, args.out, allow_gaps=args.allow_gaps, flatten=args.flatten)
    seconds = time.perf_counter() - t0
    if args.json:
        print_json({"command": "stitch", "stage": args.out, **r, "bytes": sum(p.stat().st_size for p in r["written"]),
                    "seconds": round(seconds, 3)})
        return 0
    how = "one flattened stage" if args.flatten else f"value clips ({', '.join(p.name for p in r['written'][:-1])})"
    print(f"{args.out}: {r['frames']} frames ({r['start']}-{r['end']}) from {len(r['chunks'])} chunks, {how}"
          + (f"; {len(r['gaps'])} frames in no chunk" if r["gaps"] else ""))
    return 0

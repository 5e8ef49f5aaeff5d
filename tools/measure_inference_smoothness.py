"""How smoothly inferred points follow smoothly moving known points (a mapped shot must not pop).

    usdexpr sample --out S
    usdexpr build S/examples --layout ict134 --teeth S/teeth --training S/training --out S/subject/subject.usda
    python tools/measure_inference_smoothness.py S/subject/subject.usda S/heldout

For pairs of held-out expressions, the points are blended linearly over
``--frames`` frames and only ``--known`` of them are given. The unknown points
are inferred per frame by the paper's hierarchical propagation, by the global
shape prior (its training coefficients dropped) and by the local one
(``--inference prior``). The true unknown points move linearly, so their
second difference between frames is zero: the largest and the 99th percentile
of that of the inferred ones measure how much an inference pops.
"""

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usdexpr.core.propagation import infer_points  # noqa: E402
from usdexpr.io.layouts import subset_indices  # noqa: E402
from usdexpr.io.examples import read_heldout  # noqa: E402
from usdexpr.io.subject import read_subject  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("subject")
    ap.add_argument("heldout")
    ap.add_argument("--known", default="track17")
    ap.add_argument("--frames", type=int, default=61)
    ap.add_argument("--pairs", type=int, default=6, help="consecutive held-out pairs (1-2, 3-4, ...)")
    args = ap.parse_args(argv)
    sub = read_subject(args.subject, load_textures=False)
    lay = sub.layout
    if sub.prior is None or sub.prior.samples is None:
        raise SystemExit(f"{args.subject}: no shape prior with training coefficients; rebuild with usdexpr build")
    T = subset_indices(lay, args.known)
    U = np.setdiff1d(np.arange(lay.n), T)
    frames = read_heldout(args.heldout, lay, sub.size)
    methods = {"hierarchical": {}, "global prior": {"inference": "prior",
                                                   "prior": dataclasses.replace(sub.prior, samples=None)},
               "local prior": {"inference": "prior", "prior": sub.prior}}
    acc = {m: [] for m in methods}
    for i in range(min(args.pairs, len(frames) // 2)):
        a, b = frames[2 * i][2], frames[2 * i + 1][2]
        for m, kw in methods.items():
            seq = np.array([infer_points(T, ((1 - t) * a + t * b)[T], lay, sub.bases, sub.training_neutral, **kw)[0]
                            for t in np.linspace(0.0, 1.0, args.frames)])
            acc[m].append(np.linalg.norm(seq[2:] - 2 * seq[1:-1] + seq[:-2], axis=2)[:, U].ravel())
    out = {"known": len(T), "frames": args.frames, "pairs": len(acc["hierarchical"]),
           "second_difference_px": {m: {"max": round(float(np.concatenate(v).max()), 3),
                                        "p99": round(float(np.percentile(np.concatenate(v), 99)), 3)}
                                    for m, v in acc.items()}}
    for m, v in out["second_difference_px"].items():
        print(f"{m:13s} largest {v['max']:.3f} px, 99th percentile {v['p99']:.3f} px", file=sys.stderr)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Compare ways of aligning each region's points before eq. 2, by leave-one-out over the subject's examples.

    usdexpr sample --out /tmp/s600
    usdexpr build /tmp/s600/examples --layout ict134 --teeth /tmp/s600/teeth --training /tmp/s600/training \
        --out /tmp/s600/subject/subject.usda
    python tools/measure_alignment.py /tmp/s600/subject/subject.usda /tmp/s600/examples \
        [--modes none,translation,rigid,similarity,affine,neighbours] [--heldout /tmp/s600/heldout]

Synthesis aligns every region's points (each example's and the query's) onto
the standard shape's points of that region by their own similarity before
solving eq. 2 (``usdexpr.core.qp``, region alignment). This tool measures
that choice against the alternatives, on the same footing as
``tools/measure_locality.py``: every face example but the neutral is
synthesized at its own points from the other examples and compared with its
photo inside the face (face PSNR, dB). ``--heldout`` adds the held-out face
PSNR, to report, not to choose. Modes:

- ``none``: the points where eq. 8-9's similarity on the stable points puts them (the paper);
- ``translation``: the region's centroid moved onto the reference's;
- ``rigid``: rotation and translation (the similarity's rotation, scale 1);
- ``similarity``: what synthesis does;
- ``affine``: the least-squares affine map of the region's points onto the reference's;
- ``neighbours``: the similarity fitted on the region's and its neighbour regions' points.

Each mode applies to the face regions, the teeth region and the global
baseline (its one region being all points) alike. Prints one JSON object.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usdexpr.core.evaluation import compare_settings  # noqa: E402
from usdexpr.core.qp import RegionSolver  # noqa: E402
from usdexpr.core.similarity import similarity  # noqa: E402
from usdexpr.core.synthesis import Synthesizer  # noqa: E402
from usdexpr.io.images import read_image  # noqa: E402
from usdexpr.io.examples import find_examples, read_heldout  # noqa: E402
from usdexpr.io.subject import read_subject  # noqa: E402

MODES = ("none", "translation", "rigid", "similarity", "affine", "neighbours")


class ModeSolver(RegionSolver):
    """A :class:`RegionSolver` whose regions are aligned by ``mode`` (module docstring)."""

    def __init__(self, example_points, region_points, locality, reference, mode, support):
        self.mode, self.support, self.ref = mode, support, np.asarray(reference, dtype=np.float64)
        super().__init__(example_points, region_points, locality)

    def region_geometry(self, points, r):
        p = self.region_points[r]
        P, Q = points[p], self.ref[p]
        if self.mode == "translation":
            P = P - P.mean(axis=0) + Q.mean(axis=0)
        elif self.mode in ("rigid", "similarity", "neighbours"):
            sup = self.support[r] if self.mode == "neighbours" else p
            a, b, tx, ty = similarity(points[sup], self.ref[sup])
            if self.mode == "rigid":
                a, b = a / np.hypot(a, b), b / np.hypot(a, b)
                c = P.mean(axis=0)
                tx, ty = Q.mean(axis=0) - (a * c[0] - b * c[1], b * c[0] + a * c[1])
            P = np.stack([a * P[:, 0] - b * P[:, 1] + tx, b * P[:, 0] + a * P[:, 1] + ty], axis=1)
        elif self.mode == "affine":
            X = np.c_[P, np.ones(len(P))]
            P = X @ np.linalg.lstsq(X, Q, rcond=None)[0]
        return P.reshape(-1)


def neighbour_support(layout):
    """Per region: its points and those of every region sharing a point with it."""
    sets = [set(np.asarray(r.points).tolist()) for r in layout.regions]
    return [np.array(sorted(set().union(*[t for t in sets if t & s]))) for s in sets]


def synthesizer(sub, mode):
    syn = Synthesizer(sub)
    if mode == "similarity":
        return syn
    lay, norm, lam = sub.layout, syn.normalised_examples, syn.locality
    sup = neighbour_support(lay)

    def solver(idx, ks):
        return ModeSolver(norm[idx], [lay.regions[k].points for k in ks], lam, syn.standard, mode, [sup[k] for k in ks])

    syn.face_solver = solver(syn.face_idx, syn.face_regions)
    if syn.teeth_regions:
        syn.teeth_solver = solver(syn.teeth_examples, syn.teeth_regions)
    syn.global_solver = ModeSolver(norm[syn.face_idx], [np.arange(lay.n)], lam, syn.standard, mode,
                                   [np.arange(lay.n)])
    return syn


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("subject")
    ap.add_argument("examples", help="the folder the subject's face examples were built from (photos + points)")
    ap.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {', '.join(MODES)}")
    ap.add_argument("--heldout", default=None, help="also report the held-out face PSNR of each mode")
    args = ap.parse_args(argv)
    modes = args.modes.split(",")
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise SystemExit(f"--modes: unknown mode {bad[0]!r}; valid: {', '.join(MODES)}")
    sub = read_subject(args.subject)
    photos = {name: read_image(path) for name, _, path in find_examples(args.examples)}
    frames = read_heldout(args.heldout, sub.layout, sub.size) if args.heldout else None
    out = compare_settings(sub, photos, {mode: (lambda s, mode=mode: synthesizer(s, mode)) for mode in modes},
                           heldout=frames, progress=lambda k, n, name: print(f"[{k}/{n}] {name}", file=sys.stderr))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

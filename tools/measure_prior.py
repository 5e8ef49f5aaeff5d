"""Choose the shape prior's size and noise by cross-validation on training points alone.

    usdexpr sample --out /tmp/s600
    python tools/measure_prior.py --sample /tmp/s600

The sample's training expressions (points only) are split: every fourth is
held back, the rest fitted, both the hierarchical PCA bases (the build's
defaults) and the shape prior (one PCA of all layout points, with its
variances) at several sizes and noise levels. For each known subset, the
mean error of the unknown points of the held-back expressions, inferred the
way ``usdexpr infer`` does: the paper's hierarchical propagation (the
similarity to the neutral from the known stable points only, the known
points' displacements in that frame) against the prior's estimate, global
or local (``--neighbours K``: a kernel whose width is the distance of the K-th
nearest training expression), with the similarity re-estimated jointly
(:func:`usdexpr.core.propagation.prior_pose_fit`). No held-out or example
expression is used, so the chosen constants (``tolerances.PRIOR_COMPONENTS``,
``tolerances.PRIOR_NOISE_PX2``, ``tolerances.PRIOR_NEIGHBOURS``) are not
fitted to the evaluation.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usdexpr.core.pca import fit_bases, prior_basis  # noqa: E402
from usdexpr.core.propagation import prior_pose_fit, propagate, similarity_to_neutral  # noqa: E402
from usdexpr.core.similarity import apply_similarity, invert_similarity  # noqa: E402
from usdexpr.io.layouts import load_layout  # noqa: E402
from usdexpr.io.points import read_points  # noqa: E402
from usdexpr.core.standard import aligned_displacements  # noqa: E402
from usdexpr.io.examples import find_examples  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sample", required=True, help="a folder written by usdexpr sample")
    ap.add_argument("--known", default="track17,interior27,track40")
    ap.add_argument("--components", default="15,30,40,60")
    ap.add_argument("--noise", default="0.01,0.03,0.1,0.3,1,3")
    ap.add_argument("--neighbours", default="all,20,40,80",
                    help="kernel widths of the local prior, as the K-th nearest training expression "
                         "('all': the global prior)")
    ap.add_argument("--point-noise", type=float, default=0.0, metavar="PX",
                    help="Gaussian noise (sigma, px) added to the known points, like a tracker's (seeded)")
    args = ap.parse_args(argv)
    lay = load_layout("ict134")
    sample = Path(args.sample)
    neutral = read_points(sample / "examples" / "neutral.json")[0][:, :2]
    shapes = [read_points(p)[0][:, :2] for _, p, _ in find_examples(sample / "training", images=False)]
    back = np.arange(len(shapes)) % 4 == 3
    fit = aligned_displacements(lay, neutral, [s for s, b in zip(shapes, back) if not b])
    test = [s for s, b in zip(shapes, back) if b]
    bases = fit_bases(lay, fit)
    out = {"fitted": int(len(fit)), "held_back": int(len(test)), "point_noise_px": args.point_noise, "known": {}}
    for name in args.known.split(","):
        T = np.asarray(lay.subsets[name])
        U = np.setdiff1d(np.arange(lay.n), T)
        frames = []
        rng = np.random.default_rng(0)
        for truth in test:
            p = truth.copy()
            p[T] += rng.normal(0.0, args.point_noise, (len(T), 2))
            sim = similarity_to_neutral(T, p[T], neutral, lay.stable)
            frames.append((p, truth, sim, apply_similarity(invert_similarity(sim), p[T]) - neutral[T]))

        def error(infer):
            errs = []
            for p, truth, sim, dv in frames:
                disp, sim = infer(p, sim, dv)
                errs.append(np.linalg.norm(apply_similarity(sim, neutral + disp)[U] - truth[U], axis=1).mean())
            return float(np.mean(errs))

        hier = error(lambda p, sim, dv: (propagate(T, dv, lay, bases).disp, sim))
        row = {"hierarchical": round(hier, 3), "prior": {}}
        for c in (int(v) for v in args.components.split(",")):
            prior = prior_basis(fit, n_components=c)
            for k in args.neighbours.split(","):
                nb = None if k == "all" else int(k)
                for s2 in (float(v) for v in args.noise.split(",")):
                    row["prior"][f"{c} components, {k} neighbours, noise {s2:g}"] = round(error(
                        lambda p, sim, dv: prior_pose_fit(T, p[T], neutral, prior, sim, noise=s2, neighbours=nb)[:2]), 3)
        best = min(row["prior"], key=row["prior"].get)
        print(f"{name}: hierarchical {hier:.2f} px; prior best {row['prior'][best]:.2f} px ({best})", file=sys.stderr)
        out["known"][name] = row
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Measure motion propagation (paper sec. 10, Figs. 12-13) on held-out expressions.

For every held-out expression (HELDOUT_DIR/NAME.json, and NAME.png for the
synthesis comparison) only the --known points are given to the hierarchical
PCA propagation; the error in pixels of the known points and of the unknown
points is recorded per iteration (a fixed number of iterations, --iterations,
so every frame contributes to every point of the curve), averaged over frames
and plotted like Fig. 12. The stop criterion (--tolerance) decides where each
frame's answer is taken; "converged_iterations" reports it. Baselines on the
unknown points: the neutral shape (zero displacement) and one global PCA
least-squares fit (the hierarchy-0 set's basis) on the known points, both
after the same similarity removal. Fig. 13: the face PSNR of usdexpr synthesis
from the inferred points versus from all true points (and the same for
warp_only, which isolates what the geometry error alone costs), and
"synthesis_psnr_weights_from_known_only": the weights from the inferred points,
the image warped to the true ones, i.e. the expression detail the 17 points
recover, without the placement error of the inferred points. "prior": the
same from the subject's shape prior (``usdexpr infer --inference prior``, not
the paper's method): its unknown-point error and synthesis PSNR. --json prints
one object; --report DIR writes propagation.json and propagation.png.
"""

import json
import sys
from pathlib import Path

import numpy as np

from .. import tolerances
from ..core.propagation import (MotionPropagation, global_pca_fit, infer_points, prior_neighbours,
                                similarity_to_neutral)
from ..core.similarity import apply_similarity, invert_similarity
from ..core.synthesis import Synthesizer
from ..errors import InputError
from ..io.images import read_image
from ..io.points import check_points, read_points

NAME = "eval-propagation"
HELP = "measure propagation error vs iteration from a known subset (Figs. 12-13)"
ORDER = 55
EXAMPLES = (
    "usdexpr eval-propagation subject/subject.usda sample/heldout --known track17 --json",
    "usdexpr eval-propagation subject/subject.usda sample/heldout --known track40 --report out/prop40",
)


def add_arguments(parser):
    parser.add_argument("subject", metavar="SUBJECT", help="subject asset (subject.usda from usdexpr build)")
    parser.add_argument("heldout", metavar="HELDOUT_DIR", help="folder of NAME.json (+ NAME.png) ground truth")
    parser.add_argument("--known", default="track17", metavar="INDICES|SUBSET",
                        help="known points: a subset name or comma-separated indices (default %(default)s)")
    parser.add_argument("--iterations", type=int, default=tolerances.PROPAGATION_MAX_ITER, metavar="N",
                        help="iterations recorded (and the stop criterion's limit; default %(default)s)")
    parser.add_argument("--tolerance", type=float, default=tolerances.PROPAGATION_TOL, metavar="T",
                        help="stop criterion on the known points' mean progress, px (default %(default)s)")
    from .infer import add_prior_noise_argument

    add_prior_noise_argument(parser, "the shape prior's known-point error variance, px^2 (default %(default)s, a "
                                     "tracker's; held-out points are exact, for which cross-validation on the "
                                     "training points gives 0.03: tools/measure_prior.py)")
    parser.add_argument("--no-synthesis", action="store_true", help="skip the Fig. 13 synthesis comparison")
    parser.add_argument("--report", metavar="DIR", default=None, help="write propagation.json and propagation.png")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")


def evaluate_propagation(subject, frames, known, iterations, tolerance, synthesis=True, progress=None,
                         prior_noise=tolerances.PRIOR_NOISE_PX2):
    """The ``--json`` object for ``frames`` = [(name, points (n, 2), image or None)]."""
    lay = subject.layout
    T = np.asarray(known, dtype=np.int64)
    U = np.setdiff1d(np.arange(lay.n), T)
    neutral = subject.training_neutral
    mp = MotionPropagation(lay, subject.bases)
    level0 = min(lay.feature_sets, key=lambda f: f.level)
    err_k = np.zeros(iterations)
    err_u = np.zeros(iterations)
    base_neutral, base_global, stops, final_u = [], [], [], []
    psnr_known, psnr_all, wo_known, wo_all, psnr_weights = [], [], [], [], []
    prior_u, prior_psnr = [], []
    syn = Synthesizer(subject) if synthesis else None
    if synthesis:
        from ..core.evaluation import face_mask, masked_psnr
    for _name, pts, img in frames:
        sim = similarity_to_neutral(T, pts[T], neutral, lay.stable)
        inv = invert_similarity(sim)
        local = apply_similarity(inv, pts[T])
        dv = local - neutral[T]
        res = mp.run(T, dv, max_iter=iterations, tol=0.0, keep_known=True, record=True)
        hist = [apply_similarity(sim, neutral + d) for d in res.history_disp]
        ek = [np.linalg.norm(h[T] - pts[T], axis=1).mean() for h in hist]
        eu = [np.linalg.norm(h[U] - pts[U], axis=1).mean() for h in hist]
        err_k += np.array(ek)
        err_u += np.array(eu)
        stop = next((i + 2 for i, p in enumerate(res.history_progress) if p < tolerance), iterations)
        stops.append(stop)
        chosen = hist[stop - 1].copy()
        chosen[T] = pts[T]
        final_u.append(np.linalg.norm(chosen[U] - pts[U], axis=1).mean())
        # baselines on the unknown points
        zero = apply_similarity(sim, neutral)
        base_neutral.append(np.linalg.norm(zero[U] - pts[U], axis=1).mean())
        g = np.zeros_like(neutral)
        g[level0.points] = global_pca_fit(T, dv, subject.bases[level0.name], level0.points)
        gp = apply_similarity(sim, neutral + g)
        base_global.append(np.linalg.norm(gp[U] - pts[U], axis=1).mean())
        pp = None
        if subject.prior is not None:      # the shape prior's estimate (beyond the paper)
            pp = infer_points(T, pts[T], lay, subject.bases, neutral, max_iter=iterations, tol=tolerance,
                              inference="prior", prior=subject.prior, noise=prior_noise)[0]
            prior_u.append(np.linalg.norm(pp[U] - pts[U], axis=1).mean())
        if synthesis and img is not None:
            face = face_mask(lay, pts, subject.size)
            psnr_known.append(masked_psnr(syn.synthesize(chosen).image, img, face))
            psnr_all.append(masked_psnr(syn.synthesize(pts).image, img, face))
            psnr_weights.append(masked_psnr(syn.synthesize(pts, weights_from=chosen).image, img, face))
            wo_known.append(masked_psnr(syn.synthesize(chosen, method="warp_only").image, img, face))
            wo_all.append(masked_psnr(syn.synthesize(pts, method="warp_only").image, img, face))
            if pp is not None:
                prior_psnr.append(masked_psnr(syn.synthesize(pp).image, img, face))
        if progress is not None:
            progress.update(1)
    n = len(frames)
    out = {
        "known": int(len(T)),
        "total": int(lay.n),
        "iterations": int(iterations),
        "error_known_px": (err_k / n).tolist(),
        "error_unknown_px": (err_u / n).tolist(),
        "baselines": {"neutral": float(np.mean(base_neutral)), "global_pca": float(np.mean(base_global))},
        "synthesis_psnr_known_only": float(np.mean(psnr_known)) if psnr_known else None,
        "synthesis_psnr_all_points": float(np.mean(psnr_all)) if psnr_all else None,
        "synthesis_psnr_weights_from_known_only": float(np.mean(psnr_weights)) if psnr_weights else None,
        "warp_only_psnr_known_only": float(np.mean(wo_known)) if wo_known else None,
        "warp_only_psnr_all_points": float(np.mean(wo_all)) if wo_all else None,
        "frames": n,
        "tolerance": float(tolerance),
        "converged_iterations": {"mean": float(np.mean(stops)), "max": int(np.max(stops))},
        "error_unknown_px_at_stop": float(np.mean(final_u)),
        "start_set": res.start,
        "prior": None if not prior_u else {
            "components": int(subject.prior.basis.shape[1]),
            "expressions": None if subject.prior.samples is None else int(len(subject.prior.samples)),
            "neighbours": prior_neighbours(subject.prior),
            "noise_px2": float(prior_noise),
            "error_unknown_px": float(np.mean(prior_u)),
            "synthesis_psnr_known_only": float(np.mean(prior_psnr)) if prior_psnr else None,
        },
    }
    return out


def read_frames(folder, layout, size, with_images):
    from ..io.subject import find_examples

    frames = []
    for name, pts_path, img_path in find_examples(folder, images=False):
        pts, _ = read_points(pts_path)
        check_points(pts[:, :2], pts_path, layout.n, image_size=size)
        img = read_image(img_path) if (with_images and img_path is not None) else None
        frames.append((name, pts[:, :2], img))
    if not frames:
        raise InputError(f"{folder}: no held-out points files")
    return frames


def main(args):
    from tqdm import tqdm

    from ..io.layouts import subset_indices
    from ..io.report import _clean, write_json, write_plot
    from ..io.subject import read_subject

    if args.iterations < 2:
        args._parser.error("--iterations must be at least 2")
    if not args.tolerance >= 0:
        args._parser.error("--tolerance must be >= 0")
    subject = read_subject(args.subject, load_textures=not args.no_synthesis)
    if not subject.bases:
        raise InputError(f"{args.subject}: the subject has no PCA bases; build it with --training")
    known = subset_indices(subject.layout, args.known)
    frames = read_frames(args.heldout, subject.layout, subject.size, not args.no_synthesis)
    with tqdm(total=len(frames), desc="propagation", unit="frame", file=sys.stderr, disable=None) as bar:
        out = evaluate_propagation(subject, frames, known, args.iterations, args.tolerance,
                                   synthesis=not args.no_synthesis, progress=bar, prior_noise=args.prior_noise)
    if args.report:
        folder = Path(args.report)
        write_json(folder / "propagation.json", out)
        write_plot(folder / "propagation.png",
                   {"known points": out["error_known_px"], "unknown points": out["error_unknown_px"]},
                   {"neutral (unknown)": out["baselines"]["neutral"],
                    "global PCA (unknown)": out["baselines"]["global_pca"]},
                   title=f"motion propagation from {out['known']} of {out['total']} points "
                         f"({out['frames']} held-out expressions)",
                   xlabel="iteration", ylabel="mean error (px)")
    if args.json:
        print(json.dumps(_clean(out)))
    else:
        b = out["baselines"]
        print(f"{out['known']} known of {out['total']}: unknown-point error {out['error_unknown_px'][0]:.2f} px "
              f"(iteration 1) -> {out['error_unknown_px'][-1]:.2f} px (iteration {out['iterations']}); "
              f"at the stop criterion {out['error_unknown_px_at_stop']:.2f} px after "
              f"{out['converged_iterations']['mean']:.1f} iterations on average; baselines neutral "
              f"{b['neutral']:.2f} px, global PCA {b['global_pca']:.2f} px")
        if out["synthesis_psnr_all_points"] is not None:
            print(f"synthesis PSNR from the inferred points {out['synthesis_psnr_known_only']:.2f} dB, "
                  f"from all points {out['synthesis_psnr_all_points']:.2f} dB; weights from the inferred points "
                  f"placed at the true ones {out['synthesis_psnr_weights_from_known_only']:.2f} dB")
        pr = out["prior"]
        if pr is not None:
            local = (f", local: kernel width the {pr['neighbours']}th nearest of {pr['expressions']} training "
                     "expressions"
                     if pr["neighbours"] is not None else "")
            print(f"shape prior ({pr['components']} components{local}, noise {pr['noise_px2']:g} px^2, not the "
                  f"paper's): unknown-point error "
                  f"{pr['error_unknown_px']:.2f} px"
                  + (f", synthesis PSNR {pr['synthesis_psnr_known_only']:.2f} dB"
                     if pr["synthesis_psnr_known_only"] is not None else ""))
    return 0

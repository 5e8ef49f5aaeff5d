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

from ..pipeline.settings import DEFAULTS
from ._common import add_prior_noise_argument, setting_type, settings_from_args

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
    parser.add_argument("--iterations", type=setting_type("iterations"), default=DEFAULTS.iterations, metavar="N",
                        help="iterations recorded (and the stop criterion's limit; default %(default)s)")
    parser.add_argument("--tolerance", type=setting_type("tolerance"), default=DEFAULTS.tolerance, metavar="T",
                        help="stop criterion on the known points' mean progress, px (default %(default)s)")
    add_prior_noise_argument(parser, "the shape prior's known-point error variance, px^2 (default %(default)s, a "
                                     "tracker's; held-out points are exact, for which cross-validation on the "
                                     "training points gives 0.03: tools/measure_prior.py)")
    parser.add_argument("--no-synthesis", action="store_true", help="skip the Fig. 13 synthesis comparison")
    parser.add_argument("--report", metavar="DIR", default=None, help="write propagation.json and propagation.png")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")


def main(args):
    from tqdm import tqdm

    from ..errors import InputError
    from ..io.layouts import subset_indices
    from ..io.report import json_ready
    from ..io.checks import open_subject
    from ..pipeline.evaluate import evaluate_propagation, read_propagation_frames, write_propagation_report

    if args.iterations < 2:
        args._parser.error("--iterations must be at least 2")
    settings = settings_from_args(args)
    subject = open_subject(args.subject, load_textures=not args.no_synthesis)
    if not subject.bases:
        raise InputError(f"{args.subject}: the subject has no PCA bases; build it with --training")
    known = subset_indices(subject.layout, args.known)
    frames = read_propagation_frames(args.heldout, subject.layout, subject.size, not args.no_synthesis)
    with tqdm(total=len(frames), desc="propagation", unit="frame", file=sys.stderr, disable=None) as bar:
        out = evaluate_propagation(subject, frames, known, settings, synthesis=not args.no_synthesis, progress=bar)
    if args.report:
        write_propagation_report(args.report, out)
    if args.json:
        print(json.dumps(json_ready(out)))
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

"""Synthesis and motion propagation against held-out ground truth (paper Figs. 10-13).

- :func:`evaluate_synthesis` (``usdexpr eval``): every held-out photo
  synthesized at its own points with the paper's method (usdexpr), with
  traditional expression mapping (warp_only: the neutral photo warped to the
  points) and with one convex combination over all points (global:
  Pighin-style, no subregions; the same convex-weight solver and locality),
  all warped to the same geometry, compared with the real image inside the
  face and per region (:func:`usdexpr.core.evaluation.evaluate` says how);
  :func:`write_synthesis_report` writes eval.json, eval.txt and
  contact_sheet.png.
- :func:`evaluate_propagation` (``usdexpr eval-propagation``): only a known
  subset of each held-out expression's points is given to the hierarchical
  PCA propagation; the error of the known and the unknown points per
  iteration (Fig. 12), baselines, and the face PSNR of synthesis from the
  inferred points (Fig. 13); :func:`write_propagation_report` writes
  propagation.json and propagation.png.

Both take a :class:`~usdexpr.pipeline.settings.SynthesisSettings`.
"""

from pathlib import Path

import numpy as np

from ..core.evaluation import evaluate, face_mask, masked_psnr
from ..core.propagation import MotionPropagation, global_pca_fit, prior_neighbours, similarity_to_neutral
from ..core.similarity import apply_similarity, invert_similarity
from ..core.synthesis import METHODS
from ..errors import InputError
from ..io.atomic import write_text
from ..io.examples import find_examples
from ..io.images import read_image
from ..io.points import check_points, read_points
from ..io.report import format_table, write_contact_sheet, write_json, write_plot
from .complete import Completer
from .settings import DEFAULTS

__all__ = ["evaluate_synthesis", "synthesis_table", "write_synthesis_report",
           "read_propagation_frames", "evaluate_propagation", "write_propagation_report"]


# ------------------------------------------------------------------ synthesis (eval)

def evaluate_synthesis(subject, frames, settings=DEFAULTS, sheet_frames=0, progress=None):
    """The three synthesis methods measured on held-out frames.

    Parameters
    ----------
    subject : usdexpr.core.model.Subject
    frames : list of (name, image (H, W, 3) float32, points (n, 2) float64)
        As :func:`usdexpr.io.examples.read_heldout` reads them.
    settings : SynthesisSettings
        ``teeth_from``, ``locality`` and ``interpolation`` are used.
    sheet_frames : int
        How many frames to keep images of for a contact sheet.
    progress : object with ``update(n)`` or None

    Returns
    -------
    summary : dict
        The ``usdexpr eval --json`` object.
    sheet : list of (name, images, crop box)
        For :func:`write_synthesis_report`.
    """
    return evaluate(settings.synthesizer(subject), frames, sheet_frames, progress=progress)


def synthesis_table(summary):
    """The plain-text report of :func:`evaluate_synthesis`'s summary (eval.txt, ``usdexpr eval``'s output)."""
    lines = [f"{summary['frames']} frames, {summary['seconds_per_frame'] * 1000:.0f} ms per usdexpr frame\n"]
    rows = [[m, v["psnr"], v["ssim"]] for m, v in summary["methods"].items()]
    lines.append(format_table(["method", "psnr_dB", "ssim"], rows))
    names = list(summary["methods"]["usdexpr"]["regions"])
    rows = [[n] + [summary["methods"][m]["regions"][n]["psnr"] for m in METHODS] for n in names]
    lines.append("\nper-region PSNR (dB)\n" + format_table(["region"] + list(METHODS), rows))
    mis = summary["misalignment"]
    lines.append(f"\nmisalignment: align-and-unwarp PSNR {mis['roundtrip_psnr']:.2f} dB; it accounts for "
                 f"{100 * mis['explained_fraction_of_usdexpr_mse']:.0f}% of usdexpr's mean squared error\n")
    return "".join(lines)


def write_synthesis_report(folder, summary, sheet):
    """Write FOLDER/eval.json, eval.txt and (when ``sheet`` has frames) contact_sheet.png.

    The contact sheet shows ground truth | usdexpr | warp_only | global | error x4,
    every frame cropped to the union of the frames' face boxes.
    """
    folder = Path(folder)
    write_json(folder / "eval.json", summary)
    write_text(folder / "eval.txt", synthesis_table(summary))
    if sheet:
        r0 = min(b[0] for _, _, b in sheet)
        r1 = max(b[1] for _, _, b in sheet)
        c0 = min(b[2] for _, _, b in sheet)
        c1 = max(b[3] for _, _, b in sheet)
        rows = [[im[r0:r1, c0:c1] for im in ims] for _, ims, _ in sheet]
        scale = min(1.0, 260.0 / max(1, c1 - c0))
        write_contact_sheet(folder / "contact_sheet.png", rows,
                            ["ground truth", "usdexpr", "warp_only", "global", "|usdexpr - gt| x4"],
                            [n for n, _, _ in sheet], scale=scale)


# ------------------------------------------------------------------ propagation (eval-propagation)

def read_propagation_frames(folder, layout, size, with_images):
    """The held-out points of a folder (NAME.json ...) and, when ``with_images``, their photos.

    Parameters
    ----------
    folder : str or Path
    layout : Layout
    size : (int, int)
        (width, height) the points must lie in.
    with_images : bool
        Read NAME.png (or another image) beside each points file where there is one.

    Returns
    -------
    list of (name, points (n, 2) float64, image (H, W, 3) float32 or None)
    """
    frames = []
    for name, pts_path, img_path in find_examples(folder, images=False):
        pts, _ = read_points(pts_path)
        check_points(pts[:, :2], pts_path, layout.n, image_size=size)
        img = read_image(img_path) if (with_images and img_path is not None) else None
        frames.append((name, pts[:, :2], img))
    if not frames:
        raise InputError(f"{folder}: no held-out points files")
    return frames


def evaluate_propagation(subject, frames, known, settings=DEFAULTS, synthesis=True, progress=None):
    """Motion propagation from the ``known`` points of every frame, measured per iteration.

    Every frame runs ``settings.iterations`` iterations (no early stop, so each
    contributes to every point of the curve); the stop criterion
    (``settings.tolerance``) decides where its answer is taken. Baselines on
    the unknown points: the neutral shape and one global PCA fit (the
    hierarchy-0 set's basis) on the known points, after the same similarity
    removal. With a shape prior in the subject, its estimate
    (``settings.prior_noise``) is measured too (beyond the paper).

    Parameters
    ----------
    subject : usdexpr.core.model.Subject
        With PCA bases (and textures for ``synthesis``).
    frames : list of (name, points (n, 2) float64, image or None)
        As :func:`read_propagation_frames` reads them.
    known : (k,) int
        The known layout indices.
    settings : SynthesisSettings
        ``iterations``, ``tolerance``, ``prior_noise``; the synthesizer's settings.
    synthesis : bool
        Measure the face PSNR of synthesis from the inferred points (Fig. 13)
        on the frames that have an image.
    progress : object with ``update(n)`` or None

    Returns
    -------
    dict
        The ``usdexpr eval-propagation --json`` object.
    """
    iterations, tolerance, prior_noise = settings.iterations, settings.tolerance, settings.prior_noise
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
    syn = settings.synthesizer(subject) if synthesis else None
    prior = Completer(subject, settings.replace(inference="prior")) if subject.prior is not None else None
    for name, pts, img in frames:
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
        if prior is not None:      # the shape prior's estimate (beyond the paper)
            pp = prior.points(T, pts[T], source=name)[0]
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


def write_propagation_report(folder, out):
    """Write FOLDER/propagation.json and propagation.png (the Fig. 12 curves and the baselines)."""
    folder = Path(folder)
    write_json(folder / "propagation.json", out)
    write_plot(folder / "propagation.png",
               {"known points": out["error_known_px"], "unknown points": out["error_unknown_px"]},
               {"neutral (unknown)": out["baselines"]["neutral"],
                "global PCA (unknown)": out["baselines"]["global_pca"]},
               title=f"motion propagation from {out['known']} of {out['total']} points "
                     f"({out['frames']} held-out expressions)",
               xlabel="iteration", ylabel="mean error (px)")

"""Synthesis against ground truth: usdexpr vs warp_only vs global (paper Figs. 10, 11).

:func:`evaluate` runs the three methods of :mod:`usdexpr.core.synthesis` on
loaded ground-truth frames and measures them inside the face (the convex hull
of the layout's outline at the frame's points) and per region (the subject's
mask carried to the frame's geometry). PSNR in dB over the masked pixels
(capped at :data:`PSNR_CAP` for identical images), SSIM as the mean of the
Gaussian-window SSIM map over them. Face PSNR and SSIM are means over frames;
a region's PSNR pools its squared error over all frames (a region can be a
sliver, or unchanged, in a frame), its SSIM is the mean over the frames where
it is visible. The misalignment blur of the method itself is measured by
aligning each ground-truth image to the standard shape and warping it back
(the two resamplings every synthesized image goes through; the teeth through
their layer's anchor maps). :mod:`usdexpr.pipeline.evaluate` runs it on a
held-out folder (``usdexpr eval``).
"""

import copy
import time

import numpy as np

from ..errors import InputError
from .imagestats import ssim as ssim_map
from .layers import PIECES, layer_texture
from .synthesis import METHODS
from .warp import Warp, raster_triangles

__all__ = ["PSNR_CAP", "evaluate", "leave_one_out", "compare_settings", "mean_face_psnr", "masked_psnr", "face_mask",
           "crop_box"]

#: PSNR reported for identical images (dB).
PSNR_CAP = 100.0


# ------------------------------------------------------------------ metrics

def _psnr_of_mse(mse):
    """PSNR (dB, peak 1) of a mean squared error, capped at :data:`PSNR_CAP` for (near-)exact images."""
    return PSNR_CAP if mse <= 10 ** (-PSNR_CAP / 10) else float(10 * np.log10(1.0 / mse))


def masked_psnr(a, b, mask):
    """PSNR (dB, peak 1) of ``a`` vs ``b`` over ``mask`` pixels; NaN for an empty mask."""
    m = np.asarray(mask, bool)
    if not m.any():
        return float("nan")
    mse = float(np.mean((a[m].astype(np.float64) - b[m].astype(np.float64)) ** 2))
    return _psnr_of_mse(mse)


def _pooled_psnr(sse, count):
    """PSNR of the squared error pooled over frames (robust to frames where a region is tiny or exact)."""
    n = float(np.sum(count))
    if n == 0:
        return float("nan")
    mse = float(np.sum(sse)) / n
    return _psnr_of_mse(mse)


def crop_box(mask, pad=8):
    """(r0, r1, c0, c1) bounding box of ``mask`` grown by ``pad`` (clipped)."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return 0, mask.shape[0], 0, mask.shape[1]
    return (max(0, rows[0] - pad), min(mask.shape[0], rows[-1] + pad + 1),
            max(0, cols[0] - pad), min(mask.shape[1], cols[-1] + pad + 1))


def ssim_on(a, b, box):
    """The SSIM map of ``a`` vs ``b`` on a crop box, ``(h, w) float64``."""
    r0, r1, c0, c1 = box
    return ssim_map(a[r0:r1, c0:c1], b[r0:r1, c0:c1], return_map=True)[1]


def masked_mean(smap, mask, box):
    r0, r1, c0, c1 = box
    m = mask[r0:r1, c0:c1]
    return float(smap[m].mean()) if m.any() else float("nan")


def face_mask(layout, points, size):
    """Pixels inside the convex hull of the layout's outline at ``points``, ``(H, W) bool``."""
    from scipy.spatial import ConvexHull

    ring = np.asarray(points, dtype=np.float64)[np.asarray(layout.outline)]
    hull = ring[ConvexHull(ring).vertices]
    fan = np.array([[0, i, i + 1] for i in range(1, len(hull) - 1)])
    tri, _ = raster_triangles(hull, fan, size)
    return tri >= 0


# ------------------------------------------------------------------ evaluation

def evaluate(syn, frames, sheet_frames=0, progress=None):
    """Run the three methods on every frame and measure them.

    Parameters
    ----------
    syn : Synthesizer
        The subject's synthesizer; its ``teeth_from``, ``locality`` and
        ``interpolation`` are the settings measured (and recorded).
    frames : list of (name, image (H, W, 3) float32, points (n, 2) float64)
    sheet_frames : int
        How many frames to keep images of for a contact sheet.
    progress : object with ``update(n)`` or None
        Advanced by one per frame.

    Returns
    -------
    summary : dict
        The ``usdexpr eval --json`` object.
    sheet : list of (name, [gt, usdexpr, warp_only, global, error], crop box (r0, r1, c0, c1))
    """
    subject = syn.subject
    lay = subject.layout
    names = [r.name for r in lay.regions]
    per = {m: [] for m in METHODS}
    regions = {m: {n: {"sse": [], "count": [], "ssim": []} for n in names} for m in METHODS}
    roundtrip, times = [], {m: [] for m in METHODS}
    keep = set(np.linspace(0, len(frames) - 1, min(sheet_frames, len(frames))).round().astype(int).tolist()) \
        if sheet_frames > 0 else set()
    sheet = []
    to_std = Warp(syn.std_m, syn.triangles, subject.size)
    for f, (name, gt, pts) in enumerate(frames):
        face = face_mask(lay, pts, subject.size)
        box = crop_box(face, pad=8)
        images = {}
        for m in METHODS:
            t0 = time.perf_counter()
            res = syn.synthesize(pts, method=m)
            times[m].append(time.perf_counter() - t0)
            images[m] = res.image
        labels = syn.labels(pts)
        for m in METHODS:
            img = images[m]
            smap = ssim_on(img, gt, box)
            entry = {"name": name, "psnr": masked_psnr(img, gt, face), "ssim": masked_mean(smap, face, box),
                     "seconds": times[m][-1], "regions": {}}
            for k, n in enumerate(names):
                rm = face & (labels == k + 1)
                if rm.any():
                    d = img[rm].astype(np.float64) - gt[rm].astype(np.float64)
                    regions[m][n]["sse"].append(float((d ** 2).sum()))
                    regions[m][n]["count"].append(d.size)
                    regions[m][n]["ssim"].append(masked_mean(smap, rm, box))
                    entry["regions"][n] = {"psnr": masked_psnr(img, gt, rm), "ssim": regions[m][n]["ssim"][-1],
                                           "pixels": int(rm.sum())}
            per[m].append(entry)
        # misalignment: the ground truth aligned to the standard shape and warped back
        aligned = to_std.apply(gt, lay.with_margin(pts), cubic=True)[0].reshape(-1, 3)   # as build aligns
        base = syn.base.copy()
        base[to_std.flat] = aligned[to_std.flat]
        layer = None
        if syn.layers:
            layer = layer_texture(lay, subject.standard, gt, pts, subject.size)[..., :3].reshape(PIECES, -1, 3)
        back = syn.warp_to(base, pts, layer_image=layer)[0]
        roundtrip.append(masked_psnr(back, gt, face))
        if f in keep:
            err = np.clip(4.0 * np.abs(images["usdexpr"] - gt), 0, 1) * face[..., None]
            sheet.append((name, [gt, images["usdexpr"], images["warp_only"], images["global"], err], box))
        if progress is not None:
            progress.update(1)

    def mean(v):
        v = [x for x in v if np.isfinite(x)]
        return float(np.mean(v)) if v else float("nan")

    methods = {}
    for m in METHODS:
        methods[m] = {
            "psnr": mean([p["psnr"] for p in per[m]]),
            "ssim": mean([p["ssim"] for p in per[m]]),
            "regions": {n: {"psnr": _pooled_psnr(regions[m][n]["sse"], regions[m][n]["count"]),
                            "ssim": mean(regions[m][n]["ssim"]), "frames": len(regions[m][n]["count"])}
                        for n in names},
            "seconds_per_frame": float(np.mean(times[m])),
            "per_frame": per[m],
        }
    mse_rt = np.mean([10 ** (-p / 10) for p in roundtrip])
    mse_u = np.mean([10 ** (-p["psnr"] / 10) for p in per["usdexpr"]])
    summary = {
        "frames": len(frames),
        "methods": methods,
        "seconds_per_frame": float(np.mean(times["usdexpr"])),
        "teeth_from": syn.teeth_from,
        "locality": syn.locality,
        "interpolation": syn.interpolation,
        "misalignment": {
            "roundtrip_psnr": mean(roundtrip),
            "usdexpr_psnr": methods["usdexpr"]["psnr"],
            "explained_fraction_of_usdexpr_mse": float(mse_rt / mse_u) if mse_u > 0 else float("nan"),
            "note": "ground truth aligned to the standard shape and warped back (a cubic resampling as the "
                    f"build aligns the examples, then the {syn.interpolation} one of every synthesized image); "
                    "the fraction is mean MSE(roundtrip) / mean MSE(usdexpr)",
        },
    }
    return summary, sheet


def leave_one_out(subject, photos, synthesizers, methods=("usdexpr", "global"), progress=None):
    """Face PSNR of every face example but the neutral, synthesized at its own points from the others.

    The examples are the only images a real subject has, so this is how a
    synthesis setting (a locality, a region alignment) is chosen without
    held-out ground truth (``tools/measure_locality.py``,
    ``tools/measure_alignment.py``).

    Parameters
    ----------
    subject : Subject
    photos : dict of str to (H, W, 3) float32
        Each face example's photo by name (the folder the subject was built from).
    synthesizers : dict of key to callable
        ``make(subject) -> Synthesizer`` per setting; called with the subject
        less one example (its aligned texture and layers removed with it).
    methods : sequence of str
    progress : callable or None
        Called with ``(fold, folds, name)`` after each example.

    Returns
    -------
    dict of str to dict of key to list of float
        ``[method][key]``: face PSNR per example, in the subject's order.
    """
    lay = subject.layout
    folds = [e for e in subject.examples if e.role == "face" and e.name != subject.neutral]
    missing = [e.name for e in folds if e.name not in photos]
    if missing:
        raise InputError(f"no photo of the subject's example {missing[0]!r}; give the folder the subject was built "
                         "from")
    out = {m: {key: [] for key in synthesizers} for m in methods}
    for k, e in enumerate(folds):
        rest = copy.copy(subject)
        rest.examples = [x for x in subject.examples if x.name != e.name]
        pts = np.asarray(e.points, dtype=np.float64)
        face = face_mask(lay, pts, subject.size)
        for key, make in synthesizers.items():
            syn = make(rest)
            for m in methods:
                out[m][key].append(masked_psnr(syn.synthesize(pts, method=m).image, photos[e.name], face))
        if progress is not None:
            progress(k + 1, len(folds), e.name)
    return out


def mean_face_psnr(syn, frames, method="usdexpr"):
    """Mean face PSNR of a synthesizer's ``method`` over ground-truth ``frames`` (name, image, points)."""
    lay, size = syn.layout, syn.subject.size
    return float(np.mean([masked_psnr(syn.synthesize(p, method=method).image, img, face_mask(lay, p, size))
                          for _, img, p in frames]))


def compare_settings(subject, photos, synthesizers, heldout=None, progress=None):
    """Leave-one-out face PSNR of each synthesis setting, the best one, and on request the held-out PSNR.

    The report of ``tools/measure_locality.py`` and ``tools/measure_alignment.py``.

    Parameters
    ----------
    subject, photos, synthesizers, progress
        As :func:`leave_one_out`'s; the setting keys are reported as ``str(key)``.
    heldout : list of (name, image, points) or None
        Held-out frames to report each setting on, not to choose by.

    Returns
    -------
    dict
        ``folds``, ``leave_one_out`` (``[method][str(key)]``: mean face PSNR, usdexpr and
        global), ``best`` (the key of the highest usdexpr mean) and with ``heldout``
        ``heldout`` (``[str(key)][method]``).
    """
    loo = leave_one_out(subject, photos, synthesizers, progress=progress)
    keys = list(synthesizers)
    out = {"folds": len(loo["usdexpr"][keys[0]]),
           "leave_one_out": {m: {str(key): float(np.mean(v)) for key, v in loo[m].items()} for m in loo}}
    out["best"] = max(keys, key=lambda key: np.mean(loo["usdexpr"][key]))
    if heldout is not None:
        out["heldout"] = {}
        for key, make in synthesizers.items():
            syn = make(subject)
            out["heldout"][str(key)] = {m: mean_face_psnr(syn, heldout, m) for m in ("usdexpr", "global")}
    return out

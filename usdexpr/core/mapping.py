"""Expression mapping from a performer to a subject (paper sec. 11, 12, 14.1).

Per frame of a performer's track:

1. motion compensation (sec. 12): the least-squares 2D similarity ``T``
   taking the performer's neutral onto the frame (eq. 8-9), estimated on the
   tracked points that move least with expression (``layout.stable``), is
   undone: ``T^{-1}(frame)``;
2. expression mapping (sec. 11): the compensated displacement from the
   performer's neutral, ``T^{-1}(frame) - neutral``, is carried into the
   subject's face by the linear part ``s R`` of a similarity between the two
   neutrals and added to the subject's neutral points.

Normalisation of face size: ``s`` is the ratio of the RMS radii (about their
centroid) of the tracked stable points of the subject's neutral and of the
performer's neutral; ``R`` is the rotation of the least-squares similarity
from the performer's neutral to the subject's on the same points (so a
performer whose neutral frame is tilted moves the subject along its own
axes). Stable points are used because they do not depend on the expression;
when fewer than :data:`MIN_STABLE` of them are tracked, every tracked point
is used instead.

Optional Gaussian smoothing of each trajectory over time (sec. 14.1: tracks
are noisy) happens before compensation, as in the paper.

Pure numpy/scipy: no files, no printing.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import GeometryError, InputError
from .similarity import apply_similarity, invert_similarity, similarity

#: Fewest tracked stable points used for the similarity (3 over-determine its 4 unknowns).
MIN_STABLE = 3

__all__ = ["MIN_STABLE", "MappingResult", "stable_rows", "smooth_tracks", "head_similarities",
           "compensate", "face_transform", "map_expression", "auto_neutral_frame", "rms_radius", "relax_folds", "unfold"]


@dataclass
class MappingResult:
    """Mapped geometry of a sequence.

    Attributes
    ----------
    points : (F, k, 2) float64
        Subject-image positions of the tracked points, per frame.
    displacements : (F, k, 2) float64
        ``points - subject_neutral[indices]``.
    similarity : (F, 4) float64
        Per-frame head similarity (a, b, tx, ty) taking the performer's
        neutral onto the (smoothed) frame: the performer's 2D head motion.
    compensated : (F, k, 2) float64
        ``T^{-1}(frame)``: the frames with head motion removed, performer space.
    scale : float
        Face size ratio subject / performer.
    rotation : float
        Angle (radians) of the performer-to-subject rotation.
    rows : (s,) int64
        Rows of the track used for the similarity.
    """

    points: np.ndarray
    displacements: np.ndarray
    similarity: np.ndarray
    compensated: np.ndarray
    scale: float
    rotation: float
    rows: np.ndarray


def stable_rows(indices, stable):
    """Rows of a track whose layout index is a stable point; all rows when too few.

    Parameters
    ----------
    indices : (k,) int64
        Layout index of each tracked row.
    stable : (s,) int64
        The layout's stable points.

    Returns
    -------
    (r,) int64
    """
    indices = np.asarray(indices, dtype=np.int64)
    rows = np.flatnonzero(np.isin(indices, np.asarray(stable, dtype=np.int64)))
    if len(rows) < MIN_STABLE:
        rows = np.arange(len(indices), dtype=np.int64)
    return rows


def rms_radius(points):
    """RMS distance of ``points`` (m, 2) from their centroid (float)."""
    p = np.asarray(points, dtype=np.float64)
    return float(np.sqrt(((p - p.mean(axis=0)) ** 2).sum(axis=1).mean()))


def smooth_tracks(frames, sigma):
    """Gaussian smoothing of every trajectory over time (sec. 14.1).

    Parameters
    ----------
    frames : (F, k, d) float64
        Finite points.
    sigma : float
        Standard deviation in frames; 0 returns a copy.

    Returns
    -------
    (F, k, d) float64
        Edges use the nearest frame (``mode="nearest"``), so a constant track
        is unchanged and the result does not depend on how a shot is chunked.
    """
    frames = np.asarray(frames, dtype=np.float64)
    if sigma < 0:
        raise InputError(f"smoothing sigma must be >= 0 frames, got {sigma}")
    if sigma == 0:
        return frames.copy()
    from scipy.ndimage import gaussian_filter1d   # here: scipy.ndimage is slow to import, most commands never smooth

    return gaussian_filter1d(frames, float(sigma), axis=0, mode="nearest")


def head_similarities(frames, neutral, rows):
    """Per-frame similarity (eq. 9) taking ``neutral[rows]`` onto ``frames[:, rows]``.

    Parameters
    ----------
    frames : (F, k, 2) float64
    neutral : (k, 2) float64
    rows : (r,) int64

    Returns
    -------
    (F, 4) float64
        (a, b, tx, ty) per frame.
    """
    frames = np.asarray(frames, dtype=np.float64)
    return np.array([similarity(neutral[rows], f[rows]) for f in frames[..., :2]], dtype=np.float64).reshape(-1, 4)


def compensate(frames, sims):
    """Undo each frame's head similarity: ``T_f^{-1}(frames[f])`` (sec. 12).

    Parameters
    ----------
    frames : (F, k, 2) float64
    sims : (F, 4) float64

    Returns
    -------
    (F, k, 2) float64
    """
    frames = np.asarray(frames, dtype=np.float64)
    out = np.empty(frames.shape[:2] + (2,))
    for f in range(frames.shape[0]):
        out[f] = apply_similarity(invert_similarity(sims[f]), frames[f, :, :2])
    return out


def face_transform(performer_neutral, subject_points, rows):
    """The 2x2 linear map ``s R`` carrying performer displacements into the subject.

    Parameters
    ----------
    performer_neutral : (k, 2) float64
    subject_points : (k, 2) float64
        The subject's neutral at the tracked indices.
    rows : (r,) int64
        Rows used (the tracked stable points).

    Returns
    -------
    M : (2, 2) float64
    scale : float
        RMS radius ratio subject / performer.
    angle : float
        Rotation in radians.
    """
    rp = rms_radius(performer_neutral[rows])
    rs = rms_radius(subject_points[rows])
    if not (rp > 0 and rs > 0):
        raise GeometryError("expression mapping: the stable points of a neutral coincide; cannot measure face size")
    a, b, _, _ = similarity(performer_neutral[rows], subject_points[rows])
    angle = float(np.arctan2(b, a))
    scale = rs / rp
    c, s = np.cos(angle), np.sin(angle)
    return scale * np.array([[c, -s], [s, c]]), scale, angle


def map_expression(frames, indices, performer_neutral, subject_neutral, stable, smooth_sigma=0.0):
    """Map a performer's tracked sequence onto a subject (sec. 11, 12, 14.1).

    Parameters
    ----------
    frames : (F, k, 2|3) float64
        Finite tracked points (only x, y are used).
    indices : (k,) int64
        Layout index of each row.
    performer_neutral : (k, 2|3) float64
        The performer's neutral, same rows.
    subject_neutral : (n, 2) float64
        The subject's neutral points (its neutral example).
    stable : (s,) int64
        The layout's stable points.
    smooth_sigma : float
        Gaussian smoothing of trajectories, in frames (0 = none).

    Returns
    -------
    MappingResult
    """
    frames = np.asarray(frames, dtype=np.float64)[..., :2]
    neutral = np.asarray(performer_neutral, dtype=np.float64)[:, :2]
    indices = np.asarray(indices, dtype=np.int64)
    if frames.ndim != 3 or frames.shape[1:] != neutral.shape:
        raise InputError(f"expression mapping: frames {frames.shape} and neutral {neutral.shape} do not match")
    if not np.isfinite(frames).all() or not np.isfinite(neutral).all():
        raise InputError("expression mapping needs finite points; fill lost frames first")
    subj = np.asarray(subject_neutral, dtype=np.float64)[indices]
    rows = stable_rows(indices, stable)
    smoothed = smooth_tracks(frames, smooth_sigma)
    sims = head_similarities(smoothed, neutral, rows)
    comp = compensate(smoothed, sims)
    M, scale, angle = face_transform(neutral, subj, rows)
    disp = (comp - neutral) @ M.T
    return MappingResult(points=subj + disp, displacements=disp, similarity=sims, compensated=comp,
                         scale=scale, rotation=angle, rows=rows)


def auto_neutral_frame(frames, rows, iterations=3, candidates=None):
    """The frame most like the sequence's typical shape: the automatic neutral.

    Every frame is aligned by a similarity (on ``rows``) to a reference; the
    reference becomes the per-coordinate median of the aligned frames; this
    repeats ``iterations`` times (a generalised Procrustes with a median).
    The chosen frame is the one whose aligned shape, over all tracked points,
    has the smallest RMS distance to that median shape. A performance spends
    most of its time near rest, so the median shape is close to the neutral
    and the chosen frame is a real frame close to it; ties go to the earliest.

    Parameters
    ----------
    frames : (F, k, 2|3) float64
        Finite points.
    rows : (r,) int64
        Rows used for the alignment (tracked stable points).
    candidates : (c,) bool or None
        Frames that may be chosen (e.g. those the tracker did not lose);
        all when None or none is True.

    Returns
    -------
    int
        Index into ``frames`` (0-based).
    """
    frames = np.asarray(frames, dtype=np.float64)[..., :2]
    ref = frames[0]
    for _ in range(iterations):
        aligned = np.array([apply_similarity(similarity(f[rows], ref[rows]), f) for f in frames])
        ref = np.median(aligned, axis=0)
    aligned = np.array([apply_similarity(similarity(f[rows], ref[rows]), f) for f in frames])
    err = np.sqrt(((aligned - ref) ** 2).sum(axis=2).mean(axis=1))
    if candidates is not None and np.any(candidates):
        err = np.where(np.asarray(candidates, dtype=bool), err, np.inf)
    return int(np.argmin(err))


def relax_folds(points, base, layout, reference, rounds=30):
    """Relax the displacement of folded triangles' vertices until no triangle folds (or ``rounds`` run out).

    While a triangle outside ``layout.collapsible`` is folded relative to
    ``reference``, the displacement (from ``base``) of each vertex of a folded
    triangle is replaced by the mean of its own and its triangle neighbours'
    displacements (one Laplacian step; a contour point's fold relaxes the four
    layout points it is made of). Points of no folded triangle never move.

    Parameters
    ----------
    points : (n, 2) float64
    base : (n, 2) float64
        The fold-free geometry displacements are measured from.
    layout : Layout
    reference : (n + q + c, 2) float64
        Orientation reference (a fold-free shape with its margin and contour points).
    rounds : int
        Laplacian steps at most.

    Returns
    -------
    points : (n, 2) float64
        The relaxed geometry (``points`` itself when nothing folds).
    folded : (f,) int64
        The triangles folded in the input, ascending.
    remaining : (r,) int64
        The triangles still folded after the last step (empty when it succeeded).
    """
    from .warp import folded_triangles

    n = layout.n
    tris = np.asarray(layout.triangles, dtype=np.int64)
    skip = np.asarray(layout.collapsible, dtype=np.int64)

    def folds(p):
        f = folded_triangles(layout.with_margin(p), tris, reference)
        return f[~np.isin(f, skip)]

    first_bad = bad = folds(points)
    if len(bad) == 0:
        return points, first_bad, bad
    neighbours = [set() for _ in range(n)]
    for t in tris:
        for v in t:
            if v < n:
                neighbours[v].update(int(u) for u in t if u < n)
    base = np.asarray(base, dtype=np.float64)
    disp = np.asarray(points, dtype=np.float64) - base
    # the layout points a warp vertex moves with: itself, or a contour point's four (margin points: none)
    first = n + len(layout.margin_outline)
    deps = {first + j: [int(i) for i, w in zip(ix, wt) if w != 0]
            for j, (ix, wt) in enumerate(zip(layout.contour_indices, layout.contour_weights))}
    for _ in range(rounds):
        verts = sorted({u for v in tris[bad].ravel() for u in ([int(v)] if v < n else deps.get(int(v), []))})
        new = disp.copy()
        for v in verts:
            new[v] = disp[sorted(neighbours[v])].mean(axis=0)
        disp = new
        bad = folds(base + disp)
        if len(bad) == 0:
            break
    return base + disp, first_bad, bad


def unfold(points, neutral, layout, reference, max_relax=30):
    """Repair folded triangles of a mapped geometry by relaxing the folded part's displacement.

    Noisy tracks (sec. 14.1) and propagation can push a point across a thin
    triangle (a brow point over a forehead point), which the piecewise-affine
    warp renders as a tear. The folded triangles' vertices are relaxed towards
    their neighbours' displacement from ``neutral`` (:func:`relax_folds`, at
    most ``max_relax`` steps). Should folds remain, every displacement is
    scaled by the largest factor in [0, 1] (bisection) that leaves no fold;
    the neutral itself must be fold-free.

    Parameters
    ----------
    points : (n, 2) float64
    neutral : (n, 2) float64
    layout : Layout
    reference : (n + q, 2) float64
        Orientation reference (the standard shape with its margin points).

    Returns
    -------
    points : (n, 2) float64
        Fold-free geometry (a copy; ``points`` itself when nothing folds).
    folded : int
        Number of folded triangles in the input.
    """
    from .warp import folded_triangles

    relaxed, first, bad = relax_folds(points, neutral, layout, reference, max_relax)
    if len(first) == 0:
        return points, 0
    if len(bad) == 0:
        return relaxed, len(first)
    tris = np.asarray(layout.triangles, dtype=np.int64)
    skip = np.asarray(layout.collapsible, dtype=np.int64)

    def folds(p):
        f = folded_triangles(layout.with_margin(p), tris, reference)
        return f[~np.isin(f, skip)]

    if len(folds(neutral)):
        raise GeometryError("unfold: the subject's neutral geometry itself has folded triangles")
    disp = relaxed - neutral
    lo, hi = 0.0, 1.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if len(folds(neutral + mid * disp)):
            hi = mid
        else:
            lo = mid
    return neutral + lo * disp, len(first)

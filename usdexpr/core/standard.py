"""The standard shape and the alignment of examples to it (paper sec. 5.2).

The standard shape is the neutral geometry with the mouth of the teeth
standard: the teeth example with the widest mouth opening, mapped onto the
neutral by the 2D similarity of the layout's stable points
(:func:`standard_shape`). :func:`fit_standard` moves it into the frame when
its face outline would leave it; :func:`align_examples` warps every example
photo onto it. :func:`aligned_displacements` gives the expressions'
displacements from the neutral with the head motion removed, as the PCA
bases (sec. 12) and the example selection (sec. 14) use them.
"""

from dataclasses import dataclass

import numpy as np

from .. import tolerances
from ..errors import GeometryError
from .mapping import relax_folds
from .regions import polygon_area
from .similarity import apply_similarity, similarity
from .warp import Warp, folded_triangles

__all__ = ["stable_similarity", "own_points", "standard_shape", "fit_standard", "standard_folds",
           "FoldRepair", "face_size", "repair_folds", "align_examples",
           "aligned_displacements"]


def stable_similarity(layout, src, dst):
    """The 2D similarity mapping ``src`` onto ``dst`` on the layout's stable points.

    All points are used when the layout has fewer than two stable points.

    Parameters
    ----------
    layout : Layout
    src, dst : (n, 2) float64

    Returns
    -------
    The similarity parameters of :func:`usdexpr.core.similarity.similarity`.
    """
    idx = layout.stable if len(layout.stable) >= 2 else np.arange(layout.n)
    return similarity(src[idx], dst[idx])


def own_points(layout, polygon):
    """The layout points of a region polygon (without its margin and contour points), ``(k,) int64``."""
    polygon = np.asarray(polygon, dtype=np.int64)
    return polygon[polygon < layout.n]


def standard_shape(layout, neutral, teeth_points=()):
    """The standard shape of sec. 5.2.

    Per point the weight of the teeth standard ramps linearly from 0 at the
    eyes' height to 1 at the mouth's, so the upper face is exactly the
    neutral and the mouth (the lips and teeth regions) exactly the teeth
    standard.

    Parameters
    ----------
    layout : Layout
    neutral : (n, 2) float64
    teeth_points : sequence of (n, 2) float64
        The teeth examples' geometries.

    Returns
    -------
    standard : (n, 2) float64
    teeth_standard : int or None
        Index into ``teeth_points`` of the teeth standard (widest mouth opening).
    """
    neutral = np.asarray(neutral, dtype=np.float64)
    teeth = layout.teeth_region()
    if teeth is None or len(teeth_points) == 0:
        return neutral.copy(), None
    areas = [polygon_area(layout.with_margin(np.asarray(t, float))[teeth.polygon]) for t in teeth_points]
    k = int(np.argmax(areas))
    ts = apply_similarity(stable_similarity(layout, np.asarray(teeth_points[k], float), neutral),
                          np.asarray(teeth_points[k], float))
    eyes = [r for r in layout.regions if r.name.startswith("eye")]
    y_eye = np.mean([neutral[own_points(layout, r.polygon), 1].mean() for r in eyes]) if eyes else neutral[:, 1].min()
    lips = next((r for r in layout.regions if r.name == "mouth"), teeth)
    y_mouth = neutral[own_points(layout, lips.polygon), 1].min()
    span = max(y_mouth - y_eye, 1e-6)
    w = np.clip((neutral[:, 1] - y_eye) / span, 0.0, 1.0)
    w[lips.points] = 1.0
    w[teeth.points] = 1.0
    return neutral + w[:, None] * (ts - neutral), k


def fit_standard(layout, standard, size, border=tolerances.STANDARD_BORDER_FRACTION):
    """The standard shape moved (and shrunk only if it must) so its face outline lies inside the frame.

    The outline's bounding box is to keep ``border`` (a fraction of the width
    and the height) from every edge. A shape that already does is returned
    unchanged; otherwise it is scaled about the box centre by the largest
    factor <= 1 that lets the box fit, then translated by the least amount
    that brings the box inside (whole pixels when it is not scaled: the
    upper face, the neutral's own, then aligns without resampling, as it
    does unmoved). Synthesis does not depend on where the
    standard lies (its weights are computed after removing the similarity to
    it), only on what of it the standard image holds.

    Parameters
    ----------
    layout : Layout
    standard : (n, 2) float64
    size : (int, int)
        (width, height) of the subject's photos.
    border : float
        Least distance of the outline from each edge, as a fraction of the
        frame's width and height.

    Returns
    -------
    (n, 2) float64
    """
    std = np.asarray(standard, dtype=np.float64)
    frame = np.asarray(size, dtype=np.float64)
    b = border * frame
    ring = std[np.asarray(layout.outline)]
    lo, hi = ring.min(axis=0), ring.max(axis=0)
    if (lo >= b).all() and (hi <= frame - b).all():
        return std.copy()
    centre = (lo + hi) / 2.0
    s = float(min(1.0, *((frame - 2.0 * b) / np.maximum(hi - lo, 1e-9))))
    out = centre + s * (std - centre)
    lo, hi = centre + s * (lo - centre), centre + s * (hi - centre)
    shift = np.maximum(b - lo, 0.0) - np.maximum(hi - (frame - b), 0.0)
    if s == 1.0:
        # whole pixels: the neutral then aligns onto the standard's upper face without resampling
        shift = np.where(shift > 0, np.ceil(shift), np.floor(shift))
    return out + shift


def standard_folds(layout, points, reference):
    """Indices of the layout triangles that fold over between ``reference`` and ``points``.

    The margin is added to both shapes; the layout's collapsible triangles
    (allowed to close, e.g. a shut mouth) are not counted.

    Parameters
    ----------
    layout : Layout
    points, reference : (n, 2) float64

    Returns
    -------
    (f,) int64
        Sorted triangle indices.
    """
    f = folded_triangles(layout.with_margin(points), layout.triangles, layout.with_margin(reference))
    return np.setdiff1d(f, layout.collapsible)


@dataclass
class FoldRepair:
    """A geometry whose folded triangles were relaxed (:func:`repair_folds`).

    Attributes
    ----------
    points : (n, 2) float64
        The relaxed geometry (the input itself when nothing folded).
    folded : (f,) int64
        The triangles folded in the input against the reference, ascending.
    moved : float
        Largest distance a point was moved, in pixels.
    remaining : (r,) int64
        The triangles still folded after the relaxation (the warp draws them
        mirrored: a sliver at a silhouette).
    usable : bool
        False when the relaxation had to move a point by more than
        ``tolerances.FOLD_RELAX_MAX_FRACTION`` of the face's size: points that
        cross each other (swapped or mislabelled), not a pressed silhouette.
    """

    points: np.ndarray
    folded: np.ndarray
    moved: float
    usable: bool
    remaining: np.ndarray = None

    def describe(self, layout, label):
        """One line naming ``label``, the fold count, the first triangles and what was done."""
        first = "; ".join(triangle_text(layout, layout.triangles[t]) for t in self.folded[:3])
        more = ", ..." if len(self.folded) > 3 else ""
        return (f"{label}: {len(self.folded)} of {len(layout.triangles)} triangles of layout {layout.name} fold "
                f"(points {first}{more}); their points were relaxed by at most {self.moved:.1f} px"
                + (f", {len(self.remaining)} still fold" if self.remaining is not None and len(self.remaining) else ""))


def triangle_text(layout, triangle):
    """A triangle's corners as text: layout point indices, and ``margin K`` for the margin points
    the layout adds around the face (index ``layout.n + K`` in ``layout.with_margin``)."""
    return "[" + ", ".join(str(int(i)) if i < layout.n else f"margin {int(i) - layout.n}"
                           for i in np.asarray(triangle).tolist()) + "]"


def face_size(layout, points):
    """The diagonal of the face outline's bounding box at ``points``, in pixels."""
    ring = np.asarray(points, dtype=np.float64)[np.asarray(layout.outline)]
    return float(np.linalg.norm(ring.max(axis=0) - ring.min(axis=0)))


def repair_folds(layout, points, reference):
    """Relax the triangles of ``points`` that fold against ``reference`` (a turned head's silhouette, a blink).

    A head turned a few degrees presses the points behind the cheek's
    silhouette over it, and a shut lid or tracker jitter inverts thin
    triangles; the photo holds no texture there either way. The folded
    triangles' vertices move towards their neighbours' displacement from
    ``reference`` similarity-mapped onto ``points``
    (:func:`usdexpr.core.mapping.relax_folds`), every other point stays.

    Parameters
    ----------
    layout : Layout
    points, reference : (n, 2) float64
        ``reference`` must be fold-free (the standard shape, the layout's reference).

    Returns
    -------
    FoldRepair
    """
    pts = np.asarray(points, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    base = apply_similarity(stable_similarity(layout, ref, pts), ref)
    relaxed, folded, remaining = relax_folds(pts, base, layout, layout.with_margin(ref),
                                             tolerances.FOLD_RELAX_ROUNDS)
    if not len(folded):
        return FoldRepair(points=pts, folded=folded, moved=0.0, usable=True, remaining=remaining)
    moved = float(np.linalg.norm(relaxed - pts, axis=1).max())
    usable = moved <= tolerances.FOLD_RELAX_MAX_FRACTION * face_size(layout, pts)
    return FoldRepair(points=relaxed, folded=folded, moved=moved, usable=usable, remaining=remaining)


def align_examples(layout, standard, images, points, size, labels=None):
    """Warp every example image onto the standard shape, relaxing folded triangles.

    The warp is the layout's piecewise-affine one, sampled cubically (once
    per subject, so sharper); pixels the warped triangles do not cover keep
    the photo's own pixels. An example whose triangles fold against the
    standard shape is aligned through its relaxed geometry
    (:func:`repair_folds`): a warning names it and the triangles.

    Parameters
    ----------
    layout : Layout
    standard : (n, 2) float64
    images : sequence of (H, W, 3) float32
    points : sequence of (n, 2) float64
        Each image's feature points.
    size : (int, int)
        (width, height) of the images.
    labels : sequence of str or None
        Each example's name in warnings and errors (default ``example I``).

    Returns
    -------
    textures : list of (H, W, 3) float32
    warnings : list of str
        One line per example whose folds were relaxed.

    Raises
    ------
    GeometryError
        When an example's folds cannot be relaxed away by a small move (its
        points cross each other: mislabelled or swapped points).
    """
    warp = Warp(layout.with_margin(standard), layout.triangles, size)
    out, warnings = [], []
    for i, (image, pts) in enumerate(zip(images, points)):
        label = f"example {i}" if labels is None else labels[i]
        fix = repair_folds(layout, pts, standard)
        if not fix.usable:
            t = layout.triangles[fix.folded[0]]
            raise GeometryError(f"{label}: {len(fix.folded)} triangles fold over after alignment to the "
                                f"standard shape (first: points {triangle_text(layout, t)}) and relaxing them would move a "
                                f"point by {fix.moved:.1f} px; the points cross each other there (swapped or "
                                "mislabelled points), fix them or leave this example out")
        if len(fix.folded):
            warnings.append(fix.describe(layout, label) + " for the alignment")
        img, covered = warp.apply(image, layout.with_margin(fix.points), cubic=True)
        img[~covered] = image[~covered]
        out.append(img)
    return out, warnings


def aligned_displacements(layout, neutral, shapes):
    """Displacements from ``neutral`` after removing each shape's stable-point similarity (head motion).

    Parameters
    ----------
    layout : Layout
    neutral : (n, 2) float64
    shapes : sequence of (n, 2) float64

    Returns
    -------
    (m, n, 2) float64
    """
    disp = []
    for s in shapes:
        aligned = apply_similarity(stable_similarity(layout, s, neutral), s)
        disp.append(aligned - neutral)
    return np.asarray(disp, dtype=np.float64).reshape(len(disp), layout.n, 2)

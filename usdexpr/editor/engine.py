"""The editor's view of the method: points in, image, points and weights out.

:class:`EditorEngine` is the small interface the server and the session state
code against; :class:`SubjectEngine` implements it with the real pipeline of
the paper's sec. 13: motion propagation (sec. 10.1) from the dragged and
pinned points, then subregion synthesis (secs. 6-8) at the inferred geometry.
"""

import threading
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InputError


@dataclass
class Frame:
    """One synthesized expression.

    Attributes
    ----------
    points : (n, 2) float64
        The geometry it was synthesized at (subject image pixels).
    image : (H, W, 3) float32
        [0, 1], the subject's image size.
    weights : dict str -> (m,) float64
        Per region, the blend weight of each example (order ``example_names``).
    seconds : float
        Wall time its synthesis took (0 for a frame that was not synthesized anew).
    """

    points: np.ndarray
    image: np.ndarray
    weights: dict
    seconds: float = 0.0


def quantize_points(points):
    """Round points the way :func:`usdexpr.io.points.write_points` does.

    Every geometry the editor holds is quantized, so that saving and
    re-opening a points file gives back exactly the same doubles (and hence
    exactly the same synthesized image).

    Each value is Python's ``round(v, 6)``: the double nearest the decimal
    with six places nearest ``v``. Vectorised as ``rint(v * 1e6) / 1e6``,
    which is the same double wherever ``v * 1e6`` lies clearly off a half
    (the division is correctly rounded); the few values within rounding error
    of a half, or too large, or not finite, take ``round`` itself.

    Parameters
    ----------
    points : (n, 2) array_like

    Returns
    -------
    (n, 2) float64
    """
    pts = np.asarray(points, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        scaled = pts * 1e6  # within half an ulp of the exact product
        out = np.rint(scaled) / 1e6
        # ambiguous: within a few ulps of a half (or exactly on it), too large, NaN or infinite
        clear = (np.abs(np.abs(scaled - np.floor(scaled) - 0.5)) > 8e-16 * np.abs(scaled)) & \
            (np.abs(scaled) < 2.0 ** 50)
    for i in zip(*np.nonzero(~clear)):
        out[i] = round(float(pts[i]), 6)
    return out


class EditorEngine:
    """Interface: what the editor needs from a subject.

    Attributes
    ----------
    layout : usdexpr.core.model.Layout
    size : (int, int)
        (width, height) of the subject image.
    neutral_points : (n, 2) float64
        The geometry of "reset to neutral".
    example_names : list of str
        Order of the weight vectors: every example, face and teeth.
    face_example_names, teeth_example_names : list of str
        The examples of each role.
    region_names : list of str
    """

    layout = None
    size = None
    neutral_points = None
    example_names = ()
    face_example_names = ()
    teeth_example_names = ()
    region_names = ()

    def infer(self, known_idx, known_points):
        """All points from a subset (sec. 10.1).

        Parameters
        ----------
        known_idx : (k,) int64
        known_points : (k, 2) float64

        Returns
        -------
        (n, 2) float64, with ``known_points`` at ``known_idx``.
        """
        raise NotImplementedError

    def render(self, points):
        """Synthesize the expression with geometry ``points``; returns a :class:`Frame`."""
        raise NotImplementedError

    def check_points(self, points, what="points"):
        """Raise :class:`InputError` unless ``points`` is a finite (n, 2) array the image's bounds allow.

        The bounds are ``usdexpr synth``'s (:func:`usdexpr.io.points.point_bounds`): the image
        give or take a small margin for a face cropped by the frame, so whatever the editor
        accepts and saves, ``synth`` reads.
        """
        from ..io.points import point_bounds

        pts = np.asarray(points, dtype=np.float64)
        n = self.layout.n
        if pts.ndim != 2 or pts.shape != (n, 2):
            raise InputError(f"{what}: need {n} points of the {self.layout.name} layout as (x, y), "
                             f"got shape {pts.shape}")
        if not np.isfinite(pts).all():
            raise InputError(f"{what}: every point must be finite")
        (x0, y0), (x1, y1) = point_bounds(self.size)
        if (pts[:, 0] < x0).any() or (pts[:, 0] > x1).any() or (pts[:, 1] < y0).any() or (pts[:, 1] > y1).any():
            w, h = self.size
            raise InputError(f"{what}: points must lie in the {w}x{h} image or just beyond it "
                             f"({x0:g} <= x <= {x1:g}, {y0:g} <= y <= {y1:g})")
        return pts


class SubjectEngine(EditorEngine):
    """The real engine over a built :class:`~usdexpr.core.model.Subject`.

    Thread-safe: one lock serialises the synthesizer (its work buffers are
    shared), so several browser tabs may call it at once.

    Parameters
    ----------
    subject : usdexpr.core.model.Subject
    settings : usdexpr.pipeline.settings.SynthesisSettings
        Locality, interpolation (what ``usdexpr synth`` uses by default, so a
        saved image is what ``synth`` makes of the saved points) and the
        propagation's stop criteria.
    """

    def __init__(self, subject, settings=None):
        from ..core.propagation import MotionPropagation
        from ..pipeline.complete import Completer
        from ..pipeline.settings import DEFAULTS
        from .propagation_map import AffinePropagation

        settings = DEFAULTS if settings is None else settings
        if settings.inference == "auto":  # drags follow the paper's hierarchical propagation (sec. 13)
            settings = settings.replace(inference="hierarchical")
        self.subject = subject
        self.settings = settings
        self.layout = subject.layout
        self.size = tuple(int(v) for v in subject.size)
        self.neutral_points = quantize_points(subject.example(subject.neutral).points[:, :2])
        self.example_names = [e.name for e in subject.examples]
        self.face_example_names = [e.name for e in subject.face_examples()]
        self.teeth_example_names = [e.name for e in subject.teeth_examples()]
        self.region_names = [r.name for r in subject.layout.regions]
        self._synth = settings.synthesizer(subject)
        affine = AffinePropagation(MotionPropagation(subject.layout, subject.bases), settings.iterations,
                                   settings.tolerance)
        self._completer = Completer(subject, settings, propagation=affine.run)
        self._lock = threading.Lock()

    def infer(self, known_idx, known_points):
        """Motion propagation (sec. 10.1) in the subject's own frame.

        Displacements are measured from the subject's neutral example, with
        no similarity removal: the editor never moves the head, and a
        similarity fitted to two or three known points would turn a mouth
        drag into a head roll. Evaluated through
        :class:`~usdexpr.editor.propagation_map.AffinePropagation` (equal to
        ``MotionPropagation.run`` up to rounding, a few ms per drag event).
        """
        idx = np.asarray(known_idx, dtype=np.int64)
        known = np.asarray(known_points, dtype=np.float64).reshape(len(idx), 2)
        if len(idx) == 0:
            return self.neutral_points.copy()
        ref = self.neutral_points
        pts = ref + self._completer.displacements(idx, known - ref[idx])
        pts[idx] = known
        from ..io.points import point_bounds

        lo, hi = point_bounds(self.size)
        return np.clip(pts, lo, hi)

    def render(self, points):
        pts = np.asarray(points, dtype=np.float64)
        with self._lock:
            t = time.perf_counter()
            out = self._synth.synthesize(pts)
            seconds = time.perf_counter() - t
        weights = {str(k): np.asarray(v, dtype=np.float64) for k, v in out.weights.items()}
        return Frame(points=pts, image=np.asarray(out.image, dtype=np.float32), weights=weights, seconds=seconds)

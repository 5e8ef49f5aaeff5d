"""Complete a frame's feature points from a tracked subset (paper sec. 10).

One place decides how missing points are inferred
(``SynthesisSettings.inference``): the paper's hierarchical PCA propagation
(sec. 10.1) or the subject's shape prior. Every command that completes
points uses :class:`Completer`: ``synth``, ``infer``, ``eval-propagation``
and the editor through :meth:`Completer.points` (absolute points, any head
pose) or :meth:`Completer.displacements` (displacements in the subject's
neutral frame), ``map`` through :meth:`Completer.displacements`.
"""

import numpy as np

from ..core.propagation import MotionPropagation, PriorFit, infer_points
from ..errors import InputError
from ..io.points import check_points
from .settings import DEFAULTS, resolve_inference

__all__ = ["Completer", "require_prior", "is_full_set"]


def require_prior(subject, source):
    """``subject.prior``, or an InputError naming ``source`` (the subject file) when it has none."""
    if subject.prior is None:
        raise InputError(f"{source}: --inference prior needs the subject's shape prior, which subjects built "
                         "before it existed lack; rebuild the subject with usdexpr build")
    return subject.prior


def is_full_set(layout, idx):
    """Whether ``idx`` lists every point of ``layout`` exactly once."""
    return len(idx) == layout.n and np.array_equal(np.sort(idx), np.arange(layout.n))


class Completer:
    """Completes a subject's feature points from a known subset, as the settings say.

    Parameters
    ----------
    subject : usdexpr.core.model.Subject
    settings : SynthesisSettings
        ``inference``, ``prior_noise``, ``iterations``, ``tolerance`` are used.
    source : str
        Names the subject in errors.
    propagation : callable or None
        ``propagation(known_idx, known_disp) -> (n, 2) float64`` replacing
        :meth:`usdexpr.core.propagation.MotionPropagation.run` for hierarchical
        inference (the editor's cached affine maps); None uses it directly.
    """

    def __init__(self, subject, settings=DEFAULTS, source="the subject", propagation=None):
        self.subject = subject
        self.settings = settings
        self.source = source
        self.layout = subject.layout
        #: The method used: the settings' inference, 'auto' resolved for this subject.
        self.inference = resolve_inference(settings.inference, subject)
        self._propagation = propagation
        self._prior = None

    def prepare(self):
        """Raise now what completing a partial set would raise: no shape prior, or no PCA basis.

        Raises
        ------
        InputError
            ``inference='prior'`` on a subject without a shape prior.
        SolverError
            Hierarchical inference on a subject without PCA bases.
        """
        if self.inference == "prior":
            require_prior(self.subject, self.source)
        elif self._propagation is None:
            mp = MotionPropagation(self.layout, self.subject.bases)
            self._propagation = lambda idx, disp: mp.run(idx, disp, max_iter=self.settings.iterations,
                                                         tol=self.settings.tolerance).disp

    def prior_fit(self, idx):
        """The shape prior's fit for the known points ``idx`` (k,) int64
        (:class:`usdexpr.core.propagation.PriorFit`), made once per known set and kept.

        Raises
        ------
        InputError
            The subject has no shape prior.
        """
        idx = np.asarray(idx, dtype=np.int64)
        key = idx.tobytes()
        kept = self._prior
        if kept is None or kept[0] != key:
            kept = (key, PriorFit(idx, require_prior(self.subject, self.source), float(self.settings.prior_noise)))
            self._prior = kept          # one assignment: threads calling at once at worst make it twice
        return kept[1]

    def _require_bases(self, known, what):
        if not self.subject.bases:
            raise InputError(f"{what}: only {known} of {self.layout.n} points are given and the subject has no "
                             f"PCA bases to infer the rest; build it with --training")

    def points(self, idx, pts, source="points"):
        """All layout points from known absolute points (any head position, scale, roll).

        Parameters
        ----------
        idx : (k,) int64
            Known layout indices.
        pts : (k, 2) float64
            Their pixel positions.
        source : str
            Names the points in errors.

        Returns
        -------
        full : (n, 2) float64
            The known points exactly as given, the rest inferred.
        result : usdexpr.core.propagation.PropagationResult or None
            None when every point was given.
        """
        n = self.layout.n
        check_points(pts, source, len(pts), image_size=self.subject.size)
        if is_full_set(self.layout, idx):
            full = np.empty((n, 2))
            full[idx] = pts
            return full, None
        self._require_bases(len(idx), source)
        s = self.settings
        if self.inference == "prior":
            require_prior(self.subject, self.source)
        full, res, _ = infer_points(idx, pts, self.layout, self.subject.bases, self.subject.training_neutral,
                                    max_iter=s.iterations, tol=s.tolerance, inference=self.inference,
                                    prior=self.subject.prior, noise=s.prior_noise)
        return full, res

    def displacements(self, idx, disp):
        """All points' displacements from known ones, in the subject's neutral frame.

        Parameters
        ----------
        idx : (k,) int64
        disp : (k, 2) float64
            The known points' displacements from the neutral (similarity removed).

        Returns
        -------
        (n, 2) float64
            Displacements of every point (the known ones as inferred; callers
            put their own positions back).

        Safe to call from several threads at once (``map`` completes frames in parallel).
        """
        s = self.settings
        if self.inference == "prior":
            return self.prior_fit(idx)(disp)
        if self._propagation is None:
            self.prepare()
        return self._propagation(idx, disp)

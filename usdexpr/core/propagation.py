"""Inferring all feature point motions from a subset: hierarchical PCA motion propagation (sec. 10).

The layout's 21 feature point sets (Fig. 4: one at hierarchy 0, four at 1,
sixteen at 2) each carry a PCA basis of their displacement vectors from the
neutral (:class:`~usdexpr.core.model.FeatureBasis`, built by ``usdexpr
build``). ``Proj(dV, F)`` is the best approximation of ``dV(F)`` in the
affine subspace ``mean + span(basis)``; "updating ``dV`` by ``Proj(dV, F)``"
replaces the displacements of F's points by it.

:func:`propagate` is the paper's MotionPropagation, line by line:

- ``dV = 0``;
- each iteration: reset ``dV(i) = dv_i`` for the known points ``T``; clear
  ``hasBeenProcessed``; find the set in the lowest hierarchy (hierarchy 0 is
  the whole face; among several sets of that hierarchy, the one sharing most
  points with ``T``, then layout order) that meets ``T``; call
  MotionPropagationFeaturePointSet on it, which projects and updates, marks
  the set processed, and recurses to the unprocessed sets of hierarchy
  ``h - 1`` and then ``h + 1`` that intersect it (in layout order);
- stop when the mean change of the known points' resulting displacement
  between two consecutive iterations is below ``tol`` pixels, or after
  ``max_iter`` iterations.

:func:`infer_points` wraps it for absolute points: remove the 2D similarity
between the known points and the neutral (sec. 12), propagate, put the
similarity back.

Beyond the paper, ``inference='prior'`` infers the same points as the
conditional mean under a Gaussian prior over all points (one PCA of the
training displacements, ``subject.prior``), local to the training expressions
nearest the known points (:func:`prior_fit`), with the head similarity
re-estimated from all known points once the prior explains their expression
(:func:`prior_pose_fit`). On the default sample's held-out expressions, from
17 known points: 0.45 px against the hierarchical propagation's 2.15
(``usdexpr eval-propagation``; constants from tools/measure_prior.py). The
price is the hierarchy's locality: a dragged point moves every point it
correlates with, which is why the editor keeps the hierarchical propagation.
"""

from dataclasses import dataclass, field

import numpy as np

from .. import tolerances
from ..errors import SolverError
from .mapping import stable_rows
from .similarity import apply_similarity, invert_similarity, similarity

__all__ = ["PropagationResult", "MotionPropagation", "propagate", "infer_points", "global_pca_fit", "prior_fit",
           "PriorFit", "prior_neighbours", "similarity_to_neutral", "prior_pose_fit", "INFERENCE"]


@dataclass
class PropagationResult:
    """What :func:`propagate` returns.

    Attributes
    ----------
    disp : (n, 2) float64
        Inferred displacement of every point (known points set to their input
        when ``keep_known``; points outside every feature set keep 0).
    iterations : int
    history_known_err : list of float
        Per iteration, the mean distance (pixels) between the propagated
        displacement of the known points and their input.
    history_progress : list of float
        Per iteration from the second on, the mean change of the known points'
        propagated displacement since the previous iteration (the stop criterion).
    history_disp : list of (n, 2) float64
        The propagated ``dV`` after each iteration (before the known points are
        reset), when requested.
    processed : list of list of str
        Per iteration, the names of the sets processed, in processing order.
    converged : bool
        True when the stop criterion (not the iteration limit) ended the loop.
    start : str
        Name of the set each iteration starts from.
    """

    disp: np.ndarray
    iterations: int
    history_known_err: list
    history_progress: list = field(default_factory=list)
    history_disp: list = field(default_factory=list)
    processed: list = field(default_factory=list)
    converged: bool = False
    start: str = ""


class MotionPropagation:
    """The feature point sets and their projections, ready for many propagations.

    Parameters
    ----------
    layout : Layout
        Its ``feature_sets`` (name, level, points).
    bases : dict str -> FeatureBasis
        One per feature set name (sets without a basis are skipped).
    """

    def __init__(self, layout, bases):
        self.n = layout.n
        self.sets = []
        for fs in layout.feature_sets:
            if fs.name not in bases:
                continue
            b = bases[fs.name]
            pts = np.asarray(fs.points, dtype=np.int64)
            basis = np.asarray(b.basis, dtype=np.float64)
            mean = np.asarray(b.mean, dtype=np.float64)
            if basis.shape[0] != 2 * len(pts) or mean.shape != (2 * len(pts),):
                raise SolverError(f"feature set {fs.name!r}: basis has {basis.shape[0]} rows and mean "
                                  f"{mean.shape[0]} values, need {2 * len(pts)} (2 per point)")
            self.sets.append({"name": fs.name, "level": int(fs.level), "points": pts,
                              "pset": set(pts.tolist()), "mean": mean, "basis": basis})
        if not self.sets:
            raise SolverError("no feature set has a PCA basis; build the subject with a training set")
        k = len(self.sets)
        self.intersects = np.zeros((k, k), dtype=bool)
        for i in range(k):
            for j in range(k):
                self.intersects[i, j] = i != j and bool(self.sets[i]["pset"] & self.sets[j]["pset"])
        # the sets MotionPropagationFeaturePointSet(F_k) recurses to: hierarchy h - 1, then h + 1, layout order
        self.neighbours = [[j for lev in (s["level"] - 1, s["level"] + 1) for j, t in enumerate(self.sets)
                            if t["level"] == lev and self.intersects[k, j]] for k, s in enumerate(self.sets)]
        self.levels = sorted({s["level"] for s in self.sets})
        covered = set()
        for s in self.sets:
            covered |= s["pset"]
        self.covered = np.array(sorted(covered), dtype=np.int64)

    def project(self, dV, k):
        """``Proj(dV, F_k)`` as ``(|F_k|, 2)``: the best approximation in the set's PCA subspace."""
        s = self.sets[k]
        x = dV[s["points"]].reshape(-1) - s["mean"]
        return (s["mean"] + s["basis"] @ (s["basis"].T @ x)).reshape(-1, 2)

    def start_set(self, known):
        """Index of the set propagation starts from (lowest hierarchy meeting ``known``)."""
        tset = set(np.asarray(known).tolist())
        for lev in self.levels:
            cands = [(len(s["pset"] & tset), -k, k) for k, s in enumerate(self.sets)
                     if s["level"] == lev and s["pset"] & tset]
            if cands:
                return max(cands)[2]
        raise SolverError(f"known points {sorted(tset)[:10]}{'...' if len(tset) > 10 else ''} lie outside every "
                          f"feature set; valid known points: {self.covered.tolist()[:20]}... "
                          f"({len(self.covered)} points)")

    def _visit(self, k, dV, processed, order):
        """MotionPropagationFeaturePointSet(F_k)."""
        if processed[k]:
            return
        s = self.sets[k]
        dV[s["points"]] = self.project(dV, k)
        processed[k] = True
        order.append(k)
        for j in self.neighbours[k]:
            self._visit(j, dV, processed, order)

    def run(self, known_idx, known_disp, max_iter=tolerances.PROPAGATION_MAX_ITER, tol=tolerances.PROPAGATION_TOL,
            keep_known=True, record=False):
        """MotionPropagation (sec. 10.1). See :func:`propagate`."""
        T = np.asarray(known_idx, dtype=np.int64)
        dv = np.asarray(known_disp, dtype=np.float64)
        if T.ndim != 1 or dv.shape != (len(T), 2):
            raise SolverError(f"known displacements must be (k, 2) for k = {len(T)} known indices, got {dv.shape}")
        if len(T) == 0:
            raise SolverError("motion propagation needs at least one known point")
        if T.min() < 0 or T.max() >= self.n or len(np.unique(T)) != len(T):
            raise SolverError(f"known indices must be distinct values in 0..{self.n - 1}")
        if not np.isfinite(dv).all():
            raise SolverError("known displacements must be finite")
        start = self.start_set(T)
        dV = np.zeros((self.n, 2))
        res = PropagationResult(disp=dV, iterations=0, history_known_err=[], start=self.sets[start]["name"])
        prev = None
        for _ in range(int(max_iter)):
            dV[T] = dv
            processed = np.zeros(len(self.sets), dtype=bool)
            order = []
            self._visit(start, dV, processed, order)
            res.iterations += 1
            res.processed.append([self.sets[k]["name"] for k in order])
            cur = dV[T].copy()
            res.history_known_err.append(float(np.linalg.norm(cur - dv, axis=1).mean()))
            if record:
                res.history_disp.append(dV.copy())
            if prev is not None:
                progress = float(np.linalg.norm(cur - prev, axis=1).mean())
                res.history_progress.append(progress)
                if progress < tol:
                    res.converged = True
                    break
            prev = cur
        if keep_known:
            dV[T] = dv
        res.disp = dV
        return res


def propagate(known_idx, known_disp, layout, bases, max_iter=tolerances.PROPAGATION_MAX_ITER,
              tol=tolerances.PROPAGATION_TOL, keep_known=True, record=False):
    """Infer all points' displacements from a known subset (sec. 10.1).

    Parameters
    ----------
    known_idx : (k,) int
        The known points ``T`` (layout indices).
    known_disp : (k, 2) float64
        Their displacements from the neutral, in pixels, similarity removed.
    layout : Layout
    bases : dict str -> FeatureBasis
    max_iter : int
    tol : float
        Stop when the mean change of the known points' propagated displacement
        between two iterations is below this (pixels).
    keep_known : bool
        Return the known points at their input displacement (the propagated
        values are in ``history_disp`` when ``record``).
    record : bool
        Keep ``dV`` after every iteration.

    Returns
    -------
    PropagationResult

    Raises
    ------
    SolverError
        If no known point lies in any feature set, or the inputs are malformed.
    """
    return MotionPropagation(layout, bases).run(known_idx, known_disp, max_iter, tol, keep_known, record)


def similarity_to_neutral(known_idx, known_points, neutral, stable):
    """The similarity mapping the neutral onto the known points (sec. 12), estimated on stable points.

    Uses the known points that are also ``stable`` when there are at least
    three of them, else all known points (:func:`~usdexpr.core.mapping.stable_rows`).

    Parameters
    ----------
    known_idx : (k,) int
    known_points : (k, 2) float64
    neutral : (n, 2) float64
    stable : (s,) int

    Returns
    -------
    (a, b, tx, ty)
    """
    T = np.asarray(known_idx, dtype=np.int64)
    sel = stable_rows(T, stable)
    if len(sel) < 2:
        return (1.0, 0.0, 0.0, 0.0)
    return similarity(neutral[T[sel]], np.asarray(known_points, dtype=np.float64)[sel])


#: How missing points are inferred: the paper's hierarchical PCA propagation, or the shape prior's MAP estimate.
INFERENCE = ("hierarchical", "prior")


def infer_points(known_idx, known_points, layout, bases, neutral, max_iter=tolerances.PROPAGATION_MAX_ITER,
                 tol=tolerances.PROPAGATION_TOL, record=False, inference="hierarchical", prior=None,
                 noise=tolerances.PRIOR_NOISE_PX2):
    """All layout points from a known subset of absolute points.

    Parameters
    ----------
    known_idx : (k,) int
    known_points : (k, 2) float64
        Pixel positions of the known points (any head position, scale, roll).
    layout : Layout
    bases : dict str -> FeatureBasis
    neutral : (n, 2) float64
        The neutral the bases' displacements are measured from (``subject.training_neutral``).
    inference : {'hierarchical', 'prior'}
        The paper's propagation (sec. 10.1), or :func:`prior_pose_fit` with ``prior``.
    prior : FeatureBasis or None
        The subject's shape prior (``subject.prior``), for ``inference='prior'``.
    noise : float
        The prior's observation noise, px^2 (the known points' error variance).

    Returns
    -------
    points : (n, 2) float64
        Known points exactly as given; the rest inferred.
    result : PropagationResult
        In the neutral's (similarity-removed) frame (for the prior: ``iterations`` are the
        similarity re-estimations, ``start`` is "prior").
    sim : (a, b, tx, ty)
        Neutral frame -> input frame.
    """
    T = np.asarray(known_idx, dtype=np.int64)
    kp = np.asarray(known_points, dtype=np.float64)
    neutral = np.asarray(neutral, dtype=np.float64)
    sim = similarity_to_neutral(T, kp, neutral, layout.stable)
    if inference == "prior":
        if prior is None:
            raise SolverError("inference 'prior' needs the subject's shape prior; rebuild the subject with usdexpr build")
        disp, sim, steps, done = prior_pose_fit(T, kp, neutral, prior, sim, max_iter, tol, noise)
        disp[T] = apply_similarity(invert_similarity(sim), kp) - neutral[T]
        res = PropagationResult(disp=disp, iterations=steps, history_known_err=[0.0], converged=done, start="prior")
    elif inference == "hierarchical":
        local = apply_similarity(invert_similarity(sim), kp)
        res = propagate(T, local - neutral[T], layout, bases, max_iter, tol, keep_known=True, record=record)
    else:
        raise SolverError(f"unknown inference {inference!r}; valid: {', '.join(INFERENCE)}")
    pts = apply_similarity(sim, neutral + res.disp)
    pts[T] = kp
    return pts, res, sim


def global_pca_fit(known_idx, known_disp, basis, points):
    """Baseline: one PCA least-squares fit on the known points.

    Parameters
    ----------
    known_idx : (k,) int
    known_disp : (k, 2) float64
    basis : FeatureBasis
        A basis over ``points`` (e.g. the hierarchy-0 set).
    points : (p,) int
        The layout points the basis covers.

    Returns
    -------
    (p, 2) float64
        ``mean + B c`` with ``c`` the (minimum-norm) least-squares fit of the
        known points that lie in ``points``.
    """
    points = np.asarray(points, dtype=np.int64)
    pos = {int(p): i for i, p in enumerate(points)}
    T = np.asarray(known_idx, dtype=np.int64)
    rows = [i for i, t in enumerate(T) if int(t) in pos]
    if not rows:
        raise SolverError("global PCA fit: no known point lies in the basis' point set")
    idx = np.array([pos[int(T[i])] for i in rows])
    sel = np.stack([2 * idx, 2 * idx + 1], axis=1).reshape(-1)
    B = np.asarray(basis.basis, dtype=np.float64)
    mean = np.asarray(basis.mean, dtype=np.float64)
    target = np.asarray(known_disp, dtype=np.float64)[rows].reshape(-1) - mean[sel]
    c = np.linalg.lstsq(B[sel], target, rcond=None)[0]
    return (mean + B @ c).reshape(-1, 2)


def prior_neighbours(prior, neighbours=tolerances.PRIOR_NEIGHBOURS):
    """The kernel width :func:`prior_fit` uses with ``prior``: ``neighbours``, or None for the global prior
    (no training coefficients kept, or no more of them than ``neighbours``)."""
    if prior.samples is None or neighbours is None or int(neighbours) >= len(prior.samples):
        return None
    return int(neighbours)


def prior_fit(known_idx, known_disp, prior, noise=tolerances.PRIOR_NOISE_PX2,
              neighbours=tolerances.PRIOR_NEIGHBOURS):
    """All points' displacements under a Gaussian shape prior, global or local to the known points. Not the paper's.

    The training displacements of every layout point, as one PCA basis with
    its variances (``subject.prior``), are a Gaussian prior on the shape;
    the known points are observations of it with isotropic noise of variance
    ``noise`` (px^2). The posterior mean is

        d = mean + B z,   z = (B_T^T B_T / noise + diag(1 / var))^-1 B_T^T (dv - mean_T) / noise

    with ``B_T`` the basis rows of the known points. Where the hierarchical
    propagation fits each set's subspace to the known points alone, this
    weighs every direction by how much the training data moves along it,
    so few known points do not extrapolate a direction they barely see.

    Expressions are not one Gaussian: a grimace and an open jaw part the lips
    alike and move the lower teeth very differently. When the prior keeps its
    training expressions' coefficients (``prior.samples``, written by
    ``usdexpr build``), the Gaussian is local to the known displacements: the
    training expressions weighted by a Gaussian kernel of their distance on the
    known points, ``w_i = exp(-(d_i / h)^2 / 2)``, with ``h`` the distance of
    the ``neighbours``-th nearest. Its weighted mean ``mu`` and covariance
    ``S`` (in the prior's coefficients) give the conditional mean

        z = mu + S B_T^T (B_T S B_T^T + noise I)^-1 (dv - mean_T - B_T mu)

    The kernel (not the K nearest alone) keeps the estimate continuous in the
    known points: along 61-frame blends of two held-out expressions (17
    known), the largest second difference of an inferred point between frames
    was up to 11 px with the 40 nearest alone, 0.61 px with the kernel (99th
    percentile 0.11 px; the hierarchical propagation at most 0.10 px;
    tools/measure_inference_smoothness.py). With at least as many neighbours
    as samples it is the global prior above.

    Parameters
    ----------
    known_idx : (k,) int
    known_disp : (k, 2) float64
        Known displacements from the neutral, similarity removed.
    prior : FeatureBasis
        Over all n layout points (mean (2n,), basis (2n, c), variance (c,),
        optionally samples (m, c)).
    noise : float
        Observation noise variance, px^2 (> 0).
    neighbours : int or None
        Kernel width of the local Gaussian: the distance of this many-th
        nearest training expression (``tolerances.PRIOR_NEIGHBOURS``); None
        for the global prior.

    Returns
    -------
    (n, 2) float64
    """
    return PriorFit(known_idx, prior, noise, neighbours)(known_disp)


class PriorFit:
    """:func:`prior_fit` for one fixed set of known points, ready for many frames.

    What does not depend on the known displacements is computed once: the
    prior's rows of the known points ``B_T``, their mean, the training
    expressions' coefficients seen on them ``Z B_T^T`` (m, 2k) (the local
    prior's distances) and, for the global prior, the normal matrix. Calling
    the object runs the same operations on the same arrays as
    :func:`prior_fit` did before, so the result is the same to the bit; the
    local prior is not linear in the known points (its kernel weights follow
    them), so what is left per call is the weighted covariance and a
    ``2k x 2k`` solve. Thread-safe: calls share only read-only arrays.

    Parameters
    ----------
    known_idx : (k,) int
    prior, noise, neighbours
        As :func:`prior_fit` takes them.

    Raises
    ------
    SolverError
        An index outside the prior's points, ``noise <= 0``, a malformed basis, or ``neighbours < 2``.
    """

    def __init__(self, known_idx, prior, noise=tolerances.PRIOR_NOISE_PX2, neighbours=tolerances.PRIOR_NEIGHBOURS):
        T = np.asarray(known_idx, dtype=np.int64)
        self.known = T
        self.basis = B = np.asarray(prior.basis, dtype=np.float64)
        self.mean = mean = np.asarray(prior.mean, dtype=np.float64)
        var = np.asarray(prior.variance, dtype=np.float64)
        self.n = n = len(mean) // 2
        self.noise = noise
        if T.ndim != 1 or (len(T) and (T.min() < 0 or T.max() >= n)):
            raise SolverError(f"prior fit: known displacements must be (k, 2) for k = {len(T)} indices in "
                              f"0..{n - 1}, got indices {T.shape} from {int(T.min(initial=0))} to "
                              f"{int(T.max(initial=0))}")
        if not noise > 0 or B.shape != (2 * n, len(var)) or not np.all(var > 0):
            raise SolverError(f"prior fit: needs noise > 0 (got {noise}) and a basis (2n, c) with c positive "
                              f"variances (got {B.shape}, {len(var)} variances)")
        sel = np.stack([2 * T, 2 * T + 1], axis=1).reshape(-1)
        self.sel = sel
        self.Bt = Bt = B[sel]
        self.mean_t = mean[sel]
        self.K = K = prior_neighbours(prior, neighbours)
        if K is None:
            self.lhs = Bt.T @ Bt / noise + np.diag(1.0 / var)
            return
        if K < 2:
            raise SolverError(f"prior fit: neighbours must be 2 or more (got {neighbours}), or None for the "
                              "global prior")
        self.samples = Z = np.asarray(prior.samples, dtype=np.float64)
        self.seen = Z @ Bt.T                                                # (m, 2k) the samples on the known rows
        self.eye = noise * np.eye(len(sel))

    def __call__(self, known_disp):
        """All points' displacements (n, 2) float64 from the known points' (k, 2) displacements."""
        dv = np.asarray(known_disp, dtype=np.float64)
        if dv.shape != (len(self.known), 2):
            raise SolverError(f"prior fit: known displacements must be (k, 2) for k = {len(self.known)} indices "
                              f"in 0..{self.n - 1}, got {dv.shape}")
        B, mean, Bt, noise = self.basis, self.mean, self.Bt, self.noise
        r = dv.reshape(-1) - self.mean_t
        K = self.K
        if K is None:
            z = np.linalg.solve(self.lhs, Bt.T @ r / noise)
            return (mean + B @ z).reshape(-1, 2)
        Z = self.samples
        d = self.seen - r
        d *= d
        d = np.sqrt(np.add.reduce(d, axis=1))                                # np.linalg.norm(axis=1), in place
        h = max(float(np.partition(d, K - 1)[K - 1]), 1e-9)
        w = np.exp(-0.5 * (d / h) ** 2)
        w /= w.sum()
        mu = w @ Z
        C = Z - mu
        S = (C * w[:, None]).T @ C                                             # (c, c) weighted covariance
        SBt = S @ Bt.T
        z = mu + SBt @ np.linalg.solve(Bt @ SBt + self.eye, r - Bt @ mu)
        return (mean + B @ z).reshape(-1, 2)


def prior_pose_fit(known_idx, known_points, neutral, prior, sim, max_iter=tolerances.PROPAGATION_MAX_ITER,
                   tol=tolerances.PROPAGATION_TOL, noise=tolerances.PRIOR_NOISE_PX2,
                   neighbours=tolerances.PRIOR_NEIGHBOURS):
    """The shape prior's estimate together with the head similarity, by alternation.

    Starting from ``sim`` (the similarity of the known stable points to the
    neutral), alternately: :func:`prior_fit` of the known points' displacements
    in the neutral frame; then the similarity from the neutral plus that
    displacement to the known points, on *all* known points (the expression is
    now explained by the prior, so every known point says where the head is,
    not only the few stable ones). For a global prior each step lowers the
    same objective (the prior's MAP objective with a flat prior on the
    similarity); a local one may change its neighbourhood between steps, so
    ``max_iter`` bounds the loop. Stops when no point moves by more than
    ``tol`` pixels between two steps, or after ``max_iter`` steps. On the
    default sample (2000 training expressions) with 17 known points, noise
    0.3 px^2: unknown-point error 0.87 px after the first step (the stable
    points' similarity), 0.45 px at the stop (18 steps on average, 31 at
    most, on the 30 held-out expressions).

    Parameters
    ----------
    known_idx : (k,) int
    known_points : (k, 2) float64
        Pixel positions (any head position, scale, roll).
    neutral : (n, 2) float64
    prior : FeatureBasis
    sim : (a, b, tx, ty)
        Starting neutral -> input similarity.

    Returns
    -------
    disp : (n, 2) float64
        Displacements in the neutral frame.
    sim : (a, b, tx, ty)
    steps : int
    converged : bool
    """
    T = np.asarray(known_idx, dtype=np.int64)
    kp = np.asarray(known_points, dtype=np.float64)
    neutral = np.asarray(neutral, dtype=np.float64)
    fit = PriorFit(T, prior, noise, neighbours)
    prev = disp = None
    steps, converged = 0, False
    for steps in range(1, max(int(max_iter), 1) + 1):
        if disp is not None and len(T) >= 2:
            sim = similarity(neutral[T] + disp[T], kp)
        disp = fit(apply_similarity(invert_similarity(sim), kp) - neutral[T])
        pts = apply_similarity(sim, neutral + disp)
        if prev is not None and float(np.abs(pts - prev).max()) < tol:
            converged = True
            break
        prev = pts
    return disp, sim, steps, converged

"""Convex-hull projection of a region's geometry onto the examples (paper sec. 6, eq. 2-5).

For one subregion with example geometries ``G_i`` (``Gi[i]``, ``(d,)`` each)
and a new geometry ``G``, solve exactly

    minimise ||G - sum_i c_i G_i||^2   subject to  sum_i c_i = 1,  c_i >= 0.

The solver is the Goldfarb-Idnani dual active-set method (``quadprog``),
which returns the exact optimum of a strictly convex QP (the paper uses an
interior-point method, whose answer only approaches it). Conditioning:
because ``sum c_i = 1``, the problem is invariant to a common translation of
``G`` and the ``G_i``, so it is posed around the examples' mean and scaled to
unit RMS spread. When the examples are affinely dependent on a region (more
examples than the region has coordinates, or repeated shapes), the Hessian is
only semidefinite; ``tolerances.QP_RIDGE`` (relative to its trace) makes it
strictly convex, and the active set quadprog finds is then polished by
solving the equality-constrained least squares on it exactly.

Locality (beyond the paper). With ``locality`` lambda > 0 the objective
gains ``lambda * sum_i d_i c_i^2`` with ``d_i = ||G - G_i||^2`` (both terms
scale alike, so lambda has no unit), the locality term of
locality-constrained linear coding (Wang et al., CVPR 2010) under the
simplex constraint. Eq. 2 alone accepts any combination that reproduces the
points, and on a region with few points and many examples the exact fit
often mixes expressions that look nothing alike (a concentrated mouth made
of a skeptical, a sad and a puffed-cheek one), and so their textures. The
locality term makes a far example's weight cost more than a near one's:
where several combinations fit, the weights go to the examples near the
target, in inverse proportion to their squared distances. It also makes the
problem strictly convex for every query that is not exactly an example, and
an example's own geometry still gives exactly that example (both terms
vanish there). Synthesis uses ``tolerances.QP_LOCALITY``; lambda = 0 is
eq. 2.

Region alignment (beyond the paper). Eq. 2 compares a region's points where
the global similarity of eq. 8-9 (fitted on the layout's stable points) puts
them, so a region that the rest of the face carries along (a cheek lifted by
a smile, a brow that a frown turns) or that the stable points' own small
motion shifts does not match any example's position, and the fit spends the
weights on position rather than shape. With a ``reference`` geometry,
:class:`RegionSolver` first maps each region's points, in every example and
in the query, onto the reference's points of that region by their own
least-squares similarity (eq. 9 on the region's points): the weights then
depend on the region's shape alone. Synthesis aligns onto the standard shape.
The similarity is the invariance eq. 8-9 already removes from the whole face;
``tools/measure_alignment.py`` compares it with no, translation-only, rigid and
affine alignment.

Examples
--------
>>> import numpy as np
>>> Gi = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])   # a triangle in 2D
>>> convex_weights(np.array([0.25, 0.25]), Gi).round(6).tolist()
[0.5, 0.25, 0.25]
>>> convex_weights(np.array([2.0, 2.0]), Gi).round(6).tolist()   # outside: nearest hull point
[0.0, 0.5, 0.5]
"""

import numpy as np
import quadprog

from .. import tolerances
from ..errors import GeometryError, SolverError
from .similarity import apply_similarity, similarity

_ACTIVE = tolerances.QP_ACTIVE_WEIGHT
_DUAL_SLACK = tolerances.QP_DUAL_SLACK

__all__ = ["check_locality", "convex_weights", "kkt_residuals", "ConvexProjector", "RegionSolver", "region_weights"]


class ConvexProjector:
    """Eq. 2 for fixed examples and many query geometries.

    Everything that depends only on the examples (centring, scale, Hessian,
    its inverse Cholesky factor, the constraint matrix) is computed once; the
    locality term adds a diagonal that depends on the query.

    Parameters
    ----------
    Gi : (m, d) float64
        Example geometries, one per row.
    locality : float
        Weight lambda >= 0 of the locality term (module docstring); 0 is eq. 2.
    """

    def __init__(self, Gi, locality=0.0):
        Gi = np.asarray(Gi, dtype=np.float64)
        if Gi.ndim != 2 or Gi.shape[0] < 1 or not np.isfinite(Gi).all():
            raise SolverError(f"convex projection needs a finite (m, d) example matrix with m >= 1, "
                              f"got shape {Gi.shape}")
        self.locality = check_locality(locality)
        self.m, self.d = Gi.shape
        self.mean = Gi.mean(axis=0)
        A = Gi - self.mean
        rms = float(np.sqrt((A ** 2).sum() / self.m))
        self.scale = rms if rms > 0 else 1.0
        self.degenerate = not rms > 0 or self.m == 1
        self.A = A / self.scale                                     # (m, d) normalised examples
        self.H = self.A @ self.A.T                                  # (m, m)
        ridge = tolerances.QP_RIDGE * max(float(np.trace(self.H)), 1.0)
        Hr = self.H + ridge * np.eye(self.m)
        self._rinv = None
        if not self.degenerate:
            try:
                R = np.linalg.cholesky(Hr).T                        # Hr = R^T R, R upper
            except np.linalg.LinAlgError:
                Hr = self.H + 1e3 * ridge * np.eye(self.m)
                R = np.linalg.cholesky(Hr).T
            self._rinv = np.linalg.solve(R, np.eye(self.m))        # R^{-1}, upper triangular
        self._C = np.concatenate([np.ones((self.m, 1)), np.eye(self.m)], axis=1)
        self._b = np.concatenate([[1.0], np.zeros(self.m)])

    def normalise(self, G):
        """The query in the normalised problem's units, ``(d,) float64``."""
        return (np.asarray(G, dtype=np.float64) - self.mean) / self.scale

    def weights(self, G):
        """Exact convex weights for one geometry.

        Parameters
        ----------
        G : (d,) float64

        Returns
        -------
        (m,) float64
            Non-negative, summing to 1.
        """
        if self.degenerate:
            return np.full(self.m, 1.0 / self.m)
        g = self.normalise(G)
        if not np.isfinite(g).all():
            raise SolverError("convex projection: the query geometry has NaN or infinite coordinates")
        q = self.A @ g
        H = self.hessian(g)
        try:
            if H is self.H:
                c = quadprog.solve_qp(self._rinv, q, self._C, self._b, meq=1, factorized=True)[0]
            else:
                ridge = tolerances.QP_RIDGE * max(float(np.trace(H)), 1.0)
                c = quadprog.solve_qp(H + ridge * np.eye(self.m), q, self._C, self._b, meq=1)[0]
        except ValueError as exc:
            raise SolverError(f"convex projection failed: {exc}") from None
        return self._polish(c, q, H)

    def hessian(self, g):
        """``H`` of the objective ``c^T H c - 2 q^T c`` (``q = A g``) for the normalised query ``g``.

        ``A A^T`` for eq. 2 (the same array, ``self.H``); the locality term
        adds ``lambda * diag(||g - A_i||^2)``.
        """
        if not self.locality > 0:
            return self.H
        return self.H + np.diag(self.locality * ((self.A - g) ** 2).sum(axis=1))

    def weights_many(self, Gs):
        """Convex weights for many geometries, ``(F, d) -> (F, m)``."""
        Gs = np.asarray(Gs, dtype=np.float64)
        return np.stack([self.weights(g) for g in Gs]) if len(Gs) else np.zeros((0, self.m))

    def _eq_ls(self, support, q, H):
        """Minimiser of f on ``{c : c_j = 0 off support, sum c = 1}`` (minimum norm if not unique)."""
        k = len(support)
        K = np.zeros((k + 1, k + 1))
        K[:k, :k] = H[np.ix_(support, support)]
        K[:k, k] = 1.0
        K[k, :k] = 1.0
        rhs = np.concatenate([q[support], [1.0]])
        return np.linalg.lstsq(K, rhs, rcond=None)[0][:k]

    def _polish(self, c, q, H):
        """Make the active-set solution exact: primal active-set steps from quadprog's answer.

        quadprog solves the ridged problem up to rounding, leaving weights of
        order 1e-11 on examples that belong to the active set (c_i = 0). Here
        weights below ``_ACTIVE`` are set to zero, the equality-constrained
        least squares is solved exactly on the remaining support (no ridge;
        minimum norm where the examples are dependent), and Lawson-Hanson
        style steps drop or add examples until the KKT conditions hold. The
        result is kept only if its objective is no worse than quadprog's.
        """
        c0 = np.where(c > 0, c, 0.0)
        c0 /= c0.sum()
        f0 = self._objective(c0, q, H)
        c = np.where(c0 > _ACTIVE, c0, 0.0)
        c /= c.sum()
        support = list(np.flatnonzero(c > 0))
        for _ in range(3 * self.m + 3):
            # inner loop: exact solve on the support, stepping back to feasibility when needed
            for _ in range(self.m + 1):
                z = self._eq_ls(np.array(support), q, H)
                if z.min() > 0:
                    c = np.zeros(self.m)
                    c[support] = z
                    break
                cs = c[support]
                neg = z <= 0
                alpha = np.min(cs[neg] / (cs[neg] - z[neg]))
                cs = cs + alpha * (z - cs)
                keep = cs > _ACTIVE * 1e-3
                c = np.zeros(self.m)
                c[np.array(support)[keep]] = cs[keep]
                c /= c.sum()
                support = [s for s, k in zip(support, keep) if k]
            grad = 2.0 * (H @ c - q)
            nu = float(grad[support].mean())
            mult = grad - nu
            mult[support] = np.inf
            j = int(np.argmin(mult))
            if not mult[j] < -_DUAL_SLACK:
                break
            support = sorted(support + [j])
        c = np.where(c > 0, c, 0.0)
        c /= c.sum()
        return c if self._objective(c, q, H) <= f0 + 1e-12 * max(1.0, abs(f0)) else c0

    @staticmethod
    def _objective(c, q, H):
        return float(c @ H @ c - 2.0 * q @ c)


def kept_weights(weights):
    """The weights a blend uses: those >= ``tolerances.NEGLIGIBLE_WEIGHT`` (the largest when none is), renormalised.

    Parameters
    ----------
    weights : (m,) float array

    Returns
    -------
    keep : (k,) int64
        Indices of the kept weights, ascending.
    normalised : (k,) float
        Their values divided by their sum.
    """
    w = np.asarray(weights)
    keep = np.flatnonzero(w >= tolerances.NEGLIGIBLE_WEIGHT)
    if len(keep) == 0:
        keep = np.array([int(np.argmax(w))])
    return keep, w[keep] / w[keep].sum()


def check_locality(locality):
    """``locality`` as a float, or a :class:`SolverError` unless it is finite and >= 0."""
    try:
        lam = float(locality)
    except (TypeError, ValueError):
        lam = float("nan")
    if not (np.isfinite(lam) and lam >= 0):
        raise SolverError(f"locality must be a finite number >= 0 (0 is the paper's eq. 2), got {locality!r}")
    return lam


def convex_weights(G, Gi, locality=0.0):
    """Solve eq. 2 exactly for one region (with the locality term when ``locality`` > 0).

    Parameters
    ----------
    G : (d,) float64
        The new expression's coordinates on the region (x0, y0, x1, y1, ...).
    Gi : (m, d) float64
        The examples' coordinates on the region.
    locality : float
        lambda of the locality term (module docstring); 0 is eq. 2.

    Returns
    -------
    (m,) float64
        Convex weights (>= 0, sum 1); with ``locality`` 0, those of the hull
        point closest to ``G``.
    """
    return ConvexProjector(Gi, locality).weights(G)


def kkt_residuals(G, Gi, c, locality=0.0):
    """KKT residuals of a candidate solution of eq. 2 (with its locality term), in the normalised problem.

    With ``f(c) = c^T H c - 2 q^T c`` (normalised units; ``H`` includes the
    locality term) the KKT conditions
    are ``grad_i = nu`` on the support, ``grad_j >= nu`` off it,
    ``(grad_i - nu) c_i = 0``, ``sum c = 1``, ``c >= 0``.

    Parameters
    ----------
    G : (d,) float64
    Gi : (m, d) float64
    c : (m,) float64
    locality : float

    Returns
    -------
    dict with float entries ``stationarity`` (max |grad_i - nu| on the
    support), ``dual`` (max violation of grad_j >= nu), ``complementarity``
    (max |(grad_i - nu) c_i|), ``feasibility`` (max of |sum c - 1| and the
    largest negative weight).
    """
    proj = ConvexProjector(Gi, locality)
    c = np.asarray(c, dtype=np.float64)
    g = proj.normalise(G)
    grad = 2.0 * (proj.hessian(g) @ c - proj.A @ g)
    support = c > 1e-12
    nu = float(np.mean(grad[support])) if support.any() else float(grad.min())
    mult = grad - nu
    return {
        "stationarity": float(np.abs(mult[support]).max()) if support.any() else 0.0,
        "dual": float(max(0.0, -mult[~support].min())) if (~support).any() else 0.0,
        "complementarity": float(np.abs(mult * c).max()),
        "feasibility": float(max(abs(c.sum() - 1.0), max(0.0, -c.min()))),
    }


class RegionSolver:
    """Eq. 2 for every subregion of a layout, for one frame or many.

    Parameters
    ----------
    example_points : (m, n, 2) float64
        The examples' layout points (already in the frame of the queries,
        e.g. similarity-normalised to the standard shape).
    region_points : list of (k_r,) int
        Layout point indices of each region (``Region.points``).
    locality : float
        lambda of the locality term (module docstring); 0 is eq. 2.
    reference : (n, 2) float64 or None
        With a reference geometry, each region's points (examples' and
        queries') are first aligned onto the reference's points of that region
        by their own similarity (module docstring, region alignment); 2D only.
    geometries : list of (m, d_r) float64 or None
        The examples' region geometries, one array per region, as :meth:`region_geometry` makes them
        from ``example_points`` (e.g. kept from an earlier solver, :attr:`geometries`); None makes them.
        The solver is the same either way.

    Attributes
    ----------
    geometries : list of (m, d_r) float64
        Each region's example geometries, one row per example (eq. 2's matrix before centring).
    """

    def __init__(self, example_points, region_points, locality=0.0, reference=None, geometries=None):
        ex = np.asarray(example_points, dtype=np.float64)
        if ex.ndim != 3 or ex.shape[2] not in (2, 3):
            raise SolverError(f"example points must be (m, n, 2|3), got shape {ex.shape}")
        self.m, self.n = ex.shape[:2]
        self.region_points = [np.asarray(p, dtype=np.int64) for p in region_points]
        for r, p in enumerate(self.region_points):
            if len(p) == 0 or p.min() < 0 or p.max() >= self.n:
                raise SolverError(f"region {r} has point indices outside 0..{self.n - 1} or none at all")
        self.reference = None
        if reference is not None:
            ref = np.asarray(reference, dtype=np.float64)
            if ref.shape != (self.n, 2) or ex.shape[2] != 2 or not np.isfinite(ref).all():
                raise SolverError(f"a region alignment reference must be finite (n, 2) = ({self.n}, 2) for 2D "
                                  f"examples, got shape {ref.shape} for examples of shape {ex.shape}")
            self.reference = ref
        self.locality = check_locality(locality)
        if geometries is None:
            geometries = [np.stack([self.region_geometry(e, r) for e in ex]) for r in range(len(self.region_points))]
        elif len(geometries) != len(self.region_points) or any(
                np.shape(g) != (self.m, len(p) * ex.shape[2]) for g, p in zip(geometries, self.region_points)):
            raise SolverError(f"region geometries must be one (m, d) = ({self.m}, 2|3 x points) array per region, "
                              f"got shapes {[np.shape(g) for g in geometries]}")
        self.geometries = [np.asarray(g, dtype=np.float64) for g in geometries]
        self.projectors = [ConvexProjector(g, self.locality) for g in self.geometries]

    def region_geometry(self, points, r):
        """Region ``r``'s points of one geometry as eq. 2's ``(d,)`` vector, aligned onto the reference's if any."""
        p = self.region_points[r]
        P = points[p]
        if self.reference is not None:
            try:
                P = apply_similarity(similarity(P, self.reference[p]), P)
            except GeometryError as exc:
                raise GeometryError(f"region {r}: cannot align its points to the reference: {exc}") from None
        return P.reshape(-1)

    def solve(self, points):
        """Weights of each region for one frame.

        Parameters
        ----------
        points : (n, 2|3) float64

        Returns
        -------
        (R, m) float64
        """
        pts = np.asarray(points, dtype=np.float64)
        return np.stack([pr.weights(self.region_geometry(pts, r)) for r, pr in enumerate(self.projectors)])

    def solve_many(self, frames):
        """Weights for a batch of frames, ``(F, n, 2|3) -> (F, R, m)``."""
        return np.stack([self.solve(f) for f in np.asarray(frames, dtype=np.float64)])


def region_weights(points, example_points, region_points, locality=0.0, reference=None):
    """Eq. 2 for every region; ``points`` (n, 2) gives (R, m), (F, n, 2) gives (F, R, m).

    Parameters
    ----------
    points : (n, 2) or (F, n, 2) float64
    example_points : (m, n, 2) float64
    region_points : list of (k_r,) int
    locality : float
    reference : (n, 2) float64 or None
        As :class:`RegionSolver`'s.

    Returns
    -------
    (R, m) or (F, R, m) float64
    """
    solver = RegionSolver(example_points, region_points, locality, reference)
    pts = np.asarray(points, dtype=np.float64)
    return solver.solve(pts) if pts.ndim == 2 else solver.solve_many(pts)

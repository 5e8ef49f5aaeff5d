"""PCA bases of feature point displacements (paper sec. 10).

For each feature point set, the displacements of its points from the
neutral over the training expressions are flattened (x0, y0, x1, y1, ...)
and their principal directions computed by an SVD of the centred data.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> d = rng.normal(size=(30, 1)) * np.array([1.0, 0.0, 0.5, 0.5])  # rank 1
>>> b = fit_basis(d.reshape(30, 2, 2))
>>> b.basis.shape
(4, 1)
"""

import numpy as np

from .. import tolerances
from .model import FeatureBasis

__all__ = ["fit_basis", "fit_bases", "prior_basis", "project"]

#: Singular values below this fraction of the largest are numerical noise
#: (float64 SVD of at most a few hundred rows), not directions of motion.
_RANK_TOL = 1e-9


#: Default basis size: the fewest components explaining this share of the variance, at most
#: :data:`MAX_COMPONENTS`, chosen by cross-validation on the sample's training points alone
#: (the unknown-point error of motion propagation). Fewer components cannot follow the points,
#: more fit the known points' noise and extrapolate it to the unknown ones.
VARIANCE = 0.99
MAX_COMPONENTS = 15


def fit_basis(displacements, n_components=None, variance=VARIANCE, max_components=MAX_COMPONENTS):
    """PCA basis of one feature set's displacement vectors.

    Parameters
    ----------
    displacements : (m, k, 2) float64
        m training expressions, k points of the set, displacement from the neutral.
    n_components : int or None
        Exact number of components (capped by the data's rank); when None,
        the fewest components whose cumulative explained variance reaches
        ``variance``, at most ``max_components``.
    variance : float in (0, 1]
    max_components : int

    Returns
    -------
    FeatureBasis
        ``mean`` (2k,), ``basis`` (2k, c) with orthonormal columns (each
        column's largest-magnitude entry positive, for determinism),
        ``variance`` (c,) explained variance per component (unbiased, m - 1).
    """
    d = np.asarray(displacements, dtype=np.float64)
    if d.ndim != 3 or d.shape[2] != 2:
        raise ValueError(f"displacements must be (m, k, 2), got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ValueError("displacements contain NaN or infinite values")
    m, k, _ = d.shape
    x = d.reshape(m, 2 * k)
    mean = x.mean(axis=0) if m else np.zeros(2 * k)
    if m < 2:
        return FeatureBasis(mean=mean, basis=np.zeros((2 * k, 0)), variance=np.zeros(0))
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    rank = int(np.sum(s > _RANK_TOL * max(s[0], 1e-300))) if s.size else 0
    var = s[:rank] ** 2 / (m - 1)
    if n_components is not None:
        c = min(int(n_components), rank)
    elif rank == 0:
        c = 0
    else:
        frac = np.cumsum(var) / var.sum()
        c = int(np.searchsorted(frac, variance - 1e-12) + 1)
        c = min(c, rank, int(max_components))
    basis = vt[:c].T.copy()
    for j in range(c):
        if basis[np.argmax(np.abs(basis[:, j])), j] < 0:
            basis[:, j] = -basis[:, j]
    return FeatureBasis(mean=mean, basis=basis, variance=var[:c].copy())


def fit_bases(layout, displacements, **kw):
    """One basis per feature set of ``layout``.

    Parameters
    ----------
    layout : Layout
    displacements : (m, n, 2) float64
        Displacements of all layout points.

    Returns
    -------
    dict str -> FeatureBasis
    """
    d = np.asarray(displacements, dtype=np.float64)
    return {fs.name: fit_basis(d[:, fs.points], **kw) for fs in layout.feature_sets}


def prior_basis(displacements, n_components=tolerances.PRIOR_COMPONENTS):
    """The shape prior: one PCA of all layout points' displacements, keeping every expression's coefficients.

    Parameters
    ----------
    displacements : (m, n, 2) float64

    Returns
    -------
    FeatureBasis
        With ``samples`` (m, c), the coefficients of each expression (the
        neighbourhoods of :func:`usdexpr.core.propagation.prior_fit`).
    """
    d = np.asarray(displacements, dtype=np.float64)
    b = fit_basis(d, n_components=n_components)
    b.samples = (d.reshape(len(d), -1) - b.mean) @ b.basis
    return b


def project(basis, displacement):
    """Best approximation of a set's displacement in its PCA subspace (sec. 10.1's Proj).

    Parameters
    ----------
    basis : FeatureBasis
    displacement : (k, 2) float64

    Returns
    -------
    (k, 2) float64
    """
    x = np.asarray(displacement, dtype=np.float64).reshape(-1) - basis.mean
    y = basis.mean + basis.basis @ (basis.basis.T @ x)
    return y.reshape(-1, 2)

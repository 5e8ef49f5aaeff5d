"""2D similarity motion (paper sec. 12, eq. 8-9).

A similarity ``T(a, b, tx, ty)`` maps ``(x, y)`` to
``(a x - b y + tx, b x + a y + ty)``: rotation and uniform scale
``s = hypot(a, b)``, then translation. :func:`similarity` solves eq. 9 in
closed form (weighted least squares, centroids first).

Examples
--------
>>> import numpy as np
>>> src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
>>> dst = apply_similarity((0.0, 2.0, 5.0, -1.0), src)   # 90 degrees, scale 2
>>> np.allclose(similarity(src, dst), (0.0, 2.0, 5.0, -1.0))
True
"""

import numpy as np

from ..errors import GeometryError

__all__ = ["similarity", "apply_similarity", "invert_similarity", "compose_similarity", "IDENTITY"]

#: The identity similarity.
IDENTITY = (1.0, 0.0, 0.0, 0.0)


def similarity(src, dst, weights=None):
    """Least-squares similarity mapping ``src`` onto ``dst`` (eq. 9).

    Parameters
    ----------
    src, dst : (n, 2) float64
        Corresponding points; n >= 2 and ``src`` not all coincident.
    weights : (n,) float64 or None
        Non-negative per-point weights (all 1 when None).

    Returns
    -------
    (a, b, tx, ty) : tuple of float
        Minimiser of ``sum_i w_i || T(src_i) - dst_i ||^2``.

    Raises
    ------
    GeometryError
        If the weighted source points are all at one position.
    """
    p = np.asarray(src, dtype=np.float64)
    q = np.asarray(dst, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 2:
        raise GeometryError(f"similarity needs two (n, 2) arrays of equal shape, got {p.shape} and {q.shape}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(p),) or (w < 0).any() or w.sum() <= 0:
        raise GeometryError(f"similarity weights must be {len(p)} non-negative values with a positive sum")
    w = w / w.sum()
    cp = w @ p
    cq = w @ q
    pc = p - cp
    qc = q - cq
    den = float(w @ (pc ** 2).sum(axis=1))
    if not den > 1e-24 * max(1.0, float(np.abs(p).max()) ** 2):
        raise GeometryError("similarity: the source points coincide; need at least two distinct points")
    a = float(w @ (pc[:, 0] * qc[:, 0] + pc[:, 1] * qc[:, 1])) / den
    b = float(w @ (pc[:, 0] * qc[:, 1] - pc[:, 1] * qc[:, 0])) / den
    tx = float(cq[0] - (a * cp[0] - b * cp[1]))
    ty = float(cq[1] - (b * cp[0] + a * cp[1]))
    return (a, b, tx, ty)


def apply_similarity(params, points):
    """Apply ``T(a, b, tx, ty)`` to points.

    Parameters
    ----------
    params : (a, b, tx, ty)
    points : (n, 2) float64 (or (..., 2))

    Returns
    -------
    (n, 2) float64
    """
    a, b, tx, ty = (float(v) for v in params)
    p = np.asarray(points, dtype=np.float64)
    out = np.empty_like(p)
    out[..., 0] = a * p[..., 0] - b * p[..., 1] + tx
    out[..., 1] = b * p[..., 0] + a * p[..., 1] + ty
    return out


def invert_similarity(params):
    """The inverse similarity ``T^{-1}``.

    Parameters
    ----------
    params : (a, b, tx, ty)

    Returns
    -------
    (a', b', tx', ty') : tuple of float

    Raises
    ------
    GeometryError
        If the scale is zero.
    """
    a, b, tx, ty = (float(v) for v in params)
    s2 = a * a + b * b
    if s2 <= 0.0:
        raise GeometryError(f"similarity {tuple(params)} has zero scale and cannot be inverted")
    ia, ib = a / s2, -b / s2
    return (ia, ib, -(ia * tx - ib * ty), -(ib * tx + ia * ty))


def compose_similarity(first, second):
    """The similarity ``second o first`` (apply ``first``, then ``second``)."""
    a1, b1, x1, y1 = (float(v) for v in first)
    a2, b2, x2, y2 = (float(v) for v in second)
    return (a2 * a1 - b2 * b1, b2 * a1 + a2 * b1, a2 * x1 - b2 * y1 + x2, b2 * x1 + a2 * y1 + y2)

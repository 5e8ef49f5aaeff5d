"""Choosing the example expressions from a capture (paper sec. 14).

The paper captures 30-40 expressions of a subject and selects the examples
"based on the intuitive criteria that the example expressions should be
sufficiently different from each other while covering all the expressions in
the captured images". Synthesis (sec. 6) projects each subregion's geometry
onto the convex hull of the examples' geometry of that subregion, so what an
example set must cover is every subregion's hull, not the whole face's:

    cost(S) = sum_r  sum_p  dist(G_p^R, conv{G_i^R : i in S})^2 / scale_r

over the captured expressions ``p`` and the face subregions ``r``, each
region's distances in units of its own motion (``scale_r``, the captured
expressions' summed squared displacement of the region), so that the brows
count as much as the jaw. :func:`select_examples` grows ``S`` greedily from
the neutral. Each step scores every candidate ``c`` by how much the segment
from each query's nearest hull point to ``c`` (which lies in the grown hull)
brings the query closer, a lower bound on its true gain computed for all
candidates at once, adds the best, and projects exactly onto the grown hulls
(:class:`~usdexpr.core.qp.ConvexProjector`) the queries the new example can
move (the others keep their nearest point).

Farthest-point selection (:func:`usdexpr.sample.expressions.farthest_points`)
picks the extremes of the whole-face motion and covers the regions that move
most, mouth and jaw; region cover spreads the examples over every region.
The teeth examples (sec. 8) are chosen the same way among the open mouths
(:func:`mouth_openings`), by the teeth region's cover, starting from the face
examples.
"""

import numpy as np

from .qp import ConvexProjector
from .regions import polygon_area

__all__ = ["hull_points", "hull_sq_distances", "mouth_openings", "select_examples"]


def hull_sq_distances(examples, queries):
    """Squared distance of each query to the convex hull of the examples (eq. 2's residual).

    Parameters
    ----------
    examples : (m, d) float64
    queries : (q, d) float64

    Returns
    -------
    (q,) float64
    """
    X = np.asarray(queries, dtype=np.float64)
    return ((X - hull_points(examples, X)) ** 2).sum(axis=1)


def hull_points(examples, queries):
    """Nearest point of the convex hull of the examples to each query, ``(q, d) float64``.

    One example is a point, two a segment (closed form); more go through
    eq. 2's QP (:class:`~usdexpr.core.qp.ConvexProjector`).
    """
    E = np.asarray(examples, dtype=np.float64)
    X = np.asarray(queries, dtype=np.float64)
    if len(E) == 1:
        return np.repeat(E[:1], len(X), axis=0)
    if len(E) == 2:
        u = E[1] - E[0]
        t = np.clip((X - E[0]) @ u / max(float(u @ u), 1e-300), 0.0, 1.0)
        return E[0] + t[:, None] * u
    return ConvexProjector(E).weights_many(X) @ E


def select_examples(displacements, regions, k, start=0, queries=None, candidates=None, with_uncovered=False):
    """Greedy region-cover selection of ``k`` examples (see the module docstring).

    Parameters
    ----------
    displacements : (N, n, d) float64
        Every candidate expression's layout points (d = 2 or 3), as
        displacements from the neutral after head motion is removed.
    regions : list of (k_r,) int
        The face subregions' point indices (``Region.points``).
    k : int
        How many to select, ``start`` included.
    start : int or sequence of int
        The first example (the neutral), or the examples already chosen (the
        face examples, when choosing the teeth examples that share the teeth
        region's hull with them).
    queries : (q,) int or None
        The expressions the hulls must cover (default: all N).
    candidates : (c,) int or None
        The expressions that may be picked (default: all N).
    with_uncovered : bool
        Also return, after each pick, the cost in units of the regions'
        motion averaged over the regions: the share of the queries' motion
        still outside the hulls (1 with the neutral alone as ``start``).

    Returns
    -------
    list of int
        Selected indices into ``displacements``, in pick order, ``start`` first.
    list of float
        With ``with_uncovered``: one value per pick after the ``start`` ones,
        preceded by the value for ``start``.
    """
    D = np.asarray(displacements, dtype=np.float64)
    N = len(D)
    sel = [int(i) for i in np.atleast_1d(np.asarray(start, dtype=np.int64))]
    allowed = np.zeros(N, bool)
    allowed[np.arange(N) if candidates is None else np.asarray(candidates, dtype=np.int64)] = True
    allowed[sel] = False
    if not len(sel) <= k <= len(sel) + int(allowed.sum()):
        raise ValueError(f"cannot select {k} examples from {len(sel)} chosen and {int(allowed.sum())} candidates")
    q = np.arange(N) if queries is None else np.asarray(queries, dtype=np.int64)
    feats = [D[:, np.asarray(p, dtype=np.int64)].reshape(N, -1) for p in regions]
    queried = [f[q] for f in feats]                                  # (Q, d) per region, gathered once
    scales = [max(float(((x - f[sel[0]]) ** 2).sum()), 1e-300) for f, x in zip(feats, queried)]
    proj = [hull_points(f[sel], x) for f, x in zip(feats, queried)]  # nearest hull point of each query

    def uncovered():
        return sum(float(((x - p) ** 2).sum()) / s for x, s, p in zip(queried, scales, proj)) / len(feats)

    left = [uncovered()] if with_uncovered else None
    while len(sel) < k:
        cand = np.flatnonzero(allowed)
        gain = np.zeros(len(cand))
        for f, x, s, p in zip(feats, queried, scales, proj):
            fc = f[cand]
            v = x - p                                      # (Q, d) query minus its hull point
            # with u = candidate - hull point: v.u and |u|^2 for every (candidate, query), as products
            vu = fc @ v.T - (v * p).sum(axis=1)
            uu = (fc ** 2).sum(axis=1)[:, None] - 2.0 * (fc @ p.T) + (p ** 2).sum(axis=1)
            np.maximum(uu, 0.0, out=uu)
            t = np.clip(vu / np.maximum(uu, 1e-300), 0.0, 1.0)
            gain += (2.0 * t * vu - t * t * uu).sum(axis=1) / s
        c = int(cand[np.argmax(gain)])
        sel.append(c)
        allowed[c] = False
        # A query whose hull point p does not move towards the new vertex c ((x - p).(c - p) <= 0) keeps p:
        # every point of the grown hull is on a segment [h, c] with h in the old hull, where the
        # optimality condition (x - p).(y - p) <= 0 holds at both ends. Only the others are projected again.
        for f, x, p in zip(feats, queried, proj):
            move = np.flatnonzero(((x - p) * (f[c] - p)).sum(axis=1) > 0)
            if len(move):
                p[move] = hull_points(f[sel], x[move])
        if with_uncovered:
            left.append(uncovered())
    return (sel, left) if with_uncovered else sel


def mouth_openings(layout, points, region):
    """How far each expression's mouth is open: the area of ``region``'s polygon over the face outline's.

    Parameters
    ----------
    layout : Layout
    points : sequence of (n, 2) float64
        The expressions' layout points.
    region : Region
        The teeth region (its polygon may use the layout's margin points).

    Returns
    -------
    (N,) float64
    """
    return np.array([polygon_area(layout.with_margin(p)[region.polygon])
                     / max(polygon_area(p[layout.outline]), 1e-12) for p in points])

"""Motion propagation (sec. 10.1) as a cached affine map per known-point set, for interactive drags.

With the known set ``T`` fixed, every step of MotionPropagation is affine in
the known displacements ``dv``: the reset ``dV(T) = dv`` and each projection
``Proj(dV, F) = m + B B^T (dV(F) - m)``, visited in an order that depends on
``T`` only. So after ``i`` iterations ``dV_i = X_i [1, dv]`` for matrices
``X_i`` that one batched run computes (one column for the constant part, one
per known coordinate). A drag keeps ``T`` fixed for many events: after the
first event each one costs a few small matrix products instead of a full
propagation. The stop criterion (mean change of the known points between
iterations below ``tol``) is evaluated on the same maps, so the result equals
:meth:`usdexpr.core.propagation.MotionPropagation.run` up to rounding.
"""

import threading
from collections import OrderedDict

import numpy as np


class AffinePropagation:
    """Cached affine maps over a :class:`~usdexpr.core.propagation.MotionPropagation`.

    Parameters
    ----------
    propagation : usdexpr.core.propagation.MotionPropagation
    max_iter : int
    tol : float
    cache_size : int
        Known sets whose maps are kept (least recently used dropped).
    """

    def __init__(self, propagation, max_iter, tol, cache_size=6):
        self.mp = propagation
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.cache_size = int(cache_size)
        self._cache = OrderedDict()
        self._lock = threading.Lock()

    def maps(self, known_idx):
        """``(max_iter, n, 2, 1 + 2k) float64``: the state after each iteration as an affine map of dv."""
        T = np.asarray(known_idx, dtype=np.int64)
        key = T.tobytes()
        with self._lock:
            X = self._cache.get(key)
            if X is not None:
                self._cache.move_to_end(key)
                return X
        X = self._build(T)
        with self._lock:
            self._cache[key] = X
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
        return X

    def _build(self, T):
        mp = self.mp
        k = len(T)
        # the visit order of one iteration depends on T only: take it from a real run
        first = mp.run(T, np.zeros((k, 2)), max_iter=1, tol=self.tol)
        names = {s["name"]: j for j, s in enumerate(mp.sets)}
        order = [names[name] for name in first.processed[0]]
        C = 1 + 2 * k
        DV = np.zeros((k, 2, C))
        DV.reshape(2 * k, C)[:, 1:] = np.eye(2 * k)
        X = np.zeros((mp.n, 2, C))
        out = np.empty((self.max_iter, mp.n, 2, C))
        for it in range(self.max_iter):
            X[T] = DV
            for j in order:
                s = mp.sets[j]
                pts, B, m = s["points"], s["basis"], s["mean"]
                x = X[pts].reshape(2 * len(pts), C)
                y = B @ (B.T @ x)
                y[:, 0] += m - B @ (B.T @ m)
                X[pts] = y.reshape(len(pts), 2, C)
            out[it] = X
        return out

    def run(self, known_idx, known_disp):
        """Displacements of all points, ``(n, 2) float64``, known points set to ``known_disp``.

        Parameters
        ----------
        known_idx : (k,) int64
        known_disp : (k, 2) float64
        """
        T = np.asarray(known_idx, dtype=np.int64)
        dv = np.asarray(known_disp, dtype=np.float64).reshape(len(T), 2)
        X = self.maps(T)
        c = np.concatenate([[1.0], dv.reshape(-1)])
        known = X[:, T] @ c  # (max_iter, k, 2): the known points after each iteration
        # the first iteration whose mean progress of the known points is below tol (all at once, the same sums)
        progress = np.linalg.norm(known[1:] - known[:-1], axis=2).mean(axis=1)
        below = np.flatnonzero(progress < self.tol)
        stop = int(below[0]) + 1 if len(below) else self.max_iter - 1
        disp = X[stop] @ c
        disp[T] = dv
        return disp

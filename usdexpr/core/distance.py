"""Exact Euclidean nearest-pixel queries on binary images.

:func:`squared_distances` gives every pixel's exact squared Euclidean
distance (in pixels, between pixel centres) to the nearest pixel of a binary
image's features, from OpenCV's exact distance transform
(``cv2.DIST_MASK_PRECISE``: Felzenszwalb and Huttenlocher's lower envelope of
parabolas, multi-threaded). The squared distance of two pixel centres is an
integer, and OpenCV's float32 square root of it determines it exactly.

:func:`nearest_features` then finds, for chosen pixels only, *which* feature
pixel is the nearest: among the few lattice offsets whose squared length is
the pixel's squared distance, the first that lands on a feature, in the order
``scipy.ndimage.distance_transform_edt`` breaks ties (Maurer's algorithm,
along each column and then along each row: the smallest column, then the
smallest row).
Together they give what ``distance_transform_edt(~features,
return_indices=True)`` gives, index for index, at a fraction of its cost when
the queried pixels are few.

Examples
--------
>>> import numpy as np
>>> f = np.zeros((5, 5), dtype=bool)
>>> f[0, 0] = f[4, 4] = True
>>> n = squared_distances(f)
>>> int(n[2, 2]), int(n[0, 1])
(8, 1)
>>> rows, cols = nearest_features(f, np.array([2]), np.array([2]), n[2:3, 2])
>>> int(rows[0]), int(cols[0])
(0, 0)
"""

import cv2
import numpy as np

__all__ = ["squared_distances", "nearest_features", "lattice_offsets"]


def squared_distances(features, flat=None):
    """Exact squared Euclidean distance of every pixel (or of the pixels ``flat``) to the nearest feature pixel.

    Parameters
    ----------
    features : (H, W) bool
        True at the feature pixels.
    flat : (P,) int or None
        Flat (row-major) indices of the pixels wanted; all pixels when None.

    Returns
    -------
    (H, W) int64, or (P,) int64 with ``flat``
        0 on the features; -1 everywhere when there is no feature.
    """
    feat = np.ascontiguousarray(features, dtype=bool)
    shape = feat.shape if flat is None else (len(flat),)
    if not feat.any():
        return np.full(shape, -1, dtype=np.int64)
    free = np.ascontiguousarray(~feat).view(np.uint8)          # non-zero = not a feature
    d = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    if flat is not None:
        d = np.take(d.reshape(-1), np.asarray(flat, dtype=np.int64))
    return np.rint(np.square(d, dtype=np.float64)).astype(np.int64).reshape(shape)


_OFFSETS = {}


def lattice_offsets(max_sq):
    """Every offset ``(dr, dc)`` with ``dr^2 + dc^2 <= L``, in tie order, with an index by squared length.

    ``L >= max_sq`` is the square of the next power of two above ``sqrt(max_sq)``
    (the tables are kept per such ``L``, so there are few of them).
    Returns ``(dr (K,) int64, dc (K,) int64, start (L + 2,) int64)``:
    the offsets of squared length ``n`` are ``start[n]:start[n + 1]``, sorted
    by ``dc`` then ``dr`` (the order :func:`nearest_features` tries them).
    """
    r = 1 << int(np.floor(np.sqrt(max(int(max_sq), 0)))).bit_length()
    max_sq = r * r
    if max_sq not in _OFFSETS:
        dr, dc = np.mgrid[-r:r + 1, -r:r + 1]
        dr, dc = dr.ravel().astype(np.int64), dc.ravel().astype(np.int64)
        n = dr * dr + dc * dc
        ok = n <= max_sq
        dr, dc, n = dr[ok], dc[ok], n[ok]
        order = np.lexsort((dr, dc, n))
        dr, dc, n = dr[order], dc[order], n[order]
        start = np.searchsorted(n, np.arange(max_sq + 2)).astype(np.int64)
        _OFFSETS[max_sq] = (dr, dc, start)
    return _OFFSETS[max_sq]


def nearest_features(features, rows, cols, sq):
    """The nearest feature pixel of each given pixel, ties broken as ``scipy.ndimage.distance_transform_edt``.

    Parameters
    ----------
    features : (H, W) bool
    rows, cols : (P,) int
        The query pixels.
    sq : (P,) int64
        Their exact squared distances to the nearest feature
        (:func:`squared_distances` at ``(rows, cols)``).

    Returns
    -------
    rows, cols : (P,) int64
        The nearest feature pixel: of those at squared distance ``sq``, the
        one with the smallest column, then the smallest row.

    Raises
    ------
    ValueError
        When some pixel has no feature at its squared distance (``sq`` not exact).
    """
    feat = np.ascontiguousarray(features, dtype=bool)
    h, w = feat.shape
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    sq = np.asarray(sq, dtype=np.int64)
    if not len(sq):
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    dr, dc, start = lattice_offsets(int(sq.max()))
    # the image padded by the largest offset, so every candidate is a valid index (the pad holds no feature)
    pad = int(np.abs(dr).max(initial=0))
    pw = w + 2 * pad
    padded = np.zeros((h + 2 * pad, pw), dtype=bool)
    padded[pad:pad + h, pad:pad + w] = feat
    padded = padded.reshape(-1)
    step = dr * pw + dc
    base = (rows + pad) * pw + (cols + pad)
    lo, hi = start[sq], start[sq + 1]
    at = np.empty(len(sq), dtype=np.int64)
    todo = np.arange(len(sq))
    j = 0
    while len(todo):
        idx = lo[todo] + j
        spent = idx >= hi[todo]
        if spent.any():
            raise ValueError(f"{int(spent.sum())} pixels have no feature at their squared distance")
        cand = base[todo] + step[idx]
        hit = padded[cand]
        at[todo[hit]] = cand[hit]
        todo = todo[~hit]
        j += 1
    r, c = np.divmod(at, pw)
    return r - pad, c - pad

"""Piecewise-affine image warps over a layout triangulation (paper sec. 5.2, 7).

A warp maps an image whose feature points are ``src_points`` to the geometry
``dst_points``: every destination pixel centre inside a triangle of the
destination geometry is expressed in that triangle's barycentric coordinates,
the same barycentrics give a position in the source triangle, and the source
image is sampled there: bilinearly (:func:`sample_bilinear`, the default of
:meth:`Warp.apply` and :func:`warp_image`), with Keys' cubic
(:func:`sample_cubic`) or with OpenCV's remap (:func:`sample_remap`, what
synthesis uses).

Conventions (see :mod:`usdexpr.core.model`): points are pixels, x right, y
down, origin at the top-left pixel's corner, so pixel (row r, column c) has its
centre at (c + 0.5, r + 0.5). Sizes are ``(width, height)``. Triangulations
index the layout points followed by the margin points
(``layout.with_margin(points)``).

Examples
--------
>>> import numpy as np
>>> pts = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0], [8.0, 8.0]])
>>> tris = np.array([[0, 1, 2], [1, 3, 2]])
>>> img = np.random.default_rng(0).random((8, 8, 3)).astype(np.float32)
>>> out, covered = warp_image(img, pts, pts, tris)
>>> bool(covered.all()) and bool(np.allclose(out, img))
True
"""

import os
import threading

import cv2
import numpy as np

from .. import tolerances

__all__ = ["raster_ids", "raster_triangles", "warp_image", "Warp", "folded_triangles", "sample_bilinear",
           "sample_cubic", "sample_remap", "remap_footprint", "signed_areas", "source_positions",
           "barycentric_coordinates", "scatter_rows", "gather_rows"]


def signed_areas(points, triangles):
    """Signed area of each triangle (positive = counter-clockwise in x-right, y-up terms).

    Parameters
    ----------
    points : (N, 2) float64
    triangles : (t, 3) int

    Returns
    -------
    (t,) float64
    """
    p = np.asarray(points, dtype=np.float64)[np.asarray(triangles)]
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def folded_triangles(points, triangles, reference):
    """Triangles whose orientation in ``points`` differs from their orientation in ``reference``.

    A triangle counts as folded when its signed area, measured in the
    reference orientation, is at most ``tolerances.FOLD_AREA_FRACTION`` times
    its reference area (so degenerate triangles count as folded too).

    Parameters
    ----------
    points : (N, 2) float64
    triangles : (t, 3) int
    reference : (N, 2) float64

    Returns
    -------
    (k,) int64
        Ids of the folded triangles, ascending.
    """
    a = signed_areas(points, triangles)
    r = signed_areas(reference, triangles)
    s = a * np.sign(r)
    return np.flatnonzero(s <= tolerances.FOLD_AREA_FRACTION * np.abs(r)).astype(np.int64)


def _triangle_coefficients(points, triangles):
    """Per triangle, the affine map pixel position -> (l1, l2) barycentrics.

    Returns ``coef (t, 2, 3)`` with ``l_k = coef[t, k-1] @ (x, y, 1)`` and a
    validity flag ``(t,) bool`` (False for degenerate triangles).
    """
    p = np.asarray(points, dtype=np.float64)[triangles]
    p0 = p[:, 0]
    e1 = p[:, 1] - p0
    e2 = p[:, 2] - p0
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    scale = np.maximum(np.abs(e1).max(axis=1), np.abs(e2).max(axis=1))
    ok = np.abs(det) > 1e-12 * np.maximum(scale, 1e-300) ** 2
    inv_det = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    # [l1, l2] = inv([e1 e2]) @ (q - p0);  inv = 1/det [[e2y, -e2x], [-e1y, e1x]]
    m = np.empty((len(triangles), 2, 2))
    m[:, 0, 0] = e2[:, 1] * inv_det
    m[:, 0, 1] = -e2[:, 0] * inv_det
    m[:, 1, 0] = -e1[:, 1] * inv_det
    m[:, 1, 1] = e1[:, 0] * inv_det
    coef = np.empty((len(triangles), 2, 3))
    coef[:, :, :2] = m
    coef[:, :, 2] = -np.einsum("tij,tj->ti", m, p0)
    return coef, ok


def raster_ids(points, triangles, width, height):
    """Triangle id of each pixel centre, flat, with each triangle's barycentric coefficients.

    Scanline rasterisation vectorised over all (triangle, row) pairs: each
    row's pixel-centre interval inside a triangle comes from the crossings of
    the row's centre line with the triangle's edges. A shared edge's crossing
    is computed from the same endpoints in the same order in both triangles, so
    centres on the edge belong to both (the later triangle wins) and there are
    no cracks. The runs are laid into the raster in one pass (:func:`_fill_runs`).

    Parameters
    ----------
    points : (N, 2) float64
        Vertex positions in pixels.
    triangles : (t, 3) int
    width, height : int
        Raster size.

    Returns
    -------
    ids : (H*W,) int32
        Triangle id covering each pixel centre (row-major), -1 outside every
        triangle; where triangles overlap the highest id wins.
    coef : (t, 2, 3) float64
        Per triangle, the affine map pixel position -> barycentrics (l1, l2):
        ``l_k = coef[t, k-1] @ (x, y, 1)``, ``l0 = 1 - l1 - l2``; zero for
        degenerate triangles.
    """
    tris = np.asarray(triangles, dtype=np.int64)
    pts = np.asarray(points, dtype=np.float64)
    coef, ok = _triangle_coefficients(pts, tris)
    p = pts[tris]                                             # (t, 3, 2)
    r0 = np.clip(np.ceil(p[:, :, 1].min(axis=1) - 0.5), 0, height).astype(np.int64)
    r1 = np.clip(np.floor(p[:, :, 1].max(axis=1) - 0.5) + 1, 0, height).astype(np.int64)
    r1 = np.where(ok, np.maximum(r1, r0), r0)
    nrows = r1 - r0
    total_rows = int(nrows.sum())
    if total_rows == 0:
        return np.full(height * width, -1, dtype=np.int32), coef
    tri_of_row = np.repeat(np.arange(len(tris)), nrows)
    first = np.cumsum(nrows) - nrows
    rows = np.arange(total_rows) - np.repeat(first - r0, nrows)
    yc = rows + 0.5
    xl = np.full(total_rows, np.inf)
    xr = np.full(total_rows, -np.inf)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        vi, vj = tris[:, i], tris[:, j]
        swap = vi > vj                                        # canonical endpoint order
        lo_v = np.where(swap, vj, vi)
        hi_v = np.where(swap, vi, vj)
        # per triangle first, then per row: gathers of (t,) columns instead of (rows, 2) rows
        x0, y0 = pts[lo_v, 0][tri_of_row], pts[lo_v, 1][tri_of_row]
        x1, y1 = pts[hi_v, 0][tri_of_row], pts[hi_v, 1][tri_of_row]
        dy = y1 - y0
        hit = (dy != 0) & (yc >= np.minimum(y0, y1)) & (yc <= np.maximum(y0, y1))
        with np.errstate(divide="ignore", invalid="ignore"):
            x = x0 + (yc - y0) * ((x1 - x0) / dy)
        x = np.clip(x, np.minimum(x0, x1), np.maximum(x0, x1))
        xl = np.where(hit, np.minimum(xl, x), xl)
        xr = np.where(hit, np.maximum(xr, x), xr)
    valid = xl <= xr
    c0 = np.clip(np.ceil(np.where(valid, xl, 0.0) - 0.5), 0, width).astype(np.int64)
    c1 = np.clip(np.floor(np.where(valid, xr, -1.0) - 0.5) + 1, 0, width).astype(np.int64)
    run = np.where(valid, np.maximum(c1 - c0, 0), 0)
    some = np.flatnonzero(run > 0)
    if not len(some):
        return np.full(height * width, -1, dtype=np.int32), coef
    starts = rows[some] * width + c0[some]
    run, tid = run[some], tri_of_row[some].astype(np.int32)
    return _fill_runs(height * width, starts, run, tid), coef


def _fill_runs(size, starts, run, tid):
    """A flat ``(size,) int32`` raster, -1 but in each run ``[starts, starts + run)``: ``tid``, the highest id winning.

    The runs that overlap no other run are laid down in one :func:`numpy.repeat`
    of runs and the gaps between them; the few that overlap another (centres on
    a shared edge, folded triangles) are then written in ascending id order,
    as if every run had been written in that order. ``tid`` is ascending.
    """
    order = np.argsort(starts, kind="stable")
    s, e = starts[order], starts[order] + run[order]
    # a run overlaps an earlier one (in start order) when some earlier end passes its start, a later one when
    # the next start comes before its end
    clash = np.zeros(len(s), dtype=bool)
    if len(s) > 1:
        clash[1:] = np.maximum.accumulate(e[:-1]) > s[1:]
        clash[:-1] |= s[1:] < e[:-1]
    clean = np.flatnonzero(~clash)
    cs, ce = s[clean], e[clean]
    gaps = np.empty(len(clean) + 1, dtype=np.int64)
    gaps[0] = cs[0] if len(clean) else size
    if len(clean):
        gaps[1:-1] = cs[1:] - ce[:-1]
        gaps[-1] = size - ce[-1]
    vals = np.full(2 * len(clean) + 1, -1, dtype=np.int32)
    vals[1::2] = tid[order[clean]]
    lens = np.empty(2 * len(clean) + 1, dtype=np.int64)
    lens[0::2] = gaps
    lens[1::2] = ce - cs
    out = np.repeat(vals, lens)
    dirty = np.sort(order[clash])                         # back in ascending id order
    if len(dirty):
        r = run[dirty]
        offs = np.cumsum(r) - r
        flat = np.arange(int(r.sum()), dtype=np.int64) + np.repeat(starts[dirty] - offs, r)
        out[flat] = np.repeat(tid[dirty], r)
    return out


def _bary_at(k, x, y):
    """Barycentrics ``(P, 3) float64`` of positions ``(x, y)`` from per-position coefficients ``k (P, 2, 3)``."""
    l1 = k[:, 0, 0] * x + k[:, 0, 1] * y + k[:, 0, 2]
    l2 = k[:, 1, 0] * x + k[:, 1, 1] * y + k[:, 1, 2]
    return np.stack([1.0 - l1 - l2, l1, l2], axis=1)


def _barycentrics(flat, tri_ids, coef, width):
    """Barycentrics ``(P, 3) float64`` of the pixel centres ``flat`` in triangles ``tri_ids``."""
    x = (flat % width).astype(np.float64) + 0.5
    y = (flat // width).astype(np.float64) + 0.5
    return _bary_at(coef[tri_ids], x, y)


def barycentric_coordinates(xy, points, triangles, tri_ids):
    """Barycentric coordinates of positions in given triangles (float64 throughout).

    Parameters
    ----------
    xy : (P, 2) float64
    points : (N, 2) float64
    triangles : (t, 3) int
    tri_ids : (P,) int

    Returns
    -------
    (P, 3) float64
        Weights of the triangles' vertices; ``bary @ vertices`` gives back ``xy``.
    """
    coef, _ = _triangle_coefficients(points, np.asarray(triangles, dtype=np.int64))
    x = np.asarray(xy, dtype=np.float64)
    return _bary_at(coef[np.asarray(tri_ids)], x[:, 0], x[:, 1])


def raster_triangles(points, triangles, size):
    """Rasterise a triangulated geometry at pixel centres.

    Parameters
    ----------
    points : (N, 2) float64
        Vertex positions in pixels.
    triangles : (t, 3) int
    size : (int, int)
        ``(width, height)`` of the raster.

    Returns
    -------
    tri : (H, W) int32
        Triangle id covering each pixel centre, -1 outside every triangle.
        Where triangles overlap (folded geometry), the highest id wins.
    bary : (H, W, 3) float32
        Barycentric coordinates of the pixel centre in its triangle (weights of
        the triangle's three vertices, in the order of ``triangles``); 0 outside.
    """
    width, height = int(size[0]), int(size[1])
    ids, coef = raster_ids(points, triangles, width, height)
    flat = np.flatnonzero(ids >= 0)
    bary = np.zeros((height * width, 3), dtype=np.float32)
    bary[flat] = _barycentrics(flat, ids[flat], coef, width)
    return ids.reshape(height, width), bary.reshape(height, width, 3)


def _bilinear_cells(xy, width, height):
    """The 2x2 cells bilinear samples at ``xy`` read: flat index of each top-left pixel and the fractions.

    Positions are clamped to the pixel centres (edge pixels repeat outside).
    Returns ``(base (P,) int64, fu (P,) float64, fv (P,) float64)``.
    """
    u = xy[:, 0] - 0.5
    v = xy[:, 1] - 0.5
    np.clip(u, 0.0, width - 1.0, out=u)
    np.clip(v, 0.0, height - 1.0, out=v)
    i0 = u.astype(np.int64)
    np.minimum(i0, width - 2, out=i0)
    j0 = v.astype(np.int64)
    np.minimum(j0, height - 2, out=j0)
    fu = u - i0
    fv = v - j0
    base = j0 * width
    base += i0
    return base, fu, fv


def sample_bilinear(image, xy):
    """Sample an image bilinearly at pixel positions (edge pixels are repeated outside).

    Parameters
    ----------
    image : (H, W, C) float32
    xy : (P, 2) float64
        Positions in pixel coordinates (corner origin; centres at +0.5).

    Returns
    -------
    (P, C) float32
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    h, w = img.shape[:2]
    if h < 2 or w < 2:
        img = np.pad(img, ((0, max(0, 2 - h)), (0, max(0, 2 - w)), (0, 0)), mode="edge")
        h, w = img.shape[:2]
    flat_img = img.reshape(h * w, -1)
    base, fu, fv = _bilinear_cells(xy, w, h)
    fu = fu.astype(np.float32)[:, None]
    fv = fv.astype(np.float32)[:, None]
    a = gather_rows(flat_img, base)
    b = gather_rows(flat_img, base + 1)
    base += w
    c = gather_rows(flat_img, base)
    d = gather_rows(flat_img, base + 1)
    b -= a
    b *= fu
    a += b
    d -= c
    d *= fu
    c += d
    c -= a
    c *= fv
    a += c
    return a


def sample_cubic(image, xy):
    """Sample an image with Keys' cubic convolution (a = -0.5) at pixel positions (edge pixels repeated).

    Sharper than :func:`sample_bilinear` (it reproduces quadratics exactly;
    bilinear blurs what falls between pixel centres) at four times the reads.
    The build aligns the example photos with it (synthesis' per-frame warp
    uses OpenCV's faster :func:`sample_remap`). Many positions are sampled
    in blocks of :data:`_BLOCK`, which keeps each pass's taps in cache; each
    position is computed alike whatever the split.

    Parameters
    ----------
    image : (H, W, C) float32
    xy : (P, 2) float64
        Positions in pixel coordinates (corner origin; centres at +0.5).

    Returns
    -------
    (P, C) float32
        May overshoot the input's range slightly next to sharp edges.
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    h, w = img.shape[:2]
    flat_img = img.reshape(h * w, -1)
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) <= _BLOCK:
        return _cubic_block(flat_img, w, h, xy)
    out = np.empty((len(xy), flat_img.shape[1]), dtype=np.float32)
    for lo in range(0, len(xy), _BLOCK):
        out[lo:lo + _BLOCK] = _cubic_block(flat_img, w, h, xy[lo:lo + _BLOCK])
    return out


#: Positions per block of :func:`sample_cubic`: small enough that a block's taps stay in cache.
_BLOCK = 32768


def _cubic_block(flat_img, w, h, xy):
    """:func:`sample_cubic` of positions ``xy`` in the flat ``(H*W, C)`` image."""
    u = np.clip(xy[:, 0] - 0.5, 0.0, w - 1.0)
    v = np.clip(xy[:, 1] - 0.5, 0.0, h - 1.0)
    i0 = u.astype(np.int64)                               # floor: u, v >= 0
    j0 = v.astype(np.int64)
    c = flat_img.shape[1]
    # weights repeated over the channels: numpy multiplies (P, C) by (P, C) several times faster than by (P, 1)
    wu = [np.repeat(k[:, None], c, axis=1) for k in _keys_weights(u - i0)]
    wv = [np.repeat(k[:, None], c, axis=1) for k in _keys_weights(v - j0)]
    cols = [np.clip(i0 + (a - 1), 0, w - 1) for a in range(4)]
    texels = np.ascontiguousarray(flat_img).view(np.dtype((np.void, flat_img.dtype.itemsize * c))).reshape(-1)
    idx = np.empty_like(i0)
    out = None
    for b in range(4):
        row = np.clip(j0 + (b - 1), 0, h - 1) * w
        acc = None
        for a in range(4):
            np.add(row, cols[a], out=idx)
            tap = np.take(texels, idx).view(np.float32).reshape(-1, c)
            tap *= wu[a]
            acc = tap if acc is None else np.add(acc, tap, out=acc)
        acc *= wv[b]
        out = acc if out is None else np.add(out, acc, out=out)
    return out


def sample_remap(image, xy, cubic=True):
    """Sample an image at pixel positions with OpenCV's ``remap`` (edge pixels repeated).

    Synthesis' per-frame warp (``Synthesizer(interpolation=)``); OpenCV's
    remap is vectorised and threaded, several times faster than
    :func:`sample_cubic`. Two differences from :func:`sample_cubic` and
    :func:`sample_bilinear`: OpenCV's bicubic has a = -0.75 (Keys' -0.5 is
    a little softer), and it quantises every position to 1/32 pixel
    (``INTER_TAB_SIZE``).

    Parameters
    ----------
    image : (H, W, C) float32, C <= 4
    xy : (P, 2) float64
        Positions in pixel coordinates (corner origin; centres at +0.5).
    cubic : bool
        Bicubic (``INTER_CUBIC``) or bilinear (``INTER_LINEAR``).

    Returns
    -------
    (P, C) float32
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    c = 1 if img.ndim == 2 else img.shape[2]
    xy = np.asarray(xy, dtype=np.float64)
    p = len(xy)
    if p == 0:
        return np.zeros((0, c), dtype=np.float32)
    rows = -(-p // _REMAP_COLUMNS)                        # OpenCV's maps must stay under 32767 a side
    maps = np.zeros((2, rows * _REMAP_COLUMNS), dtype=np.float32)
    maps[:, :p] = (xy - 0.5).T
    out = cv2.remap(img, maps[0].reshape(rows, -1), maps[1].reshape(rows, -1),
                    cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * _REMAP_COLUMNS, c)[:p]


#: Columns of the maps :func:`sample_remap` hands OpenCV.
_REMAP_COLUMNS = 1024


def remap_footprint(xy, width, height, cubic=True):
    """Ascending flat indices of every pixel :func:`sample_remap` may read for positions ``xy`` (P, 2).

    The taps around each position (4 x 4 bicubic, 2 x 2 bilinear) and one
    more column and row: OpenCV rounds a position to 1/32 pixel, which can
    carry it onto the next pixel.
    """
    xy = np.asarray(xy, dtype=np.float64)
    i0 = np.floor(np.clip(xy[:, 0] - 0.5, 0.0, width - 1.0)).astype(np.int64)
    j0 = np.floor(np.clip(xy[:, 1] - 0.5, 0.0, height - 1.0)).astype(np.int64)
    if not len(xy):
        return np.zeros(0, dtype=np.int64)
    taps = range(-1, 4) if cubic else range(0, 3)
    # only the box the taps can reach: the positions' cells grown by the taps, within the image
    bx0, by0 = max(int(i0.min()) + taps[0], 0), max(int(j0.min()) + taps[0], 0)
    bx1, by1 = min(int(i0.max()) + taps[-1] + 1, width), min(int(j0.max()) + taps[-1] + 1, height)
    bw, bh = bx1 - bx0, by1 - by0
    cell = np.zeros((bh, bw), dtype=np.uint8)
    cell[j0 - by0, i0 - bx0] = 1
    # read[r, c] = any cell[r - b, c - a] over the taps b, a: a dilation whose anchor is the last tap (taps
    # beyond the border are clamped onto pixels already in the footprint)
    k = len(taps)
    read = cv2.dilate(cell, np.ones((k, k), dtype=np.uint8), anchor=(taps[-1], taps[-1]),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)
    r, c = np.nonzero(read)
    return (r + by0) * width + (c + bx0)


def _keys_weights(f):
    """Keys' cubic weights (a = -0.5) of the samples at offsets -1, 0, 1, 2 for fractions ``f``: 4 x (P,) float32.

    Evaluated in float32, in Horner form (they sum to 1 to float32 rounding).
    """
    f = np.asarray(f, dtype=np.float32)
    f2 = f * f
    return (f * (-0.5 + f * (1.0 - 0.5 * f)), 1.0 + f2 * (-2.5 + 1.5 * f), f * (0.5 + f * (2.0 - 1.5 * f)),
            f2 * (0.5 * f - 0.5))


def scatter_rows(dst, rows, values):
    """``dst[rows] = values`` for C-contiguous 2D arrays, fast (rows copied as raw bytes).

    Parameters
    ----------
    dst : (N, C) array, C-contiguous, modified in place
    rows : (P,) int64
    values : (P, C) array of ``dst``'s dtype
    """
    vt = np.dtype((np.void, dst.dtype.itemsize * dst.shape[1]))
    vals = np.ascontiguousarray(values, dtype=dst.dtype)
    np.put(dst.view(vt).reshape(-1), rows, vals.view(vt).reshape(-1))


def gather_rows(src, rows):
    """``src[rows]`` for a C-contiguous 2D array, fast. Returns ``(P, C)``."""
    src = np.ascontiguousarray(src)
    vt = np.dtype((np.void, src.dtype.itemsize * src.shape[1]))
    return np.take(src.view(vt).reshape(-1), rows).view(src.dtype).reshape(len(rows), src.shape[1])


def source_positions(tri_ids, bary, src_points, triangles):
    """Source positions of destination pixels: barycentric combination of source vertices.

    Parameters
    ----------
    tri_ids : (P,) int
    bary : (P, 3) float64
    src_points : (N, 2) float64
    triangles : (t, 3) int

    Returns
    -------
    (P, 2) float64
    """
    sv = np.asarray(src_points, dtype=np.float64)[np.asarray(triangles)[tri_ids]]  # (P, 3, 2)
    return np.einsum("pk,pkd->pd", bary, sv)


class Warp:
    """A piecewise-affine warp onto a fixed destination geometry.

    The raster of the destination (the triangle id of every pixel centre) is
    computed once; :meth:`apply`, :meth:`remap` and :meth:`positions` then
    only map and sample. Per-pixel lists (``flat``, ``tri``) are made on
    first use: the whole-image path (:meth:`maps`, :meth:`remap`) never needs
    them.

    Parameters
    ----------
    dst_points : (N, 2) float64
        Destination geometry (layout points plus margin points).
    triangles : (t, 3) int
    size : (int, int)
        ``(width, height)`` of the destination image.

    Attributes
    ----------
    ids : (H, W) int32
        Triangle id of each destination pixel centre, -1 outside every
        triangle (:func:`raster_ids`).
    flat : (P,) int64
        Flat indices (row * W + column) of the covered destination pixels, ascending.
    tri : (P,) int32
        Triangle id of each covered pixel.
    covered : (H, W) bool
    """

    def __init__(self, dst_points, triangles, size):
        self.size = (int(size[0]), int(size[1]))
        self.triangles = np.asarray(triangles, dtype=np.int64)
        w, h = self.size
        self._dst = np.asarray(dst_points, dtype=np.float64)
        ids, coef = raster_ids(self._dst, self.triangles, w, h)
        self.ids = ids.reshape(h, w)
        self._coef = coef
        self._flat = None
        self._covered = None

    @property
    def flat(self):
        if self._flat is None:
            self._flat = np.flatnonzero(self.covered)
        return self._flat

    @property
    def tri(self):
        return self.ids.reshape(-1)[self.flat]

    @property
    def covered(self):
        if self._covered is None:
            self._covered = self.ids >= 0
        return self._covered

    @property
    def bary(self):
        """Barycentrics of each covered pixel, ``(P, 3) float64``."""
        x, y = _centres(self.flat, self.size[0])
        return _bary_at(self._coef[self.tri], x, y)

    def bounds(self):
        """``(x0, y0, x1, y1)``: the half-open pixel box of the covered pixels (all 0 when none is)."""
        cov = self.covered
        rows = np.flatnonzero(cov.any(axis=1))
        if not len(rows):
            return 0, 0, 0, 0
        cols = np.flatnonzero(cov[rows[0]:rows[-1] + 1].any(axis=0))
        return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1

    def pixels(self, triangle_mask):
        """Ascending flat indices of the pixels whose triangle is flagged in ``triangle_mask`` ``(t,) bool``."""
        mask = np.asarray(triangle_mask, dtype=bool)
        if not mask.any():
            return np.zeros(0, dtype=np.int64)
        w, h = self.size
        ys = self._dst[self.triangles[mask]][:, :, 1]            # only the rows the flagged triangles span
        r0 = int(np.clip(np.floor(ys.min()) - 1, 0, h))
        r1 = int(np.clip(np.ceil(ys.max()) + 1, r0, h))
        lut = np.zeros(len(self.triangles) + 1, dtype=bool)      # id -1 (uncovered) reads the last slot
        lut[:-1] = mask
        return np.flatnonzero(lut[self.ids[r0:r1]]) + r0 * w

    def affine(self, src_points):
        """Per triangle, the affine map destination position -> source position, ``(t, 2, 3) float64``.

        ``source = aff[t] @ (x, y, 1)``: the destination-pixel -> barycentric
        map composed with the barycentric -> source map.
        """
        sv = np.asarray(src_points, dtype=np.float64)[self.triangles]          # (t, 3, 2)
        k = self._coef
        # bary = [1 - l1 - l2, l1, l2] with l = k @ (x, y, 1)
        bmat = np.empty((len(k), 3, 3))
        bmat[:, 1:] = k
        bmat[:, 0] = -k[:, 0] - k[:, 1]
        bmat[:, 0, 2] += 1.0
        return np.einsum("tkd,tkj->tdj", sv, bmat)

    def positions(self, src_points, rows=None):
        """Source position of each covered destination pixel, ``(P, 2) float64``.

        ``rows`` (indices into ``flat``) restricts it to those pixels.
        """
        return self.positions_at(src_points, self.flat if rows is None else self.flat[rows])

    def positions_at(self, src_points, flat):
        """Source positions ``(len(flat), 2) float64`` of the covered destination pixels ``flat`` (flat indices).

        The same float64 arithmetic as :meth:`positions`, value for value.
        """
        aff = self.affine(src_points)
        flat = np.asarray(flat, dtype=np.int64)
        tri = self.ids.reshape(-1)[flat]
        x, y = _centres(flat, self.size[0])
        out = np.empty((len(tri), 2))
        for d in range(2):
            out[:, d] = (np.take(aff[:, d, 0], tri) * x
                         + np.take(aff[:, d, 1], tri) * y
                         + np.take(aff[:, d, 2], tri))
        return out

    def maps(self, src_points, rows=None):
        """OpenCV remap maps of the destination: ``(mapx, mapy)``, each ``(H, W) float32``.

        ``map[r, c]`` is the source position of pixel (r, c)'s centre minus
        0.5 (OpenCV puts pixel centres at integers), evaluated with the
        float64 arithmetic of :meth:`positions` and rounded to float32: the
        values :func:`sample_remap` hands OpenCV for the same positions,
        bit for bit. Uncovered pixels map onto themselves. ``rows``
        ``(r0, r1)`` restricts the maps to those destination rows.
        """
        r0, r1 = (0, self.size[1]) if rows is None else rows
        return self._maps_rows(self._map_table(src_points), r0, r1)

    def _map_table(self, src_points):
        """Per triangle, ``aff`` as ``(2, 3, t + 1) float64``, after a first identity column for uncovered pixels.

        Column ``id + 1`` is triangle ``id``'s, so ``ids + 1`` indexes it (-1 reads the identity).
        """
        t = len(self.triangles)
        tab = np.zeros((2, 3, t + 1))
        tab[:, :, 1:] = self.affine(src_points).transpose(1, 2, 0)
        tab[0, 0, 0] = tab[1, 1, 0] = 1.0
        return tab

    def _maps_rows(self, tab, r0, r1):
        """:meth:`maps` of destination rows ``r0:r1`` from :meth:`_map_table`, in blocks that stay in cache."""
        w = self.size[0]
        xs = np.arange(w, dtype=np.float64) + 0.5
        ys = np.arange(r0, r1, dtype=np.float64) + 0.5
        out = np.empty((2, r1 - r0, w), dtype=np.float32)
        step = max(1, _MAP_BLOCK // max(w, 1))
        acc = np.empty((step, w))
        tmp = np.empty((step, w))
        col = np.empty((step, w), dtype=np.intp)                 # the table column of each pixel, once per block
        for b0 in range(0, r1 - r0, step):
            b1 = min(b0 + step, r1 - r0)
            a, b, c = acc[:b1 - b0], tmp[:b1 - b0], col[:b1 - b0]
            np.add(self.ids[r0 + b0:r0 + b1], 1, out=c)
            yb = ys[b0:b1, None]
            for d in range(2):
                # ((a x + b y) + c) - 0.5, as positions() and sample_remap() compute it
                np.take(tab[d, 0], c, out=a, mode="clip")
                a *= xs
                np.take(tab[d, 1], c, out=b, mode="clip")
                b *= yb
                a += b
                np.take(tab[d, 2], c, out=b, mode="clip")
                a += b
                a -= 0.5
                out[d, b0:b1] = a
        return out[0], out[1]

    def remap(self, image, src_points, cubic=True, threads=None):
        """Sample ``image`` (geometry ``src_points``) at every destination pixel with OpenCV's remap.

        Pixel for pixel what :func:`sample_remap` gives at :meth:`positions`
        (the same float32 maps, the same OpenCV kernel), for the whole
        destination: the rows are split into ``threads`` bands (default
        ``cv2.getNumThreads()``), each band's maps made and sampled on its
        own thread (numpy and OpenCV release the GIL); the result does not
        depend on the split.

        Parameters
        ----------
        image : (H, W, C) float32, C <= 4
        src_points : (N, 2) float64
        cubic : bool
            Bicubic (``INTER_CUBIC``) or bilinear (``INTER_LINEAR``).
        threads : int or None

        Returns
        -------
        (H', W', C) float32
            At the destination size; uncovered pixels hold ``image``
            sampled at their own centre (callers overwrite them).
        """
        img = np.ascontiguousarray(image, dtype=np.float32)
        c = 1 if img.ndim == 2 else img.shape[2]
        w, h = self.size
        tab = self._map_table(src_points)
        out = np.empty((h, w, c), dtype=np.float32)
        interp = cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR

        def band(r0, r1):
            mx, my = self._maps_rows(tab, r0, r1)
            out[r0:r1] = cv2.remap(img, mx, my, interp, borderMode=cv2.BORDER_REPLICATE).reshape(r1 - r0, w, c)

        n = max(1, min(int(cv2.getNumThreads() if threads is None else threads), h))
        cuts = [h * i // n for i in range(n + 1)]
        if n == 1:
            band(0, h)
        else:
            list(_pool(n).map(band, cuts[:-1], cuts[1:]))
        return out if img.ndim == 3 else out[:, :, 0]

    def remap_start(self, image, src_points, cubic=True, threads=None):
        """Start :meth:`remap` on worker threads; returns a callable that waits for it and returns its result.

        Each band makes its maps (they depend on the geometry alone) and
        only then asks for the image: ``image`` may be a callable that
        returns it (called from the worker threads, so the image can still
        be in the making, e.g. a future's ``result``). Calling the returned
        function joins the bands and gives what :meth:`remap` gives, pixel
        for pixel: ``(H, W, C) float32``, ``(H, W)`` for a 2D image.
        """
        w, h = self.size
        tab = self._map_table(src_points)
        interp = cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR
        n = max(1, min(int(cv2.getNumThreads() if threads is None else threads), h))
        cuts = [h * i // n for i in range(n + 1)]
        out = []                                  # the output, made by the first band to have the image
        lock = threading.Lock()

        def band(i):
            r0, r1 = cuts[i], cuts[i + 1]
            mx, my = self._maps_rows(tab, r0, r1)
            img = np.ascontiguousarray(image() if callable(image) else image, dtype=np.float32)
            with lock:
                if not out:
                    out.append(np.empty((h, w) + img.shape[2:], dtype=np.float32))
            rows = out[0][r0:r1]
            res = cv2.remap(img, mx, my, interp, dst=rows, borderMode=cv2.BORDER_REPLICATE)
            if not np.shares_memory(res, rows):                  # OpenCV made its own array after all
                rows[...] = res.reshape(rows.shape)

        if n == 1:                                # one band: on the calling thread, no hand-off
            band(0)
            return lambda: out[0]
        futures = [_pool(n).submit(band, i) for i in range(n)]

        def join():
            for f in futures:
                f.result()
            return out[0]

        return join

    def apply(self, image, src_points, fill=0.0, cubic=False):
        """Warp ``image`` (geometry ``src_points``) onto the destination geometry.

        Parameters
        ----------
        image : (H, W, C) float32
        src_points : (N, 2) float64
        fill : float
            Value of the uncovered destination pixels.
        cubic : bool
            Sample with :func:`sample_cubic` instead of :func:`sample_bilinear`.

        Returns
        -------
        out : (H', W', C) float32
            ``(H', W')`` is the destination size.
        covered : (H', W') bool
        """
        img = np.asarray(image, dtype=np.float32)
        squeeze = img.ndim == 2
        if squeeze:
            img = img[:, :, None]
        w, h = self.size
        out = np.full((h * w, img.shape[2]), fill, dtype=np.float32)
        sample = sample_cubic if cubic else sample_bilinear
        scatter_rows(out, self.flat, sample(img, self.positions(src_points)))
        out = out.reshape(h, w, img.shape[2])
        return (out[:, :, 0] if squeeze else out), self.covered.copy()


#: Pixels per block of :meth:`Warp.maps`: a block's ids and maps stay in cache.
_MAP_BLOCK = 16384

_POOLS = {}
# a forked child has none of the parent's threads: it makes its own pools on first use
os.register_at_fork(after_in_child=_POOLS.clear)


def _pool(n):
    """A process-wide thread pool of ``n`` workers (made on first use)."""
    if n not in _POOLS:
        from concurrent.futures import ThreadPoolExecutor   # imported here: a one-band remap needs no pool

        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="usdexpr-warp")
    return _POOLS[n]


def _centres(flat, width):
    """Pixel-centre coordinates ``(x, y)``, each ``(P,) float64``, of flat pixel indices."""
    y, x = np.divmod(flat, width)
    return x.astype(np.float64) + 0.5, y.astype(np.float64) + 0.5


def warp_image(image, src_points, dst_points, triangles, out_size=None):
    """Warp ``image`` from geometry ``src_points`` to geometry ``dst_points``.

    Parameters
    ----------
    image : (H, W, C) float32
    src_points, dst_points : (N, 2) float64
        Layout points plus margin points in the source image and in the output.
    triangles : (t, 3) int
    out_size : (int, int) or None
        ``(width, height)`` of the output; the input's size when None.

    Returns
    -------
    out : (H', W', C) float32
        Geometry ``dst_points``, sampled bilinearly from ``image``; 0 outside the triangulation.
    covered : (H', W') bool
        Pixels inside the destination triangulation.
    """
    img = np.asarray(image)
    if out_size is None:
        out_size = (img.shape[1], img.shape[0])
    return Warp(dst_points, triangles, out_size).apply(img, src_points)

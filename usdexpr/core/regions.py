"""Subregion mask (paper sec. 5.3) and boundary blend weight map (sec. 7).

Both live on the standard image: the standard shape's pixels. The mask
stores a 1-based region id per pixel (0 outside the face), in the order of
``layout.regions``. The weight map stores, per pixel, the two neighbouring
region ids ``a`` and ``b`` and the weight ``r`` of region ``a`` (eq. 7 with
``r / 255`` stored as a float in [0, 1]): the blended colour is
``r * I^a + (1 - r) * I^b``.

Blending rule. Along a blended boundary between regions A and B, a pixel of A
at signed distance ``s`` (pixels, positive inside A) from the boundary gets
``a = A``, ``b = B`` and ``r = clip(0.5 + s / (2 w), 0, 1)`` with ``w`` the
band half-width; the pixels of B get the mirror image. So the weight of A is
continuous across the boundary: 1 deep in A, 1/2 on the boundary, 0 deep in
B. A pixel near several boundaries blends with its nearest blended
neighbour. Natural edges (``layout.natural_edges``: eye contours, lip lines)
are not blended: there ``r = 1`` and ``a = b``.

Everything is pure numpy/scipy.
"""

import numpy as np
from scipy import ndimage

__all__ = ["polygon_mask", "rasterize_mask", "face_mask", "blend_band_width", "boundary_weights",
           "region_masks_consistent", "point_location"]

#: Blend band half-width as a fraction of the image width: 1.2% gives 7 px at
#: the paper's 600x800, about the thickness of the red-black curves of its
#: Fig. 3b, and 2 px (the minimum) at 150x200.
BLEND_BAND_FRACTION = 0.012

#: Smallest blend band half-width in pixels: below 2 px the band is a single
#: pixel row and the seam is visible again.
MIN_BLEND_BAND = 2.0


def polygon_mask(polygon, size):
    """Pixels whose centres lie inside a polygon (even-odd rule).

    Parameters
    ----------
    polygon : (p, 2) float64
        Vertices in pixels (x right, y down, corner origin).
    size : (int, int)
        (width, height).

    Returns
    -------
    (H, W) bool
    """
    w, h = int(size[0]), int(size[1])
    poly = np.asarray(polygon, dtype=np.float64)
    out = np.zeros((h, w), dtype=bool)
    if len(poly) < 3:
        return out
    y0 = max(int(np.floor(poly[:, 1].min())), 0)
    y1 = min(int(np.ceil(poly[:, 1].max())) + 1, h)
    x0 = max(int(np.floor(poly[:, 0].min())), 0)
    x1 = min(int(np.ceil(poly[:, 0].max())) + 1, w)
    if y0 >= y1 or x0 >= x1:
        return out
    ys = np.arange(y0, y1) + 0.5
    xs = np.arange(x0, x1) + 0.5
    inside = np.zeros((len(ys), len(xs)), dtype=bool)
    a = poly
    b = np.roll(poly, -1, axis=0)
    for (ax, ay), (bx, by) in zip(a, b):
        if ay == by:
            continue
        rows = (ys >= min(ay, by)) & (ys < max(ay, by))
        if not rows.any():
            continue
        xint = ax + (ys[rows] - ay) * (bx - ax) / (by - ay)
        inside[rows] ^= xs[None, :] < xint[:, None]
    out[y0:y1, x0:x1] = inside
    return out


def polygon_area(poly):
    """Unsigned area of a simple polygon, ``poly : (p, 2) float``."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))


def face_mask(points, layout, size):
    """Pixels inside the face outline polygon (the evaluation mask). (H, W) bool."""
    return polygon_mask(np.asarray(points)[layout.outline], size)


def rasterize_mask(points, layout, size):
    """Region id per pixel of an image with geometry ``points`` (the standard shape).

    A pixel inside several region polygons (nested polygons: the mouth
    opening inside the lips) gets the region with the smallest polygon.
    Pixels inside the face outline that no polygon covers go to the nearest
    region; pixels outside both are 0.

    Parameters
    ----------
    points : (n, 2) float64
        Layout geometry (margin points are added here).
    layout : Layout
    size : (int, int)
        (width, height).

    Returns
    -------
    mask : (H, W) int16
        1-based index into ``layout.regions``; 0 outside the face.
    """
    allp = layout.with_margin(np.asarray(points, dtype=np.float64))
    w, h = int(size[0]), int(size[1])
    mask = np.zeros((h, w), dtype=np.int16)
    areas = [polygon_area(allp[r.polygon]) for r in layout.regions]
    # paint largest first so that smaller (nested) polygons win
    for k in np.argsort(areas, kind="stable")[::-1]:
        mask[polygon_mask(allp[layout.regions[k].polygon], size)] = k + 1
    hull = face_mask(points, layout, size)
    holes = hull & (mask == 0)
    if holes.any() and (mask > 0).any():
        _, (iy, ix) = ndimage.distance_transform_edt(mask == 0, return_indices=True)
        mask[holes] = mask[iy[holes], ix[holes]]
    return mask


def blend_band_width(size):
    """Blend band half-width in pixels for an image of ``size`` = (width, height)."""
    return max(MIN_BLEND_BAND, BLEND_BAND_FRACTION * float(size[0]))


def boundary_weights(mask, layout, width=None):
    """The weight map of sec. 7 for a region mask.

    Parameters
    ----------
    mask : (H, W) int16
        From :func:`rasterize_mask`.
    layout : Layout
        Gives the region order and the natural (unblended) edges.
    width : float or None
        Band half-width in pixels; default :func:`blend_band_width`.

    Returns
    -------
    r : (H, W) float32
        Weight of region ``a`` in [0, 1]; 1 where no blending.
    a, b : (H, W) int16
        Region ids (1-based) of the pixel's own region and its blend
        partner; ``a == b`` (the pixel's region) where no blending.
    """
    mask = np.asarray(mask)
    h, w = mask.shape
    width = blend_band_width((w, h)) if width is None else float(width)
    names = [r.name for r in layout.regions]
    k = len(names)
    natural = np.zeros((k + 1, k + 1), dtype=bool)
    for na, nb in layout.natural_edges:
        i, j = names.index(na) + 1, names.index(nb) + 1
        natural[i, j] = natural[j, i] = True
    best = np.full((h, w), np.inf)
    partner = mask.astype(np.int16).copy()
    reach = int(np.ceil(width)) + 2
    for rid in range(1, k + 1):
        sel = mask == rid
        if not sel.any():
            continue
        # distance from every pixel to region rid, computed on a crop around it
        ys, xs = np.nonzero(sel)
        y0, y1 = max(ys.min() - reach, 0), min(ys.max() + reach + 1, h)
        x0, x1 = max(xs.min() - reach, 0), min(xs.max() + reach + 1, w)
        dist = ndimage.distance_transform_edt(~sel[y0:y1, x0:x1])
        own = mask[y0:y1, x0:x1]
        cand = (own > 0) & (own != rid) & ~natural[own, rid] & (dist < width + 0.5)
        sub_best = best[y0:y1, x0:x1]
        better = cand & (dist < sub_best)
        sub_best[better] = dist[better]
        partner[y0:y1, x0:x1][better] = rid
    blended = np.isfinite(best)
    r = np.ones((h, w), dtype=np.float32)
    s = best[blended] - 0.5  # pixel centre to the boundary half-way between the two pixel rows
    r[blended] = np.clip(0.5 + s / (2.0 * width), 0.0, 1.0)
    a = mask.astype(np.int16)
    b = np.where(blended, partner, a).astype(np.int16)
    return r, a, b


def region_masks_consistent(mask, blend_r, blend_a, blend_b, layout):
    """Findings (list of str) where a mask and weight map disagree with each other or the layout.

    Checks: ids in range; ``a`` equals the mask; ``r == 1`` and ``a == b``
    off the bands; no blending across natural edges; ``r`` in [0.5, 1]
    inside bands (the own region dominates its side).
    """
    out = []
    k = len(layout.regions)
    if mask.min() < 0 or mask.max() > k:
        out.append(f"mask ids must be in [0, {k}], got [{int(mask.min())}, {int(mask.max())}]")
        return out
    if not np.array_equal(blend_a, mask):
        out.append(f"blend region a differs from the mask at {int((blend_a != mask).sum())} pixels")
    band = blend_a != blend_b
    if np.any(blend_r[~band] != 1.0):
        out.append("blend weight is not 1 at pixels without a blend partner")
    if band.any():
        rb = blend_r[band]
        if rb.min() < 0.5 - 1e-6 or rb.max() > 1.0 + 1e-6:
            out.append(f"blend weights inside bands must be in [0.5, 1], got [{rb.min():.3f}, {rb.max():.3f}]")
        names = [r.name for r in layout.regions]
        pairs = {frozenset((names.index(x) + 1, names.index(y) + 1)) for x, y in layout.natural_edges}
        ab = np.stack([blend_a[band], blend_b[band]], 1)
        uniq = {frozenset(map(int, p)) for p in np.unique(ab, axis=0)}
        crossed = uniq & pairs
        if crossed:
            out.append("blending across natural edges: " + ", ".join(
                "|".join(names[i - 1] for i in sorted(p)) for p in crossed))
        if (blend_b[band] == 0).any():
            out.append("blend partner 0 (outside the face) inside a band")
    return out


def point_location(points, triangles, query):
    """Triangle and barycentric coordinates of query points in a triangulation.

    Parameters
    ----------
    points : (N, 2) float64
    triangles : (t, 3) int
    query : (q, 2) float64

    Returns
    -------
    tri : (q,) int64
        Containing triangle, -1 when outside every triangle.
    bary : (q, 3) float64
    """
    p = np.asarray(points, dtype=np.float64)[np.asarray(triangles)]
    q = np.asarray(query, dtype=np.float64)
    tri = np.full(len(q), -1, dtype=np.int64)
    bary = np.zeros((len(q), 3))
    v0, v1, v2 = p[:, 0], p[:, 1], p[:, 2]
    det = (v1[:, 0] - v0[:, 0]) * (v2[:, 1] - v0[:, 1]) - (v2[:, 0] - v0[:, 0]) * (v1[:, 1] - v0[:, 1])
    ok = np.abs(det) > 1e-12
    for start in range(0, len(q), 4096):
        qq = q[start:start + 4096]
        dx = qq[:, None, 0] - v0[None, :, 0]
        dy = qq[:, None, 1] - v0[None, :, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            l1 = (dx * (v2[:, 1] - v0[:, 1]) - dy * (v2[:, 0] - v0[:, 0])) / det
            l2 = (dy * (v1[:, 0] - v0[:, 0]) - dx * (v1[:, 1] - v0[:, 1])) / det
        l0 = 1.0 - l1 - l2
        inside = ok & (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9)
        has = inside.any(axis=1)
        first = np.argmax(inside, axis=1)
        idx = np.arange(len(qq))
        tri[start:start + 4096][has] = first[has]
        bary[start:start + 4096][has] = np.stack([l0[idx, first], l1[idx, first], l2[idx, first]], 1)[has]
    return tri, bary

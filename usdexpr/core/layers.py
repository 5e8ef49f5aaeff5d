"""Layered regions: what is seen through an opening of the face (the teeth, the eyeballs).

The teeth do not stretch with the lips around them: they move rigidly with
the skull and the jaw; nor do the eyeballs with the lids: they move with the
skull. A plain triangulation warp drives the inside of an opening by its
contour (the inner lip, the lid margins), so every example's teeth and irises
land somewhere else in the standard image, stretched with the opening, and a
combination of examples ghosts them (sec. 8 and the blur of sec. 14).

A region with ``anchors`` (``Region.anchors``) is drawn as a layer behind the
skin: its content is mapped by affine maps fitted to its anchor points only
(the teeth, gum and tongue points), and it is seen where the region's own
triangles win the raster (inside the opening, not behind the lips). Per
example the layer is sampled once, at build time, on a *domain* of the
standard image a little larger than the opening (so a target opening wider
than the standard's still finds layer content), with a visibility channel:
whether that layer pixel is inside the example's own opening. Synthesis
composites the layer with the region's weights over the examples that see each
pixel (``sum w_i v_i T_i / sum w_i v_i``).

Transforms: rigid parts, each a least-squares affine map of its anchors
(exactly invertible, so aligning an example and warping back returns it):

- one piece: a rigid part under three or more anchors. The eyeballs of
  ict134 and ibug68: each eye's anchors are the layout's pose points (the
  hairline and the inner eye corners, which move with the skull). Gaze is not
  in these layouts' points; an eyeball keeps the gaze of the examples it is
  composited from (the sample's eyeballs never turn: its gaze blendshapes move
  only the lids). mediapipe478 tracks the iris: each eye's anchors are its
  five iris points and its two corners, so the eyeball follows the gaze;
- two pieces split by a curve (``Region.lower_anchors``, ``Region.split``):
  the upper teeth move with the skull, the lower teeth and the tongue with the
  jaw; a pixel above the upper incisal edge belongs to the upper piece.
  (A thin-plate spline through all the teeth points would stretch the gap
  between the rows and is not its own inverse.)
"""

import numpy as np

from .. import tolerances
from ..errors import GeometryError
from .warp import raster_ids, sample_bilinear, sample_cubic

__all__ = ["PIECES", "anchor_transform", "apply_affine", "below_curve", "layer_map", "layer_pieces", "piece_anchors",
           "layer_triangles", "paint_order", "layer_domains", "layer_texture", "pixel_centres", "visible_layer"]


def pixel_centres(flat, width):
    """Centres ``(P, 2) float64`` of the flat pixel indices ``flat`` of an image ``width`` wide."""
    flat = np.asarray(flat, dtype=np.int64)
    return np.stack([(flat % width) + 0.5, (flat // width) + 0.5], axis=1).astype(np.float64)


def anchor_transform(dst, src):
    """The least-squares affine map taking the ``dst`` anchors onto the ``src`` anchors, ``(3, 3)``.

    Parameters
    ----------
    dst, src : (k, 2) float64
        Anchor positions in the destination and in the source image (k >= 3,
        not collinear).

    Returns
    -------
    (3, 3) float64
        Homogeneous matrix ``M`` with ``M @ (x, y, 1) = (x', y', 1)``.
    """
    dst = np.asarray(dst, dtype=np.float64)
    src = np.asarray(src, dtype=np.float64)
    A = np.concatenate([dst, np.ones((len(dst), 1))], axis=1)
    ext = float(np.ptp(dst, axis=0).max()) if len(dst) else 0.0
    if len(dst) < 3 or not ext > 0 or np.linalg.matrix_rank(A, tol=1e-9 * max(ext, 1.0)) < 3:
        raise GeometryError(f"a layer's {len(dst)} anchors are collinear or coincide; an anchor map needs "
                            "3 or more points that span an area")
    coef, *_ = np.linalg.lstsq(A, src, rcond=None)                         # (3, 2)
    M = np.eye(3)
    M[:2] = coef.T
    return M


def apply_affine(M, xy):
    """``M`` (homogeneous 3x3) applied to positions ``(P, 2)``."""
    xy = np.asarray(xy, dtype=np.float64)
    return xy @ M[:2, :2].T + M[:2, 2]


def below_curve(xy, curve):
    """Whether each position lies below (larger y than) a polyline, ``(P,) bool``.

    The polyline's vertices are sorted by x; beyond its ends it continues
    horizontally at its end heights.
    """
    c = np.asarray(curve, dtype=np.float64)
    c = c[np.argsort(c[:, 0], kind="stable")]
    return np.asarray(xy)[:, 1] > np.interp(np.asarray(xy)[:, 0], c[:, 0], c[:, 1])


#: Pieces of a layer: 0 is the only or the upper piece, 1 the lower one.
PIECES = 2


def piece_anchors(region):
    """The anchor indices of each piece of a layered region: ``[upper]`` or ``[upper, lower]``."""
    return [region.anchors] + ([region.lower_anchors] if len(region.lower_anchors) else [])


def layer_pieces(region, points, xy):
    """Which piece each position of the geometry ``points`` belongs to, ``(P,) int64``.

    0 above the region's ``split`` polyline (or everywhere for one piece), 1 below.
    """
    if not len(region.lower_anchors):
        return np.zeros(len(xy), dtype=np.int64)
    return below_curve(xy, np.asarray(points, dtype=np.float64)[region.split]).astype(np.int64)


def layer_map(region, dst, src, piece, standard):
    """One piece's map from destination positions to source positions, homogeneous ``(3, 3)``.

    Every map goes through the standard frame: ``T_src @ inv(T_dst)``, where
    ``T_X`` is the least-squares affine map of the piece's anchors from the
    ``standard`` geometry onto geometry X. Aligning an image to the standard
    (``T_X``) and warping it back (``inv(T_X)``) so returns it exactly, which
    two independent least-squares fits would not.

    Parameters
    ----------
    region : Region
        With ``anchors`` (and for a two-piece layer ``lower_anchors``).
    dst, src, standard : (N, 2) float64
        Destination, source and standard geometries (layout points; margin
        points may follow).
    piece : int
        0 (upper or only piece) or 1 (lower piece).
    """
    a = piece_anchors(region)[piece]
    std = np.asarray(standard)[a]
    t_dst = anchor_transform(std, np.asarray(dst)[a])
    t_src = anchor_transform(std, np.asarray(src)[a])
    area = float(np.linalg.det(t_dst[:2, :2]))
    if not abs(area) > tolerances.LAYER_MIN_AREA_SCALE:
        raise GeometryError(f"region {region.name!r}: its anchor points {a.tolist()} collapse onto a line or a point "
                            f"in the target geometry (area scale {area:.3g} of the standard's); the layer cannot "
                            "be placed: give those points where they are (they may lie behind the lips)")
    return t_src @ np.linalg.inv(t_dst)


def layer_triangles(layout, triangles=None):
    """Per layered region, the triangles inside its polygon: ``[(k, (t,) bool)]``.

    Parameters
    ----------
    layout : Layout
    triangles : (t, 3) int or None
        The triangulation to index (default ``layout.triangles``).
    """
    tris = np.asarray(layout.triangles if triangles is None else triangles, dtype=np.int64)
    out = []
    for k, r in enumerate(layout.regions):
        if len(r.anchors):
            out.append((k, np.isin(tris, np.asarray(r.polygon)).all(axis=1)))
    return out


def paint_order(layout):
    """The warp triangles with every opening's interior first (``(t, 3) int64``).

    Where triangles overlap in the output (the rasteriser lets the later one
    win), the mouth interior must lie behind the lips: with the mouth closed
    the teeth points project onto the lips and the interior triangles fold
    over them. Drawing the triangles whose vertices all belong to an opening
    (the teeth region, the layered regions) first lets the skin cover them,
    as in the photo.
    """
    tris = np.asarray(layout.triangles, dtype=np.int64)
    polys = [r.polygon for r in layout.regions if r.teeth or len(r.anchors)]
    if not polys:
        return tris
    inner = np.zeros(len(tris), dtype=bool)
    for p in polys:
        inner |= np.isin(tris, np.asarray(p)).all(axis=1)
    return np.concatenate([tris[inner], tris[~inner]])


def layer_domains(layout, standard, size):
    """Per layered region, the standard-image pixels its layer is kept on.

    The domain is the bounding box of the region's polygon on the standard
    shape, grown by ``tolerances.LAYER_GROW`` of its width and height on each
    side, clipped to the image; a pixel claimed by an earlier region's domain
    stays with it.

    Returns
    -------
    list of (k, (D,) int64)
        Region index and the flat pixel indices (row * W + column), ascending.
    """
    w, h = int(size[0]), int(size[1])
    taken = np.zeros(h * w, dtype=bool)
    pts = layout.with_margin(np.asarray(standard, dtype=np.float64))
    gx, gy = tolerances.LAYER_GROW
    out = []
    for k, r in enumerate(layout.regions):
        if not len(r.anchors):
            continue
        poly = pts[np.asarray(r.polygon)]
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        ext = np.maximum(hi - lo, 1.0)
        x0, y0 = np.floor(lo - ext * (gx, gy)).astype(int)
        x1, y1 = np.ceil(hi + ext * (gx, gy)).astype(int)
        x0, x1 = max(0, x0), min(w, x1)
        y0, y1 = max(0, y0), min(h, y1)
        box = np.zeros((h, w), dtype=bool)
        box[y0:y1, x0:x1] = True
        flat = np.flatnonzero(box.reshape(-1) & ~taken)
        taken[flat] = True
        out.append((k, flat.astype(np.int64)))
    return out


def visible_layer(layout, points, size, triangles=None):
    """Which layered region's opening each pixel of the geometry ``points`` shows: ``(H*W,) int16``.

    ``k + 1`` where the winning triangle of the (paint-ordered) raster belongs
    to layered region ``k``; 0 elsewhere (skin, background).
    """
    w, h = int(size[0]), int(size[1])
    tris = paint_order(layout) if triangles is None else np.asarray(triangles, dtype=np.int64)
    ids, _ = raster_ids(layout.with_margin(np.asarray(points, dtype=np.float64)), tris, w, h)
    out = np.zeros(h * w, dtype=np.int16)
    hit = np.flatnonzero(ids >= 0)
    for k, inside in layer_triangles(layout, tris):
        out[hit[inside[ids[hit]]]] = k + 1
    return out


def layer_texture(layout, standard, image, points, size):
    """An example's layers in the standard frame: ``(PIECES, H, W, 4) float32``, RGB and visibility.

    Every domain pixel of :func:`layer_domains` is mapped by each piece's
    anchor transform (standard anchors -> the example's anchors) into the
    example photo and sampled there with Keys' cubic (:func:`sample_cubic`);
    the fourth channel is 1 where that position shows the example's own
    opening *and* lies on that piece's side of the split there (bilinear in
    that mask, so 0..1 at its edge). Piece 1 is all zero for regions of one
    piece; everything is zero outside the domains.

    Parameters
    ----------
    layout : Layout
    standard : (n, 2) float64
    image : (H, W, 3) float32
        The example photo.
    points : (n, 2) float64
        Its feature points.
    size : (int, int)
    """
    w, h = int(size[0]), int(size[1])
    std = np.asarray(standard, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    out = np.zeros((PIECES, h * w, 4), dtype=np.float32)
    vis = visible_layer(layout, pts, size)
    img = np.asarray(image, dtype=np.float32)
    for k, flat in layer_domains(layout, std, size):
        r = layout.regions[k]
        seen = np.flatnonzero(vis == k + 1)
        side = layer_pieces(r, pts, pixel_centres(seen, w))
        xy = pixel_centres(flat, w)
        for piece in range(len(piece_anchors(r))):
            q = apply_affine(layer_map(r, std, pts, piece, std), xy)
            mask = np.zeros(h * w, dtype=np.float32)
            mask[seen[side == piece]] = 1.0
            out[piece, flat, :3] = sample_cubic(img, q)
            out[piece, flat, 3] = sample_bilinear(mask.reshape(h, w, 1), q)[:, 0]
    return out.reshape(PIECES, h, w, 4)

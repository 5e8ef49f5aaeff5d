"""Render geometry built from the face model: triangles, UV-split vertices, UV rasters.

pyrender needs one texture coordinate per vertex, so every material group is
split at its UV seams: a *render vertex* is a unique (ICT vertex, UV) pair and
``vid`` maps it back to the ICT vertex whose position it takes each frame.
Polygons are fan-triangulated by :func:`usdexpr.core.mesh_synthesis.triangulate`.
"""

from dataclasses import dataclass

import numpy as np

from ..core.mesh_synthesis import triangulate

#: Render groups: name -> (materials, polygon id range or None, UV tile). The eyelash strips
#: need an alpha texture to look like lashes; they are left out and a lash line is painted instead.
GROUPS = {
    "skin": (("M_Face",), None, 0),
    "head": (("M_BackHead",), (9230, 11144), 1),
    "mouth_socket": (("M_BackHead",), (11144, 13226), None),
    "eye_sockets": (("M_BackHead",), (13226, 14034), None),
    "gums": (("M_GumsTongue",), None, None),
    "teeth": (("M_Teeth",), None, None),
    "eyes": (("M_IrisLeft", "M_IrisRight"), None, 0),
}


@dataclass
class Group:
    """One material group ready for rendering.

    Attributes
    ----------
    name : str
    vid : (r,) int64           ICT vertex of each render vertex
    st : (r, 2) float32        texture coordinates (s right, t down; texel row = t * size)
    faces : (f, 3) int64       triangles over render vertices
    vfaces : (f, 3) int64      the same triangles over ICT vertices
    """

    name: str
    vid: np.ndarray
    st: np.ndarray
    faces: np.ndarray
    vfaces: np.ndarray


def fan_corners(model, polys):
    """Fan triangles of the polygons ``polys`` as corner numbers, in ascending polygon id.

    Parameters
    ----------
    model : FaceModel
    polys : (p,) int64
        Polygon ids.

    Returns
    -------
    (t, 3) int64
        Indices into ``model.indices`` (and ``model.uv_indices``): the
        triangles of each polygon together (fan order), polygons by ascending id.
    """
    counts = model.counts[polys]
    first = np.concatenate([[0], np.cumsum(model.counts)])[polys]          # first corner of each polygon
    corner_ids = np.repeat(first - (np.cumsum(counts) - counts), counts) + np.arange(counts.sum())
    corners = triangulate(counts, corner_ids)                               # grouped by polygon size
    return corners[np.argsort(corners[:, 0], kind="stable")]


def build_group(model, name):
    """Build the render :class:`Group` ``name`` of :data:`GROUPS`."""
    mats, prange, tile = GROUPS[name]
    polys = model.polygons_of(mats)
    if prange is not None:
        polys = polys[(polys >= prange[0]) & (polys < prange[1])]
    corners = fan_corners(model, polys)
    v = model.indices[corners]
    u = model.uv_indices[corners]
    key = v.astype(np.int64) * (len(model.uv) + 1) + u
    uniq, inv = np.unique(key.ravel(), return_inverse=True)
    vid = uniq // (len(model.uv) + 1)
    uvid = uniq % (len(model.uv) + 1)
    uv = model.uv[uvid].astype(np.float64)
    if tile is not None:
        uv[:, 0] -= tile
    st = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1).astype(np.float32)
    return Group(name, vid.astype(np.int64), st, inv.reshape(-1, 3).astype(np.int64), v.astype(np.int64))


@dataclass
class UVRaster:
    """Which triangle covers each texel of a square texture, with barycentrics.

    Attributes
    ----------
    size : int
    tri : (size, size) int32, -1 where no triangle
    bary : (size, size, 3) float32
    """

    size: int
    tri: np.ndarray
    bary: np.ndarray

    def interpolate(self, values, faces):
        """Interpolate per-vertex ``values`` (r, c) over the texture -> (size, size, c) float32 (0 outside)."""
        out = np.zeros((self.size, self.size, values.shape[1]), dtype=np.float32)
        m = self.tri >= 0
        f = faces[self.tri[m]]
        b = self.bary[m]
        out[m] = (values[f[:, 0]] * b[:, :1] + values[f[:, 1]] * b[:, 1:2] + values[f[:, 2]] * b[:, 2:3])
        return out


def raster_uv(st, faces, size):
    """Rasterise triangles in texture space (texel centres).

    Parameters
    ----------
    st : (r, 2) float   texture coordinates in [0, 1]
    faces : (f, 3) int64
    size : int

    Returns
    -------
    UVRaster
    """
    tri = np.full((size, size), -1, dtype=np.int32)
    bary = np.zeros((size, size, 3), dtype=np.float32)
    p = st.astype(np.float64) * size - 0.5  # texel-centre coordinates
    a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    lo = np.clip(np.floor(np.minimum(np.minimum(a, b), c)).astype(np.int64), 0, size - 1)
    hi = np.clip(np.ceil(np.maximum(np.maximum(a, b), c)).astype(np.int64), 0, size - 1)
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    valid = np.abs(det) > 1e-12
    dims = hi - lo + 1
    # Triangles grouped by bounding-box size, each group rasterised at once; later triangles win.
    keys = dims[:, 0] * (size + 1) + dims[:, 1]
    for key in np.unique(keys[valid]):
        ids = np.flatnonzero(valid & (keys == key))
        bw, bh = int(key // (size + 1)), int(key % (size + 1))
        oy, ox = np.mgrid[0:bh, 0:bw]
        gx = lo[ids, 0, None, None] + ox[None]
        gy = lo[ids, 1, None, None] + oy[None]
        dx, dy = gx - a[ids, 0, None, None], gy - a[ids, 1, None, None]
        cx, cy = (c[ids] - a[ids])[:, 0, None, None], (c[ids] - a[ids])[:, 1, None, None]
        bx, by = (b[ids] - a[ids])[:, 0, None, None], (b[ids] - a[ids])[:, 1, None, None]
        dd = det[ids, None, None]
        l1 = (dx * cy - cx * dy) / dd
        l2 = (bx * dy - dx * by) / dd
        l0 = 1.0 - l1 - l2
        inside = (l0 >= -1e-9) & (l1 >= -1e-9) & (l2 >= -1e-9) & (gx < size) & (gy < size)
        n_i, yy, xx = np.nonzero(inside)
        order = np.argsort(ids[n_i], kind="stable")
        n_i, yy, xx = n_i[order], yy[order], xx[order]
        ty, tx = gy[n_i, yy, xx], gx[n_i, yy, xx]
        tri[ty, tx] = ids[n_i]
        bary[ty, tx] = np.stack([l0[n_i, yy, xx], l1[n_i, yy, xx], l2[n_i, yy, xx]], axis=1)
    return UVRaster(size, tri, bary)


def dilate_raster(r, iterations=3):
    """Grow the covered area by ``iterations`` texels (nearest covered texel) so mip-mapping has no seams."""
    from scipy import ndimage

    tri, bary = r.tri.copy(), r.bary.copy()
    covered = tri >= 0
    if not covered.any():
        return r
    _, (iy, ix) = ndimage.distance_transform_edt(~covered, return_indices=True)
    dist = ndimage.distance_transform_edt(~covered)
    grow = (~covered) & (dist <= iterations)
    tri[grow] = r.tri[iy[grow], ix[grow]]
    bary[grow] = r.bary[iy[grow], ix[grow]]
    return UVRaster(r.size, tri, bary)

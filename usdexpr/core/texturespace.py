"""The face mesh's texture space: what of a subject-image texture a fixed-``st`` mesh may show.

A face mesh's ``primvars:st`` is its rest (neutral) vertices projected
through the subject's camera, so a texture in the subject's image space maps
onto it. Two things go wrong when that mesh is seen from elsewhere or
deforms:

* texels whose surface the camera sees edge-on or not at all (the sides of
  the head, the neck under the jaw, a vertex hidden behind another) hold
  whatever the photo has there, the backdrop included;
* a deforming mesh (blend shapes) carries its fixed ``st`` with it, while a
  frame's synthesized image has the expression's geometry: its lips are
  where the deformed mesh projects, not where the rest mesh does, and a
  fixed-``st`` mesh shows them twice.

:class:`TextureSpace` fixes both: it rasterizes the rest mesh's projection
once (nearest surface wins), marks the texels whose surface faces the camera
(:data:`FACING_COS`) as seen, and :meth:`TextureSpace.apply` turns a frame's
image into a texture for the fixed ``st``: each seen texel is read where its
surface point projects in that frame (the deformed mesh's projection, when
given), and every texel beyond the face (unseen and connected to the
texture's border) takes the local average of the seen texels around the
nearest one (skin, never the backdrop); small unseen holes inside the face
keep the image. Vertices hidden at rest (:meth:`TextureSpace.hidden_st`) get
the ``st`` of the nearest filled texel, so their triangles show that skin
instead of the surface in front of them.
"""

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from .warp import raster_ids, sample_remap

__all__ = ["FACING_COS", "FILL_SIGMA", "FILL_COARSE_SIGMA", "TextureSpace", "texture_space", "mesh_st",
           "fill_decimation", "gaussian_at", "srgb_to_linear", "linear_to_srgb"]

#: A texel is seen when its surface's normal is within acos(FACING_COS) (about 78 degrees) of the view ray.
FACING_COS = 0.2

#: Width of the local skin average that fills unseen texels, as a fraction of the texture's larger side.
FILL_SIGMA = 0.02

#: The fill's Gaussian is evaluated on the texture area-averaged by an integer factor that leaves it at
#: least this many cells wide there (:func:`fill_decimation`); 1 (no decimation) for small textures.
FILL_COARSE_SIGMA = 4.0


def fill_decimation(sigma, coarse_sigma=FILL_COARSE_SIGMA):
    """The integer factor the fill's Gaussian of ``sigma`` texels is evaluated at: ``max(1, floor(sigma /
    coarse_sigma))`` (int); 1 means the full-resolution Gaussian."""
    return max(1, int(float(sigma) // float(coarse_sigma)))


def gaussian_at(image, rows, cols, sigma, factor=1):
    """A Gaussian blur of ``image`` sampled at some texels: (N, C) float32.

    Parameters
    ----------
    image : (H, W, C) or (H, W) float32
    rows, cols : (N,) int64
        The texels.
    sigma : float
        Standard deviation in texels.
    factor : int
        1: OpenCV's ``GaussianBlur`` of the whole image (reflected border) read at the texels.
        k > 1: the image area-averaged onto a grid k times coarser (``cv2.resize``, ``INTER_AREA``),
        blurred there by the Gaussian whose variance plus the averaging box's, ``(k**2 - 1) / 12``
        texels squared, is ``sigma**2``, and read bilinearly at the texels' centres: about ``k**2``
        times less work. For values in [0, 1] at ``sigma / k = 4`` it is within about 3e-3 of the
        full-resolution blur on smooth content with sharp edges (skin inside a face's outline; under
        1e-2 on white noise), under one 8-bit code value (``docs/measurements.md``).

    Returns
    -------
    (N, C) float32
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    h, w = img.shape[:2]
    c = 1 if img.ndim == 2 else img.shape[2]
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    if factor <= 1:
        return cv2.GaussianBlur(img, (0, 0), sigma).reshape(h * w, c)[rows * w + cols]
    wc, hc = max(1, -(-w // factor)), max(1, -(-h // factor))
    coarse = cv2.resize(img, (wc, hc), interpolation=cv2.INTER_AREA)
    sx, sy = wc / w, hc / h
    var = max(float(sigma) ** 2 - (factor * factor - 1) / 12.0, 0.25)
    blurred = cv2.GaussianBlur(coarse, (0, 0), sigmaX=np.sqrt(var) * sx, sigmaY=np.sqrt(var) * sy)
    mx = ((cols + 0.5) * sx - 0.5).astype(np.float32)[None]
    my = ((rows + 0.5) * sy - 0.5).astype(np.float32)[None]
    out = cv2.remap(blurred, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    return out.reshape(len(rows), c)



def srgb_to_linear(image):
    """sRGB-encoded values in [0, 1] to linear light (IEC 61966-2-1), float32 of the same shape."""
    c = np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(image):
    """Linear light (clipped to [0, 1]) to sRGB-encoded values, float32 of the same shape."""
    c = np.clip(np.asarray(image, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055).astype(np.float32)


def mesh_st(uv, size):
    """Texture coordinates of pixel positions: (V, 2) float64, ``s = u / W``, ``t = 1 - v / H``."""
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([uv[:, 0] / size[0], 1.0 - uv[:, 1] / size[1]], axis=1)


@dataclass
class TextureSpace:
    """The rest mesh's projection rasterized over the texture (see the module docstring).

    Attributes
    ----------
    size : (int, int)
        (width, height) of the texture.
    triangles : (t, 3) int64
    texel_triangle : (P,) int64
        For each seen texel (flat row-major index in ``texels``), its triangle.
    texel_bary : (P, 3) float64
        Its barycentrics in that triangle.
    texels : (P,) int64
        Flat indices of the seen texels.
    nearest : (H*W,) int64
        For every texel, the flat index of the nearest seen texel; itself when seen or in an
        unseen hole inside the face (only what is connected to the border is filled).
    hidden : (V,) bool
        Vertices no seen texel's triangle uses (hidden or edge-on at rest).
    """

    size: tuple
    triangles: np.ndarray
    texel_triangle: np.ndarray
    texel_bary: np.ndarray
    texels: np.ndarray
    nearest: np.ndarray
    hidden: np.ndarray

    @property
    def filled(self):
        """(H, W) bool: the texels beyond the face, which :meth:`apply` fills with skin."""
        w, h = self.size
        return (self.nearest != np.arange(h * w)).reshape(h, w)

    @property
    def seen(self):
        """(H, W) bool: the seen texels."""
        w, h = self.size
        out = np.zeros(h * w, dtype=bool)
        out[self.texels] = True
        return out.reshape(h, w)

    def apply(self, image, uv=None):
        """A frame's image as a texture for the rest mesh's fixed ``st``.

        Parameters
        ----------
        image : (H, W, C) float32
            The frame's image in the subject's image space.
        uv : (V, 2) float64 or None
            Where the mesh's vertices project in this frame (the deformed
            mesh), pixels; None: where they project at rest (no resampling).

        Returns
        -------
        (H, W, C) float32
            Seen texels read at their surface point's position in the frame,
            the others the local average of the seen texels (a Gaussian of
            :data:`FILL_SIGMA`) at the nearest seen texel, evaluated by :func:`gaussian_at`
            at the decimation :func:`fill_decimation` gives (1, exact, for textures up to about
            200 texels on their larger side; 4 at 600x800).
        """
        w, h = self.size
        img = np.ascontiguousarray(image, dtype=np.float32)
        c = 1 if img.ndim == 2 else img.shape[2]
        flat = img.reshape(h * w, c)
        if uv is not None:
            src = np.einsum("pk,pkd->pd", self.texel_bary,
                            np.asarray(uv, dtype=np.float64)[self.triangles[self.texel_triangle]])
            out = flat.copy()
            out[self.texels] = sample_remap(img, src, cubic=False).reshape(-1, c)
        else:
            out = flat.copy()
        unseen, seen, at, which, den, factor = self._fill
        if len(unseen):
            # normalized convolution of the seen texels: a local average of skin, not one texel's streak;
            # only its values at the nearest seen texels of the unseen ones are read
            sigma = FILL_SIGMA * max(w, h)
            ys, xs = np.divmod(at, w)
            mask = seen if c == 1 else self._seen_channels(c)
            num = gaussian_at(cv2.multiply(out.reshape(h, w, c) if c > 1 else out.reshape(h, w), mask),
                              ys, xs, sigma, factor)
            # texels as single c-float items: one gather of the N values and one scatter, not per float
            item = np.dtype((np.void, 4 * c))
            np.put(out.reshape(-1).view(item), unseen, np.take(np.ascontiguousarray(num / den).view(item), which))
        return out.reshape(img.shape)

    def _seen_channels(self, c):
        """The seen mask repeated over ``c`` channels, (H, W, c) float32, kept per ``c``."""
        masks = self.__dict__.setdefault("_seen_masks", {})
        if c not in masks:
            masks[c] = np.ascontiguousarray(np.repeat(self._fill[1][..., None], c, axis=2))
        return masks[c]

    @cached_property
    def _fill(self):
        """What :meth:`apply`'s fill takes from the texture space alone, made at the first frame: the
        unseen texels (U,) int64, the seen mask (H, W) float32, the distinct nearest seen texels of the
        unseen ones (N,) int64, which of them each unseen texel takes (U,) int64, the blurred mask at
        them (N, 1) float32 (floored at 1e-6) and the fill's decimation (:func:`fill_decimation`)."""
        w, h = self.size
        unseen = np.flatnonzero(self.nearest != np.arange(h * w))
        seen = np.zeros((h, w), dtype=np.float32)
        seen.reshape(-1)[self.texels] = 1.0
        at, which = np.unique(self.nearest[unseen], return_inverse=True)
        sigma = FILL_SIGMA * max(w, h)
        factor = fill_decimation(sigma)
        ys, xs = np.divmod(at, w)
        den = gaussian_at(seen, ys, xs, sigma, factor)
        return unseen, seen, at, which.reshape(-1), np.maximum(den, 1e-6), factor

    def hidden_st(self, st):
        """``st`` (V, 2) with every hidden vertex moved to the nearest filled texel (:attr:`filled`).

        The texel is looked up from the vertex's own position; hidden vertices
        then sample the skin :meth:`apply` puts on unseen texels. Returns a copy.
        """
        w, h = self.size
        st = np.array(st, dtype=np.float64)
        if not self.hidden.any():
            return st
        unseen = self.filled
        if not unseen.any():
            return st
        # nearest filled texel of every texel (distance to the nearest zero of `~filled`)
        _, labels = cv2.distanceTransformWithLabels((~unseen).astype(np.uint8), cv2.DIST_L2, 5,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
        zeros = np.flatnonzero(unseen.reshape(-1))
        lab_of = np.zeros(int(labels.max()) + 1, dtype=np.int64)
        lab_of[labels.reshape(-1)[zeros]] = zeros
        idx = np.flatnonzero(self.hidden)
        px = np.clip((st[idx, 0] * w).astype(np.int64), 0, w - 1)
        py = np.clip(((1.0 - st[idx, 1]) * h).astype(np.int64), 0, h - 1)
        target = lab_of[labels[py, px]]
        ty, tx = np.divmod(target, w)
        st[idx, 0] = (tx + 0.5) / w
        st[idx, 1] = 1.0 - (ty + 0.5) / h
        return st


def texture_space(uv, depth, normals_cos, triangles, size, facing_cos=FACING_COS):
    """The :class:`TextureSpace` of a rest mesh seen through the subject's camera.

    Parameters
    ----------
    uv : (V, 2) float64
        The rest vertices' projections, pixels.
    depth : (V,) float64
        Their camera-space depth (larger is farther).
    normals_cos : (V,) float64
        Cosine between each vertex normal and the ray towards the camera
        (1 facing it, <= 0 facing away).
    triangles : (t, 3) int
    size : (int, int)
        (width, height).
    facing_cos : float
        A texel is seen when its triangle's mean cosine exceeds this.

    Returns
    -------
    TextureSpace
    """
    w, h = int(size[0]), int(size[1])
    tris = np.asarray(triangles, dtype=np.int64)
    uv = np.asarray(uv, dtype=np.float64)
    # painter's order: the farthest triangle first, so the nearest one covers a texel last (the highest id wins)
    order = np.argsort(-np.asarray(depth, dtype=np.float64)[tris].mean(axis=1), kind="stable")
    ids, coef = raster_ids(uv, tris[order], w, h)
    texels = np.flatnonzero(ids >= 0)
    tri = order[ids[texels]]
    facing = np.asarray(normals_cos, dtype=np.float64)[tris].mean(axis=1) > facing_cos
    keep = facing[tri]
    texels, tri, local = texels[keep], tri[keep], ids[texels][keep]
    x = (texels % w).astype(np.float64) + 0.5
    y = (texels // w).astype(np.float64) + 0.5
    k = coef[local]
    l1 = k[:, 0, 0] * x + k[:, 0, 1] * y + k[:, 0, 2]
    l2 = k[:, 1, 0] * x + k[:, 1, 1] * y + k[:, 1, 2]
    bary = np.stack([1.0 - l1 - l2, l1, l2], axis=1)
    seen = np.zeros(h * w, dtype=np.uint8)
    seen[texels] = 1
    if len(texels):
        _, labels = cv2.distanceTransformWithLabels((1 - seen).reshape(h, w), cv2.DIST_L2, 5,
                                                    labelType=cv2.DIST_LABEL_PIXEL)
        lab_of = np.zeros(int(labels.max()) + 1, dtype=np.int64)
        lab_of[labels.reshape(-1)[texels]] = texels
        nearest = lab_of[labels.reshape(-1)]
    else:
        nearest = np.arange(h * w, dtype=np.int64)
    # unseen holes inside the seen face (nostrils, the lip line, eye corners) keep the image: only what
    # is connected to the texture's border is beyond the face
    n, comp = cv2.connectedComponents((1 - seen).reshape(h, w), connectivity=4)
    border = np.unique(np.concatenate([comp[0], comp[-1], comp[:, 0], comp[:, -1]]))
    inside = ~np.isin(comp.reshape(-1), border) & (seen == 0)
    nearest[inside] = np.flatnonzero(inside)
    used = np.zeros(len(uv), dtype=bool)
    used[tris[np.unique(tri)].reshape(-1)] = True
    return TextureSpace(size=(w, h), triangles=tris, texel_triangle=tri, texel_bary=bary, texels=texels,
                        nearest=nearest, hidden=~used)

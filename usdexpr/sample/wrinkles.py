"""Expression wrinkles from the deformation: skin compression in UV space -> normal map.

For every skin triangle the deformation gradient from texture space to the
surface is compared between the neutral and the deformed mesh (the
generalised eigenproblem ``C1 v = lam C0 v`` of the two metric tensors). The
smallest stretch ratio ``sqrt(lam_min)`` below 1 is a compression along the
texture direction ``v``; skin buckles into furrows running perpendicular to
it. The compression tensor ``c v v^T`` is averaged to the vertices,
interpolated over the texture, smoothed, and then selects, per texel, among
precomputed oriented band-noise patterns (quasi-parallel creases) with a depth
that grows with the compression. So raised brows (vertical compression of the
forehead) give horizontal furrows, lowered brows give vertical glabella lines,
smiles give crow's feet and nasolabial folds, for any blendshape combination.

Skin does not crease everywhere it is compressed: fleshy cheeks bulge while the
skin over the forehead, between the brows, at the eye corners, under the eyes,
along the nasolabial line, around the lips and on the chin folds. A static,
per-identity susceptibility map built from the 68 landmarks (independent of
any expression) scales the crease depth accordingly.

The height field (wrinkles + static pores) becomes a tangent-space normal map,
and the crease depth also a cavity (occlusion) map.
"""

import numpy as np
from scipy import ndimage

from .noise import band_noise, gaussian_noise

#: Orientations of the precomputed crease patterns (over [0, pi)).
N_ORIENT = 6
#: The compression field is smooth: it is computed at 1/LOWRES of the texture size and upsampled.
LOWRES = 4
#: Compression (1 - stretch ratio) where wrinkles start and where they reach full depth.
COMPRESSION_START, COMPRESSION_FULL = 0.04, 0.25
#: Crease spacing in texels of a 1024 face texture (~0.25 mm a texel): fine and coarse.
WAVELENGTHS = (13.0, 36.0)
#: Normal-map slope scale of full-depth wrinkles and of pores.
WRINKLE_STRENGTH, PORE_STRENGTH = 4.5, 0.10
#: Cavity darkening at the bottom of a full-depth crease (the occlusion texture: 1 - CAVITY * depth).
CAVITY = 0.7


def _metric(st, p, faces):
    """Per-triangle metric tensor of the map texture -> surface. -> (f, 2, 2), and texture-space area (f,)."""
    du = np.stack([st[faces[:, 1]] - st[faces[:, 0]], st[faces[:, 2]] - st[faces[:, 0]]], axis=2)  # (f, 2, 2)
    dp = np.stack([p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]]], axis=2)  # (f, 3, 2)
    det = du[:, 0, 0] * du[:, 1, 1] - du[:, 0, 1] * du[:, 1, 0]
    ok = np.abs(det) > 1e-14
    inv = np.zeros_like(du)
    inv[:, 0, 0], inv[:, 1, 1] = du[:, 1, 1], du[:, 0, 0]
    inv[:, 0, 1], inv[:, 1, 0] = -du[:, 0, 1], -du[:, 1, 0]
    inv[ok] /= det[ok, None, None]
    j = dp @ inv
    return np.einsum("fki,fkj->fij", j, j), 0.5 * np.abs(det), ok


def compression_tensor(st, neutral, deformed, faces):
    """Per-triangle compression tensor ``c v v^T`` in texture space.

    Parameters
    ----------
    st : (r, 2) float       texture coordinates of the render vertices
    neutral, deformed : (r, 3) float  positions
    faces : (f, 3) int64

    Returns
    -------
    tensor : (f, 3) float64   (txx, txy, tyy)
    area : (f,) float64       texture-space area
    """
    st = st.astype(np.float64)
    c0, area, ok0 = _metric(st, neutral.astype(np.float64), faces)
    c1, _, _ = _metric(st, deformed.astype(np.float64), faces)
    # Generalised eigenproblem via Cholesky of C0: A = L^-1 C1 L^-T.
    a, b, d = c0[:, 0, 0], c0[:, 0, 1], c0[:, 1, 1]
    ok = ok0 & (a > 1e-20) & (a * d - b * b > 1e-30)
    l11 = np.sqrt(np.where(ok, a, 1.0))
    l21 = np.where(ok, b / l11, 0.0)
    l22 = np.sqrt(np.where(ok, np.maximum(d - l21 ** 2, 1e-30), 1.0))
    # L = [[l11, 0], [l21, l22]]; Linv = [[1/l11, 0], [-l21/(l11 l22), 1/l22]]
    li = np.zeros((len(a), 2, 2))
    li[:, 0, 0] = 1 / l11
    li[:, 1, 0] = -l21 / (l11 * l22)
    li[:, 1, 1] = 1 / l22
    m = li @ c1 @ np.transpose(li, (0, 2, 1))
    mx, my, mz = m[:, 0, 0], m[:, 0, 1], m[:, 1, 1]
    half_tr = 0.5 * (mx + mz)
    disc = np.sqrt(np.maximum(0.25 * (mx - mz) ** 2 + my ** 2, 0))
    lam = np.maximum(half_tr - disc, 0)
    # Eigenvector of the smaller eigenvalue.
    y = np.stack([my, lam - mx], axis=1)
    alt = np.stack([lam - mz, my], axis=1)
    use_alt = np.linalg.norm(alt, axis=1) > np.linalg.norm(y, axis=1)
    y[use_alt] = alt[use_alt]
    ny = np.linalg.norm(y, axis=1)
    y[ny < 1e-15] = [1.0, 0.0]
    v = np.einsum("fji,fj->fi", li, y)  # L^-T y
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-15)
    c = np.clip(1.0 - np.sqrt(lam), 0.0, 1.0) * ok
    c[ny < 1e-15] = 0.0
    return np.stack([c * v[:, 0] ** 2, c * v[:, 0] * v[:, 1], c * v[:, 1] ** 2], axis=1), area


class WrinkleMaps:
    """Precomputed per-identity data for the skin normal map of any deformation.

    Parameters
    ----------
    group : mesh.Group   the skin group
    raster : mesh.UVRaster   its texture raster
    neutral : (V, 3) float32   the identity's neutral head
    seed : int
    """

    def __init__(self, group, raster, neutral, seed, landmarks, shared=None):
        self.group = group
        self.raster = raster
        self.size = raster.size
        self.neutral = neutral[group.vid]
        self.landmarks = np.asarray(landmarks, dtype=np.float64)
        self.angles = np.arange(N_ORIENT) * np.pi / N_ORIENT
        if shared is not None:  # patterns, pores and the low-resolution raster do not depend on the identity
            self.patterns, self.pores, self.low = shared.patterns, shared.pores, shared.low
            self.covered = raster.tri >= 0
            self._n_r = len(group.vid)
            self.susceptibility = self._susceptibility()
            return
        rng = np.random.default_rng(seed)
        scale = self.size / 1024.0
        self.patterns = np.zeros((N_ORIENT, self.size, self.size), dtype=np.float32)
        for k, ang in enumerate(self.angles):
            fine = band_noise(rng, self.size, WAVELENGTHS[0] * scale, ang, length_ratio=5.0)
            coarse = band_noise(rng, self.size, WAVELENGTHS[1] * scale, ang, length_ratio=6.0)
            n = 0.35 * fine + 0.95 * coarse
            # Creases: narrow grooves at the maxima of the noise, flat skin between them.
            self.patterns[k] = -np.maximum(n - 0.5, 0.0) ** 1.2
        self.pores = (gaussian_noise(rng, self.size, 0.8 * scale)
                      + 0.5 * gaussian_noise(rng, self.size, 2.5 * scale)).astype(np.float32)
        self.covered = raster.tri >= 0
        from .mesh import dilate_raster, raster_uv

        self.low = dilate_raster(raster_uv(group.st, group.faces, max(self.size // LOWRES, 32)), 2)
        self._n_r = len(group.vid)
        self.susceptibility = self._susceptibility()

    def _susceptibility(self):
        """Where the skin creases when compressed, (s, s) float32 in [0, 1] at the low resolution."""
        from .textures import polyline_distance, smoothstep

        lm = self.landmarks
        pos = self.low.interpolate(self.neutral, self.group.faces).astype(np.float64)
        xy, z = pos[..., :2], pos[..., 2]
        sus = np.full(z.shape, 0.12)

        def near(d, r0, r1, amount=1.0):
            return amount * smoothstep(r1, r0, d)

        brow_top = lm[17:27, 1].max()
        x, y = xy[..., 0], xy[..., 1]
        half_w = 0.5 * (lm[26, 0] - lm[17, 0]) + 0.5
        forehead = (smoothstep(lm[17:27, 1].min() - 0.4, brow_top, y) * smoothstep(brow_top + 6.5, brow_top + 5.0, y)
                    * smoothstep(half_w + 0.8, half_w - 0.8, np.abs(x)))
        glabella = (smoothstep(1.9, 1.0, np.abs(x)) * smoothstep(lm[27, 1] - 0.8, lm[27, 1], y)
                    * smoothstep(brow_top + 1.0, brow_top, y))
        sus = np.maximum(sus, np.maximum(forehead, glabella))
        for corner, side in ((lm[36], -1.0), (lm[45], 1.0)):
            d = np.linalg.norm(xy - (corner[:2] + np.array([side * 1.1, -0.1])), axis=-1)
            sus = np.maximum(sus, near(d, 0.9, 1.8))
        for lid in (lm[[36, 41, 40, 39], :2], lm[[42, 47, 46, 45], :2]):
            d, _ = polyline_distance(xy, lid - np.array([0.0, 0.55]))
            sus = np.maximum(sus, near(d, 0.25, 0.6, 0.75))
        for wing, corner, side in ((lm[31], lm[48], -1.0), (lm[35], lm[54], 1.0)):
            line = np.array([wing[:2] + [side * 0.7, 0.4], corner[:2] + [side * 0.5, -0.1],
                             corner[:2] + [side * 0.3, -1.2]])
            d, _ = polyline_distance(xy, line)
            sus = np.maximum(sus, near(d, 0.35, 0.9))
        lip = lm[48:60, :2]
        d, _ = polyline_distance(xy, np.vstack([lip, lip[:1]]))
        sus = np.maximum(sus, near(d, 0.5, 1.0, 0.8))
        chin = np.linalg.norm((xy - (lm[8, :2] + [0.0, 1.6])) / [2.0, 1.3], axis=-1)
        sus = np.maximum(sus, near(chin, 0.6, 1.0, 0.85))
        front = smoothstep(lm[:, 2].min() - 3.0, lm[:, 2].min() - 1.0, z)
        return (sus * front).astype(np.float32)

    def for_identity(self, neutral, landmarks):
        """The same maps (patterns, pores, rasters) for another identity's neutral head."""
        return WrinkleMaps(self.group, self.raster, neutral, 0, landmarks, shared=self)

    def compression_texture(self, deformed):
        """Per-texel smoothed compression tensor (size, size, 3) for ICT positions ``deformed`` (V, 3)."""
        g = self.group
        t, area = compression_tensor(g.st, self.neutral, deformed[g.vid], g.faces)
        idx = g.faces.ravel()
        ta = np.repeat(t * area[:, None], 3, axis=0)
        acc = np.stack([np.bincount(idx, weights=ta[:, j], minlength=self._n_r) for j in range(3)], axis=1)
        wsum = np.bincount(idx, weights=np.repeat(area, 3), minlength=self._n_r)
        vert = (acc / np.maximum(wsum, 1e-20)[:, None]).astype(np.float32)
        tex = self.low.interpolate(vert, g.faces)
        sigma = 3.0 * self.low.size / 1024.0 * LOWRES
        return np.stack([ndimage.gaussian_filter(tex[..., k], sigma) for k in range(3)], axis=-1)

    def _upsampler(self, n):
        """(size, n) bilinear interpolation matrix from n to size samples (texel centres, clamped)."""
        if getattr(self, "_up", None) is None or self._up.shape[1] != n:
            x = (np.arange(self.size) + 0.5) * n / self.size - 0.5
            i0 = np.clip(np.floor(x).astype(int), 0, n - 1)
            i1 = np.clip(i0 + 1, 0, n - 1)
            f = np.clip(x - i0, 0, 1)
            up = np.zeros((self.size, n), dtype=np.float32)
            up[np.arange(self.size), i0] += 1 - f
            up[np.arange(self.size), i1] += f
            self._up = up
        return self._up

    def crease_weights(self, deformed):
        """Per-orientation crease depth at low resolution, (N_ORIENT, s, s) float32 (s = size / LOWRES)."""
        tex = self.compression_texture(deformed)
        a, b, d = tex[..., 0], tex[..., 1], tex[..., 2]
        c = 0.5 * (a + d) + np.sqrt(np.maximum(0.25 * (a - d) ** 2 + b ** 2, 0))
        theta = 0.5 * np.arctan2(2 * b, a - d)
        depth = np.clip((c - COMPRESSION_START) / (COMPRESSION_FULL - COMPRESSION_START), 0, 1)
        depth = depth * depth * (3 - 2 * depth) * self.susceptibility
        w = np.maximum(np.cos(2 * (theta[None] - self.angles[:, None, None])), 0) ** 2
        w /= np.maximum(w.sum(axis=0, keepdims=True), 1e-9)
        return (w * depth[None]).astype(np.float32)

    def creases(self, deformed):
        """Expression crease height (size, size) float32 (<= 0; 0 where the skin is not compressed)."""
        h = np.zeros((self.size, self.size), dtype=np.float32)
        wl = self.crease_weights(deformed)
        if not wl.any():
            return h
        up = self._upsampler(wl.shape[1])
        for k in range(N_ORIENT):
            # Only the bounding box of where this orientation has creases (weights below 1e-3 deepen
            # a crease by under 0.4% of its full depth; they are dropped).
            rows = np.flatnonzero((wl[k] > 1e-3).any(axis=1))
            if len(rows) == 0:
                continue
            cols = np.flatnonzero((wl[k] > 1e-3).any(axis=0))
            r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
            out_r = np.flatnonzero(up[:, r0:r1].any(axis=1))
            out_c = np.flatnonzero(up[:, c0:c1].any(axis=1))
            R, C = slice(out_r[0], out_r[-1] + 1), slice(out_c[0], out_c[-1] + 1)
            wk = up[R, r0:r1] @ wl[k, r0:r1, c0:c1] @ up[C, c0:c1].T
            wk *= self.patterns[k][R, C]
            h[R, C] += wk
        return h

    def maps(self, deformed, wrinkles=True):
        """Skin detail maps for one deformation.

        Returns
        -------
        normal : (size, size, 3) uint8   tangent-space normals, 8-bit encoded (pyrender's normalTexture)
        occlusion : (size, size) float32   cavity term in [0, 1] (pyrender's occlusionTexture), or None
            when there are no creases
        """
        crease = self.creases(deformed) if wrinkles else None
        h = PORE_STRENGTH * self.pores
        occlusion = None
        if crease is not None and crease.any():
            h = h + WRINKLE_STRENGTH * crease
            occlusion = 1.0 - CAVITY * np.clip(-crease, 0.0, 1.0)
        return self._normals(h), occlusion

    def normal_map(self, deformed, wrinkles=True):
        """Tangent-space normal map (size, size, 3) uint8 (8-bit encoded) for pyrender's normalTexture."""
        return self.maps(deformed, wrinkles)[0]

    def _normals(self, h):
        gy, gx = np.gradient(h)  # per texel; rows are +t, columns +s
        # pyrender builds its tangent frame from screen-space derivatives (T along +s, B = N x T).
        # Signs checked by rendering a raised dome under the key light from the upper left:
        # its upper-left side comes out brighter .
        inv = 1.0 / np.sqrt(gx * gx + gy * gy + 1.0)
        n = np.empty(h.shape + (3,), dtype=np.uint8)
        n[..., 0] = np.rint(127.5 - 127.5 * gx * inv)
        n[..., 1] = np.rint(127.5 - 127.5 * gy * inv)
        n[..., 2] = np.rint(127.5 + 127.5 * inv)
        return n

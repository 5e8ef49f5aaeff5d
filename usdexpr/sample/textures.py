"""Procedural albedo textures in UV space: skin (face and head) and eyes.

Features are painted from each texel's position on the identity's neutral
head (obtained by rasterising the mesh in UV space), so brows, lips and the
hairline land where the landmarks are for any identity. Values are sRGB in
[0, 1], ``(size, size, 3) float32``.
"""

from dataclasses import dataclass

import numpy as np

from .noise import band_noise, gaussian_noise


@dataclass
class Look:
    """Per-identity colours (sRGB)."""

    skin: tuple
    lips: tuple
    brows: tuple
    hair: tuple
    iris: tuple


def identity_look(rng):
    """Random but plausible colours for one identity."""
    tone = rng.uniform(0.0, 1.0)
    skin = np.array([0.80, 0.60, 0.50]) * (1 - tone) + np.array([0.62, 0.43, 0.33]) * tone
    skin = skin * rng.uniform(0.95, 1.03, size=3)
    lips = skin * np.array([0.86, 0.58, 0.60])
    hair_dark = rng.uniform(0.05, 0.30)
    hair = np.array([1.0, 0.72, 0.52]) * hair_dark
    brows = hair * 0.85
    irises = [np.array([0.35, 0.22, 0.12]), np.array([0.28, 0.40, 0.52]), np.array([0.36, 0.38, 0.20]),
              np.array([0.22, 0.14, 0.08])]
    iris = irises[int(rng.integers(len(irises)))] * rng.uniform(0.9, 1.1)
    return Look(*(tuple(float(v) for v in np.clip(c, 0, 1)) for c in (skin, lips, brows, hair, iris)))


def smoothstep(e0, e1, x):
    """Hermite step of ``x`` from 0 at ``e0`` to 1 at ``e1`` (either order), clamped; array like ``x``."""
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def polyline_distance(p, line, reach=3.0):
    """Distance of points p (..., 2) to a polyline (k, 2), and the arc parameter in [0, 1] of the nearest point.

    Only points within ``reach`` of the polyline's bounding box are computed; the others get inf.
    """
    best = np.full(p.shape[:-1], np.inf)
    arc = np.zeros(p.shape[:-1])
    lo, hi = line.min(axis=0) - reach, line.max(axis=0) + reach
    near = np.all((p >= lo) & (p <= hi), axis=-1)
    q = p[near]
    qbest = np.full(len(q), np.inf)
    qarc = np.zeros(len(q))
    seg_len = np.linalg.norm(np.diff(line, axis=0), axis=1)
    cum = np.concatenate([[0], np.cumsum(seg_len)]) / max(seg_len.sum(), 1e-9)
    for i in range(len(line) - 1):
        a, b = line[i], line[i + 1]
        ab = b - a
        t = np.clip(((q - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
        d = np.linalg.norm(q - (a + t[:, None] * ab), axis=-1)
        closer = d < qbest
        qbest = np.where(closer, d, qbest)
        qarc = np.where(closer, cum[i] + t * (cum[i + 1] - cum[i]), qarc)
    best[near] = qbest
    arc[near] = qarc
    return best, arc


def _inside_polygon(p, poly):
    """Even-odd point in polygon for p (..., 2), poly (k, 2)."""
    x, y = p[..., 0], p[..., 1]
    inside = np.zeros(p.shape[:-1], dtype=bool)
    for i in range(len(poly)):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % len(poly)]
        cond = (y0 > y) != (y1 > y)
        xc = (x1 - x0) * (y - y0) / ((y1 - y0) if y1 != y0 else 1e-12) + x0
        inside ^= cond & (x < xc)
    return inside


def _mix(img, colour, alpha):
    a = np.clip(alpha, 0, 1)[..., None]
    return img * (1 - a) + np.asarray(colour, dtype=np.float32) * a


def skin_albedo(pos, covered, lm, look, rng, size):
    """Skin albedo of the face (or head) UV tile.

    Parameters
    ----------
    pos : (size, size, 3) float32   neutral position of each texel (cm)
    covered : (size, size) bool     texels on the mesh
    lm : (68, 3) float              the identity's 68 landmarks (cm)
    look : Look
    rng : numpy Generator
    size : int

    Returns
    -------
    (size, size, 3) float32 sRGB
    """
    xy, z = pos[..., :2].astype(np.float64), pos[..., 2].astype(np.float64)
    base = np.asarray(look.skin, dtype=np.float32)
    img = np.broadcast_to(base, (size, size, 3)).astype(np.float32).copy()
    # Low-frequency tone variation, slightly redder where darker.
    mottle = gaussian_noise(rng, size, 24.0)
    img *= (1 + 0.035 * mottle[..., None] * np.array([1.0, 1.25, 1.3], dtype=np.float32))
    blotch = gaussian_noise(rng, size, 6.0)
    img *= (1 + 0.018 * blotch[..., None])
    # Redness on the cheeks, nose tip and chin.
    red = np.zeros((size, size))
    for centre, radius, amount in ((0.5 * (lm[2] + lm[31]), 2.2, 0.9), (0.5 * (lm[14] + lm[35]), 2.2, 0.9),
                                   (lm[30], 1.0, 0.7), (lm[8] + np.array([0, 1.0, 0]), 1.5, 0.3)):
        d2 = ((pos - centre) ** 2).sum(axis=-1)
        red += amount * np.exp(-d2 / (2 * radius ** 2))
    img = img * (1 - 0.10 * red[..., None] * np.array([-0.2, 0.55, 0.5], dtype=np.float32))
    # Pores: fine grain and sparse dark dots.
    grain = gaussian_noise(rng, size, 0.7)
    img *= (1 + 0.035 * grain[..., None])
    dots = gaussian_noise(rng, size, 0.9)
    img *= (1 - 0.10 * smoothstep(2.0, 2.8, dots)[..., None])
    # A few moles.
    for _ in range(int(rng.integers(2, 6))):
        c = lm[int(rng.integers(0, 68))] + rng.normal(0, 1.5, 3)
        d2 = ((pos - c) ** 2).sum(axis=-1)
        img = _mix(img, base * np.array([0.55, 0.42, 0.36]), 0.8 * np.exp(-d2 / (2 * 0.06 ** 2)))
    front = z > lm[:, 2].min() - 1.0
    # Eyelid skin and lash line.
    for eye in (lm[36:42, :2], lm[42:48, :2]):
        d, _ = polyline_distance(xy, np.vstack([eye, eye[:1]]))
        ez = z > eye.mean() * 0 + lm[36:48, 2].min() - 1.5
        img = _mix(img, base * np.array([0.80, 0.62, 0.60]), 0.35 * np.exp(-d / 0.6) * ez)
        img = _mix(img, np.asarray(look.brows) * 0.6, 0.7 * smoothstep(0.12, 0.02, d) * ez)
    # Brows: a band below the iBUG brow line (its points sit on the brow's upper edge).
    for idx, inner in ((np.arange(17, 22), 21), (np.arange(22, 27), 22)):
        line = lm[idx, :2] - np.array([0.0, 0.30])
        if inner == 22:
            line = line[::-1]  # start at the inner end
        else:
            line = line[::-1]
        d, t = polyline_distance(xy, line)
        half = 0.55 * (1 - t) + 0.22 * t
        angle = np.arctan2(*(line[-1] - line[0])[::-1])
        hairs = band_noise(rng, size, 2.2, angle + np.pi / 2 - 0.4 * (1 if inner == 21 else -1), length_ratio=3.0)
        dens = smoothstep(half, half * 0.45, d) * front * (0.65 + 0.35 * np.clip(hairs, -1.5, 1.5) / 1.5)
        img = _mix(img, look.brows, 0.92 * np.clip(dens, 0, 1))
    # Lips: inside the outer lip contour, soft edge, fine vertical lines.
    lip_poly = lm[48:60, :2]
    inside = _inside_polygon(xy, lip_poly)
    d, _ = polyline_distance(xy, np.vstack([lip_poly, lip_poly[:1]]))
    sd = np.where(inside, d, -d)
    lip_z = z > lm[48:68, 2].min() - 2.5
    lines = band_noise(rng, size, 3.0, 0.0, length_ratio=2.0)
    lip_col = np.asarray(look.lips, dtype=np.float32)
    alpha = smoothstep(-0.05, 0.08, sd) * lip_z
    img = _mix(img, lip_col[None, None] * (1 + 0.06 * lines[..., None]), alpha)
    # Hairline and scalp: hair above a line that runs down the sides and back of the head.
    hairline_front = lm[19:25, 1].max() + 5.9 + 0.02 * xy[..., 0] ** 2
    hl = 4.2 + (hairline_front - 4.2) * smoothstep(-1.0, 6.0, z)
    strands = band_noise(rng, size, 2.0, 0.0, length_ratio=8.0)
    hair_a = smoothstep(hl, hl + 0.5, xy[..., 1])
    hair_col = np.asarray(look.hair, dtype=np.float32)[None, None] * (1 + 0.25 * strands[..., None])
    img = _mix(img, hair_col, 0.97 * hair_a)
    img[~covered] = base
    return np.clip(img, 0, 1).astype(np.float32)


def eye_albedo(angle, cos_sin, look, rng, size):
    """Eyeball albedo: sclera, iris with radial streaks and a limbal ring, pupil.

    Parameters
    ----------
    angle : (size, size) float   angle of each texel from its eye's optical axis (rad)
    cos_sin : (size, size, 2)    azimuth around the axis as a unit vector
    """
    phi = np.arctan2(cos_sin[..., 1], cos_sin[..., 0])
    streak = np.zeros_like(phi)
    for f in (17, 29, 41, 63):
        streak += np.sin(f * phi + rng.uniform(0, 2 * np.pi)) / 4
    r_iris, r_pupil = 0.50, 0.20
    sclera = np.array([0.90, 0.87, 0.84], dtype=np.float32)
    img = np.broadcast_to(sclera, (size, size, 3)).astype(np.float32).copy()
    # Pinker toward the back and the corners of the eye.
    img = _mix(img, np.array([0.85, 0.62, 0.58]), 0.5 * smoothstep(0.9, 1.6, angle))
    iris = np.asarray(look.iris, dtype=np.float32)
    radial = angle / r_iris
    col = iris[None, None] * (1 + 0.28 * streak[..., None]) * (0.8 + 0.5 * radial[..., None] * (1 - radial[..., None]))
    col = _mix(col, iris * 0.35, smoothstep(0.80, 1.0, radial))  # limbal ring
    img = _mix(img, col, smoothstep(r_iris + 0.02, r_iris - 0.02, angle))
    img = _mix(img, np.array([0.015, 0.012, 0.012]), smoothstep(r_pupil + 0.015, r_pupil - 0.015, angle))
    return np.clip(img, 0, 1).astype(np.float32)

"""Image statistics on arrays: the checked float32 pair and SSIM.

:func:`check_pair` converts two images to float32 arrays of one channel count;
:func:`ssim` is Wang et al. 2004's SSIM with an 11x11 Gaussian window (sigma
1.5). The comparison verdicts built on them are in :mod:`usdexpr.compare.imagediff`.

Pure numpy/scipy: no files, no printing.
"""

import numpy as np

from ..errors import InputError


def _as_float_image(image, name):
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[2] < 1:
        raise InputError(f"`{name}` must be an (H, W) or (H, W, C) image array, got shape {img.shape}")
    if not np.issubdtype(img.dtype, np.floating):
        raise InputError(f"`{name}` must be a float array (8-bit values scaled to [0, 1]), got {img.dtype}")
    return img.astype(np.float32, copy=False)


def _pad_channels(a, b):
    c = max(a.shape[2], b.shape[2])
    if a.shape[2] < c:
        a = np.concatenate([a, np.zeros(a.shape[:2] + (c - a.shape[2],), np.float32)], axis=2)
    if b.shape[2] < c:
        b = np.concatenate([b, np.zeros(b.shape[:2] + (c - b.shape[2],), np.float32)], axis=2)
    return a, b


def check_pair(result, reference):
    """Validate and convert an image pair.

    Parameters
    ----------
    result, reference : (H, W) or (H, W, C) float arrays

    Returns
    -------
    a, b : (H, W, C) float32
        Both with the larger channel count (missing channels are 0).
    """
    a = _as_float_image(result, "result")
    b = _as_float_image(reference, "reference")
    if a.shape[:2] != b.shape[:2]:
        raise InputError(f"images differ in size: result {a.shape[1]}x{a.shape[0]}, "
                         f"reference {b.shape[1]}x{b.shape[0]}; valid: the same width and height")
    return _pad_channels(a, b)


def gaussian_window(sigma=1.5, truncate=3.5):
    """The normalised 1D Gaussian of :func:`ssim` (what ``scipy.ndimage`` uses).

    Returns
    -------
    weights : (2 r + 1,) float64
        ``r = int(truncate * sigma + 0.5)`` (5 for the defaults: an 11-tap window).
    """
    r = int(truncate * sigma + 0.5)
    x = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    return g / g.sum()


def ssim(result, reference, data_range=1.0, sigma=1.5, truncate=3.5, k1=0.01, k2=0.03, return_map=False):
    """Structural similarity (Wang, Bovik, Sheikh, Simoncelli 2004), Gaussian window.

    Local means, variances and covariance are Gaussian-weighted (sigma 1.5,
    11x11), with population (not sample) statistics as in the paper;
    ``C1 = (k1 L)^2``, ``C2 = (k2 L)^2``. Each channel is computed separately and
    the map is the channel mean. The mean SSIM leaves out a border of the
    window radius (5 px), where the reflected padding would bias it, unless the
    image is too small to have an interior.

    Parameters
    ----------
    result, reference : (H, W[, C]) float arrays of one size
    data_range : float
        L, the dynamic range of the values (1 for [0, 1] images).
    return_map : bool

    Returns
    -------
    mssim : float
    ssim_map : (H, W) float64
        Only when ``return_map``.
    """
    from scipy import ndimage

    a, b = check_pair(result, reference)
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    g = gaussian_window(sigma, truncate)
    r = (len(g) - 1) // 2

    def blur(x):
        x = ndimage.correlate1d(x, g, axis=0, mode="reflect")
        return ndimage.correlate1d(x, g, axis=1, mode="reflect")

    c1 = (k1 * data_range) ** 2
    c2 = (k2 * data_range) ** 2
    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a * mu_a
    var_b = blur(b * b) - mu_b * mu_b
    cov = blur(a * b) - mu_a * mu_b
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu_a * mu_a + mu_b * mu_b + c1) * (var_a + var_b + c2)
    smap = (num / den).mean(axis=2)
    h, w = smap.shape
    inner = smap[r:h - r, r:w - r] if h > 2 * r and w > 2 * r else smap
    mssim = float(inner.mean())
    return (mssim, smap) if return_map else mssim

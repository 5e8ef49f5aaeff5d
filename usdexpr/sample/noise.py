"""Seeded procedural noise on square textures (FFT-filtered white noise, periodic)."""

import numpy as np


def _freqs(size):
    f = np.fft.fftfreq(size)  # cycles per texel
    return np.meshgrid(f, f)  # fx varies along columns (s), fy along rows (t)


def gaussian_noise(rng, size, sigma_texels):
    """Smooth noise with a Gaussian spectrum of ``sigma_texels`` correlation length, unit std. -> (size, size) float32."""
    fx, fy = _freqs(size)
    spec = np.exp(-2.0 * (np.pi * sigma_texels) ** 2 * (fx ** 2 + fy ** 2))
    return _shape(rng, spec)


def band_noise(rng, size, wavelength, angle, length_ratio=6.0, bandwidth=0.25):
    """Oriented band-limited noise: quasi-parallel lines.

    The lines run perpendicular to the unit direction ``(cos angle, sin angle)``
    (texture s, t), spaced about ``wavelength`` texels apart, each about
    ``length_ratio`` wavelengths long. Returns (size, size) float32, unit std.
    """
    fx, fy = _freqs(size)
    e = np.array([np.cos(angle), np.sin(angle)])
    f_par = fx * e[0] + fy * e[1]
    f_perp = -fx * e[1] + fy * e[0]
    f0 = 1.0 / wavelength
    spec = (np.exp(-0.5 * ((np.abs(f_par) - f0) / (bandwidth * f0)) ** 2)
            * np.exp(-0.5 * (f_perp / (f0 / length_ratio)) ** 2))
    return _shape(rng, spec)


def _shape(rng, spec):
    size = spec.shape[0]
    white = rng.standard_normal((size, size))
    out = np.real(np.fft.ifft2(np.fft.fft2(white) * spec))
    out -= out.mean()
    std = out.std()
    return (out / (std if std > 0 else 1.0)).astype(np.float32)

"""The texture-space fill's Gaussian, full resolution and decimated (core/texturespace.py)."""

import cv2
import numpy as np
import pytest

from usdexpr.core.texturespace import (FILL_COARSE_SIGMA, FILL_SIGMA, TextureSpace, fill_decimation, gaussian_at,
                                       texture_space)

SQUARE_TRIS = np.array([[0, 1, 2], [0, 2, 3]])


def _space(w, h, margin):
    """A front-facing square face ``margin`` texels inside a (w, h) texture."""
    uv = np.array([[margin, margin], [w - margin, margin], [w - margin, h - margin], [margin, h - margin]], float)
    return texture_space(uv, np.ones(4), np.ones(4), SQUARE_TRIS, (w, h))


def _old_fill(space, image):
    """The fill as the full-resolution normalized convolution: OpenCV's Gaussian of the seen texels at each
    unseen texel's nearest seen one, over the same Gaussian of the seen mask."""
    w, h = space.size
    c = image.shape[2]
    out = image.reshape(h * w, c).copy()
    unseen = np.flatnonzero(space.nearest != np.arange(h * w))
    seen = space.seen.astype(np.float32)
    sigma = FILL_SIGMA * max(w, h)
    num = cv2.GaussianBlur(image * seen[..., None], (0, 0), sigma).reshape(h * w, c)
    den = cv2.GaussianBlur(seen, (0, 0), sigma).reshape(h * w, 1)
    src = space.nearest[unseen]
    out[unseen] = num[src] / np.maximum(den[src], 1e-6)
    return out.reshape(image.shape)


def _image(w, h, seed):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w] / max(w, h)
    smooth = np.stack([0.5 + 0.3 * np.sin(9 * xx), 0.4 + 0.3 * np.cos(7 * yy), 0.3 + 0.5 * xx * yy], -1)
    return np.clip(smooth + 0.1 * rng.random((h, w, 3)), 0, 1).astype(np.float32)


def test_fill_decimation_keeps_the_gaussian_four_cells_wide():
    assert FILL_COARSE_SIGMA == 4.0
    assert [fill_decimation(s) for s in (0.8, 3.99, 4.0, 8.0, 15.9, 16.0, 32.0)] == [1, 1, 1, 2, 3, 4, 8]


def test_gaussian_at_factor_one_is_opencvs_blur_and_decimated_is_within_its_bound():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:800, 0:600]
    face = (((xx - 300) / 230.0) ** 2 + ((yy - 420) / 330.0) ** 2 < 1)[..., None]
    img = (_image(600, 800, 1) * face).astype(np.float32)             # smooth skin, a sharp outline
    noise = rng.random((800, 600, 3), dtype=np.float32)                 # the worst case: white noise
    rows, cols = rng.integers(0, 800, 1000), rng.integers(0, 600, 1000)
    rows[:4], cols[:4] = [0, 799, 0, 799], [0, 599, 599, 0]               # the corners, through the border
    full = cv2.GaussianBlur(img, (0, 0), 16.0)[rows, cols]
    full_noise = cv2.GaussianBlur(noise, (0, 0), 16.0)[rows, cols]
    assert np.array_equal(gaussian_at(img, rows, cols, 16.0, 1), full)
    for factor, bound in ((2, 1e-3), (4, 3e-3)):
        got = gaussian_at(img, rows, cols, 16.0, factor)
        assert got.shape == (1000, 3) and got.dtype == np.float32
        assert np.abs(got - full).max() < bound
        assert np.abs(gaussian_at(noise, rows, cols, 16.0, factor) - full_noise).max() < 1e-2
    # read 2 texels off (half a cell at factor 4), the outline's gradient shows
    assert np.abs(gaussian_at(img, np.minimum(rows + 2, 799), cols, 16.0, 4) - full).max() > 1e-2
    # one channel, and a size the factor does not divide
    one = img[:797, :601, 0]
    r1, c1 = np.minimum(rows, 796), np.minimum(cols, 600)
    got1 = gaussian_at(one, r1, c1, 16.0, 4)
    assert got1.shape == (1000, 1) and np.abs(got1[:, 0] - cv2.GaussianBlur(one, (0, 0), 16.0)[r1, c1]).max() < 3e-3


def test_small_textures_fill_exactly_as_the_full_resolution_gaussian():
    space = _space(150, 200, 30)                    # sigma 4 texels: no decimation
    assert space._fill[-1] == 1
    img = _image(150, 200, 2)
    assert np.array_equal(space.apply(img), _old_fill(space, img))


@pytest.mark.parametrize("size", [(600, 800), (300, 400)])
def test_decimated_fill_changes_only_unseen_texels_and_by_under_a_code_value(size):
    w, h = size
    space = _space(w, h, w // 6)
    assert space._fill[-1] == fill_decimation(FILL_SIGMA * h) > 1
    img = _image(w, h, 3)
    got, ref = space.apply(img), _old_fill(space, img)
    diff = np.abs(got - ref).max(axis=2)
    assert not diff[~space.filled].any()            # seen texels and holes inside the face: bit for bit
    assert diff.max() < 4e-3 and diff[space.filled].mean() < 1e-3
    # the same image twice, and on a copy of the space, gives the same bytes
    twin = TextureSpace(space.size, space.triangles, space.texel_triangle, space.texel_bary, space.texels,
                        space.nearest, space.hidden)
    assert np.array_equal(space.apply(img), got) and np.array_equal(twin.apply(img), got)
    # one channel follows the same fill
    one = space.apply(img[..., :1])
    assert np.abs(one[..., 0] - got[..., 0]).max() < 1e-6

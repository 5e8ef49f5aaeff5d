"""Piecewise-affine warps: exact identity, inverse round trip, raster coverage, folds."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter
from scipy.spatial import Delaunay

from usdexpr.core.warp import (Warp, barycentric_coordinates, folded_triangles, raster_triangles,
                               sample_bilinear, sample_cubic, source_positions, warp_image)


def _grid_geometry(w, h, rng, jitter=0.0):
    xs = np.linspace(0, w, 6)
    ys = np.linspace(0, h, 7)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    inner = (pts[:, 0] > 0) & (pts[:, 0] < w) & (pts[:, 1] > 0) & (pts[:, 1] < h)
    pts[inner] += rng.normal(0, jitter, (inner.sum(), 2))
    return pts


def _smooth_image(w, h, rng):
    img = rng.random((h, w, 3)).astype(np.float32)
    img = gaussian_filter(img, sigma=(4, 4, 0))
    return ((img - img.min()) / (img.max() - img.min())).astype(np.float32)


def _psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((a - b) ** 2))


def test_identity_warp_is_exact():
    rng = np.random.default_rng(1)
    w, h = 50, 40
    pts = _grid_geometry(w, h, rng, jitter=2.0)
    tris = Delaunay(pts).simplices
    img = rng.random((h, w, 3)).astype(np.float32)
    out, covered = warp_image(img, pts, pts, tris)
    assert covered.all()
    # bilinear sampling at the pixel centres themselves: exact up to float32 rounding
    np.testing.assert_allclose(out, img, atol=1e-6)


def test_warp_and_inverse_return_the_input():
    rng = np.random.default_rng(2)
    w, h = 120, 140
    a = _grid_geometry(w, h, rng, jitter=0.0)
    b = _grid_geometry(w, h, np.random.default_rng(3), jitter=4.0)
    tris = Delaunay(a).simplices
    assert len(folded_triangles(b, tris, a)) == 0
    img = _smooth_image(w, h, rng)
    fwd, cov1 = warp_image(img, a, b, tris)
    back, cov2 = warp_image(fwd, b, a, tris)
    assert cov1.all() and cov2.all()
    inner = np.zeros((h, w), bool)
    inner[8:-8, 8:-8] = True
    p = _psnr(back[inner], img[inner])
    # two bilinear resamplings of a sigma-4 smooth image: well above 40 dB
    assert p > 40.0, p
    # and a clearly different geometry really moved the pixels
    assert _psnr(fwd[inner], img[inner]) < p - 10


def test_raster_matches_brute_force_point_in_triangle():
    rng = np.random.default_rng(4)
    w, h = 37, 29
    pts = rng.uniform([-3, -3], [w + 3, h + 3], (14, 2))
    tris = Delaunay(pts).simplices
    tri, bary = raster_triangles(pts, tris, (w, h))
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    q = np.stack([xx.ravel(), yy.ravel()], 1)
    inside_any = Delaunay(pts).find_simplex(q) >= 0
    covered = tri.ravel() >= 0
    # every centre strictly inside the hull is covered; nothing outside is
    assert np.array_equal(covered, inside_any)
    # barycentrics reproduce the pixel centre in the assigned triangle, all >= 0
    t = tri.ravel()[covered]
    rec = np.einsum("pk,pkd->pd", bary.reshape(-1, 3)[covered].astype(np.float64), pts[tris[t]])
    np.testing.assert_allclose(rec, q[covered], atol=1e-4)
    assert bary.reshape(-1, 3)[covered].min() >= -1e-6
    assert (bary.reshape(-1, 3)[~covered] == 0).all()


def test_no_cracks_on_shared_edges_through_pixel_centres():
    # edges passing exactly through pixel centres: every centre must be covered
    pts = np.array([[0.5, 0.5], [10.5, 0.5], [0.5, 10.5], [10.5, 10.5], [5.5, 5.5]])
    tris = np.array([[0, 1, 4], [1, 3, 4], [3, 2, 4], [2, 0, 4]])
    tri, _ = raster_triangles(pts, tris, (12, 12))
    assert (tri[0:11, 0:11] >= 0).all()
    assert (tri[11, :] < 0).all() and (tri[:, 11] < 0).all()


def test_barycentric_round_trip():
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 100, (30, 2))
    tris = Delaunay(pts).simplices
    tid = rng.integers(0, len(tris), 500)
    bary = rng.dirichlet(np.ones(3), 500)
    xy = source_positions(tid, bary, pts, tris)
    back = barycentric_coordinates(xy, pts, tris, tid)
    np.testing.assert_allclose(back, bary, atol=1e-8)


def test_warp_class_matches_function_and_is_deterministic():
    rng = np.random.default_rng(6)
    w, h = 64, 48
    a = _grid_geometry(w, h, rng, 0.0)
    b = _grid_geometry(w, h, rng, 3.0)
    tris = Delaunay(a).simplices
    img = rng.random((h, w, 3)).astype(np.float32)
    warp = Warp(b, tris, (w, h))
    o1, c1 = warp.apply(img, a)
    o2, c2 = warp_image(img, a, b, tris)
    assert o1.tobytes() == o2.tobytes() and np.array_equal(c1, c2)
    o3, _ = warp.apply(img, a)
    assert o1.tobytes() == o3.tobytes()


def test_out_size_and_uncovered_pixels_are_zero():
    pts = np.array([[2.0, 2.0], [20.0, 2.0], [2.0, 15.0]])
    tris = np.array([[0, 1, 2]])
    img = np.ones((30, 30, 3), np.float32)
    out, cov = warp_image(img, pts, pts, tris, out_size=(25, 18))
    assert out.shape == (18, 25, 3) and cov.shape == (18, 25)
    assert (out[~cov] == 0).all() and (out[cov] == 1).all()
    assert 0 < cov.sum() < 25 * 18


def test_sample_bilinear_interpolates_linearly():
    h, w = 10, 12
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    img = np.stack([2 * xx + 3 * yy, xx, yy], -1).astype(np.float32)
    q = np.array([[3.25, 4.75], [0.5, 0.5], [11.5, 9.5], [6.0, 2.1]])
    got = sample_bilinear(img, q)
    np.testing.assert_allclose(got[:, 0], 2 * q[:, 0] + 3 * q[:, 1], atol=1e-5)


def test_sample_cubic_is_exact_on_centres_and_quadratics_and_sharper_than_bilinear():
    h, w = 20, 24
    yy, xx = np.mgrid[0:h, 0:w] + 0.5                              # pixel centres
    quad = (0.02 * xx ** 2 - 0.03 * xx * yy + 0.5 * yy + 1.0).astype(np.float32)[..., None]
    rng = np.random.default_rng(5)
    xy = np.stack([rng.uniform(2.5, w - 2.5, 500), rng.uniform(2.5, h - 2.5, 500)], 1)
    want = 0.02 * xy[:, 0] ** 2 - 0.03 * xy[:, 0] * xy[:, 1] + 0.5 * xy[:, 1] + 1.0
    np.testing.assert_allclose(sample_cubic(quad, xy)[:, 0], want, atol=1e-4)     # Keys reproduces quadratics
    assert np.abs(sample_bilinear(quad, xy)[:, 0] - want).max() > 1e-3          # bilinear does not
    img = rng.random((h, w, 3)).astype(np.float32)
    centres = np.stack([xx.ravel(), yy.ravel()], 1)
    np.testing.assert_allclose(sample_cubic(img, centres), img.reshape(-1, 3), atol=1e-6)
    # outside the image the edge pixels repeat, as for bilinear
    np.testing.assert_allclose(sample_cubic(img, [[-3.0, 0.5], [w + 4.0, h - 0.5]]), img[[0, h - 1], [0, w - 1]],
                               atol=1e-6)
    # aligning with a cubic and warping back keeps more of an image's detail than two bilinear passes
    img = gaussian_filter(img, (1.0, 1.0, 0))
    tris = Delaunay(_grid_geometry(w, h, rng)).simplices
    src = _grid_geometry(w, h, np.random.default_rng(1), jitter=0.8)
    dst = _grid_geometry(w, h, np.random.default_rng(2), jitter=0.8)
    err = {}
    for cubic in (False, True):
        there, _ = Warp(dst, tris, (w, h)).apply(img, src, cubic=cubic)
        back, cov = Warp(src, tris, (w, h)).apply(there, dst)
        inner = cov & (xx > 3) & (xx < w - 3) & (yy > 3) & (yy < h - 3)
        err[cubic] = float(np.mean((back - img)[inner] ** 2))
    assert err[True] < 0.8 * err[False]


def test_sample_cubic_blocks_and_remap_footprint(monkeypatch):
    """Many positions are sampled in blocks, byte for byte as in one pass; the remap footprint holds
    every pixel synthesis' sampler reads, and the remap agrees with ours."""
    from usdexpr.core import warp

    rng = np.random.default_rng(6)
    h, w = 40, 30
    img = rng.random((h, w, 3)).astype(np.float32)
    xy = np.stack([rng.uniform(-3, w + 3, 5000), rng.uniform(-3, h + 3, 5000)], 1)
    monkeypatch.setattr(warp, "_BLOCK", 700)                        # 8 blocks
    many = sample_cubic(img, xy)
    monkeypatch.setattr(warp, "_BLOCK", len(xy))                    # one pass
    np.testing.assert_array_equal(many, sample_cubic(img, xy))
    few = xy[:40]
    for cubic in (True, False):
        fp = warp.remap_footprint(few, w, h, cubic)
        assert np.all(np.diff(fp) > 0)
        masked = np.zeros_like(img).reshape(-1, 3)
        masked[fp] = img.reshape(-1, 3)[fp]
        np.testing.assert_array_equal(warp.sample_remap(masked.reshape(h, w, 3), few, cubic),
                                      warp.sample_remap(img, few, cubic))
    # a position OpenCV rounds onto the next pixel (1/32 px) still finds its taps
    edge = np.array([[10.5 - 1e-3, 20.5 - 1e-3]])
    fp = warp.remap_footprint(edge, w, h)
    masked = np.zeros_like(img).reshape(-1, 3)
    masked[fp] = img.reshape(-1, 3)[fp]
    np.testing.assert_array_equal(warp.sample_remap(masked.reshape(h, w, 3), edge), warp.sample_remap(img, edge))
    # exact at pixel centres; bilinear as ours to float rounding; bicubic a = -0.75 close to Keys on smooth content
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    centres = np.stack([xx.ravel(), yy.ravel()], 1)
    np.testing.assert_array_equal(warp.sample_remap(img, centres), img.reshape(-1, 3))
    np.testing.assert_allclose(warp.sample_remap(img, xy, cubic=False), sample_bilinear(img, xy), atol=1e-5)
    smooth = gaussian_filter(img, (2.0, 2.0, 0))
    assert np.abs(warp.sample_remap(smooth, xy) - sample_cubic(smooth, xy)).mean() < 2e-3


def test_folded_triangles():
    ref = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    tris = np.array([[0, 1, 2], [1, 3, 2]])
    assert folded_triangles(ref, tris, ref).size == 0
    bad = ref.copy()
    bad[3] = [-0.5, -0.5]      # pushes vertex 3 through edge 1-2: triangle 1 flips
    assert folded_triangles(bad, tris, ref).tolist() == [1]
    flat = ref.copy()
    flat[2] = [0.5, 0.0]       # collapses triangle 0 onto a line: counts as folded
    assert 0 in folded_triangles(flat, tris, ref).tolist()


@pytest.mark.parametrize("channels", [1, 4])
def test_warp_keeps_channel_count(channels):
    pts = np.array([[0.0, 0.0], [16.0, 0.0], [0.0, 16.0], [16.0, 16.0]])
    tris = np.array([[0, 1, 2], [1, 3, 2]])
    img = np.random.default_rng(7).random((16, 16, channels)).astype(np.float32)
    out, _ = warp_image(img, pts, pts, tris)
    assert out.shape == (16, 16, channels)


def test_whole_image_remap_matches_per_pixel_sampling_bit_for_bit():
    """Warp.maps holds sample_remap's float32 positions exactly; Warp.remap gives its pixels whatever the
    thread split; pixels() and positions_at() agree with the per-pixel lists."""
    from usdexpr.core.warp import sample_remap

    rng = np.random.default_rng(8)
    w, h = 70, 53
    a = _grid_geometry(w, h, rng, 0.0)
    b = _grid_geometry(w, h, np.random.default_rng(9), 3.0)
    b[0] += (6.0, 4.0)                                   # a corner pulled in: some centres stay uncovered
    tris = Delaunay(a).simplices
    img = rng.random((h, w, 3)).astype(np.float32)
    warp = Warp(b, tris, (w, h))
    assert 0 < warp.covered.sum() < w * h
    pos = warp.positions(a)
    mx, my = warp.maps(a)
    np.testing.assert_array_equal(mx.reshape(-1)[warp.flat], (pos[:, 0] - 0.5).astype(np.float32))
    np.testing.assert_array_equal(my.reshape(-1)[warp.flat], (pos[:, 1] - 0.5).astype(np.float32))
    top, bottom = warp.maps(a, rows=(10, 30))
    np.testing.assert_array_equal(top, mx[10:30])
    for cubic in (True, False):
        want = sample_remap(img, pos, cubic)
        for threads in (1, 2, 5):
            got = warp.remap(img, a, cubic=cubic, threads=threads)
            assert got.shape == (h, w, 3)
            np.testing.assert_array_equal(got.reshape(-1, 3)[warp.flat], want)
    assert warp.remap(img[:, :, 0], a).shape == (h, w)
    flag = np.arange(len(tris)) % 3 == 0
    np.testing.assert_array_equal(warp.pixels(flag), warp.flat[flag[warp.tri]])
    assert warp.pixels(np.zeros(len(tris), bool)).size == 0
    some = warp.flat[::7]
    np.testing.assert_array_equal(warp.positions_at(a, some), pos[::7])
    x0, y0, x1, y1 = warp.bounds()
    rows, cols = np.nonzero(warp.covered)
    assert (x0, y0, x1, y1) == (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)


def test_remap_start_matches_remap():
    """The remap started on worker threads (the image given or a callable) gives Warp.remap's pixels."""
    rng = np.random.default_rng(10)
    w, h = 61, 47
    a = _grid_geometry(w, h, rng, 0.0)
    b = _grid_geometry(w, h, np.random.default_rng(11), 2.5)
    tris = Delaunay(a).simplices
    img = rng.random((h, w, 3)).astype(np.float32)
    warp = Warp(b, tris, (w, h))
    for cubic in (True, False):
        want = warp.remap(img, a, cubic=cubic)
        for threads in (1, 2, 3):
            np.testing.assert_array_equal(warp.remap_start(img, a, cubic=cubic, threads=threads)(), want)
            np.testing.assert_array_equal(warp.remap_start(lambda: img, a, cubic=cubic, threads=threads)(), want)
    assert warp.remap_start(img[:, :, 0], a)().shape == (h, w)


def test_raster_ids_fill_matches_writing_every_run_in_order():
    """raster_ids' one-pass fill gives what writing each (triangle, row) run in ascending id order gives,
    overlaps (repeated and folded triangles, centres on shared edges) included."""
    from usdexpr.core.warp import raster_ids

    rng = np.random.default_rng(13)
    for trial in range(60):
        w, h = (int(v) for v in rng.integers(4, 40, 2))
        pts = rng.random((12, 2)) * (w * 1.3, h * 1.3) - (w * 0.15, h * 0.15)
        if trial % 3 == 0:
            pts = np.round(pts * 2) / 2                      # vertices on half pixels: centres on edges
        tris = Delaunay(pts).simplices
        if trial % 2:
            pts = pts + rng.normal(0, 3.0, pts.shape)        # folds
        tris = np.concatenate([tris, tris[rng.permutation(len(tris))[:2]]])
        ids, _ = raster_ids(pts, tris, w, h)
        want = np.full(h * w, -1, dtype=np.int32)
        yy, xx = np.divmod(np.arange(h * w), w)
        cx, cy = xx + 0.5, yy + 0.5
        for t, (i, j, k) in enumerate(tris):
            inside = np.zeros(h * w, dtype=bool)
            for r in range(h):                               # the run of row r: the edge crossings, as raster_ids
                xs = []
                for u, v in ((i, j), (j, k), (k, i)):
                    lo, hi = (u, v) if u < v else (v, u)
                    (x0, y0), (x1, y1) = pts[lo], pts[hi]
                    yc = r + 0.5
                    if y1 != y0 and min(y0, y1) <= yc <= max(y0, y1):
                        x = x0 + (yc - y0) * ((x1 - x0) / (y1 - y0))
                        xs.append(min(max(x, min(x0, x1)), max(x0, x1)))
                e1, e2 = pts[j] - pts[i], pts[k] - pts[i]
                if xs and abs(e1[0] * e2[1] - e1[1] * e2[0]) > 1e-9:
                    inside[r * w:(r + 1) * w] = (cx[:w] >= min(xs)) & (cx[:w] <= max(xs))
            want[inside] = t
        np.testing.assert_array_equal(ids, want)


@pytest.mark.parametrize("kind", ["sparse", "dense", "blob", "ring"])
def test_nearest_features_match_scipy_index_for_index(kind):
    """squared_distances + nearest_features give scipy's exact feature transform, ties included."""
    from scipy import ndimage

    from usdexpr.core.distance import nearest_features, squared_distances

    rng = np.random.default_rng({"sparse": 1, "dense": 2, "blob": 3, "ring": 4}[kind])
    h, w = 83, 67
    yy, xx = np.mgrid[0:h, 0:w]
    if kind == "sparse":
        feat = rng.random((h, w)) < 0.004
    elif kind == "dense":
        feat = rng.random((h, w)) < 0.4                  # many equidistant features: ties everywhere
    elif kind == "blob":
        feat = ((yy - 40.0) / 25) ** 2 + ((xx - 30.0) / 18) ** 2 < 1
    else:                                                # an annulus: nearest features on both sides
        r = np.hypot(yy - 41.0, xx - 33.0)
        feat = (r > 12) & (r < 15)
    feat[0, 0] = True                                    # a feature in the corner, alone
    sq = squared_distances(feat)
    _, (ri, ci) = ndimage.distance_transform_edt(~feat, return_indices=True)
    np.testing.assert_array_equal(sq, (ri - yy) ** 2 + (ci - xx) ** 2)
    rows, cols = yy.ravel(), xx.ravel()
    nr, nc = nearest_features(feat, rows, cols, sq.ravel())
    np.testing.assert_array_equal(nr, ri.ravel())
    np.testing.assert_array_equal(nc, ci.ravel())
    with pytest.raises(ValueError):                      # a squared distance with no feature at it
        free = np.flatnonzero(~feat.ravel() & (sq.ravel() > 2))[:1]
        nearest_features(feat, rows[free], cols[free], sq.ravel()[free] - 1)
    assert (squared_distances(np.zeros((4, 5), bool)) == -1).all()

"""Synthesis (sec. 6-8) on a tiny hand-made subject: exact properties of weights, composite, blend, warp."""

import numpy as np
import pytest

from _synthetic_subject import GRID, SIZE, tiny_subject
from usdexpr.core.qp import kkt_residuals
from usdexpr.core.similarity import IDENTITY, apply_similarity, similarity
from usdexpr.core.synthesis import Synthesizer
from usdexpr.core.warp import Warp, sample_remap, warp_image
from usdexpr.errors import InputError


@pytest.fixture(scope="module")
def teeth_subject():
    return tiny_subject(teeth=True)


def _warp_as_synthesis(image, src, dst, triangles, cubic):
    """``warp_image`` with synthesis' sampler (OpenCV's remap): ``(out, covered)``."""
    h, w = image.shape[:2]
    warp = Warp(dst, triangles, (w, h))
    out = np.zeros((h * w, image.shape[2]), np.float32)
    out[warp.flat] = sample_remap(image, warp.positions(src), cubic)
    return out.reshape(h, w, -1), warp.covered


def _dense_reference(subject, W, points, cubic=False):
    """Straightforward eq. 6-7: every example composited at every pixel for every region, then the warp."""
    tex = np.stack([e.texture for e in subject.examples])                    # (m, H, W, 3)
    per_region = np.einsum("rm,mhwc->rhwc", W, tex)                          # (R, H, W, 3)
    a = np.where(subject.blend_a > 0, subject.blend_a, subject.mask).astype(int)
    b = np.where(subject.blend_b > 0, subject.blend_b, a).astype(int)
    r = subject.blend_weight[..., None]
    hh, ww = np.mgrid[0:SIZE, 0:SIZE]
    ia = per_region[np.maximum(a - 1, 0), hh, ww]
    ib = per_region[np.maximum(b - 1, 0), hh, ww]
    std = np.where((a > 0)[..., None], r * ia + (1 - r) * ib, 0)
    lay = subject.layout
    neutral_std = subject.example(subject.neutral).texture
    _, std_cov = warp_image(neutral_std, lay.with_margin(subject.standard), lay.with_margin(subject.standard),
                            lay.triangles)
    outside = np.where(std_cov[..., None], neutral_std, subject.neutral_image)
    std = np.where((a > 0)[..., None], std, outside)
    out, cov = _warp_as_synthesis(std.astype(np.float32), lay.with_margin(subject.standard),
                                  lay.with_margin(points), lay.triangles, cubic)
    return np.where(cov[..., None], out, subject.neutral_image), cov


@pytest.mark.parametrize("teeth_from", ["teeth", "all"])
def test_weights_are_convex_and_kkt(teeth_subject, teeth_from):
    syn = Synthesizer(teeth_subject, teeth_from=teeth_from)
    rng = np.random.default_rng(0)
    for _ in range(10):
        pts = GRID + rng.normal(0, 2.0, GRID.shape)
        res = syn.synthesize(pts)
        norm, _ = syn.normalise(pts)
        for k, reg in enumerate(teeth_subject.layout.regions):
            w = res.weights[reg.name]
            assert (w >= 0).all() and abs(w.sum() - 1) < 1e-12
            role = syn.teeth_examples if reg.teeth else syn.face_idx
            other = np.setdiff1d(np.arange(syn.m), role)
            assert (w[other] == 0).all()              # teeth region from its own example set (sec. 8)
            if reg.teeth and teeth_from == "teeth":
                assert len(other) == len(syn.face_idx)
            # eq. 2 on the region's points aligned onto the standard's by their own similarity
            solver, j = ((syn.teeth_solver, syn.teeth_regions.index(k)) if reg.teeth
                         else (syn.face_solver, syn.face_regions.index(k)))
            G = solver.region_geometry(norm, j)
            np.testing.assert_allclose(similarity(G.reshape(-1, 2), syn.standard[reg.points]), IDENTITY,
                                       atol=1e-9)
            Gi = np.stack([solver.region_geometry(e, j) for e in syn.normalised_examples[role]])
            r = kkt_residuals(G, Gi, w[role], locality=syn.locality)
            assert max(r.values()) <= 1e-8


@pytest.mark.parametrize("interpolation", ["cubic", "linear"])
def test_example_geometry_gives_its_weights_and_image(interpolation):
    s = tiny_subject(teeth=False)
    syn = Synthesizer(s, interpolation=interpolation)
    for i, e in enumerate(s.examples):
        res = syn.synthesize(e.points, keep_standard=True)
        for w in res.weights.values():
            np.testing.assert_allclose(w, np.eye(3)[i], atol=1e-9)
        face = s.mask > 0
        np.testing.assert_array_equal(res.standard_image[face], e.texture[face])
        expect, cov = _warp_as_synthesis(np.where(face[..., None], e.texture, res.standard_image),
                                         s.layout.with_margin(s.standard), s.layout.with_margin(e.points),
                                         s.layout.triangles, interpolation == "cubic")
        np.testing.assert_allclose(res.image[cov], expect[cov], atol=1e-6)


@pytest.mark.parametrize("teeth_from,interpolation", [("teeth", "cubic"), ("all", "cubic"), ("all", "linear")])
def test_matches_dense_reference(teeth_subject, teeth_from, interpolation):
    # the dense reference pastes onto the neutral photo as it lies (the surround is tested on its own)
    syn = Synthesizer(teeth_subject, teeth_from=teeth_from, interpolation=interpolation, surround=0.0)
    rng = np.random.default_rng(1)
    pts = GRID + rng.normal(0, 1.5, GRID.shape)
    res = syn.synthesize(pts)
    W = np.stack([res.weights[r.name] for r in teeth_subject.layout.regions])
    W = np.where(W >= 1e-4, W, 0)
    W /= W.sum(axis=1, keepdims=True)
    ref, cov = _dense_reference(teeth_subject, W, pts, cubic=interpolation == "cubic")
    assert np.array_equal(cov, res.covered)
    np.testing.assert_allclose(res.image, ref, atol=2e-6)


@pytest.mark.parametrize("method", ["usdexpr", "warp_only"])
def test_the_neutral_photo_beyond_the_warp_follows_the_face(method):
    """Beyond the margin the neutral photo moves with the face, fading to where it lies.

    A target that is the neutral translated by ``v``: next to the warped face
    the output is the neutral photo displaced by ``v`` (the warp continues
    without a step), farther than ``surround`` face widths it is the neutral
    photo exactly, and ``surround=0`` leaves every pixel beyond the warp as it lies.
    """
    from scipy import ndimage

    s = tiny_subject(teeth=False)
    v = np.array([2.0, -1.5])
    pts = np.asarray(s.example(s.neutral).points) + v
    res = Synthesizer(s, surround=0.2).synthesize(pts, method=method)
    flat = Synthesizer(s, surround=0.0).synthesize(pts, method=method)
    photo = s.neutral_image
    out = ~res.covered
    np.testing.assert_array_equal(flat.image[out], photo[out])
    np.testing.assert_array_equal(flat.image[res.covered], res.image[res.covered])
    dist = ndimage.distance_transform_edt(out)
    width = np.ptp(pts[s.layout.outline, 0])
    far = out & (dist >= 0.2 * width)
    assert far.any()
    np.testing.assert_array_equal(res.image[far], photo[far])
    # one pixel out: the fade is 1 - 3u^2 + 2u^3 ~ 1, the photo shifted by v (bicubic, inside the frame)
    rows, cols = np.nonzero(out & (dist <= 1.0))
    h, w = photo.shape[:2]
    xy = np.stack([cols + 0.5, rows + 0.5], axis=1) - v
    inside = (xy[:, 0] > 3) & (xy[:, 0] < w - 3) & (xy[:, 1] > 3) & (xy[:, 1] < h - 3)
    u = dist[rows, cols][inside] / (0.2 * width)
    shift = v * (1 - 3 * u * u + 2 * u ** 3)[:, None]
    want = sample_remap(photo, np.stack([cols + 0.5, rows + 0.5], axis=1)[inside] - shift, True)
    np.testing.assert_allclose(res.image[rows[inside], cols[inside]], want, atol=1e-5)
    assert np.abs(flat.image[rows[inside], cols[inside]] - want).max() > 1e-3   # without it, a step


def test_similarity_of_the_input_does_not_change_weights(teeth_subject):
    syn = Synthesizer(teeth_subject)
    rng = np.random.default_rng(2)
    pts = GRID + rng.normal(0, 2.0, GRID.shape)
    moved = apply_similarity((0.95 * np.cos(0.1), 0.95 * np.sin(0.1), 3.0, -2.0), pts)
    a = syn.synthesize(pts).weights
    b = syn.synthesize(moved).weights
    for k in a:
        np.testing.assert_allclose(a[k], b[k], atol=1e-9)


def _row_profile(subject, w_left, w_right):
    syn = Synthesizer(subject)
    W = np.zeros((2, 3))
    W[0], W[1] = w_left, w_right
    comp, _ = syn.composite(W)
    std = syn.standard_image(comp).reshape(SIZE, SIZE, 3)
    return std[30, 16:45], syn


def test_blend_is_continuous_across_blended_boundaries_and_sharp_across_natural_ones():
    blended, _ = _row_profile(tiny_subject(blend_width=5.0), [0, 1, 0], [0, 0, 1])
    natural, _ = _row_profile(tiny_subject(natural=True), [0, 1, 0], [0, 0, 1])
    s = tiny_subject()
    gap = np.abs(s.examples[1].texture[30, 29:31] - s.examples[2].texture[30, 29:31]).max()
    assert gap > 0.2
    step_blended = np.abs(np.diff(blended, axis=0)).max()
    step_natural = np.abs(np.diff(natural, axis=0)).max()
    # a 10 px linear fade splits the jump into ~10 steps (plus the textures' own variation)
    assert step_blended < 0.3 * gap
    assert step_natural > 0.9 * gap
    # exactly eq. 7 in the fade zone
    s5 = tiny_subject(blend_width=5.0)
    r = s5.blend_weight[30, 16:45, None]
    by_region = {1: s5.examples[1].texture[30, 16:45], 2: s5.examples[2].texture[30, 16:45]}
    a, b = s5.blend_a[30, 16:45], s5.blend_b[30, 16:45]
    ia = np.where((a == 1)[:, None], by_region[1], by_region[2])
    ib = np.where((b == 1)[:, None], by_region[1], by_region[2])
    assert (a != b).sum() >= 8
    expect = r * ia + (1 - r) * ib
    np.testing.assert_allclose(blended, expect, atol=1e-6)


def test_negligible_weights_are_skipped_exactly():
    s = tiny_subject(natural=True)
    syn = Synthesizer(s)
    W = np.array([[1 - 5e-5, 5e-5, 0.0], [0.5, 0.5, 0.0]])
    comp, _ = syn.composite(W)
    std = syn.standard_image(comp).reshape(SIZE, SIZE, 3)
    left = s.mask == 1
    np.testing.assert_array_equal(std[left], s.examples[0].texture[left])


@pytest.mark.parametrize("interpolation", ["cubic", "linear"])
def test_baselines(teeth_subject, interpolation):
    syn = Synthesizer(teeth_subject, interpolation=interpolation, surround=0.0)
    rng = np.random.default_rng(3)
    pts = GRID + rng.normal(0, 2.0, GRID.shape)
    g = syn.synthesize(pts, method="global")
    first = next(iter(g.weights.values()))
    assert all(np.array_equal(first, w) for w in g.weights.values())
    assert first[syn.teeth_idx].sum() == 0
    wo = syn.synthesize(pts, method="warp_only")
    n = teeth_subject.example("neutral")
    lay = teeth_subject.layout
    expect, cov = _warp_as_synthesis(teeth_subject.neutral_image, lay.with_margin(n.points), lay.with_margin(pts),
                                     lay.triangles, interpolation == "cubic")
    np.testing.assert_allclose(wo.image[cov], expect[cov], atol=1e-6)
    assert (wo.image[~cov] == teeth_subject.neutral_image[~cov]).all()
    with pytest.raises(InputError):
        syn.synthesize(pts, method="nope")


def test_labels_and_bad_points(teeth_subject):
    syn = Synthesizer(teeth_subject)
    res = syn.synthesize(GRID, labels=True)
    np.testing.assert_array_equal(res.labels, teeth_subject.mask)
    np.testing.assert_array_equal(syn.labels(GRID), teeth_subject.mask)
    with pytest.raises(InputError):
        syn.synthesize(GRID[:5])
    bad = GRID.copy()
    bad[2] = np.nan
    with pytest.raises(InputError):
        syn.synthesize(bad)


def test_a_failed_frame_and_the_reused_standard_image_leave_the_next_frames_whole(teeth_subject):
    """Input whose stable points coincide raises the alignment's GeometryError, and the next frame (same
    thread, same standard image buffer) is the frame of a fresh synthesizer, its kept standard image its
    own copy, not the buffer the frame after it writes into."""
    from usdexpr.errors import GeometryError

    syn = Synthesizer(teeth_subject)
    bad = GRID.copy()
    bad[np.asarray(teeth_subject.layout.stable)] = GRID[0]
    for method in ("usdexpr", "global"):
        with pytest.raises(GeometryError, match="cannot align the input"):
            syn.synthesize(bad, method=method)
    pts = GRID + np.random.default_rng(5).normal(0, 1.5, GRID.shape)
    first = syn.synthesize(pts, keep_standard=True)
    syn.synthesize(GRID + 3.0)
    fresh = Synthesizer(teeth_subject).synthesize(pts, keep_standard=True)
    assert first.image.tobytes() == fresh.image.tobytes()
    assert first.standard_image.tobytes() == fresh.standard_image.tobytes()


def test_deterministic(teeth_subject):
    syn = Synthesizer(teeth_subject)
    pts = GRID + np.random.default_rng(4).normal(0, 2.0, GRID.shape)
    assert syn.synthesize(pts).image.tobytes() == Synthesizer(teeth_subject).synthesize(pts).image.tobytes()


def test_frames_from_several_threads_at_once_are_the_frames_one_at_a_time(teeth_subject):
    """The composite, the surround and the remap's bands run on shared worker threads: synthesizers
    called from several threads at once give every frame byte for byte as one call at a time does."""
    from concurrent.futures import ThreadPoolExecutor

    syns = [Synthesizer(teeth_subject), Synthesizer(teeth_subject, interpolation="linear")]
    rng = np.random.default_rng(12)
    jobs = [(k % 2, GRID + rng.normal(0, 2.0, GRID.shape), ("usdexpr", "global", "warp_only")[k % 3])
            for k in range(12)]
    want = [syns[i].synthesize(p, method=m).image.tobytes() for i, p, m in jobs]
    with ThreadPoolExecutor(max_workers=4) as pool:
        got = list(pool.map(lambda job: syns[job[0]].synthesize(job[1], method=job[2]).image.tobytes(), jobs))
    assert got == want


def test_one_thread_synthesizer_gives_the_same_frames_on_the_calling_thread(teeth_subject, monkeypatch):
    """threads=1: every frame byte for byte as with worker threads, and no job reaches a worker pool
    (from several threads at once too, as map's frame threads call it); other values are refused."""
    from concurrent.futures import ThreadPoolExecutor

    from usdexpr.core import synthesis, warp

    rng = np.random.default_rng(13)
    jobs = [(GRID + rng.normal(0, 2.0, GRID.shape), ("usdexpr", "global", "warp_only")[k % 3]) for k in range(6)]
    want = [Synthesizer(teeth_subject).synthesize(p, method=m).image.tobytes() for p, m in jobs]

    def no_pool(*args):
        raise AssertionError("a worker pool was asked for")

    monkeypatch.setattr(synthesis, "_worker", no_pool)
    monkeypatch.setattr(warp, "_pool", no_pool)
    one = Synthesizer(teeth_subject, threads=1)
    assert [one.synthesize(p, method=m).image.tobytes() for p, m in jobs] == want
    with ThreadPoolExecutor(max_workers=3) as pool:
        assert list(pool.map(lambda job: one.synthesize(job[0], method=job[1]).image.tobytes(), jobs)) == want
    with pytest.raises(InputError, match="threads=2"):
        Synthesizer(teeth_subject, threads=2)


def test_weights_from_another_geometry(teeth_subject):
    """weights_from: the weights of one geometry, the image placed at another."""
    syn = Synthesizer(teeth_subject)
    rng = np.random.default_rng(5)
    a = GRID + rng.normal(0, 2.0, GRID.shape)
    b = GRID + rng.normal(0, 2.0, GRID.shape)
    same = syn.synthesize(a, weights_from=a)
    np.testing.assert_array_equal(same.image, syn.synthesize(a).image)
    mixed = syn.synthesize(a, weights_from=b)
    wb = syn.synthesize(b).weights
    for k in wb:
        np.testing.assert_array_equal(mixed.weights[k], wb[k])
    assert np.array_equal(mixed.covered, same.covered)
    with pytest.raises(InputError, match="synthesis needs"):
        syn.synthesize(a, weights_from=b[:3])


def test_pixels_beyond_the_standard_image_take_the_warped_neutral(teeth_subject):
    """Where a target's margin triangles reach beyond the standard image (a standard whose chin falls below
    the frame, as a standard not fitted into the frame has), the pixels are the neutral photo warped to the target,
    as warp_only draws them, not the neutral photo left where it lies."""
    import copy

    from usdexpr.core.warp import Warp

    low = copy.copy(teeth_subject)
    low.standard = np.asarray(teeth_subject.standard, dtype=np.float64) + [0.0, 12.0]   # margin below the frame
    syn = Synthesizer(low)
    lay = low.layout
    pts = np.asarray(low.example(low.neutral).points, dtype=np.float64) + [3.0, 2.0]   # the head moved
    warp = Warp(lay.with_margin(pts), syn.triangles, (SIZE, SIZE))
    pos = warp.positions(syn.std_m)
    out = (pos[:, 1] > SIZE) | (pos[:, 1] < 0) | (pos[:, 0] < 0) | (pos[:, 0] > SIZE)
    assert out.sum() > 20
    img = syn.synthesize(pts).image.reshape(-1, 3)
    ref = syn.synthesize(pts, method="warp_only").image.reshape(-1, 3)
    rows = warp.flat[out]
    np.testing.assert_allclose(img[rows], ref[rows], atol=1e-6)
    photo = np.asarray(low.neutral_image, dtype=np.float32).reshape(-1, 3)
    assert np.abs(img[rows] - photo[rows]).max() > 0.01                 # not the photo as it lies

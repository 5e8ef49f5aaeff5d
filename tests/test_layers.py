"""Layered regions (teeth, eyeballs): anchor maps, their inverses, visibility, and the gain in the mouth."""

import copy

import numpy as np
import pytest

from usdexpr.core.layers import (PIECES, anchor_transform, apply_affine, below_curve, layer_domains, layer_map,
                                 layer_pieces, layer_texture, paint_order, visible_layer)
from usdexpr.core.synthesis import Synthesizer
from usdexpr.errors import GeometryError, LayoutError
from usdexpr.io.layouts import layout_from_dict, load_layout


@pytest.fixture(scope="module")
def subject(small_subject):
    from usdexpr.io.subject import read_subject

    return read_subject(small_subject)


@pytest.fixture(scope="module")
def heldout(small_sample, subject):
    from usdexpr.io.examples import read_heldout

    return read_heldout(small_sample / "heldout", subject.layout, subject.size)


def test_anchor_transform_recovers_an_affine_map_and_refuses_collinear_anchors():
    rng = np.random.default_rng(0)
    dst = rng.uniform(0, 100, (7, 2))
    M = np.array([[1.1, 0.2, 5.0], [-0.1, 0.9, -3.0], [0.0, 0.0, 1.0]])
    src = apply_affine(M, dst)
    np.testing.assert_allclose(anchor_transform(dst, src), M, atol=1e-12)
    line = np.stack([np.arange(5.0), 2 * np.arange(5.0)], axis=1)
    with pytest.raises(GeometryError, match="collinear"):
        anchor_transform(line, line)
    with pytest.raises(GeometryError, match="3 or more"):
        anchor_transform(dst[:2], src[:2])


def test_below_curve_extends_the_polyline_horizontally():
    curve = np.array([[10.0, 5.0], [0.0, 0.0]])                 # unsorted on purpose
    xy = np.array([[5.0, 2.0], [5.0, 3.0], [-50.0, 0.5], [50.0, 4.0]])
    assert below_curve(xy, curve).tolist() == [False, True, True, False]


def test_layer_maps_go_through_the_standard_and_invert_exactly(subject, heldout):
    """Aligning to the standard and warping back is the identity, for every piece and any source."""
    lay = subject.layout
    std = lay.with_margin(subject.standard)
    (_, _, a), (_, _, b) = heldout[0], heldout[1]
    a, b = lay.with_margin(a), lay.with_margin(b)
    k = lay.regions.index(lay.teeth_region())
    for piece in range(PIECES):
        to_std = layer_map(lay.regions[k], a, std, piece, std)
        back = layer_map(lay.regions[k], std, a, piece, std)
        np.testing.assert_allclose(back @ to_std, np.eye(3), atol=1e-9)
        # a -> b equals a -> standard -> b
        np.testing.assert_allclose(layer_map(lay.regions[k], a, b, piece, std),
                                   layer_map(lay.regions[k], std, b, piece, std) @ to_std, atol=1e-9)
        # the standard maps onto itself by the identity
        np.testing.assert_allclose(layer_map(lay.regions[k], std, std, piece, std), np.eye(3), atol=1e-9)


def test_the_teeth_are_two_pieces_split_at_the_upper_incisal_edge(subject):
    lay = subject.layout
    teeth = lay.teeth_region()
    assert len(teeth.anchors) and len(teeth.lower_anchors) and len(teeth.split)
    std = subject.standard
    curve = std[teeth.split]
    xy = np.array([[curve[:, 0].mean(), curve[:, 1].min() - 3.0], [curve[:, 0].mean(), curve[:, 1].max() + 3.0]])
    assert layer_pieces(teeth, std, xy).tolist() == [0, 1]
    one = copy.deepcopy(teeth)                       # a one-piece layer: everything is piece 0
    one.lower_anchors = one.split = np.zeros(0, np.int64)
    assert (layer_pieces(one, std, xy) == 0).all()
    assert [r.name for r in lay.regions if len(r.anchors)] == ["eye_r", "eye_l", "teeth"]


def test_the_eyeballs_are_one_piece_layers_moved_by_the_skull(subject):
    lay = subject.layout
    for name in ("eye_r", "eye_l"):
        r = lay.region(name)
        assert r.anchors.tolist() == np.asarray(lay.pose).tolist()
        assert not len(r.lower_anchors) and not len(r.split) and not r.teeth


def test_openings_are_painted_first(subject):
    lay = subject.layout
    tris = paint_order(lay)
    assert sorted(map(tuple, tris.tolist())) == sorted(map(tuple, np.asarray(lay.triangles).tolist()))
    polys = [np.asarray(r.polygon) for r in lay.regions if r.teeth or len(r.anchors)]
    inner = np.array([any(np.isin(t, p).all() for p in polys) for t in tris])
    assert inner.any() and not (np.diff(inner.astype(int)) > 0).any()      # all inner triangles come first


def test_layer_visibility_follows_the_example_openings(subject):
    """A closed mouth shows no teeth; the teeth standard shows its whole opening, each pixel in one piece."""
    lay = subject.layout
    k = lay.regions.index(lay.teeth_region())
    neutral = subject.example(subject.neutral)
    assert neutral.layer_texture.shape == (PIECES, subject.size[1], subject.size[0], 4)
    vis_std = visible_layer(lay, subject.standard, subject.size)
    opening = np.flatnonzero(vis_std == k + 1)
    assert len(opening) > 20
    teeth = subject.teeth_examples()
    widest = max(teeth, key=lambda e: (visible_layer(lay, e.points, subject.size) == k + 1).sum())
    both = widest.layer_texture[..., 3].reshape(PIECES, -1)[:, opening]
    interior = np.flatnonzero((both.sum(axis=0) > 0.99))
    assert len(interior) > 0.5 * len(opening)
    np.testing.assert_allclose(both[:, interior].sum(axis=0), 1.0, atol=1e-5)   # one piece per pixel
    closed = visible_layer(lay, neutral.points, subject.size)
    if not (closed == k + 1).any():                       # the neutral's lips are closed
        assert neutral.layer_texture[..., 3].reshape(PIECES, -1)[:, opening].max() == 0.0


def test_layer_texture_of_the_standard_is_the_image_itself(subject):
    """With the standard as the example, every piece samples the photo at the pixel itself."""
    lay = subject.layout
    rng = np.random.default_rng(3)
    img = rng.random((subject.size[1], subject.size[0], 3)).astype(np.float32)
    lt = layer_texture(lay, subject.standard, img, subject.standard, subject.size)
    for k, flat in layer_domains(lay, subject.standard, subject.size):
        for piece in range(1 + bool(len(lay.regions[k].lower_anchors))):
            np.testing.assert_allclose(lt[piece].reshape(-1, 4)[flat, :3], img.reshape(-1, 3)[flat], atol=1e-5)


def _without_layers(subject, names=None):
    """The subject with the layers of the regions ``names`` (default: all) drawn by the triangulation instead."""
    plain = copy.deepcopy(subject)
    for r in plain.layout.regions:
        if names is None or r.name in names:
            r.anchors = r.lower_anchors = r.split = np.zeros(0, np.int64)
    if not any(len(r.anchors) for r in plain.layout.regions):
        for e in plain.examples:
            e.layer_texture = None
    return plain


def test_layers_beat_the_triangulation_in_the_teeth(subject, heldout):
    """Held-out ground truth: the teeth through their layer have less error than warped by the inner lip."""
    layered, plain = Synthesizer(subject), Synthesizer(_without_layers(subject))
    names = [r.name for r in subject.layout.regions]
    sse = {"layered": 0.0, "plain": 0.0}
    for _, gt, pts in heldout:
        lab = layered.labels(pts)
        m = lab == names.index("teeth") + 1
        for name, syn in (("layered", layered), ("plain", plain)):
            sse[name] += float(((syn.synthesize(pts).image[m] - gt[m]) ** 2).sum())
    assert sse["layered"] < 0.9 * sse["plain"], sse


def test_layers_beat_the_triangulation_in_the_eyes(subject, heldout):
    """Held-out ground truth: the eyeballs through their layer have less error than carried by the lids."""
    layered, plain = Synthesizer(subject), Synthesizer(_without_layers(subject, ("eye_r", "eye_l")))
    names = [r.name for r in subject.layout.regions]
    sse = {"layered": 0.0, "plain": 0.0}
    for _, gt, pts in heldout:
        lab = layered.labels(pts)
        m = (lab == names.index("eye_r") + 1) | (lab == names.index("eye_l") + 1)
        for name, syn in (("layered", layered), ("plain", plain)):
            sse[name] += float(((syn.synthesize(pts).image[m] - gt[m]) ** 2).sum())
    assert sse["layered"] < 0.8 * sse["plain"], sse


def test_the_eyeball_does_not_stretch_with_the_lids(subject):
    """Lids opened wider over a still skull: the eyeball the neutral showed stays on the same pixels, exactly
    (the layer's map is the identity when its anchors do not move), where the lids' triangulation
    would stretch it."""
    lay = subject.layout
    syn = Synthesizer(subject, antialias=False)         # the contour pixels' mix is not the point here
    pts = np.asarray(subject.example(subject.neutral).points, dtype=np.float64).copy()
    upper = [37, 38, 43, 44]                                   # the upper lids, right and left
    assert not set(upper) & set(np.concatenate([lay.region("eye_r").anchors, lay.region("eye_l").anchors]))
    pts[upper, 1] -= 1.5
    img = syn.synthesize(pts, method="warp_only").image.reshape(-1, 3)
    photo = np.asarray(subject.neutral_image, dtype=np.float32).reshape(-1, 3)
    before = visible_layer(lay, subject.example(subject.neutral).points, subject.size)
    after = visible_layer(lay, pts, subject.size)
    for name in ("eye_r", "eye_l"):
        k = lay.regions.index(lay.region(name)) + 1
        seen = np.flatnonzero((before == k) & (after == k))
        assert len(seen) > 10
        np.testing.assert_allclose(img[seen], photo[seen], atol=1e-5)
        plain = Synthesizer(_without_layers(subject, ("eye_r", "eye_l")), antialias=False)
        stretched = plain.synthesize(pts, method="warp_only").image.reshape(-1, 3)
        assert np.abs(stretched[seen] - photo[seen]).max() > 0.02        # the triangulation moves it


def test_a_layout_with_bad_anchors_is_refused():
    lay = load_layout("ict134")
    from usdexpr.io.layouts import LAYOUT_DIR
    import json

    data = json.loads((LAYOUT_DIR / "ict134.json").read_text())
    teeth = next(r for r in data["regions"] if r.get("teeth"))
    bad = copy.deepcopy(data)
    next(r for r in bad["regions"] if r.get("teeth"))["anchors"] = [0, 1, 999]
    with pytest.raises(LayoutError, match=r"anchors need >= 3 indices in \[0, 134\)"):
        layout_from_dict(bad, "bad.json")
    bad = copy.deepcopy(data)
    del next(r for r in bad["regions"] if r.get("teeth"))["split"]
    with pytest.raises(LayoutError, match="two-piece layer needs anchors, lower_anchors and split together"):
        layout_from_dict(bad, "bad.json")
    assert len(teeth["lower_anchors"]) and lay.layered_regions()


def test_synthesizer_refuses_a_subject_without_layer_textures(subject):
    broken = copy.deepcopy(subject)
    broken.examples[0].layer_texture = None
    from usdexpr.errors import InputError

    with pytest.raises(InputError, match="no layer texture; rebuild the subject"):
        Synthesizer(broken)


@pytest.mark.parametrize("ext", [".png", ".exr"])
def test_a_fourth_channel_is_data_not_coverage(tmp_path, ext):
    """Layer textures keep their colour where visibility is 0: no premultiplication on write or read."""
    from usdexpr.io.images import read_image, write_image

    img = np.random.default_rng(4).random((6, 5, 4)).astype(np.float32)
    img[:3, :, 3] = 0.0
    path = write_image(tmp_path / f"layers{ext}", img, bits=None if ext == ".png" else 32)
    back = read_image(path, channels=4)
    np.testing.assert_allclose(back, img, atol=0.5 / 255 + 1e-7 if ext == ".png" else 0)


def test_collapsed_anchor_points_are_refused_by_name(subject, heldout):
    """Teeth points all put in one place (not annotated) cannot place the layer: a clear error, not garbage.

    (Only when the layer shows: with the lips closed nothing is placed and nothing is checked.)"""
    lay = subject.layout
    k = lay.regions.index(lay.teeth_region())
    pts = max((p for _, _, p in heldout), key=lambda p: (visible_layer(lay, p, subject.size) == k + 1).sum())
    bad = pts.copy()
    teeth = subject.layout.teeth_region()
    bad[teeth.lower_anchors] = bad[teeth.lower_anchors].mean(axis=0)
    syn = Synthesizer(subject)
    with pytest.raises(GeometryError, match=r"region 'teeth': its anchor points \[124, .*collapse"):
        syn.synthesize(bad)
    syn.synthesize(pts)                                  # the real ones are fine


def test_layer_pixels_no_example_sees_take_the_nearest_seen_pixel(subject):
    """A layer pixel no example's opening shows (beyond every example's mouth corners) takes the
    visibility-weighted texture of the nearest pixel some example shows; the seen pixels keep theirs."""
    syn = Synthesizer(subject)
    w = subject.size[0]
    unseen_total = 0
    for k, piece, flat, tex, vis, seen, known in syn.layers:
        den = vis.sum(axis=0)
        raw = np.einsum("md,mdc->dc", vis, tex) / np.maximum(den, 1e-12)[:, None]
        ok = den > 0
        assert known.all() and ok.any()
        np.testing.assert_allclose(seen[ok], raw[ok], atol=1e-6)
        xy = np.stack([flat % w, flat // w], axis=1).astype(float)
        lost = np.flatnonzero(~ok)
        unseen_total += len(lost)
        for i in lost[:: max(1, len(lost) // 50)]:
            d = np.hypot(*(xy[ok] - xy[i]).T)
            nearest = np.flatnonzero(d <= d.min() + 1e-9)
            assert any(np.allclose(seen[i], raw[ok][j], atol=1e-6) for j in nearest), (k, piece, i)
    assert unseen_total > 0


def test_opening_contours_are_antialiased(subject, heldout):
    """Where a lid line or the inner lip crosses a pixel, the pixel mixes layer and skin by the opening's
    share of its 4 x 4 samples: only the pixels whose samples the contour splits change (the whole
    triangulation rastered at 4 x here), and there the error against held-out ground truth (rendered
    with multisampling) falls."""
    from usdexpr import tolerances

    aa, plain = Synthesizer(subject), Synthesizer(subject, antialias=False)
    w, h = subject.size
    ss = tolerances.EDGE_SUPERSAMPLE
    sse = {"aa": 0.0, "plain": 0.0}
    changed_total = 0
    for _, gt, pts in heldout:
        a, p = aa.synthesize(pts).image, plain.synthesize(pts).image
        fine = visible_layer(subject.layout, pts * ss, (w * ss, h * ss), aa.triangles) > 0
        share = fine.reshape(h, ss, w, ss).mean(axis=(1, 3))
        band = (share > 0) & (share < 1)
        changed = np.abs(a - p).max(axis=2) > 1e-6
        assert not (changed & ~band).any()
        changed_total += int(changed.sum())
        sse["aa"] += float(((a - gt)[band] ** 2).sum())
        sse["plain"] += float(((p - gt)[band] ** 2).sum())
    assert changed_total > 0
    assert sse["aa"] < sse["plain"], sse

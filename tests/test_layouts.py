"""Layouts as data: loading, structure, triangulation quality, regions, hierarchy."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usdexpr.errors import LayoutError
from usdexpr.io.layouts import LAYOUT_DIR, available_layouts, complete_points, load_layout, subset_indices

ROOT = Path(__file__).resolve().parent.parent
ICT_NPZ = ROOT.parent / "shared" / "data" / "ict-facekit" / "ict_facekit.npz"
MP_OBJ = ROOT.parent / "shared" / "data" / "mediapipe" / "canonical_face_model.obj"


def _areas(p, t):
    q = p[t]
    e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def _poly_area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))


def test_unknown_layout_lists_valid_names():
    with pytest.raises(LayoutError) as exc:
        load_layout("ict999")
    msg = str(exc.value)
    assert "ict999" in msg and "ict134" in msg


def test_bad_layout_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "bad"}))
    with pytest.raises(LayoutError, match="bad.json"):
        load_layout(bad)


def test_load_by_path_equals_by_name():
    a = load_layout("ict134")
    b = load_layout(LAYOUT_DIR / "ict134.json")
    assert np.array_equal(a.triangles, b.triangles) and a.point_names == b.point_names


def test_ict134_subsets_exact():
    L = load_layout("ict134")
    assert L.subsets["track17"].tolist() == [17, 19, 21, 22, 24, 26, 36, 39, 42, 45, 30, 48, 51, 54, 57, 62, 66]
    assert L.subsets["interior27"].tolist() == [*range(17, 27), 36, 39, 42, 45, 27, 30, 31, 33, 35,
                                                48, 50, 51, 52, 54, 56, 57, 58]
    assert L.subsets["track40"].tolist() == [*range(17, 27), *range(36, 48), 30, 31, 33, 35, 48, 50, 51, 52,
                                             54, 56, 57, 58, 60, 62, 64, 66, 8, 27]
    assert L.correspondences["ibug68"]["indices"].tolist() == list(range(68))
    assert subset_indices(L, "track17").tolist() == L.subsets["track17"].tolist()
    assert subset_indices(L, "1,2,3").tolist() == [1, 2, 3]
    with pytest.raises(LayoutError, match="track40"):
        subset_indices(L, "nonsense")


def test_ict134_vertex_ids_match_points_file():
    L = load_layout("ict134")
    spec = json.loads((LAYOUT_DIR / "ict134_points.json").read_text())["points"]
    assert L.point_names == [p["name"] for p in spec]
    assert L.vertex_ids.tolist() == [p["vertex"] for p in spec]


@pytest.mark.parametrize("name", ["ict134"])
def test_triangulation_is_a_proper_tiling(name):
    """Same orientation everywhere and no overlaps: areas sum to the area of the margin ring polygon."""
    L = load_layout(name)
    p = L.with_margin(L.reference)
    a = _areas(p, L.triangles)
    assert (a > 0).all() or (a < 0).all()
    ring = p[L.n:L.n + len(L.margin_outline)]
    assert abs(np.abs(a).sum() - _poly_area(ring)) < 1e-6 * _poly_area(ring)
    # every interior edge is shared by exactly two triangles, boundary edges by one
    edges = {}
    for t in L.triangles:
        for k in range(3):
            e = tuple(sorted((t[k], t[(k + 1) % 3])))
            edges[e] = edges.get(e, 0) + 1
    assert set(edges.values()) <= {1, 2}
    # no sliver: min angle above 2 degrees
    q = p[L.triangles]
    for k in range(3):
        u = q[:, (k + 1) % 3] - q[:, k]
        v = q[:, (k + 2) % 3] - q[:, k]
        cos = (u * v).sum(1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).min() > 2.0


def test_ict134_regions_and_natural_edges():
    L = load_layout("ict134")
    names = [r.name for r in L.regions]
    assert len(names) == 15
    assert {"forehead_r", "forehead_l", "eye_r", "eye_l", "nose", "mouth", "chin", "teeth"} <= set(names)
    assert L.teeth_region().name == "teeth"
    teeth_pts = set(L.subsets["teeth"].tolist())
    for r in L.regions:
        # polygon vertices are region points (or contour points); teeth points drive only the teeth region
        assert set(r.polygon[r.polygon < L.n].tolist()) <= set(r.points.tolist())
        assert r.teeth == bool(set(r.points.tolist()) & teeth_pts)
    # natural edges: the eye contours and lip lines
    nat = {frozenset(p) for p in L.natural_edges}
    assert frozenset(("eye_r", "undereye_r")) in nat and frozenset(("mouth", "teeth")) in nat
    assert frozenset(("forehead_r", "brow_r")) not in nat and frozenset(("forehead_r", "forehead_l")) not in nat
    # regions tile the face: polygon areas add up to the outline's area (within 1%)
    ref = L.with_margin(L.reference)
    total = sum(_poly_area(ref[r.polygon]) for r in L.regions if r.name not in ("mouth",))
    total += _poly_area(ref[L.region("mouth").polygon]) - _poly_area(ref[L.region("teeth").polygon])
    assert abs(total - _poly_area(ref[L.outline])) < 0.01 * _poly_area(ref[L.outline])


@pytest.mark.parametrize("name", ["ict134", "ibug68"])
def test_contour_points_are_cubic_midpoints_that_move_with_the_points(name):
    """Contour points: fixed combinations (weights summing to 1) of a contour's points, so a similarity
    moves them with the points and a straight contour keeps them on its line; each splits the triangles
    on both sides of its segment."""
    L = load_layout(name)
    q, c = len(L.margin_outline), len(L.contour_indices)
    assert c == 12                                            # 3 segments per lid line, 2 lid lines per eye
    np.testing.assert_allclose(L.contour_weights.sum(axis=1), 1.0, atol=1e-12)
    rng = np.random.default_rng(5)
    P = L.reference + rng.normal(0, 2.0, L.reference.shape)
    a, th, t = 1.3, 0.2, np.array([12.0, -7.0])
    R = a * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    np.testing.assert_allclose(L.contour_points(P @ R.T + t), L.contour_points(P) @ R.T + t, atol=1e-9)
    line = np.stack([np.arange(L.n, dtype=float) ** 1.5, 3.0 * np.arange(L.n) ** 1.5 + 2.0], axis=1)
    cp = L.contour_points(line)
    np.testing.assert_allclose(cp[:, 1], 3.0 * cp[:, 0] + 2.0, atol=1e-9)
    # each contour point splits its segment: a-v and v-b are edges of two triangles each, a-b of none
    edges = {}
    for t in L.triangles:
        for k in range(3):
            e = frozenset((int(t[k]), int(t[(k + 1) % 3])))
            edges[e] = edges.get(e, 0) + 1
    for j, v in enumerate(range(L.n + q, L.n + q + c)):
        ends = [int(i) for i, w in zip(L.contour_indices[j], L.contour_weights[j]) if w > 0.4]
        assert len(ends) == 2, ends
        assert edges.get(frozenset((ends[0], v))) == 2 and edges.get(frozenset((v, ends[1]))) == 2, v
        assert frozenset(ends) not in edges


def test_eye_openings_follow_their_curves():
    """On the reference shape the lid lines bulge out of their chords: each eye opening with its contour
    points is larger than the polygon of its six points."""
    L = load_layout("ict134")
    p = L.with_margin(L.reference)
    for name in ("eye_r", "eye_l"):
        poly = L.region(name).polygon
        assert len(poly) == 12
        assert _poly_area(p[poly]) > 1.05 * _poly_area(p[poly[poly < L.n]])


def test_bad_contour_points_are_refused():
    data = json.loads((LAYOUT_DIR / "ict134.json").read_text())
    from usdexpr.io.layouts import layout_from_dict

    bad = json.loads(json.dumps(data))
    bad["contour_points"]["weights"][3][0] += 0.5
    with pytest.raises(LayoutError, match="sum to 1"):
        layout_from_dict(bad, "bad.json")
    bad = json.loads(json.dumps(data))
    bad["contour_points"]["indices"][0][1] = 500
    with pytest.raises(LayoutError, match=r"contour point indices must be in \[0, 134\)"):
        layout_from_dict(bad, "bad.json")


def test_ict134_feature_hierarchy_bridges():
    L = load_layout("ict134")
    by_level = {lv: [s for s in L.feature_sets if s.level == lv] for lv in (0, 1, 2)}
    assert [len(by_level[lv]) for lv in (0, 1, 2)] == [1, 4, 16]
    for lv in (1, 2):
        for s in by_level[lv]:
            assert any(np.intersect1d(s.points, t.points).size for t in by_level[lv - 1]), s.name
    covered = np.unique(np.concatenate([s.points for s in L.feature_sets]))
    assert covered.tolist() == list(range(L.n))


def test_ict134_mirror_and_names():
    L = load_layout("ict134")
    m = L.mirror
    assert np.array_equal(m[m], np.arange(L.n))
    ref = L.reference
    skin = L.subsets["skin"]
    cx = ref[skin][m[skin] == skin, 0].mean()
    err = np.abs(ref[m, 0] - (2 * cx - ref[:, 0])) + np.abs(ref[m, 1] - ref[:, 1])
    assert err[skin].max() < 2.0  # px in the 600x800 frame: the ICT skin is symmetric
    assert err.max() < 15.0  # the teeth points were picked per side and are less so
    for i, nm in enumerate(L.point_names):
        if nm.endswith("_r") and i >= 68:
            assert L.point_names[m[i]] == nm[:-2] + "_l"
    assert set(L.pose.tolist()) >= {39, 42} and len(L.pose) == 7


@pytest.mark.skipif(not ICT_NPZ.is_file(), reason="ICT-FaceKit data not present")
def test_ict134_no_folds_for_ict_expressions():
    """Every single ICT expression at weight 1 (but the unphysical mouthClose), and random mixes
    with random identities, projected frontally, folds no non-collapsible triangle."""
    L = load_layout("ict134")
    d = np.load(ICT_NPZ)
    vid = L.vertex_ids
    names = [str(x) for x in d["expression_names"]]
    base = d["neutral"].astype(np.float64)
    deltas = d["expression_deltas"][:, vid].astype(np.float64)
    idd = d["identity_deltas"][:, vid].astype(np.float64)
    xy0 = (base[vid] + 0.5 * deltas[names.index("jawOpen")])[:, :2]
    A = np.linalg.lstsq(np.c_[xy0, np.ones(L.n)], L.reference, rcond=None)[0]
    ref_a = _areas(L.with_margin(L.reference), L.triangles)
    keep = np.setdiff1d(np.arange(len(L.triangles)), L.collapsible)
    rng = np.random.default_rng(7)
    shapes = [base[vid] + deltas[i] for i, nm in enumerate(names) if nm != "mouthClose"]
    for _ in range(40):
        w = rng.uniform(0, 0.7, len(names)) * (rng.random(len(names)) < 0.2)
        w[names.index("mouthClose")] = 0
        shapes.append(base[vid] + np.tensordot(w, deltas, 1) + np.tensordot(rng.normal(0, 1, 20), idd, 1))
    for s in shapes:
        p = np.c_[s[:, :2], np.ones(L.n)] @ A
        a = _areas(L.with_margin(p), L.triangles) * np.sign(ref_a)
        assert (a[keep] > 0).all(), np.flatnonzero(a[keep] <= 0)


@pytest.mark.skipif(not ICT_NPZ.is_file(), reason="ICT-FaceKit data not present")
def test_generated_layouts_are_not_stale(tmp_path):
    """tools/make_layouts.py regenerates the committed files byte for byte."""
    shipped = [n for n in available_layouts()]
    args = [sys.executable, str(ROOT / "tools" / "make_layouts.py"), "--out-dir", str(tmp_path),
            "--only", "ict134", "--only", "ibug68", "--only", "mediapipe478"]
    subprocess.run(args, check=True, capture_output=True)
    for name in shipped:
        if (tmp_path / f"{name}.json").is_file():
            assert (tmp_path / f"{name}.json").read_bytes() == (LAYOUT_DIR / f"{name}.json").read_bytes(), name


def test_complete_points_identity_without_derived():
    L = load_layout("ict134")
    p = L.reference
    assert complete_points(L, p) is not None and np.array_equal(complete_points(L, p), p)


def test_ibug68_derived_points_follow_a_similarity():
    """ibug68: 68 given rows complete to 80; the derived points move with head similarity, exactly."""
    L = load_layout("ibug68")
    assert L.n == 80 and L.point_names[:68] == load_layout("ict134").point_names[:68]
    given = L.reference[:68]
    full = complete_points(L, given)
    assert full.shape == (80, 2) and np.allclose(full, L.reference, atol=1e-3)
    a, b, tx, ty = 0.8, 0.3, 12.0, -5.0
    sim = lambda p: np.stack([a * p[:, 0] - b * p[:, 1] + tx, b * p[:, 0] + a * p[:, 1] + ty], 1)  # noqa: E731
    assert np.allclose(complete_points(L, sim(given)), sim(full), atol=1e-9)
    assert np.array_equal(complete_points(L, full), full)
    # the forehead is in the outline and in a region
    assert set(range(68, 80)) & set(L.outline.tolist())
    assert set(L.region("forehead").points.tolist()) >= {68, 69, 70}
    assert L.subsets["track40"].tolist() == load_layout("ict134").subsets["track40"].tolist()


@pytest.mark.parametrize("name", ["ibug68", "mediapipe478"])
def test_other_layouts_tile_and_bridge(name):
    L = load_layout(name)
    p = L.with_margin(L.reference)
    a = _areas(p, L.triangles)
    assert (a > 0).all()
    ring = p[L.n:L.n + len(L.margin_outline)]
    assert abs(a.sum() - _poly_area(ring)) < 1e-6 * _poly_area(ring)
    by_level = {lv: [s for s in L.feature_sets if s.level == lv] for lv in (0, 1, 2)}
    assert [len(by_level[lv]) for lv in (0, 1, 2)] == [1, 4, 16]
    for lv in (1, 2):
        for s in by_level[lv]:
            assert any(np.intersect1d(s.points, t.points).size for t in by_level[lv - 1]), s.name
    assert np.array_equal(L.mirror[L.mirror], np.arange(L.n))


def test_mediapipe478_contours_and_notice():
    L = load_layout("mediapipe478")
    assert L.n == 478 and len(L.regions) == 15                      # the forehead split as in ict134
    # the eye and lip regions are exactly MediaPipe's contour loops
    eye_r = [33, 7, 163, 144, 145, 153, 154, 155, 133, 173, 157, 158, 159, 160, 161, 246]
    assert sorted(L.region("eye_r").polygon.tolist()) == sorted(eye_r)
    assert set(L.region("eye_r").points.tolist()) >= set(range(468, 473))  # the right iris
    inner = [78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 415, 310, 311, 312, 13, 82, 81, 80, 191]
    assert sorted(L.region("teeth").polygon.tolist()) == sorted(inner) and L.teeth_region().name == "teeth"
    data = json.loads((LAYOUT_DIR / "mediapipe478.json").read_text())
    assert "Apache License, Version 2.0" in data["notice"]
    assert "Apache" in (LAYOUT_DIR / "NOTICE.txt").read_text()
    assert L.mirror[33] == 263 and L.mirror[1] == 1


MP_LOOPS = {
    "oval": [10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400, 377, 152, 148,
             176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109],
    "lips_outer": [61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 409, 270, 269, 267, 0, 37, 39, 40, 185],
    "lips_inner": [78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 415, 310, 311, 312, 13, 82, 81, 80, 191],
    "eye_r": [33, 7, 163, 144, 145, 153, 154, 155, 133, 173, 157, 158, 159, 160, 161, 246],
    "eye_l": [263, 249, 390, 373, 374, 380, 381, 382, 362, 398, 384, 385, 386, 387, 388, 466],
}


def test_mediapipe478_warp_is_made_for_warping():
    """mediapipe478's warp: MediaPipe's contour loops as edges, the other vertices spread out and none just
    inside the face oval (the canonical mesh's 468 points are 1-2% of the face apart; their slivers, and the
    points behind the cheek's silhouette, fold in real tracks whenever the head turns)."""
    from usdexpr.core.layers import layer_triangles

    L = load_layout("mediapipe478")
    p = L.with_margin(L.reference)
    edges = {tuple(sorted((int(t[k]), int(t[(k + 1) % 3])))) for t in L.triangles for k in range(3)}
    for name, loop in MP_LOOPS.items():
        for a, b in zip(loop, loop[1:] + loop[:1]):
            assert tuple(sorted((a, b))) in edges, (name, a, b)
    loops = set().union(*map(set, MP_LOOPS.values()))
    verts = {int(v) for v in L.triangles.ravel() if v < L.n}
    assert loops <= verts
    assert not verts & set(range(468, 478))                          # the irises are behind the lids
    inner = np.array(sorted(verts - loops))
    width = np.ptp(L.reference[MP_LOOPS["oval"], 0])
    ring = L.reference[MP_LOOPS["oval"]]
    a, b = ring, np.roll(ring, -1, axis=0)
    q = L.reference[inner]
    t = np.clip(((q[:, None] - a[None]) * (b - a)[None]).sum(2) / ((b - a) ** 2).sum(1)[None], 0, 1)
    to_oval = np.linalg.norm(a[None] + t[..., None] * (b - a)[None] - q[:, None], axis=2).min(axis=1)
    assert to_oval.min() >= 0.09 * width - 1e-9
    apart = np.linalg.norm(q[:, None] - L.reference[sorted(verts)][None], axis=2)
    apart[apart == 0] = np.inf
    assert apart.min() >= 0.08 * width - 1e-9
    assert 250 < len(L.triangles) < 500
    for k, inside in layer_triangles(L):                             # the eyeball layers still have their opening
        assert inside.sum() >= len(L.regions[k].polygon) - 2


def test_mediapipe478_eyeballs_follow_the_iris_and_the_teeth_weights_see_the_whole_mouth():
    """mediapipe478's eyeball layers are anchored on each eye's five iris points and two corners (so a gaze
    moves them, a blink does not), and the mouth interior's convex weights range over the lips and the chin."""
    from usdexpr.core.layers import layer_map

    L = load_layout("mediapipe478")
    assert L.region("eye_r").anchors.tolist() == [468, 469, 470, 471, 472, 33, 133]
    assert L.region("eye_l").anchors.tolist() == [473, 474, 475, 476, 477, 263, 362]
    std = np.asarray(L.reference, dtype=np.float64)
    for name in ("eye_r", "eye_l"):
        r = L.region(name)
        lids = np.setdiff1d(r.polygon[r.polygon < L.n], r.anchors)
        shut = std.copy()
        shut[lids, 1] += 5.0                                          # the lids move, the anchors stay
        assert np.allclose(layer_map(r, shut, std, 0, std), np.eye(3))
        look = std.copy()
        look[r.anchors] += (3.0, -1.0)                                # the eye and its iris move together
        assert np.allclose(layer_map(r, look, std, 0, std)[:2, 2], (-3.0, 1.0))
    teeth = set(L.region("teeth").points.tolist())
    assert teeth >= set(L.region("mouth").points.tolist()) | set(L.region("chin").points.tolist())
    assert not len(L.region("teeth").anchors)                         # no teeth points: the warp carries it

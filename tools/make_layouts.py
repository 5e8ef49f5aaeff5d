#!/usr/bin/env python
"""Generate the shipped feature point layouts in ``usdexpr/layouts/``.

``ict134``: the 134 points of ``ict134_points.json`` on the ICT-FaceKit mesh.
Its reference 2D shape is the frontal orthographic projection of the ICT
neutral with the mouth open (``jawOpen`` = 0.5: the teeth standard, paper
sec. 5.2), scaled into a 600x800 design frame. On it this script builds

- the warp triangulation: a Delaunay triangulation of the 119 skin points and
  the margin ring, with every region boundary, eye contour and lip line
  recovered as a constraint edge by edge flips, then made locally Delaunay
  again away from the constraints. The 15 teeth/gum/tongue points are left
  out of the warp: behind closed lips they lie outside the mouth opening,
  and any triangle over them would fold for every closed-mouth example;
- the 14 subregions of paper Fig. 2b as polygons over point indices (the
  forehead split at the midline, so 15), the natural-edge region pairs (eye
  contours, lip lines: not blended, sec. 7);
- contour points on the lid lines (a Catmull-Rom midpoint per segment,
  ``contour_stencils``) that split the triangles on both sides, so that the
  warp follows the lids' curves instead of their chords;
- the 21 hierarchical feature point sets of Fig. 4, the named subsets,
  outline, stable and pose points, the mirror map and the ibug68 correspondence.

``ibug68`` and ``mediapipe478`` are built the same way from their own
reference shapes (see their sections below).

    python tools/make_layouts.py [--model ../shared/data/ict-facekit/ict_facekit.npz] [--debug DIR]

``--debug DIR`` renders a PNG of each layout's triangles and regions.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_correspondence import mediapipe478_correspondence  # noqa: E402  (tools/make_correspondence.py)

ROOT = Path(__file__).resolve().parent.parent
LAYOUT_DIR = ROOT / "usdexpr" / "layouts"
DESIGN_SIZE = (600, 800)
MARGIN_SCALE = 1.3

ICT_NOTICE = ("Derived from the ICT-FaceKit light face model (USC Institute for Creative Technologies, "
              "github.com/ICT-VGL/ICT-FaceKit), MIT License, Copyright (c) 2020 USC Institute for "
              "Creative Technologies. Permission is hereby granted, free of charge, to any person obtaining "
              "a copy of this software and associated documentation files, to deal in the Software without "
              "restriction, subject to the following condition: the above copyright notice and this "
              "permission notice shall be included in all copies or substantial portions of the Software. "
              "THE SOFTWARE IS PROVIDED \"AS IS\", WITHOUT WARRANTY OF ANY KIND.")

# Named subsets of ict134 (track40 in exactly this order: the sample's tracked40.json rows).
TRACK17 = [17, 19, 21, 22, 24, 26, 36, 39, 42, 45, 30, 48, 51, 54, 57, 62, 66]
INTERIOR27 = list(range(17, 27)) + [36, 39, 42, 45, 27, 30, 31, 33, 35, 48, 50, 51, 52, 54, 56, 57, 58]
TRACK40 = (list(range(17, 27)) + list(range(36, 48)) + [30, 31, 33, 35, 48, 50, 51, 52, 54, 56, 57, 58]
           + [60, 62, 64, 66, 8, 27])


# ---------------------------------------------------------------- geometry helpers

def polygon_area(poly):
    """Signed area of a polygon ``(p, 2)`` (positive = counter-clockwise in y-down image terms is negative)."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def points_in_polygon(pts, poly, eps=1e-6):
    """Boolean (k,): inside or on the boundary of ``poly`` (p, 2)."""
    pts = np.asarray(pts, float)
    inside = np.zeros(len(pts), bool)
    on = np.zeros(len(pts), bool)
    p0 = poly
    p1 = np.roll(poly, -1, axis=0)
    for a, b in zip(p0, p1):
        ab = b - a
        ap = pts - a
        cross = ab[0] * ap[:, 1] - ab[1] * ap[:, 0]
        t = (ap @ ab) / max(ab @ ab, 1e-30)
        on |= (np.abs(cross) <= eps * np.linalg.norm(ab)) & (t >= -eps) & (t <= 1 + eps)
        cond = (a[1] > pts[:, 1]) != (b[1] > pts[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = a[0] + (pts[:, 1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
        inside ^= cond & (pts[:, 0] < xint)
    return inside | on


def orient(a, b, c):
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def segments_cross(p, q, r, s):
    """Proper intersection of segments pq and rs (shared endpoints do not count)."""
    d1, d2 = orient(p, q, r), orient(p, q, s)
    d3, d4 = orient(r, s, p), orient(r, s, q)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


class Triangulation:
    """A mutable triangle list with edge flips (for constraint recovery and Lawson flips)."""

    def __init__(self, points, triangles):
        self.p = np.asarray(points, float)
        tris = [list(t) for t in triangles]
        for t in tris:  # counter-clockwise in (x, y) math orientation
            if orient(self.p[t[0]], self.p[t[1]], self.p[t[2]]) < 0:
                t[1], t[2] = t[2], t[1]
        self.tris = tris

    def edge_map(self):
        m = {}
        for ti, t in enumerate(self.tris):
            for k in range(3):
                e = tuple(sorted((t[k], t[(k + 1) % 3])))
                m.setdefault(e, []).append(ti)
        return m

    def has_edge(self, a, b):
        return tuple(sorted((a, b))) in self.edge_map()

    def flip(self, e, em):
        """Flip edge ``e`` shared by two triangles if the quad is convex; return the new edge or None."""
        ts = em.get(e)
        if ts is None or len(ts) != 2:
            return None
        a, b = e
        t0, t1 = self.tris[ts[0]], self.tris[ts[1]]
        c = next(v for v in t0 if v not in e)
        d = next(v for v in t1 if v not in e)
        P = self.p
        if not segments_cross(P[a], P[b], P[c], P[d]):
            return None  # non-convex quad
        self.tris[ts[0]] = [c, d, a]
        self.tris[ts[1]] = [d, c, b]
        for ti in ts:
            t = self.tris[ti]
            if orient(P[t[0]], P[t[1]], P[t[2]]) < 0:
                t[1], t[2] = t[2], t[1]
        return tuple(sorted((c, d)))

    def recover(self, a, b, max_steps=10000):
        """Make segment ab an edge by flipping the edges that cross it (Sloan 1993)."""
        P = self.p
        for _ in range(max_steps):
            if self.has_edge(a, b):
                return
            em = self.edge_map()
            crossing = [e for e in em if a not in e and b not in e and segments_cross(P[a], P[b], P[e[0]], P[e[1]])]
            if not crossing:
                raise RuntimeError(f"cannot recover constraint edge {a}-{b}: collinear vertex on it?")
            flipped = False
            for e in crossing:
                if self.flip(e, em) is not None:
                    flipped = True
                    break
            if not flipped:
                raise RuntimeError(f"cannot recover constraint edge {a}-{b}")
        raise RuntimeError(f"constraint edge {a}-{b}: too many flips")

    def lawson(self, constrained, max_rounds=200):
        """Flip non-constrained edges that violate the Delaunay empty-circle test."""
        P = self.p
        for _ in range(max_rounds):
            changed = False
            em = self.edge_map()
            for e, ts in em.items():
                if len(ts) != 2 or e in constrained:
                    continue
                t0, t1 = self.tris[ts[0]], self.tris[ts[1]]
                if e[0] not in t0 or e[1] not in t0 or e[0] not in t1 or e[1] not in t1:
                    continue  # stale after an earlier flip this round
                d = next(v for v in t1 if v not in e)
                if in_circle(P[t0[0]], P[t0[1]], P[t0[2]], P[d]) > 1e-9:
                    if self.flip(e, em) is not None:
                        changed = True
                        em = self.edge_map()
            if not changed:
                return


def in_circle(a, b, c, d):
    """> 0 when d is inside the circumcircle of the counter-clockwise triangle abc."""
    m = np.array([[a[0] - d[0], a[1] - d[1], (a[0] - d[0]) ** 2 + (a[1] - d[1]) ** 2],
                  [b[0] - d[0], b[1] - d[1], (b[0] - d[0]) ** 2 + (b[1] - d[1]) ** 2],
                  [c[0] - d[0], c[1] - d[1], (c[0] - d[0]) ** 2 + (c[1] - d[1]) ** 2]])
    return float(np.linalg.det(m))


def polygon_edges(poly):
    return [tuple(sorted((int(poly[k]), int(poly[(k + 1) % len(poly)])))) for k in range(len(poly))]


def constrained_triangulation(points, vertices, constraints, clip_polygon):
    """Triangulate ``points[vertices]`` with constraint edges; keep triangles inside ``clip_polygon``.

    Returns (t, 3) int64 over global point indices, counter-clockwise in
    image (y-down) terms consistently: every triangle has the same sign.
    """
    vertices = np.asarray(vertices)
    local = {int(v): k for k, v in enumerate(vertices)}
    sub = points[vertices]
    tri = Delaunay(sub)
    T = Triangulation(sub, tri.simplices)
    cons = set()
    for a, b in constraints:
        if a in local and b in local:
            T.recover(local[a], local[b])
            cons.add(tuple(sorted((local[a], local[b]))))
    T.lawson(cons)
    for a, b in cons:
        assert T.has_edge(a, b), (vertices[a], vertices[b])
    tris = vertices[np.array(T.tris)]
    cent = points[tris].mean(axis=1)
    keep = points_in_polygon(cent, points[clip_polygon])
    tris = tris[keep]
    return tris.astype(np.int64)


def signed_areas(points, tris):
    p = points[tris]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def margin_points(points, outline, scale):
    ring = points[outline]
    c = ring.mean(axis=0)
    return c + scale * (ring - c)


def near_outline(ref, outline, fraction, width_of=None):
    """Indices of non-outline points closer than ``fraction`` of the face width to the polygon ``outline``."""
    P = ref[outline]
    Q = np.roll(P, -1, axis=0)
    W = ref[width_of if width_of is not None else outline]
    width = W[:, 0].max() - W[:, 0].min()
    out = set()
    for i in range(len(ref)):
        if i in outline:
            continue
        ab = Q - P
        t = np.clip(((ref[i] - P) * ab).sum(1) / (ab * ab).sum(1), 0, 1)
        d = np.linalg.norm(P + t[:, None] * ab - ref[i], axis=1).min()
        if d < fraction * width:
            out.add(i)
    return out


def mirror_map(ref, groups=None):
    """Nearest point to each point's reflection about the midline x = mean of midline points."""
    cx = np.median(ref[:, 0])
    refl = ref.copy()
    refl[:, 0] = 2 * cx - refl[:, 0]
    n = len(ref)
    mirror = np.empty(n, np.int64)
    groups = groups if groups is not None else [np.arange(n)]
    for g in groups:
        g = np.asarray(g)
        d = np.linalg.norm(refl[g][:, None] - ref[g][None], axis=2)
        mirror[g] = g[np.argmin(d, axis=1)]
    if not np.array_equal(mirror[mirror], np.arange(n)):
        bad = np.flatnonzero(mirror[mirror] != np.arange(n))
        raise RuntimeError(f"mirror map is not an involution at {bad.tolist()}")
    return mirror


def mirror_list(lst, mirror):
    """Mirror an index list; polygons come back in reversed order so orientation is kept."""
    return [int(mirror[i]) for i in lst][::-1]


def contour_stencils(curves):
    """The contour points of open polylines: the midpoint of each segment on a cubic through the curve.

    The midpoint of segment ``p1 p2`` of a uniform Catmull-Rom spline is
    ``(-p0 + 9 p1 + 9 p2 - p3) / 16``; at a curve's end (an eye corner, a
    mouth corner, where two contours meet at an angle) the missing neighbour
    is the reflection of the next point (``p0 = 2 p1 - p2``), which leaves the
    end's tangent along its segment. The weights sum to 1, so a similarity
    of the points moves the contour points with them, and a straight contour
    keeps its chords' midpoints.

    Returns
    -------
    segments : list of (a, b)
        The segment of each contour point, as layout point indices.
    stencils : list of (indices (4,), weights (4,))
        Padded with the first index at weight 0.
    """
    segments, stencils = [], []
    for c in curves:
        c = [int(i) for i in c]
        for i in range(len(c) - 1):
            terms = {}

            def add(j, w):
                terms[j] = terms.get(j, 0.0) + w

            add(c[i], 9 / 16)
            add(c[i + 1], 9 / 16)
            if i > 0:
                add(c[i - 1], -1 / 16)
            else:                                   # p0 = 2 c[i] - c[i+1]
                add(c[i], -2 / 16)
                add(c[i + 1], 1 / 16)
            if i + 2 < len(c):
                add(c[i + 2], -1 / 16)
            else:                                   # p3 = 2 c[i+1] - c[i]
                add(c[i + 1], -2 / 16)
                add(c[i], 1 / 16)
            items = [(j, w) for j, w in terms.items() if w != 0.0]
            items += [(items[0][0], 0.0)] * (4 - len(items))
            segments.append((c[i], c[i + 1]))
            stencils.append(([j for j, _ in items], [w for _, w in items]))
    return segments, stencils


def contour_positions(ref, indices, weights):
    """Positions ``(c, 2)`` of the contour points with stencils ``indices``, ``weights`` (c, 4) on ``ref``."""
    return np.einsum("cj,cjd->cd", np.asarray(weights, dtype=np.float64), ref[np.asarray(indices, dtype=np.int64)])


def split_edges(tris, segments):
    """Split every triangle on edge ``(a, b)`` at vertex ``v`` for each ``(a, b, v)``, keeping orientation."""
    tris = [list(map(int, t)) for t in tris]
    for a, b, v in segments:
        out, hits = [], 0
        for t in tris:
            for j in range(3):
                if {t[j], t[(j + 1) % 3]} == {a, b}:
                    out += [[t[j], v, t[(j + 2) % 3]], [v, t[(j + 1) % 3], t[(j + 2) % 3]]]
                    hits += 1
                    break
            else:
                out.append(t)
        assert hits in (1, 2), f"contour segment {a}-{b} is an edge of {hits} triangles"
        tris = out
    return np.array(tris, dtype=np.int64)


def insert_contour_points(poly, segments):
    """The closed polygon ``poly`` with each segment's contour point inserted between its two points."""
    poly = [int(i) for i in poly]
    out = []
    for k, a in enumerate(poly):
        b = poly[(k + 1) % len(poly)]
        out += [a] + [v for x, y, v in segments if {x, y} == {a, b}]
    return out


def finish_layout(name, point_names, ref, *, skin, outline, region_polys, teeth_points, natural, sets,
                  subsets, stable, pose, mirror, pose_fallback=(), vertex_ids=None, correspondences=None, notice=None,
                  extra_constraints=(), derived=None, collapsible_pairs=(), collapsible_sets=(), layers=None,
                  contours=(), region_points=None):
    """Triangulate, compute region points and checks; return the JSON dict.

    ``layers`` maps a region name to ``{"anchors": [...]}`` (plus
    ``"lower_anchors"`` and ``"split"`` for two pieces): the region is drawn as
    a layer moved rigidly by those points (see ``usdexpr.core.layers``).

    ``contours`` are open polylines of layout points along natural contours
    whose every segment is a constraint edge (see :func:`contour_stencils`):
    each segment gets a contour point, which splits the triangles on both
    sides of it and joins every region polygon that runs along it.

    ``region_points`` maps a region name to the names of other regions whose
    points its convex weights (its QP) also range over.
    """
    n = len(point_names)
    marg = margin_points(ref, outline, MARGIN_SCALE)
    allp = np.concatenate([ref, marg])
    ring = np.arange(n, n + len(outline))
    constraints = []
    # constraint edges: the natural contours (eye openings, lip lines: region polygons bordered by
    # natural edges) and the outline. Blended region boundaries are not forced into the warp: there
    # Delaunay's better-shaped triangles fold less (a forced edge from the mouth corner to the chin
    # made a sliver that folded with every lip stretch).
    for rname, poly in region_polys.items():
        if rname in ("mouth", "teeth") or rname.startswith("eye_"):
            constraints += polygon_edges(poly)
    constraints += polygon_edges(outline)
    constraints += list(extra_constraints)
    # margin ring edges keep the outer boundary convex-free of crossings
    constraints += polygon_edges(ring)
    verts = np.concatenate([np.asarray(skin), ring])
    tris = constrained_triangulation(allp, verts, sorted(set(constraints)), ring)
    areas = signed_areas(allp, tris)
    # make every triangle have the same orientation (positive area in image terms)
    flip = areas < 0
    tris[flip] = tris[flip][:, [0, 2, 1]]
    areas = signed_areas(allp, tris)
    assert (areas > 0).all()
    segments, idx_w = contour_stencils(contours)
    if segments:
        cpts = contour_positions(ref, [i for i, _ in idx_w], [w for _, w in idx_w])
        first = len(allp)
        allp = np.concatenate([allp, cpts])
        segments = [(a, b, first + j) for j, (a, b) in enumerate(segments)]
        tris = split_edges(tris, segments)
        region_polys = {k: insert_contour_points(v, segments) for k, v in region_polys.items()}
        # a set of points that may collapse together takes the contour points between two of its points
        collapsible_sets = [list(c) + [v for a, b, v in segments if a in set(c) and b in set(c)]
                            for c in collapsible_sets]
        areas = signed_areas(allp, tris)
        assert (areas > 0).all(), "a contour point folds a triangle on the reference shape"
    regions = []
    teeth_name = next(k for k, v in region_polys.items() if k == "teeth")
    poly_area = {k: abs(polygon_area(allp[v])) for k, v in region_polys.items()}
    for rname, poly in region_polys.items():
        inside = points_in_polygon(ref, allp[poly])
        inside[[i for i in poly if i < n]] = True
        # a point strictly inside a smaller nested polygon belongs to that one, not to this one
        for other, opoly in region_polys.items():
            if other == rname or poly_area[other] >= poly_area[rname]:
                continue
            inner = points_in_polygon(ref, allp[opoly])
            inner[[i for i in opoly if i < n]] = False
            inside &= ~inner
        teeth_mask = np.zeros(n, bool)
        teeth_mask[teeth_points] = True
        if rname == teeth_name:
            inside |= teeth_mask
        else:
            inside &= ~teeth_mask
        regions.append({"name": rname, "polygon": [int(i) for i in poly],
                        "points": np.flatnonzero(inside).tolist(), "teeth": rname == teeth_name})
        if layers and rname in layers:
            for key, val in layers[rname].items():
                regions[-1][key] = [int(i) for i in val]
    if region_points:
        by_name = {r["name"]: r for r in regions}
        for rname, others in region_points.items():
            more = set(by_name[rname]["points"]).union(*(by_name[o]["points"] for o in others))
            by_name[rname]["points"] = sorted(int(i) for i in more)
    # collapsible triangles: all vertices on one closed natural contour (eye openings, mouth opening)
    collapsible = []
    loops = [set(region_polys[r]) for r in region_polys if r.startswith("eye_")] + [set(region_polys[teeth_name])]
    loops += [set(int(i) for i in c) for c in collapsible_sets]
    for ti, t in enumerate(tris):
        tset = set(t.tolist())
        if any(tset <= lp for lp in loops) or any(set(pr) <= tset for pr in collapsible_pairs):
            collapsible.append(ti)
    out = {
        "name": name,
        "notice": notice,
        "design_size": list(DESIGN_SIZE),
        "point_names": list(point_names),
        "vertex_ids": None if vertex_ids is None else [int(v) for v in vertex_ids],
        "reference": np.round(ref, 4).tolist(),
        "triangles": tris.tolist(),
        "collapsible": collapsible,
        "margin_outline": [int(i) for i in outline],
        "margin_scale": MARGIN_SCALE,
        "regions": regions,
        "natural_edges": [list(p) for p in natural],
        "feature_sets": [{"name": k, "level": lv, "points": sorted(set(int(i) for i in pts))}
                         for k, (lv, pts) in sets.items()],
        "subsets": {k: [int(i) for i in v] for k, v in subsets.items()},
        "outline": [int(i) for i in outline],
        "stable": [int(i) for i in stable],
        "pose": [int(i) for i in pose],
        "pose_fallback": [int(i) for i in pose_fallback],
        "mirror": [int(i) for i in mirror],
        "correspondences": correspondences or {},
    }
    if derived is not None:
        out["derived"] = derived
    if idx_w:
        out["contour_points"] = {"indices": [list(map(int, i)) for i, _ in idx_w],
                                 "weights": [[float(x) for x in w] for _, w in idx_w]}
    check_layout(out, ref)
    return out


def check_layout(d, ref):
    """Structural checks that make_layouts refuses to ship without."""
    n = len(d["point_names"])
    levels = [s["level"] for s in d["feature_sets"]]
    assert levels.count(0) == 1 and levels.count(1) == 4 and levels.count(2) == 16, levels
    sets = d["feature_sets"]
    for s in sets:
        if s["level"] == 2:
            assert any(set(s["points"]) & set(t["points"]) for t in sets if t["level"] == 1), s["name"]
        if s["level"] == 1:
            assert any(set(s["points"]) & set(t["points"]) for t in sets if t["level"] == 0), s["name"]
    covered = set().union(*(s["points"] for s in sets))
    assert covered == set(range(n)), sorted(set(range(n)) - covered)
    assert len(d["regions"]) >= 2
    names = {r["name"] for r in d["regions"]}
    for a, b in d["natural_edges"]:
        assert a in names and b in names, (a, b)
    for r in d["regions"]:
        assert {i for i in r["polygon"] if i < n} <= set(r["points"]) or r["teeth"], r["name"]


# ---------------------------------------------------------------- ict134

#: The natural contours of the iBUG points that the warp follows as curves (contour points):
#: each eye's upper and lower lid line, corner to corner; their chords cut off the corners of the
#: eye openings. The inner lip keeps its chords: ICT's inner-lip vertices are not on the visible
#: lip edge, and contour points there make the sample's mouth and teeth worse.
IBUG_CONTOURS = ([36, 37, 38, 39], [39, 40, 41, 36], [42, 43, 44, 45], [45, 46, 47, 42])


def ict134(model_path):
    d = np.load(model_path)
    spec = json.loads((LAYOUT_DIR / "ict134_points.json").read_text())
    names = [p["name"] for p in spec["points"]]
    vid = np.array([p["vertex"] for p in spec["points"]])
    ex = list(d["expression_names"])
    verts = d["neutral"].astype(np.float64) + 0.5 * d["expression_deltas"][ex.index("jawOpen")]
    xy = verts[vid, :2]
    ref = design_frame(xy)
    n = len(names)
    idx = {nm: i for i, nm in enumerate(names)}
    teeth = [i for i, nm in enumerate(names) if nm.startswith(("teeth_", "gum_", "tongue"))]
    skin = [i for i in range(n) if i not in teeth]
    # Points within 2% of the face width of the outline (jaw_cheek_r/l, cheek_2_r/l) are left out of
    # the warp: the outline passes over them with a turn of the head or a jaw movement, and every
    # triangle between them and the outline folds. They still drive regions and PCA.
    outline_tmp = [*range(17), idx["temple_l"], idx["hairline_2_l"], idx["hairline_1_l"], idx["hairline_c"],
                   idx["hairline_1_r"], idx["hairline_2_r"], idx["temple_r"]]
    near = near_outline(ref, outline_tmp, 0.02)
    # Likewise points within 4.5% of the face width of the outer lip line (philtrum_r/l, mentolabial_*):
    # lip movements (pucker, funnel, lower lip down) push the lip line over them.
    near |= near_outline(ref, list(range(48, 60)), 0.045, width_of=outline_tmp) - set(range(48, 68))
    warp_skin = [i for i in skin if i not in near]
    groups = [np.array(skin), np.array(teeth)]
    mirror = mirror_map(ref, groups)

    def I(*ns):
        return [idx[x] if isinstance(x, str) else x for x in ns]

    outline = I(*range(17), "temple_l", "hairline_2_l", "hairline_1_l", "hairline_c", "hairline_1_r",
                "hairline_2_r", "temple_r")
    # right-side regions (subject's right = image left); the left ones are their mirrors
    brow_r = I(17, 18, 19, 20, 21, "procerus_r", "nose_bridge_side_r", 39, 38, 37, 36)
    eye_r = I(36, 37, 38, 39, 40, 41)
    undereye_r = I(36, 41, 40, 39, "nose_bridge_side_r", "nose_side_r", "cheek_1_r", 1, 0, "temple_r", 17)
    # the cheek/chin boundary leaves the mouth corner medially (via the mentolabial point): the lower
    # end of the nasolabial fold and the marionette lines run down and out from the corner
    cheek_r = I(1, "cheek_1_r", "nose_side_r", 31, "philtrum_r", 50, 49, 48, "mentolabial_r", "chin_r", 6, 5, 4, 3, 2)
    # The forehead is split at the midline: the frontalis has a left and a right belly, and one brow can
    # rise alone (skeptical); the leave-one-out over the sample's face examples (tools/measure_locality.py)
    # gains by it, while splitting the chin, the nose, the mouth or the cheeks likewise gains nothing.
    forehead_r = I("temple_r", 17, 18, 19, 20, 21, "glabella", "forehead_c", "hairline_c", "hairline_1_r",
                   "hairline_2_r")
    regions = {
        "forehead_r": forehead_r, "forehead_l": mirror_list(forehead_r, mirror),
        "brow_r": brow_r, "brow_l": mirror_list(brow_r, mirror),
        "glabella": I(21, "glabella", 22, "procerus_l", "nose_bridge_side_l", 27, "nose_bridge_side_r", "procerus_r"),
        "eye_r": eye_r, "eye_l": mirror_list(eye_r, mirror),
        "undereye_r": undereye_r, "undereye_l": mirror_list(undereye_r, mirror),
        "nose": I("nose_bridge_side_r", 27, "nose_bridge_side_l", "nose_side_l", 35, "philtrum_l", 52, 51, 50,
                  "philtrum_r", 31, "nose_side_r"),
        "cheek_r": cheek_r, "cheek_l": mirror_list(cheek_r, mirror),
        "mouth": list(range(48, 60)),
        "chin": I(48, 59, 58, 57, 56, 55, 54, "mentolabial_l", "chin_l", 10, 9, 8, 7, 6, "chin_r", "mentolabial_r"),
        "teeth": list(range(60, 68)),
    }
    natural = [("eye_r", "brow_r"), ("eye_r", "undereye_r"), ("eye_l", "brow_l"), ("eye_l", "undereye_l"),
               ("mouth", "nose"), ("mouth", "cheek_r"), ("mouth", "cheek_l"), ("mouth", "chin"),
               ("mouth", "teeth")]

    def both(lst):
        return sorted(set(lst) | {int(mirror[i]) for i in lst})

    eye_region_r = I(17, 18, 19, 20, 21, *range(36, 42), "procerus_r", "nose_bridge_side_r", "crowsfeet_1_r",
                     "crowsfeet_2_r", "undereye_1_r", "undereye_2_r", "temple_r", 0)
    lower_lid_r = I(36, 39, 40, 41, "undereye_1_r", "undereye_2_r", "crowsfeet_1_r", "crowsfeet_2_r")
    nasolabial_r = I("nasolabial_1_r", "nasolabial_2_r", "nasolabial_3_r", "nasolabial_4_r", "cheek_3_r",
                     "cheek_1_r", "cheek_2_r", 31, 48)
    sets = {
        "face": (0, skin),
        "eye_region_r": (1, eye_region_r),
        "eye_region_l": (1, [int(mirror[i]) for i in eye_region_r]),
        "nose_region": (1, I(*range(27, 36), "glabella", "nose_side_r", "nose_side_l", "nose_bridge_side_r",
                             "nose_bridge_side_l", "nasolabial_1_r", "nasolabial_1_l", "philtrum_r", "philtrum_l")),
        "mouth_region": (1, I(*range(48, 68), *range(5, 12), *(idx[nm] for nm in names if nm.startswith(
            ("nasolabial_", "chin", "mentolabial", "jaw_cheek", "philtrum"))))),
        "forehead": (2, I(*range(17, 27), *(idx[nm] for nm in names if nm.startswith(
            ("hairline", "forehead", "temple"))), "glabella")),
        "brow_r": (2, I(17, 18, 19, 20, 21, "procerus_r")),
        "brow_l": (2, I(22, 23, 24, 25, 26, "procerus_l")),
        "glabella": (2, I(21, 22, "glabella", "procerus_r", "procerus_l", 27, 28, 29, "nose_bridge_side_r",
                          "nose_bridge_side_l")),
        "upper_lid_r": (2, I(36, 37, 38, 39)),
        "upper_lid_l": (2, I(42, 43, 44, 45)),
        "lower_lid_r": (2, lower_lid_r),
        "lower_lid_l": (2, [int(mirror[i]) for i in lower_lid_r]),
        "nose_wing": (2, I(30, 31, 32, 33, 34, 35, "nose_side_r", "nose_side_l", "nasolabial_1_r", "nasolabial_1_l")),
        "nasolabial_r": (2, nasolabial_r),
        "nasolabial_l": (2, [int(mirror[i]) for i in nasolabial_r]),
        "upper_lip": (2, I(*range(48, 55), 60, 61, 62, 63, 64, "philtrum_r", "philtrum_l")),
        "lower_lip": (2, I(54, 55, 56, 57, 58, 59, 48, 60, 64, 65, 66, 67, "mentolabial_c", "mentolabial_r",
                           "mentolabial_l")),
        "chin": (2, I(*range(5, 12), "chin_c", "chin_r", "chin_l", "mentolabial_c", "mentolabial_r",
                      "mentolabial_l", "jaw_cheek_r", "jaw_cheek_l", 57)),
        "teeth": (2, [*range(60, 68), *teeth]),
        "jaw": (2, I(*range(17), "temple_r", "temple_l", *(idx[nm] for nm in names if nm.startswith("cheek_")),
                     "jaw_cheek_r", "jaw_cheek_l")),
    }
    subsets = {"track17": TRACK17, "interior27": INTERIOR27, "track40": TRACK40,
               "ibug68": list(range(68)), "skin": skin, "teeth": teeth}
    # Points that stay put under expressions: the hairline, the temples and the eye corners. Not the jaw's
    # top ends (a cheek puff pushes them out), the lower nose (a sneer lifts it) nor the top of the nose
    # bridge (a brow raise lifts it; it moves several times more over the training expressions than the
    # points kept): with them the similarity takes expression for head motion.
    stable = I(36, 39, 42, 45, "hairline_c", "hairline_1_r", "hairline_1_l",
               "hairline_2_r", "hairline_2_l", "temple_r", "temple_l")
    pose = I("hairline_c", "hairline_1_r", "hairline_1_l", "hairline_2_r", "hairline_2_l", 39, 42)
    # A tracker without the hairline (ibug68, track40) leaves the eye corners, nearly one line: the top of
    # the nose bridge gives the pose its depth.
    pose_fallback = I(27, 28)
    return finish_layout(
        "ict134", names, ref, skin=warp_skin, outline=outline, region_polys=regions, teeth_points=teeth,
        natural=natural, sets=sets, subsets=subsets, stable=stable, pose=pose, pose_fallback=pose_fallback,
        mirror=mirror,
        vertex_ids=vid, correspondences={"ibug68": {"indices": list(range(68))},
                                         "mediapipe478": mediapipe478_correspondence(model_path)},
        notice=ICT_NOTICE, collapsible_pairs=[(48, 60), (54, 64)], collapsible_sets=[range(48, 68)],
        contours=IBUG_CONTOURS,
        # the upper teeth move with the skull, the lower teeth and the tongue with the jaw, split at the
        # upper incisal edge; the eyeballs move with the skull (eye_layers).
        layers={"teeth": {"anchors": I("teeth_upper_c", "teeth_upper_1_r", "teeth_upper_1_l", "teeth_upper_2_r",
                                       "teeth_upper_2_l", "gum_upper_r", "gum_upper_l"),
                          "lower_anchors": I("teeth_lower_c", "teeth_lower_1_r", "teeth_lower_1_l",
                                             "teeth_lower_2_r", "teeth_lower_2_l", "gum_lower_r", "gum_lower_l",
                                             "tongue_tip"),
                          "split": I("teeth_upper_2_r", "teeth_upper_1_r", "teeth_upper_c", "teeth_upper_1_l",
                                     "teeth_upper_2_l")},
                **eye_layers(pose)})


def eye_layers(pose):
    """The eye openings as layers moved by the skull: ``{"eye_r": {"anchors": pose}, "eye_l": ...}``.

    The eyeball is a rigid body behind the lids, like the teeth. Carried by
    the lids' triangulation instead, every example's iris lands somewhere else
    in the standard image (a squint pulls it up, a wide eye down), is
    stretched with the opening, and a combination of examples ghosts it. Drawn
    as a layer mapped by the pose points (the points the head pose is solved
    from, which move with the skull: the hairline and the inner eye corners),
    every example's eyeball lands on the same pixels of the standard image,
    round, behind the target's opening. The pose points, not the stable
    points: those add the outer eye corners, which move with a squint, and the
    temples. Gaze is not in these layouts' points: an eyeball keeps the gaze
    of the examples it is composited from.
    """
    return {"eye_r": {"anchors": list(pose)}, "eye_l": {"anchors": list(pose)}}


def design_frame(xy):
    """Map model x (right), y (up) into the 600x800 design image, y down, face centred."""
    w, h = DESIGN_SIZE
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    s = 0.72 * h / (hi[1] - lo[1])
    c = (lo + hi) / 2
    return np.stack([w / 2 + s * (xy[:, 0] - c[0]), h / 2 - s * (xy[:, 1] - c[1])], axis=1)


# ---------------------------------------------------------------- ibug68

IBUG_DERIVED = ["hairline_c", "hairline_1_r", "hairline_1_l", "hairline_2_r", "hairline_2_l", "forehead_c",
                "forehead_1_r", "forehead_1_l", "forehead_2_r", "forehead_2_l", "temple_r", "temple_l"]


def ibug68(model_path):
    """The 68 iBUG points plus 12 derived forehead points (hairline, forehead, temples).

    Derivation rule (``derived`` in the JSON, applied by ``usdexpr.io.layouts.complete_points``):
    anchor = midpoint of the inner eye corners (39, 42); u = mean of the four eye corners minus the
    mean of the nose base (31-35); v = u turned by 90 degrees; each derived point is
    anchor + a u + b v, with (a, b) fitted exactly on the ICT neutral (the ict134 reference).
    """
    ict = ict134(model_path)
    ref_all = np.array(ict["reference"])
    names_all = ict["point_names"]
    sel = list(range(68)) + [names_all.index(nm) for nm in IBUG_DERIVED]
    names = [names_all[i] for i in sel]
    ref = ref_all[sel]
    vid = [ict["vertex_ids"][i] for i in sel]
    anchor, top, bottom = [39, 42], [36, 39, 42, 45], [31, 32, 33, 34, 35]
    a0 = ref[anchor].mean(axis=0)
    u = ref[top].mean(axis=0) - ref[bottom].mean(axis=0)
    v = np.array([-u[1], u[0]])
    M = np.stack([u, v], axis=1)
    coef = [np.linalg.solve(M, ref[68 + j] - a0).round(6).tolist() for j in range(len(IBUG_DERIVED))]
    derived = {"given": 68, "anchor": anchor, "top": top, "bottom": bottom, "coefficients": coef,
               "names": IBUG_DERIVED,
               "rule": "anchor + a*u + b*v; anchor = mean(points[anchor]), u = mean(points[top]) - "
                       "mean(points[bottom]), v = (-u_y, u_x); (a, b) = coefficients[j]"}
    # rebuild the reference's derived rows from the rounded rule so that loading reproduces it exactly
    sys.path.insert(0, str(ROOT))
    from usdexpr.io.layouts import derive_points

    ref[68:] = derive_points(derived, ref[:68])
    idx = {nm: i for i, nm in enumerate(names)}
    mirror = mirror_map(ref)

    def I(*ns):
        return [idx[x] if isinstance(x, str) else x for x in ns]

    outline = I(*range(17), "temple_l", "hairline_2_l", "hairline_1_l", "hairline_c", "hairline_1_r",
                "hairline_2_r", "temple_r")
    brow_r = [17, 18, 19, 20, 21, 39, 38, 37, 36]
    eye_r = [36, 37, 38, 39, 40, 41]
    undereye_r = I(36, 41, 40, 39, 31, 1, 0, "temple_r", 17)
    cheek_r = [1, 31, 50, 49, 48, 6, 5, 4, 3, 2]
    regions = {
        "forehead": I("temple_r", 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, "temple_l", "hairline_2_l",
                      "hairline_1_l", "hairline_c", "hairline_1_r", "hairline_2_r"),
        "brow_r": brow_r, "brow_l": mirror_list(brow_r, mirror),
        "glabella": [21, 22, 42, 27, 39],
        "eye_r": eye_r, "eye_l": mirror_list(eye_r, mirror),
        "undereye_r": undereye_r, "undereye_l": mirror_list(undereye_r, mirror),
        "nose": [39, 27, 42, 35, 52, 51, 50, 31],
        "cheek_r": cheek_r, "cheek_l": mirror_list(cheek_r, mirror),
        "mouth": list(range(48, 60)),
        "chin": [48, 59, 58, 57, 56, 55, 54, 10, 9, 8, 7, 6],
        "teeth": list(range(60, 68)),
    }
    natural = [("eye_r", "brow_r"), ("eye_r", "undereye_r"), ("eye_l", "brow_l"), ("eye_l", "undereye_l"),
               ("mouth", "nose"), ("mouth", "cheek_r"), ("mouth", "cheek_l"), ("mouth", "chin"),
               ("mouth", "teeth")]
    sets = {
        "face": (0, list(range(len(names)))),
        "eye_region_r": (1, [17, 18, 19, 20, 21, *range(36, 42), 27]),
        "eye_region_l": (1, [22, 23, 24, 25, 26, *range(42, 48), 27]),
        "nose_region": (1, [*range(27, 36), 39, 42]),
        "mouth_region": (1, [*range(48, 68), *range(5, 12), 31, 33, 35]),
        "forehead": (2, [*range(17, 27), *range(68, 80)]),
        "brow_r": (2, [17, 18, 19, 20, 21]),
        "brow_l": (2, [22, 23, 24, 25, 26]),
        "glabella": (2, [21, 22, 27, 39, 42]),
        "upper_lid_r": (2, [36, 37, 38, 39]),
        "upper_lid_l": (2, [42, 43, 44, 45]),
        "lower_lid_r": (2, [36, 39, 40, 41]),
        "lower_lid_l": (2, [42, 45, 46, 47]),
        "nose_bridge": (2, [27, 28, 29, 30]),
        "nose_wing": (2, [30, 31, 32, 33, 34, 35]),
        "upper_lip": (2, [*range(48, 55), 60, 61, 62, 63, 64]),
        "lower_lip": (2, [54, 55, 56, 57, 58, 59, 48, 60, 64, 65, 66, 67]),
        "chin": (2, [*range(5, 12), 57]),
        "jaw_r": (2, [0, 1, 2, 3, 4, 5]),
        "jaw_l": (2, [11, 12, 13, 14, 15, 16]),
        "inner_mouth": (2, list(range(60, 68))),
    }
    subsets = {"track17": TRACK17, "interior27": INTERIOR27, "track40": TRACK40, "ibug68": list(range(68)),
               "skin": list(range(len(names))), "teeth": []}
    stable = [0, 16, 27, 28, 29, 30, 36, 39, 42, 45]
    pose = I("hairline_c", "hairline_1_r", "hairline_1_l", "hairline_2_r", "hairline_2_l", 39, 42)
    return finish_layout(
        "ibug68", names, ref, skin=list(range(len(names))), outline=outline, region_polys=regions,
        teeth_points=[], natural=natural, sets=sets, subsets=subsets, stable=stable, pose=pose, mirror=mirror,
        vertex_ids=vid, correspondences={"ibug68": {"indices": list(range(68))}}, notice=ICT_NOTICE,
        derived=derived, collapsible_pairs=[(48, 60), (54, 64)], collapsible_sets=[range(48, 68)],
        contours=IBUG_CONTOURS,
        layers=eye_layers(pose))


# ---------------------------------------------------------------- mediapipe478

MP_NOTICE = ("Derived from MediaPipe's canonical_face_model.obj (github.com/google/mediapipe, "
             "mediapipe/modules/face_geometry/data), Copyright 2020 The MediaPipe Authors, licensed under the "
             "Apache License, Version 2.0 (http://www.apache.org/licenses/LICENSE-2.0). Only the vertex "
             "positions (projected to 2D) are used; the triangulation is re-derived. Distributed on an \"AS IS\" "
             "BASIS, WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND.")

MP_LOOPS = {
    "oval": [10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400, 377, 152, 148,
             176, 149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109],
    "lips_outer": [61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 409, 270, 269, 267, 0, 37, 39, 40, 185],
    "lips_inner": [78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 415, 310, 311, 312, 13, 82, 81, 80, 191],
    "eye_r": [33, 7, 163, 144, 145, 153, 154, 155, 133, 173, 157, 158, 159, 160, 161, 246],
    "eye_l": [263, 249, 390, 373, 374, 380, 381, 382, 362, 398, 384, 385, 386, 387, 388, 466],
}
# ict134 point -> MediaPipe landmark, for mapping the ict134 region design onto the canonical face
MP_FROM_ICT = {36: 33, 39: 133, 42: 362, 45: 263, 30: 1, 33: 2, 48: 61, 54: 291, 51: 0, 57: 17, 8: 152,
               68: 10, 0: 234, 16: 454, 27: 168, 19: 105, 24: 334}


#: Warp vertices of mediapipe478 away from the contour loops: at least this fraction of the face
#: width apart (the canonical mesh's 468 points are 1-2% apart, their triangles slivers that
#: fold with any tracker jitter), and no nearer than MP_SILHOUETTE_BAND to the face oval (the
#: points behind the cheek's silhouette press over it when the head turns a few degrees).
#: Measured by tools/measure_real_synthesis.py (folds and face PSNR on real tracks).
MP_WARP_SPACING = 0.08
MP_SILHOUETTE_BAND = 0.09


def polyline_distance(pts, poly):
    """Distance of each of ``pts`` (k, 2) to the closed polygon ``poly`` (m, 2)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(((pts[:, None] - a[None]) * ab[None]).sum(2) / (ab * ab).sum(1)[None], 0, 1)
    return np.linalg.norm(a[None] + t[..., None] * ab[None] - pts[:, None], axis=2).min(axis=1)


def warp_vertices(ref, fixed, candidates, outline, spacing, band):
    """The fixed points plus candidates chosen by farthest-point sampling, ascending.

    Candidates nearer than ``band`` (a fraction of the face width) to the
    ``outline`` polygon are left out; the rest are added farthest first from
    the chosen ones while the farthest is at least ``spacing`` of the face
    width away, so the warp's triangles are about that size and none is a
    sliver of neighbouring mesh points. Ties go to the lower index.
    """
    width = np.ptp(ref[outline, 0])
    cand = np.array([c for c in candidates if c not in set(fixed)], dtype=np.int64)
    cand = cand[polyline_distance(ref[cand], ref[outline]) >= band * width]
    chosen = list(fixed)
    d = np.linalg.norm(ref[cand][:, None] - ref[chosen][None], axis=2).min(axis=1)
    while len(cand):
        k = int(np.argmax(d))
        if d[k] < spacing * width:
            break
        chosen.append(int(cand[k]))
        d = np.minimum(d, np.linalg.norm(ref[cand] - ref[cand[k]], axis=1))
    return sorted(set(int(i) for i in chosen))


def read_obj(path):
    verts, faces = [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    return np.array(verts), np.array(faces)


def boundary_loops(tris):
    """Closed boundary loops (lists of vertex ids) of a triangle set, longest first."""
    from collections import Counter

    count = Counter()
    directed = {}
    for t in tris:
        for k in range(3):
            a, b = int(t[k]), int(t[(k + 1) % 3])
            count[tuple(sorted((a, b)))] += 1
            directed[(a, b)] = True
    nxt = {}
    for (a, b) in directed:
        if count[tuple(sorted((a, b)))] == 1:
            nxt.setdefault(a, []).append(b)
    loops, used = [], set()
    for start in list(nxt):
        for first in nxt[start]:
            if (start, first) in used:
                continue
            loop, a, b = [start], start, first
            while (a, b) not in used:
                used.add((a, b))
                if b == start:
                    break
                loop.append(b)
                a, b = b, nxt[b][0] if len(nxt[b]) == 1 else next(x for x in nxt[b] if (b, x) not in used)
            loops.append(loop)
    return sorted(loops, key=len, reverse=True)


def mediapipe478(model_path, obj_path):
    verts, faces = read_obj(obj_path)
    n_mesh = len(verts)
    xy = verts[:, :2]
    # iris points 468-477 (refine_landmarks): centre then four around, right eye then left, placed on the
    # canonical eye: centre = eye contour mean, radius = 0.45 of the eye opening height
    iris = []
    for loop in (MP_LOOPS["eye_r"], MP_LOOPS["eye_l"]):
        c = xy[loop].mean(axis=0)
        r = 0.45 * (xy[loop, 1].max() - xy[loop, 1].min())
        iris += [c, c + (r, 0), c + (0, r), c - (r, 0), c - (0, r)]
    ref = design_frame(np.concatenate([xy, np.array(iris)]))
    n = len(ref)
    names = [f"mp_{i:03d}" for i in range(n_mesh)] + [f"iris_r_{k}" for k in range(5)] + [
        f"iris_l_{k}" for k in range(5)]
    iris_idx = list(range(n_mesh, n))
    mirror = mirror_map(ref, [np.arange(n_mesh), np.array(iris_idx[:1] + iris_idx[5:6]),
                              np.array(iris_idx[1:5] + iris_idx[6:])])
    outline = MP_LOOPS["oval"][::-1] if polygon_area(ref[MP_LOOPS["oval"]]) < 0 else MP_LOOPS["oval"]
    # pass 1: constrained triangulation of the mesh points with the contour loops
    marg = margin_points(ref, outline, MARGIN_SCALE)
    allp = np.concatenate([ref, marg])
    ring = np.arange(n, n + len(outline))
    cons = []
    for loop in MP_LOOPS.values():
        cons += polygon_edges(loop)
    cons += polygon_edges(ring)
    verts_w = np.concatenate([np.arange(n_mesh), ring])
    tris = constrained_triangulation(allp, verts_w, sorted(set(cons)), ring)
    face_tris = tris[(tris < n).all(axis=1)]
    # classify triangles by the ict134 region design mapped onto this face (affine fit on landmarks)
    ict = ict134(model_path)
    ict_ref = np.array(ict["reference"])
    src = np.array([ict_ref[i] for i in MP_FROM_ICT])
    dst = np.array([ref[j] for j in MP_FROM_ICT.values()])
    A = np.linalg.lstsq(np.c_[src, np.ones(len(src))], dst, rcond=None)[0]
    mapped = np.c_[ict_ref, np.ones(len(ict_ref))] @ A
    ict_regions = [r["name"] for r in ict["regions"]]
    # the design's polygons over its own points (without its contour points: the exact contours follow)
    ict_poly = {r["name"]: [i for i in r["polygon"] if i < len(ict_ref)] for r in ict["regions"]}
    order = sorted(ict["regions"], key=lambda r: -abs(polygon_area(mapped[ict_poly[r["name"]]])))
    cent = ref[face_tris].mean(axis=1)
    label = np.full(len(face_tris), -1)
    for r in order:
        label[points_in_polygon(cent, mapped[ict_poly[r["name"]]])] = ict_regions.index(r["name"])
    # exact natural contours: eyes, lips, mouth opening
    for loop, rname in ((MP_LOOPS["eye_r"], "eye_r"), (MP_LOOPS["eye_l"], "eye_l"),
                        (MP_LOOPS["lips_outer"], "mouth")):
        inside = points_in_polygon(cent, ref[loop])
        label[inside] = ict_regions.index(rname)
        label[(label == ict_regions.index(rname)) & ~inside] = -1
    inside = points_in_polygon(cent, ref[MP_LOOPS["lips_inner"]])
    label[inside] = ict_regions.index("teeth")
    label[(label == ict_regions.index("teeth")) & ~inside] = -1
    # unlabelled triangles (outside the mapped design) take their neighbours' region
    edge_tris = {}
    for ti, t in enumerate(face_tris):
        for k in range(3):
            edge_tris.setdefault(tuple(sorted((int(t[k]), int(t[(k + 1) % 3])))), []).append(ti)
    natural_loops = {ict_regions.index(x) for x in ("eye_r", "eye_l", "mouth", "teeth")}

    def neighbours(ti):
        t = face_tris[ti]
        out = []
        for k in range(3):
            for tj in edge_tris[tuple(sorted((int(t[k]), int(t[(k + 1) % 3]))))]:
                if tj != ti:
                    out.append(tj)
        return out

    for _ in range(50):
        todo = np.flatnonzero(label < 0)
        if not len(todo):
            break
        for ti in todo:
            cand = [label[tj] for tj in neighbours(ti) if label[tj] >= 0 and label[tj] not in natural_loops]
            if cand:
                label[ti] = max(set(cand), key=cand.count)
    # keep one connected piece per region: smaller pieces join their neighbours
    for _ in range(5):
        changed = False
        for rid in set(label.tolist()):
            members = set(np.flatnonzero(label == rid).tolist())
            pieces = []
            while members:
                stack = [members.pop()]
                piece = set(stack)
                while stack:
                    for tj in neighbours(stack.pop()):
                        if tj in members:
                            members.discard(tj)
                            piece.add(tj)
                            stack.append(tj)
                pieces.append(piece)
            pieces.sort(key=len, reverse=True)
            for piece in pieces[1:]:
                for ti in piece:
                    cand = [label[tj] for tj in neighbours(ti) if label[tj] != rid and label[tj] not in natural_loops]
                    if cand:
                        label[ti] = max(set(cand), key=cand.count)
                        changed = True
        if not changed:
            break
    regions = {}
    for rid, rname in enumerate(ict_regions):
        sel = face_tris[label == rid]
        if rname == "mouth":
            regions[rname] = list(MP_LOOPS["lips_outer"])
            continue
        if not len(sel):
            raise RuntimeError(f"mediapipe478: region {rname} got no triangles")
        loop = boundary_loops(sel)[0]
        if polygon_area(ref[loop]) * polygon_area(ref[outline]) < 0:
            loop = loop[::-1]
        regions[rname] = [int(i) for i in loop]
    natural = [tuple(p) for p in ict["natural_edges"]]

    def pts(*rnames):
        out = set()
        for rn in rnames:
            poly = ref[regions[rn]]
            inside = points_in_polygon(ref, poly)
            out |= set(np.flatnonzero(inside).tolist()) | set(regions[rn])
        return sorted(out)

    lower = [i for i in MP_LOOPS["lips_outer"] if ref[i, 1] >= ref[[61, 291], 1].mean()]
    upper = [i for i in MP_LOOPS["lips_outer"] if ref[i, 1] <= ref[[61, 291], 1].mean()]
    inner_lo = [i for i in MP_LOOPS["lips_inner"] if ref[i, 1] >= ref[[78, 308], 1].mean()]
    inner_up = [i for i in MP_LOOPS["lips_inner"] if ref[i, 1] <= ref[[78, 308], 1].mean()]
    sets = {
        "face": (0, list(range(n))),
        "eye_region_r": (1, pts("brow_r", "eye_r", "undereye_r")),
        "eye_region_l": (1, pts("brow_l", "eye_l", "undereye_l")),
        "nose_region": (1, pts("nose", "glabella")),
        "mouth_region": (1, pts("mouth", "teeth", "chin")),
        "forehead": (2, pts("forehead_r", "forehead_l")),
        "brow_r": (2, pts("brow_r")), "brow_l": (2, pts("brow_l")),
        "glabella": (2, pts("glabella")),
        "eye_r": (2, pts("eye_r")), "eye_l": (2, pts("eye_l")),
        "undereye_r": (2, pts("undereye_r")), "undereye_l": (2, pts("undereye_l")),
        "nose": (2, pts("nose")),
        "cheek_r": (2, pts("cheek_r")), "cheek_l": (2, pts("cheek_l")),
        "upper_lip": (2, sorted(set(upper) | set(inner_up))),
        "lower_lip": (2, sorted(set(lower) | set(inner_lo))),
        "chin": (2, pts("chin")),
        "inner_mouth": (2, list(MP_LOOPS["lips_inner"])),
        "oval": (2, list(MP_LOOPS["oval"])),
    }
    contours = sorted(set().union(*(set(v) for v in MP_LOOPS.values())))
    # the warp: the contour loops, and interior points spaced out, none just inside the silhouette
    skin = warp_vertices(ref, contours, range(n_mesh), outline, MP_WARP_SPACING, MP_SILHOUETTE_BAND)
    subsets = {"contours": contours, "iris": iris_idx, "skin": list(range(n)), "teeth": [],
               "lips": sorted(set(MP_LOOPS["lips_outer"]) | set(MP_LOOPS["lips_inner"]))}
    stable = [10, 151, 9, 8, 168, 6, 197, 133, 362, 33, 263, 234, 454, 109, 338]
    pose = [10, 109, 338, 67, 297, 133, 362]
    return finish_layout(
        "mediapipe478", names, ref, skin=skin, outline=outline, region_polys=regions,
        teeth_points=[], natural=natural, sets=sets, subsets=subsets, stable=stable, pose=pose, mirror=mirror,
        vertex_ids=None, correspondences={}, notice=MP_NOTICE,
        extra_constraints=[e for loop in MP_LOOPS.values() for e in polygon_edges(loop)],
        collapsible_sets=[MP_LOOPS["lips_outer"] + MP_LOOPS["lips_inner"]],
        layers=mediapipe_eye_layers(iris_idx),
        # the mouth interior's weights from the whole mouth: the inner lip alone (no teeth points) is a few
        # noisy pixels on a real track, the lips and the chin say how far the jaw is open
        region_points={"teeth": ("mouth", "chin")})


def mediapipe_eye_layers(iris):
    """mediapipe478's eyeballs: layers moved by each eye's iris points and its two corners.

    MediaPipe tracks the iris (``refine_landmarks``: a centre and four points
    around it per eye, ``iris``: right eye first), so unlike the other
    layouts' eyeballs (:func:`eye_layers`, moved by the skull) these follow the
    gaze: every example's iris lands on the same pixels of the standard image
    and the target's iris points place it in the target's opening. The eye
    corners (bone-fixed) join the five iris points so that the map's scale
    and rotation do not rest on the tracker's iris radius alone.
    """
    return {"eye_r": {"anchors": list(iris[:5]) + [33, 133]}, "eye_l": {"anchors": list(iris[5:]) + [263, 362]}}


# ---------------------------------------------------------------- debug rendering

def render_debug(layout, path):
    """Triangles (thin grey), region fill colours, natural edges (red) and point ids."""
    import OpenImageIO as oiio
    from OpenImageIO import ImageBuf, ImageBufAlgo as A

    w, h = layout["design_size"]
    ref = np.array(layout["reference"])
    n = len(ref)
    outline = layout["margin_outline"]
    allp = np.concatenate([ref, margin_points(ref, outline, layout["margin_scale"])])
    if "contour_points" in layout:
        cp = layout["contour_points"]
        allp = np.concatenate([allp, contour_positions(ref, cp["indices"], cp["weights"])])
    buf = ImageBuf(oiio.ImageSpec(w, h, 3, oiio.FLOAT))
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    pix = np.stack([xx.ravel(), yy.ravel()], 1)
    img = np.full((h * w, 3), 0.12, np.float32)
    rng = np.random.default_rng(3)
    order = sorted(layout["regions"], key=lambda r: -abs(polygon_area(allp[r["polygon"]])))
    for r in order:
        inside = points_in_polygon(pix, allp[r["polygon"]])
        img[inside] = rng.uniform(0.3, 0.9, 3)
    buf.set_pixels(oiio.ROI(0, w, 0, h), img.reshape(h, w, 3))
    for t in layout["triangles"]:
        for k in range(3):
            a, b = allp[t[k]], allp[t[(k + 1) % 3]]
            A.render_line(buf, int(a[0]), int(a[1]), int(b[0]), int(b[1]), [0.05, 0.05, 0.05])
    regions = {r["name"]: r for r in layout["regions"]}
    for na, nb in layout["natural_edges"]:
        ea, eb = set(polygon_edges(regions[na]["polygon"])), set(polygon_edges(regions[nb]["polygon"]))
        for a, b in ea & eb:
            A.render_line(buf, int(allp[a, 0]), int(allp[a, 1]), int(allp[b, 0]), int(allp[b, 1]), [1, 0, 0])
    for ti in layout["collapsible"]:
        c = allp[layout["triangles"][ti]].mean(axis=0)
        A.render_point(buf, int(c[0]), int(c[1]), [0, 0, 1])
    for i in range(n):
        A.render_text(buf, int(ref[i, 0]) + 2, int(ref[i, 1]) - 2, str(i), 9, "", [1, 1, 1])
    buf.write(str(path))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(ROOT.parent / "shared/data/ict-facekit/ict_facekit.npz"))
    ap.add_argument("--mediapipe", default=str(ROOT.parent / "shared/data/mediapipe/canonical_face_model.obj"))
    ap.add_argument("--only", choices=("ict134", "ibug68", "mediapipe478"), action="append")
    ap.add_argument("--out-dir", default=str(LAYOUT_DIR), help="where to write NAME.json (default: the package)")
    ap.add_argument("--debug", help="folder for debug PNGs")
    args = ap.parse_args()
    builders = {"ict134": lambda: ict134(args.model), "ibug68": lambda: ibug68(args.model),
                "mediapipe478": lambda: mediapipe478(args.model, args.mediapipe)}
    for name in args.only or list(builders):
        layout = builders[name]()
        out = Path(args.out_dir) / f"{name}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(json.dumps(layout, separators=(",", ":")) + "\n")
        tmp.replace(out)  # atomic: tests elsewhere may be reading the layout
        print(f"wrote {out}: {len(layout['point_names'])} points, {len(layout['triangles'])} triangles, "
              f"{len(layout['regions'])} regions, {len(layout['feature_sets'])} feature sets", file=sys.stderr)
        if args.debug:
            Path(args.debug).mkdir(parents=True, exist_ok=True)
            render_debug(layout, Path(args.debug) / f"{name}.png")


if __name__ == "__main__":
    main()

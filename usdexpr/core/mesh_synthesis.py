"""Expression synthesis in 3D (paper sec. 9): per-subregion convex weights on 3D points, vertex blending.

For each subregion R the weights solve eq. 2 with ``G`` and ``G_i`` the 3D
positions (a 3k-vector) of the layout points within or on the boundary of R,
by the exact solver :func:`usdexpr.core.qp.convex_weights`. The
subregion mesh is the same convex combination of the example meshes'
vertex positions, and regions are blended across their boundaries on the
surface, as the 2D method blends images with its weight map (sec. 7):

- every mesh vertex is given the region whose own feature points (those in
  no other region) are nearest along the mesh graph of the neutral (a
  geodesic proxy: Dijkstra over edge lengths); vertices on parts the graph
  does not connect to any feature point (eyeballs, unused slots) take the
  region of the nearest feature point in 3D;
- the one-hot region weights are smoothed by a few iterations of
  neighbour averaging over mesh edges, except across the layout's natural
  edges (eyes, lip line), which stay sharp as in the 2D case;
- every region blends every example mesh, teeth examples included (see
  ``separate_teeth`` of :func:`build_mesh_synthesizer` for the 2D rule).

Rows of the per-vertex region weights sum to one and every region's example
weights are convex, so an example's own 3D points give back that example's
mesh exactly. Where examples coincide on a region's points (an eye region
that a mouth expression leaves untouched), eq. 2 alone has many optima; a
tiny term on all points (:data:`usdexpr.tolerances.MESH_TIE_BREAK`) picks
the one that also fits the whole face, so the choice is deterministic and an
example's own points still select that example.
"""

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix, diags
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from ..errors import GeometryError, InputError
from ..tolerances import MESH_TIE_BREAK
from .qp import ConvexProjector, kept_weights

#: Default neighbour-averaging iterations of the per-vertex region weights
#: (the blend band is about this many edge rings wide on each side).
DEFAULT_BLEND_ITERATIONS = 6


def triangulate(counts, indices):
    """Fan-triangulate USD polygons.

    Polygon ``p`` with corners ``c0, c1, ..., c(n-1)`` gives the triangles
    ``(c0, ck, ck+1)``, k = 1 .. n-2; polygons of fewer than 3 corners give
    none. The triangles come grouped by polygon size (ascending), then in
    polygon order, then by k: not in polygon order when sizes mix.

    Parameters
    ----------
    counts : (P,) int
        ``faceVertexCounts``.
    indices : (sum counts,) int
        ``faceVertexIndices``; ``np.arange(counts.sum())`` gives the
        triangles as corner numbers instead of vertex ids.

    Returns
    -------
    (T, 3) int64
        Entries of ``indices`` (vertex ids); (0, 3) when no polygon has 3 corners.
    """
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = []
    for c in np.unique(counts):
        if c < 3:
            continue
        s = starts[counts == c]
        for k in range(1, c - 1):
            tris.append(np.stack([indices[s], indices[s + k], indices[s + k + 1]], axis=1))
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(tris, axis=0)


def vertex_normals(points, triangles):
    """Area-weighted unit vertex normals.

    Each vertex's normal is the normalised sum of the (unnormalised, twice
    the area) cross products ``(p1 - p0) x (p2 - p0)`` of the triangles that
    use it, accumulated in float64 corner by corner (all corners 0, then 1,
    then 2). Counter-clockwise triangles seen from +z give +z normals.

    Parameters
    ----------
    points : (V, 3) float
    triangles : (T, 3) int64
        Vertex ids.

    Returns
    -------
    (V, 3) float64
        Unit normals; +z for vertices no triangle uses (or whose sum is zero).
    """
    p = np.asarray(points, dtype=np.float64)
    fn = np.cross(p[triangles[:, 1]] - p[triangles[:, 0]], p[triangles[:, 2]] - p[triangles[:, 0]])
    n = np.zeros_like(p)
    for k in range(3):
        np.add.at(n, triangles[:, k], fn)
    length = np.linalg.norm(n, axis=1)
    out = np.zeros_like(p)
    out[:, 2] = 1.0
    ok = length > 0
    out[ok] = n[ok] / length[ok, None]
    return out


def _edges(triangles):
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]], axis=0)
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


def vertex_region_weights(neutral, triangles, feature_vertices, regions, natural_edges=(),
                          iterations=DEFAULT_BLEND_ITERATIONS):
    """Per-vertex region weights of a mesh: region assignment on the surface, blended boundaries.

    Parameters
    ----------
    neutral : (V, 3) float64
        The neutral mesh's vertex positions.
    triangles : (T, 3) int64
    feature_vertices : (n,) int64
        Mesh vertex of each layout point.
    regions : list of Region
        The layout's regions (``name``, ``points``).
    natural_edges : iterable of (str, str)
        Region pairs not blended.
    iterations : int
        Neighbour-averaging iterations.

    Returns
    -------
    weights : (V, R) float64
        Rows sum to 1.
    label : (V,) int64
        The region each vertex was assigned before blending.
    """
    neutral = np.asarray(neutral, dtype=np.float64)
    feature_vertices = np.asarray(feature_vertices, dtype=np.int64)
    nv, nr = len(neutral), len(regions)
    if nr == 0:
        raise InputError("mesh synthesis needs at least one region")
    edges = _edges(triangles)
    length = np.linalg.norm(neutral[edges[:, 0]] - neutral[edges[:, 1]], axis=1)
    length = np.maximum(length, 1e-9)
    graph = coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(nv, nv)).tocsr()

    membership = np.zeros((len(feature_vertices), nr), bool)
    for r, reg in enumerate(regions):
        membership[np.asarray(reg.points, dtype=np.int64), r] = True
    dist = np.full((nr, nv), np.inf)
    for r, reg in enumerate(regions):
        pts = np.asarray(reg.points, dtype=np.int64)
        own = pts[membership[pts].sum(axis=1) == 1]
        src = np.unique(feature_vertices[own if len(own) else pts])
        dist[r] = dijkstra(graph, directed=False, indices=src, min_only=True)
    label = np.argmin(dist, axis=0)
    unreached = ~np.isfinite(dist.min(axis=0))
    if unreached.any():
        # Parts the graph does not connect to a feature point: nearest feature point in 3D.
        point_region = np.argmax(membership, axis=1)
        _, nearest = cKDTree(neutral[feature_vertices]).query(neutral[unreached])
        label[unreached] = point_region[nearest]

    names = [reg.name for reg in regions]
    sharp = np.zeros((nr, nr), bool)
    for a, b in natural_edges:
        if a in names and b in names:
            sharp[names.index(a), names.index(b)] = sharp[names.index(b), names.index(a)] = True
    keep = ~sharp[label[edges[:, 0]], label[edges[:, 1]]]
    e = edges[keep]
    adj = coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                     shape=(nv, nv)).tocsr() + diags(np.ones(nv))
    adj = csr_matrix(diags(1.0 / np.asarray(adj.sum(axis=1)).ravel()) @ adj)
    w = np.zeros((nv, nr))
    w[np.arange(nv), label] = 1.0
    for _ in range(int(iterations)):
        w = adj @ w
    w /= w.sum(axis=1, keepdims=True)
    return w, label


@dataclass
class MeshSynthesizer:
    """Precomputed 3D synthesis of one subject (everything that depends only on the subject).

    Attributes
    ----------
    regions : list of Region
    region_examples : list of (m_r,) int64
        Per region, the example rows (of ``points3d`` / ``meshes``) it blends.
    points3d : (m, n, 3) float64
        Each example's 3D layout points.
    meshes : (m, V, 3) float64
        Each example's vertex positions.
    triangles : (T, 3) int64
    vertex_weights : (V, R) float64
    example_names : list of str
    """

    regions: list
    region_examples: list
    points3d: np.ndarray
    meshes: np.ndarray
    triangles: np.ndarray
    vertex_weights: np.ndarray
    example_names: list

    def __post_init__(self):
        self._rows = [np.flatnonzero(self.vertex_weights[:, r] > 0) for r in range(len(self.regions))]
        self.projectors = []
        for reg, ex in zip(self.regions, self.region_examples):
            self.projectors.append(ConvexProjector(self._features(self.points3d[ex], reg)))

    def _features(self, pts, reg):
        """Eq. 2's vectors of one region, (m, 3k), plus the tie-break term (see MESH_TIE_BREAK)."""
        idx = np.asarray(reg.points, dtype=np.int64)
        m = len(pts)
        return np.concatenate([pts[:, idx].reshape(m, -1), MESH_TIE_BREAK * pts.reshape(m, -1)], axis=1)

    def weights(self, points3d):
        """Per-region convex weights of eq. 2 on 3D points.

        Parameters
        ----------
        points3d : (n, 3) float64

        Returns
        -------
        list of (m_r,) float64, one per region (over ``region_examples[r]``)
        """
        g = np.asarray(points3d, dtype=np.float64)
        if g.shape != self.points3d.shape[1:] or not np.all(np.isfinite(g)):
            raise InputError(f"3D points must be a finite {self.points3d.shape[1:]} array, got shape {g.shape}")
        return [proj.weights(self._features(g[None], reg)[0]) for reg, proj in zip(self.regions, self.projectors)]

    def blend(self, weights):
        """Vertex positions from per-region example weights.

        Parameters
        ----------
        weights : list of (m_r,) float64

        Returns
        -------
        (V, 3) float64
        """
        out = np.zeros(self.meshes.shape[1:])
        for r, (ex, c) in enumerate(zip(self.region_examples, weights)):
            rows = self._rows[r]
            c = np.asarray(c, dtype=np.float64)
            keep, ck = kept_weights(c)
            region_mesh = np.tensordot(ck, self.meshes[ex[keep]][:, rows], 1)
            out[rows] += self.vertex_weights[rows, r, None] * region_mesh
        return out

    def blend_named(self, weights, example_names):
        """Vertex positions from 2D synthesis weights (``SynthesisResult.weights``).

        Parameters
        ----------
        weights : dict str -> (m,) float64
            Per region name, weights over ``example_names``.
        example_names : list of str
            Examples without a mesh are dropped and the rest renormalised.

        Returns
        -------
        (V, 3) float64
        """
        out = np.zeros(self.meshes.shape[1:])
        for r, c in enumerate(self.region_weights(weights, example_names)):
            vw = self.vertex_weights[:, r]
            sel = np.flatnonzero(vw > 0)
            nz = np.flatnonzero(c > 0)
            out[sel] += vw[sel, None] * np.tensordot(c[nz], self.meshes[nz][:, sel], 1)
        return out

    def region_weights(self, weights, example_names):
        """Per region, the example weights :meth:`blend_named` blends with.

        Examples without a mesh are dropped and the rest renormalised; a
        region whose weights all fall on such examples takes the first mesh
        example.

        Parameters
        ----------
        weights : dict str -> (m,) float64
            Per region name, weights over ``example_names``.
        example_names : list of str

        Returns
        -------
        list of (len(self.example_names),) float64, one per region, each summing to 1
        """
        rows = {n: i for i, n in enumerate(self.example_names)}
        cols = [(rows[n], j) for j, n in enumerate(example_names) if n in rows]
        out = []
        for reg in self.regions:
            w = np.asarray(weights[reg.name], dtype=np.float64)
            c = np.zeros(len(self.example_names))
            for i, j in cols:
                c[i] = w[j]
            if c.sum() <= 0:
                c[:] = 0.0
                c[rows.get(self.example_names[0], 0)] = 1.0
            c /= c.sum()
            out.append(c)
        return out

    def __call__(self, points3d):
        """Synthesize the mesh of 3D feature points. Returns ``(points (V, 3), normals (V, 3))`` float64."""
        pts = self.blend(self.weights(points3d))
        return pts, vertex_normals(pts, self.triangles)


def build_mesh_synthesizer(layout, example_names, example_points3d, example_meshes, face_vertex_counts,
                           face_vertex_indices, teeth_names=(), neutral=None,
                           iterations=DEFAULT_BLEND_ITERATIONS, separate_teeth=False):
    """Precompute :class:`MeshSynthesizer` from example meshes of one topology.

    Parameters
    ----------
    layout : Layout
        Needs ``vertex_ids`` (the mesh vertex of each point), ``regions``, ``natural_edges``.
    example_names : list of str, length m
    example_points3d : (m, n, 3) float64 or None
        3D layout points of each example; None takes ``meshes[:, layout.vertex_ids]``.
    example_meshes : (m, V, 3) float64
    face_vertex_counts, face_vertex_indices : int arrays (USD polygons)
    teeth_names : iterable of str
        The teeth examples (sec. 8).
    separate_teeth : bool
        False (default): every region blends every example mesh, teeth
        examples included. Sec. 8 keeps teeth examples apart because the face
        photos do not show the teeth; every example *mesh* has its teeth, so
        in 3D they can all take part, and a face example's own points then
        give back its own mouth interior too. True: the 2D rule (teeth region
        from teeth examples only, other regions from face examples only).
    neutral : str, optional
        The example whose mesh defines the surface regions (default: the first).
    iterations : int

    Returns
    -------
    MeshSynthesizer
    """
    meshes = np.asarray(example_meshes, dtype=np.float64)
    if meshes.ndim != 3 or meshes.shape[2] != 3 or meshes.shape[0] != len(example_names):
        raise InputError(f"example meshes must be (m, V, 3) with m = {len(example_names)}, got {meshes.shape}")
    if layout.vertex_ids is None:
        raise InputError(f"layout {layout.name!r} has no mesh vertex ids; 3D synthesis needs a mesh layout")
    vids = np.asarray(layout.vertex_ids, dtype=np.int64)
    if vids.max() >= meshes.shape[1]:
        raise GeometryError(f"layout {layout.name!r} names vertex {int(vids.max())} but the meshes have "
                            f"{meshes.shape[1]} vertices")
    pts3d = meshes[:, vids] if example_points3d is None else np.asarray(example_points3d, dtype=np.float64)
    teeth = set(teeth_names) if separate_teeth else set()
    face_rows = np.array([i for i, n in enumerate(example_names) if n not in teeth], dtype=np.int64)
    teeth_rows = np.array([i for i, n in enumerate(example_names) if n in teeth], dtype=np.int64)
    if len(face_rows) == 0:
        raise InputError("3D synthesis needs at least one face example mesh")
    region_examples = [teeth_rows if (reg.teeth and len(teeth_rows)) else face_rows for reg in layout.regions]
    base = meshes[list(example_names).index(neutral)] if neutral is not None else meshes[0]
    tris = triangulate(face_vertex_counts, face_vertex_indices)
    vw, _ = vertex_region_weights(base, tris, vids, layout.regions, layout.natural_edges, iterations)
    return MeshSynthesizer(regions=list(layout.regions), region_examples=region_examples, points3d=pts3d,
                           meshes=meshes, triangles=tris, vertex_weights=vw, example_names=list(example_names))


def global_mesh(points3d, example_points3d, example_meshes):
    """Baseline: one convex combination over all points and vertices (no subregions).

    Parameters
    ----------
    points3d : (n, 3) float64
    example_points3d : (m, n, 3) float64
    example_meshes : (m, V, 3) float64

    Returns
    -------
    (V, 3) float64
    """
    from .qp import convex_weights

    c = convex_weights(np.asarray(points3d, np.float64).ravel(),
                       np.asarray(example_points3d, np.float64).reshape(len(example_points3d), -1))
    return np.tensordot(c, np.asarray(example_meshes, np.float64), 1)


_CACHE = {}


def subject_mesh_synthesizer(subject, iterations=DEFAULT_BLEND_ITERATIONS):
    """The :class:`MeshSynthesizer` of a 3D subject (built once per subject object and cached).

    Parameters
    ----------
    subject : Subject
        With ``subject.meshes = {"points": {example name: (V, 3)}, "face_vertex_counts": (P,),
        "face_vertex_indices": (sum,), ...}``.
    """
    import weakref

    key = (id(subject), int(iterations))
    hit = _CACHE.get(key)
    if hit is not None and hit[0]() is subject:
        return hit[1]
    meshes = subject.meshes
    if not meshes or not meshes.get("points"):
        raise InputError("the subject has no example meshes; build it with --meshes DIR for 3D synthesis")
    names = [e.name for e in subject.examples if e.name in meshes["points"]]
    if subject.neutral not in names:
        raise InputError(f"the subject's neutral {subject.neutral!r} has no mesh; meshes: {sorted(meshes['points'])}")
    pts3d = []
    vids = np.asarray(subject.layout.vertex_ids, dtype=np.int64)
    for n in names:
        e = subject.example(n)
        p3 = e.points3d if e.points3d is not None else np.asarray(meshes["points"][n])[vids]
        pts3d.append(p3)
    synth = build_mesh_synthesizer(subject.layout, names, np.array(pts3d),
                                   np.array([meshes["points"][n] for n in names]),
                                   meshes["face_vertex_counts"], meshes["face_vertex_indices"],
                                   teeth_names=[e.name for e in subject.teeth_examples()],
                                   neutral=subject.neutral, iterations=iterations)
    try:
        ref = weakref.ref(subject)
    except TypeError:
        return synth
    _CACHE[key] = (ref, synth)
    weakref.finalize(subject, _CACHE.pop, key, None)
    return synth


def synthesize_mesh(subject, points3d):
    """3D expression synthesis of a subject (sec. 9).

    Parameters
    ----------
    subject : Subject
        A subject with example meshes.
    points3d : (n, 3) float64
        The new expression's 3D feature points in the meshes' model space (cm).

    Returns
    -------
    points : (V, 3) float64
    normals : (V, 3) float64
    """
    return subject_mesh_synthesizer(subject)(points3d)

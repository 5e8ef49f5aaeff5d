"""The in-memory data model every part of usdexpr shares: layouts and subjects.

These are plain dataclasses of numpy arrays. ``usdexpr.io.layouts`` loads a
:class:`Layout` from the JSON files shipped in ``usdexpr/layouts/``;
``usdexpr.io.subject`` reads and writes a :class:`Subject` as a USD asset.
Core algorithms take these (or their arrays) and never touch files.

Conventions
-----------
- 2D points are pixels, x right, y down, origin at the top-left pixel's
  corner; pixel (row r, column c) has its centre at (c + 0.5, r + 0.5).
- ``n`` is the layout's point count; warp triangulations index the ``n``
  layout points followed by the layout's margin points and its contour points
  (:func:`Layout.with_margin`).
- Region ids in masks are 1-based (0 = outside every region).
"""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Region:
    """A face subregion (paper sec. 5.3).

    Attributes
    ----------
    name : str
    points : (k,) int64
        Layout points within or on the boundary of the region (sec. 6): the
        points whose positions drive this region's QP.
    polygon : (p,) int64
        Boundary polygon over layout point indices (or margin points, indexed
        from ``n``) on the standard shape, used to rasterise the mask.
    teeth : bool
        True for the mouth-interior region filled from teeth examples (sec. 8).
    anchors : (a,) int64
        For a layered region (the teeth, the eyeballs: see :mod:`usdexpr.core.layers`),
        the points its content moves with rigidly (an affine map, a >= 3);
        empty for a region of skin, which the triangulation warp carries.
    lower_anchors : (b,) int64
        For a two-piece layer (teeth): the points the part below ``split``
        moves with (the jaw); empty for one piece.
    split : (c,) int64
        The polyline (upper incisal edge) between the two pieces.
    """

    name: str
    points: np.ndarray
    polygon: np.ndarray
    teeth: bool = False
    anchors: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    lower_anchors: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    split: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


@dataclass
class FeatureSet:
    """A hierarchical feature point set (paper sec. 10, Fig. 4).

    Attributes
    ----------
    name : str
    level : int
        0 (whole face), 1 (eye, eye, nose, mouth regions) or 2 (details).
    points : (k,) int64
    """

    name: str
    level: int
    points: np.ndarray


@dataclass
class Layout:
    """A feature point layout: named points, warp triangulation, regions, feature sets.

    Attributes
    ----------
    name : str
    point_names : list of str, length n
    triangles : (t, 3) int64
        Triangulation of the standard shape over the n points, the margin
        points and the contour points; covers the face out to the margin.
    margin_outline : (q,) int64
        Outline point indices; margin point j is the outline point pushed away
        from the outline centroid by ``margin_scale`` (see :meth:`with_margin`).
    margin_scale : float
    regions : list of Region
    natural_edges : list of (str, str)
        Region pairs whose shared boundary is a natural colour edge and is
        not blended (eyes, outer lip line: sec. 7).
    feature_sets : list of FeatureSet
        21 sets: 1 at level 0, 4 at level 1, 16 at level 2.
    subsets : dict str -> (k,) int64
        Named known-point subsets (``track17``, ``interior27``, ``track40``, ...).
    outline : (q,) int64
        Face outline polygon (the evaluation mask is its interior).
    stable : (s,) int64
        Points that move least with expression: used to estimate the 2D
        similarity of motion compensation (sec. 12).
    pose : (r,) int64
        Points used for 3D head pose (sec. 12.1): hairline and inner eye corners.
    contour_indices, contour_weights : (c, 4) int64, (c, 4) float64
        The contour points: vertices of the warp on natural contours (in the
        shipped layouts the lid lines) between two layout points, each a fixed
        combination of four layout points (a cubic through the contour's
        points, see :meth:`contour_points`), so that the warp follows the
        curved contour instead of its chords. Empty for none.
    pose_fallback : (f,) int64
        Points that top up the pose points when a tracker gives fewer than six
        of them (and of the stable points): out of the plane of the eye
        corners, so that a pose from eye corners alone is not degenerate
        (ict134: the top of the nose bridge). Not used for the 2D similarity,
        since they move with expression.
    mirror : (n,) int64
        Index of each point's left-right mirror partner (itself on the midline).
    vertex_ids : (n,) int64 or None
        Mesh vertex id of each point, when the layout lives on a mesh (ict134).
    correspondences : dict str -> dict
        Named maps from other layouts into this one, e.g. ``{"ibug68": {"indices": [...]}}``:
        row i of an ibug68 file is point ``indices[i]`` of this layout.
    reference : (n, 2) float64 or None
        The layout's reference 2D shape in its 600x800 design frame (the shape
        the triangulation and regions were designed on; ict134: the ICT neutral
        with the mouth open, frontal). Useful for synthetic data and debugging.
    collapsible : (c,) int64
        Triangle ids that may legitimately degenerate (eye openings, the mouth
        opening, the lip corners): excluded from fold checks.
    derived : dict or None
        For layouts whose trackers give fewer points than the layout has
        (ibug68): how the missing points are computed from the given ones
        (see ``usdexpr.io.layouts.complete_points``).
    """

    name: str
    point_names: list
    triangles: np.ndarray
    margin_outline: np.ndarray
    margin_scale: float
    regions: list
    natural_edges: list
    feature_sets: list
    subsets: dict
    outline: np.ndarray
    stable: np.ndarray
    pose: np.ndarray
    mirror: np.ndarray
    vertex_ids: np.ndarray = None
    correspondences: dict = field(default_factory=dict)
    reference: np.ndarray = None
    collapsible: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    derived: dict = None
    pose_fallback: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    contour_indices: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.int64))
    contour_weights: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float64))

    @property
    def n(self):
        """Number of layout points."""
        return len(self.point_names)

    def margin_points(self, points):
        """Margin points of a geometry.

        Parameters
        ----------
        points : (n, 2) float64

        Returns
        -------
        (q, 2) float64
        """
        ring = points[self.margin_outline]
        centre = ring.mean(axis=0)
        return centre + self.margin_scale * (ring - centre)

    def contour_points(self, points):
        """Contour points of a geometry: ``sum_j contour_weights[:, j] * points[contour_indices[:, j]]``.

        Each is the midpoint of a cubic (Catmull-Rom) arc through a contour's
        consecutive points, so linear in the geometry: a warp between two
        geometries maps the one's contour points onto the other's.

        Parameters
        ----------
        points : (n, d) float64

        Returns
        -------
        (c, d) float64
        """
        points = np.asarray(points, dtype=np.float64)
        return np.einsum("cj,cjd->cd", self.contour_weights, points[self.contour_indices])

    def with_margin(self, points):
        """``points``, their margin points and their contour points: the vertices ``triangles`` index (n + q + c)."""
        return np.concatenate([points, self.margin_points(points), self.contour_points(points)], axis=0)

    def region(self, name):
        for r in self.regions:
            if r.name == name:
                return r
        raise KeyError(name)

    def layered_regions(self):
        """Indices of the regions drawn as layers (with anchors)."""
        return [k for k, r in enumerate(self.regions) if len(r.anchors)]

    def teeth_region(self):
        """The teeth region, or None."""
        return next((r for r in self.regions if r.teeth), None)


@dataclass
class Example:
    """One example expression (paper sec. 3: E_i = (G_i, I_i)).

    Attributes
    ----------
    name : str
    role : {'face', 'teeth'}
    points : (n, 2) float64
        Feature points in the example photo's pixel coordinates.
    texture : (H, W, 3) float32 or None
        The photo aligned (warped) to the standard shape; None until loaded.
    points3d : (n, 3) float64 or None
        3D feature points, when the subject carries meshes (sec. 9).
    layer_texture : (2, H, W, 4) float32 or None
        The example's layered regions in the standard frame, per piece (upper
        or only, lower), RGB and visibility
        (:func:`usdexpr.core.layers.layer_texture`); None when the layout has
        no layered region or the textures are not loaded.
    """

    name: str
    role: str
    points: np.ndarray
    texture: np.ndarray = None
    points3d: np.ndarray = None
    layer_texture: np.ndarray = None


@dataclass
class FeatureBasis:
    """PCA basis of one feature set's displacements from the neutral (sec. 10).

    Attributes
    ----------
    mean : (2k,) float64
        Mean displacement, interleaved x0, y0, x1, y1, ...
    basis : (2k, c) float64
        Orthonormal columns, principal directions.
    variance : (c,) float64
        Explained variance of each component.
    samples : (m, c) float64 or None
        The coefficients of the expressions it was fitted to (kept for the
        shape prior, whose neighbourhoods they are: see
        :func:`usdexpr.core.propagation.prior_fit`); None for the feature sets.
    """

    mean: np.ndarray
    basis: np.ndarray
    variance: np.ndarray
    samples: np.ndarray = None


@dataclass
class Subject:
    """A built subject: everything the runtime needs (paper Fig. 1, offline part).

    Attributes
    ----------
    layout : Layout
    size : (int, int)
        (width, height) of the example photos and of every aligned texture.
    standard : (n, 2) float64
        The standard shape (sec. 5.2): neutral geometry with the teeth
        standard's open mouth.
    neutral : str
        Name of the neutral example.
    neutral_image : (H, W, 3) float32
        The neutral photo, unwarped (background for synthesis).
    examples : list of Example
        Face and teeth examples, textures aligned to ``standard``.
    mask : (H, W) int16
        Region id per pixel of the standard image (1-based; 0 outside).
    blend_weight : (H, W) float32
        Eq. 7's r / 255: weight of region ``blend_a``; 1 where no blending.
    blend_a, blend_b : (H, W) int16
        The two neighbouring region ids per pixel (equal where no blending).
    bases : dict str -> FeatureBasis
        Per feature set.
    training_neutral : (n, 2) float64
        The neutral points the bases' displacements are measured from.
    prior : FeatureBasis or None
        One PCA of all points' displacements over the training expressions,
        with its variances: the shape prior of ``usdexpr infer --inference prior``
        (:func:`usdexpr.core.propagation.prior_fit`). None for subjects built
        before it existed.
    meshes : dict or None
        For 3D subjects: ``{"points": {example name: (V, 3)}, "face_vertex_counts": ...,
        "face_vertex_indices": ..., "vertex_region": (V,) ...}``.
    camera : dict or None
        The examples' camera when known (``meshes/camera.json``: ``width``,
        ``height``, ``fx``, ``fy``, ``cx``, ``cy``, ``world_to_camera`` 4x4).
    source_bits : int
        Bit depth of the example photos (8, 16, or 32 for float): aligned
        textures are stored as 8-bit PNG when 8, else as EXR.
    """

    layout: Layout
    size: tuple
    standard: np.ndarray
    neutral: str
    neutral_image: np.ndarray
    examples: list
    mask: np.ndarray
    blend_weight: np.ndarray
    blend_a: np.ndarray
    blend_b: np.ndarray
    bases: dict
    training_neutral: np.ndarray
    meshes: dict = None
    camera: dict = None
    source_bits: int = 8
    prior: FeatureBasis = None

    def face_examples(self):
        return [e for e in self.examples if e.role == "face"]

    def teeth_examples(self):
        return [e for e in self.examples if e.role == "teeth"]

    def example(self, name):
        for e in self.examples:
            if e.name == name:
                return e
        raise KeyError(name)

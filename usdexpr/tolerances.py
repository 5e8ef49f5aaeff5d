"""Every numerical tolerance usdexpr uses, in one place.

Each value gives its reason in one sentence and names the script in
``tools/`` or the test that measures or checks it; the measurements
themselves are in ``docs/measurements.md``.
"""

#: Weights below this are dropped when compositing examples (paper sec. 14 skips negligible
#: examples): 1e-4 of an 8-bit range moves no pixel by more than 0.03 code values.
#: Checked by tests/test_synthesis.py::test_negligible_weights_are_skipped_exactly.
NEGLIGIBLE_WEIGHT = 1e-4

#: KKT residual bound the convex-weight QP solutions must meet, far below any weight that
#: changes a pixel. Checked by tests/test_qp.py::test_kkt_conditions_hold_to_tolerance.
KKT_TOL = 1e-8
#: Weight lambda of the locality term of synthesis' convex weights (usdexpr.core.qp; 0 is
#: the paper's eq. 2): lambda * sum_i ||G - G_i||^2 c_i^2 added to ||G - sum_i c_i G_i||^2.
#: It maximises the face PSNR of the leave-one-out over the sample's face examples, for
#: usdexpr and global alike. Measured by tools/measure_locality.py.
QP_LOCALITY = 1.0

#: A triangle whose signed area is below this fraction of its area in the reference shape
#: counts as folded (inverted) after alignment: zero area or a flipped orientation is a fold.
#: Checked by tests/test_warp.py::test_folded_triangles.
FOLD_AREA_FRACTION = 0.0

#: Ridge added to the QP Hessian, relative to its trace, so that linearly dependent examples
#: still give a strictly convex problem without moving the solution measurably.
#: Checked by tests/test_qp.py::test_kkt_conditions_hold_to_tolerance (dependent examples).
QP_RIDGE = 1e-12

#: Default stop threshold of motion propagation: mean change of the known points'
#: displacement between two iterations, in pixels; later iterations fit the known points
#: ever closer and the unknown ones no better. Measured by ``usdexpr eval-propagation``
#: (``--tolerance``); checked by tests/test_propagation.py.
PROPAGATION_TOL = 1e-2

#: Default observation noise (px^2) of the shape prior's inference (``--inference prior``,
#: ``--prior-noise``): the variance of the known points' error, i.e. the tracker's; the value
#: is near the best for exact and for 1-px-noisy points alike. Measured by tools/measure_prior.py.
PRIOR_NOISE_PX2 = 0.3

#: Components of the shape prior (one PCA of all layout points over the training
#: expressions), at most: more components no longer lower the unknown-point error.
#: Measured by tools/measure_prior.py (with PRIOR_NOISE_PX2 and PRIOR_NEIGHBOURS).
PRIOR_COMPONENTS = 40

#: Kernel width of the shape prior's local Gaussian (prior_fit): the distance of this
#: many-th nearest training expression on the known points, the width with the smallest
#: unknown-point error. Measured by tools/measure_prior.py.
PRIOR_NEIGHBOURS = 20

#: Default maximum number of motion propagation iterations (paper Fig. 12), past where the
#: default stop threshold ends it. Measured by ``usdexpr eval-propagation`` (``--iterations``);
#: checked by tests/test_propagation.py.
PROPAGATION_MAX_ITER = 50

#: 3D head pose (sec. 12.1): scale of the robust (soft L1) reprojection loss as a fraction of
#: the 2D pose points' extent (diagonal of their bounding box): about 2 px on a 600x800 face,
#: so tracker noise stays in the quadratic part of the loss and a point off by a centimetre
#: is an outlier. Checked by tests/test_pose.py::test_recovers_noisy_pose_with_bad_points.
POSE_ROBUST_SCALE_FRACTION = 0.02

#: Fewest points a head pose is solved from: 6 unknowns need 3 points, the linear
#: weak-perspective start needs 4 non-coplanar ones. Checked by tests/test_pose.py::test_errors.
POSE_MIN_POINTS = 4

#: A driving sequence with more than this fraction of its frames lost (or one point lost in
#: more than this fraction) is refused: interpolation over gaps longer than the tracked parts
#: invents the performance. Checked by tests/test_trackers.py::test_fill_lost_edges_and_refusal.
MAX_LOST_FRACTION = 0.5

#: Default per-value failure threshold of `usdexpr compare` / render tests (idiff's -fail):
#: just above one 8-bit code value (1/255 = 0.00392), so a pixel off by one code value
#: (rounding, dithering) is not a failing pixel; two code values is.
#: Checked by tests/test_compare.py::test_reference_thresholds_are_the_documented_defaults.
COMPARE_FAIL = 0.004

#: Default share of failing pixels allowed, in percent (idiff's -failpercent): a few isolated
#: pixels (edge coverage, one-code-value rounding cascades) may differ; 2% of a 150x200 frame
#: is 600 pixels. Checked by tests/test_compare.py::test_expected_verdicts_default_thresholds.
COMPARE_FAILPERCENT = 2.0

#: Default hard limit (idiff's -hardfail): just above three code values (3/255 = 0.0118), so
#: any pixel further off (a hot pixel, a shifted patch, a wrong texture) fails the comparison
#: however few they are. Checked by tests/test_compare.py::test_hot_pixel_location_and_psnr.
COMPARE_HARDFAIL = 0.012

#: Default minimum PSNR of `--metric psnr`, dB: an RMS error of 2.5 code values.
#: Checked by tests/test_compare.py::test_metric_verdicts.
COMPARE_MIN_PSNR = 40.0

#: Default minimum mean SSIM of `--metric ssim` (Gaussian window, L = 1): structure as good as
#: identical to the eye. Checked by tests/test_compare.py::test_metric_verdicts.
COMPARE_MIN_SSIM = 0.99

#: Default maximum mean FLIP error of `--metric flip` (LDR, 67 pixels per degree): differences
#: a viewer barely notices at that distance. Checked by tests/test_compare.py::test_flip_metric.
COMPARE_MAX_FLIP = 0.05

#: 3D synthesis: weight (on coordinates, so its square 1e-6 on squared error) of the
#: all-points term added to each region's eq. 2: it only decides between examples that
#: coincide on the region's points (ties), far below any real difference in the fit.
#: Checked by tests/test_mesh_synthesis.py::test_example_points_give_example_mesh.
MESH_TIE_BREAK = 1e-3

#: QP weights below this (problem normalised to unit spread) are treated as zero before the
#: exact re-solve on the support: quadprog's dual method leaves ~1e-11 on examples that
#: belong to the active set (core/qp.py). Checked by tests/test_qp.py.
QP_ACTIVE_WEIGHT = 1e-9

#: A non-support example whose KKT multiplier is below minus this still improves eq. 2 and is
#: added back to the support (core/qp.py); the slack only absorbs rounding.
#: Checked by tests/test_qp.py::test_kkt_conditions_hold_to_tolerance.
QP_DUAL_SLACK = 1e-12

#: How far (as a fraction of the image width and height) an example's feature points may lie
#: beyond the photo's border before ``usdexpr build`` rejects them as out-of-image: a face
#: cropped by the frame (a yawning chin) puts a few points a little outside and the warp
#: handles them (it samples the edge pixels there), while points further out are wrong
#: coordinates (normalised [0, 1] values, swapped axes, another image's points).
#: Checked by tests/test_build.py::test_points_slightly_off_the_frame_are_a_cropped_face.
POINTS_OFF_IMAGE_FRACTION = 0.05
#: Border (fraction of the image width and height) the standard shape's face outline keeps
#: inside the frame: the standard takes its mouth from the widest open teeth example, whose
#: chin can fall below the photo, and a standard image that cut every example's chin off would
#: fill that strip from the neutral photo. ``usdexpr build`` moves (and if need be shrinks)
#: the standard so that the outline keeps this border.
#: Checked by tests/test_build.py::test_the_standard_is_fitted_into_the_frame_by_whole_pixels.
STANDARD_BORDER_FRACTION = 0.01

#: Growth of a layered region's domain (its polygon's bounding box on the standard shape) on
#: each side, as fractions of the box's (width, height), so that a target opening wider or
#: taller than the standard's still finds layer content (a yawn wider than the teeth
#: standard, a sneer lifting the upper lip higher).
#: Checked by tests/test_layers.py::test_layers_beat_the_triangulation_in_the_teeth.
LAYER_GROW = (0.25, 0.6)

#: Visibility floor of the layer composite (``sum w v T + f * fallback) / (sum w v + f)``):
#: where the weighted examples' openings do not show a layer pixel it takes what any example
#: shows there, and being small against full visibility (1) a pixel one weighted example sees
#: keeps that example. Checked by
#: tests/test_layers.py::test_layer_pixels_no_example_sees_take_the_nearest_seen_pixel;
#: timed by tools/bench_synthesis.py.
LAYER_VISIBILITY_FLOOR = 0.05

#: Samples per pixel side where an opening's contour (eye lids, inner lip) crosses a pixel:
#: the opening's share of the pixel's 4 x 4 samples mixes the layer with the skin
#: (``Synthesizer(antialias=)``), enough levels that a contour no longer steps pixel by pixel.
#: Checked by tests/test_layers.py::test_opening_contours_are_antialiased; timed by
#: tools/bench_synthesis.py.
EDGE_SUPERSAMPLE = 4

#: Smallest area scale (determinant of the linear part) a layer piece's anchor map may have
#: from the standard to a target geometry: real teeth keep theirs near 1 and a face at half
#: the subject's size gives 0.25, while points all put in one place (unannotated teeth) give 0
#: and the layer cannot be placed.
#: Checked by tests/test_layers.py::test_collapsed_anchor_points_are_refused_by_name.
LAYER_MIN_AREA_SCALE = 0.05

#: ``usdexpr select-examples --teeth``: a captured expression counts as open-mouthed (teeth
#: examples are chosen among those) when its mouth opening (the teeth region's polygon) covers
#: more than this fraction of the face outline's area, which separates the sample's open
#: mouths from its closed and barely parted ones.
#: Checked by tests/test_selection.py::test_select_examples_cli_splits_a_capture.
OPEN_MOUTH_AREA_FRACTION = 0.01

#: Laplacian steps at most that the build relaxes an example's (or the standard shape's) folded
#: triangles for (usdexpr.core.standard.repair_folds): the silhouette folds of a head turned a
#: few degrees and the lid folds of a blink in real MediaPipe tracks clear in a few.
#: Measured by tools/measure_real_synthesis.py; checked by tests/test_build.py.
FOLD_RELAX_ROUNDS = 30

#: The build refuses an example whose fold relaxation would move a point by more than this
#: fraction of the face outline's bounding-box diagonal: such points cross each other
#: (swapped or mislabelled), they are not a silhouette pressed over by a turned head.
#: Measured by tools/measure_real_synthesis.py; checked by tests/test_build.py.
FOLD_RELAX_MAX_FRACTION = 0.065

#: How far beyond the warped face synthesis displaces the neutral photo with it
#: (``Synthesizer(surround=)``), as a fraction of the face outline's width: the displacement
#: at the margin fades smoothly to none at this distance, so the hair, ears and neck follow a
#: turned or tilted head instead of standing cut off at the margin.
#: Measured by tools/measure_real_synthesis.py (the ring outside the face on real frames).
SURROUND_FADE = 0.5
#: The expression's own displacement at the margin (beyond the head's similarity motion: a
#: dropped jaw pulling at the neck) fades this many times faster than the head's motion beyond
#: the warped face (``Synthesizer(surround=)``): the neck and collar do not stretch with the chin.
#: Measured by tools/measure_real_synthesis.py and on the sample's held-out frames.
SURROUND_EXPRESSION_RATIO = 20.0

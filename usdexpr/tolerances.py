"""Every numerical tolerance usdexpr uses, in one place, each with its reason."""

#: Weights below this are dropped when compositing examples (paper sec. 14
#: suggests skipping negligible examples). 1e-4 of an 8-bit range changes no
#: pixel by more than 0.03 code values.
NEGLIGIBLE_WEIGHT = 1e-4

#: KKT residual bound the QP solutions are tested against (issue 4).
KKT_TOL = 1e-8
#: Weight lambda of the locality term of synthesis' convex weights (usdexpr.core.qp; 0 is
#: the paper's eq. 2): lambda * sum_i ||G - G_i||^2 c_i^2 added to ||G - sum_i c_i G_i||^2.
#: Chosen by leave-one-out over the sample's 14 face examples (each synthesized at its own
#: points from the others; python tools/measure_locality.py SUBJECT EXAMPLES), with the regions
#: aligned (core.qp) and the bicubic warp, face PSNR at 0 / 0.1 / 0.2 / 0.3 / 0.5 / 0.7 / 1 / 1.5 /
#: 2 / 3: usdexpr 30.03 / 30.11 / 30.17 / 30.21 / 30.25 / 30.268 / 30.275 / 30.25 / 30.23 / 30.17 dB
#: (best 1, by 0.007 dB over 0.7); global 28.97 / 29.04 / 29.08 / 29.10 / 29.14 / 29.16 / 29.17 /
#: 29.17 / 29.17 / 29.15. The same value serves both methods. On the held-out set, not used to
#: choose it: usdexpr 34.22 -> 34.58 dB, global 32.42 -> 32.55 (at 0.7, the value chosen before
#: the regions were aligned: 34.59 and 32.57).
QP_LOCALITY = 1.0

#: A triangle whose signed area is below this fraction of its area in the
#: reference shape counts as folded (inverted) after alignment.
FOLD_AREA_FRACTION = 0.0

#: Small ridge added to the QP Hessian so that linearly dependent examples
#: still give a strictly convex problem; relative to the Hessian's trace.
QP_RIDGE = 1e-12

#: Default stop threshold of motion propagation: mean change of the known
#: points' displacement between two iterations, in pixels. Late iterations fit
#: the known points ever closer and the unknown ones no better: on the
#: sample's training points held out of the bases (50 of 200, 600x800), the
#: unknown-point error at the stop was 2.23 / 2.21 / 2.20 / 2.37 px after
#: 49.9 / 36.5 / 25.8 / 15.9 iterations for 1e-3 / 1e-2 / 3e-2 / 1e-1 with 17
#: known points, and 2.09 px after 21.8 iterations at 1e-2 with 40.
PROPAGATION_TOL = 1e-2

#: Default observation noise (px^2) of the shape prior's inference (``--inference prior``,
#: ``--prior-noise``): the variance of the known points' error, i.e. the tracker's. Measured by
#: cross-validation on the sample's training points alone (1500 fitted, 500 held back;
#: tools/measure_prior.py, 40 components, local with PRIOR_NEIGHBOURS, similarity re-estimated
#: jointly), unknown-point error with 17 known points at 0.03 / 0.1 / 0.3 / 1 / 3 px^2:
#: exact points 0.37 / 0.43 / 0.50 / 0.61 / - px (hierarchical propagation 2.21);
#: points with 1 px of tracker noise - / 1.65 / 1.35 / 1.18 / 1.15 px (hierarchical 2.56).
#: The best value is about the tracker's own noise variance, as the model says; 0.3 is within
#: 0.2 px of the best for both exact and 1-px-noisy points.
PRIOR_NOISE_PX2 = 0.3

#: Components of the shape prior (one PCA of all layout points over the
#: training expressions), at most; chosen with PRIOR_NOISE_PX2 by cross-validation
#: on training points (tools/measure_prior.py, 1500 fitted, 17 known, local with
#: PRIOR_NEIGHBOURS): 15 / 30 / 40 / 60 components give 1.30 / 0.52 / 0.50 / 0.50 px
#: at 0.3 px^2 (the global prior with 150 fitted: 2.12 / 1.63 / 1.63 / 1.63 px).
PRIOR_COMPONENTS = 40

#: Kernel width of the shape prior's local Gaussian (prior_fit): the distance
#: of this many-th nearest training expression on the known points. Chosen by
#: cross-validation on training points only (tools/measure_prior.py, 40
#: components, 17 known), unknown-point error with the global prior / 10 / 20 /
#: 40 / 80: 1500 expressions fitted, exact points, 0.3 px^2: 1.21 / - / 0.50 /
#: 0.57 / 0.66 px (0.03 px^2: 1.02 / - / 0.37 / 0.43 / 0.51); 1 px of tracker
#: noise, 1 px^2: 1.83 / - / 1.18 / 1.28 / 1.38; 150 fitted, exact, 0.3 px^2:
#: 1.26 / 0.84 / 0.91 / 1.00 / - px. 20 is the best with 1500 and within
#: 0.07 px of it with 150.
PRIOR_NEIGHBOURS = 20

#: Default maximum number of motion propagation iterations (paper Fig. 12).
PROPAGATION_MAX_ITER = 50

#: 3D head pose (sec. 12.1): scale of the robust (soft L1) reprojection loss as
#: a fraction of the 2D pose points' extent (diagonal of their bounding box).
#: 2% is about 2 px on a 600x800 face: tracker noise stays in the quadratic
#: part of the loss, a point off by a centimetre is treated as an outlier.
POSE_ROBUST_SCALE_FRACTION = 0.02

#: Fewest points a head pose is solved from: 6 unknowns need 3 points, the
#: linear weak-perspective start needs 4 non-coplanar ones.
POSE_MIN_POINTS = 4

#: A driving sequence with more than this fraction of its frames lost (or one
#: point lost in more than this fraction) is refused: interpolation over
#: gaps longer than the tracked parts invents the performance (issue 6).
MAX_LOST_FRACTION = 0.5

#: Default per-value failure threshold of `usdexpr compare` / render tests
#: (idiff's -fail): just above one 8-bit code value (1/255 = 0.00392), so a
#: pixel off by one code value (rounding, dithering) is not a failing pixel;
#: two code values is.
COMPARE_FAIL = 0.004

#: Default share of failing pixels allowed, in percent (idiff's -failpercent):
#: a few isolated pixels (edge coverage, one-code-value rounding cascades)
#: may differ; 2% of a 150x200 frame is 600 pixels.
COMPARE_FAILPERCENT = 2.0

#: Default hard limit (idiff's -hardfail): just above three code values
#: (3/255 = 0.0118). Any pixel further off fails the comparison however few
#: they are: a hot pixel, a shifted patch, a wrong texture.
COMPARE_HARDFAIL = 0.012

#: Default minimum PSNR of `--metric psnr`, dB. RMS error 2.5 code values.
COMPARE_MIN_PSNR = 40.0

#: Default minimum mean SSIM of `--metric ssim` (Gaussian window, L = 1).
COMPARE_MIN_SSIM = 0.99

#: Default maximum mean FLIP error of `--metric flip` (LDR, 67 pixels per degree).
COMPARE_MAX_FLIP = 0.05

#: 3D synthesis: weight (on coordinates, so its square 1e-6 on squared error)
#: of the all-points term added to each region's eq. 2. It only decides
#: between examples that coincide on the region's points (ties), far below
#: any real difference in the fit.
MESH_TIE_BREAK = 1e-3

#: QP weights below this (problem normalised to unit spread) are treated as
#: zero before the exact re-solve on the support: quadprog's dual method
#: leaves ~1e-11 on examples that belong to the active set (core/qp.py).
QP_ACTIVE_WEIGHT = 1e-9

#: A non-support example whose KKT multiplier is below minus this still
#: improves eq. 2 and is added back to the support (core/qp.py).
QP_DUAL_SLACK = 1e-12

#: How far (as a fraction of the image width and height) an example's feature
#: points may lie beyond the photo's border before ``usdexpr build`` rejects
#: them as out-of-image. A face cropped by the frame (a yawning chin) puts a
#: few points a little outside, and the warp handles them (it samples the edge
#: pixels there); points further out than this are wrong coordinates, not
#: cropping (normalised [0, 1] values, swapped axes, another image's points).
POINTS_OFF_IMAGE_FRACTION = 0.05
#: Border (fraction of the image width and height) the standard shape's face
#: outline keeps inside the frame. The standard takes its mouth from the widest
#: open teeth example, whose chin can fall below the photo (on the 600x800
#: sample 10 px below it): the standard image would then cut every example's
#: chin off, and synthesis filled that strip from the neutral photo, a patch of
#: the neutral's chin below the target's jaw. ``usdexpr build`` moves (and if
#: need be shrinks) the standard so that the outline keeps this border.
STANDARD_BORDER_FRACTION = 0.01

#: Growth of a layered region's domain (its polygon's bounding box on the
#: standard shape) on each side, as fractions of the box's (width, height):
#: a target opening wider or taller than the standard's still finds layer
#: content (a yawn wider than the teeth standard, a sneer lifting the upper lip higher).
LAYER_GROW = (0.25, 0.6)

#: Visibility floor of the layer composite (``sum w v T + f * fallback) /
#: (sum w v + f)``): where the weighted examples' openings do not show a
#: layer pixel, it takes what any example shows there. Small against full
#: visibility (1), so a pixel one weighted example sees keeps that example.
LAYER_VISIBILITY_FLOOR = 0.05

#: Samples per pixel side where an opening's contour (eye lids, inner lip)
#: crosses a pixel: the opening's share of the pixel's 4 x 4 samples mixes the
#: layer with the skin (``Synthesizer(antialias=)``).
EDGE_SUPERSAMPLE = 4

#: Smallest area scale (determinant of the linear part) a layer piece's anchor
#: map may have from the standard to a target geometry. Real teeth keep
#: theirs near 1 (0.98 to 1.02 over the sample's 530 geometries; a face
#: photographed at half the subject's size gives 0.25); points all put in one
#: place (unannotated teeth) give 0, and the layer cannot be placed.
LAYER_MIN_AREA_SCALE = 0.05

#: ``usdexpr select-examples --teeth``: a captured expression counts as open-mouthed (teeth
#: examples are chosen among those) when its mouth opening (the teeth region's polygon) covers
#: more than this fraction of the face outline's area. On the default sample's 45 examples and
#: held-out expressions the open mouths (every teeth example among them) are at 1.0-5.9%, the
#: closed and barely parted ones at 0.0-0.8%.
OPEN_MOUTH_AREA_FRACTION = 0.01

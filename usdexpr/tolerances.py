"""Every numerical tolerance usdexpr uses, in one place, each with its reason."""

#: Weights below this are dropped when compositing examples (paper sec. 14
#: suggests skipping negligible examples). 1e-4 of an 8-bit range changes no
#: pixel by more than 0.03 code values.
NEGLIGIBLE_WEIGHT = 1e-4

#: KKT residual bound the QP solutions are tested against (issue 4).
KKT_TOL = 1e-8

#: A triangle whose signed area is below this fraction of its area in the
#: reference shape counts as folded (inverted) after alignment.
FOLD_AREA_FRACTION = 0.0

#: Small ridge added to the QP Hessian so that linearly dependent examples
#: still give a strictly convex problem; relative to the Hessian's trace.
QP_RIDGE = 1e-12

#: Default stop threshold of motion propagation: mean change of the known
#: points' displacement between two iterations, in pixels.
PROPAGATION_TOL = 1e-3

#: Default maximum number of motion propagation iterations (paper Fig. 12).
PROPAGATION_MAX_ITER = 50

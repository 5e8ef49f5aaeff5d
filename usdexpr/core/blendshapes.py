"""The region-weighted mesh synthesis (sec. 9) as sparse blend shapes, exactly.

:meth:`usdexpr.core.mesh_synthesis.MeshSynthesizer.blend_named` makes a
vertex ``v`` of a frame's mesh as ``sum_r a_r(v) sum_i c_ri X_i(v)``, with
the per-vertex region weights ``a_r(v)`` (rows summing to 1) and each
region's convex example weights ``c_ri``. Since both sum to one, that is

    N(v) + sum_r sum_i c_ri * a_r(v) * (X_i(v) - N(v))

for the neutral mesh ``N``: one blend shape per (region, example) pair whose
offsets ``a_r(v) (X_i(v) - N(v))`` are non-zero only where the region
reaches and the example differs from the neutral, driven by the weight
``c_ri``. :func:`mesh_blend_shapes` builds those shapes once per subject and
:func:`blend_shape_weights` gives a frame's weight vector, so a DCC's
blend-shape evaluation (UsdSkel) reproduces the synthesized meshes.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["BlendShape", "mesh_blend_shapes", "blend_shape_weights", "apply_blend_shapes"]


@dataclass
class BlendShape:
    """One sparse (region, example) blend shape.

    Attributes
    ----------
    name : str
        ``<region>__<example>`` (a valid USD prim name when both are).
    region : int
        Index into the synthesizer's regions.
    example : int
        Index into the synthesizer's ``example_names``.
    point_indices : (P,) int32
        The vertices the shape moves.
    offsets : (P, 3) float64
        Their offsets at weight 1.
    """

    name: str
    region: int
    example: int
    point_indices: np.ndarray
    offsets: np.ndarray


def mesh_blend_shapes(synth, neutral):
    """The blend shapes of a :class:`~usdexpr.core.mesh_synthesis.MeshSynthesizer`.

    Parameters
    ----------
    synth : MeshSynthesizer
    neutral : str
        The neutral example's name (the rest shape ``N``).

    Returns
    -------
    rest : (V, 3) float64
        The neutral mesh.
    shapes : list of BlendShape
        Region-major, examples in ``synth.example_names`` order; pairs whose
        offsets are all zero (the neutral itself) are left out.
    """
    names = list(synth.example_names)
    rest = np.asarray(synth.meshes[names.index(neutral)], dtype=np.float64)
    shapes = []
    for r, reg in enumerate(synth.regions):
        a = synth.vertex_weights[:, r]
        rows = np.flatnonzero(a > 0)
        for i, name in enumerate(names):
            off = a[rows, None] * (np.asarray(synth.meshes[i], dtype=np.float64)[rows] - rest[rows])
            moved = np.flatnonzero(np.any(off != 0.0, axis=1))
            if len(moved):
                shapes.append(BlendShape(name=f"{reg.name}__{name}", region=r, example=i,
                                         point_indices=rows[moved].astype(np.int32), offsets=off[moved]))
    return rest, shapes


def blend_shape_weights(synth, shapes, weights, example_names):
    """A frame's blend-shape weights from its 2D synthesis weights.

    The example weights :meth:`MeshSynthesizer.blend_named` blends with
    (:meth:`MeshSynthesizer.region_weights`).

    Parameters
    ----------
    synth : MeshSynthesizer
    shapes : list of BlendShape
        From :func:`mesh_blend_shapes`.
    weights : dict str -> (m,) float64
        Per region name, weights over ``example_names`` (``SynthesisResult.weights``).
    example_names : list of str

    Returns
    -------
    (len(shapes),) float64
    """
    per_region = synth.region_weights(weights, example_names)
    return np.array([per_region[s.region][s.example] for s in shapes], dtype=np.float64)


def apply_blend_shapes(rest, shapes, weights):
    """``rest`` plus the weighted offsets of ``shapes``: (V, 3) float64 (what UsdSkel evaluates)."""
    out = np.array(rest, dtype=np.float64)
    for s, w in zip(shapes, weights):
        if w != 0.0:
            out[s.point_indices] += w * s.offsets
    return out

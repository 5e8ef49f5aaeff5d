"""A deforming face as UsdSkel: a SkelRoot with a one-joint Skeleton, sparse BlendShapes and a SkelAnimation.

Layout under ``path`` (a ``SkelRoot``)::

    def SkelRoot "<path>"                        skel:skeleton, skel:animationSource
        def Skeleton "Skeleton"                  joints = ["head"], identity bind and rest transforms
        def SkelAnimation "Animation"            joints, blendShapes, time-sampled blendShapeWeights
        def Mesh "Face"                          rest points, topology, skel:blendShapes,
                                                 skel:blendShapeTargets, rigid binding to "head"
            def BlendShape "<region>__<example>" offsets, pointIndices (sparse)

The blend shapes are :func:`usdexpr.core.blendshapes.mesh_blend_shapes`, so
UsdSkel's evaluation at a frame gives the region-weighted mesh synthesis of
that frame. Head motion stays on the parent transform.
"""

import numpy as np

from ..errors import InputError

__all__ = ["BlendShapeRig", "define_skinned_face", "JOINT"]

#: The skeleton's one joint, which the whole face is rigidly bound to.
JOINT = "head"


class BlendShapeRig:
    """Binds sparse blend shapes to an existing mesh under a SkelRoot; one weights sample per frame.

    Defines ``<root>/Skeleton`` (one joint, identity transforms) and
    ``<root>/Animation`` (the time-sampled ``blendShapeWeights``), binds the
    skeleton and animation on the root, and on the mesh the skeleton, a rigid
    binding to the one joint, ``skel:blendShapes`` and
    ``skel:blendShapeTargets`` pointing at one ``BlendShape`` child per shape.

    Parameters
    ----------
    stage : Usd.Stage
    root : str
        Path of a ``SkelRoot`` prim (defined by the caller).
    mesh : str
        Path of the ``Mesh`` below it whose ``points`` are the rest shape.
    shapes : list of usdexpr.core.blendshapes.BlendShape
    """

    def __init__(self, stage, root, mesh, shapes):
        from pxr import Gf, UsdSkel, Vt

        skel = UsdSkel.Skeleton.Define(stage, f"{root}/Skeleton")
        skel.CreateJointsAttr(Vt.TokenArray([JOINT]))
        ident = Vt.Matrix4dArray([Gf.Matrix4d(1.0)])
        skel.CreateBindTransformsAttr(ident)
        skel.CreateRestTransformsAttr(ident)
        anim = UsdSkel.Animation.Define(stage, f"{root}/Animation")
        anim.CreateJointsAttr(Vt.TokenArray([JOINT]))
        anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(0.0)]))
        anim.CreateRotationsAttr(Vt.QuatfArray([Gf.Quatf(1.0)]))
        anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1.0)]))
        names = Vt.TokenArray([s.name for s in shapes])
        anim.CreateBlendShapesAttr(names)
        self._weights = anim.CreateBlendShapeWeightsAttr()
        root_binding = UsdSkel.BindingAPI.Apply(stage.GetPrimAtPath(root))
        root_binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        root_binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        binding = UsdSkel.BindingAPI.Apply(stage.GetPrimAtPath(mesh))
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        binding.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([0]))
        binding.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(Vt.FloatArray([1.0]))
        binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
        binding.CreateBlendShapesAttr(names)
        targets = []
        for s in shapes:
            bs = UsdSkel.BlendShape.Define(stage, f"{mesh}/{s.name}")
            bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(s.offsets, dtype=np.float32)))
            bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(s.point_indices, dtype=np.int32)))
            targets.append(bs.GetPath())
        binding.CreateBlendShapeTargetsRel().SetTargets(targets)
        self.skeleton, self.animation = skel, anim
        self._n = len(shapes)

    def write_frame(self, frame, weights):
        """The ``blendShapeWeights`` sample at time code ``frame``: (len(shapes),) float."""
        from pxr import Vt

        w = np.asarray(weights, dtype=np.float32)
        if w.shape != (self._n,):
            raise InputError(f"need {self._n} blend-shape weights, got shape {w.shape}")
        self._weights.Set(Vt.FloatArray.FromNumpy(w), float(frame))


def define_skinned_face(stage, root, rest, counts, indices, shapes):
    """A SkelRoot ``root`` holding the face mesh ``<root>/Face`` (rest points, topology) and its rig.

    Parameters
    ----------
    stage : Usd.Stage
    root : str
    rest : (V, 3) float64
        The neutral mesh (cm).
    counts, indices : int arrays
        ``faceVertexCounts``, ``faceVertexIndices``.
    shapes : list of usdexpr.core.blendshapes.BlendShape

    Returns
    -------
    BlendShapeRig
    """
    from pxr import Gf, UsdGeom, UsdSkel, Vt

    UsdSkel.Root.Define(stage, root)
    mesh = UsdGeom.Mesh.Define(stage, f"{root}/Face")
    rest32 = np.asarray(rest, dtype=np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(rest32))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(counts, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, dtype=np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = rest32.min(axis=0), rest32.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    return BlendShapeRig(stage, root, f"{root}/Face", shapes)

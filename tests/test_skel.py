"""The region-weighted mesh synthesis as UsdSkel blend shapes: exact, and what UsdSkel itself evaluates."""

import numpy as np
import pytest

import usdexpr.errors
import usdexpr.io  # noqa: F401  (registers the schemas)
from pxr import Usd, UsdSkel, Vt
from usdexpr.core.blendshapes import BlendShape, apply_blend_shapes, blend_shape_weights, mesh_blend_shapes
from usdexpr.io.skel import define_skinned_face


def usdskel_points(stage, root_path, time):
    """The mesh points UsdSkel's own blend-shape evaluation gives at ``time``: (V, 3) float64."""
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath(root_path)), Usd.PrimDefaultPredicate)
    skel_query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(f"{root_path}/Skeleton")))
    mesh_prim = stage.GetPrimAtPath(f"{root_path}/Face")
    skinning = cache.GetSkinningQuery(mesh_prim)
    assert skinning.HasBlendShapes()
    weights = skel_query.GetAnimQuery().ComputeBlendShapeWeights(time)
    mapper = skinning.GetBlendShapeMapper()
    if mapper:
        weights = mapper.Remap(weights)
    query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(mesh_prim))
    sub_weights, shape_idx, sub_idx = query.ComputeSubShapeWeights(weights)
    points = Vt.Vec3fArray(mesh_prim.GetAttribute("points").Get())
    assert query.ComputeDeformedPoints(sub_weights, shape_idx, sub_idx, query.ComputeBlendShapePointIndices(),
                                       query.ComputeSubShapePointOffsets(), points)
    return np.array(points, dtype=np.float64)


def test_usdskel_evaluates_the_written_shapes():
    rng = np.random.default_rng(3)
    rest = rng.normal(size=(10, 3))
    shapes = [BlendShape("a__x", 0, 0, np.array([1, 2], np.int32), rng.normal(size=(2, 3))),
              BlendShape("b__y", 1, 1, np.array([2, 5, 9], np.int32), rng.normal(size=(3, 3)))]
    stage = Usd.Stage.CreateInMemory()
    writer = define_skinned_face(stage, "/Rig", rest, [3, 3], [0, 1, 2, 2, 3, 4], shapes)
    for t, w in ((1, [0.3, 0.7]), (2, [1.0, 0.0])):
        writer.write_frame(t, w)
    for t, w in ((1, [0.3, 0.7]), (2, [1.0, 0.0])):
        want = apply_blend_shapes(rest, shapes, w)
        assert np.abs(usdskel_points(stage, "/Rig", t) - want).max() < 1e-5
    with pytest.raises(usdexpr.errors.InputError, match="need 2 blend-shape weights"):
        writer.write_frame(3, [1.0])


@pytest.mark.slow
def test_blend_shapes_reproduce_the_mesh_synthesis(small_subject, small_sample):
    """On the sample subject: the blend shapes, through UsdSkel, give ``blend_named``'s meshes to 1e-5 cm."""
    from usdexpr.core.mesh_synthesis import subject_mesh_synthesizer
    from usdexpr.io.examples import read_heldout
    from usdexpr.io.subject import read_subject
    from usdexpr.pipeline.settings import DEFAULTS

    subject = read_subject(small_subject)
    synth = subject_mesh_synthesizer(subject)
    rest, shapes = mesh_blend_shapes(synth, subject.neutral)
    assert len({s.name for s in shapes}) == len(shapes)
    for s in shapes:
        assert len(s.point_indices) and np.all(np.diff(s.point_indices) > 0)
    syn = DEFAULTS.synthesizer(subject)
    frames = read_heldout(small_sample / "heldout", subject.layout, subject.size)[:3]
    stage = Usd.Stage.CreateInMemory()
    writer = define_skinned_face(stage, "/Rig", rest, subject.meshes["face_vertex_counts"],
                            subject.meshes["face_vertex_indices"], shapes)
    meshes = []
    for t, fr in enumerate(frames, start=1):
        out = syn.synthesize(fr[2])
        want = synth.blend_named(out.weights, out.example_names)
        w = blend_shape_weights(synth, shapes, out.weights, out.example_names)
        assert np.abs(apply_blend_shapes(rest, shapes, w) - want).max() < 1e-9
        writer.write_frame(t, w)
        meshes.append(want)
    for t, want in enumerate(meshes, start=1):
        assert np.abs(usdskel_points(stage, "/Rig", t) - want).max() < 1e-5

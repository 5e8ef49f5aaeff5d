"""Generic 3D face models for head pose estimation (paper sec. 12.1, Fig. 5).

The generic model stands in for the performer's neutral head: the 3D
position (cm, +y up, +z out of the face) of every point of a layout.

- Layouts on the ICT-FaceKit mesh (``vertex_ids`` set, e.g. ``ict134``): the
  ICT neutral's vertices, from the compact model shipped in ``samples/``.
- ``ibug68``: the ICT neutral's 68 landmark vertices.
- ``mediapipe478``: MediaPipe's canonical face mesh (468 vertices, cm); the
  10 iris points have no generic position (NaN).
"""

from pathlib import Path

import numpy as np

from ..errors import LayoutError

#: MediaPipe's canonical face (Apache-2.0, see layouts/NOTICE.txt), shipped with the layouts.
_MEDIAPIPE_OBJ = Path(__file__).resolve().parents[1] / "layouts" / "canonical_face_model.obj"


def _mediapipe_obj():
    return _MEDIAPIPE_OBJ if _MEDIAPIPE_OBJ.is_file() else None


def _read_obj_vertices(path):
    rows = [ln.split()[1:4] for ln in Path(path).read_text().splitlines() if ln.startswith("v ")]
    return np.array(rows, dtype=np.float64)


def generic_model_points(layout):
    """The generic face model's 3D position of every point of ``layout``.

    Parameters
    ----------
    layout : Layout

    Returns
    -------
    (n, 3) float64
        cm in the ICT frame (+y up, +z out of the face); NaN where the model has no such point.
    """
    n = layout.n
    if layout.vertex_ids is not None:
        from ..sample.model import load_model

        neutral = load_model().neutral
        return np.asarray(neutral, dtype=np.float64)[np.asarray(layout.vertex_ids, dtype=np.int64)]
    if layout.name == "ibug68" or n == 68:
        from ..sample.model import load_model

        m = load_model()
        return np.asarray(m.neutral, dtype=np.float64)[m.landmarks68]
    if layout.name.startswith("mediapipe"):
        obj = _mediapipe_obj()
        if obj is None:
            raise LayoutError(f"layout {layout.name!r}: MediaPipe's canonical_face_model.obj (the generic model "
                              "for head pose) was not found in usdexpr/layouts/ or samples/")
        v = _read_obj_vertices(obj)
        out = np.full((n, 3), np.nan)
        out[: min(n, len(v))] = v[: min(n, len(v))]
        return out
    raise LayoutError(f"layout {layout.name!r} has no generic 3D face model for head pose; valid: layouts with "
                      "ICT vertex ids (ict134), ibug68, mediapipe478")


def track_layout_points(track, layout):
    """A track's frames as all layout points: (F, n, 2) float64, NaN where not tracked."""
    frames = np.asarray(track.frames, dtype=np.float64)[..., :2]
    out = np.full((frames.shape[0], layout.n, 2), np.nan)
    out[:, np.asarray(track.indices, dtype=np.int64)] = frames
    return out


def track_head_poses(track, layout, intrinsics=None, image_size=None, smooth=0.0):
    """Per-frame 3D head poses of a performer track (sec. 12.1).

    Parameters
    ----------
    track : usdexpr.io.trackers.Track
    layout : Layout
        The layout the track's indices refer to.
    intrinsics : (3, 3) array or camera dict, optional
        The performer camera; default :func:`usdexpr.core.pose.default_intrinsics` of ``image_size``.
    image_size : (int, int), optional
        (width, height) of the performer's frames, for the default intrinsics.
    smooth : float
        Gaussian smoothing of the poses over time, sigma in frames.

    Returns
    -------
    poses : (F, 4, 4) float64
        Generic model (cm) to OpenCV camera transforms.
    reference : int
        Row of the performer's neutral frame (the track's, else 0).
    """
    from ..core.pose import default_intrinsics, estimate_head_poses, smooth_poses
    from ..errors import InputError

    if intrinsics is None:
        if image_size is None:
            raise InputError("3D head pose needs the performer camera's intrinsics or the performer's image size")
        intrinsics = default_intrinsics(*image_size)
    poses = estimate_head_poses(track_layout_points(track, layout), layout, generic_model_points(layout),
                                intrinsics)
    poses = smooth_poses(poses, smooth)
    ref = 0
    nf = getattr(track, "neutral_frame", None)
    nums = np.asarray(track.frame_numbers, dtype=np.int64)
    if nf is not None and np.any(nums == int(nf)):
        ref = int(np.flatnonzero(nums == int(nf))[0])
    return poses, ref


def map_frame_hook(subject, track, intrinsics=None, image_size=None, smooth=0.0, mesh=False):
    """A ``frame_hook`` for :func:`usdexpr.io.shot.map_shot`: 3D head pose (and 3D mesh) per frame.

    The head transform is the performer's head motion relative to its neutral
    frame (:func:`usdexpr.core.pose.relative_head_motion`), applied to the
    subject's mesh in its model frame. With ``mesh=True`` and a 3D subject,
    the face mesh of each frame is the example meshes blended with that
    frame's 2D synthesis weights, region by region with blended boundaries
    (:meth:`usdexpr.core.mesh_synthesis.MeshSynthesizer.blend_named`).

    Returns
    -------
    hook : callable(frame_number, points, synthesis_result, row) -> dict
    poses : (F, 4, 4) float64
        The absolute performer head poses (model to camera).
    """
    from ..core.mesh_synthesis import subject_mesh_synthesizer, vertex_normals
    from ..core.pose import relative_head_motion

    poses, ref = track_head_poses(track, subject.layout, intrinsics, image_size, smooth)
    motion = relative_head_motion(poses, ref)
    synth = subject_mesh_synthesizer(subject) if mesh and subject.meshes else None

    def hook(frame_number, points, result, row):
        out = {"head_xform": motion[int(row)]}
        if synth is not None:
            pts = synth.blend_named(result.weights, result.example_names)
            out["mesh_points"] = pts
            out["mesh_normals"] = vertex_normals(pts, synth.triangles)
        return out

    return hook, poses

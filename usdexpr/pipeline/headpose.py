"""The performer's 3D head pose per frame, as a ``frame_hook`` of the map (paper sec. 12.1).

The pose is estimated from the tracked 2D points with a generic face model
(:func:`usdexpr.io.headmodel.generic_model_points`) and the performer
camera's intrinsics (:func:`usdexpr.core.pose.estimate_head_poses`), and
written as the head's xformOps relative to the performer's neutral frame.
"""

import numpy as np

from ..errors import InputError
from ..io.headmodel import generic_model_points

__all__ = ["track_layout_points", "track_head_poses", "map_frame_hook"]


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
    """A ``frame_hook`` for :func:`usdexpr.pipeline.map.map_shot`: 3D head pose (and 3D mesh) per frame.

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

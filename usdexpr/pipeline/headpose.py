"""The performer's 3D head pose per frame, as a ``frame_hook`` of the map (paper sec. 12.1).

The pose is estimated from the tracked 2D points with a generic face model
(:func:`usdexpr.io.headmodel.generic_model_points`) and the performer
camera's intrinsics (:func:`usdexpr.core.pose.estimate_head_poses`), and
written as the head's xformOps relative to the performer's neutral frame.
"""

import numpy as np

from ..errors import InputError
from ..io.headmodel import generic_model_points

__all__ = ["track_layout_points", "pose_rows_needed", "track_head_poses", "map_frame_hook"]


def track_layout_points(track, layout):
    """A track's frames as all layout points: (F, n, 2) float64, NaN where not tracked."""
    frames = np.asarray(track.frames, dtype=np.float64)[..., :2]
    out = np.full((frames.shape[0], layout.n, 2), np.nan)
    out[:, np.asarray(track.indices, dtype=np.int64)] = frames
    return out


def pose_rows_needed(rows, reference, frames, smooth=0.0):
    """How many leading rows of a track give the poses of ``rows`` (int): the poses are warm-started
    frame to frame from row 0 (:func:`usdexpr.core.pose.estimate_head_poses`), the reference row is
    needed for the relative motion, and smoothing reads ``int(4 * smooth + 0.5)`` rows on either side
    (``scipy.ndimage.gaussian_filter1d``'s window). ``rows`` None: all ``frames`` rows."""
    if rows is None or len(rows) == 0:
        return int(frames)
    radius = int(4.0 * float(smooth) + 0.5) if smooth > 0 else 0
    return int(min(frames, max(int(np.max(rows)), int(reference)) + 1 + radius))


def track_head_poses(track, layout, intrinsics=None, image_size=None, smooth=0.0, rows=None):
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
    rows : (k,) int or None
        The rows (0-based driver frames) whose poses are wanted: only the rows
        :func:`pose_rows_needed` names are estimated, giving these rows the same poses as the
        whole track would; None: every row.

    Returns
    -------
    poses : (F, 4, 4) float64
        Generic model (cm) to OpenCV camera transforms; NaN in the rows not estimated. With
        ``rows``, those up to the last of ``rows`` and the reference are the whole track's (the
        few after them that smoothing reads are smoothed to the end of what was estimated).
    reference : int
        Row of the performer's neutral frame (the track's, else 0).
    """
    from ..core.pose import default_intrinsics, estimate_head_poses, smooth_poses

    if intrinsics is None:
        if image_size is None:
            raise InputError("3D head pose needs the performer camera's intrinsics or the performer's image size")
        intrinsics = default_intrinsics(*image_size)
    ref = 0
    nf = getattr(track, "neutral_frame", None)
    nums = np.asarray(track.frame_numbers, dtype=np.int64)
    if nf is not None and np.any(nums == int(nf)):
        ref = int(np.flatnonzero(nums == int(nf))[0])
    count = pose_rows_needed(rows, ref, len(nums), smooth)
    poses = estimate_head_poses(track_layout_points(track, layout), layout, generic_model_points(layout),
                                intrinsics, count=count)
    poses[:count] = smooth_poses(poses[:count], smooth)
    return poses, ref


def map_frame_hook(subject, track, intrinsics=None, image_size=None, smooth=0.0, mesh=False, rows=None):
    """A ``frame_hook`` for :func:`usdexpr.pipeline.map.map_shot`: 3D head pose (and 3D mesh) per frame.

    The head transform is the performer's head motion relative to its neutral
    frame (:func:`usdexpr.core.pose.relative_head_motion`), applied to the
    subject's mesh in its model frame. With ``mesh=True`` and a 3D subject,
    the face mesh of each frame is the example meshes blended with that
    frame's 2D synthesis weights, region by region with blended boundaries
    (:meth:`usdexpr.core.mesh_synthesis.MeshSynthesizer.blend_named`).
    ``rows`` (the driver rows the map writes, 0-based) limits the poses estimated to
    those these rows need (:func:`track_head_poses`); None estimates every row.

    Returns
    -------
    hook : callable(frame_number, points, synthesis_result, row) -> dict
    poses : (F, 4, 4) float64
        The absolute performer head poses (model to camera); NaN in rows not estimated.
    """
    from ..core.mesh_synthesis import subject_mesh_synthesizer, vertex_normals
    from ..core.pose import relative_head_motion

    poses, ref = track_head_poses(track, subject.layout, intrinsics, image_size, smooth, rows=rows)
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

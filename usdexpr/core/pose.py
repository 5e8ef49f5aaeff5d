"""3D head pose from 2D feature points with a generic face model (paper sec. 12.1).

The pinhole model of eq. 10, ``lambda m~ = A P Omega p~``, is solved for the
rigid head pose ``Omega = [R t]`` from the points that hardly deform with
expression (the layout's ``pose`` points: hairline and inner eye corners),
with a generic face model standing in for the performer's neutral head.

Conventions
-----------
- Camera coordinates are OpenCV's: x right, y down, z forward (into the
  scene). A model point ``p`` (cm, the model's own frame, e.g. ICT's +y up,
  +z out of the face) is seen at ``x = R p + t`` and projects to pixels
  ``u = fx x0 / x2 + cx``, ``v = fy x1 / x2 + cy`` (corner-origin pixels).
- A pose is returned as a (4, 4) float64 matrix ``[[R, t], [0, 1]]``.

Method
------
1. Initial solutions from a weak-perspective (scaled orthographic) linear
   fit, in its two depth-mirror variants, plus the previous frame's pose
   (temporal warm start).
2. Each start is refined by :func:`scipy.optimize.least_squares` on the full
   perspective reprojection error with a robust loss (``soft_l1``, scale
   :data:`usdexpr.tolerances.POSE_ROBUST_SCALE_FRACTION` of the 2D points'
   extent); the best fit wins.
3. If a point is still off by more than two robust scales, least trimmed
   squares over every subset that leaves out up to two points (so one or two
   bad points cannot spoil the pose), then a final fit on the points the
   winner explains.

The generic model faces +z (out of the face, as ICT-FaceKit and MediaPipe's
canonical mesh do): solutions that turn it away from the camera (whose
points could not be seen) are rejected, which removes the depth-mirror
ambiguity of nearly planar point sets.

Default intrinsics (:func:`default_intrinsics`): ``fx = fy = 1.2 * height``
(a vertical field of view of about 45 degrees), principal point at the image
centre. Pass the real camera when known (the sample's ``camera.json``).
"""

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..errors import GeometryError, InputError
from ..tolerances import POSE_MIN_POINTS, POSE_ROBUST_SCALE_FRACTION

#: Focal length of :func:`default_intrinsics`, in units of the image height.
DEFAULT_FOCAL_PER_HEIGHT = 1.2


@dataclass
class PoseResult:
    """One frame's head pose.

    Attributes
    ----------
    matrix : (4, 4) float64
        ``[[R, t], [0, 1]]``: model (cm) to OpenCV camera coordinates.
    rms_px : float
        Root mean square reprojection error over the inlier points, pixels.
    inliers : (k,) bool
        Points whose reprojection error is within three robust scales.
    used : (k,) int64
        Layout indices of the points the solve used.
    """

    matrix: np.ndarray
    rms_px: float
    inliers: np.ndarray
    used: np.ndarray

    @property
    def rotation(self):
        return self.matrix[:3, :3]

    @property
    def translation(self):
        return self.matrix[:3, 3]


def default_intrinsics(width, height):
    """Documented default pinhole intrinsics for an image size.

    Parameters
    ----------
    width, height : int

    Returns
    -------
    (3, 3) float64
        ``fx = fy = 1.2 * height``, ``cx = width / 2``, ``cy = height / 2``.
    """
    f = DEFAULT_FOCAL_PER_HEIGHT * float(height)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def intrinsics_matrix(intrinsics):
    """Normalise intrinsics to a (3, 3) float64 matrix ``A`` of eq. 10.

    Parameters
    ----------
    intrinsics : (3, 3) array_like, or mapping with ``fx``, ``fy``, ``cx``, ``cy``
        (the sample's ``camera.json``; an optional ``skew`` is the gamma of eq. 10).
    """
    if isinstance(intrinsics, dict):
        try:
            fx, fy, cx, cy = (float(intrinsics[k]) for k in ("fx", "fy", "cx", "cy"))
        except KeyError as exc:
            raise InputError(f"camera intrinsics lack {exc}; valid: a mapping with fx, fy, cx, cy") from None
        k = np.array([[fx, float(intrinsics.get("skew", 0.0)), cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    else:
        k = np.asarray(intrinsics, dtype=np.float64)
        if k.shape != (3, 3):
            raise InputError(f"camera intrinsics must be a 3x3 matrix, got shape {k.shape}")
    if not (np.all(np.isfinite(k)) and k[0, 0] > 0 and k[1, 1] > 0):
        raise InputError(f"camera intrinsics must be finite with positive focal lengths, got {k.tolist()}")
    return k


def project(points3d, matrix, intrinsics):
    """Project model points through a pose and a pinhole camera.

    Parameters
    ----------
    points3d : (k, 3) float64
    matrix : (4, 4) float64
    intrinsics : see :func:`intrinsics_matrix`

    Returns
    -------
    (k, 2) float64 pixels
    """
    k = intrinsics_matrix(intrinsics)
    cam = points3d @ matrix[:3, :3].T + matrix[:3, 3]
    uvw = cam @ k.T
    return uvw[:, :2] / uvw[:, 2:3]


def pose_matrix(rotation, translation):
    """(4, 4) float64 from a (3, 3) rotation and a (3,) translation."""
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = translation
    return m


def rotation_error_deg(ra, rb):
    """Angle of the rotation ``ra^T rb`` in degrees (0 when equal)."""
    c = (np.trace(np.asarray(ra).T @ np.asarray(rb)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def normalised_image_points(points2d, k):
    """Pixels to normalised camera coordinates ``(x0 / x2, x1 / x2)``.

    Parameters
    ----------
    points2d : (n, 2) float64
        Corner-origin pixels.
    k : (3, 3) float64
        Intrinsics.

    Returns
    -------
    (n, 2) float64
    """
    h = np.concatenate([points2d, np.ones((len(points2d), 1))], axis=1)
    return (h @ np.linalg.inv(k).T)[:, :2]


def _weak_perspective(xn, p):
    """Scaled-orthographic fit of normalised image points ``xn`` (k, 2) to ``p`` (k, 3).

    Returns two candidate (rotvec, t) pairs (the depth-mirror ambiguity), or [].
    """
    c = p.mean(axis=0)
    a = np.concatenate([p - c, np.ones((len(p), 1))], axis=1)
    sol, _, rank, _ = np.linalg.lstsq(a, xn, rcond=None)
    if rank < 4:
        return []
    m = sol[:3].T  # (2, 3): s * [r1; r2]
    u, s, vt = np.linalg.svd(m, full_matrices=False)
    scale = s.mean()
    if not np.isfinite(scale) or scale <= 0:
        return []
    out = []
    for rows in (u @ vt, (u @ vt) * np.array([1.0, 1.0, -1.0])):
        r = np.vstack([rows, np.cross(rows[0], rows[1])])
        tz = 1.0 / scale
        t_c = np.array([sol[3, 0] * tz, sol[3, 1] * tz, tz])  # camera position of the centroid
        t = t_c - r @ c
        out.append((Rotation.from_matrix(r).as_rotvec(), t))
    return out


def reprojection_residuals(x, p, xn):
    """Perspective reprojection residuals of a pose in normalised coordinates (``least_squares``' function).

    Parameters
    ----------
    x : (6,) float64
        Rotation vector then translation.
    p : (k, 3) float64
        Model points.
    xn : (k, 2) float64
        Their normalised image positions (:func:`normalised_image_points`).

    Returns
    -------
    (2 k,) float64
        Projected minus observed, x and y per point (depths under 1e-9 count as 1e-9).
    """
    cam = Rotation.from_rotvec(x[:3]).apply(p) + x[3:]
    z = cam[:, 2]
    z = np.where(np.abs(z) < 1e-9, 1e-9, z)
    return (cam[:, :2] / z[:, None] - xn).ravel()


def _refine(x0, p, xn, loss, f_scale):
    if loss == "linear":  # MINPACK's Levenberg-Marquardt: fastest for these tiny problems
        sol = least_squares(reprojection_residuals, x0, args=(p, xn), method="lm", x_scale="jac", max_nfev=400)
    else:
        sol = least_squares(reprojection_residuals, x0, args=(p, xn), loss=loss, f_scale=f_scale, method="trf",
                            x_scale="jac", max_nfev=200)
    if sol.x[5] <= 0 or not np.all(np.isfinite(sol.x)) or not _faces_camera(sol.x):
        return None
    return sol.x


def _faces_camera(x):
    """True when the model's +z (out of the face) points towards the camera (its points are visible)."""
    return Rotation.from_rotvec(x[:3]).as_matrix()[2, 2] < 0.0


def _starts(xn, p, extra):
    """Refinement starts: ``extra`` plus the two best weak-perspective fits of (xn, p)."""
    cands = []
    for rv, t in _weak_perspective(xn, p):
        if t[2] > 0 and _faces_camera(np.concatenate([rv, t])):
            x0 = np.concatenate([rv, t])
            r = reprojection_residuals(x0, p, xn).reshape(-1, 2)
            cands.append((float(np.median(np.hypot(r[:, 0], r[:, 1]))), len(cands), x0))
    cands.sort(key=lambda c: c[:2])
    return list(extra) + [c[2] for c in cands]


def estimate_pose(points2d, model3d, intrinsics, init=None, max_drop=2):
    """Head pose of one frame from 2D points and their generic 3D model points.

    Robust to up to ``max_drop`` bad points: when the robust fit on all
    points leaves a point beyond two robust scales, every subset that leaves
    out ``max_drop`` points is fitted (least trimmed squares: the pose whose
    best-fitting ``k - max_drop`` points fit best wins), and the pose is
    refined on the points it explains (within three robust sigmas of it, and
    never fewer than those within two robust scales: a uniform misfit of the
    generic model is not an outlier).

    Parameters
    ----------
    points2d : (k, 2) float64
        Image points, pixels (corner origin). Rows with NaN are ignored.
    model3d : (k, 3) float64
        The same points on the generic face model, cm.
    intrinsics : see :func:`intrinsics_matrix`
    init : (4, 4) float64, optional
        A starting pose (the previous frame's) tried besides the linear starts.
    max_drop : int
        At most this many points are treated as outliers.

    Returns
    -------
    PoseResult
        ``used`` indexes the rows of ``points2d``.
    """
    k = intrinsics_matrix(intrinsics)
    points2d = np.asarray(points2d, dtype=np.float64)
    model3d = np.asarray(model3d, dtype=np.float64)
    if points2d.shape[0] != model3d.shape[0] or points2d.shape[1:] != (2,) or model3d.shape[1:] != (3,):
        raise InputError(f"pose points must be (k, 2) and (k, 3) with the same k, got {points2d.shape} "
                         f"and {model3d.shape}")
    ok = np.all(np.isfinite(points2d), axis=1) & np.all(np.isfinite(model3d), axis=1)
    used = np.flatnonzero(ok)
    if len(used) < POSE_MIN_POINTS:
        raise GeometryError(f"3D head pose needs at least {POSE_MIN_POINTS} finite points, got {len(used)}")
    p, xn = model3d[used], normalised_image_points(points2d[used], k)
    f = 0.5 * (k[0, 0] + k[1, 1])
    extent = float(np.linalg.norm(np.ptp(points2d[used], axis=0)))
    scale_px = max(1.0, POSE_ROBUST_SCALE_FRACTION * extent)
    f_scale = scale_px / f
    n = len(used)
    warm = []
    if init is not None:
        init = np.asarray(init, dtype=np.float64)
        warm = [np.concatenate([Rotation.from_matrix(init[:3, :3]).as_rotvec(), init[:3, 3]])]

    def errors(x):
        return np.hypot(*(reprojection_residuals(x, p, xn).reshape(-1, 2) * f).T)

    x_all = None
    for x0 in _starts(xn, p, warm):
        x = _refine(x0, p, xn, "soft_l1", f_scale)
        if x is not None and (x_all is None or np.sum(errors(x) ** 2) < np.sum(errors(x_all) ** 2)):
            x_all = x
    if x_all is None:
        raise GeometryError("3D head pose: no pose in front of the camera fits the points "
                            "(degenerate points, or intrinsics that do not match the image)")
    x = x_all
    drop = min(max_drop, n - POSE_MIN_POINTS - 1)  # keep one point more than the minimum
    e_all = errors(x_all)
    if drop > 0 and e_all.max() > 2.0 * scale_px:
        # Least trimmed squares over every subset that leaves ``drop`` points out.
        h = n - drop
        best_cost = np.sort(errors(x_all) ** 2)[:h].sum()
        for out in combinations(range(n), drop):
            keep = np.setdiff1d(np.arange(n), out)
            for x0 in _starts(xn[keep], p[keep], [x_all])[:2]:
                xs = _refine(x0, p[keep], xn[keep], "linear", f_scale)
                if xs is None:
                    continue
                cost = np.sort(errors(xs) ** 2)[:h].sum()
                if cost < best_cost:
                    best_cost, x = cost, xs
        # outliers: beyond three robust sigmas (dof-corrected: 2h residuals, 6 unknowns),
        # never closer than two robust scales (generic-model mismatch is not an outlier)
        thr = max(3.0 * np.sqrt(best_cost / max(2 * h - 6, 1)), 2.0 * scale_px)
        inl = errors(x) <= thr
        if inl.sum() >= POSE_MIN_POINTS:
            xr = _refine(x, p[inl], xn[inl], "linear", f_scale)
            x = x if xr is None else xr
    err = errors(x)
    inl = err <= 3.0 * scale_px
    rms = float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else float(np.sqrt(np.mean(err ** 2)))
    m = pose_matrix(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:])
    return PoseResult(matrix=m, rms_px=rms, inliers=inl, used=used)


def pose_point_indices(layout, available=None):
    """Layout points used for head pose: ``layout.pose``, topped up from ``stable``, then ``pose_fallback``.

    Parameters
    ----------
    layout : Layout
    available : (n,) bool, optional
        Which points the frames have (tracked); pose points not available are
        skipped, and when fewer than 6 remain the layout's ``stable`` points
        (which move least with expression) that are available are added, and
        then while still fewer than 6 its ``pose_fallback`` points (which give
        depth to a pose from eye corners).

    Returns
    -------
    (k,) int64
    """
    n = layout.n
    avail = np.ones(n, bool) if available is None else np.asarray(available, bool)
    idx = [int(i) for i in np.asarray(layout.pose, dtype=np.int64) if avail[i]]
    for extra in (layout.stable, layout.pose_fallback):
        if len(idx) < 6:
            idx += [int(i) for i in np.asarray(extra, dtype=np.int64) if avail[i] and int(i) not in idx]
    return np.asarray(idx, dtype=np.int64)


def estimate_head_poses(points_seq, layout, model3d, intrinsics, count=None):
    """Per-frame 3D head poses of a tracked sequence (sec. 12.1), warm-started frame to frame.

    Parameters
    ----------
    points_seq : (F, n, 2) float64
        All layout points per frame, pixels; NaN for points not tracked.
    layout : Layout or (k,) int
        A layout (its ``pose`` points, see :func:`pose_point_indices`), or the
        explicit point indices to use.
    model3d : (n, 3) float64
        The generic face model's positions of every layout point, cm (NaN
        where unknown, e.g. teeth).
    intrinsics : see :func:`intrinsics_matrix`
    count : int or None
        Estimate only the first ``count`` frames (the same poses as for the whole
        sequence: each frame starts from the one before, and the points used are chosen
        over the whole sequence); None: every frame.

    Returns
    -------
    (F, 4, 4) float64
        Model to OpenCV camera transforms; NaN for the frames after ``count``.
    """
    seq = np.asarray(points_seq, dtype=np.float64)
    model3d = np.asarray(model3d, dtype=np.float64)
    if seq.ndim != 3 or seq.shape[2] != 2 or seq.shape[1] != model3d.shape[0]:
        raise InputError(f"points_seq must be (frames, n, 2) with n = {model3d.shape[0]} model points, "
                         f"got {seq.shape}")
    if hasattr(layout, "pose"):
        avail = np.all(np.isfinite(seq), axis=2).mean(axis=0) > 0.5
        avail &= np.all(np.isfinite(model3d), axis=1)
        idx = pose_point_indices(layout, avail)
    else:
        idx = np.asarray(layout, dtype=np.int64)
    out = np.full((len(seq), 4, 4), np.nan)
    prev = None
    for f, pts in enumerate(seq[: len(seq) if count is None else max(0, int(count))]):
        res = estimate_pose(pts[idx], model3d[idx], intrinsics, init=prev)
        out[f] = res.matrix
        prev = res.matrix
    return out


def smooth_poses(poses, sigma):
    """Gaussian smoothing of a pose sequence over time (quaternions and translations).

    Parameters
    ----------
    poses : (F, 4, 4) float64
    sigma : float
        Standard deviation in frames; 0 returns a copy.

    Returns
    -------
    (F, 4, 4) float64
    """
    from scipy.ndimage import gaussian_filter1d

    poses = np.array(poses, dtype=np.float64)
    if sigma <= 0 or len(poses) < 2:
        return poses
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()
    for f in range(1, len(q)):  # one hemisphere, so neighbouring quaternions average
        if q[f] @ q[f - 1] < 0:
            q[f] = -q[f]
    q = gaussian_filter1d(q, sigma, axis=0, mode="nearest")
    t = gaussian_filter1d(poses[:, :3, 3], sigma, axis=0, mode="nearest")
    out = np.tile(np.eye(4), (len(poses), 1, 1))
    out[:, :3, :3] = Rotation.from_quat(q / np.linalg.norm(q, axis=1, keepdims=True)).as_matrix()
    out[:, :3, 3] = t
    return out


def relative_head_motion(poses, reference=0):
    """Head motion relative to a reference frame, in the model's own frame.

    ``M_f = P_ref^-1 P_f``: the rigid transform that, applied to the model in
    its own coordinates (cm), moves the head from its reference-frame pose to
    frame f's as the camera sees it (``P_f = P_ref M_f``). It is the
    performer's head motion carried over to a subject whose mesh lives in the
    same model frame (the shot's ``/Shot/Head`` transform: identity at the
    reference frame, the performer's neutral).

    Parameters
    ----------
    poses : (F, 4, 4) float64
        Model to camera transforms (:func:`estimate_head_poses`).
    reference : int
        Row of the reference (neutral) frame.

    Returns
    -------
    (F, 4, 4) float64
    """
    poses = np.asarray(poses, dtype=np.float64)
    return np.linalg.inv(poses[reference])[None] @ poses

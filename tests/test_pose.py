"""3D head pose (sec. 12.1) recovers known synthetic poses, also with bad points."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdexpr.core import pose as P
from usdexpr.errors import GeometryError, InputError

# The ict134 pose points on the ICT-FaceKit neutral (cm, +y up, +z out of the face):
# hairline_c, hairline_1_r/l, hairline_2_r/l, then the inner eye corners (ibug 39, 42).
POSE_MODEL = np.array([
    [0.0, 11.6614, 8.01462], [-3.34808, 11.1127, 7.34731], [3.34808, 11.1127, 7.34731],
    [-6.04369, 10.0285, 4.80383], [6.04369, 10.0285, 4.80383],
    [-1.84379, 3.25192, 9.19574], [1.84411, 3.25239, 9.19552]])
HEAD_SIZE_CM = 18.0   # hairline to chin of the ICT neutral, the unit of translation errors
K = P.default_intrinsics(600, 800)

# Stated tolerances: 0.5 px tracker noise on a 600x800 frame, face at 50-70 cm.
ROT_TOL_DEG = 2.0
TRANS_TOL = 0.03      # fraction of head size


def _random_pose(rng):
    euler = rng.uniform(-20, 20, 3)   # yaw, pitch, roll in degrees
    r = Rotation.from_euler("yxz", euler, degrees=True).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    t = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(50, 70)])
    return P.pose_matrix(r, t)


def _errors(m, truth):
    return (P.rotation_error_deg(m[:3, :3], truth[:3, :3]),
            np.linalg.norm(m[:3, 3] - truth[:3, 3]) / HEAD_SIZE_CM)


def test_default_intrinsics_documented():
    k = P.default_intrinsics(600, 800)
    assert k[0, 0] == k[1, 1] == pytest.approx(960.0)
    assert (k[0, 2], k[1, 2]) == (300.0, 400.0)
    assert np.array_equal(P.intrinsics_matrix({"fx": 960, "fy": 960, "cx": 300, "cy": 400}), k)


def test_exact_points_give_exact_pose():
    truth = _random_pose(np.random.default_rng(1))
    res = P.estimate_pose(P.project(POSE_MODEL, truth, K), POSE_MODEL, K)
    assert np.allclose(res.matrix, truth, atol=1e-6)
    assert res.rms_px < 1e-6 and res.inliers.all()


@pytest.mark.parametrize("n_bad", [0, 1, 2])
def test_recovers_noisy_pose_with_bad_points(n_bad):
    rng = np.random.default_rng(10 + n_bad)
    worst_rot, worst_t = 0.0, 0.0
    for _ in range(4):
        truth = _random_pose(rng)
        uv = P.project(POSE_MODEL, truth, K) + rng.normal(0.0, 0.5, (len(POSE_MODEL), 2))
        bad = rng.choice(len(POSE_MODEL), n_bad, replace=False)
        for j in bad:  # a gross tracking error of 25-50 px
            d = rng.normal(size=2)
            uv[j] += d / np.linalg.norm(d) * rng.uniform(25, 50)
        res = P.estimate_pose(uv, POSE_MODEL, K)
        rot, t = _errors(res.matrix, truth)
        worst_rot, worst_t = max(worst_rot, rot), max(worst_t, t)
        assert not res.inliers[bad].any()
    assert worst_rot < ROT_TOL_DEG and worst_t < TRANS_TOL


def test_bad_points_would_spoil_a_plain_fit():
    """The robust solve matters: plain least squares on the same points is far off."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(5)
    truth = _random_pose(rng)
    uv = P.project(POSE_MODEL, truth, K)
    uv[[0, 5]] += [[40.0, -30.0], [-35.0, 25.0]]
    x0 = np.concatenate([Rotation.from_matrix(truth[:3, :3]).as_rotvec(), truth[:3, 3]])
    xn = P.normalised_image_points(uv, K)
    plain = least_squares(P.reprojection_residuals, x0, args=(POSE_MODEL, xn), method="lm").x
    plain_rot = P.rotation_error_deg(Rotation.from_rotvec(plain[:3]).as_matrix(), truth[:3, :3])
    robust_rot, _ = _errors(P.estimate_pose(uv, POSE_MODEL, K).matrix, truth)
    assert plain_rot > 3.0 and robust_rot < 0.5


def test_sequence_with_warm_start_and_layout_points():
    rng = np.random.default_rng(3)
    n = 10  # 7 pose points, 2 stable extras, 1 point the generic model lacks
    model = np.vstack([POSE_MODEL, [[-4.0, 3.0, 8.0], [4.0, 3.0, 8.0]], [[np.nan] * 3]])
    layout = SimpleNamespace(pose=np.arange(7), stable=np.array([7, 8, 5]), n=n, pose_fallback=np.zeros(0, np.int64))
    frames, truths = [], []
    base = _random_pose(rng)
    for f in range(6):
        d = Rotation.from_euler("y", 3.0 * f, degrees=True).as_matrix()
        m = base.copy()
        m[:3, :3] = base[:3, :3] @ d
        m[:3, 3] += [0.5 * f, 0.0, 0.0]
        truths.append(m)
        uv = np.full((n, 2), np.nan)
        uv[:9] = P.project(model[:9], m, K) + rng.normal(0, 0.3, (9, 2))
        frames.append(uv)
    poses = P.estimate_head_poses(np.array(frames), layout, model, K)
    assert poses.shape == (6, 4, 4)
    for m, truth in zip(poses, truths):
        rot, t = _errors(m, truth)
        assert rot < ROT_TOL_DEG and t < TRANS_TOL


def test_pose_points_fall_back_to_stable_points():
    layout = SimpleNamespace(pose=np.array([0, 1, 2, 3, 4, 5, 6]), stable=np.array([5, 6, 7, 8, 9]), n=12,
                             pose_fallback=np.array([10, 11]))
    avail = np.zeros(12, bool)
    avail[[5, 6, 7, 8, 9, 10, 11]] = True   # a tracker without hairline points
    assert list(P.pose_point_indices(layout, avail)) == [5, 6, 7, 8, 9, 10, 11]
    avail[[8, 9]] = False                     # eye corners only: the fallback gives depth
    assert list(P.pose_point_indices(layout, avail)) == [5, 6, 7, 10, 11]
    assert list(P.pose_point_indices(layout)) == [0, 1, 2, 3, 4, 5, 6]


def test_ict134_pose_from_track40_is_not_degenerate():
    from usdexpr.io.layouts import load_layout

    lay = load_layout("ict134")
    avail = np.zeros(lay.n, bool)
    avail[lay.subsets["track40"]] = True
    idx = P.pose_point_indices(lay, avail)
    assert 27 in idx.tolist() and not set(idx.tolist()) & {68, 69, 70, 71, 72}   # nose bridge, no hairline
    assert 27 not in lay.stable.tolist()                                          # it moves with the brows


def test_errors():
    with pytest.raises(GeometryError, match="at least"):
        P.estimate_pose(np.full((7, 2), np.nan), POSE_MODEL, K)
    with pytest.raises(InputError, match="same k"):
        P.estimate_pose(np.zeros((6, 2)), POSE_MODEL, K)
    with pytest.raises(InputError, match="fx, fy, cx, cy"):
        P.intrinsics_matrix({"fx": 1.0})


def test_generic_model_of_ict134_is_the_ict_neutral():
    from usdexpr.io.headmodel import generic_model_points
    from usdexpr.io.layouts import load_layout

    lay = load_layout("ict134")
    model = generic_model_points(lay)
    assert model.shape == (lay.n, 3) and np.isfinite(model).all()
    assert np.allclose(model[list(lay.pose)], POSE_MODEL, atol=1e-4)
    assert list(lay.pose) == [68, 69, 70, 71, 72, 39, 42]  # hairline + inner eye corners (the paper's choice)


def test_mediapipe_generic_model_recovers_pose():
    from usdexpr.io import headmodel
    from usdexpr.io.layouts import load_layout

    if headmodel.mediapipe_obj() is None:
        pytest.skip("MediaPipe's canonical_face_model.obj is not available")
    lay = load_layout("mediapipe478")
    model = headmodel.generic_model_points(lay)
    assert model.shape == (478, 3) and np.isnan(model).any(axis=1).sum() == 10   # irises have no generic point
    truth = _random_pose(np.random.default_rng(7))
    seq = P.project(np.nan_to_num(model), truth, K)[None]
    pose = P.estimate_head_poses(seq, lay, model, K)[0]
    assert np.allclose(pose, truth, atol=1e-5)

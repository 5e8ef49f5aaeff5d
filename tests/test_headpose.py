"""The map's 3D head pose estimates only the driver rows the frames mapped need, with the same poses."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdexpr.core import pose as P
from usdexpr.pipeline.headpose import pose_rows_needed, track_head_poses


def test_rows_needed_reach_the_last_row_the_neutral_and_the_smoothing_window():
    assert pose_rows_needed(None, 0, 240) == 240
    assert pose_rows_needed(np.arange(0, 48), 0, 240) == 48
    assert pose_rows_needed(np.array([10, 20]), 100, 240) == 101            # the neutral comes later
    assert pose_rows_needed(np.arange(0, 48), 0, 240, smooth=1.5) == 48 + 6  # int(4 * 1.5 + 0.5)
    assert pose_rows_needed(np.arange(200, 240), 0, 240, smooth=2.0) == 240


@pytest.fixture(scope="module")
def moving_track():
    """40 frames of the ict134 generic model's points seen by a head that turns and nods, 0.3 px noise;
    the neutral is frame 5 (row 4)."""
    from usdexpr.io.headmodel import generic_model_points
    from usdexpr.io.layouts import load_layout

    lay = load_layout("ict134")
    model = generic_model_points(lay)
    idx = np.flatnonzero(np.all(np.isfinite(model), axis=1))
    k = P.default_intrinsics(600, 800)
    rng = np.random.default_rng(7)
    frames = []
    for f in range(40):
        r = Rotation.from_euler("yxz", [15 * np.sin(f / 6), 8 * np.sin(f / 9), 3.0], degrees=True).as_matrix()
        m = P.pose_matrix(r @ np.diag([1.0, -1.0, -1.0]), np.array([0.1 * f, -1.0, 60.0]))
        frames.append(P.project(model[idx], m, k) + rng.normal(0, 0.3, (len(idx), 2)))
    track = SimpleNamespace(frames=np.array(frames), indices=idx, frame_numbers=np.arange(1, 41), neutral_frame=5)
    return track, lay, k


@pytest.mark.parametrize("smooth", [0.0, 1.5])
def test_poses_of_the_rows_mapped_are_those_of_the_whole_track(moving_track, smooth):
    track, lay, k = moving_track
    whole, ref = track_head_poses(track, lay, k, smooth=smooth)
    assert ref == 4 and np.isfinite(whole).all()
    rows = np.arange(10, 20)
    part, ref2 = track_head_poses(track, lay, k, smooth=smooth, rows=rows)
    n = pose_rows_needed(rows, ref, 40, smooth)
    assert ref2 == ref and n < 40
    last = max(int(rows.max()), ref) + 1
    assert np.array_equal(part[:last], whole[:last])   # bit for bit, the frames mapped and the neutral included
    assert np.isfinite(part[:n]).all() and np.isnan(part[n:]).all()
    assert np.array_equal(P.relative_head_motion(part, ref)[rows], P.relative_head_motion(whole, ref)[rows])

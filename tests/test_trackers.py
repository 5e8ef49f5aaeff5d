"""Driving-sequence readers: every source format, layout correspondence, lost-frame filling."""

import json

import numpy as np
import pytest

from usdexpr.errors import InputError, LayoutError, PointsFormatError
from usdexpr.io.points import write_points, write_sequence
from usdexpr.io.trackers import fill_lost, read_openface_csv, read_track, to_layout

from _mapping_fixtures import toy_layout, toy_sequence


def _openface_csv(path, frames, success=None, fps=30.0, face_id=0):
    """A synthetic OpenFace 2.0 FeatureExtraction CSV (its column layout, ', ' separators)."""
    F = len(frames)
    success = np.ones(F, int) if success is None else success
    head = ["frame", "face_id", "timestamp", "confidence", "success", "gaze_0_x"]
    head += [f"x_{i}" for i in range(68)] + [f"y_{i}" for i in range(68)] + [f"X_{i}" for i in range(68)]
    lines = [", ".join(head)]
    for f in range(F):
        row = [str(f + 1), str(face_id), f"{f / fps:.3f}", "0.98" if success[f] else "0", str(int(success[f])), "0.1"]
        pts = frames[f] if success[f] else np.zeros((68, 2))
        row += [f"{v:.3f}" for v in pts[:, 0]] + [f"{v:.3f}" for v in pts[:, 1]] + ["1.0"] * 68
        lines.append(", ".join(row))
    path.write_text("\n".join(lines) + "\n")


def test_json_sequence_roundtrip(tmp_path):
    lay, base = toy_layout()
    seq = toy_sequence(base, 8)
    write_sequence(tmp_path / "s.json", seq[:, ::2], layout="toy", indices=np.arange(0, 12, 2), fps=25)
    t = read_track(tmp_path / "s.json")
    assert t.fps == 25 and t.fps_given and t.source_layout == "toy"
    np.testing.assert_array_equal(t.indices, np.arange(0, 12, 2))
    np.testing.assert_allclose(t.frames, seq[:, ::2], atol=1e-4)
    np.testing.assert_array_equal(t.frame_numbers, np.arange(1, 9))


def test_npy_and_fps_override(tmp_path):
    _, base = toy_layout()
    seq = toy_sequence(base, 5)
    np.save(tmp_path / "s.npy", seq)
    t = read_track(tmp_path / "s.npy")
    assert not t.fps_given and t.fps == 24.0 and t.frames.shape == (5, 12, 2)
    assert read_track(tmp_path / "s.npy", fps=30).fps == 30.0
    np.save(tmp_path / "bad.npy", seq[0])
    with pytest.raises(PointsFormatError, match="frames, points, 2 or 3"):
        read_track(tmp_path / "bad.npy")


def test_folder_sorted_by_frame_number_with_gap(tmp_path):
    _, base = toy_layout()
    seq = toy_sequence(base, 6)
    d = tmp_path / "frames"
    # numbers 9, 10, 12, 100 written in an order that sorts wrongly as strings; 11 is missing
    for num, f in [(100, 5), (9, 0), (12, 3), (10, 1)]:
        write_points(d / f"frame.{num}.json", seq[f], layout="toy")
    t = read_track(d)
    np.testing.assert_array_equal(t.frame_numbers, np.arange(9, 101))
    np.testing.assert_allclose(t.frames[0], seq[0], atol=1e-6)
    np.testing.assert_allclose(t.frames[1], seq[1], atol=1e-6)
    np.testing.assert_allclose(t.frames[3], seq[3], atol=1e-6)
    assert np.isnan(t.frames[2]).all()  # frame 11 missing = lost
    assert t.source_layout == "toy"


def test_folder_of_pts_files(tmp_path):
    _, base = toy_layout()
    seq = toy_sequence(base, 3)
    d = tmp_path / "pts"
    d.mkdir()
    for f in range(3):
        body = "\n".join(f"{x + 0.5:.4f} {y + 0.5:.4f}" for x, y in seq[f])
        (d / f"img_{f + 1:04d}.pts").write_text(f"version: 1\nn_points: 12\n{{\n{body}\n}}\n")
    t = read_track(d)
    np.testing.assert_allclose(t.frames, seq, atol=1e-4)


def test_openface_csv(tmp_path):
    lay, _ = toy_layout(68, "big")
    rng = np.random.default_rng(1)
    frames = 100 + 50 * rng.random((10, 68, 2))
    success = np.ones(10, int)
    success[[3, 4]] = 0
    _openface_csv(tmp_path / "of.csv", frames, success, fps=30.0)
    t = read_openface_csv(tmp_path / "of.csv")
    assert t.source_layout == "ibug68" and abs(t.fps - 30.0) < 1e-6
    assert np.isnan(t.frames[[3, 4]]).all() and np.isfinite(t.frames[[0, 5, 9]]).all()
    np.testing.assert_allclose(t.frames[0], frames[0], atol=1e-3)
    filled = fill_lost(t)
    assert filled.lost_frames == 2 and filled.lost_points == 2 * 68
    # linear interpolation between frames 2 and 5
    np.testing.assert_allclose(filled.frames[3], frames[2] + (frames[5] - frames[2]) / 3, atol=1e-3)


def test_openface_not_openface(tmp_path):
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    with pytest.raises(PointsFormatError, match="x_0"):
        read_track(tmp_path / "x.csv")


def test_correspondence_subset(tmp_path):
    lay, base = toy_layout()
    seq = toy_sequence(base, 4)
    np.save(tmp_path / "s.npy", seq[:, ::2])  # 6 rows of layout "toy6"
    t = to_layout(read_track(tmp_path / "s.npy", source_layout="toy6"), lay)
    np.testing.assert_array_equal(t.indices, [0, 2, 4, 6, 8, 10])
    assert t.layout == "toy" and t.source_layout == "toy6"
    with pytest.raises(LayoutError, match="no correspondence from 'ibug68'.*valid source layouts: toy, toy6"):
        to_layout(read_track(tmp_path / "s.npy", source_layout="ibug68"), lay)
    with pytest.raises(LayoutError, match="cannot tell which layout"):
        to_layout(read_track(tmp_path / "s.npy"), lay)


def test_fill_lost_edges_and_refusal(tmp_path):
    lay, base = toy_layout()
    seq = toy_sequence(base, 10)
    seq[0] = np.nan            # lost first frame: held from frame 1
    seq[5:7, 3] = np.nan       # one point lost twice: interpolated
    np.save(tmp_path / "s.npy", seq)
    t = fill_lost(to_layout(read_track(tmp_path / "s.npy"), lay))
    assert t.lost_frames == 1 and t.lost_points == 12 + 2
    np.testing.assert_allclose(t.frames[0], seq[1])
    np.testing.assert_allclose(t.frames[5, 3], seq[4, 3] + (seq[7, 3] - seq[4, 3]) / 3)
    assert t.filled[0].all() and t.filled[5, 3] and not t.filled[5, 2]
    mostly = toy_sequence(base, 10)
    mostly[:6] = np.nan
    np.save(tmp_path / "m.npy", mostly)
    with pytest.raises(InputError, match="6 of 10 frames are lost"):
        fill_lost(read_track(tmp_path / "m.npy"))


def test_unknown_source(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_track(tmp_path / "nope.json")
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(InputError, match="unknown driving sequence format"):
        read_track(tmp_path / "a.txt")
    (tmp_path / "seq.json").write_text(json.dumps({"frames": [None, None]}))
    with pytest.raises(PointsFormatError, match="every frame is null"):
        read_track(tmp_path / "seq.json")

"""``usdexpr track``: MediaPipe Face Mesh on the real captures (the actress clip) and on photo folders.

The actress clip (``real_data``) is 640x360 at 24000/1001 fps; frames 240-243
are a smile with the head turned, one face. One tracked run of those frames
(``tracked``) serves most tests.
"""

import json
import sys

import numpy as np
import pytest

pytest.importorskip("mediapipe")

from usdexpr.cli.main import main  # noqa: E402
from usdexpr.errors import DependencyError  # noqa: E402

ACTRESS = "WolfgangLanger_Pexels.mp4"
W, H = 640, 360


def _run(capsys, *argv):
    rc = main(["track", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, out, err


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tracked(real_data, tmp_path_factory):
    """Frames 240-243 of the actress tracked with --images-out, through the CLI; (folder, --json output)."""
    import contextlib
    import io

    root = tmp_path_factory.mktemp("track")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["track", str(real_data / ACTRESS), "--out", str(root / "seq.json"), "--frames", "240-243",
                   "--images-out", str(root / "frames"), "--json"])
    assert rc == 0
    return root, json.loads(buf.getvalue())


def test_video_gives_478_points_per_frame_on_the_face(tracked):
    root, summary = tracked
    seq = json.loads((root / "seq.json").read_text())
    assert seq["layout"] == "mediapipe478"
    assert seq["fps"] == pytest.approx(24000 / 1001, abs=1e-9)
    assert seq["frame_numbers"] == [240, 241, 242, 243]
    assert summary["frames"] == 4 and summary["tracked"] == 4 and summary["null"] == 0
    assert summary["size"] == [W, H] and summary["first"] == 240 and summary["last"] == 243
    pts = np.array(seq["frames"], dtype=np.float64)
    assert pts.shape == (4, 478, 2) and np.isfinite(pts).all()
    lo, hi = pts.min(axis=1), pts.max(axis=1)
    # The face lies in the image, on its right half (she is right of centre), and is face-sized:
    # 150-300 px across and 200-330 px high in a 640x360 frame.
    assert (lo >= 0).all() and (hi[:, 0] <= W).all() and (hi[:, 1] <= H).all()
    assert (lo[:, 0] > W / 2 - 20).all()
    size = hi - lo
    assert ((size[:, 0] > 150) & (size[:, 0] < 300) & (size[:, 1] > 200) & (size[:, 1] < 330)).all()
    # Consecutive frames move little (tracking, not a new face each frame).
    assert np.abs(np.diff(pts, axis=0)).mean() < 3.0


def test_images_out_is_an_example_folder(tracked):
    from usdexpr.io.examples import find_examples, read_layout_points
    from usdexpr.io.images import read_image
    from usdexpr.io.layouts import load_layout

    root, _ = tracked
    found = find_examples(root / "frames")
    assert [name for name, _, _ in found] == [f"frame.{n:04d}" for n in range(240, 244)]
    layout = load_layout("mediapipe478")
    seq = np.array(json.loads((root / "seq.json").read_text())["frames"])
    for (name, pts_path, img_path), frame in zip(found, seq):
        assert json.loads(pts_path.read_text())["layout"] == "mediapipe478"
        pts = read_layout_points(pts_path, layout, size=(W, H))
        np.testing.assert_allclose(pts, frame, atol=1e-4)  # the sequence rounds to 4 decimals
        assert read_image(img_path).shape == (H, W, 3)


def test_same_input_gives_the_same_bytes(tracked, real_data, tmp_path, capsys):
    root, _ = tracked
    rc, _, _ = _run(capsys, real_data / ACTRESS, "--out", tmp_path / "seq.json", "--frames", "240-243",
                    "--images-out", tmp_path / "frames")
    assert rc == 0
    assert (tmp_path / "seq.json").read_bytes() == (root / "seq.json").read_bytes()
    assert _files(tmp_path / "frames") == _files(root / "frames")


def test_every_keeps_every_nth_frame_with_the_same_points(tracked, real_data, tmp_path, capsys):
    root, _ = tracked
    rc, out, _ = _run(capsys, real_data / ACTRESS, "--out", tmp_path / "seq.json", "--frames", "240-243",
                      "--every", "2", "--json")
    assert rc == 0 and json.loads(out)["frames"] == 2
    thin = json.loads((tmp_path / "seq.json").read_text())
    full = json.loads((root / "seq.json").read_text())
    assert thin["frame_numbers"] == [240, 242]
    assert thin["frames"] == [full["frames"][0], full["frames"][2]]


def test_points_are_in_the_corner_origin_convention(real_data):
    """Rescaling a frame 3x by pixel replication scales corner-origin points exactly by 3.

    MediaPipe's raw ``x * width`` (first pixel's centre at 0) would be off by +1 px there; with the half
    pixel added, the offset left is the tracker's noise (measured -0.15, +0.21 px over these frames).
    """
    import cv2

    from usdexpr.io.video import video_frames
    from usdexpr.pipeline.track import FaceMeshTracker

    offsets = []
    with FaceMeshTracker(static=True) as mesh:
        for _, rgb in video_frames(real_data / ACTRESS, 240, 243):
            a, _ = mesh(rgb)
            b, _ = mesh(cv2.resize(rgb, (3 * W, 3 * H), interpolation=cv2.INTER_NEAREST))
            offsets.append(np.median(b - 3 * a, axis=0))
    assert np.abs(np.mean(offsets, axis=0)).max() < 0.5


def _write_movie(path, frames):
    from usdexpr.io.movie import write_movie

    write_movie(frames, path, fps=10)


def _actress_frames(real_data, first, last):
    from usdexpr.io.video import video_frames

    return [rgb for _, rgb in video_frames(real_data / ACTRESS, first, last)]


def test_frames_without_a_face_are_null(real_data, tmp_path, capsys):
    face = _actress_frames(real_data, 240, 241)
    gray = np.full((H, W, 3), 128, np.uint8)
    _write_movie(tmp_path / "clip.mp4", [face[0], gray, face[1]])
    rc, out, _ = _run(capsys, tmp_path / "clip.mp4", "--out", tmp_path / "seq.json", "--images-out",
                      tmp_path / "frames", "--json")
    assert rc == 0
    summary = json.loads(out)
    assert (summary["frames"], summary["tracked"], summary["null_frames"]) == (3, 2, [1])
    seq = json.loads((tmp_path / "seq.json").read_text())
    assert seq["fps"] == 10 and seq["frames"][1] is None
    assert all(len(f) == 478 for f in (seq["frames"][0], seq["frames"][2]))
    assert sorted(_files(tmp_path / "frames")) == ["frame.0000.json", "frame.0000.png", "frame.0002.json",
                                                   "frame.0002.png"]


def test_a_video_without_a_face_is_an_error_and_writes_nothing(tmp_path, capsys):
    _write_movie(tmp_path / "gray.mp4", [np.full((64, 96, 3), v, np.uint8) for v in (100, 128)])
    rc, _, err = _run(capsys, tmp_path / "gray.mp4", "--out", tmp_path / "out" / "seq.json",
                      "--images-out", tmp_path / "out" / "frames")
    assert rc == 1
    assert "gray.mp4" in err and "no face found in any of the 2 frames" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gray.mp4"]


def test_a_file_that_is_not_a_video_is_an_error(tmp_path, capsys):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"not a movie at all\n" * 20)
    rc, _, err = _run(capsys, bad, "--out", tmp_path / "seq.json")
    assert rc == 1 and "broken.mp4" in err and "cannot decode it as a video" in err
    assert not (tmp_path / "seq.json").exists()


def test_frames_beyond_the_video_are_an_error(real_data, tmp_path, capsys):
    rc, _, err = _run(capsys, real_data / ACTRESS, "--out", tmp_path / "seq.json", "--frames", "500-510")
    assert rc == 1 and "the video has 472 frames" in err and "0-471" in err
    assert not (tmp_path / "seq.json").exists()


def test_photo_folder_gives_points_beside_each_photo(real_data, tmp_path, capsys):
    from usdexpr.io.examples import find_examples
    from usdexpr.io.images import write_image

    photos = tmp_path / "photos"
    for name, rgb in zip(("smile_a", "smile_b"), _actress_frames(real_data, 240, 241)):
        write_image(photos / f"{name}.png", rgb.astype(np.float32) / 255.0)
    rc, out, _ = _run(capsys, photos, "--json")
    assert rc == 0
    summary = json.loads(out)
    assert (summary["kind"], summary["frames"], summary["tracked"], summary["fps"]) == ("photos", 2, 2, None)
    assert [n for n, _, _ in find_examples(photos)] == ["smile_a", "smile_b"]
    for name in ("smile_a", "smile_b"):
        data = json.loads((photos / f"{name}.json").read_text())
        pts = np.array(data["points"])
        assert data["layout"] == "mediapipe478" and pts.shape == (478, 2) and np.isfinite(pts).all()
        assert (pts.min(axis=0) >= 0).all() and (pts.max(axis=0) <= [W, H]).all()
    # --out DIR: the same files in DIR, the photos' folder untouched.
    rc, _, _ = _run(capsys, photos, "--out", tmp_path / "points")
    assert rc == 0
    assert _files(tmp_path / "points") == {k: v for k, v in _files(photos).items() if k.endswith(".json")}


def test_a_photo_without_a_face_is_named_and_nothing_is_written(real_data, tmp_path, capsys):
    from usdexpr.io.images import write_image

    photos = tmp_path / "photos"
    write_image(photos / "a_face.png", _actress_frames(real_data, 240, 240)[0].astype(np.float32) / 255.0)
    write_image(photos / "flat.png", np.full((H, W, 3), 0.5, np.float32))
    rc, _, err = _run(capsys, photos, "--progress", "none")
    assert rc == 1
    assert f"{photos / 'flat.png'}: no face found in the photo" in err and len(err.strip().splitlines()) == 1
    rc, _, err = _run(capsys, photos, "--progress", "json")   # every photo is tracked, then the error
    lines = err.strip().splitlines()
    assert rc == 1 and len(lines) == 3 and lines[-1].endswith("nothing was written")
    for k, line in enumerate(lines[:2]):
        rec = json.loads(line)
        assert rec == {**rec, "what": "track", "frame": k, "done": k + 1, "total": 2, "output": None}
    assert sorted(p.name for p in photos.iterdir()) == ["a_face.png", "flat.png"]


def test_an_empty_folder_is_an_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    rc, _, err = _run(capsys, tmp_path / "empty")
    assert rc == 1 and "no photos in the folder" in err


def test_usage_errors_exit_2(tmp_path, capsys):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"x")
    (tmp_path / "photos").mkdir()
    for argv in ([video], [video, "--out", tmp_path / "seq.usda"], [video, "--out", tmp_path / "s.json", "--every", "0"],
                 [tmp_path / "photos", "--frames", "1-2"], [tmp_path / "photos", "--images-out", tmp_path / "i"]):
        with pytest.raises(SystemExit) as e:
            main(["track", *map(str, argv)])
        assert e.value.code == 2
    capsys.readouterr()


def test_without_mediapipe_the_error_says_what_to_install(monkeypatch):
    from usdexpr.pipeline.track import FaceMeshTracker

    monkeypatch.setitem(sys.modules, "mediapipe.python.solutions", None)
    with pytest.raises(DependencyError, match=r"tracking needs MediaPipe: pip install 'usdexpr\[track\]'"):
        FaceMeshTracker(static=True)


def test_several_faces_keep_the_largest_with_one_warning(real_data, tmp_path, capsys):
    import cv2

    from usdexpr.io.images import write_image

    face = _actress_frames(real_data, 240, 240)[0]
    canvas = np.full((H, W + 448, 3), 90, np.uint8)
    canvas[:, :W] = face
    canvas[54:306, W:] = cv2.resize(face, (448, 252), interpolation=cv2.INTER_AREA)  # the same face at 0.7x
    write_image(tmp_path / "photos" / "two.png", canvas.astype(np.float32) / 255.0)
    rc, out, err = _run(capsys, tmp_path / "photos", "--json")
    assert rc == 0 and json.loads(out)["multiple_faces"] == ["two"]
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert warnings == ["usdexpr track: warning: more than one face in 1 photos, the largest was tracked: two"]
    pts = np.array(json.loads((tmp_path / "photos" / "two.json").read_text())["points"])
    # The full-size face lies right of centre in the left 640 columns; the small copy's starts beyond 640 + 200.
    assert pts[:, 0].min() > W / 2 - 20 and pts[:, 0].max() < W

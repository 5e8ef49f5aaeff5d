"""Nothing lost, nothing half-written, no traceback: durable writes, checked readers, exit codes.

Each test is a regression test of a defect a hostile user found: a full disk that truncated and
replaced a good image, fps that USD cannot open, half of a command's output left behind, Python
tracebacks from malformed inputs and corrupted subjects, inputs whose values drive allocations,
silently accepted bad values, and messages that named temporary files or printed 300 digits.
The full-disk tests mount a small tmpfs (they run as root) and skip, naming why, where mounting is
not allowed; the same failures are also injected by monkeypatching ``os.fsync``.
"""

import base64
import contextlib
import csv
import errno
import json
import os
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _synthetic_subject import tiny_subject  # noqa: E402

from usdexpr.cli.main import main  # noqa: E402
from usdexpr.errors import OutputError, PointsFormatError, StageError  # noqa: E402
from usdexpr.io.atomic import write_text  # noqa: E402
from usdexpr.io.images import read_image, write_image  # noqa: E402
from usdexpr.io.points import read_points, read_sequence  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny subject written as an asset, and a points file of its 'up' example."""
    from usdexpr.io.points import write_points
    from usdexpr.io.subject import write_subject

    root = tmp_path_factory.mktemp("robust")
    s = tiny_subject(teeth=True)
    write_subject(s, root / "subject" / "subject.usda")
    write_points(root / "up.json", s.example("up").points, layout=s.layout.name)
    return root


@contextlib.contextmanager
def small_disk(tmp_path, size="256k"):
    """A tmpfs of ``size`` mounted under ``tmp_path`` (skips when mounting is not allowed)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {(r.stderr or r.stdout).strip() or 'mount failed'}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def fill(mnt, leave=16384):
    """Fill the file system at ``mnt`` but ``leave`` bytes."""
    st = os.statvfs(mnt)
    free = st.f_bavail * st.f_frsize
    with open(mnt / "filler", "wb") as f:
        with contextlib.suppress(OSError):
            f.write(b"\0" * max(free - leave, 0))


def leftovers(folder):
    return sorted(p.name for p in Path(folder).iterdir() if p.name.startswith("."))


def run(argv, capsys):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    err = cap.err + cap.out
    assert "Traceback" not in err and "internal error" not in err, err
    return rc, err


# -- 1, 4: durable atomic writes ------------------------------------------------------------------

def test_full_disk_keeps_the_old_image_and_names_the_reason(tmp_path):
    rng = np.random.default_rng(0)
    with small_disk(tmp_path) as mnt:
        for ext in (".png", ".tif", ".exr", ".jpg"):
            write_image(mnt / f"z{ext}", np.full((8, 8, 3), 0.5))
        good = {ext: (mnt / f"z{ext}").read_bytes() for ext in (".png", ".tif", ".exr", ".jpg")}
        fill(mnt)
        for ext in good:
            with pytest.raises(OutputError, match=r"z\%s: .*(no space|truncated|write failed)" % ext) as exc:
                write_image(mnt / f"z{ext}", rng.random((300, 300, 3)))
            assert ".z." not in str(exc.value)  # no temporary name in the message
            assert (mnt / f"z{ext}").read_bytes() == good[ext]
        with pytest.raises(OutputError, match="no space left on device"):
            write_text(mnt / "z.json", "x" * 100_000)
        assert leftovers(mnt) == []


def test_full_disk_usd_and_movie_keep_the_old_file(tmp_path):
    from pxr import Sdf, Usd, Vt

    from usdexpr.io.movie import write_movie
    from usdexpr.io.stages import export_layer

    rng = np.random.default_rng(1)
    with small_disk(tmp_path) as mnt:
        (mnt / "s.usda").write_text("#usda 1.0\n")
        (mnt / "m.mp4").write_bytes(b"old movie")
        fill(mnt)
        layer = Sdf.Layer.CreateAnonymous(".usda")
        stage = Usd.Stage.Open(layer)
        stage.DefinePrim("/A").CreateAttribute("x", Sdf.ValueTypeNames.DoubleArray).Set(
            Vt.DoubleArray(rng.random(50_000).tolist()))
        with pytest.raises(OutputError, match="s.usda: cannot write the stage .*No space left") as exc:
            export_layer(layer, mnt / "s.usda")
        assert "pxrInternal" not in str(exc.value) and ".s." not in str(exc.value)
        assert (mnt / "s.usda").read_text() == "#usda 1.0\n"
        with pytest.raises(OutputError, match="m.mp4: cannot write the movie"):
            write_movie((rng.random((240, 320, 3)) for _ in range(20)), mnt / "m.mp4", 24)
        assert (mnt / "m.mp4").read_bytes() == b"old movie"
        assert leftovers(mnt) == []


def test_synth_and_import_curves_on_a_full_disk_exit_1_and_replace_nothing(tiny, tmp_path, capsys):
    with small_disk(tmp_path, "128k") as mnt:
        write_image(mnt / "z.png", np.full((4, 4, 3), 0.25))
        good = (mnt / "z.png").read_bytes()
        fill(mnt, leave=0)
        rc, err = run(["synth", tiny / "subject/subject.usda", tiny / "up.json", "--out", mnt / "z.png"], capsys)
        assert rc == 1 and "z.png" in err and "wrote" not in err
        assert (mnt / "z.png").read_bytes() == good
        seq = tmp_path / "seq.json"
        seq.write_text(json.dumps({"fps": 24, "frames": [[[100.0 + f + i % 7, 200.0 + i] for i in range(134)]
                                                          for f in range(40)]}))
        rc, err = run(["import-curves", seq, "--layout", "ict134", "--out", mnt / "d.usda"], capsys)
        assert rc == 1 and "d.usda" in err and not (mnt / "d.usda").exists()
        assert leftovers(mnt) == []


def test_injected_enospc_at_fsync_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "p.json"
    target.write_text("old")
    real = os.fsync

    def failing(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", failing)
    for write in (lambda: write_text(target, "new"), lambda: write_image(tmp_path / "p.png", np.zeros((4, 4, 3)))):
        with pytest.raises(OutputError, match="no space left on device"):
            write()
    monkeypatch.setattr(os, "fsync", real)
    assert target.read_text() == "old" and not (tmp_path / "p.png").exists()
    assert leftovers(tmp_path) == []


def test_synth_checks_every_output_before_writing_the_first(tiny, tmp_path, capsys):
    (tmp_path / "afile").write_text("")
    subject, pts = tiny / "subject/subject.usda", tiny / "up.json"
    for extra in (["--weights-out", tmp_path / "afile/w.json"], ["--weights-out", tmp_path / "w.txt"]):
        rc, err = run(["synth", subject, pts, "--out", tmp_path / "z.png", *extra], capsys)
        assert rc == 1 and "--weights-out" in err or "afile" in err
        assert not (tmp_path / "z.png").exists()
    rc, err = run(["synth", subject, pts, "--out", tmp_path / "afile/z.png"], capsys)
    assert rc == 1 and "afile is a file" in err
    rc, err = run(["synth", subject, pts, "--out", tmp_path / "z.bmpx"], capsys)
    assert rc == 1 and ".png" in err and ".exr" in err  # the valid extensions
    rc, _ = run(["synth", subject, pts, "--out", tmp_path / "z.png", "--weights-out", tmp_path / "w.json"], capsys)
    assert rc == 0 and (tmp_path / "z.png").is_file() and json.loads((tmp_path / "w.json").read_text())["weights"]


def test_tif_and_exr_bytes_do_not_depend_on_the_time(tmp_path):
    img = np.random.default_rng(2).random((6, 5, 3))
    for ext in (".tif", ".exr", ".png"):
        write_image(tmp_path / f"a{ext}", img)
        time.sleep(1.05) if ext == ".tif" else None
        write_image(tmp_path / f"b{ext}", img)
        assert (tmp_path / f"a{ext}").read_bytes() == (tmp_path / f"b{ext}").read_bytes(), ext


# -- 3: frame rates ---------------------------------------------------------------------------------

@pytest.mark.parametrize("fps", [-24, "fast", 0, 1e400, None])
def test_import_curves_refuses_unusable_fps(tmp_path, capsys, fps):
    frames = [[[10.0 + f, 20.0 + i] for i in range(134)] for f in range(6)]
    text = json.dumps({"fps": fps, "frames": frames}) if fps is not None else \
        '{"fps": NaN, "frames": ' + json.dumps(frames) + "}"
    (tmp_path / "seq.json").write_text(text.replace("Infinity", "1e400"))
    rc, err = run(["import-curves", tmp_path / "seq.json", "--layout", "ict134", "--out", tmp_path / "d.usda"], capsys)
    assert rc == 1 and "seq.json" in err and ("fps" in err or "NaN" in err)
    assert not (tmp_path / "d.usda").exists()


@pytest.mark.parametrize("fps", ["inf", "nan", "-1", "0"])
def test_import_curves_fps_flag_is_a_usage_error(tmp_path, capsys, fps):
    (tmp_path / "seq.json").write_text(json.dumps({"frames": [[[1.0, 2.0]] * 134] * 3}))
    with pytest.raises(SystemExit) as exc:
        main(["import-curves", str(tmp_path / "seq.json"), "--layout", "ict134", "--out", str(tmp_path / "d.usda"),
              "--fps", fps])
    assert exc.value.code == 2 and "--fps" in capsys.readouterr().err


# -- 5, 7, 9: checked readers ----------------------------------------------------------------------

BAD_POINTS = {
    "null.json": ('{"points": null}', "'points' must be a list"),
    "deep.json": ("[" * 100_000 + "]" * 100_000, "nests deeper"),
    "deepobj.json": ('{"points": ' + "[" * 100_000 + "]" * 100_000 + "}", "nests deeper"),
    "indices.json": ('{"indices": "abc", "points": [[1, 2]]}', "'indices' must be a list"),
    "half.json": ('{"indices": [0.5], "points": [[1, 2]]}', r"'indices'\[0\] is 0.5"),
    "string.json": ('{"points": [["1", 2]]}', "is a string"),
    "bool.json": ('{"points": [[true, 2]]}', "true/false"),
    "inf.json": ('{"points": [[1e400, 2]]}', "not finite"),
    "nan.json": ('{"points": [[NaN, 2]]}', "NaN is not a JSON number"),
    "row.json": ('{"points": [[1, 2, 3, 4]]}', "2 or 3 coordinates"),
    "bad.pts": ("version: 1\nn_points: x\n{\n1 2\n}\n", "n_points is 'x'"),
    "inf.pts": ("version: 1\nn_points: 1\n{\ninf 2\n}\n", "not finite"),
    "bad.csv": ("x,y\n1,abc\n", "not a number"),
    "inf.csv": ("x,y\n1,inf\n", "not finite"),
}


@pytest.mark.parametrize("name", sorted(BAD_POINTS))
def test_points_readers_refuse_malformed_files_by_name(tmp_path, name):
    text, match = BAD_POINTS[name]
    (tmp_path / name).write_text(text)
    with pytest.raises(PointsFormatError, match=match) as exc:
        read_points(tmp_path / name)
    assert str(exc.value).startswith(str(tmp_path / name)) and len(str(exc.value)) < 300


def test_npy_points_must_be_real_finite_and_shaped(tmp_path):
    for name, arr, match in (("c.npy", np.zeros((9, 2), complex), "dtype complex128"),
                             ("b.npy", np.zeros((9, 2), bool), "dtype bool"),
                             ("i.npy", np.full((9, 2), np.inf), "infinite"),
                             ("s.npy", np.zeros((9, 4)), r"\(n, 2\) or \(n, 3\)")):
        np.save(tmp_path / name, arr)
        with pytest.raises(PointsFormatError, match=match):
            read_points(tmp_path / name)


def test_sequence_reader_refuses_null_frames_and_bad_indices(tmp_path):
    for text, match in (('{"frames": null}', "'frames' must be a list"),
                        ('{"frames": []}', "'frames' is empty"),
                        ('{"frames": [null, null]}', "every frame is null"),
                        ('{"indices": "abc", "frames": [[[1, 2]]]}', "'indices' must be a list"),
                        ('{"indices": [0, 0], "frames": [[[1, 2], [3, 4]]]}', "repeats"),
                        ('{"fps": "fast", "frames": [[[1, 2]]]}', "'fps' is \"fast\"")):
        (tmp_path / "s.json").write_text(text)
        with pytest.raises(PointsFormatError, match=match):
            read_sequence(tmp_path / "s.json")


def openface(path, frames):
    hdr = ["frame", "face_id", "timestamp", "confidence", "success"] + [f"x_{i}" for i in range(68)] + \
        [f"y_{i}" for i in range(68)]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(hdr)
        for i, fr in enumerate(frames):
            w.writerow([fr, 0, 0.04 * i, 0.98, 1] + [100 + i + j for j in range(68)] + [200 + j for j in range(68)])


@pytest.mark.parametrize("frame", ["nan", "inf", "1e9", "2.5", "-3"])
def test_openface_frame_numbers_are_checked_before_allocating(tmp_path, capsys, frame):
    openface(tmp_path / "of.csv", [1, frame])
    tracemalloc.start()
    rc, err = run(["import-curves", tmp_path / "of.csv", "--layout", "ict134", "--out", tmp_path / "d.usda"], capsys)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert rc == 1 and "of.csv" in err and "frame" in err
    assert peak < 64 << 20


def test_a_folder_with_a_huge_frame_number_is_refused_before_allocating(tmp_path, capsys):
    from usdexpr.io.points import write_points

    folder = tmp_path / "frames"
    for n in (1, 2, 1_000_000):
        write_points(folder / f"frame.{n:04d}.json", np.full((478, 2), 10.0))
    tracemalloc.start()
    rc, err = run(["import-curves", folder, "--layout", "mediapipe478", "--out", tmp_path / "d.usda"], capsys)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert rc == 1 and "1000000" in err and "lost" in err or "at most" in err
    assert peak < 64 << 20


def test_a_60_row_npy_is_not_taken_as_ibug68(tmp_path, capsys):
    np.save(tmp_path / "t.npy", np.random.default_rng(3).random((5, 60, 2)) * 100)
    rc, err = run(["import-curves", tmp_path / "t.npy", "--layout", "ict134", "--source-layout", "ibug68",
                   "--out", tmp_path / "d.usda"], capsys)
    assert rc == 1 and "60 points" in err and "68" in err


def test_messages_name_the_file_short_numbers_and_folders(tiny, tmp_path, capsys):
    (tmp_path / "big.json").write_text(json.dumps({"points": [[1e300, 2.0]] * 9}))
    rc, err = run(["synth", tiny / "subject/subject.usda", tmp_path / "big.json", "--out", tmp_path / "z.png"], capsys)
    assert rc == 1 and "1e+300" in err and "0" * 30 not in err
    (tmp_path / "folder.json").mkdir()
    with pytest.raises(PointsFormatError, match="is a folder"):
        read_points(tmp_path / "folder.json")
    write_image(tmp_path / "t.png", np.random.default_rng(4).random((64, 64, 3)))
    (tmp_path / "t.png").write_bytes((tmp_path / "t.png").read_bytes()[:200])
    with pytest.raises(Exception) as exc:
        read_image(tmp_path / "t.png")
    assert "()" not in str(exc.value) and "t.png" in str(exc.value)
    (tmp_path / "bad.usda").write_text("#usda 1.0\ndef X \"a\" { garbage")
    rc, err = run(["validate", tmp_path / "bad.usda"], capsys)
    assert rc == 1 and "pxrInternal" not in err and "bad.usda" in err


# -- 5, 7, 8: subjects checked when opened --------------------------------------------------------

def corrupt(tiny, tmp_path, how):
    import shutil

    from pxr import Gf, Usd, Vt

    dst = tmp_path / "subject"
    shutil.copytree(tiny / "subject", dst)
    stage = Usd.Stage.Open(str(dst / "subject.usda"))
    root = stage.GetPrimAtPath("/Subject")
    ex = stage.GetPrimAtPath("/Subject/Examples").GetChildren()[1]
    if how == "points":
        ex.GetAttribute("expr:points").Set(Vt.Vec2dArray([Gf.Vec2d(1, 2)] * 5))
    elif how == "nan":
        ex.GetAttribute("expr:points").Set(Vt.Vec2dArray([Gf.Vec2d(float("nan"), 2)] * 9))
    elif how == "size":
        root.GetAttribute("expr:imageSize").Set(Gf.Vec2i(100000, 100000))
    elif how == "texture":
        (dst / "textures" / "up.png").write_bytes(b"not a png")
    elif how == "standard":
        root.GetAttribute("expr:standard").Set(Vt.Vec2dArray([Gf.Vec2d(1, 2)] * 3))
    stage.GetRootLayer().Save()
    return dst / "subject.usda"


@pytest.mark.parametrize("how", ["points", "nan", "size", "texture", "standard"])
def test_corrupted_subjects_give_findings_not_tracebacks(tiny, tmp_path, capsys, how):
    subject = corrupt(tiny, tmp_path, how)
    for argv in (["synth", subject, tiny / "up.json", "--out", tmp_path / "z.png"],
                 ["infer", subject, tiny / "up.json", "--out", tmp_path / "f.json"],
                 ["inspect", subject],
                 ["edit", subject, "--port", "0", "--out", tmp_path / "edits"]):
        rc, err = run(argv, capsys)
        assert rc == 1 and "subject.usda" in err and "not a usable subject asset" in err, (argv[0], err)
    assert not (tmp_path / "z.png").exists() and not (tmp_path / "f.json").exists()


def test_edit_refuses_an_out_file_before_serving(tiny, tmp_path, capsys):
    (tmp_path / "afile").write_text("")
    rc, err = run(["edit", tiny / "subject/subject.usda", "--port", "0", "--out", tmp_path / "afile"], capsys)
    assert rc == 1 and "afile" in err and "serving" not in err


def test_editor_load_answers_4xx_to_malformed_uploads(tiny, tmp_path):
    from usdexpr.editor.engine import SubjectEngine
    from usdexpr.editor.server import create_app

    app = create_app(SubjectEngine(tiny_subject(teeth=True)), tmp_path / "out")
    client = app.test_client()
    sid = client.post("/api/session", json={}).get_json()["sid"]
    for text in ('{"points": null}', "[" * 100_000 + "]" * 100_000, '{"points": [["1", 2]]}',
                 '{"indices": "abc", "points": [[1, 2]]}'):
        r = client.post("/api/load", json={"sid": sid, "filename": "p.json",
                                           "data": base64.b64encode(text.encode()).decode()})
        assert 400 <= r.status_code < 500, (text[:30], r.status_code, r.get_json())
        assert ".upload-" not in r.get_json()["error"]
    assert leftovers(tmp_path / "out") == []


def test_open_stage_of_a_folder_or_garbage_is_a_stage_error(tmp_path):
    from usdexpr.io.stages import open_stage

    with pytest.raises(StageError, match="is a folder"):
        open_stage(tmp_path)
    (tmp_path / "x.usdc").write_bytes(b"PXR-USDC" + b"\0" * 40)
    with pytest.raises(StageError, match="x.usdc: cannot open as a USD stage") as exc:
        open_stage(tmp_path / "x.usdc")
    assert "pxrInternal" not in str(exc.value) and "line" not in str(exc.value)


@pytest.mark.parametrize("command", [["map", "--subject", "s.usda", "--driver", "d.usda", "--out", "o.usda"],
                                     ["demo", "--out", "o"],
                                     ["job", "--subject", "s.usda", "--driver", "d.usda", "--out", "o",
                                      "--chunk", "4"]])
@pytest.mark.parametrize("sigma", ["nan", "inf", "1e9", "-1", "fast"])
def test_smooth_is_checked_before_allocating(command, sigma, capsys):
    """--smooth nan or 1e9 asked for a 60 GiB kernel: any value outside 0..MAX_SMOOTH frames is a usage error."""
    with pytest.raises(SystemExit) as e:
        main([*command, "--smooth", sigma])
    assert e.value.code == 2
    assert "--smooth" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["render", "shot.usda", "--out", "frames"], ["sample", "--out", "o"],
                                     ["build", "examples", "--layout", "ict134", "--out", "s.usda"]])
def test_size_is_bounded_before_allocating(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([*command, "--size", "100000x100000"])
    assert e.value.code == 2
    assert "--size" in capsys.readouterr().err


def test_nan_pixels_in_an_exr_photo_are_refused_by_name(tmp_path):
    from usdexpr.errors import ImageReadError
    from usdexpr.io.examples import read_photo

    img = np.full((6, 8, 3), 0.5, np.float32)
    img[2, 5] = np.nan
    write_image(tmp_path / "ex.exr", img)
    with pytest.raises(ImageReadError, match=r"ex.exr: 1 pixels are NaN or infinite \(first at x=5, y=2\)"):
        read_photo(tmp_path / "ex.exr")


def test_fold_messages_name_margin_points_as_such():
    from usdexpr.core.standard import triangle_text
    from usdexpr.io.layouts import load_layout

    lay = load_layout("ict134")
    assert triangle_text(lay, [3, lay.n, lay.n + 6]) == "[3, margin 0, margin 6]"


def test_an_empty_sequence_says_it_has_no_frames(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps({"layout": "ict134", "frames": []}))
    with pytest.raises(PointsFormatError, match="'frames' is empty"):
        read_sequence(tmp_path / "s.json")


def test_the_editor_takes_the_points_synth_takes(tiny):
    """The editor's bounds are synth's (io.points.point_bounds): what it accepts and saves, synth reads."""
    from usdexpr.editor.engine import SubjectEngine
    from usdexpr.errors import InputError
    from usdexpr.io.points import check_points, point_bounds
    from usdexpr.io.subject import read_subject

    engine = SubjectEngine(read_subject(tiny / "subject/subject.usda"))
    (x0, y0), (x1, y1) = point_bounds(engine.size)
    pts = np.array(engine.neutral_points)
    for x in (x0, x1):
        pts[0] = (x, pts[0, 1])
        engine.check_points(pts)
        check_points(pts, "p", len(pts), image_size=engine.size)
    pts[0] = (x1 + 0.5, pts[0, 1])
    with pytest.raises(InputError):
        engine.check_points(pts)
    with pytest.raises(PointsFormatError):
        check_points(pts, "p", len(pts), image_size=engine.size)
    assert np.all(engine.infer(np.array([0]), np.array([[x1 + 50.0, y1 + 50.0]])) <= [x1, y1])


def test_degenerate_points_name_their_file(tiny, tmp_path, capsys):
    from usdexpr.io.points import write_points

    sub = tiny / "subject/subject.usda"
    from usdexpr.io.subject import read_subject

    n = read_subject(sub, load_textures=False).layout.n
    write_points(tmp_path / "same.json", np.full((n, 2), 20.0))
    rc, err = run(["synth", sub, tmp_path / "same.json", "--out", tmp_path / "o.png"], capsys)
    assert rc == 1 and "same.json" in err and not (tmp_path / "o.png").exists()

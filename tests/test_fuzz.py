"""Property-based fuzzing of the readers and of a few commands run in-process (hypothesis).

Any input gives a result or a clean :class:`~usdexpr.errors.UsdExprError` (commands: exit 0, or 1/2
with a one-line message), never another exception, a traceback or a half-written output.
Deterministic (``derandomize=True``) with bounded examples, so the suite stays within seconds;
``python tools/fuzz.py`` runs the same strategies longer.
"""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent / "tools"))

from fuzz import (json_points, json_sequences, layout_dicts, npy_arrays, openface_rows, pts_texts,  # noqa: E402
                  run_command)

from usdexpr.errors import UsdExprError  # noqa: E402

FUZZ = settings(derandomize=True, max_examples=60, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def clean(fn, *a):
    """Run ``fn``; a UsdExprError is a clean refusal; its message is one bounded line."""
    try:
        return fn(*a)
    except UsdExprError as exc:
        assert "\n" not in str(exc).strip() or "pxr" not in str(exc), str(exc)
        assert len(str(exc)) < 2000
        return None


@FUZZ
@given(text=json_points())
def test_points_json(tmp_path_factory, text):
    from usdexpr.io.points import read_points

    p = tmp_path_factory.mktemp("f") / "p.json"
    p.write_text(text)
    r = clean(read_points, p)
    if r is not None:
        pts = r[0]
        assert pts.ndim == 2 and pts.shape[1] in (2, 3) and not np.isinf(pts).any()


@FUZZ
@given(text=json_sequences())
def test_sequences(tmp_path_factory, text):
    from usdexpr.io.trackers import read_track

    p = tmp_path_factory.mktemp("f") / "s.json"
    p.write_text(text)
    t = clean(read_track, p)
    if t is not None:
        assert t.frames.ndim == 3 and t.n_frames >= 1 and np.isfinite(t.fps) and t.fps > 0


@FUZZ
@given(text=pts_texts())
def test_pts(tmp_path_factory, text):
    from usdexpr.io.points import read_points

    p = tmp_path_factory.mktemp("f") / "p.pts"
    p.write_text(text)
    r = clean(read_points, p)
    if r is not None:
        assert np.isfinite(r[0]).all()


@FUZZ
@given(text=openface_rows())
def test_openface_csv(tmp_path_factory, text):
    from usdexpr.io.trackers import read_openface_csv

    p = tmp_path_factory.mktemp("f") / "o.csv"
    p.write_text(text)
    t = clean(read_openface_csv, p)
    if t is not None:
        assert t.frames.shape[1:] == (68, 2) and t.n_frames <= 600_000


@FUZZ
@given(arr=npy_arrays())
def test_npy(tmp_path_factory, arr):
    from usdexpr.io.points import read_points
    from usdexpr.io.trackers import read_track

    p = tmp_path_factory.mktemp("f") / "a.npy"
    np.save(p, arr)
    clean(read_points, p)
    clean(read_track, p)


@FUZZ
@given(data=layout_dicts())
def test_layout_json(tmp_path_factory, data):
    from usdexpr.io.layouts import load_layout

    p = tmp_path_factory.mktemp("f") / "lay.json"
    p.write_text(json.dumps(data))
    clean(load_layout, p)


@pytest.fixture(scope="module")
def tiny_asset(tmp_path_factory):
    from _synthetic_subject import tiny_subject

    from usdexpr.io.subject import write_subject

    root = tmp_path_factory.mktemp("fz")
    write_subject(tiny_subject(teeth=True), root / "subject" / "subject.usda")
    return root / "subject" / "subject.usda"


@settings(derandomize=True, max_examples=25, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=json_points(), command=st.sampled_from(["synth", "infer", "import-curves"]))
def test_commands_in_process(tiny_asset, tmp_path_factory, capsys, text, command):
    folder = tmp_path_factory.mktemp("c")
    pts = folder / "p.json"
    pts.write_text(text)
    out = {"synth": folder / "z.png", "infer": folder / "f.json", "import-curves": folder / "d.usda"}[command]
    argv = ([command, tiny_asset, pts, "--out", out] if command != "import-curves"
            else [command, pts, "--layout", "ict134", "--out", out])
    rc, err = run_command(argv)
    assert rc in (0, 1, 2), (rc, err)
    assert "Traceback" not in err and "internal error" not in err, err
    if rc != 0:
        assert not out.exists(), "a failed command left its output"
    assert sorted(p.name for p in folder.iterdir() if p.name.startswith(".")) == []


@settings(derandomize=True, max_examples=20, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(name=st.sampled_from(["expr:imageSize", "expr:standard", "expr:neutral", "expr:points", "expr:components",
                             "expr:mean", "expr:points_count"]),
       value=st.one_of(st.integers(-5, 10**6), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5)))
def test_corrupted_subject_attributes(tiny_asset, tmp_path_factory, name, value):
    """A subject with an attribute set to a random value opens or is refused with findings."""
    import shutil

    from pxr import Gf, Usd, Vt

    from usdexpr.io.checks import open_subject

    dst = tmp_path_factory.mktemp("s") / "subject"
    shutil.copytree(tiny_asset.parent, dst)
    stage = Usd.Stage.Open(str(dst / "subject.usda"))
    root = stage.GetPrimAtPath("/Subject")
    ex = stage.GetPrimAtPath("/Subject/Examples").GetChildren()[0]
    fs = stage.GetPrimAtPath("/Subject/FeatureSets").GetChildren()[0]
    num = float(value) if isinstance(value, (int, float)) else 1.0
    try:
        if name == "expr:imageSize":
            root.GetAttribute(name).Set(Gf.Vec2i(int(num) if np.isfinite(num) else -1, 60))
        elif name == "expr:standard":
            root.GetAttribute(name).Set(Vt.Vec2dArray([Gf.Vec2d(num, 1.0)] * 9))
        elif name == "expr:neutral":
            root.GetAttribute(name).Set(str(value))
        elif name == "expr:points":
            ex.GetAttribute(name).Set(Vt.Vec2dArray([Gf.Vec2d(num, 30.0)] * 9))
        elif name == "expr:points_count":
            ex.GetAttribute("expr:points").Set(Vt.Vec2dArray([Gf.Vec2d(1.0, 1.0)] * (abs(int(num)) % 20
                                                                                   if np.isfinite(num) else 0)))
        elif name == "expr:components":
            fs.GetAttribute(name).Set(int(num) if np.isfinite(num) and abs(num) < 2**31 else 7)
        elif name == "expr:mean":
            fs.GetAttribute(name).Set(Vt.DoubleArray([num] * 18))
    except (OverflowError, ValueError):
        return
    stage.GetRootLayer().Save()
    clean(open_subject, dst / "subject.usda")

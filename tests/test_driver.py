"""Driver stages: import, write/read round trip, neutral choice, validation findings, bad input."""

import numpy as np
import pytest

from usdexpr.core.mapping import auto_neutral_frame
from usdexpr.core.similarity import apply_similarity
from usdexpr.errors import InputError, StageError
from usdexpr.io.driver import check_driver, describe_driver, import_curves, read_driver
from usdexpr.io.points import write_sequence

from _mapping_fixtures import toy_layout, toy_sequence


def test_import_roundtrip_given_neutral(tmp_path):
    lay, base = toy_layout()
    seq = toy_sequence(base, 9)
    seq[4, 7] = np.nan
    write_sequence(tmp_path / "s.json", seq, layout="toy", fps=30)
    r = import_curves(tmp_path / "s.json", lay, tmp_path / "d.usda", neutral_frame=2)
    assert r["lost_points"] == 1 and r["lost_frames"] == 0 and r["neutral_frame"] == 2
    t = read_driver(tmp_path / "d.usda")
    assert t.fps == 30 and t.layout == "toy" and t.n_frames == 9
    np.testing.assert_array_equal(t.frame_numbers, np.arange(1, 10))
    np.testing.assert_allclose(t.frames[0], seq[0], atol=1e-4)
    np.testing.assert_allclose(t.neutral_points, seq[1], atol=1e-4)
    assert t.neutral_frame == 2 and t.filled[4, 7] and t.filled.sum() == 1
    text = (tmp_path / "d.usda").read_text()
    assert "timeCodesPerSecond = 30" in text and "startTimeCode = 1" in text and "endTimeCode = 9" in text
    assert check_driver(tmp_path / "d.usda", lay) == []
    assert any("neutral: frame 2 (given)" in ln for ln in describe_driver(tmp_path / "d.usda"))
    # deterministic: same input, same bytes
    import_curves(tmp_path / "s.json", lay, tmp_path / "again" / "d.usda", neutral_frame=2)
    for name in ("d.usda", "d.data.usdc"):
        assert (tmp_path / "again" / name).read_bytes() == (tmp_path / name).read_bytes()


def test_auto_neutral_finds_the_rest_frame_under_head_motion():
    lay, base = toy_layout()
    rng = np.random.default_rng(3)
    F = 15
    frames = np.empty((F, 12, 2))
    rest = [0, 3, 5, 6, 9, 11, 12, 14]
    for f in range(F):
        shape = base.copy()
        if f not in rest:
            shape[4:] += rng.normal(0, 3.0, (8, 2))
        elif f != 9:
            shape[4:] += rng.normal(0, 0.3, (8, 2))  # near rest
        ang = rng.uniform(-0.2, 0.2)
        frames[f] = apply_similarity((1.1 * np.cos(ang), 1.1 * np.sin(ang), f * 3.0, -f), shape)
    assert auto_neutral_frame(frames, np.arange(4)) == 9


def test_auto_neutral_import(tmp_path):
    lay, base = toy_layout()
    seq = toy_sequence(base, 12)
    write_sequence(tmp_path / "s.json", seq, layout="toy")
    r = import_curves(tmp_path / "s.json", lay, tmp_path / "d.usda")
    assert r["neutral_choice"] == "auto" and 1 <= r["neutral_frame"] <= 12 and not r["fps_given"]
    assert read_driver(tmp_path / "d.usda").extra["neutral_choice"] == "auto"


def test_bad_input_leaves_nothing(tmp_path):
    lay, base = toy_layout()
    seq = toy_sequence(base, 6)
    write_sequence(tmp_path / "s.json", seq, layout="toy")
    with pytest.raises(InputError, match="not a frame of the sequence; valid: 1..6"):
        import_curves(tmp_path / "s.json", lay, tmp_path / "d.usda", neutral_frame=7)
    seq[2] = np.nan
    write_sequence(tmp_path / "l.json", seq, layout="toy")
    with pytest.raises(InputError, match="was lost by the tracker"):
        import_curves(tmp_path / "l.json", lay, tmp_path / "d.usda", neutral_frame=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l.json", "s.json"]


def test_driver_without_neutral(tmp_path):
    from pxr import Sdf, Usd, Vt

    stage = Usd.Stage.CreateNew(str(tmp_path / "d.usda"))
    prim = stage.DefinePrim("/Driver", "Scope")
    stage.SetDefaultPrim(prim)
    prim.CreateAttribute("expr:indices", Sdf.ValueTypeNames.IntArray).Set(Vt.IntArray([0, 1, 2]))
    a = prim.CreateAttribute("expr:points", Sdf.ValueTypeNames.Float2Array)
    a.Set(Vt.Vec2fArray([(0, 0), (1, 0), (0, 1)]), Usd.TimeCode(1))
    stage.GetRootLayer().Save()
    with pytest.raises(StageError, match="no performer neutral"):
        read_driver(tmp_path / "d.usda")
    findings = check_driver(tmp_path / "d.usda")
    assert ("error", f"{tmp_path / 'd.usda'}: no performer neutral (expr:neutralPoints)") in findings
    with pytest.raises(StageError, match="not a driver stage"):
        (tmp_path / "e.usda").write_text("#usda 1.0\ndef Scope \"X\" {}\n")
        read_driver(tmp_path / "e.usda")


def test_cli_import_curves(tmp_path, monkeypatch, capsys):
    pytest.importorskip("usdexpr.io.layouts", reason="ASSET layouts not landed")
    from usdexpr.cli.main import main

    lay, base = toy_layout()
    monkeypatch.setattr("usdexpr.io.layouts.load_layout", lambda name: lay)
    write_sequence(tmp_path / "s.json", toy_sequence(base, 5), layout="toy", fps=24)
    assert main(["import-curves", str(tmp_path / "s.json"), "--layout", "toy", "--out", str(tmp_path / "d.usda"),
                 "--neutral-frame", "1"]) == 0
    assert "5 frames (1-5) of 12 points" in capsys.readouterr().out
    assert main(["import-curves", str(tmp_path / "s.json"), "--layout", "toy", "--out", str(tmp_path / "x.usda"),
                 "--neutral-frame", "0"]) == 1
    assert "not a frame of the sequence" in capsys.readouterr().err
    assert not (tmp_path / "x.usda").exists()


def test_openface_ibug68_into_ict134(tmp_path, capsys):
    """An OpenFace CSV (ibug68) imported into ict134 through the layout's named correspondence."""
    from usdexpr.cli.main import main
    from usdexpr.io.layouts import load_layout

    from test_trackers import _openface_csv

    lay = load_layout("ict134")
    ref = np.asarray(lay.reference, dtype=np.float64)[:68] if lay.reference is not None else None
    rng = np.random.default_rng(2)
    base = ref if ref is not None else 100 + 300 * rng.random((68, 2))
    frames = np.array([base + rng.normal(0, 0.5, base.shape) + [f, 0] for f in range(8)])
    success = np.ones(8, int)
    success[5] = 0
    _openface_csv(tmp_path / "of.csv", frames, success, fps=25.0)
    out = tmp_path / "d.usda"
    assert main(["import-curves", str(tmp_path / "of.csv"), "--layout", "ict134", "--out", str(out),
                 "--neutral-frame", "1"]) == 0
    msg = capsys.readouterr().out
    assert "(ibug68 -> ict134) at 25 fps" in msg and "filled 1 lost frames, 68 lost point samples" in msg
    t = read_driver(out)
    corr = np.asarray(lay.correspondences["ibug68"]["indices"])
    np.testing.assert_array_equal(t.indices, corr)
    np.testing.assert_allclose(t.frames[0], frames[0], atol=1e-3)
    assert t.filled[5].all() and t.filled.sum() == 68
    assert check_driver(out, lay) == []
    assert "ExprDriverAPI" in out.read_text()


def test_reimport_a_driver_stage(tmp_path):
    lay, base = toy_layout()
    seq = toy_sequence(base, 5)[:, ::2]
    np.save(tmp_path / "s.npy", seq)
    import_curves(tmp_path / "s.npy", lay, tmp_path / "d.usda", neutral_frame=1, source_layout="toy6")
    r = import_curves(tmp_path / "d.usda", lay, tmp_path / "d2.usda", fps=12, neutral_frame=2)
    t = read_driver(tmp_path / "d2.usda")
    np.testing.assert_array_equal(t.indices, [0, 2, 4, 6, 8, 10])
    assert t.fps == 12 and t.source_layout == "toy6" and r["neutral_frame"] == 2
    np.testing.assert_allclose(t.frames, seq, atol=1e-4)


def test_inspect_and_validate_understand_driver_stages(tmp_path, capsys):
    from usdexpr.cli.main import main

    lay, base = toy_layout()
    write_sequence(tmp_path / "s.json", toy_sequence(base, 4), layout="toy", fps=24)
    import_curves(tmp_path / "s.json", lay, tmp_path / "d.usda", neutral_frame=1)
    assert main(["validate", str(tmp_path / "d.usda")]) == 0
    assert main(["inspect", str(tmp_path / "d.usda")]) == 0
    out = capsys.readouterr().out
    assert "driver stage" in out and "neutral: frame 1 (given)" in out


def test_auto_neutral_skips_frames_with_lost_points(tmp_path):
    lay, base = toy_layout()
    seq = np.array([base + [f, 0.0] for f in range(6)])  # every frame is the neutral shape, moved
    seq[[0, 1, 2], 5] = np.nan
    write_sequence(tmp_path / "s.json", seq, layout="toy")
    r = import_curves(tmp_path / "s.json", lay, tmp_path / "d.usda")
    assert r["neutral_frame"] == 4  # the first frame with nothing interpolated (ties go to the earliest)


def _mediapipe_track_of(ict_points, lay_ict, frames):
    """mediapipe478 rows of ict134 geometries: mapped rows at their ict134 point, the rest fitted affinely."""
    from usdexpr.io.layouts import load_layout

    mp = load_layout("mediapipe478")
    corr = np.asarray(lay_ict.correspondences["mediapipe478"]["indices"])
    rows = np.flatnonzero(corr >= 0)
    ref = np.asarray(mp.reference, dtype=np.float64)[:478]
    out = []
    for g in frames:
        A = np.linalg.lstsq(np.c_[ref[rows], np.ones(len(rows))], g[corr[rows]], rcond=None)[0]
        f = np.c_[ref, np.ones(len(ref))] @ A
        f[rows] = g[corr[rows]]
        out.append(f)
    return np.array(out), corr


def test_mediapipe478_track_imports_onto_ict134(tmp_path, capsys):
    """A MediaPipe Face Mesh track drives ict134 through the layout's mediapipe478 correspondence."""
    from usdexpr.cli.main import main
    from usdexpr.io.layouts import load_layout

    lay = load_layout("ict134")
    corr = np.asarray(lay.correspondences["mediapipe478"]["indices"])
    assert corr.shape == (478,) and corr.max() < lay.n
    mapped = corr[corr >= 0]
    assert len(set(mapped.tolist())) == len(mapped) == 112            # one-to-one
    np.testing.assert_array_equal(np.sort(mapped)[:68], np.arange(68))  # the iBUG 68 all mapped
    teeth = set(lay.subsets["teeth"])
    assert not teeth & set(mapped.tolist()) and (corr[468:] == -1).all()   # no teeth, no irises
    base = np.asarray(lay.reference, dtype=np.float64)[:lay.n]
    geo = [base + [2.0 * f, 0.0] for f in range(6)]
    frames, _ = _mediapipe_track_of(base, lay, geo)
    write_sequence(tmp_path / "mp.json", frames, layout="mediapipe478", fps=30)
    out = tmp_path / "d.usda"
    assert main(["import-curves", str(tmp_path / "mp.json"), "--layout", "ict134", "--out", str(out),
                 "--neutral-frame", "1"]) == 0
    assert "of 112 points (mediapipe478 -> ict134) at 30 fps" in capsys.readouterr().out
    t = read_driver(out)
    np.testing.assert_array_equal(t.indices, corr[corr >= 0])
    np.testing.assert_allclose(t.frames[3], geo[3][t.indices], atol=1e-3)
    assert check_driver(out, lay) == []
    # a 478-row .npy without a layout name is recognised as mediapipe478
    np.save(tmp_path / "mp.npy", frames)
    r = import_curves(tmp_path / "mp.npy", lay, tmp_path / "d2.usda", neutral_frame=1)
    assert r["source_layout"] == "mediapipe478" and r["points"] == 112


@pytest.mark.slow
def test_mediapipe478_track_maps_onto_the_sample_subject(small_subject, tmp_path):
    """The mapped subject opens its jaw where the MediaPipe-tracked performer opens theirs."""
    from usdexpr.io.subject import read_subject
    from usdexpr.pipeline.complete import Completer
    from usdexpr.pipeline.map import complete_frame, prepare_mapping

    subject = read_subject(small_subject)
    lay = subject.layout
    neutral = np.asarray(subject.example(subject.neutral).points, dtype=np.float64)
    jaw = np.zeros_like(neutral)
    low = [*range(5, 12), *range(55, 60), 65, 66, 67, *(i for i, n in enumerate(lay.point_names)
                                                          if n.startswith(("chin_", "mentolabial_")))]
    jaw[low, 1] = 6.0
    geo = [neutral, neutral + 0.5 * jaw, neutral + jaw]
    frames, _ = _mediapipe_track_of(neutral, lay, geo)
    write_sequence(tmp_path / "mp.json", frames, layout="mediapipe478", fps=30)
    import_curves(tmp_path / "mp.json", lay, tmp_path / "d.usda", neutral_frame=1)
    track = read_driver(tmp_path / "d.usda")
    mapping = prepare_mapping(subject, track)
    comp = Completer(subject)
    pts = [complete_frame(mapping, track.indices, r, comp) for r in range(3)]
    assert np.isfinite(np.array(pts)).all()
    np.testing.assert_allclose(pts[0][track.indices], neutral[track.indices], atol=1e-3)  # the neutral: itself
    np.testing.assert_allclose(pts[0], neutral, atol=1.0)                    # the inferred rest near it
    np.testing.assert_allclose(pts[2][8] - neutral[8], [0.0, 6.0], atol=0.3)  # the chin follows
    untracked = [i for i, n in enumerate(lay.point_names) if n.startswith("teeth_lower")]
    assert (pts[2][untracked, 1] - neutral[untracked, 1]).mean() > 2.0       # the lower teeth are inferred down

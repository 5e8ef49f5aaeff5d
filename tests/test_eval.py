"""CLIs synth, infer, eval and eval-propagation: in-process and as the installed script."""

import json
import subprocess
import sys

import numpy as np
import pytest

from _synthetic_subject import tiny_subject
from usdexpr import tolerances
from usdexpr.cli.main import main
from usdexpr.core.synthesis import Synthesizer
from usdexpr.errors import InputError
from usdexpr.io.images import read_image, write_image
from usdexpr.io.points import read_points, write_points


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny subject as a USD asset, and a held-out folder of its examples' photos."""
    from usdexpr.io.subject import write_subject

    root = tmp_path_factory.mktemp("tiny")
    s = tiny_subject(teeth=True)
    write_subject(s, root / "subject" / "subject.usda")
    syn = Synthesizer(s)
    held = root / "heldout"
    for e in s.face_examples():
        # the example's photo: its aligned texture warped back to its own points
        write_image(held / f"{e.name}.png", syn.synthesize(e.points).image)
        write_points(held / f"{e.name}.json", e.points, layout=s.layout.name)
    return root, s


def test_eval_json_shape_and_ordering(tiny, capsys):
    root, s = tiny
    rc = main(["eval", str(root / "subject" / "subject.usda"), str(root / "heldout"), "--json",
               "--report", str(root / "report")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == 3
    assert set(out["methods"]) == {"usdexpr", "warp_only", "global"}
    for m in out["methods"].values():
        assert {"psnr", "ssim", "regions"} <= set(m)
        assert set(m["regions"]) == {r.name for r in s.layout.regions}
    assert out["seconds_per_frame"] > 0
    # the examples' own photos: usdexpr reproduces them (up to 8-bit rounding), warp_only cannot
    assert out["methods"]["usdexpr"]["psnr"] > 45
    assert out["methods"]["usdexpr"]["psnr"] > out["methods"]["warp_only"]["psnr"] + 5
    for f in ("eval.json", "eval.txt", "contact_sheet.png"):
        assert (root / "report" / f).is_file()


def test_synth_writes_image_and_weights(tiny, tmp_path):
    root, s = tiny
    e = s.examples[1]
    write_points(tmp_path / "p.json", e.points, layout=s.layout.name)
    rc = main(["synth", str(root / "subject" / "subject.usda"), str(tmp_path / "p.json"),
               "--out", str(tmp_path / "o.png"), "--weights-out", str(tmp_path / "w.json")])
    assert rc == 0
    img = read_image(tmp_path / "o.png")
    assert img.shape == (s.size[1], s.size[0], 3)
    w = json.loads((tmp_path / "w.json").read_text())
    assert w["examples"] == [x.name for x in s.examples]
    assert w["weights"]["left"] == pytest.approx(np.eye(len(s.examples))[1].tolist(), abs=1e-9)
    assert not w["propagated"] and w["locality"] == tolerances.QP_LOCALITY


def test_synth_completes_partial_points(tiny, tmp_path):
    root, s = tiny
    pts = s.examples[2].points.copy()
    pts[[1, 3, 5]] = np.nan
    write_points(tmp_path / "nan.json", pts, layout=s.layout.name)
    (tmp_path / "idx.json").write_text(json.dumps({"layout": s.layout.name, "indices": [0, 2, 4, 6, 8],
                                                   "points": pts[[0, 2, 4, 6, 8]].tolist()}))
    for src in ("nan.json", "idx.json"):
        rc = main(["synth", str(root / "subject" / "subject.usda"), str(tmp_path / src),
                   "--out", str(tmp_path / f"{src}.png"), "--weights-out", str(tmp_path / f"{src}.w.json")])
        assert rc == 0
        assert json.loads((tmp_path / f"{src}.w.json").read_text())["propagated"]


def test_synth_bad_points_exit_1(tiny, tmp_path, capsys):
    root, s = tiny
    write_points(tmp_path / "bad.json", s.examples[0].points * 10, layout=s.layout.name)
    rc = main(["synth", str(root / "subject" / "subject.usda"), str(tmp_path / "bad.json"),
               "--out", str(tmp_path / "x.png")])
    assert rc == 1
    assert "outside the 60x60 image" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
    (tmp_path / "short.json").write_text(json.dumps({"points": [[1, 2], [3, 4], [5, 6]]}))
    assert main(["synth", str(root / "subject" / "subject.usda"), str(tmp_path / "short.json"),
                 "--out", str(tmp_path / "y.png")]) == 1


def test_infer_keeps_known_points(tiny, tmp_path):
    root, s = tiny
    pts = s.examples[1].points
    write_points(tmp_path / "full.json", pts, layout=s.layout.name)
    rc = main(["infer", str(root / "subject" / "subject.usda"), str(tmp_path / "full.json"), "--known", "corners",
               "--out", str(tmp_path / "inferred.json")])
    assert rc == 0
    got = np.array(json.loads((tmp_path / "inferred.json").read_text())["points"])
    corners = s.layout.subsets["corners"]
    np.testing.assert_allclose(got[corners], pts[corners], atol=1e-6)
    assert got.shape == (9, 2) and np.isfinite(got).all()
    assert main(["infer", str(root / "subject" / "subject.usda"), str(tmp_path / "full.json"), "--known",
                 "nosuch", "--out", str(tmp_path / "z.json")]) == 1


def test_eval_propagation_json(tiny, capsys):
    root, s = tiny
    rc = main(["eval-propagation", str(root / "subject" / "subject.usda"), str(root / "heldout"), "--known",
               "corners", "--iterations", "5", "--json", "--report", str(root / "prop")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["known"] == 4 and out["total"] == 9 and out["iterations"] == 5
    assert len(out["error_known_px"]) == 5 and len(out["error_unknown_px"]) == 5
    assert set(out["baselines"]) == {"neutral", "global_pca"}
    assert out["synthesis_psnr_known_only"] is not None
    assert np.isfinite(out["synthesis_psnr_weights_from_known_only"])
    assert (root / "prop" / "propagation.png").is_file()


def test_cli_subprocess_usage_error(tiny):
    root, _ = tiny
    r = subprocess.run([sys.executable, "-m", "usdexpr", "eval-propagation", str(root / "subject" / "subject.usda"),
                        str(root / "heldout"), "--iterations", "1"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "--iterations" in r.stderr


@pytest.mark.slow
def test_eval_ordering_on_small_sample(small_sample, small_subject, capsys):
    rc = main(["eval", str(small_subject), str(small_sample / "heldout"), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] >= 6
    assert out["methods"]["usdexpr"]["psnr"] > out["methods"]["global"]["psnr"] + 1.0
    assert out["methods"]["global"]["psnr"] > out["methods"]["warp_only"]["psnr"]
    assert out["locality"] == tolerances.QP_LOCALITY and out["interpolation"] == "cubic"


def test_cubic_warp_beats_bilinear_on_small_sample(small_sample, small_subject):
    """The warp to the target is each output pixel's second resampling: bicubic blurs less than
    bilinear, in the synthesis and in the ground truth aligned and warped back (the resampling alone)."""
    from usdexpr.io.examples import read_heldout
    from usdexpr.io.subject import read_subject
    from usdexpr.pipeline.evaluate import evaluate_synthesis
    from usdexpr.pipeline.settings import DEFAULTS

    subject = read_subject(small_subject)
    frames = read_heldout(small_sample / "heldout", subject.layout, subject.size)
    cubic, _ = evaluate_synthesis(subject, frames)
    linear, _ = evaluate_synthesis(subject, frames, DEFAULTS.replace(interpolation="linear"))
    assert (cubic["interpolation"], linear["interpolation"]) == ("cubic", "linear")
    assert cubic["methods"]["usdexpr"]["psnr"] > linear["methods"]["usdexpr"]["psnr"] + 0.1
    assert cubic["misalignment"]["roundtrip_psnr"] > linear["misalignment"]["roundtrip_psnr"] + 1.0
    with pytest.raises(InputError, match="interpolation"):
        Synthesizer(subject, interpolation="nearest")


@pytest.mark.slow
def test_subregions_win_on_recombined_expressions(small_sample, small_subject, capsys):
    """Upper face of one expression, lower of another (heldout_novel): outside the hull of whole-face
    examples, so the global combination loses where the subregions don't: on the face, the brows and
    the forehead."""
    assert main(["eval", str(small_subject), str(small_sample / "heldout_novel"), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)["methods"]
    assert m["usdexpr"]["psnr"] > m["global"]["psnr"] + 1.0
    assert m["global"]["psnr"] > m["warp_only"]["psnr"] + 1.0
    gain = {r: m["usdexpr"]["regions"][r]["psnr"] - m["global"]["regions"][r]["psnr"] for r in m["usdexpr"]["regions"]}
    assert gain["brow_r"] > 1.0 and gain["brow_l"] > 1.0 and min(gain["forehead_r"], gain["forehead_l"]) > 0.5, gain


def test_points_of_another_layout_are_mapped_or_refused(tmp_path):
    from usdexpr.io.points import read_known_points
    from usdexpr.errors import PointsFormatError
    from usdexpr.io.layouts import load_layout

    lay = load_layout("ict134")
    rng = np.random.default_rng(0)
    rows = np.asarray(lay.correspondences["ibug68"]["indices"])
    pts = rng.uniform(100, 500, (len(rows), 2))
    write_points(tmp_path / "i.json", pts, layout="ibug68")
    idx, got = read_known_points(tmp_path / "i.json", lay)
    assert np.array_equal(idx, rows)
    np.testing.assert_allclose(got, pts, atol=1e-6)   # JSON keeps 6 decimals
    mp = np.asarray(lay.correspondences["mediapipe478"]["indices"])
    pts = rng.uniform(100, 500, (len(mp), 2))
    write_points(tmp_path / "m.json", pts, layout="mediapipe478")
    idx, got = read_known_points(tmp_path / "m.json", lay)   # the points with a counterpart in ict134
    assert np.array_equal(idx, mp[mp >= 0])
    np.testing.assert_allclose(got, pts[mp >= 0], atol=1e-6)
    write_points(tmp_path / "o.json", pts[:68], layout="mediapipe478")
    with pytest.raises(PointsFormatError, match="478 points, the file 68"):
        read_known_points(tmp_path / "o.json", lay)
    data = json.loads((tmp_path / "i.json").read_text())
    data["layout"] = "other99"
    (tmp_path / "x.json").write_text(json.dumps(data))
    with pytest.raises(PointsFormatError, match="ict134"):
        read_known_points(tmp_path / "x.json", lay)


@pytest.mark.slow
def test_shape_prior_inference_on_small_sample(small_sample, small_subject, tmp_path, capsys):
    """The shape prior (beyond the paper) beats the hierarchical propagation and both baselines on the
    small sample's held-out points (track17)."""
    rc = main(["eval-propagation", str(small_subject), str(small_sample / "heldout"), "--known", "track17",
               "--json", "--no-synthesis"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    pr = out["prior"]
    assert pr["components"] >= 1 and pr["synthesis_psnr_known_only"] is None
    assert pr["error_unknown_px"] < out["error_unknown_px_at_stop"]
    assert pr["error_unknown_px"] < min(out["baselines"].values())
    # infer --inference prior: known points exactly as given, the rest finite
    from usdexpr.io.layouts import load_layout

    lay = load_layout("ict134")
    name = sorted(p.stem for p in (small_sample / "heldout").glob("*.json"))[0]
    full = read_points(small_sample / "heldout" / f"{name}.json")[0][:, :2]
    T = lay.subsets["track17"]
    write_points(tmp_path / "t17.json", full[T], layout="ict134")
    assert main(["infer", str(small_subject), str(tmp_path / "t17.json"), "--known", "track17", "--inference",
                 "prior", "--out", str(tmp_path / "full.json")]) == 0
    got = read_points(tmp_path / "full.json")[0][:, :2]
    np.testing.assert_allclose(got[T], full[T], atol=1e-6)
    assert np.isfinite(got).all() and np.abs(got - full).mean() < 3.0


def test_leave_one_out_reproduces_an_example_another_one_repeats():
    """An example with an identical twin is rebuilt exactly from the others; one without is not."""
    import copy
    import dataclasses

    from usdexpr.core.evaluation import PSNR_CAP, leave_one_out

    s = tiny_subject(teeth=False)
    up = s.example("up")
    s.examples.append(dataclasses.replace(up, name="up_again", points=up.points.copy(), texture=up.texture.copy()))
    syn = Synthesizer(s)
    photos = {e.name: syn.synthesize(e.points).image for e in s.examples}
    seen = []
    got = leave_one_out(s, photos, {"default": Synthesizer, "eq2": lambda x: Synthesizer(x, locality=0)},
                        progress=lambda k, n, name: seen.append((k, n, name)))
    assert seen == [(1, 3, "up"), (2, 3, "down"), (3, 3, "up_again")]
    for m in ("usdexpr", "global"):
        for key in ("default", "eq2"):
            up_psnr, down_psnr, again_psnr = got[m][key]
            assert up_psnr == again_psnr == PSNR_CAP
            assert down_psnr < 40.0
    assert [e.name for e in s.examples] == ["neutral", "up", "down", "up_again"]   # the subject is untouched
    # the tools' report: the per-fold means, the best setting and each setting on held-out frames
    from usdexpr.core.evaluation import compare_settings, mean_face_psnr

    frames = [(e.name, photos[e.name], e.points) for e in s.examples[1:]]
    rep = compare_settings(s, photos, {"default": Synthesizer, 0.0: lambda x: Synthesizer(x, locality=0)},
                           heldout=frames)
    assert rep["folds"] == 3 and set(rep["leave_one_out"]["usdexpr"]) == {"default", "0.0"}
    assert rep["leave_one_out"]["global"]["0.0"] == float(np.mean(got["global"]["eq2"]))
    assert rep["best"] == max(["default", 0.0], key=lambda k: rep["leave_one_out"]["usdexpr"][str(k)])
    assert rep["heldout"]["default"]["usdexpr"] == mean_face_psnr(syn, frames)
    del photos["down"]
    with pytest.raises(InputError, match="'down'"):
        leave_one_out(copy.copy(s), photos, {"default": Synthesizer})

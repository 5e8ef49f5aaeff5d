"""Expression mapping (sec. 11, 12, 14.1), shot stages, chunks and stitching, bad input."""

from pathlib import Path

import numpy as np
import pytest

from usdexpr.core.mapping import map_expression, smooth_tracks
from usdexpr.core.similarity import apply_similarity
from usdexpr.errors import InputError, LayoutError, StageError
from usdexpr.io.movie import read_movie, write_movie
from usdexpr.io.shot import check_shot, read_shot, stitch
from usdexpr.io.trackers import Track
from usdexpr.pipeline.map import map_shot

from _mapping_fixtures import toy_layout
from _synthetic_subject import GRID, tiny_subject, tiny_track


def _sim(angle, scale, tx, ty):
    return (scale * np.cos(angle), scale * np.sin(angle), tx, ty)


def test_head_motion_alone_maps_to_the_subject_neutral():
    lay, base = toy_layout()
    sims = [_sim(0.1 * f, 1 + 0.02 * f, 3.0 * f, -2.0 * f) for f in range(6)]
    frames = np.array([apply_similarity(s, base) for s in sims])
    subject = base * 0.5 + 7.0
    r = map_expression(frames, np.arange(12), base, subject, lay.stable)
    np.testing.assert_allclose(r.points, np.broadcast_to(subject, r.points.shape), atol=1e-9)
    np.testing.assert_allclose(r.similarity, np.array(sims), atol=1e-9)
    assert abs(r.scale - 0.5) < 1e-12 and abs(r.rotation) < 1e-12


def test_expression_scaled_by_face_size_and_head_motion_removed():
    lay, base = toy_layout()
    expr = base.copy()
    expr[4:] += np.random.default_rng(0).normal(0, 2, (8, 2))  # stable points 0..3 unmoved
    frames = np.array([apply_similarity(_sim(0.2, 1.1, 5, 9), expr), expr])
    # the subject: the performer's face rotated by 90 degrees and twice as large
    subject = apply_similarity(_sim(np.pi / 2, 2.0, 100, 50), base)
    r = map_expression(frames, np.arange(12), base, subject, lay.stable)
    want = subject + (expr - base) @ (2.0 * np.array([[0, -1], [1, 0]])).T
    np.testing.assert_allclose(r.points[0], want, atol=1e-9)
    np.testing.assert_allclose(r.points[1], want, atol=1e-9)


def test_subset_of_points_uses_tracked_stable_points():
    lay, base = toy_layout()
    idx = np.array([1, 2, 3, 5, 7])
    frames = np.array([apply_similarity(_sim(0.05, 1.0, 1, 1), base)[idx]])
    r = map_expression(frames, idx, base[idx], base, lay.stable)
    np.testing.assert_array_equal(r.rows, [0, 1, 2])
    np.testing.assert_allclose(r.points[0], base[idx], atol=1e-9)


def test_smoothing():
    rng = np.random.default_rng(1)
    const = np.ones((20, 3, 2)) * 5.0
    np.testing.assert_allclose(smooth_tracks(const, 2.0), const)
    noisy = const + rng.normal(0, 1, const.shape)
    d0 = np.abs(np.diff(noisy, axis=0)).mean()
    d1 = np.abs(np.diff(smooth_tracks(noisy, 2.0), axis=0)).mean()
    assert d1 < 0.4 * d0
    with pytest.raises(InputError):
        smooth_tracks(noisy, -1)


# ------------------------------------------------------------------ shot stages on the tiny subject


def test_map_shot_roundtrip_and_chunks(tmp_path):
    subj = tiny_subject()
    track = tiny_track(subj)
    r = map_shot(subj, track, tmp_path / "full" / "shot.usda")
    assert r["frames"] == 5 and not r["propagated"] and r["folded_frames"] == 0
    s = read_shot(tmp_path / "full" / "shot.usda")
    np.testing.assert_array_equal(s["frames"], np.arange(1, 6))
    assert check_shot(tmp_path / "full" / "shot.usda", subj) == []
    # head motion removed: the same expressions without head motion map to the same points
    still = tiny_track(subj, head=False)
    r2 = map_shot(subj, still, tmp_path / "still" / "shot.usda")
    np.testing.assert_allclose(read_shot(r2["path"])["points"], s["points"], atol=1e-4)
    assert np.abs(s["similarity"][:, 2] - np.arange(5)).max() < 1.5
    for w in s["weights"].values():
        assert (w >= -1e-7).all() and np.allclose(w.sum(axis=1), 1, atol=1e-5)
    # chunks + stitch give the same shot
    out = tmp_path / "chunked" / "shot.usda"
    assert map_shot(subj, track, out, frames=(1, 2))["path"].name == "shot.1-2.usda"
    map_shot(subj, track, out, frames=(3, 5))
    assert not out.exists()
    info = stitch([out.with_name("shot.3-5.usda"), out.with_name("shot.1-2.usda")], out)
    assert info["frames"] == 5 and info["gaps"] == []
    c = read_shot(out)
    for key in ("points", "similarity", "xforms"):
        np.testing.assert_array_equal(c[key], s[key])
    assert [Path(p).name for p in c["texture_paths"]] == [Path(p).name for p in s["texture_paths"]]
    for a, b in zip(c["textures"], s["textures"]):
        assert Path(a).read_bytes() == Path(b).read_bytes()
    assert check_shot(out, subj) == []
    # determinism
    map_shot(subj, track, tmp_path / "again" / "shot.usda")
    assert (tmp_path / "again" / "shot.usda").read_text().replace("../again", "") == \
        (tmp_path / "full" / "shot.usda").read_text().replace("../full", "")


def test_stitch_refuses_overlap_and_gaps(tmp_path):
    subj = tiny_subject()
    track = tiny_track(subj, F=6)
    out = tmp_path / "shot.usda"
    map_shot(subj, track, out, frames=(1, 3))
    map_shot(subj, track, out, frames=(3, 4))
    map_shot(subj, track, out, frames=(6, 6))
    with pytest.raises(InputError, match="overlap"):
        stitch([out.with_name("shot.1-3.usda"), out.with_name("shot.3-4.usda")], out)
    with pytest.raises(InputError, match="in no chunk"):
        stitch([out.with_name("shot.1-3.usda"), out.with_name("shot.6-6.usda")], out)
    assert not out.exists()
    assert stitch([out.with_name("shot.1-3.usda"), out.with_name("shot.6-6.usda")], out, allow_gaps=True)["gaps"] \
        == [4, 5]
    assert any("have no samples" in m for _, m in check_shot(out))


def test_bad_input_nothing_half_written(tmp_path):
    subj = tiny_subject()
    out = tmp_path / "o" / "shot.usda"
    with pytest.raises(LayoutError, match="drives layout 'ict134' but the subject's layout is 'tiny9'"):
        map_shot(subj, tiny_track(subj, layout="ict134"), out)
    with pytest.raises(StageError, match="no performer neutral"):
        map_shot(subj, tiny_track(subj, neutral=False), out)
    with pytest.raises(InputError, match="selects no frame of the driver; valid: 1-5"):
        map_shot(subj, tiny_track(subj), out, frames=(7, 9))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="not writable"):
        map_shot(subj, tiny_track(subj), blocker / "shot.usda")
    assert not out.exists() and not (tmp_path / "o" / "textures").exists()


def test_write_movie(tmp_path):
    frames = [np.full((21, 31, 3), v, np.float32) for v in (0.1, 0.5, 0.9)]
    assert write_movie(iter(frames), tmp_path / "m.mp4", 24) == 3
    got = read_movie(tmp_path / "m.mp4")
    assert got.shape == (3, 22, 32, 3)
    assert abs(got[1].mean() / 255 - 0.5) < 0.02
    assert [p.name for p in tmp_path.iterdir()] == ["m.mp4"]
    write_movie(iter(frames), tmp_path / "m2.mp4", 24)
    assert (tmp_path / "m2.mp4").read_bytes() == (tmp_path / "m.mp4").read_bytes()


def test_map_shot_propagates_a_subset(tmp_path):
    subj = tiny_subject()
    full = tiny_track(subj)
    idx = np.array([0, 2, 4, 6, 8, 7])
    sub = Track(frames=full.frames[:, idx], indices=idx, fps=24.0, frame_numbers=full.frame_numbers,
                layout="tiny9", source="sub.usda", neutral_points=GRID[idx].copy())
    from usdexpr.pipeline.settings import SynthesisSettings

    # the tiny subject has no shape prior: the paper's hierarchical propagation completes the subset
    r = map_shot(subj, sub, tmp_path / "shot.usda", SynthesisSettings(inference="hierarchical"), smooth=1.0)
    assert r["propagated"] and r["frames"] == 5
    s = read_shot(r["path"])
    assert s["points"].shape == (5, 9, 2) and np.isfinite(s["points"]).all()
    assert check_shot(r["path"], subj) == []


# ------------------------------------------------------------------ the real small sample (session fixtures)


@pytest.fixture(scope="module")
def cross(small_sample, small_subject, tmp_path_factory):
    """The sample performer's noisy 40-point track imported and mapped onto the sample subject, raw and smoothed."""
    from usdexpr.cli.main import main

    d = tmp_path_factory.mktemp("cross")
    assert main(["import-curves", str(small_sample / "performer" / "tracked40.json"), "--layout", "ict134",
                 "--out", str(d / "driver.usda"), "--neutral-frame", "1"]) == 0
    for label, sigma in (("raw", "0"), ("smooth", "1.5")):
        assert main(["map", "--subject", str(small_subject), "--driver", str(d / "driver.usda"),
                     "--out", str(d / label / "shot.usda"), "--smooth", sigma]) == 0
    return d


@pytest.mark.slow
def test_cross_mapping_removes_head_motion_and_is_stable(cross, small_subject):
    from usdexpr.core.similarity import similarity
    from usdexpr.core.warp import folded_triangles
    from usdexpr.io.subject import read_subject

    subj = read_subject(small_subject)
    lay = subj.layout
    neutral = subj.example(subj.neutral).points
    raw, smooth = read_shot(cross / "raw" / "shot.usda"), read_shot(cross / "smooth" / "shot.usda")
    assert check_shot(cross / "raw" / "shot.usda", subj) == []
    assert len(raw["frames"]) == 12
    ref = lay.with_margin(subj.standard)
    for p in raw["points"]:
        assert set(folded_triangles(lay.with_margin(p), lay.triangles, ref).tolist()) <= set(lay.collapsible.tolist())
    # residual rigid motion of the mapped points is much smaller than the performer's head motion
    resid = np.array([similarity(neutral[lay.stable], p[lay.stable]) for p in raw["points"]])
    perf = raw["similarity"]
    perf_move = np.hypot(perf[:, 2] - perf[0, 2], perf[:, 3] - perf[0, 3]).max()
    resid_rot = np.abs(np.arctan2(resid[:, 1], resid[:, 0])).max()
    perf_rot = np.abs(np.arctan2(perf[:, 1], perf[:, 0]) - np.arctan2(perf[0, 1], perf[0, 0])).max()
    assert np.hypot(resid[:, 2], resid[:, 3]).max() < max(0.25 * perf_move, 1.0)
    assert resid_rot < max(0.25 * perf_rot, np.radians(0.5))
    # smoothing lowers the frame-to-frame change of the points
    d_raw = np.linalg.norm(np.diff(raw["points"], axis=0), axis=2).mean()
    d_smooth = np.linalg.norm(np.diff(smooth["points"], axis=0), axis=2).mean()
    assert d_smooth < d_raw


@pytest.mark.slow
def test_cli_chunks_and_stitch_equal_the_full_shot(cross, small_subject, tmp_path, capsys):
    from usdexpr.cli.main import main

    out = tmp_path / "shot.usda"
    for rng in ("1-5", "6-12"):
        assert main(["map", "--subject", str(small_subject), "--driver", str(cross / "driver.usda"),
                     "--out", str(out), "--frames", rng]) == 0
    assert "usdexpr stitch" in capsys.readouterr().out
    assert not out.exists()
    assert main(["stitch", str(out)]) == 0
    a, b = read_shot(out), read_shot(cross / "raw" / "shot.usda")
    np.testing.assert_array_equal(a["points"], b["points"])
    for r in a["weights"]:
        np.testing.assert_array_equal(a["weights"][r], b["weights"][r])
    assert [Path(p).read_bytes() for p in a["textures"]] == [Path(p).read_bytes() for p in b["textures"]]


@pytest.mark.slow
def test_map_locality_zero_gives_the_papers_weights(cross, small_subject, tmp_path):
    """``map --locality 0`` writes eq. 2's weights: the same points, other weights than the default's,
    and weights equal to the synthesizer's at locality 0."""
    from usdexpr.cli.main import main
    from usdexpr.core.synthesis import Synthesizer
    from usdexpr.io.subject import read_subject

    out = tmp_path / "shot.usda"
    assert main(["map", "--subject", str(small_subject), "--driver", str(cross / "driver.usda"),
                 "--out", str(out), "--frames", "4-6", "--locality", "0"]) == 0
    from usdexpr.io.shot import chunk_path

    a, b = read_shot(chunk_path(out, 4, 6)), read_shot(cross / "raw" / "shot.usda")
    np.testing.assert_array_equal(a["points"], b["points"][3:6])
    assert any(not np.allclose(a["weights"][r], b["weights"][r][3:6], atol=1e-6) for r in a["weights"])
    eq2 = Synthesizer(read_subject(small_subject), locality=0).synthesize(a["points"][1]).weights
    for r, w in a["weights"].items():
        # weights and points are stored as float32; eq. 2 without the locality term is only semidefinite,
        # and the points' rounding moves its weights by up to 2e-5 (measured on this shot)
        np.testing.assert_allclose(w[1], eq2[r], atol=1e-4)


@pytest.mark.slow
def test_self_mapping_all_points_matches_direct_synthesis(small_sample, small_subject, tmp_path):
    from usdexpr.cli.main import main
    from usdexpr.compare.imagediff import psnr
    from usdexpr.core.regions import face_mask
    from usdexpr.core.synthesis import Synthesizer
    from usdexpr.io.images import read_image
    from usdexpr.io.points import read_points, write_sequence
    from usdexpr.io.subject import read_subject

    subj = read_subject(small_subject)
    names = sorted(p.stem for p in (small_sample / "heldout").glob("*.json"))
    gt = [read_points(small_sample / "heldout" / f"{n}.json")[0] for n in names]
    neutral = subj.example(subj.neutral).points
    write_sequence(tmp_path / "seq.json", np.array([neutral] + gt), layout="ict134", fps=24)
    assert main(["import-curves", str(tmp_path / "seq.json"), "--layout", "ict134", "--out",
                 str(tmp_path / "d.usda"), "--neutral-frame", "1"]) == 0
    assert main(["map", "--subject", str(small_subject), "--driver", str(tmp_path / "d.usda"), "--out",
                 str(tmp_path / "shot.usda")]) == 0
    shot = read_shot(tmp_path / "shot.usda")
    syn = Synthesizer(subj)
    gaps, gains = [], []
    # the shot's textures are the rest mesh's: beyond what the camera sees of it they hold skin
    from usdexpr.io.subject import subject_face

    kept = ~subject_face(subj)["space"].filled
    for k, n in enumerate(names):
        img = read_image(small_sample / "heldout" / f"{n}.png")
        m = face_mask(gt[k], subj.layout, subj.size) & kept
        mapped = psnr(read_image(shot["textures"][k + 1])[m], img[m])
        direct = psnr(syn.synthesize(gt[k]).image[m], img[m])
        nothing = psnr(subj.neutral_image[m], img[m])
        # motion compensation of an expression without head motion removes a little of the
        # expression's own motion of the stable points (< 1% scale): a small loss, never a large one.
        # Fear loses most: its wide eyes move the outer eye corners, which are stable points
        assert mapped > direct - 4.0, n
        # better than the neutral photo on every frame, by 3 dB on average
        assert mapped > nothing + 1.0, n
        gains.append(mapped - nothing)
        gaps.append(direct - mapped)
    assert np.mean(gaps) < 1.5
    assert np.mean(gains) > 3.0, gains


@pytest.mark.slow
def test_cli_bad_input_exit_1_nothing_written(cross, small_subject, tmp_path, capsys):
    from usdexpr.cli.main import main
    from usdexpr.io.driver import import_curves

    lay, base = toy_layout()
    from _mapping_fixtures import toy_sequence

    np.save(tmp_path / "toy.npy", toy_sequence(base, 4))
    import_curves(tmp_path / "toy.npy", lay, tmp_path / "toy.usda", neutral_frame=1)
    out = tmp_path / "o" / "shot.usda"
    base_args = ["map", "--subject", str(small_subject), "--out", str(out)]
    assert main(base_args + ["--driver", str(tmp_path / "toy.usda")]) == 1
    assert "drives layout 'toy' but the subject's layout is 'ict134'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # an empty range is a usage error
        main(base_args + ["--driver", str(cross / "driver.usda"), "--frames", "9-3"])
    assert exc.value.code == 2 and "empty range" in capsys.readouterr().err
    assert main(base_args + ["--driver", str(cross / "driver.usda"), "--frames", "40-50"]) == 1
    assert "selects no frame" in capsys.readouterr().err
    (tmp_path / "blocker").write_text("")
    assert main(["map", "--subject", str(small_subject), "--driver", str(cross / "driver.usda"),
                 "--out", str(tmp_path / "blocker" / "shot.usda")]) == 1
    assert "not writable" in capsys.readouterr().err
    from pxr import Usd

    import shutil

    for name in ("driver.usda", "driver.data.usdc"):   # a copy: the shared fixture's layers stay as they are
        shutil.copy(cross / name, tmp_path / name)
    st = Usd.Stage.Open(str(tmp_path / "driver.usda"))
    st.GetPrimAtPath("/Driver").GetAttribute("expr:neutralPoints").Clear()
    st.GetRootLayer().Export(str(tmp_path / "noneutral.usda"))
    assert main(base_args + ["--driver", str(tmp_path / "noneutral.usda")]) == 1
    assert "no performer neutral" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "o").exists()


def test_unfold_repairs_a_folded_point_and_leaves_good_geometry_alone():
    from usdexpr.core.mapping import unfold
    from usdexpr.core.warp import folded_triangles

    subj = tiny_subject()
    lay = subj.layout
    ref = lay.with_margin(GRID)
    moved = GRID + 0.5
    same, n = unfold(moved, GRID, lay, ref)
    assert n == 0 and same is moved
    bad = GRID.copy()
    bad[4] += [16.0, 1.0]  # the centre point pushed past its right neighbour: folds
    assert len(folded_triangles(lay.with_margin(bad), lay.triangles, ref))
    fixed, n = unfold(bad, GRID, lay, ref)
    assert n > 0 and len(folded_triangles(lay.with_margin(fixed), lay.triangles, ref)) == 0
    assert fixed[4, 0] > GRID[4, 0]  # still displaced the way it was going


def test_inspect_and_validate_understand_shot_stages(tmp_path, capsys):
    from usdexpr.cli.main import main

    subj = tiny_subject()
    r = map_shot(subj, tiny_track(subj), tmp_path / "shot.usda")
    assert main(["validate", str(r["path"])]) == 0
    assert main(["inspect", str(r["path"])]) == 0
    assert "frames: 5 (1-5) at 24 fps" in capsys.readouterr().out
    Path(read_shot(r["path"])["textures"][2]).unlink()
    assert main(["validate", str(r["path"])]) == 1
    assert "texture files are missing" in capsys.readouterr().out


def test_map_writes_3d_head_pose_close_to_truth(small_sample, small_subject, tmp_path):
    """`usdexpr map` estimates the performer's 3D head pose (sec. 12.1) and writes it as xformOps."""
    import json

    from pxr import Gf, Usd

    from usdexpr.cli.main import main

    drv, shot = tmp_path / "driver.usda", tmp_path / "shot.usda"
    # the true 2D points (no tracker noise: at 150x200 a 1 px noise is 4x the 600x800 one)
    assert main(["import-curves", str(small_sample / "performer/points.json"), "--layout", "ict134",
                 "--out", str(drv), "--neutral-frame", "1"]) == 0
    assert main(["map", "--subject", str(small_subject), "--driver", str(drv), "--out", str(shot),
                 "--camera", str(small_sample / "meshes/camera.json")]) == 0
    stage = Usd.Stage.Open(str(shot))
    orient = stage.GetPrimAtPath("/Shot/Head").GetAttribute("xformOp:orient")
    truth = json.loads((small_sample / "performer/pose.json").read_text())["frames"]
    r0 = np.asarray(truth[0]["rotation"])
    errs = []
    for f in range(1, len(truth) + 1):
        q = orient.Get(f)
        est = np.asarray(Gf.Matrix3d(Gf.Rotation(q)).GetTranspose())  # USD row vectors -> column convention
        rel_true = np.asarray(truth[f - 1]["rotation"]) @ r0.T
        # compare rotation angles (the frames differ by the model/camera axes, the angle does not)
        ang_est = np.degrees(np.arccos(np.clip((np.trace(est) - 1) / 2, -1, 1)))
        ang_true = np.degrees(np.arccos(np.clip((np.trace(rel_true) - 1) / 2, -1, 1)))
        errs.append(abs(ang_est - ang_true))
    assert orient.GetNumTimeSamples() == len(truth)
    assert max(errs) < 1.5, errs
    assert main(["map", "--subject", str(small_subject), "--driver", str(drv), "--out", str(tmp_path / "s2.usda"),
                 "--camera", str(tmp_path / "missing.json")]) == 1
    assert not (tmp_path / "s2.usda").exists()


@pytest.mark.slow
def test_map_with_the_shape_prior_keeps_tracked_points(cross, small_subject, tmp_path):
    from usdexpr.cli.main import main
    from usdexpr.io.driver import read_driver

    shots = {}
    for inference in ("hierarchical", "prior"):
        out = tmp_path / inference / "shot.usda"
        assert main(["map", "--subject", str(small_subject), "--driver", str(cross / "driver.usda"), "--out",
                     str(out), "--frames", "1-4", "--inference", inference, "--head-pose", "2d", "--no-unfold"]) == 0
        shots[inference] = read_shot(out.parent / "shot.1-4.usda")
    idx = np.asarray(read_driver(cross / "driver.usda").indices)
    assert len(shots["prior"]["frames"]) == 4
    for a, b in zip(shots["prior"]["points"], shots["hierarchical"]["points"]):
        np.testing.assert_allclose(a[idx], b[idx], atol=1e-4)        # tracked points: the same mapping
        assert np.isfinite(a).all() and 0 < np.abs(a - b).max() < 10  # the rest inferred differently, sanely

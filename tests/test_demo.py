"""usdexpr demo: the whole pipeline on the small session sample, and its measuring helpers."""

import json

import numpy as np
import pytest

from usdexpr.pipeline import demo
from usdexpr.core.pose import pose_matrix

pytestmark = pytest.mark.renderer


def test_pose_errors_measure_rotation_and_translation():
    from scipy.spatial.transform import Rotation

    truth = np.array([pose_matrix(Rotation.from_euler("y", a, degrees=True).as_matrix(), [0, 0, 60.0])
                      for a in (0, 5, 10)])
    same = demo.pose_errors(truth, truth, 0, 20.0)
    assert same["absolute"]["rotation_deg_max"] < 1e-6 and same["relative_to_neutral"]["translation_frac_max"] < 1e-9
    assert same["true_motion_rotation_deg_max"] == pytest.approx(10.0)
    off = truth.copy()
    off[:, 0, 3] += 2.0  # 2 cm off everywhere: absolute error 0.1 head sizes, relative motion still exact
    e = demo.pose_errors(off, truth, 0, 20.0)
    assert e["absolute"]["translation_frac_mean"] == pytest.approx(0.1)
    assert e["relative_to_neutral"]["translation_frac_max"] < 1e-9


def test_a_point_cache_goes_to_the_frames_crate_and_renders(tmp_path):
    """mesh_points (a point cache) are time samples of the frames crate layer, never of the text stage."""
    from pxr import Usd, UsdGeom

    from usdexpr.io.shot import ShotWriter, shot_frames_path

    cam = {"width": 40, "height": 60, "fx": 100.0, "fy": 100.0, "cx": 20.0, "cy": 30.0,
           "world_to_camera": [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 50], [0, 0, 0, 1]]}
    pts = np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0.0]])
    mesh = {"points": pts, "face_vertex_counts": [4], "face_vertex_indices": [0, 1, 2, 3]}
    img = np.zeros((60, 40, 3), np.float32)
    with ShotWriter(tmp_path / "shot.usda", (40, 60), 24, (1, 2), ["a"], ["n"], camera=cam, mesh=mesh) as w:
        for f in (1, 2):
            w.write_frame(f, img, np.zeros((2, 2)), {"a": [1.0]}, (1, 0, 0, 0), mesh_points=pts * f)
    assert "timeSamples" not in (tmp_path / "shot.usda").read_text()
    assert shot_frames_path(tmp_path / "shot.usda").is_file()
    stage = Usd.Stage.Open(str(tmp_path / "shot.usda"))
    face = UsdGeom.Mesh(stage.GetPrimAtPath("/Shot/Head/Face"))
    for f in (1, 2):
        assert np.allclose(np.asarray(face.GetPointsAttr().Get(f)), pts * f)
    from usdexpr.render.shot import render_shot

    assert len(render_shot(tmp_path / "shot.usda", tmp_path / "r")) == 2


def test_demo_on_small_sample(small_sample, tmp_path):
    """The demo reuses a sample of its configuration and writes every output with sane numbers."""
    from dataclasses import asdict

    cfg = demo.DemoConfig().with_sample(width=150, height=200, heldout=6, training=20, performer_frames=12)
    out = tmp_path / "demo"
    out.mkdir()
    (out / "sample").symlink_to(small_sample, target_is_directory=True)
    (out / "sample.config.json").write_text(json.dumps(asdict(cfg.sample)))
    res = demo.run_demo(out, cfg)
    for name in ("shot.usda", "shot.mp4", "side_by_side.mp4", "report.html", "report.json", "report.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert len(list((out / "frames").glob("shot.*.png"))) == 12
    assert res["timings"]["sample"] < 5.0                      # reused, not regenerated
    rel = res["pose"]["relative_to_neutral"]
    assert rel["rotation_deg_mean"] < 5.0 and rel["translation_frac_mean"] < 0.15  # 150x200, 1 px noise
    e3 = res["eval_3d"]["mean_vertex_error_cm_face"]
    assert e3["usdexpr"] < e3["global"] < e3["neutral"]
    assert res["eval_3d"]["examples_own_points_max_error_cm"] < 1e-6
    m2 = res["eval_2d"]["methods"]
    assert m2["usdexpr"]["psnr"] > m2["warp_only"]["psnr"]
    assert json.loads((out / "report.json").read_text())["map"]["frames"] == 12


def test_demo_real_usage_and_missing_clips(tmp_path, capsys):
    """--real refuses the sample's options (usage, 2) and names the clips a --data folder lacks (1)."""
    from usdexpr.cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["demo", "--real", "--quick", "--out", str(tmp_path / "o")])
    assert e.value.code == 2 and "--real runs on the real clips" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["demo", "--data", str(tmp_path), "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    capsys.readouterr()
    assert main(["demo", "--real", "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "no WolfgangLanger_Pexels.mp4" in err and str(tmp_path) in err
    assert not (tmp_path / "o").exists()

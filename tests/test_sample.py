"""usdexpr sample: CLI, output layout, determinism, and that the wrinkle detail is real."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import Delaunay

from conftest import SMALL_SAMPLE_ARGS as SMALL  # the session's small sample (tests/conftest.py)
from usdexpr.cli.main import main as cli_main
from usdexpr.io.images import read_image
from usdexpr.io.points import read_points, read_sequence

pytestmark = [pytest.mark.slow, pytest.mark.renderer]  # runs the sample generator

TRACK40 = list(range(17, 27)) + list(range(36, 48)) + [30, 31, 33, 35, 48, 50, 51, 52, 54, 56, 57, 58,
                                                       60, 62, 64, 66, 8, 27]


#: The wrinkle test needs the creases a few pixels wide: 300x400, 8 held-out, nothing else.
MID = ["--size", "300x400", "--examples", "2", "--teeth", "0", "--training", "0", "--heldout", "8",
       "--performer-frames", "0"]


@pytest.fixture(scope="session")
def small_samples(small_sample, tmp_path_factory):
    """The session's small sample (conftest) and a second run with the same arguments (determinism)."""
    b = tmp_path_factory.mktemp("sample_again") / "b"
    assert cli_main(["sample", "--out", str(b), *SMALL]) == 0
    return small_sample, b


@pytest.fixture(scope="session")
def wrinkle_pair(tmp_path_factory):
    """The same held-out expressions rendered with and without wrinkles."""
    root = tmp_path_factory.mktemp("wrinkles")
    assert cli_main(["sample", "--out", str(root / "w"), *MID]) == 0
    assert cli_main(["sample", "--out", str(root / "p"), *MID, "--no-wrinkles"]) == 0
    return root / "w", root / "p"


def test_help_exits_zero():
    r = subprocess.run([sys.executable, "-m", "usdexpr", "sample", "--help"], capture_output=True, text=True)
    assert r.returncode == 0
    assert "--no-wrinkles" in r.stdout and "usdexpr sample --out" in r.stdout


@pytest.mark.parametrize("bad", [["--size", "0x5"], ["--size", "abc"], ["--heldout", "0"], ["--seed", "x"], []])
def test_bad_arguments_exit_two(bad, tmp_path, capsys):
    args = ["sample", *bad] if not bad else ["sample", "--out", str(tmp_path / "x"), *bad]
    with pytest.raises(SystemExit) as exc:
        cli_main(args)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_refuses_a_foreign_folder(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("mine")
    assert cli_main(["sample", "--out", str(tmp_path), *SMALL]) == 1
    assert "not a sample folder" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]
    assert not list(tmp_path.parent.glob(f".{tmp_path.name}.*"))


def _names(folder, ext):
    return sorted(p.stem for p in folder.glob(f"*{ext}"))


def test_structure_and_counts(small_samples):
    a = small_samples[0]
    ex, teeth, held = _names(a / "examples", ".png"), _names(a / "teeth", ".png"), _names(a / "heldout", ".png")
    training = _names(a / "training", ".json")
    novel = _names(a / "heldout_novel", ".png")
    assert len(ex) == 15 and "neutral" in ex
    assert len(teeth) == 5 and len(held) == 6 and len(training) == 20 and len(novel) == 4
    assert _names(a / "examples", ".json") == ex and _names(a / "heldout", ".json") == held
    assert not list((a / "training").glob("*.png"))
    assert len({*ex, *teeth, *held, *training, *novel}) == 15 + 5 + 6 + 20 + 4  # disjoint
    assert sorted(_names(a / "meshes", ".usdc")) == sorted(ex + teeth + held + novel)
    frames = sorted((a / "performer" / "frames").glob("frame.*.png"))
    assert [f.name for f in frames] == [f"frame.{i:04d}.png" for i in range(1, 13)]
    for f in ("manifest.json", "contact_sheet.png", "meshes/camera.json", "performer/points.json",
              "performer/tracked40.json", "performer/pose.json"):
        assert (a / f).is_file(), f
    manifest = json.loads((a / "manifest.json").read_text())
    assert manifest["seed"] == 0
    assert set(manifest["sets"]) == {"examples", "teeth", "training", "heldout", "heldout_novel"}
    # a recombined expression: upper face of one expression, lower face of another, neither an example
    for name, v in manifest["sets"]["heldout_novel"].items():
        assert v["variant"] == "recombined" and "+" in v["base"], name
    # Different expressions differ in their weights.
    ws = [tuple(sorted(v["weights"].items())) for s in manifest["sets"].values() for v in s.values()]
    assert len(set(ws)) == len(ws)
    # Teeth examples have the mouth open (inner lip points 62, 66 apart).
    for name in teeth:
        p, _ = read_points(a / "teeth" / f"{name}.json")
        assert p[66, 1] - p[62, 1] > 3.0


def test_points_match_camera_and_image(small_samples):
    from pxr import Usd, UsdGeom

    a = small_samples[0]
    cam = json.loads((a / "meshes" / "camera.json").read_text())
    assert cam["convention"].startswith("opencv") and (cam["width"], cam["height"]) == (150, 200)
    ids = [p["vertex"] for p in json.loads(
        (Path(__file__).parents[1] / "usdexpr/layouts/ict134_points.json").read_text())["points"]]
    m = np.array(cam["world_to_camera"])
    for name in ("neutral", _names(a / "heldout", ".json")[0]):
        folder = "examples" if name == "neutral" else "heldout"
        pts, layout = read_points(a / folder / f"{name}.json")
        assert layout == "ict134" and pts.shape == (134, 2)
        assert (pts >= 0).all() and (pts[:, 0] <= 150).all() and (pts[:, 1] <= 200).all()
        stage = Usd.Stage.Open(str(a / "meshes" / f"{name}.usdc"))
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face"))
        verts = np.array(mesh.GetPointsAttr().Get())
        assert len(mesh.GetFaceVertexCountsAttr().Get()) > 20000
        pc = verts[ids] @ m[:3, :3].T + m[:3, 3]
        proj = np.stack([cam["fx"] * pc[:, 0] / pc[:, 2] + cam["cx"], cam["fy"] * pc[:, 1] / pc[:, 2] + cam["cy"]], 1)
        np.testing.assert_allclose(proj, pts, atol=1e-3)
    # The face is where the points are: skin pixels inside the jaw outline differ from the backdrop.
    img = read_image(a / "examples" / "neutral.png")
    pts, _ = read_points(a / "examples" / "neutral.json")
    backdrop = img[2, 2]
    nose = pts[30].astype(int)
    assert np.abs(img[nose[1], nose[0]] - backdrop).sum() > 0.15


def test_performer_files(small_samples):
    a = small_samples[0] / "performer"
    seq = read_sequence(a / "points.json")
    assert seq["frames"].shape == (12, 134, 2) and seq["fps"] == 24 and seq["layout"] == "ict134"
    tr = read_sequence(a / "tracked40.json")
    assert tr["indices"].tolist() == TRACK40 and tr["frames"].shape == (12, 40, 2)
    noise = tr["frames"] - seq["frames"][:, TRACK40]
    assert 0.5 < noise.std() < 1.5
    pose = json.loads((a / "pose.json").read_text())
    assert pose["fps"] == 24 and len(pose["frames"]) == 12
    assert pose["camera"] == json.loads((a.parent / "meshes" / "camera.json").read_text())
    for fr in pose["frames"]:
        r = np.array(fr["rotation"])
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-6)
        assert np.linalg.det(r) > 0 and max(abs(v) for v in fr["euler_deg"]) <= 15.0
    # Frame 1 has no head motion: the head pose is the camera's own world-to-camera transform.
    w2c = np.array(pose["camera"]["world_to_camera"])
    np.testing.assert_allclose(np.array(pose["frames"][0]["rotation"]), w2c[:3, :3], atol=1e-9)
    np.testing.assert_allclose(np.array(pose["frames"][0]["translation"]), w2c[:3, 3], atol=1e-6)
    # The head moves: points of later frames differ from frame 1 by more than expression alone would
    # move the stable nose bridge.
    assert np.abs(seq["frames"][-1, 27] - seq["frames"][0, 27]).max() > 1.0
    frames = sorted((a / "frames").glob("*.png"))
    assert not np.array_equal(read_image(frames[0]), read_image(frames[-1]))


def test_deterministic(small_samples):
    a, b = small_samples
    for rel in ("examples/neutral.png", "heldout/" + _names(a / "heldout", ".png")[0] + ".png",
                "performer/frames/frame.0012.png", "manifest.json", "performer/tracked40.json", "meshes/neutral.usdc"):
        ha = hashlib.sha256((a / rel).read_bytes()).hexdigest()
        hb = hashlib.sha256((b / rel).read_bytes()).hexdigest()
        assert ha == hb, rel


def test_training_and_novel_counts_leave_the_other_sets_alone(tmp_path):
    """--training and --novel add data without changing any held-out expression; the examples follow the
    expressions their hulls must cover (the training ones too) and never repeat a held-out or novel one."""
    base = ["--size", "64x96", "--examples", "3", "--teeth", "1", "--heldout", "2", "--performer-frames", "0"]
    runs = {}
    for key, extra in (("few", ["--training", "2", "--novel", "0"]), ("many", ["--training", "9", "--novel", "3"])):
        assert cli_main(["sample", "--out", str(tmp_path / key), *base, *extra]) == 0
        runs[key] = json.loads((tmp_path / key / "manifest.json").read_text())["sets"]
    assert runs["few"]["heldout"] == runs["many"]["heldout"]
    for run in runs.values():
        shown = [json.dumps(v, sort_keys=True) for k in ("heldout", "heldout_novel") for v in run.get(k, {}).values()]
        picked = [json.dumps(v, sort_keys=True) for k in ("examples", "teeth") for v in run[k].values()]
        assert len(run["examples"]) == 3 and len(run["teeth"]) == 1 and not set(shown) & set(picked)
    few, many = runs["few"]["training"], runs["many"]["training"]
    assert list(many)[:2] == list(few) and [many[k] for k in few] == list(few.values())   # a prefix
    assert len(runs["many"]["heldout_novel"]) == 3 and not runs["few"].get("heldout_novel")


def test_deterministic_across_processes(tmp_path):
    """Two separate processes (fresh object ids, allocations, GL contexts) write identical files."""
    root = Path(__file__).parents[1]
    args = ["--size", "96x128", "--examples", "2", "--teeth", "0", "--training", "2", "--heldout", "2",
            "--performer-frames", "2"]
    digests = []
    for run in ("x", "y"):
        r = subprocess.run([sys.executable, "-m", "usdexpr", "sample", "--out", str(tmp_path / run), *args],
                           cwd=root, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        files = sorted(p for p in (tmp_path / run).rglob("*") if p.is_file())
        digests.append({str(p.relative_to(tmp_path / run)): hashlib.sha256(p.read_bytes()).hexdigest()
                        for p in files})
    assert len(digests[0]) > 10 and digests[0] == digests[1]


def _warp(image, src, dst):
    """Piecewise-affine warp: output has geometry ``dst``, sampled from ``image`` at geometry ``src``."""
    h, w = image.shape[:2]
    tri = Delaunay(dst)
    ys, xs = np.mgrid[0:h, 0:w]
    q = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)
    s = tri.find_simplex(q)
    inside = s >= 0
    t = tri.transform[s[inside]]
    b = np.einsum("nij,nj->ni", t[:, :2], q[inside] - t[:, 2])
    bary = np.concatenate([b, 1 - b.sum(axis=1, keepdims=True)], axis=1)
    sp = np.einsum("nk,nkd->nd", bary, src[tri.simplices[s[inside]]]) - 0.5
    x0, y0 = np.clip(np.floor(sp[:, 0]).astype(int), 0, w - 2), np.clip(np.floor(sp[:, 1]).astype(int), 0, h - 2)
    fx, fy = np.clip(sp[:, 0] - x0, 0, 1)[:, None], np.clip(sp[:, 1] - y0, 0, 1)[:, None]
    val = ((1 - fx) * (1 - fy) * image[y0, x0] + fx * (1 - fy) * image[y0, x0 + 1]
           + (1 - fx) * fy * image[y0 + 1, x0] + fx * fy * image[y0 + 1, x0 + 1])
    out = np.zeros_like(image)
    cov = np.zeros((h, w), dtype=bool)
    out.reshape(-1, image.shape[2])[inside] = val
    cov.reshape(-1)[inside] = True
    return out, cov


def _disks(points, radius, shape):
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    m = np.zeros(shape, dtype=bool)
    for x, y in points:
        m |= (xs - x) ** 2 + (ys - y) ** 2 <= radius ** 2
    return m


def _hull(points, shape):
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    return (Delaunay(points).find_simplex(np.stack([xs.ravel(), ys.ravel()], 1)) >= 0).reshape(shape)


#: Wrinkle areas: forehead and glabella, crow's feet, nasolabial folds, chin, as point groups
#: of ict134 by name (their convex hulls on the target geometry).
WRINKLE_AREAS = (
    ("brow_", "forehead", "hairline", "glabella", "procerus"),
    ("crowsfeet_1_r", "crowsfeet_2_r", "temple_r", "eye_r_0"),
    ("crowsfeet_1_l", "crowsfeet_2_l", "temple_l", "eye_l_3"),
    ("nasolabial_1_r", "nasolabial_2_r", "nasolabial_3_r", "nasolabial_4_r", "nose_side_r", "lip_outer_00"),
    ("nasolabial_1_l", "nasolabial_2_l", "nasolabial_3_l", "nasolabial_4_l", "nose_side_l", "lip_outer_06"),
    ("mentolabial", "chin"),
)


def wrinkle_errors(sample_dir):
    """Warp the neutral example to each held-out expression's points; mean abs error vs the render.

    Returns per held-out expression (arrays): error inside the wrinkle areas, error on the rest of the
    face (eyes and mouth excluded), and the same two for the fine-detail part of the error (the error
    minus its Gaussian-smoothed version).
    """
    names = [p["name"] for p in json.loads(
        (Path(__file__).parents[1] / "usdexpr/layouts/ict134_points.json").read_text())["points"]]
    groups = [[i for i, n in enumerate(names) if n.startswith(g)] for g in WRINKLE_AREAS]
    # Eyes, brows (a colour edge the warp moves) and mouth are not skin-wrinkle areas.
    eyes_mouth = list(range(17, 27)) + list(range(36, 68)) + list(range(119, 134))
    neutral = read_image(sample_dir / "examples" / "neutral.png")
    p0, _ = read_points(sample_dir / "examples" / "neutral.json")
    h, w = neutral.shape[:2]
    face_scale = np.linalg.norm(p0[16] - p0[0])
    e_in, e_out, hp_in, hp_out = [], [], [], []
    for path in sorted((sample_dir / "heldout").glob("*.json")):
        p1, _ = read_points(path)
        gt = read_image(path.with_suffix(".png"))
        warped, cov = _warp(neutral, p0[:119], p1[:119])
        diff = (warped - gt).mean(axis=2)
        err = np.abs(diff)
        # Fine detail: the error left after removing its smooth part (shading of the large-scale shape).
        hp = np.abs(diff - ndimage.gaussian_filter(diff, 0.012 * face_scale))
        area = np.zeros((h, w), dtype=bool)
        for g in groups:
            area |= _hull(p1[g], (h, w))
        excl = _disks(p1[eyes_mouth], 0.05 * face_scale, (h, w))
        # The rest of the face: away from the wrinkle areas and from the face outline.
        inner = ndimage.binary_erosion(cov, iterations=max(2, int(0.03 * face_scale)))
        in_w = area & cov & ~excl
        out_w = inner & ~ndimage.binary_dilation(area, iterations=max(1, int(0.02 * face_scale))) & ~excl
        e_in.append(err[in_w].mean())
        e_out.append(err[out_w].mean())
        hp_in.append(hp[in_w].mean())
        hp_out.append(hp[out_w].mean())
    return np.array(e_in), np.array(e_out), np.array(hp_in), np.array(hp_out)


def test_wrinkle_detail_is_real(wrinkle_pair):
    a, plain = wrinkle_pair
    e_in, e_out, hp_in, hp_out = wrinkle_errors(a)
    p_in, p_out, php_in, php_out = wrinkle_errors(plain)
    print(f"\nwarp(neutral -> held-out points) vs render, mean abs error (0..1 scale) over "
          f"{len(e_in)} held-out: wrinkles: areas {e_in.mean():.4f} rest {e_out.mean():.4f} | "
          f"no-wrinkles: areas {p_in.mean():.4f} rest {p_out.mean():.4f} | fine-detail part: "
          f"wrinkles {hp_in.mean():.4f}/{hp_out.mean():.4f}, no-wrinkles {php_in.mean():.4f}/{php_out.mean():.4f}")
    # The wrinkles add error a warp cannot remove, in the wrinkle areas ...
    assert e_in.mean() > 1.25 * p_in.mean()
    assert (e_in > p_in).mean() >= 0.75
    # ... and much less elsewhere on the face (the rest of the face has a larger error from shading
    # changes of the large-scale shape, identical with and without wrinkles).
    excess_in, excess_out = e_in.mean() - p_in.mean(), e_out.mean() - p_out.mean()
    assert excess_in > 2.0 * max(excess_out, 0.0)
    # Wrinkles come from deformation: the neutral has none, so both variants render it identically.
    np.testing.assert_array_equal(read_image(a / "examples" / "neutral.png"),
                                  read_image(plain / "examples" / "neutral.png"))

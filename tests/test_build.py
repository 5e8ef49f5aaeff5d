"""usdexpr build / inspect: subject assets from raw examples, on a tiny synthetic example set.

The synthetic set: the ict134 reference shape at 150x200, smooth random
deformations of it (no folds), a procedural texture drawn on the reference
and warped to each geometry, two open-mouth teeth examples and points-only
training shapes.
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usdexpr.cli.main import main
from usdexpr.core import regions
from usdexpr.core.pca import fit_basis, project
from usdexpr.core.warp import warp_image
from usdexpr.io.images import read_image, write_image
from usdexpr.io.layouts import load_layout
from usdexpr.io.subject import read_subject, write_subject

SIZE = (150, 200)


def _texture(size):
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    return np.stack([0.5 + 0.3 * np.sin(xx / 11.0), 0.45 + 0.3 * np.cos(yy / 13.0),
                     0.5 + 0.2 * np.sin((xx + yy) / 9.0)], 2).astype(np.float32)


def make_examples(out, size=SIZE, n_face=5, n_teeth=2, n_train=8, seed=0, bits=8):
    """Write a tiny raw example set (DESIGN.md format) and return its folder."""
    out = Path(out)
    layout = load_layout("ict134")
    rng = np.random.default_rng(seed)
    ref = layout.reference * (size[0] / 600.0)
    base = _texture(size)

    def shape(scale):
        d = np.zeros((layout.n, 2))
        for _ in range(3):
            k = rng.normal(0, 1, 2) / 40.0
            d += rng.normal(0, scale, 2) * np.sin(ref @ k + rng.uniform(0, 6.3))[:, None]
        return ref + d

    low = [*range(4, 13), *range(55, 60), *range(64, 68), *range(109, 117), *range(124, 129), 131, 132, 133]
    jaw = np.zeros((layout.n, 2))
    jaw[low, 1] = 1.0
    sets = {"examples": [("neutral", ref.copy())] + [(f"ex{i}", shape(1.5)) for i in range(n_face - 1)],
            "teeth": [(f"t{i}", ref + jaw * (2 + 2 * i)) for i in range(n_teeth)]}
    ext = ".png" if bits == 8 else ".tif"
    for folder, items in sets.items():
        (out / folder).mkdir(parents=True, exist_ok=True)
        for name, p in items:
            img, cov = warp_image(base, layout.with_margin(ref), layout.with_margin(p), layout.triangles, size)
            img[~cov] = base[~cov]
            write_image(out / folder / f"{name}{ext}", img, bits=None if bits == 8 else 16)
            (out / folder / f"{name}.json").write_text(json.dumps({"layout": "ict134", "points": p.tolist()}))
    (out / "training").mkdir(exist_ok=True)
    for i in range(n_train):
        (out / "training" / f"tr{i}.json").write_text(json.dumps({"layout": "ict134", "points": shape(1.5).tolist()}))
    return out


def build_args(raw, out):
    return ["build", str(raw / "examples"), "--layout", "ict134", "--teeth", str(raw / "teeth"),
            "--training", str(raw / "training"), "--out", str(out)]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    return make_examples(tmp_path_factory.mktemp("raw") / "raw")


@pytest.fixture(scope="module")
def built(raw, tmp_path_factory):
    out = tmp_path_factory.mktemp("built") / "subject.usda"
    assert main(build_args(raw, out)) == 0
    return out


def _psnr(a, b, mask):
    mse = float(np.mean((a[mask] - b[mask]) ** 2))
    return 10 * np.log10(1.0 / max(mse, 1e-12))


def test_stage_is_a_component_asset(built):
    from pxr import Kind, Sdf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(built))
    root = stage.GetDefaultPrim()
    assert root.GetPath() == Sdf.Path("/Subject")
    assert Usd.ModelAPI(root).GetKind() == Kind.Tokens.component
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert root.HasAPI("ExprSubjectAPI") and root.GetChild("Layout").HasAPI("ExprLayoutAPI")
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            if attr.GetTypeName() == Sdf.ValueTypeNames.Asset and attr.Get() is not None:
                assert attr.Get().path.startswith("./"), attr.GetPath()
                assert Path(attr.Get().resolvedPath).is_file(), attr.GetPath()


def test_inspect_json_counts(built, capsys):
    assert main(["inspect", str(built), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "subject" and info["layout"] == "ict134" and info["points"] == 134
    assert (info["examples"], info["face_examples"], info["teeth_examples"]) == (7, 5, 2)
    assert info["regions"] == 15 and info["feature_sets"] == 21 and info["contour_points"] == 12
    assert info["size"] == list(SIZE) and info["neutral"] == "neutral"
    assert all(1 <= c <= 15 for c in info["components"].values())
    assert info["mask_pixels"]["teeth"] > 0 and info["mask_pixels"]["forehead_r"] > 0
    assert sorted(info["layers"]) == ["eye_l", "eye_r", "teeth"] and len(info["layers"]["teeth"]["split"]) == 5
    assert info["layers"]["eye_r"]["anchors"] == info["layers"]["eye_l"]["anchors"] and not info["layers"]["eye_r"]["split"]


def test_inspect_text_subprocess(built):
    proc = subprocess.run([sys.executable, "-m", "usdexpr", "inspect", str(built)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "layout: ict134 (134 points" in proc.stdout and "5 face, 2 teeth" in proc.stdout


def test_round_trip(built, raw):
    s = read_subject(built)
    out = built.parent / "copy" / "subject.usda"
    write_subject(s, out)
    t = read_subject(out)
    assert np.array_equal(s.mask, t.mask) and np.array_equal(s.blend_a, t.blend_a)
    assert np.array_equal(s.blend_weight, t.blend_weight) and np.array_equal(s.standard, t.standard)
    assert np.array_equal(s.layout.triangles, t.layout.triangles) and s.layout.subsets.keys() == t.layout.subsets.keys()
    for name, b in s.bases.items():
        assert np.array_equal(b.basis, t.bases[name].basis)
    assert s.prior.basis.shape[0] == 2 * s.layout.n and s.prior.basis.shape[1] >= 1
    for f in ("mean", "basis", "variance", "samples"):
        assert np.array_equal(getattr(s.prior, f), getattr(t.prior, f)), f
    n_training = len(list((raw / "training").glob("*.json")))
    assert s.prior.samples.shape == (len(s.examples) + n_training, s.prior.basis.shape[1])   # one row per expression
    for a, b in zip(s.examples, t.examples):
        assert a.name == b.name and a.role == b.role and np.array_equal(a.points, b.points)
        assert np.array_equal(a.texture, b.texture)
        assert a.layer_texture.shape == (2, s.size[1], s.size[0], 4)
        assert np.array_equal(a.layer_texture, b.layer_texture)   # RGB under zero visibility kept (unassociated)
    for a, b in zip(s.layout.regions, t.layout.regions):
        for f in ("anchors", "lower_anchors", "split"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), (a.name, f)
    assert [r.name for r in t.layout.regions if len(r.anchors)] == ["eye_r", "eye_l", "teeth"]
    # the stage text is identical too (deterministic writer)
    assert out.read_text() == built.read_text()


def test_build_is_deterministic(raw, built, tmp_path):
    out = tmp_path / "again" / "subject.usda"
    assert main(build_args(raw, out)) == 0
    assert out.read_bytes() == built.read_bytes()
    for f in sorted((built.parent / "textures").iterdir()):
        assert (out.parent / "textures" / f.name).read_bytes() == f.read_bytes(), f.name
    assert (out.parent / "maps" / "mask.png").read_bytes() == (built.parent / "maps" / "mask.png").read_bytes()


def test_align_and_unwarp_reproduces_examples(raw, built):
    """Aligned texture warped back to the example geometry == the photo, away from the face border."""
    s = read_subject(built)
    layout = s.layout
    worst = np.inf
    for e in s.examples:
        folder = "teeth" if e.role == "teeth" else "examples"
        photo = read_image(raw / folder / f"{e.name}.png")
        back, cov = warp_image(e.texture, layout.with_margin(s.standard), layout.with_margin(e.points),
                               layout.triangles, s.size)
        from scipy import ndimage

        face = ndimage.binary_erosion(regions.face_mask(e.points, layout, s.size), iterations=3)
        # the mouth opening of a closed-mouth example holds lip pixels stretched over the teeth area
        inner = regions.polygon_mask(e.points[layout.teeth_region().polygon], s.size)
        keep = face & cov & ~ndimage.binary_dilation(inner, iterations=2)
        worst = min(worst, _psnr(back, photo, keep))
    # two resamplings (align, unwarp) of a smooth texture lose little
    assert worst > 50.0, worst


def test_mask_and_weight_map_consistent_with_layout(built):
    s = read_subject(built, load_textures=False)
    layout = s.layout
    assert regions.region_masks_consistent(s.mask, s.blend_weight, s.blend_a, s.blend_b, layout) == []
    assert np.array_equal(s.mask, regions.rasterize_mask(s.standard, layout, s.size))
    face = regions.face_mask(s.standard, layout, s.size)
    assert (s.mask[face] > 0).all()
    names = [r.name for r in layout.regions]
    # every region is where its polygon is (nested polygons aside)
    allp = layout.with_margin(s.standard)
    for i, r in enumerate(layout.regions):
        inside = regions.polygon_mask(allp[r.polygon], s.size)
        assert (s.mask == i + 1).sum() > 0
        assert ((s.mask == i + 1) & inside).sum() >= 0.95 * (s.mask == i + 1).sum(), r.name
    # natural edges are sharp: no pixel of eye_r blends with undereye_r
    er, ur = names.index("eye_r") + 1, names.index("undereye_r") + 1
    assert not ((s.blend_a == er) & (s.blend_b == ur)).any() and not ((s.blend_a == ur) & (s.blend_b == er)).any()
    # blended edges are continuous: the weight of region A changes little between neighbouring pixels
    w_a = {}
    fa, cb = names.index("forehead_r") + 1, names.index("brow_r") + 1
    for rid in (fa, cb):
        w_a[rid] = np.where(s.blend_a == rid, s.blend_weight, np.where(s.blend_b == rid, 1 - s.blend_weight, 0.0))
    band = regions.blend_band_width(s.size)
    for rid, wmap in w_a.items():
        pair = np.isin(s.mask, (fa, cb))
        dx = np.abs(np.diff(wmap, axis=1))[pair[:, 1:] & pair[:, :-1]]
        assert dx.max() <= 1.0 / (2 * band) * 1.5 + 1e-6, dx.max()


def test_texture_formats_follow_the_source_depth(tmp_path):
    raw = make_examples(tmp_path / "raw16", n_face=3, n_teeth=1, n_train=2, bits=16)
    out = tmp_path / "s16" / "subject.usda"
    assert main(["build", str(raw / "examples"), "--layout", "ict134", "--teeth", str(raw / "teeth"),
                 "--out", str(out)]) == 0
    assert sorted(p.suffix for p in (out.parent / "textures").iterdir()) == [".exr"] * 13  # 4 aligned textures, 4 x 2 layer textures, the neutral photo
    s = read_subject(out)
    assert s.source_bits == 32 and s.examples[0].texture.dtype == np.float32


def test_size_option_resamples(raw, tmp_path):
    out = tmp_path / "half" / "subject.usda"
    assert main(["build", str(raw / "examples"), "--layout", "ict134", "--size", "75x100", "--out", str(out)]) == 0
    s = read_subject(out)
    assert s.size == (75, 100) and s.mask.shape == (100, 75)
    ref = json.loads((raw / "examples" / "ex1.json").read_text())["points"]
    assert np.allclose(s.example("ex1").points, np.asarray(ref) * 0.5)


def test_meshes_and_camera(raw, tmp_path):
    """--meshes: points3d from the layout's vertex ids, the camera from camera.json."""
    from pxr import Usd, UsdGeom, Vt

    layout = load_layout("ict134")
    nv = int(layout.vertex_ids.max()) + 1
    mdir = tmp_path / "meshes"
    mdir.mkdir()
    rng = np.random.default_rng(3)
    truth = {}
    names = [p.stem for p in (raw / "examples").glob("*.json")] + [p.stem for p in (raw / "teeth").glob("*.json")]
    for name in names:
        stage = Usd.Stage.CreateNew(str(mdir / f"{name}.usdc"))
        mesh = UsdGeom.Mesh.Define(stage, "/Face")
        pts = rng.normal(size=(nv, 3)).astype(np.float32)
        truth[name] = pts
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts))
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray([3] * (nv // 3)))
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(list(range(3 * (nv // 3)))))
        stage.GetRootLayer().Save()
    cam = {"width": 150, "height": 200, "fx": 450.0, "fy": 450.0, "cx": 75.0, "cy": 100.0,
           "world_to_camera": np.eye(4).tolist(), "convention": "opencv: x right, y down, z forward"}
    (mdir / "camera.json").write_text(json.dumps(cam))
    out = tmp_path / "m" / "subject.usda"
    assert main(build_args(raw, out) + ["--meshes", str(mdir)]) == 0
    s = read_subject(out)
    for e in s.examples:
        assert np.allclose(e.points3d, truth[e.name][layout.vertex_ids])
        assert np.array_equal(s.meshes["points"][e.name], truth[e.name])
    assert s.camera["fx"] == 450.0 and s.meshes["camera"]["cy"] == 100.0
    assert len(s.meshes["face_vertex_counts"]) == nv // 3


def test_standard_shape_has_the_teeth_standards_mouth(built, raw):
    s = read_subject(built, load_textures=False)
    layout = s.layout
    t1 = np.asarray(json.loads((raw / "teeth" / "t1.json").read_text())["points"])  # the wider opening
    neutral = s.example("neutral").points
    teeth_pts = layout.teeth_region().points
    assert np.allclose(s.standard[teeth_pts], t1[teeth_pts], atol=1e-6)
    upper = [*range(17, 27), *range(36, 48), *range(68, 83)]
    assert np.allclose(s.standard[upper], neutral[upper], atol=1e-9)


# ----------------------------------------------------------------------------- bad input

def _bad(tmp_path, raw, mutate, expect, extra=()):
    """Copy raw, mutate it, build: exit 1, message contains ``expect``, nothing written."""
    work = tmp_path / "bad"
    shutil.copytree(raw, work)
    mutate(work)
    out = tmp_path / "out" / "subject.usda"
    args = ["build", str(work / "examples"), "--layout", "ict134", "--teeth", str(work / "teeth"),
            "--out", str(out), *extra]
    rc = main(args)
    assert rc == 1
    assert not out.parent.exists() or not any(out.parent.rglob("*")), list(out.parent.rglob("*"))
    return expect


def _edit_points(path, fn):
    d = json.loads(path.read_text())
    d["points"] = fn(d["points"])
    path.write_text(json.dumps(d))


@pytest.mark.parametrize("case", ["count", "nan", "outside", "unreadable", "sizes", "fold", "neutral", "layout"])
def test_bad_input(case, raw, tmp_path, capsys):
    def count(w):
        _edit_points(w / "examples" / "ex1.json", lambda p: p[:-1])

    def nan(w):
        _edit_points(w / "examples" / "ex2.json", lambda p: [[None, None]] + p[1:])

    def outside(w):
        # 5% beyond the border is a face cropped by the frame (accepted); 200 in a 150-wide image is not
        _edit_points(w / "examples" / "ex0.json", lambda p: [[200.0, 10.0]] + p[1:])

    def unreadable(w):
        (w / "examples" / "ex3.png").write_bytes(b"not a png at all")

    def sizes(w):
        img = read_image(w / "teeth" / "t0.png")
        write_image(w / "teeth" / "t0.png", img[:-2])

    def fold(w):
        def swap(p):
            p[36], p[39] = p[39], p[36]  # right eye corners swapped: the eye turns inside out
            return p
        _edit_points(w / "examples" / "ex1.json", swap)

    def neutral(w):
        for ext in (".png", ".json"):
            (w / "examples" / f"neutral{ext}").rename(w / "examples" / f"rest{ext}")

    def layout(w):
        pass

    expect = {"count": ("ex1.json", "has 133 points, the layout needs 134"),
              "nan": ("ex2.json", "is null"),
              "outside": ("ex0.json", "point 0 at (200, 10) is outside the 150x200 image", "x <= 157.5"),
              "unreadable": ("ex3.png", "cannot read image"),
              "sizes": ("t0.png", "150x198"),
              "fold": ("ex1.json", "fold over"),
              "neutral": ("no neutral example 'neutral'", "valid (--neutral): ex0, ex1, ex2, ex3, rest"),
              "layout": ("unknown layout 'ict999'", "valid: ", "ict134")}[case]
    fns = {"count": count, "nan": nan, "outside": outside, "unreadable": unreadable, "sizes": sizes,
           "fold": fold, "neutral": neutral, "layout": layout}
    extra = ("--layout", "ict999") if case == "layout" else ()
    _bad(tmp_path, raw, fns[case], expect, extra)
    err = capsys.readouterr().err
    assert err.startswith("usdexpr build: error:")
    for piece in expect:
        assert piece in err, err


def test_a_point_pressed_over_its_neighbour_builds_with_one_warning(raw, tmp_path, capsys):
    """A chin point pushed up across the point above it (a fold a turned head or a blink makes in real
    tracks) is relaxed for the alignment: the build succeeds, warns once naming the file and the
    triangles, and validate warns likewise; the example keeps its tracked points."""
    work = tmp_path / "pressed"
    shutil.copytree(raw, work)

    def press(p):
        p[8] = (np.array(p[8]) + 1.3 * (np.array(p[109]) - np.array(p[8]))).tolist()
        return p
    _edit_points(work / "examples" / "ex1.json", press)
    tracked = np.array(json.loads((work / "examples" / "ex1.json").read_text())["points"])
    out = tmp_path / "pressed_subject" / "subject.usda"
    capsys.readouterr()
    assert main(build_args(work, out)) == 0
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.startswith("usdexpr build: warning:")]
    assert len(lines) == 1, err
    assert "ex1.json" in lines[0] and "triangles of layout ict134 fold" in lines[0] and "relaxed" in lines[0]
    assert "[8, " in lines[0] or ", 8," in lines[0] or ", 8]" in lines[0]
    s = read_subject(out, load_textures=False)
    np.testing.assert_allclose(s.example("ex1").points, tracked, atol=1e-4)
    assert main(["validate", str(out)]) == 0
    assert "triangles fold against the standard shape" in capsys.readouterr().out
    assert main(["validate", str(out), "--strict"]) == 1


def test_repair_folds_moves_only_the_folded_triangles_points():
    from usdexpr.core.standard import repair_folds, standard_folds

    layout = load_layout("ict134")
    ref = layout.reference * (SIZE[0] / 600.0)
    p = ref.copy()
    p[8] = ref[8] + 1.3 * (ref[109] - ref[8])
    fix = repair_folds(layout, p, ref)
    assert len(fix.folded) and fix.usable and not len(fix.remaining)
    assert not len(standard_folds(layout, fix.points, ref))
    moved = np.flatnonzero(np.linalg.norm(fix.points - p, axis=1) > 0)
    assert set(moved) <= set(layout.triangles[fix.folded].ravel().tolist()) and 8 in moved
    assert np.isclose(fix.moved, np.linalg.norm(fix.points - p, axis=1).max())
    # pushed farther than a silhouette presses (a point across the face): not usable
    q = ref.copy()
    q[3] = ref[3] + 1.3 * (ref[95] - ref[3])
    assert not repair_folds(layout, q, ref).usable
    same = repair_folds(layout, ref, ref)
    assert same.points is not None and not len(same.folded) and same.moved == 0.0


def test_usage_errors(raw, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["build", str(raw / "examples"), "--out", str(tmp_path / "x.png")])
    assert exc.value.code == 2
    with pytest.raises(SystemExit) as exc:
        main(["build", str(raw / "examples"), "--size", "0x3", "--out", str(tmp_path / "x.usda")])
    assert exc.value.code == 2


# ----------------------------------------------------------------------------- PCA

def test_fit_basis_properties():
    rng = np.random.default_rng(5)
    dirs = np.linalg.qr(rng.normal(size=(12, 3)))[0]            # 3 true directions in 12-D (k = 6 points)
    coef = rng.normal(size=(40, 3)) * np.array([5.0, 2.0, 1.5])
    data = (coef @ dirs.T + 0.3).reshape(40, 6, 2)
    b = fit_basis(data)
    assert np.allclose(b.basis.T @ b.basis, np.eye(b.basis.shape[1]), atol=1e-12)
    assert b.basis.shape == (12, 3) and np.allclose(b.mean, data.reshape(40, -1).mean(axis=0))
    assert (np.diff(b.variance) <= 0).all()
    # the span is the true span; projection reproduces a training sample exactly
    assert np.allclose(dirs @ (dirs.T @ b.basis), b.basis, atol=1e-9)
    assert np.allclose(project(b, data[7]), data[7], atol=1e-9)
    assert fit_basis(data, n_components=2).basis.shape == (12, 2)
    assert fit_basis(data, variance=0.5).basis.shape[1] == 1
    assert fit_basis(data, max_components=2).basis.shape[1] == 2
    b2 = fit_basis(data)
    assert np.array_equal(b.basis, b2.basis)                     # deterministic signs
    assert fit_basis(data[:1]).basis.shape == (12, 0)
    with pytest.raises(ValueError, match="m, k, 2"):
        fit_basis(np.zeros((3, 4)))


# ----------------------------------------------------------------------------- the sample subject

@pytest.mark.slow
def test_sample_subject_builds_and_validates(small_subject, capsys):
    assert main(["validate", str(small_subject)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("Success")
    assert main(["inspect", str(small_subject), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["points"] == 134 and info["teeth_examples"] >= 1 and info["meshes"] == info["examples"]
    assert info["camera"] is True


def test_ibug68_examples_get_their_forehead(raw, tmp_path):
    """68-row ibug68 points files build a subject with the 12 derived forehead points."""
    work = tmp_path / "ib"
    shutil.copytree(raw / "examples", work)
    for p in work.glob("*.json"):
        d = json.loads(p.read_text())
        p.write_text(json.dumps({"layout": "ibug68", "points": d["points"][:68]}))
    out = tmp_path / "ibs" / "subject.usda"
    assert main(["build", str(work), "--out", str(out)]) == 0  # layout taken from the files
    s = read_subject(out, load_textures=False)
    assert s.layout.name == "ibug68" and s.standard.shape == (80, 2)
    assert main(["validate", str(out)]) == 0


def test_mediapipe478_subject(tmp_path):
    """A 478-point MediaPipe example set builds, validates and round-trips (no teeth points in the layout)."""
    layout = load_layout("mediapipe478")
    rng = np.random.default_rng(11)
    ref = layout.reference * (SIZE[0] / 600.0)
    base = _texture(SIZE)
    ex = tmp_path / "mp"
    ex.mkdir()
    for i in range(4):
        d = np.zeros_like(ref)
        if i:
            for _ in range(3):
                k = rng.normal(0, 1, 2) / 40.0
                d += rng.normal(0, 1.0, 2) * np.sin(ref @ k + rng.uniform(0, 6.3))[:, None]
        p = ref + d
        img, cov = warp_image(base, layout.with_margin(ref), layout.with_margin(p), layout.triangles, SIZE)
        img[~cov] = base[~cov]
        name = "neutral" if i == 0 else f"ex{i}"
        write_image(ex / f"{name}.png", img)
        np.save(ex / f"{name}.npy", p)  # .npy points: the layout comes from --layout
    out = tmp_path / "mps" / "subject.usda"
    assert main(["build", str(ex), "--layout", "mediapipe478", "--out", str(out)]) == 0
    s = read_subject(out)
    assert s.layout.n == 478 and len(s.layout.regions) == 15
    assert regions.region_masks_consistent(s.mask, s.blend_weight, s.blend_a, s.blend_b, s.layout) == []
    assert main(["validate", str(out)]) == 0


def test_points_slightly_off_the_frame_are_a_cropped_face(raw, tmp_path):
    """A chin 2% below the bottom edge (a yawn in a tight frame) builds; the warp samples edge pixels."""
    work = tmp_path / "crop"
    shutil.copytree(raw, work)
    _edit_points(work / "examples" / "ex0.json", lambda p: p[:8] + [[p[8][0], 204.0]] + p[9:])
    out = tmp_path / "crop_out" / "subject.usda"
    assert main(["build", str(work / "examples"), "--layout", "ict134", "--out", str(out)]) == 0
    assert main(["validate", str(out)]) == 0


def test_prior_inference_without_a_shape_prior_names_the_subject(built, raw, tmp_path, capsys):
    s = read_subject(built)
    s.prior = None
    old = tmp_path / "old" / "subject.usda"
    write_subject(s, old)
    pts = next((raw / "examples").glob("*.json"))
    args = ["infer", str(old), str(pts), "--known", "track17", "--inference", "prior", "--out", str(tmp_path / "f.json")]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert f"{old}: --inference prior needs the subject's shape prior" in err and "rebuild" in err
    assert not (tmp_path / "f.json").exists()
    args[1] = str(built)
    assert main(args) == 0 and (tmp_path / "f.json").exists()


def test_the_standard_is_fitted_into_the_frame_by_whole_pixels():
    """A standard whose chin falls below the photo (an open jaw's) moves up by whole pixels, so its upper face
    is still the neutral's to the pixel; one too tall for the frame is shrunk; one that fits is unchanged."""
    from usdexpr import tolerances
    from usdexpr.core.standard import fit_standard

    layout = load_layout("ict134")
    size = (600, 800)
    ref = np.asarray(layout.reference, dtype=np.float64)
    np.testing.assert_array_equal(fit_standard(layout, ref, size), ref)
    low = ref.copy()
    low[:, 1] += 122.3                                                  # chin 10 px below the frame
    fitted = fit_standard(layout, low, size)
    shift = fitted - low
    np.testing.assert_allclose(shift, np.broadcast_to(shift[0], shift.shape), atol=1e-9)   # one translation
    assert abs(shift[0, 0]) < 1e-9 and abs(shift[0, 1] - round(shift[0, 1])) < 1e-9 and shift[0, 1] < 0
    border = tolerances.STANDARD_BORDER_FRACTION * size[1]
    ring = fitted[layout.outline]
    assert ring[:, 1].max() <= size[1] - border and ring[:, 1].max() > size[1] - border - 1
    tall = (ref - ref.mean(0)) * 1.6 + ref.mean(0)
    ring = fit_standard(layout, tall, size)[layout.outline]
    lo, hi = ring.min(0), ring.max(0)
    b = tolerances.STANDARD_BORDER_FRACTION * np.array(size)
    assert (lo >= b - 1e-9).all() and (hi <= np.array(size) - b + 1e-9).all()
    assert np.isclose(hi[1] - lo[1], size[1] - 2 * b[1])                # as large as the frame allows

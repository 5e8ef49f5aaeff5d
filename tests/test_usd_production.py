"""Production USD: stages that validate (UsdValidation and the Omniverse Asset Validator), bulk data in
crate, assetInfo, a subject with viewable geometry that shots reference, a shot a plain usd-core plays."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from _synthetic_subject import write_tiny_inputs
from usdexpr.cli.main import main

pytest.importorskip("omni.asset_validator")

#: Runs in a fresh interpreter that cannot import usdexpr: only usd-core (and numpy).
PLAIN_USD = r'''
import importlib.abc, json, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "usdexpr" or name.startswith("usdexpr."):
            raise ImportError("usdexpr is blocked")
sys.meta_path.insert(0, Block())
sys.path = [p for p in sys.path if not p.rstrip("/").endswith("/work/main") and p not in ("", ".")]
from pxr import Tf, Usd, UsdSkel, Vt
import numpy as np
out = {}
for path in sys.argv[1:]:
    stage = Usd.Stage.Open(path)
    errors = [str(e) for e in stage.GetCompositionErrors()]
    shot = stage.GetPrimAtPath("/Shot")
    info = {"errors": errors, "assetInfo": dict(stage.GetDefaultPrim().GetAssetInfo())}
    info["assetInfo"] = {k: str(v) for k, v in info["assetInfo"].items()}
    if shot:
        tex = stage.GetPrimAtPath("/Shot/Looks/Face/Texture").GetAttribute("inputs:file")
        times = range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1)
        info["files"] = [tex.Get(t).path for t in times]
        face = stage.GetPrimAtPath("/Shot/Head/Face")
        info["points"] = len(face.GetAttribute("points").Get())
        root = UsdSkel.Root(stage.GetPrimAtPath("/Shot/Head"))
        if root:
            cache = UsdSkel.Cache()
            cache.Populate(root, Usd.PrimDefaultPredicate)
            skinning = cache.GetSkinningQuery(face)
            skel = cache.GetSkelQuery(UsdSkel.BindingAPI(face).GetInheritedSkeleton())
            query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(face))
            deformed = []
            for t in times:
                w = skinning.GetBlendShapeMapper().Remap(skel.GetAnimQuery().ComputeBlendShapeWeights(t)) \
                    if skinning.GetBlendShapeMapper() else skel.GetAnimQuery().ComputeBlendShapeWeights(t)
                sw, si, ss = query.ComputeSubShapeWeights(w)
                pts = Vt.Vec3fArray(face.GetAttribute("points").Get())
                assert query.ComputeDeformedPoints(sw, si, ss, query.ComputeBlendShapePointIndices(),
                                                   query.ComputeSubShapePointOffsets(), pts)
                deformed.append(np.asarray(pts, dtype=np.float64).tolist())
            info["deformed"] = deformed
    out[path] = info
print(json.dumps(out))
'''


def plain_usd(paths, env_path):
    """What a usd-core without usdexpr reads from the stages (see PLAIN_USD); the schema plugin by path."""
    import os

    env = dict(os.environ, PXR_PLUGINPATH_NAME=str(env_path))
    r = subprocess.run([sys.executable, "-c", PLAIN_USD, *map(str, paths)], capture_output=True, text=True,
                       env=env, cwd="/", timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def text_layers_are_light(path):
    """Every .usda layer of a stage's layer stack: no time sample and no array over 64 values."""
    from pxr import Sdf, Usd

    stage = Usd.Stage.Open(str(path))
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        if not layer.realPath.endswith(".usda"):
            continue
        found = []

        def visit(p, layer=layer, found=found):
            spec = layer.GetAttributeAtPath(p) if p.IsPropertyPath() else None
            if spec is None:
                return
            if layer.GetNumTimeSamplesForPath(p) or (spec.HasDefaultValue() and hasattr(spec.default, "__len__")
                                                      and not isinstance(spec.default, str)
                                                      and len(spec.default) > 64):
                found.append(str(p))

        layer.Traverse(Sdf.Path.absoluteRootPath, visit)
        assert not found, (layer.realPath, found[:5])


@pytest.fixture
def tiny(tmp_path):
    """The tiny (2D, card) subject, a 10-frame driver, the full shot, two chunks, clips and flattened."""
    write_tiny_inputs(tmp_path)
    base = ["map", "--subject", str(tmp_path / "subject" / "subject.usda"), "--driver",
            str(tmp_path / "driver.usda"), "--head-pose", "2d", "--progress", "none"]
    assert main(base + ["--out", str(tmp_path / "full" / "shot.usda")]) == 0
    chunked = tmp_path / "chunked" / "shot.usda"
    for spec in ("1-5", "6-10"):
        assert main(base + ["--out", str(chunked), "--frames", spec]) == 0
    assert main(["stitch", str(chunked)]) == 0
    assert main(["stitch", str(chunked.with_name("flat.usda")), str(chunked.with_name("shot.1-5.usda")),
                 str(chunked.with_name("shot.6-10.usda")), "--flatten"]) == 0
    return tmp_path


def tiny_stages(d):
    return [d / "subject" / "subject.usda", d / "driver.usda", d / "full" / "shot.usda",
            d / "chunked" / "shot.1-5.usda", d / "chunked" / "shot.6-10.usda", d / "chunked" / "shot.usda",
            d / "chunked" / "flat.usda"]


def test_every_stage_passes_usd_validation_and_the_asset_validator(tiny, capsys):
    from usdexpr.io.validation import usd_validators, validate_stage

    assert len(usd_validators()) >= 25 and "usdSkelValidators:SkelBindingApiValidator" in usd_validators()
    for path in tiny_stages(tiny):
        kind, findings = validate_stage(path)
        # the tiny subject is hand-made, not a whole subject: usdexpr's subject checks are tests of their own
        assert [str(f) for f in findings if f.severity in ("error", "warning")
                and not f.check.startswith("usdExpr:Subject")] == [], path
        assert kind in ("subject", "driver", "shot")
        text_layers_are_light(path)
    assert main(["validate", str(tiny / "chunked" / "shot.usda"), "--json"]) == 0
    v = json.loads(capsys.readouterr().out)
    assert v["passed"] and v["asset_validator"] and v["usd_validators"] == len(usd_validators())


def test_validate_reports_the_asset_validators_failures(tiny, capsys):
    """Bulk written into the text layer is what the Asset Validator fails, and validate says so."""
    from pxr import Usd, Vt

    path = tiny / "driver.usda"
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Driver").CreateAttribute("expr:big", __import__("pxr").Sdf.ValueTypeNames.FloatArray,
                                                   custom=True).Set(Vt.FloatArray([0.0] * 100))
    stage.GetRootLayer().Save()
    assert main(["validate", str(path)]) == 1
    out = capsys.readouterr().out
    assert "[omniAssetValidator:UsdAsciiPerformanceChecker]" in out and "large array lengths" in out
    assert main(["validate", str(path), "--no-asset-validator"]) == 0


def test_asset_info_and_the_shot_references_the_subject(tiny):
    from pxr import Sdf, Usd

    for path, name in ((tiny / "subject" / "subject.usda", "subject"), (tiny / "driver.usda", "driver"),
                       (tiny / "full" / "shot.usda", "shot"), (tiny / "chunked" / "shot.usda", "shot")):
        stage = Usd.Stage.Open(str(path))
        info = stage.GetDefaultPrim().GetAssetInfo()
        assert info["name"] == name and info["identifier"].path == f"./{path.name}" and len(info["version"]) == 12
    # the subject shows its face (a card for a 2D subject) with the neutral photo bound
    subject = Usd.Stage.Open(str(tiny / "subject" / "subject.usda"))
    face = subject.GetPrimAtPath("/Subject/Geom/Face")
    assert face.GetTypeName() == "Mesh" and len(face.GetAttribute("points").Get()) == 4
    from pxr import UsdShade

    mat, _ = UsdShade.MaterialBindingAPI(face).ComputeBoundMaterial()
    assert mat.GetPath() == "/Subject/Geom/Looks/Neutral"
    # the shot's head references the subject's face; no topology of its own
    layer = Sdf.Layer.FindOrOpen(str(tiny / "full" / "shot.usda"))
    refs = layer.GetPrimAtPath("/Shot/Head").referenceList.prependedItems
    assert [(r.assetPath, str(r.primPath)) for r in refs] == [("../subject/subject.usda", "/Subject/Geom")]
    assert "faceVertexIndices" not in (tiny / "full" / "shot.usda").read_text()
    # a chunk's crate holds its own frames' samples only
    from usdexpr.io.shot import chunk_frames, shot_frames_path

    assert chunk_frames(Sdf.Layer.FindOrOpen(str(shot_frames_path(tiny / "chunked" / "shot.6-10.usda")))) == \
        [6, 7, 8, 9, 10]


def test_plain_usd_core_opens_every_stage_and_plays_the_shot(tiny):
    from usdexpr.io.stages import SCHEMA_DIR

    got = plain_usd(tiny_stages(tiny), SCHEMA_DIR)
    for path, info in got.items():
        assert info["errors"] == [], path
        assert info["assetInfo"]["name"]
    for shot in ("full/shot.usda", "chunked/shot.usda", "chunked/flat.usda"):
        files = got[str(tiny / shot)]["files"]
        assert [f.split("/")[0] + "/" + f.split("/")[-1] for f in files] == [f"textures/face.{f:04d}.png"
                                                                               for f in range(1, 11)]
        assert len(set(files)) == 10 and got[str(tiny / shot)]["points"] == 4


def test_texture_format_exr_is_recorded_and_renders_like_png(tiny, tmp_path):
    from pxr import Usd

    from usdexpr.io.images import read_image
    from usdexpr.io.shot import read_shot

    out = tmp_path / "exr" / "shot.usda"
    assert main(["map", "--subject", str(tiny / "subject" / "subject.usda"), "--driver", str(tiny / "driver.usda"),
                 "--head-pose", "2d", "--progress", "none", "--out", str(out), "--texture-format", "exr"]) == 0
    s = read_shot(out)
    assert all(p.endswith(".exr") for p in s["textures"])
    stage = Usd.Stage.Open(str(out))
    assert stage.GetPrimAtPath("/Shot").GetAttribute("expr:textureFormat").Get() == "exr"
    assert stage.GetPrimAtPath("/Shot/Looks/Face/Texture").GetAttribute("inputs:sourceColorSpace").Get() == "raw"
    png = read_shot(tiny / "full" / "shot.usda")
    # linear half floats of the same pixels: back to sRGB they agree with the PNG to its rounding
    from usdexpr.core.texturespace import linear_to_srgb

    a, b = linear_to_srgb(read_image(s["textures"][3])), read_image(png["textures"][3])
    assert np.abs(a - b).max() < 1.5 / 255
    assert main(["validate", str(out)]) == 0


@pytest.mark.renderer
def test_render_and_compare_read_exr_shots(tiny, tmp_path):
    out = tmp_path / "exr" / "shot.usda"
    assert main(["map", "--subject", str(tiny / "subject" / "subject.usda"), "--driver", str(tiny / "driver.usda"),
                 "--head-pose", "2d", "--progress", "none", "--out", str(out), "--texture-format", "exr",
                 "--frames", "2-3"]) == 0
    assert main(["stitch", str(out)]) == 0
    assert main(["render", str(out), "--out", str(tmp_path / "exr_frames"), "--progress", "none"]) == 0
    assert main(["render", str(tiny / "full" / "shot.usda"), "--out", str(tmp_path / "png_frames"), "--frames", "2-3",
                 "--progress", "none"]) == 0
    assert main(["compare", str(tmp_path / "exr_frames"), str(tmp_path / "png_frames")]) in (0, 1)


# ------------------------------------------------------------------ a 3D subject: map --mesh (session fixtures)


@pytest.mark.slow
def test_mesh_shot_validates_and_plain_usdskel_plays_it(small_sample, small_subject, tmp_path):
    """``map --mesh`` on the sample: every stage passes both validators, the subject shows the neutral face
    with its expression variants, the shot's per-frame data is small, and a usd-core without usdexpr
    evaluates the blend shapes to the mesh synthesis."""
    from pxr import Usd, UsdGeom

    from usdexpr.core.blendshapes import apply_blend_shapes, mesh_blend_shapes
    from usdexpr.core.mesh_synthesis import subject_mesh_synthesizer
    from usdexpr.io.shot import read_shot, shot_frames_path
    from usdexpr.io.stages import SCHEMA_DIR
    from usdexpr.io.subject import read_subject
    from usdexpr.io.validation import validate_stage

    assert main(["import-curves", str(small_sample / "performer" / "tracked40.json"), "--layout", "ict134",
                 "--out", str(tmp_path / "driver.usda"), "--neutral-frame", "1"]) == 0
    shot = tmp_path / "shot" / "shot.usda"
    assert main(["map", "--subject", str(small_subject), "--driver", str(tmp_path / "driver.usda"), "--out",
                 str(shot), "--mesh", "--frames", "1-6", "--progress", "none"]) == 0
    shot = shot.with_name("shot.1-6.usda")
    for path in (tmp_path / "driver.usda", shot):
        kind, findings = validate_stage(path)
        assert [str(f) for f in findings if f.severity in ("error", "warning")] == [], path
        text_layers_are_light(path)
    # per frame: the frames crate over 6 frames, less its fixed overhead (the same layer with one frame)
    per_frame = shot_frames_path(shot).stat().st_size / 6
    assert per_frame < 5000, per_frame
    # the subject: the neutral face, normals, st, the expression variants switch the mesh
    stage = Usd.Stage.Open(str(small_subject))
    face = UsdGeom.Mesh(stage.GetPrimAtPath("/Subject/Geom/Face"))
    subj = read_subject(small_subject, load_textures=False)
    rest = np.asarray(face.GetPointsAttr().Get(), np.float64)
    np.testing.assert_allclose(rest, subj.meshes["points"][subj.neutral], atol=1e-6)
    assert face.GetNormalsAttr().HasValue() and UsdGeom.PrimvarsAPI(face).GetPrimvar("st").HasValue()
    vset = stage.GetPrimAtPath("/Subject").GetVariantSets().GetVariantSet("expression")
    assert vset.GetVariantSelection() == subj.neutral and len(vset.GetVariantNames()) == len(subj.examples)
    other = next(e.name for e in subj.examples if e.name != subj.neutral)
    vset.SetVariantSelection(other)
    np.testing.assert_allclose(np.asarray(face.GetPointsAttr().Get(), np.float64), subj.meshes["points"][other],
                               atol=1e-6)
    # a plain usd-core plays the shot: UsdSkel's blend shapes are the mesh synthesis of each frame
    got = plain_usd([shot], SCHEMA_DIR)[str(shot)]
    assert got["errors"] == [] and len(set(got["files"])) == 6
    synth = subject_mesh_synthesizer(subj)
    rest, shapes = mesh_blend_shapes(synth, subj.neutral)
    s = read_shot(shot)
    from usdexpr.core.blendshapes import blend_shape_weights

    for k, pts in enumerate(got["deformed"]):
        w = blend_shape_weights(synth, shapes, {r: s["weights"][r][k] for r in s["weights"]}, s["example_names"])
        assert np.abs(np.asarray(pts) - apply_blend_shapes(rest, shapes, w)).max() < 1e-4


def test_texture_space_fills_beyond_the_face_and_follows_a_deformation():
    """A front-facing square over a hidden one on a 40x40 texture: texels outside the square take the
    square's colours, not the backdrop; the hidden square's vertices move onto filled texels; a deformed
    projection is read back into the rest texels."""
    from usdexpr.core.texturespace import texture_space

    uv = np.array([[10, 10], [30, 10], [30, 30], [10, 30], [12, 12], [28, 12], [28, 28], [12, 28.0]])
    depth = np.array([1.0] * 4 + [2.0] * 4)
    cos = np.array([1.0] * 4 + [1.0] * 4)
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    space = texture_space(uv, depth, cos, tris, (40, 40))
    assert space.seen[10:30, 10:30].all() and not space.seen[:10].any()
    assert space.hidden.tolist() == [False] * 4 + [True] * 4     # behind the front square
    img = np.zeros((40, 40, 3), np.float32)
    img[10:30, 10:30] = 0.6                                       # skin on a black backdrop
    out = space.apply(img)
    assert np.allclose(out, 0.6, atol=1e-5)
    st = space.hidden_st(np.stack([uv[:, 0] / 40, 1 - uv[:, 1] / 40], axis=1))
    px = (st[4:, 0] * 40).astype(int), ((1 - st[4:, 1]) * 40).astype(int)
    assert space.filled[px[1], px[0]].all() and np.allclose(st[:4, 0], uv[:4, 0] / 40)
    # the frame's face moved 3 px right: the rest texels read it where it went
    moved = uv + [3.0, 0.0]
    frame = np.zeros((40, 40, 3), np.float32)
    frame[10:30, 13:33] = np.linspace(0, 1, 20)[None, :, None]
    back = space.apply(frame, moved)
    np.testing.assert_allclose(back[20, 12:28, 0], frame[20, 15:31, 0], atol=1e-5)

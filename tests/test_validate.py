"""usdexpr validate: a good subject passes; corrupted copies fail with the expected findings."""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from usdexpr.cli.main import main
from usdexpr.io.images import read_image, write_image
from usdexpr.io.validation import SUBJECT_CHECKS, register_validators, validate_stage

from test_build import build_args, make_examples  # noqa: E402  (tests/ is on sys.path under pytest)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    raw = make_examples(tmp_path_factory.mktemp("vraw") / "raw", n_face=4, n_teeth=1, n_train=4)
    out = tmp_path_factory.mktemp("vgood") / "subject" / "subject.usda"
    assert main(build_args(raw, out)) == 0
    return out


def _copy(good, tmp_path):
    dst = tmp_path / "subject"
    shutil.copytree(good.parent, dst)
    return dst / good.name


def _edit(stage_path, fn):
    from pxr import Usd

    stage = Usd.Stage.Open(str(stage_path))
    fn(stage)
    stage.GetRootLayer().Save()


def test_validators_are_registered_with_docs():
    from pxr import UsdValidation

    names = register_validators()
    reg = UsdValidation.ValidationRegistry()
    assert sorted(names) == sorted(SUBJECT_CHECKS)
    for n in names:
        assert reg.HasValidator(n)
        assert reg.GetOrLoadValidatorByName(n).GetMetadata().doc.strip()
    assert register_validators() == names  # idempotent


def test_good_subject_passes(good, capsys):
    assert main(["validate", str(good)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("Success") and "0 errors" in last


def test_subprocess_exit_codes(good, tmp_path):
    ok = subprocess.run([sys.executable, "-m", "usdexpr", "validate", str(good)], capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stdout.strip().splitlines()[-1].startswith("Success")
    missing = subprocess.run([sys.executable, "-m", "usdexpr", "validate", str(tmp_path / "none.usda")],
                             capture_output=True, text=True)
    assert missing.returncode == 1 and "does not exist" in missing.stdout
    assert missing.stdout.strip().splitlines()[-1].startswith("Failed")


def _set_array(path, attr, fn):
    def edit(stage):
        a = stage.GetPrimAtPath(path).GetAttribute(attr)
        a.Set(fn(a.Get()))
    return edit


CORRUPTIONS = {
    "missing texture": (lambda p: (p.parent / "textures" / "ex1.png").unlink(),
                        "usdExpr:SubjectExamples", "texture ./textures/ex1.png does not exist"),
    "missing layer texture": (lambda p: _edit(p, lambda s: s.GetPrimAtPath("/Subject/Examples/ex1")
                                              .GetAttribute("expr:lowerLayerTexture").Clear()),
                              "usdExpr:SubjectExamples",
                              "has no expr:lowerLayerTexture; rebuild the subject (its layout has layered regions)"),
    "layer texture without visibility": (lambda p: write_image(p.parent / "textures" / "ex1_layers.png",
                                                               np.zeros((200, 150, 3))),
                                         "usdExpr:SubjectExamples", "ex1_layers.png has 3 channels, needs 4"),
    "wrong point count": (lambda p: _edit(p, _set_array("/Subject/Examples/ex0", "expr:points", lambda v: v[:-3])),
                          "usdExpr:SubjectExamples", "has 131 points, the layout has 134"),
    "non-orthonormal basis": (lambda p: _edit(p, _set_array("/Subject/FeatureSets/face", "expr:basis",
                                                            lambda v: type(v)([2.0 * x for x in v]))),
                              "usdExpr:SubjectBases", "not orthonormal"),
    "shape prior of the wrong size": (lambda p: _edit(p, _set_array("/Subject/ShapePrior", "expr:variance",
                                                                   lambda v: v[:-1])),
                                      "usdExpr:SubjectBases", "shape prior: mean 268"),
    "shape prior samples of the wrong size": (lambda p: _edit(p, _set_array("/Subject/ShapePrior", "expr:samples",
                                                                           lambda v: v[:-1])),
                                              "usdExpr:SubjectBases", "shape prior: expr:samples has"),
    "mask hole": (lambda p: write_image(p.parent / "maps" / "mask.png",
                                        np.zeros((200, 150)), bits=16),
                  "usdExpr:SubjectMaps", "the mask covers 0.0% of the face outline"),
    "weight map across a natural edge": (None, "usdExpr:SubjectMaps", "blending across natural edges: eye_r|undereye_r"),
    "missing neutral": (lambda p: _edit(p, lambda s: s.GetPrimAtPath("/Subject").GetAttribute("expr:neutral").Set("x")),
                        "usdExpr:SubjectExamples", "neutral example 'x' is not among the examples"),
    "wrong kind": (lambda p: _edit(p, lambda s: s.GetPrimAtPath("/Subject").SetMetadata("kind", "group")),
                   "usdExpr:SubjectStructure", "kind is 'group'"),
    "folded example": (lambda p: _edit(p, _set_array("/Subject/Examples/ex2", "expr:points",
                                                     lambda v: type(v)([v[39] if i == 36 else v[36] if i == 39 else x
                                                                        for i, x in enumerate(v)]))),
                       "usdExpr:SubjectExamples", "triangles fold against the standard shape"),
}


def _natural_edge_blend(p):
    """Mark a row of eye_r pixels as blending with undereye_r (forbidden: a natural edge)."""
    from usdexpr.io.subject import read_subject

    s = read_subject(p, load_textures=False)
    names = [r.name for r in s.layout.regions]
    er, ur = names.index("eye_r") + 1, names.index("undereye_r") + 1
    ab = read_image(p.parent / "maps" / "blend_regions.png", channels=None)
    w = read_image(p.parent / "maps" / "blend_weight.exr", channels=None)[:, :, 0]
    sel = s.mask == er
    ab[:, :, 1][sel] = ur / 65535.0
    w[sel] = 0.75
    write_image(p.parent / "maps" / "blend_regions.png", ab, bits=16)
    write_image(p.parent / "maps" / "blend_weight.exr", w, bits=32)


CORRUPTIONS["weight map across a natural edge"] = (_natural_edge_blend,) + CORRUPTIONS[
    "weight map across a natural edge"][1:]


@pytest.mark.parametrize("case", sorted(CORRUPTIONS))
def test_corrupted_copy_fails_with_expected_finding(case, good, tmp_path, capsys):
    stage = _copy(good, tmp_path)
    corrupt, check, text = CORRUPTIONS[case]
    corrupt(stage)
    kind, findings = validate_stage(stage)
    assert kind == "subject"
    hits = [f for f in findings if f.check == check and f.severity == "error" and text in f.message]
    assert hits, [str(f) for f in findings]
    assert main(["validate", str(stage)]) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1].startswith("Failed") and any(text in line for line in out[:-1])


def test_strict_turns_warnings_into_failure(good, tmp_path, capsys):
    stage = _copy(good, tmp_path)
    _edit(stage, lambda s: s.GetPrimAtPath("/Subject/Examples/t0").GetAttribute("expr:role").Set("face"))
    assert main(["validate", str(stage)]) == 0
    out = capsys.readouterr().out
    assert "no teeth examples" in out
    assert main(["validate", str(stage), "--strict"]) == 1
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("Failed")


def test_a_subject_from_an_older_layout_is_told_to_rebuild(good, tmp_path, capsys):
    """A subject built before the eyeballs were layers (its recorded eye regions have no anchors) validates,
    with a warning that names the regions and the fix."""
    stage = _copy(good, tmp_path)

    def drop(s):
        for name in ("eye_r", "eye_l"):
            s.GetPrimAtPath(f"/Subject/Layout/Regions/{name}").RemoveProperty("expr:anchors")

    _edit(stage, drop)
    assert main(["validate", str(stage)]) == 0
    out = capsys.readouterr().out
    assert "built with an older ict134 layout: eye_r, eye_l are layers in the current one" in out
    assert "rebuild the subject with usdexpr build" in out
    assert main(["validate", str(good)]) == 0
    assert "older" not in capsys.readouterr().out


def test_a_subject_from_a_layout_without_contour_points_is_told_what_it_misses(good, tmp_path, capsys):
    """A subject built before the warp followed the lid lines (no recorded contour points, so its warp
    takes the chords) validates and synthesizes as built, with a warning that says what a rebuild adds."""
    stage = _copy(good, tmp_path)

    def drop(s):
        lay = s.GetPrimAtPath("/Subject/Layout")
        n = len(lay.GetAttribute("expr:pointNames").Get())
        q = len(lay.GetAttribute("expr:marginOutline").Get())
        tris = [t for t in lay.GetAttribute("expr:triangles").Get() if max(t) < n + q]
        lay.GetAttribute("expr:triangles").Set(tris)
        lay.RemoveProperty("expr:contourIndices")
        lay.RemoveProperty("expr:contourWeights")
        for r in lay.GetChild("Regions").GetChildren():
            r.GetAttribute("expr:polygon").Set([i for i in r.GetAttribute("expr:polygon").Get() if i < n])

    _edit(stage, drop)
    # the edit writes the triangles into the text layer, which the asset validator rightly fails (bulk in ASCII)
    assert main(["validate", str(stage)]) == 1
    assert "omniAssetValidator:UsdAsciiPerformanceChecker" in capsys.readouterr().out
    assert main(["validate", str(stage), "--no-asset-validator"]) == 0
    out = capsys.readouterr().out
    assert "built with an older ict134 layout: its warp follows the eye openings' curves (12 contour points)" in out


def test_not_a_usdexpr_stage(tmp_path, capsys):
    from pxr import Usd

    p = tmp_path / "plain.usda"
    stage = Usd.Stage.CreateNew(str(p))
    stage.SetDefaultPrim(stage.DefinePrim("/World", "Xform"))
    stage.GetRootLayer().Save()
    assert main(["validate", str(p)]) == 1
    assert "neither a subject, a driver nor a shot stage" in capsys.readouterr().out
    assert main(["inspect", str(p)]) == 1


def test_a_contour_attribute_of_the_wrong_length_is_named(good, tmp_path, capsys):
    """expr:contourIndices must hold four indices per contour point; a stage that does not is refused,
    naming the attribute."""
    stage = _copy(good, tmp_path)

    def cut(s):
        a = s.GetPrimAtPath("/Subject/Layout").GetAttribute("expr:contourIndices")
        a.Set(list(a.Get())[:-1])

    _edit(stage, cut)
    assert main(["validate", str(stage)]) == 1
    assert "expr:contourIndices holds 47 values; it needs four per contour point" in capsys.readouterr().out

"""The codeless expr: schema plugin: registered, documented, generated files not stale."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

import usdexpr  # noqa: F401  (registers schemas/)
from pxr import Sdf, Usd

ROOT = Path(__file__).resolve().parent.parent
SCHEMAS = ROOT / "schemas"
API_SCHEMAS = ["ExprSubjectAPI", "ExprLayoutAPI", "ExprRegionAPI", "ExprFeatureSetAPI", "ExprShapePriorAPI",
               "ExprExampleAPI", "ExprCameraAPI", "ExprDriverAPI", "ExprShotExpressionAPI"]


_LAYER = Sdf.Layer.FindOrOpen(str(SCHEMAS / "schema.usda"))  # kept alive: specs die with their layer


def _schema_classes():
    return [p for p in _LAYER.rootPrims if p.specifier == Sdf.SpecifierClass]


def test_schema_usda_is_codeless_and_documented():
    layer = Sdf.Layer.FindOrOpen(str(SCHEMAS / "schema.usda"))
    glob = layer.GetPrimAtPath("/GLOBAL")
    assert glob.customData["libraryName"] == "usdExpr"
    assert glob.customData["skipCodeGeneration"] is True
    classes = _schema_classes()
    assert sorted(c.name for c in classes) == sorted(API_SCHEMAS)
    for cls in classes:
        assert cls.documentation.strip(), cls.name
        assert cls.properties, cls.name
        for prop in cls.properties:
            assert prop.name.startswith("expr:"), (cls.name, prop.name)
            assert prop.documentation.strip(), (cls.name, prop.name)


def test_registry_finds_every_definition():
    reg = Usd.SchemaRegistry()
    for cls in _schema_classes():
        d = reg.FindAppliedAPIPrimDefinition(cls.name)
        assert d is not None, cls.name
        assert sorted(d.GetPropertyNames()) == sorted(p.name for p in cls.properties), cls.name


def test_applied_schema_gives_fallbacks():
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/Example", "Scope")
    prim.ApplyAPI("ExprExampleAPI")
    assert prim.HasAPI("ExprExampleAPI")
    role = prim.GetAttribute("expr:role")
    assert role.Get() == "face" and list(role.GetMetadata("allowedTokens")) == ["face", "teeth"]
    assert prim.GetAttribute("expr:points").GetTypeName() == Sdf.ValueTypeNames.Double2Array


def test_plug_info_has_no_placeholders():
    text = (SCHEMAS / "plugInfo.json").read_text()
    assert "@PLUG_INFO" not in text and '"Name": "usdExpr"' in text


@pytest.mark.skipif(importlib.util.find_spec("jinja2") is None, reason="jinja2 is needed to regenerate")
def test_generated_files_not_stale(tmp_path):
    subprocess.run([sys.executable, str(ROOT / "tools" / "gen_schemas.py"), "--out", str(tmp_path)],
                   check=True, capture_output=True)
    for name in ("generatedSchema.usda", "plugInfo.json"):
        assert (tmp_path / name).read_text() == (SCHEMAS / name).read_text(), f"{name} is stale: run tools/gen_schemas.py"

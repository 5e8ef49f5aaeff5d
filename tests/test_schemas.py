"""The codeless expr: schema plugin: registered by usdexpr.io, documented, generated files not stale.

The package and its core layer import without usd-core.
"""

import importlib.util
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import usdexpr.io  # noqa: F401  (registers schemas/)
from pxr import Sdf, Usd
from usdexpr.io.stages import SCHEMA_DIR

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


def test_schema_dir_is_the_repository_plugin():
    assert SCHEMA_DIR == SCHEMAS


def _run(code):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          cwd=ROOT)


def test_io_registers_before_the_registry_is_first_used():
    """A fresh process that imports pxr first, then usdexpr.io, finds the schemas on first registry use."""
    r = _run("""
        from pxr import Usd
        import usdexpr.io
        assert Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("ExprSubjectAPI") is not None
    """)
    assert r.returncode == 0, r.stderr


def test_package_and_core_import_without_usd():
    """With every ``pxr`` import blocked, usdexpr, its errors, tolerances and every core module import."""
    r = _run("""
        import importlib, pkgutil, sys

        class BlockPxr:
            def find_spec(self, name, path=None, target=None):
                if name == "pxr" or name.startswith("pxr."):
                    raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
                return None

        sys.meta_path.insert(0, BlockPxr())
        import usdexpr, usdexpr.errors, usdexpr.tolerances, usdexpr.core
        names = [f"usdexpr.core.{m.name}" for m in pkgutil.iter_modules(usdexpr.core.__path__)]
        assert names, "no core modules found"
        for name in names:
            importlib.import_module(name)
        assert not [m for m in sys.modules if m == "pxr" or m.startswith("pxr.")]
        print(len(names))
    """)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout) >= 10

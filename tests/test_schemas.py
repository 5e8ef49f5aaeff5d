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
    """In the source tree the package's plugin folder is the repository's ``schemas/``."""
    assert SCHEMA_DIR.resolve() == SCHEMAS.resolve()
    assert SCHEMA_DIR.parent == ROOT / "usdexpr"


def test_plugin_path_route_without_usdexpr():
    """``PXR_PLUGINPATH_NAME=<schemas>`` lets a plain usd-core process (no usdexpr import) find the schemas."""
    import os

    env = dict(os.environ, PXR_PLUGINPATH_NAME=str(SCHEMAS))
    r = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import sys
        from pxr import Usd
        assert "usdexpr" not in sys.modules
        assert Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("ExprSubjectAPI") is not None
    """)], capture_output=True, text=True, cwd="/", env=env)
    assert r.returncode == 0, r.stderr


@pytest.mark.slow
def test_wheel_ships_and_registers_the_schemas(tmp_path, small_subject):
    """A wheel built from the source carries the plugin: installed into a fresh venv (its dependencies
    taken from this environment), outside the source tree, it registers the schemas and a subject
    opens with its applied schemas."""
    import venv

    wheels = tmp_path / "wheels"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(ROOT)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    wheel = next(wheels.glob("usdexpr-*.whl"))
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=True, with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                        str(wheel)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([str(py), "-c", textwrap.dedent(f"""
        import usdexpr.io
        from usdexpr.io.stages import SCHEMA_DIR
        from pxr import Usd
        assert "{env_dir}" in usdexpr.io.__file__, usdexpr.io.__file__
        assert SCHEMA_DIR.is_dir() and not SCHEMA_DIR.is_symlink(), SCHEMA_DIR
        assert Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("ExprSubjectAPI") is not None
        stage = Usd.Stage.Open("{small_subject}")
        prim = stage.GetDefaultPrim()
        assert prim.HasAPI("ExprSubjectAPI"), prim.GetAppliedSchemas()
        assert prim.GetAttribute("expr:layoutName").IsDefined()
    """)], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr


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

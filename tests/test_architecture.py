"""The layer rules of DESIGN.md hold: the import-linter contracts in pyproject.toml, no private names across modules."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "usdexpr"


def test_import_contracts_are_kept():
    """``lint-imports`` over ``[tool.importlinter]``: core and io stay below the upper layers, io modules
    form no cycle, cli commands do not import each other, private modules stay in their package."""
    r = subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
                        "sys.exit(lint_imports_command())", "--no-cache", "--no-logo", "pyproject.toml"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def _module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(dotted):
    rel = Path(*dotted.split("."))
    return (ROOT / rel).with_suffix(".py").is_file() or (ROOT / rel / "__init__.py").is_file()


def private_imports():
    """``(file:line, 'module.name')`` for each underscore name one usdexpr module imports from another."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = _module_name(path)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if source.split(".")[0] != "usdexpr":
                continue
            for alias in node.names:
                n = alias.name
                if n.startswith("_") and not n.startswith("__") and not _is_module(f"{source}.{n}"):
                    found.append((f"{path.relative_to(ROOT)}:{node.lineno}", f"{source}.{n}"))
    return found


def test_no_private_names_imported_across_modules():
    """A name another module needs is public in its home (private modules: the import contract)."""
    found = private_imports()
    assert not found, "private names imported across modules:\n" + "\n".join(f"{w}: {n}" for w, n in found)

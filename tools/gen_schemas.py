#!/usr/bin/env python
"""Regenerate the codeless schema plugin in ``schemas/`` from ``schemas/schema.usda``.

Runs usd-core's own generator (``python -m pxr.Usd.usdGenSchema``; needs
jinja2, at generation time only) into a temporary folder, fills the
``@PLUG_INFO_*@`` placeholders of ``plugInfo.json`` with the real relative
paths of a codeless resource plugin (no library; resources beside
``plugInfo.json``) and writes ``generatedSchema.usda`` and ``plugInfo.json``
into the output folder (default ``schemas/``). Commit both.

    python tools/gen_schemas.py [--out schemas]
"""

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCHEMA = ROOT / "schemas" / "schema.usda"

PLACEHOLDERS = {
    "@PLUG_INFO_LIBRARY_PATH@": "",
    "@PLUG_INFO_RESOURCE_PATH@": ".",
    "@PLUG_INFO_ROOT@": ".",
}


def generate(out_dir, schema=SCHEMA):
    """Generate into ``out_dir``; return the two written paths."""
    out_dir = Path(out_dir)
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema", str(schema), tmp],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"usdGenSchema failed:\n{proc.stdout}\n{proc.stderr}")
        plug = (Path(tmp) / "plugInfo.json").read_text()
        for key, value in PLACEHOLDERS.items():
            plug = plug.replace(key, value)
        if "@PLUG_INFO" in plug:
            raise SystemExit("plugInfo.json still has unfilled @PLUG_INFO_*@ placeholders")
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "plugInfo.json").write_text(plug)
        shutil.copyfile(Path(tmp) / "generatedSchema.usda", out_dir / "generatedSchema.usda")
    return out_dir / "generatedSchema.usda", out_dir / "plugInfo.json"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "schemas"))
    args = ap.parse_args()
    for p in generate(args.out):
        print(f"wrote {p}", file=sys.stderr)


if __name__ == "__main__":
    main()

"""Run render-comparison tests: render each case of a manifest and compare it with its reference images.

MANIFEST is a folder with rendertest.json or rendertest.toml (or that file).
Each case is a stage, rendered by `usdexpr render STAGE --out DIR [--frames F]
[render options]`, or any command that writes images (`{out}` in its arguments
is a fresh folder for them). Its frames are compared, by name, with the
case's reference folder (ref/NAME unless given), using the manifest's
thresholds (idiff's meaning, as in `usdexpr compare`). A reference may have a
per-renderer variant, REF/<renderer-key>/FRAME.png, preferred when present; the
key comes from this machine's OpenGL renderer string (e.g. llvmpipe). --update
rewrites the references (the variant folder when one exists for this renderer)
from the results instead of comparing. --report DIR writes index.html
(reference | result | diff for each failing frame) and report.json. Exit 0 all
cases pass, 1 any case fails, 2 usage error or unusable manifest.
"""

import json
import sys
from pathlib import Path

from ..compare.frames import format_frame, summarize
from ..compare.manifest import load_manifest
from ..compare.rendertest import choose_variant, run_manifest
from ..errors import InputError

NAME = "render-test"
HELP = "render the cases of a test manifest and compare them with reference images"
ORDER = 81
EXAMPLES = (
    "usdexpr render-test tests/ref --report out/ref-report",
    "usdexpr render-test tests/ref --update",
    "usdexpr render-test tests/ref/rendertest.json --case sample --renderer-key llvmpipe --json",
)


def add_arguments(parser):
    parser.add_argument("manifest", metavar="MANIFEST", type=Path,
                        help="folder with rendertest.json or rendertest.toml, or the file")
    parser.add_argument("--update", action="store_true",
                        help="rewrite the reference images from the results instead of comparing")
    parser.add_argument("--report", metavar="DIR", type=Path, help="write DIR/index.html and DIR/report.json")
    parser.add_argument("--case", action="append", metavar="NAME", help="run only this case (repeatable)")
    parser.add_argument("--renderer-key", metavar="KEY",
                        help="reference variant to prefer (default: from the OpenGL renderer string when some "
                             "reference folder has subfolders; 'none' for the default references only)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of lines")


def main(args):
    try:
        manifest = load_manifest(args.manifest)
        if args.case:
            names = {c.name for c in manifest.cases}
            unknown = [n for n in args.case if n not in names]
            if unknown:
                raise InputError(f"{manifest.path}: no case {', '.join(unknown)}; valid: {', '.join(sorted(names))}")
    except InputError as exc:
        print(f"usdexpr render-test: error: {exc}", file=sys.stderr)
        return 2
    variant = choose_variant(manifest, args.renderer_key)
    results = run_manifest(manifest, args.report, args.update, variant, args.case,
                           progress=lambda line: print(line, file=sys.stderr, flush=True))
    ok = all(r.passed for r in results)
    if args.json:
        print(json.dumps({"manifest": str(manifest.path), "passed": ok, "variant": variant,
                          "report": None if args.report is None else str(args.report / "index.html"),
                          "cases": [r.to_dict() for r in results]}, indent=1, sort_keys=True, allow_nan=False))
        return 0 if ok else 1
    for r in results:
        for f in r.frames:
            print(f"{r.case.name}: {format_frame(f, show_diff=False)}")
        detail = r.message or (summarize(r.frames)["line"] if r.frames else "")
        print(f"{r.status.upper():<7} case {r.case.name} ({r.seconds:.1f} s): {detail}")
        if r.status == "error" and r.log:
            print("  " + "\n  ".join(r.log.splitlines()[-8:]))
    npass = sum(r.passed for r in results)
    word = "UPDATED" if args.update and ok else ("PASSED" if ok else "FAILED")
    line = f"{word}: {npass} of {len(results)} cases passed"
    if args.update:
        line = f"{word}: references of {npass} of {len(results)} cases rewritten"
    if args.report is not None:
        line += f"; report {args.report / 'index.html'}"
    print(line)
    return 0 if ok else 1

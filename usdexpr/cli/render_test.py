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
(reference | result | diff for each failing frame, the diffs with their
legend) and report.json.

Exit status (idiff's, as `usdexpr compare`): 0 every case passes, 1 some frame
warns and no case fails, 2 a case fails (a frame over the thresholds, missing
or extra, of another size, unreadable, or the command failed or wrote no
images), 4 the manifest is missing or unusable; 64 a usage error (bad flags).
"""

import json
import sys
from pathlib import Path

from ._common import set_usage_status

NAME = "render-test"
HELP = "render the cases of a test manifest and compare them with reference images"
ORDER = 81
EXAMPLES = (
    "usdexpr render-test tests/ref --report out/ref-report",
    "usdexpr render-test tests/ref --update",
    "usdexpr render-test tests/ref/rendertest.json --case sample --renderer-key llvmpipe --json",
)


def add_arguments(parser):
    from ._common import EXIT_USAGE_COMPARE

    set_usage_status(parser, EXIT_USAGE_COMPARE)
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


def case_status(result):
    """The exit status one case contributes: 0 pass, 1 pass with a warning frame, 2 fail or error."""
    from ..compare.frames import EXIT_FAIL, EXIT_PASS, EXIT_WARN

    if not result.passed:
        return EXIT_FAIL
    return EXIT_WARN if any(f.status == "warn" for f in result.frames) else EXIT_PASS


def main(args):
    from ..compare.frames import EXIT_FILE, format_frame, summarize
    from ..compare.manifest import load_manifest
    from ..compare.rendertest import choose_variant, run_manifest
    from ..errors import InputError
    from ._common import refuse_stdio

    refuse_stdio(args, "manifest", "report")
    try:
        manifest = load_manifest(args.manifest)
        if args.case:
            names = {c.name for c in manifest.cases}
            unknown = [n for n in args.case if n not in names]
            if unknown:
                raise InputError(f"{manifest.path}: no case {', '.join(unknown)}; valid: {', '.join(sorted(names))}")
    except InputError as exc:
        print(f"usdexpr render-test: error: {exc}", file=sys.stderr)
        return EXIT_FILE
    variant = choose_variant(manifest, args.renderer_key)
    results = run_manifest(manifest, args.report, args.update, variant, args.case,
                           progress=lambda line: print(line, file=sys.stderr, flush=True))
    ok = all(r.passed for r in results)
    status = max((case_status(r) for r in results), default=0)
    if args.json:
        print(json.dumps({"manifest": str(manifest.path), "passed": ok, "exit_status": status, "variant": variant,
                          "report": None if args.report is None else str(args.report / "index.html"),
                          "cases": [r.to_dict() for r in results]}, indent=1, sort_keys=True, allow_nan=False))
        return status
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
    return status

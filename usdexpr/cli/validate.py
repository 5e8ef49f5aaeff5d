"""Validate a subject, driver or shot stage.

Runs OpenUSD's composition, stage metadata and schema type validators and
usdexpr's own validators (registered in pxr.UsdValidation as usdExpr:*):
structure, layout, examples (neutral, counts, points, folds, textures), maps
(mask coverage, weight map consistency), PCA bases (sizes, orthonormality) and
asset paths. Prints every finding, then one summary line. Exit 0 when valid,
1 when not; --strict also fails on warnings. --json prints one object
instead: the stage, its kind, every finding (severity, check, message), the
counts and whether it passed.
"""

NAME = "validate"
HELP = "check a subject, driver or shot stage; exit 0 valid, 1 invalid"
ORDER = 22
EXAMPLES = (
    "usdexpr validate subject/subject.usda",
    "usdexpr validate subject/subject.usda --strict",
    "usdexpr validate shot.usda",
    "usdexpr validate shot.usda --strict --json",
)


def add_arguments(p):
    p.add_argument("stage", metavar="STAGE", help="stage to check")
    from ._common import add_json_argument

    p.add_argument("--strict", action="store_true", help="fail on warnings too")
    add_json_argument(p, "the stage, its kind, every finding, the counts and the verdict")


def main(args):
    import time

    from ..io.validation import validate_stage
    from ._common import print_json, refuse_stdio

    refuse_stdio(args, "stage")
    t0 = time.perf_counter()
    kind, findings = validate_stage(args.stage)
    errors = sum(f.severity == "error" for f in findings)
    warnings = sum(f.severity == "warning" for f in findings)
    failed = errors > 0 or (args.strict and warnings > 0)
    if args.json:
        print_json({"command": "validate", "stage": args.stage, "kind": kind, "passed": not failed,
                    "strict": args.strict, "errors": errors, "warnings": warnings,
                    "findings": [{"severity": f.severity, "check": f.check, "message": f.message} for f in findings],
                    "seconds": round(time.perf_counter() - t0, 3)})
        return 1 if failed else 0
    for f in findings:
        print(f)
    print(f"{'Failed' if failed else 'Success'}: {args.stage} ({kind}): {errors} errors, {warnings} warnings"
          + (" (--strict)" if args.strict and warnings and not errors else ""))
    return 1 if failed else 0

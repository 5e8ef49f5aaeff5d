"""Validate a subject, driver or shot stage.

Runs OpenUSD's composition, stage metadata and schema type validators and
usdexpr's own validators (registered in pxr.UsdValidation as usdExpr:*):
structure, layout, examples (neutral, counts, points, folds, textures), maps
(mask coverage, weight map consistency), PCA bases (sizes, orthonormality) and
asset paths. Prints every finding, then one summary line. Exit 0 when valid,
1 when not; --strict also fails on warnings.
"""

NAME = "validate"
HELP = "check a subject, driver or shot stage; exit 0 valid, 1 invalid"
ORDER = 22
EXAMPLES = (
    "usdexpr validate subject/subject.usda",
    "usdexpr validate subject/subject.usda --strict",
    "usdexpr validate shot.usda",
)


def add_arguments(p):
    p.add_argument("stage", metavar="STAGE", help="stage to check")
    p.add_argument("--strict", action="store_true", help="fail on warnings too")


def main(args):
    from ..io.validation import validate_stage

    kind, findings = validate_stage(args.stage)
    for f in findings:
        print(f)
    errors = sum(f.severity == "error" for f in findings)
    warnings = sum(f.severity == "warning" for f in findings)
    failed = errors > 0 or (args.strict and warnings > 0)
    print(f"{'Failed' if failed else 'Success'}: {args.stage} ({kind}): {errors} errors, {warnings} warnings"
          + (" (--strict)" if args.strict and warnings and not errors else ""))
    return 1 if failed else 0

"""Validate a subject, driver or shot stage.

Runs every validator registered with OpenUSD's UsdValidation (all of
usd-core's: composition, stage metadata, schema types, shading, UsdSkel,
UsdGeom, packaging, missing references), NVIDIA's Omniverse Asset Validator
with its default rules (when installed: pip install
omniverse-asset-validator; --no-asset-validator skips it), and usdexpr's own
checks: for a subject its validators registered in pxr.UsdValidation as
usdExpr:* (structure, layout, examples (neutral, counts, points, folds,
textures), maps (mask coverage, weight map consistency), PCA bases (sizes,
orthonormality), asset paths), for a driver or a shot their frames, points,
weights and textures. Prints every finding, then one summary line with the
counts of each. Exit 0 when valid, 1 when not; --strict also fails on
warnings. --json prints one object instead: the stage, its kind, every
finding (severity, check, message), the counts and whether it passed.
"""

NAME = "validate"
HELP = "check a subject, driver or shot stage; exit 0 valid, 1 invalid"
ORDER = 22
EXAMPLES = (
    "usdexpr validate subject/subject.usda",
    "usdexpr validate subject/subject.usda --strict",
    "usdexpr validate shot.usda",
    "usdexpr validate shot.usda --strict --json",
    "usdexpr validate driver.usda --no-asset-validator",
)


def add_arguments(p):
    p.add_argument("stage", metavar="STAGE", help="stage to check")
    from ._common import add_json_argument

    p.add_argument("--strict", action="store_true", help="fail on warnings too")
    p.add_argument("--no-asset-validator", action="store_true",
                   help="skip NVIDIA's Omniverse Asset Validator (run by default when installed)")
    add_json_argument(p, "the stage, its kind, every finding, the counts and the verdict")


def main(args):
    import time

    from ..io.validation import ASSET_VALIDATOR, usd_validators, validate_stage
    from ._common import print_json, refuse_stdio

    refuse_stdio(args, "stage")
    t0 = time.perf_counter()
    kind, findings = validate_stage(args.stage, asset_validator=not args.no_asset_validator)
    errors = sum(f.severity == "error" for f in findings)
    warnings = sum(f.severity == "warning" for f in findings)
    by_source = {}
    for f in findings:
        if f.severity in ("error", "warning"):
            source = "asset validator" if f.check.startswith(ASSET_VALIDATOR) else (
                "usdexpr" if f.check.startswith("usdExpr:") else "UsdValidation")
            by_source[source] = by_source.get(source, 0) + 1
    failed = errors > 0 or (args.strict and warnings > 0)
    if args.json:
        print_json({"command": "validate", "stage": args.stage, "kind": kind, "passed": not failed,
                    "strict": args.strict, "errors": errors, "warnings": warnings,
                    "usd_validators": len(usd_validators()), "asset_validator": not args.no_asset_validator and
                    not any(f.severity == "info" and f.check == ASSET_VALIDATOR for f in findings),
                    "findings_by_source": by_source,
                    "findings": [{"severity": f.severity, "check": f.check, "message": f.message} for f in findings],
                    "seconds": round(time.perf_counter() - t0, 3)})
        return 1 if failed else 0
    for f in findings:
        print(f)
    ran = f"{len(usd_validators())} UsdValidation validators, usdexpr's checks"
    if not args.no_asset_validator and not any(f.severity == "info" and f.check == ASSET_VALIDATOR for f in findings):
        ran += ", the Omniverse Asset Validator"
    print(f"{'Failed' if failed else 'Success'}: {args.stage} ({kind}): {errors} errors, {warnings} warnings"
          + (" (--strict)" if args.strict and warnings and not errors else "") + f" ({ran})")
    return 1 if failed else 0

"""Checks shared by the subcommands (a module starting with ``_``, so not a subcommand itself)."""

#: File name endings of a USD stage that ``--out`` may name.
USD_EXTENSIONS = (".usda", ".usdc", ".usd")


def require_usd_out(args):
    """Exit with a usage error (2) unless ``args.out`` names a .usda, .usdc or .usd file."""
    if not str(args.out).lower().endswith(USD_EXTENSIONS):
        args._parser.error(f"--out must be a .usda, .usdc or .usd file, got {args.out}")

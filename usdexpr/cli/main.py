"""usdexpr: geometry-driven photorealistic facial expression synthesis for USD pipelines.

Run ``usdexpr COMMAND --help`` for a command's options and examples.
Exit status: 0 success, 1 failure (bad input, invalid stage), 2 usage error.
"""

import argparse
import importlib
import pkgutil
import sys

from .. import cli as _cli_pkg
from ..errors import UsdExprError


def _commands():
    mods = []
    for info in pkgutil.iter_modules(_cli_pkg.__path__):
        if info.name.startswith("_") or info.name == "main":
            continue
        mod = importlib.import_module(f"{_cli_pkg.__name__}.{info.name}")
        if hasattr(mod, "NAME") and hasattr(mod, "main"):
            mods.append(mod)
    return sorted(mods, key=lambda m: (getattr(m, "ORDER", 100), m.NAME))


def build_parser():
    """The top-level parser with every subcommand registered."""
    mods = _commands()
    examples = "\n".join(f"  {ex}" for m in mods for ex in getattr(m, "EXAMPLES", ())[:1])
    parser = argparse.ArgumentParser(
        prog="usdexpr",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"examples:\n{examples}",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"usdexpr {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands",
                                description="run 'usdexpr COMMAND --help' for its options and examples")
    for m in mods:
        epilog = "examples:\n" + "\n".join(f"  {ex}" for ex in getattr(m, "EXAMPLES", ()))
        p = sub.add_parser(m.NAME, help=m.HELP, description=(m.__doc__ or m.HELP).strip(),
                           epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
        m.add_arguments(p)
        p.set_defaults(_main=m.main, _parser=p)
    return parser


def main(argv=None):
    """Parse ``argv`` and run the subcommand; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._main(args) or 0)
    except UsdExprError as exc:
        print(f"usdexpr {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"usdexpr {args.command}: interrupted", file=sys.stderr)
        return 130


def run():
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    run()

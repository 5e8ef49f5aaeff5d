"""Checks shared by the subcommands (a module starting with ``_``, so not a subcommand itself)."""

#: File name endings of a USD stage that ``--out`` may name.
USD_EXTENSIONS = (".usda", ".usdc", ".usd")


def require_usd_out(args):
    """Exit with a usage error (2) unless ``args.out`` names a .usda, .usdc or .usd file."""
    if not str(args.out).lower().endswith(USD_EXTENSIONS):
        args._parser.error(f"--out must be a .usda, .usdc or .usd file, got {args.out}")


def size_type(minimum=1, maximum=None):
    """An argparse ``type`` for ``--size WxH``: ``"600x800"`` -> ``(600, 800)``.

    A malformed value or one outside ``minimum..maximum`` is a usage error
    (exit status 2) naming the value and what would be valid.
    """
    import argparse

    limits = f"{minimum}..{maximum}" if maximum is not None else f">= {minimum}"

    def parse(text):
        try:
            w, h = (int(v) for v in str(text).lower().split("x"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid size {text!r}; valid: WxH, e.g. 600x800") from None
        if min(w, h) < minimum or (maximum is not None and max(w, h) > maximum):
            raise argparse.ArgumentTypeError(f"invalid size {text!r}; width and height must be {limits}")
        return w, h

    return parse


def _finite_float(text, positive):
    """``text`` as a finite float, > 0 (``positive``) or >= 0; anything else an argparse error naming it."""
    import argparse
    import math

    valid = "a finite number > 0" if positive else "a finite number >= 0"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number {text!r}; valid: {valid}") from None
    if not (math.isfinite(v) and (v > 0 if positive else v >= 0)):
        raise argparse.ArgumentTypeError(f"must be {valid}, got {text}")
    return v


def nonnegative_float(text):
    """An argparse ``type`` for a finite number >= 0; anything else is a usage error naming the value."""
    return _finite_float(text, positive=False)


def positive_float(text):
    """An argparse ``type`` for a finite number > 0; anything else is a usage error (exit status 2) naming it."""
    return _finite_float(text, positive=True)


def add_synthesis_arguments(parser, interpolation="cubic"):
    """``--locality L`` (the convex weights' locality term, usdexpr.core.qp) and ``--interpolation``
    (the warp's sampling, ``Synthesizer(interpolation=)``), for synth, eval, map and edit."""
    from .. import tolerances
    from ..core.synthesis import INTERPOLATIONS

    parser.add_argument("--locality", type=nonnegative_float, default=tolerances.QP_LOCALITY, metavar="L",
                        help="weight of the convex weights' locality term, which prefers examples near the "
                             "target over far ones that average to it; 0 is the paper's eq. 2 "
                             "(default %(default)s)")
    parser.add_argument("--interpolation", choices=INTERPOLATIONS, default=interpolation,
                        help="how the warp to the target geometry samples (OpenCV's remap): cubic (sharper, about 8 ms "
                             "more per 600x800 frame on two cores) or linear (default %(default)s)")


def layout_from_files(folder):
    """The layout named by the first points file of ``folder`` that names one; a LayoutError if none does."""
    import json
    from pathlib import Path

    from ..errors import LayoutError

    for p in sorted(Path(folder).glob("*.json")):
        try:
            name = json.loads(p.read_text()).get("layout")
        except (OSError, ValueError, AttributeError):
            continue
        if name:
            return name
    raise LayoutError(f"{folder}: the points files do not name a layout; pass --layout NAME|FILE")

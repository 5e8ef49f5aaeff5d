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


def setting_type(name):
    """An argparse ``type`` running the validator of setting ``name`` (``usdexpr.pipeline.settings``).

    A bad value is a usage error (exit status 2) naming it and what would be valid.
    """
    import argparse

    from ..pipeline.settings import SettingsError, validate

    def parse(text):
        try:
            return validate(name, text)
        except SettingsError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    parse.__name__ = name  # argparse names the type in its messages
    return parse


def add_synthesis_arguments(parser):
    """``--locality L`` (the convex weights' locality term, usdexpr.core.qp) and ``--interpolation``
    (the warp's sampling), for synth, eval, map and edit."""
    from ..core.synthesis import INTERPOLATIONS
    from ..pipeline.settings import DEFAULTS

    parser.add_argument("--locality", type=setting_type("locality"), default=DEFAULTS.locality, metavar="L",
                        help="weight of the convex weights' locality term, which prefers examples near the "
                             "target over far ones that average to it; 0 is the paper's eq. 2 "
                             "(default %(default)s)")
    parser.add_argument("--interpolation", choices=INTERPOLATIONS, default=DEFAULTS.interpolation,
                        help="how the warp to the target geometry samples (OpenCV's remap): cubic (sharper) "
                             "or linear (default %(default)s)")


def add_inference_arguments(parser):
    """``--inference {hierarchical,prior}`` and ``--prior-noise``, for the commands that complete partial points."""
    from ..core.propagation import INFERENCE
    from ..pipeline.settings import DEFAULTS

    parser.add_argument("--inference", choices=INFERENCE, default=DEFAULTS.inference,
                        help="how missing points are inferred: the paper's hierarchical PCA propagation, or the "
                             "subject's shape prior (the Gaussian of the training expressions nearest the known "
                             "points; lower error from few points, no hierarchy; default %(default)s)")
    add_prior_noise_argument(parser, "with --inference prior: the known points' error variance in px^2, i.e. "
                                     "the tracker's noise (default %(default)s)")


def add_prior_noise_argument(parser, help):
    """``--prior-noise PX2`` (> 0)."""
    from ..pipeline.settings import DEFAULTS

    parser.add_argument("--prior-noise", type=setting_type("prior_noise"), default=DEFAULTS.prior_noise, metavar="PX2",
                        help=help)


def add_propagation_arguments(parser):
    """``--iterations N`` and ``--tolerance T``: the propagation's stop criteria."""
    from ..pipeline.settings import DEFAULTS

    parser.add_argument("--iterations", type=setting_type("iterations"), default=DEFAULTS.iterations, metavar="N",
                        help="maximum propagation iterations (default %(default)s)")
    parser.add_argument("--tolerance", type=setting_type("tolerance"), default=DEFAULTS.tolerance, metavar="T",
                        help="stop when the known points' mean progress per iteration is below T px "
                             "(default %(default)s)")


def settings_from_args(args, **overrides):
    """The :class:`~usdexpr.pipeline.settings.SynthesisSettings` of a command's parsed arguments.

    Every setting the command has an argument for is taken from it (``--teeth-from`` is
    ``args.teeth_from``, ...); the rest keep their defaults. ``overrides`` win. A bad
    value is a usage error (exit status 2).
    """
    from dataclasses import fields

    from ..pipeline.settings import SettingsError, SynthesisSettings

    values = {f.name: getattr(args, f.name) for f in fields(SynthesisSettings) if hasattr(args, f.name)}
    values.update(overrides)
    try:
        return SynthesisSettings(**values)
    except SettingsError as e:
        args._parser.error(str(e))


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

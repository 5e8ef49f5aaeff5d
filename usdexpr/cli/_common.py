"""Checks shared by the subcommands (a module starting with ``_``, so not a subcommand itself)."""

#: File name endings of a USD stage that ``--out`` may name.
USD_EXTENSIONS = (".usda", ".usdc", ".usd")


def require_usd_out(args):
    """Exit with a usage error (2) unless ``args.out`` names a .usda, .usdc or .usd file."""
    if not str(args.out).lower().endswith(USD_EXTENSIONS):
        args._parser.error(f"--out must be a .usda, .usdc or .usd file, got {args.out}")


#: The largest width or height ``--size`` takes: an 8192 x 8192 RGB float32 frame is 805 MB, and synthesis
#: and rendering hold several buffers of that size.
MAX_SIZE = 8192

#: The largest ``--smooth`` sigma, in frames: the Gaussian spans 8 sigma, and a sigma past a few hundred
#: frames smooths a whole shot flat while costing memory in proportion.
MAX_SMOOTH = 500.0


def size_type(minimum=1, maximum=MAX_SIZE):
    """An argparse ``type`` for ``--size WxH``: ``"600x800"`` -> ``(600, 800)``.

    A malformed value or one outside ``minimum..maximum`` is a usage error
    (exit status 2) naming the value and what would be valid.
    """
    import argparse

    limits = f"{minimum}..{maximum}"

    def parse(text):
        try:
            w, h = (int(v) for v in str(text).lower().split("x"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid size {text!r}; valid: WxH, e.g. 600x800") from None
        if min(w, h) < minimum or max(w, h) > maximum:
            raise argparse.ArgumentTypeError(f"invalid size {text!r}; width and height must be {limits}")
        return w, h

    return parse


def smooth_type(text):
    """An argparse ``type`` for ``--smooth SIGMA``: a finite number in 0..MAX_SMOOTH frames, else a usage error."""
    import argparse
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid sigma {text!r}; valid: a number of frames in 0..{MAX_SMOOTH:g}") \
            from None
    if not (math.isfinite(v) and 0.0 <= v <= MAX_SMOOTH):
        raise argparse.ArgumentTypeError(f"sigma must be a number of frames in 0..{MAX_SMOOTH:g}, got {text}")
    return v


#: The most threads ``--workers`` takes.
MAX_WORKERS = 64


def workers_type(text):
    """An argparse ``type`` for ``--workers N``: an integer in 1..MAX_WORKERS, else a usage error."""
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid thread count {text!r}; valid: an integer in 1..{MAX_WORKERS}") \
            from None
    if not 1 <= v <= MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"thread count must be in 1..{MAX_WORKERS}, got {text}")
    return v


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
    """``--inference {auto,prior,hierarchical}`` and ``--prior-noise``, for the commands that complete partial
    points."""
    from ..pipeline.settings import DEFAULTS, INFERENCE_CHOICES

    parser.add_argument("--inference", choices=INFERENCE_CHOICES, default=DEFAULTS.inference,
                        help="how missing points are inferred: the subject's shape prior (the Gaussian of the "
                             "training expressions nearest the known points; lower error from few points, no "
                             "hierarchy), the paper's hierarchical PCA propagation, or auto: the prior where the "
                             "subject has one, else hierarchical (default %(default)s)")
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


def frames_type(text):
    """An argparse ``type`` for ``--frames``: a farm's frame list -> sorted unique list of int.

    ``A``, ``A-B``, ``A-BxN``, ``A:B`` and comma-joined mixtures
    (:func:`usdexpr.io.shot.parse_frame_list`); anything else, an empty range
    (``6-1``) or a step of 0 is a usage error (exit status 2) naming the valid forms.
    """
    import argparse

    from ..errors import InputError
    from ..io.shot import parse_frame_list

    try:
        return parse_frame_list(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--frames ")) from None



def refuse_stdio(args, *dests):
    """A usage error (exit status 2) where an argument in ``dests`` is ``-``.

    For commands whose output is several files (or whose input must be a file
    on disk), ``-`` is not standard input or output; this refuses it rather
    than reading or writing a file named ``-``.
    """
    for dest in dests:
        value = getattr(args, dest, None)
        if value is not None and str(value) == "-":
            flag = dest if dest in {a.dest for a in args._parser._actions if not a.option_strings} \
                else "--" + dest.replace("_", "-")
            args._parser.error(f"{flag} -: this command reads and writes files, not standard input or output; "
                               "valid: a file or folder name")


#: The values of ``--progress``.
PROGRESS_MODES = ("auto", "bar", "json", "openjd", "none")


def add_progress_argument(parser):
    """``--progress {auto,bar,json,openjd,none}``: how a command reports each finished item on stderr.

    ``bar`` is a tqdm progress bar; ``json`` one line per finished item,
    ``{"what", "frame", "done", "total", "seconds", "output"}``, for farm
    engines and scripts; ``openjd`` the ``openjd_progress: P`` and
    ``openjd_status: ...`` lines that Open Job Description runtimes (Deadline
    Cloud's worker agent, ``openjd run``) read; ``auto`` (the default) is
    ``bar`` on a terminal and ``json`` otherwise.
    """
    parser.add_argument("--progress", choices=PROGRESS_MODES, default="auto",
                        help="progress on stderr: a bar, one JSON line per finished frame, Open Job Description "
                             "progress lines, or none (default auto: a bar on a terminal, JSON lines otherwise)")


def progress_for(args, what, describe=None, stream=None):
    """The ``progress(iterable, total) -> iterable`` wrapper that ``args.progress`` asks for.

    Parameters
    ----------
    args : argparse.Namespace
        With ``progress`` (:func:`add_progress_argument`); without it, ``auto``.
    what : str
        The command's name, the bar's label and the lines' ``what``.
    describe : callable or None
        ``describe(item) -> (frame, output)``: the frame number and the file
        written for an item the wrapped loop yields; None reports the item itself
        as the frame, with no output.
    stream : file or None
        Default ``sys.stderr``.

    Returns
    -------
    callable
        An item counts as finished when the loop asks for the next one (or
        ends); its line carries the seconds since the previous one finished.
    """
    import json
    import sys
    import time

    stream = stream if stream is not None else sys.stderr
    mode = getattr(args, "progress", "auto")
    if mode == "auto":
        mode = "bar" if getattr(stream, "isatty", lambda: False)() else "json"
    describe = describe or (lambda item: (item, None))

    def bar(it, total):
        from tqdm import tqdm

        return tqdm(it, total=total, desc=what, unit="frame", file=stream)

    def lines(it, total):
        done = 0
        t = time.perf_counter()
        for item in it:
            yield item
            now = time.perf_counter()
            done += 1
            frame, output = describe(item)
            if mode == "json":
                rec = {"what": what, "frame": int(frame), "done": done, "total": int(total),
                       "seconds": round(now - t, 4), "output": None if output is None else str(output)}
                stream.write(json.dumps(rec) + "\n")
            else:
                stream.write(f"openjd_progress: {100.0 * done / max(int(total), 1):.1f}\n"
                             f"openjd_status: {what} frame {int(frame)} ({done}/{int(total)})\n")
            stream.flush()
            t = now

    if mode == "none":
        return lambda it, total: it
    return bar if mode == "bar" else lines


def add_json_argument(parser, what="what was written, counts and timings"):
    """``--json``: print one JSON object on stdout (``what``) instead of text lines."""
    parser.add_argument("--json", action="store_true", help=f"print one JSON object on stdout: {what}")


def print_json(obj):
    """Print ``obj`` as one JSON object on stdout (paths become strings, keys sorted)."""
    import json
    from pathlib import PurePath

    def default(o):
        if isinstance(o, PurePath):
            return str(o)
        if hasattr(o, "tolist"):
            return o.tolist()
        raise TypeError(f"{type(o).__name__} is not JSON serializable")

    print(json.dumps(obj, indent=1, sort_keys=True, default=default, allow_nan=False))


def set_usage_status(parser, status):
    """Make ``parser``'s usage errors (bad flags, ``args._parser.error``) exit with ``status`` instead of 2.

    For the commands whose other exit statuses are idiff's (compare, render-test), where 2 means "failed".
    """
    import sys

    def error(message):
        parser.print_usage(sys.stderr)
        parser.exit(status, f"{parser.prog}: error: {message}\n")

    parse_known_args = parser.parse_known_args

    def strict(args=None, namespace=None):
        # unknown flags would otherwise reach the top-level parser, whose usage errors exit 2
        ns, extras = parse_known_args(args, namespace)
        if extras:
            error(f"unrecognized arguments: {' '.join(extras)}")
        return ns, extras

    parser.error = error
    parser.parse_known_args = strict


#: The usage-error exit status of compare and render-test, whose 2 is idiff's "failed"
#: (the value of usdexpr.compare.frames.EXIT_USAGE; here so no heavy import is needed to build the parser).
EXIT_USAGE_COMPARE = 64

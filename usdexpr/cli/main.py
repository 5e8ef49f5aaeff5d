"""usdexpr: geometry-driven photorealistic facial expression synthesis for USD pipelines.

Run ``usdexpr COMMAND --help`` for a command's options and examples.
Exit status: 0 success, 1 failure (bad input, invalid stage), 2 usage error,
130 interrupted (SIGINT, Ctrl-C), 143 terminated (SIGTERM); an interrupted or
terminated command leaves the previous result whole and none of its own files.
"""

import argparse
import contextlib
import gc
import importlib
import os
import pkgutil
import signal
import sys
import threading

from .. import cli as _cli_pkg
from ..errors import UsdExprError


def _commands(only=None):
    """The command modules, by ORDER; with ``only`` (a command name) just that one when its module is
    ``only`` with ``_`` for ``-`` (importing every module costs the set-up of all of them)."""
    names = [i.name for i in pkgutil.iter_modules(_cli_pkg.__path__)]
    if only is not None and only.replace("-", "_") in names and not only.startswith("_") and only != "main":
        mod = importlib.import_module(f"{_cli_pkg.__name__}.{only.replace('-', '_')}")
        if getattr(mod, "NAME", None) == only and hasattr(mod, "main"):
            return [mod]
    mods = []
    for info in pkgutil.iter_modules(_cli_pkg.__path__):
        if info.name.startswith("_") or info.name == "main":
            continue
        mod = importlib.import_module(f"{_cli_pkg.__name__}.{info.name}")
        if hasattr(mod, "NAME") and hasattr(mod, "main"):
            mods.append(mod)
    return sorted(mods, key=lambda m: (getattr(m, "ORDER", 100), m.NAME))


def build_parser(only=None):
    """The top-level parser with every subcommand registered.

    ``only``: a command name; when its module is found, the parser has that
    command alone (every other command's module and argument set-up, which
    may import heavy modules, is left out), so running one command costs only
    its own set-up.
    """
    mods = _commands(only)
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


def main(argv=None, process=False):
    """Parse ``argv`` and run the subcommand; return the exit status.

    ``process``: True when the call is the whole process (:func:`run`, the console script). The
    garbage collector then pauses while the command's set-up imports its modules and builds the
    parser, and the objects made so far (tens of thousands, alive until the process ends) are moved
    out of its reach (:func:`gc.freeze`), so that neither the collections while the command runs nor
    the one at interpreter exit traverse them; objects made afterwards are collected as always.
    False (a call from Python, e.g. a test) leaves the collector as it is.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    collecting = process and gc.isenabled()
    if collecting:
        gc.disable()
    try:
        parser = build_parser(only=argv[0] if argv and not argv[0].startswith("-") else None)
    finally:
        if process:
            gc.freeze()
        if collecting:
            gc.enable()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        with _sigterm_as_interrupt():
            return int(args._main(args) or 0)
    except UsdExprError as exc:
        _say(args.command, f"error: {exc}")
        return 1
    except Terminated:
        _say(args.command, "terminated; the previous result is unchanged")
        return 143
    except KeyboardInterrupt:
        _say(args.command, "interrupted; the previous result is unchanged")
        return 130
    except MemoryError:
        _say(args.command, "error: out of memory (an input asks for more than this machine has); "
                           "use smaller inputs or sizes")
        return 1
    except OSError as exc:  # a file the command could not read or write, outside usdexpr's own checks
        where = f"{exc.filename}: " if exc.filename else ""
        _say(args.command, f"error: {where}{(exc.strerror or str(exc)).lower()}")
        return 1
    except RecursionError:
        _say(args.command, "error: an input nests too deep to read")
        return 1
    except Exception as exc:
        if os.environ.get(TRACEBACK_ENV):
            raise
        _say(args.command, f"internal error: {type(exc).__name__}: {exc} (a bug in usdexpr, not in your input "
                           f"as far as its checks know; {TRACEBACK_ENV}=1 shows where; please report it with the "
                           "command line)")
        return INTERNAL_ERROR


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is like a ``KeyboardInterrupt``, so the same ``finally`` blocks and
    context managers clean up; :func:`main` exits 143 for it."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """While the command runs, SIGTERM raises :class:`Terminated` (in the main thread; the previous handler
    comes back afterwards, so a test calling :func:`main` leaves its process as it was)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "SIGTERM"):
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    if previous is None:   # a handler not installed from Python: the default is what it did
        previous = signal.SIG_DFL
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


#: Environment variable that makes an unexpected exception show its Python traceback.
TRACEBACK_ENV = "USDEXPR_TRACEBACK"

#: Exit status of an unexpected exception (a bug): 1 like every failure the user sees, with the message
#: saying "internal error".
INTERNAL_ERROR = 1


def _say(command, text):
    """Print ``usdexpr COMMAND: TEXT`` on stderr as one line."""
    print(f"usdexpr {command}: {' '.join(str(text).split())}", file=sys.stderr)


#: The BLAS thread count the commands run numpy's OpenBLAS with, unless the environment sets one.
BLAS_THREADS_ENV = "OPENBLAS_NUM_THREADS"


def run():
    """Console-script entry point.

    Before anything imports numpy, sets :data:`BLAS_THREADS_ENV` to 1 when it is unset: the
    commands' matrices are small (the largest product of a frame is the shape prior's
    covariance over its training expressions), and a threaded BLAS call waits for its threads,
    which beside ``map``'s frame threads and OpenCV's on a loaded machine takes far longer than
    the product itself (docs/measurements.md). The results are the same either way. The
    command runs with ``process=True`` (:func:`main`).
    """
    os.environ.setdefault(BLAS_THREADS_ENV, "1")
    sys.exit(main(process=True))


if __name__ == "__main__":
    run()

"""Interactive expression editor (paper sec. 13) in the browser.

Serves a page that shows the subject's synthesized expression with its
feature points as handles. Dragging a point infers all the others by motion
propagation (sec. 10.1) from the dragged and pinned points, and re-synthesizes
the image with its expression details while you drag; "hold other regions"
makes an edit local (the other eye/nose/mouth regions stay put). Undo/redo,
reset to neutral, per-point pins (shift-click), a mirror (symmetric) toggle,
loading a points file, saving the expression (points file + image, into --out
only) and keying it into a shot stage at a time code (``usdexpr render``
plays the keys back).

The server listens on 127.0.0.1 unless --host says otherwise; it serves only
its page, its assets and the one subject.
"""

import ipaddress
import socket
import sys
import threading
from pathlib import Path

NAME = "edit"
HELP = "interactive expression editor in the browser (drag feature points)"
ORDER = 90
EXAMPLES = (
    "usdexpr edit /tmp/s600/subject/subject.usda --open",
    "usdexpr edit subject.usda --port 9000 --out edits/",
)


def add_arguments(parser):
    parser.add_argument("subject", help="subject asset (.usda) made by `usdexpr build`")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1; anything else is reachable by others)")
    parser.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0 picks a free one)")
    parser.add_argument("--open", action="store_true", help="open the page in the default web browser")
    parser.add_argument("--out", default="edits", metavar="DIR",
                        help="folder for saved expressions and shot stages (default ./edits)")
    from ._common import add_synthesis_arguments

    add_synthesis_arguments(parser)
    parser.add_argument("--max-sessions", type=int, default=8, metavar="N",
                        help="browser tabs kept at once; the least recently used is dropped (default 8)")


def is_loopback(host):
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _listen(host, port):
    """A bound, listening TCP socket, or :class:`InputError`."""
    from ..errors import InputError

    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(64)
    except OSError as exc:
        sock.close()
        raise InputError(f"cannot listen on {host}:{port} ({exc.strerror or exc}); "
                         "choose another --host or --port") from None
    return sock


def check_out_folder(folder):
    """Refuse (exit 1) an ``--out`` that is a file, or lies under one, or cannot be written, before serving."""
    import os

    from ..errors import OutputError

    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: --out is a file; valid: a folder for saved expressions (made if missing)")
    parent = out
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{out}: cannot make the --out folder: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: cannot write into {parent} (no permission); valid: a writable folder")


def main(args):
    from werkzeug.serving import make_server

    from ..editor.engine import SubjectEngine
    from ..editor.server import create_app
    from ..io.checks import open_subject
    from ._common import settings_from_args

    if not 0 <= args.port <= 65535:
        args._parser.error(f"--port {args.port} is out of range; valid: 0..65535")
    if args.max_sessions < 1:
        args._parser.error(f"--max-sessions {args.max_sessions} must be at least 1")
    check_out_folder(args.out)
    loopback = is_loopback(args.host)
    if not loopback:
        print(f"usdexpr edit: warning: listening on {args.host}, not loopback: anyone who can reach this "
              "machine can use the editor and write into --out", file=sys.stderr)
    sock = _listen(args.host, args.port)
    try:
        print(f"usdexpr edit: loading {args.subject} ...", file=sys.stderr)
        subject = open_subject(args.subject)
        engine = SubjectEngine(subject, settings_from_args(args))
        app = create_app(engine, Path(args.out), max_sessions=args.max_sessions, loopback_only=loopback,
                         subject_name=Path(args.subject).stem)
        server = make_server(args.host, sock.getsockname()[1], app, threaded=True, fd=sock.fileno())
        host = f"[{args.host}]" if ":" in args.host else args.host
        url = f"http://{host}:{sock.getsockname()[1]}/"
        print(f"usdexpr edit: serving {args.subject} at {url} (saves into {Path(args.out).resolve()}); "
              "Ctrl+C stops", file=sys.stderr)
        if args.open:
            import webbrowser

            threading.Timer(0.5, webbrowser.open, args=(url,)).start()
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            print("usdexpr edit: stopped", file=sys.stderr)
        finally:
            server.server_close()
    finally:
        sock.close()
    return 0

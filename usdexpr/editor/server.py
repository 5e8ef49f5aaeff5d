"""The editor's HTTP server (Flask): one page, its assets, one subject, a JSON API.

Every API call is a ``POST`` with a JSON body carrying the tab's session id
``sid`` (``POST /api/session`` makes one). Answers are JSON; images travel
as base64 JPEG data URLs (:data:`JPEG_QUALITY`), except ``/api/image.png``,
the exact 8-bit PNG of the current expression.

Safety: the only files read are the page's three assets, the subject (loaded
before the app is made) and points files the client uploads or names inside
the ``out`` folder; the only files written are inside ``out``, under names
matching :data:`NAME_RE` (plus a hidden temporary copy of an upload while it
is parsed). Requests must be JSON (so a foreign web page cannot post them
without a CORS preflight, which is refused), carry a valid session id, and,
when serving loopback, a loopback ``Host`` (DNS rebinding). Bad requests get a
4xx JSON error and change nothing.
"""

import base64
import io
import json
import os
import re
import tempfile
import time
from pathlib import Path

import numpy as np
from flask import Flask, Response, abort, jsonify, request

from ..errors import InputError, UsdExprError
from ..io.points import point_bounds
from .session import TRANSITION_FRAMES, SessionStore, to_uint8

STATIC_DIR = Path(__file__).parent / "static"

#: The only static files served.
ASSETS = {"index.html": "text/html", "editor.js": "text/javascript", "editor.css": "text/css"}

#: JPEG quality of the images streamed while editing: 85 keeps skin texture
#: and wrinkles visible while encoding 600x800 in a few milliseconds.
JPEG_QUALITY = 85

#: Largest request body accepted (a points file upload is a few kB; 1 MiB is generous).
MAX_CONTENT_LENGTH = 1 << 20

#: Names of saved expressions and shot stages: no separators, no leading dot.
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}$")

#: Extensions accepted for uploaded points files.
UPLOAD_EXTENSIONS = (".json", ".pts", ".csv", ".npy")

#: Largest time code a key may be set at (texture names are face.####.png).
MAX_TIME_CODE = 9999

LOOPBACK_HOSTS = {"127.0.0.1", "localhost", "[::1]", "::1"}


class RequestError(Exception):
    """A client error: answered with ``status`` and a JSON message."""

    def __init__(self, message, status=400):
        super().__init__(message)
        self.status = status


def encode_jpeg(image, quality=JPEG_QUALITY):
    """JPEG bytes of an (H, W, 3) image: uint8, or [0, 1] float."""
    from PIL import Image

    data = image if image.dtype == np.uint8 else to_uint8(image)
    buf = io.BytesIO()
    Image.fromarray(data, "RGB").save(buf, "JPEG", quality=quality)
    return buf.getvalue()


def encode_png(image):
    """Exact 8-bit PNG bytes of an (H, W, 3) image: uint8, or [0, 1] float (rounded as ``write_image``)."""
    from PIL import Image

    data = image if image.dtype == np.uint8 else to_uint8(image)
    buf = io.BytesIO()
    Image.fromarray(data, "RGB").save(buf, "PNG", compress_level=1)
    return buf.getvalue()


def check_name(name, what="name"):
    """A safe file stem, or :class:`RequestError`."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise RequestError(f"{what} {name!r} is not allowed; valid: 1-64 letters, digits, '_' or '-', "
                           "starting with a letter or digit")
    return name


def inside(folder, name):
    """``folder / name`` resolved, refusing anything that leaves ``folder``."""
    folder = Path(folder).resolve()
    path = (folder / name).resolve()
    if path.parent != folder:
        raise RequestError(f"{name!r} is outside the output folder")
    return path


def create_app(engine, out_dir, max_sessions=8, loopback_only=True, subject_name="subject"):
    """The Flask app serving ``engine``'s subject.

    Parameters
    ----------
    engine : usdexpr.editor.engine.EditorEngine
    out_dir : str or Path
        Where save and key write (created on the first write).
    max_sessions : int
        Open tabs kept; the least recently used is dropped beyond this.
    loopback_only : bool
        Refuse requests whose ``Host`` is not a loopback name (DNS rebinding).
    """
    app = Flask(__name__, static_folder=None)
    app.config["MAX_CONTENT_LENGTH"] = MAX_CONTENT_LENGTH
    out_dir = Path(out_dir)
    store = SessionStore(engine, max_sessions=max_sessions)
    app.extensions["usdexpr_editor"] = {"engine": engine, "store": store, "out": out_dir}
    layout = engine.layout

    @app.before_request
    def _check_host():
        if loopback_only:
            host = request.host or ""
            host = host[:host.find("]") + 1] if host.startswith("[") else host.split(":")[0]
            if host not in LOOPBACK_HOSTS:
                abort(400, description=f"host {request.host!r} refused: the editor serves loopback only")

    @app.errorhandler(RequestError)
    def _request_error(exc):
        return jsonify(error=str(exc)), exc.status

    @app.errorhandler(UsdExprError)
    def _usdexpr_error(exc):
        return jsonify(error=str(exc)), 400

    @app.errorhandler(400)
    @app.errorhandler(404)
    @app.errorhandler(405)
    @app.errorhandler(413)
    @app.errorhandler(415)
    def _http_error(exc):
        return jsonify(error=exc.description or exc.name), exc.code

    @app.errorhandler(500)
    def _server_error(exc):
        original = getattr(exc, "original_exception", None) or exc
        return jsonify(error=f"internal error: {type(original).__name__}: {original}"), 500

    # -- page -----------------------------------------------------------
    def send_asset(name):
        resp = Response((STATIC_DIR / name).read_bytes(), mimetype=ASSETS[name])
        resp.headers["Cache-Control"] = "no-cache"
        resp.headers["X-Content-Type-Options"] = "nosniff"
        return resp

    @app.get("/")
    def index():
        return send_asset("index.html")

    @app.get("/favicon.ico")
    def favicon():
        return Response(status=204)

    @app.get("/static/<name>")
    def asset(name):
        if name not in ASSETS:
            abort(404, description=f"no asset {name!r}")
        return send_asset(name)

    # -- helpers --------------------------------------------------------
    def body():
        data = None
        if request.is_json:
            try:
                data = json.loads(request.get_data(cache=True))
            except (ValueError, RecursionError):  # bad JSON, bad UTF-8, absurd nesting
                data = None
        if not isinstance(data, dict):
            raise RequestError("the request body must be a JSON object (Content-Type: application/json)")
        return data

    def session(data):
        sid = data.get("sid")
        state = store.get(sid)
        if state is None:
            raise RequestError(f"unknown or expired session {sid!r}; open a new one with POST /api/session",
                               404)
        return state

    def number(data, key, lo=None, hi=None):
        v = data.get(key)
        try:
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and np.isfinite(float(v))
        except OverflowError:  # an integer beyond float range
            ok = False
        if not ok:
            raise RequestError(f"{key!r} must be a finite number, got {str(v)[:40]!r}")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise RequestError(f"{key!r} = {v!r} is out of range; valid: {lo}..{hi}")
        return v

    def integer(data, key, lo, hi):
        v = data.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise RequestError(f"{key!r} must be an integer in {lo}..{hi}, got {v!r}")
        return v

    def frame_json(state, points, **extra):
        jpeg, weights, seconds = state.preview(points, encode_jpeg)
        out = {"points": np.asarray(points).tolist(), "weights": {k: v.tolist() for k, v in weights.items()},
               "image": "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii"),
               "synthesis_ms": round(1e3 * seconds, 2)}
        out.update(extra)
        return out

    def state_json(state, **extra):
        return frame_json(state, state.points, pinned=sorted(state.pinned), mirror=state.mirror, hold=state.hold,
                          can_undo=state.pos > 0, can_redo=state.pos < len(state.history) - 1, **extra)

    def point_arg(data):
        index = integer(data, "index", 0, layout.n - 1)
        (x0, y0), (x1, y1) = point_bounds(engine.size)
        x = number(data, "x", x0, x1)
        y = number(data, "y", y0, y1)
        return index, (x, y)

    # -- API ------------------------------------------------------------
    @app.get("/api/subject")
    def subject_info():
        w, h = engine.size
        return jsonify(name=subject_name, layout=layout.name, width=w, height=h,
                       point_names=list(layout.point_names), mirror=np.asarray(layout.mirror).tolist(),
                       regions=[{"name": r.name, "points": np.asarray(r.points).tolist()} for r in layout.regions],
                       example_names=list(engine.example_names), neutral=engine.neutral_points.tolist(),
                       transition_frames=TRANSITION_FRAMES, jpeg_quality=JPEG_QUALITY)

    @app.post("/api/session")
    def new_session():
        sid, state = store.create()
        with state.lock:
            return jsonify(sid=sid, **state_json(state))

    @app.post("/api/state")
    def get_state():
        state = session(body())
        with state.lock:
            return jsonify(state_json(state))

    @app.post("/api/drag")
    def drag():
        data = body()
        state = session(data)
        index, xy = point_arg(data)
        t0 = time.perf_counter()
        with state.lock:
            pts = state.drag(index, xy)
            out = frame_json(state, pts)
        out["server_ms"] = round(1e3 * (time.perf_counter() - t0), 2)
        return jsonify(out)

    @app.post("/api/release")
    def release():
        data = body()
        state = session(data)
        index, xy = point_arg(data)
        with state.lock:
            state.release(index, xy)
            return jsonify(state_json(state, frames=state.transition_frames()))

    @app.post("/api/transition")
    def transition():
        data = body()
        state = session(data)
        k = integer(data, "k", 1, TRANSITION_FRAMES)
        with state.lock:
            return jsonify(frame_json(state, state.transition_points(k)))

    def step(fn):
        data = body()
        state = session(data)
        with state.lock:
            changed = bool(fn(state))
            return jsonify(state_json(state, changed=changed, frames=state.transition_frames() if changed else 0))

    app.add_url_rule("/api/undo", "undo", lambda: step(lambda s: s.undo()), methods=["POST"])
    app.add_url_rule("/api/redo", "redo", lambda: step(lambda s: s.redo()), methods=["POST"])
    app.add_url_rule("/api/reset", "reset", lambda: step(lambda s: s.reset() is not None), methods=["POST"])

    @app.post("/api/pin")
    def pin():
        data = body()
        state = session(data)
        index = integer(data, "index", 0, layout.n - 1)
        on = data.get("pinned")
        if not isinstance(on, bool):
            raise RequestError(f"'pinned' must be true or false, got {on!r}")
        with state.lock:
            state.set_pin(index, on)
            return jsonify(pinned=sorted(state.pinned))

    def toggle(attr):
        data = body()
        state = session(data)
        on = data.get("on")
        if not isinstance(on, bool):
            raise RequestError(f"'on' must be true or false, got {on!r}")
        with state.lock:
            setattr(state, attr, on)
            return jsonify({attr: on})

    app.add_url_rule("/api/mirror", "mirror", lambda: toggle("mirror"), methods=["POST"])
    app.add_url_rule("/api/hold", "hold", lambda: toggle("hold"), methods=["POST"])

    def load_points_file(path, label):
        from ..io.points import read_points

        pts, layout_name = read_points(path)
        if layout_name is not None and layout_name != layout.name:
            raise RequestError(f"{label}: points of layout {layout_name!r}; this subject uses {layout.name!r}")
        if pts.shape[1] == 3:
            pts = pts[:, :2]
        try:
            return engine.check_points(pts, what=label)
        except InputError as exc:
            raise RequestError(str(exc)) from None

    @app.post("/api/load")
    def load():
        data = body()
        state = session(data)
        filename = data.get("filename")
        if not isinstance(filename, str) or Path(filename).suffix.lower() not in UPLOAD_EXTENSIONS:
            raise RequestError(f"'filename' {filename!r} must end in one of {', '.join(UPLOAD_EXTENSIONS)}")
        try:
            raw = base64.b64decode(data.get("data", ""), validate=True)
        except (ValueError, TypeError):
            raise RequestError("'data' must be the file's bytes in base64") from None
        label = Path(filename).name
        # parsed by usdexpr.io.points from a private temporary file inside the output folder
        # (nothing outside --out is touched), removed right after
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".upload-", suffix=Path(filename).suffix.lower(), dir=out_dir)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(raw)
            pts = load_points_file(Path(tmp), label)
        except UsdExprError as exc:
            raise RequestError(str(exc).replace(str(tmp), label)) from None
        finally:
            os.unlink(tmp)
        with state.lock:
            state.commit(pts)
            return jsonify(state_json(state, frames=state.transition_frames()))

    @app.get("/api/saved")
    def saved():
        names = sorted(p.stem for p in out_dir.glob("*.json") if NAME_RE.match(p.stem)) if out_dir.is_dir() else []
        return jsonify(names=names)

    @app.post("/api/open")
    def open_saved():
        data = body()
        state = session(data)
        name = check_name(data.get("name"))
        path = inside(out_dir, name + ".json")
        if not path.is_file():
            raise RequestError(f"no saved expression {name!r} in the output folder", 404)
        pts = load_points_file(path, name + ".json")
        with state.lock:
            state.commit(pts)
            return jsonify(state_json(state, frames=state.transition_frames()))

    @app.post("/api/save")
    def save():
        from ..io.images import write_image
        from ..io.points import write_points

        data = body()
        state = session(data)
        name = check_name(data.get("name"))
        pts_path = inside(out_dir, name + ".json")
        img_path = inside(out_dir, name + ".png")
        with state.lock:
            frame = state.render(state.points)
            out_dir.mkdir(parents=True, exist_ok=True)
            write_points(pts_path, frame.points, layout=layout.name)
            write_image(img_path, frame.image)
        return jsonify(points_file=pts_path.name, image_file=img_path.name)

    @app.post("/api/key")
    def key():
        from .keys import key_expression

        data = body()
        state = session(data)
        shot = check_name(data.get("shot", "shot"), "shot")
        time_code = integer(data, "time", 0, MAX_TIME_CODE)
        with state.lock:
            frame = state.render(state.points)
            out_dir.mkdir(parents=True, exist_ok=True)
            stage_path = key_expression(inside(out_dir, shot + ".usda"), time_code, frame, engine)
        return jsonify(stage=stage_path.name, time=time_code)

    @app.get("/api/image.png")
    def image_png():
        state = store.get(request.args.get("sid"))
        if state is None:
            raise RequestError("unknown or expired session", 404)
        with state.lock:
            u8, _ = state.render_u8(state.points)
        return Response(encode_png(u8), mimetype="image/png")

    return app


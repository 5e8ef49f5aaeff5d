"""The expression editor's server: safety, bad requests, state, keys.

Runs Flask's test client against the real engine (motion propagation +
synthesis) over the small sample subject.
"""

import base64
import io
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from usdexpr.editor.engine import SubjectEngine, quantize_points
from usdexpr.editor.server import MAX_CONTENT_LENGTH, create_app
from usdexpr.editor.session import TRANSITION_FRAMES, EditorState

MOUTH_CORNER = 48  # ict134 / iBUG: right outer mouth corner (image left)
MOUTH = list(range(48, 68))
EYES = list(range(36, 48))


@pytest.fixture(scope="module")
def engine(small_subject):
    from usdexpr.io.subject import read_subject

    return SubjectEngine(read_subject(small_subject))


@pytest.fixture
def client(engine, tmp_path, small_subject):
    app = create_app(engine, tmp_path / "out", max_sessions=4)
    app.config["TEST_SUBJECT_PATH"] = small_subject
    return app.test_client()


def engine_subject_path(client):
    return client.application.config["TEST_SUBJECT_PATH"]


def new_session(client):
    r = client.post("/api/session", json={})
    assert r.status_code == 200, r.json
    return r.json["sid"]


def png(client, sid):
    r = client.get(f"/api/image.png?sid={sid}")
    assert r.status_code == 200
    return r.data


def decode(png_bytes):
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png_bytes)).convert("RGB"), dtype=np.int16)


def post(client, path, sid, **payload):
    r = client.post(f"/api/{path}", json={"sid": sid, **payload})
    assert r.status_code == 200, (path, r.status_code, r.json)
    return r.json


def corner_target(engine, dx=-4.0, dy=3.0):
    p = engine.neutral_points[MOUTH_CORNER]
    return {"index": MOUTH_CORNER, "x": float(p[0] + dx), "y": float(p[1] + dy)}


# -- serving and safety ---------------------------------------------------------

def test_serves_page_assets_and_nothing_else(client):
    assert client.get("/").status_code == 200
    assert b"editor.js" in client.get("/").data
    for name in ("editor.js", "editor.css", "index.html"):
        assert client.get(f"/static/{name}").status_code == 200
    for path in ("/static/../server.py", "/static/..%2fserver.py", "/static/%2e%2e/engine.py",
                 "/static/server.py", "/../../etc/passwd", "/etc/passwd", "/static/", "/api/nope",
                 "/subject.usda"):
        r = client.get(path)
        assert r.status_code in (404, 405), (path, r.status_code)
        assert b"import" not in r.data and b"root:" not in r.data


def test_refuses_foreign_host_header(client):
    r = client.get("/", headers={"Host": "evil.example:8765"})
    assert r.status_code == 400
    assert client.get("/", headers={"Host": "127.0.0.1:8765"}).status_code == 200


def test_malformed_and_oversized_requests_get_4xx_and_server_keeps_running(client, engine):
    sid = new_session(client)
    bad = [
        ("drag", dict(data="not json", content_type="application/json"), 400),
        ("drag", dict(data=json.dumps({"sid": sid, "index": 48, "x": 1, "y": 1}), content_type="text/plain"), 400),
        ("drag", dict(json=[1, 2, 3]), 400),
        ("drag", dict(json={"index": 48, "x": 1, "y": 1}), 404),
        ("drag", dict(json={"sid": "forged", "index": 48, "x": 1, "y": 1}), 404),
        ("drag", dict(json={"sid": sid, "index": "48", "x": 1, "y": 1}), 400),
        ("drag", dict(json={"sid": sid, "index": True, "x": 1, "y": 1}), 400),
        ("drag", dict(json={"sid": sid, "index": -1, "x": 1, "y": 1}), 400),
        ("drag", dict(json={"sid": sid, "index": engine.layout.n, "x": 1, "y": 1}), 400),
        ("drag", dict(json={"sid": sid, "index": 48, "x": [1], "y": 1}), 400),
        ("drag", dict(data='{"sid": "%s", "index": 48, "x": NaN, "y": 1}' % sid,
                      content_type="application/json"), 400),
        ("drag", dict(json={"sid": sid, "index": 48, "x": 1e300, "y": 1}), 400),
        ("drag", dict(data='{"sid": "%s", "index": 48, "x": 1%s, "y": 1}' % (sid, "0" * 400),
                      content_type="application/json"), 400),
        ("drag", dict(data='{"sid": "%s", "index": 48, "x": 1e400, "y": 1}' % sid,
                      content_type="application/json"), 400),
        ("drag", dict(json={"sid": sid, "index": 10 ** 30, "x": 1, "y": 1}), 400),
        ("load", dict(json={"sid": sid, "filename": "a.json", "data": 12}), 400),
        ("load", dict(json={"sid": sid, "filename": ["a.json"], "data": ""}), 400),
        ("state", dict(json={"sid": ["x"]}), 404),
        ("drag", dict(data="[" * (MAX_CONTENT_LENGTH + 10), content_type="application/json"), 413),
        ("transition", dict(json={"sid": sid, "k": 1}), 400),  # nothing released yet
        ("transition", dict(json={"sid": sid, "k": 99}), 400),
        ("pin", dict(json={"sid": sid, "index": 3, "pinned": "yes"}), 400),
        ("mirror", dict(json={"sid": sid, "on": 1}), 400),
        ("hold", dict(json={"sid": sid}), 400),
        ("key", dict(json={"sid": sid, "time": -1}), 400),
        ("key", dict(json={"sid": sid, "time": 1.5}), 400),
        ("open", dict(json={"sid": sid, "name": "missing"}), 404),
    ]
    for path, kwargs, status in bad:
        r = client.post(f"/api/{path}", **kwargs)
        assert r.status_code == status, (path, kwargs, r.status_code, r.json)
        assert "error" in r.json
    assert client.get("/api/drag").status_code == 405
    # deep JSON nesting within the size limit is a 4xx too, not a crash
    deep = '{"sid": "%s", "index": 48, "x": 1, "y": %s1%s}' % (sid, "[" * 50000, "]" * 50000)
    assert client.post("/api/drag", data=deep, content_type="application/json").status_code == 400
    # still serving, state untouched
    st = post(client, "state", sid)
    assert np.array_equal(st["points"], engine.neutral_points)
    assert post(client, "drag", sid, **corner_target(engine))["points"][MOUTH_CORNER][0] != st["points"][48][0]


@pytest.mark.parametrize("name", ["../evil", "a/b", "..", ".hidden", "", "x" * 65, "C:\\x", "a\x00b",
                                  "/tmp/abs", "ok.json", None, 7])
def test_save_and_key_names_cannot_leave_the_out_folder(client, tmp_path, name):
    sid = new_session(client)
    for path, field in (("save", "name"), ("key", "shot"), ("open", "name")):
        r = client.post(f"/api/{path}", json={"sid": sid, field: name, "time": 1})
        assert r.status_code == 400, (path, name, r.json)
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert written == []


def test_upload_checks_points_and_writes_nothing(client, engine, tmp_path):
    sid = new_session(client)

    def upload(filename, payload):
        data = base64.b64encode(payload if isinstance(payload, bytes) else payload.encode()).decode()
        return client.post("/api/load", json={"sid": sid, "filename": filename, "data": data})

    n = engine.layout.n
    good = (engine.neutral_points + np.array([0.0, 1.5])).tolist()
    assert upload("few.json", json.dumps({"points": good[:10]})).status_code == 400
    assert upload("other.json", json.dumps({"layout": "ibug68", "points": good})).status_code == 400
    assert upload("nan.json", json.dumps({"points": [None] + good[1:]})).status_code == 400
    assert upload("junk.json", "{{{").status_code == 400
    assert upload("far.json", json.dumps({"points": [[1e6, 1e6]] * n})).status_code == 400
    assert upload("x.exe", json.dumps({"points": good})).status_code == 400
    assert client.post("/api/load", json={"sid": sid, "filename": "a.json", "data": "!!"}).status_code == 400
    assert post(client, "state", sid)["can_undo"] is False
    r = upload("../../good.json", json.dumps({"layout": engine.layout.name, "points": good}))
    assert r.status_code == 200, r.json
    assert np.array_equal(r.json["points"], quantize_points(good))
    assert [p for p in (tmp_path / "out").rglob("*")] == []  # the temporary upload files are gone


# -- state ---------------------------------------------------------------------------

def test_undo_restores_the_previous_image_exactly(client, engine):
    sid = new_session(client)
    before = png(client, sid)
    post(client, "drag", sid, **corner_target(engine))
    st = post(client, "release", sid, **corner_target(engine))
    assert st["can_undo"] and not st["can_redo"]
    after = png(client, sid)
    assert after != before
    st = post(client, "undo", sid)
    assert st["changed"] is True and st["frames"] == TRANSITION_FRAMES
    assert png(client, sid) == before
    assert np.array_equal(st["points"], engine.neutral_points)
    assert post(client, "undo", sid)["changed"] is False
    post(client, "redo", sid)
    assert png(client, sid) == after
    # reset to neutral is undoable and shows the neutral-geometry image
    post(client, "reset", sid)
    assert png(client, sid) == before
    post(client, "undo", sid)
    assert png(client, sid) == after


def test_drag_infers_points_and_changes_image_around_the_mouth(client, engine):
    sid = new_session(client)
    img0 = decode(png(client, sid))
    target = corner_target(engine, dx=-5.0, dy=4.0)
    r = post(client, "drag", sid, **target)
    pts = np.array(r["points"])
    d = pts - engine.neutral_points
    assert np.allclose(pts[MOUTH_CORNER], [target["x"], target["y"]])
    moved_mouth = np.linalg.norm(d[MOUTH], axis=1)
    moved_eyes = np.linalg.norm(d[EYES], axis=1)
    assert (moved_mouth[1:] > 0.5).sum() >= 10, "other mouth points should follow the corner"
    for i in (49, 59, 60):  # the corner's neighbours move the same way
        assert d[i] @ d[MOUTH_CORNER] > 0
    assert moved_eyes.max() < 0.25 * moved_mouth.max()
    assert set(r["weights"]) == set(engine.region_names) or r["weights"]
    for w in r["weights"].values():
        assert np.all(np.array(w) >= -1e-9) and abs(sum(w) - 1.0) < 1e-6
    # the drag is a preview: the committed state is unchanged until release
    assert png(client, sid) == png(client, new_session(client))
    st = post(client, "release", sid, **target)
    near_mean, far_mean, far_changed = mouth_change(engine, img0, decode(png(client, sid)))
    assert near_mean > 2.5 * far_mean, (near_mean, far_mean)
    assert far_changed < 0.15
    assert st["frames"] == 0  # the preview already showed this geometry


def mouth_change(engine, img0, img1):
    """Mean absolute change (8-bit) in a box around the mouth and elsewhere; fraction changed elsewhere."""
    d = np.abs(img1.astype(np.float64) - img0).mean(axis=2)
    mouth = engine.neutral_points[MOUTH]
    x0, y0 = mouth.min(axis=0) - 12 * engine.size[0] / 150
    x1, y1 = mouth.max(axis=0) + 12 * engine.size[0] / 150
    near = np.zeros(d.shape, dtype=bool)
    near[int(y0):int(y1) + 1, int(x0):int(x1) + 1] = True
    return d[near].mean(), d[~near].mean(), (d[~near] > 8).mean()


def test_hold_other_regions_keeps_them_exactly_and_localises_the_change(client, engine):
    from usdexpr.editor.session import held_points

    held = held_points(engine.layout, MOUTH_CORNER)
    mouth_set = next(f for f in engine.layout.feature_sets if f.level == 1 and MOUTH_CORNER in f.points)
    assert held and not set(held) & set(np.asarray(mouth_set.points).tolist())
    assert set(EYES) <= set(held)
    sid = new_session(client)
    img0 = decode(png(client, sid))
    post(client, "hold", sid, on=True)
    st = post(client, "release", sid, **corner_target(engine, dx=-5.0, dy=4.0))
    assert st["hold"] is True
    pts = np.array(st["points"])
    assert np.array_equal(pts[held], engine.neutral_points[held])
    assert np.linalg.norm(pts[MOUTH[1:]] - engine.neutral_points[MOUTH[1:]], axis=1).max() > 1.0
    near_mean, far_mean, _ = mouth_change(engine, img0, decode(png(client, sid)))
    assert near_mean > 4 * far_mean


def test_pinned_points_are_kept_and_mirror_moves_the_partner(client, engine):
    sid = new_session(client)
    pinned = 51  # upper lip centre
    post(client, "pin", sid, index=pinned, pinned=True)
    r = post(client, "drag", sid, **corner_target(engine, dx=-4.0, dy=5.0))
    assert np.array_equal(r["points"][pinned], engine.neutral_points[pinned])
    post(client, "pin", sid, index=pinned, pinned=False)
    r = post(client, "drag", sid, **corner_target(engine, dx=-4.0, dy=5.0))
    assert not np.array_equal(r["points"][pinned], engine.neutral_points[pinned])

    post(client, "mirror", sid, on=True)
    partner = int(engine.layout.mirror[MOUTH_CORNER])
    assert partner != MOUTH_CORNER
    r = post(client, "drag", sid, **corner_target(engine, dx=-4.0, dy=5.0))
    d = np.array(r["points"][partner]) - engine.neutral_points[partner]
    assert np.allclose(d, [4.0, 5.0], atol=1e-6)


def test_transition_interpolates_between_the_shown_and_the_new_geometry(client, engine):
    sid = new_session(client)
    target = corner_target(engine)
    st = post(client, "release", sid, **target)  # no preview: from neutral
    assert st["frames"] == TRANSITION_FRAMES
    frames = [post(client, "transition", sid, k=k) for k in range(1, TRANSITION_FRAMES + 1)]
    assert np.array_equal(frames[-1]["points"], st["points"])
    corner = [f["points"][MOUTH_CORNER][0] for f in frames]
    assert np.all(np.diff([engine.neutral_points[MOUTH_CORNER][0]] + corner) < 0)  # moves steadily left
    assert len({f["image"] for f in frames}) == TRANSITION_FRAMES


def test_save_then_reopen_is_identical(client, engine, tmp_path):
    from usdexpr.io.images import read_image
    from usdexpr.io.points import read_points

    sid = new_session(client)
    post(client, "release", sid, **corner_target(engine, dx=-3.3333333, dy=2.7182818))
    saved_png = png(client, sid)
    saved_pts = post(client, "state", sid)["points"]
    r = post(client, "save", sid, name="smile_1")
    assert r == {"points_file": "smile_1.json", "image_file": "smile_1.png"}
    out = tmp_path / "out"
    pts, layout = read_points(out / "smile_1.json")
    assert layout == engine.layout.name and np.array_equal(pts, saved_pts)
    assert np.array_equal(np.rint(read_image(out / "smile_1.png") * 255), decode(saved_png))
    assert client.get("/api/saved").json["names"] == ["smile_1"]
    # the editor's image is exactly what `usdexpr synth` makes of the saved points
    from usdexpr.cli.main import main

    assert main(["synth", str(engine_subject_path(client)), str(out / "smile_1.json"),
                 "--out", str(tmp_path / "synth.png")]) == 0
    assert np.array_equal(np.rint(read_image(tmp_path / "synth.png") * 255), decode(saved_png))

    other = new_session(client)
    st = post(client, "open", other, name="smile_1")
    assert np.array_equal(st["points"], saved_pts)
    assert png(client, other) == saved_png
    # a fresh server reading the same folder, through the upload path too
    client2 = create_app(engine, out).test_client()
    sid2 = new_session(client2)
    data = base64.b64encode((out / "smile_1.json").read_bytes()).decode()
    post(client2, "load", sid2, filename="smile_1.json", data=data)
    assert png(client2, sid2) == saved_png


def test_two_sessions_are_independent(client, engine):
    a, b = new_session(client), new_session(client)
    neutral_png = png(client, b)
    post(client, "release", a, **corner_target(engine))
    a_png = png(client, a)
    assert png(client, b) == neutral_png
    assert post(client, "undo", b)["changed"] is False
    assert png(client, a) == a_png
    post(client, "pin", b, index=30, pinned=True)
    assert post(client, "state", a)["pinned"] == []


def test_sessions_in_parallel_threads_do_not_mix(engine, tmp_path):
    app = create_app(engine, tmp_path / "out", max_sessions=4)
    client = app.test_client()
    sids = [new_session(client), new_session(client)]
    shifts = [(-4.0, 0.0), (4.0, 3.0)]
    errors = []

    def work(sid, shift):
        try:
            c = app.test_client()
            for k in range(1, 4):
                t = corner_target(engine, dx=shift[0] * k / 3, dy=shift[1] * k / 3)
                c.post("/api/drag", json={"sid": sid, **t})
            c.post("/api/release", json={"sid": sid, **corner_target(engine, *shift)})
        except Exception as exc:  # collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(s, sh)) for s, sh in zip(sids, shifts)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert not errors
    for sid, shift in zip(sids, shifts):
        st = post(client, "state", sid)
        expect = engine.neutral_points[MOUTH_CORNER] + shift
        assert np.allclose(st["points"][MOUTH_CORNER], expect)
        assert len(app.extensions["usdexpr_editor"]["store"].get(sid).history) == 2


def test_session_count_is_bounded(engine, tmp_path):
    client = create_app(engine, tmp_path, max_sessions=2).test_client()
    first = new_session(client)
    new_session(client)
    new_session(client)
    assert client.post("/api/state", json={"sid": first}).status_code == 404
    assert len(client.application.extensions["usdexpr_editor"]["store"]) == 2


def test_history_state_machine(engine):
    st = EditorState(engine)
    assert not st.undo() and not st.redo()
    p1 = st.release(MOUTH_CORNER, engine.neutral_points[MOUTH_CORNER] + [-2.0, 1.0])
    p2 = st.release(MOUTH_CORNER, engine.neutral_points[MOUTH_CORNER] + [-4.0, 2.0])
    assert st.undo() and np.array_equal(st.points, p1)
    p3 = st.release(30, engine.neutral_points[30] + [0.0, 1.0])  # drops the redo branch
    assert not st.redo() and np.array_equal(st.points, p3)
    assert st.undo() and st.undo() and np.array_equal(st.points, engine.neutral_points)
    assert not np.array_equal(p2, p3)


# -- keys into a shot stage --------------------------------------------------------

def test_key_writes_time_samples_of_points_weights_and_texture(client, engine, tmp_path):
    from pxr import Usd, UsdShade

    from usdexpr.io.images import read_image

    sid = new_session(client)
    post(client, "key", sid, time=1)
    post(client, "release", sid, **corner_target(engine))
    keyed = post(client, "state", sid)["points"]
    post(client, "key", sid, time=5)
    post(client, "key", sid, time=5)  # re-keying replaces
    stage_path = tmp_path / "out" / "shot.usda"
    stage = Usd.Stage.Open(str(stage_path))
    assert stage.GetDefaultPrim().GetPath() == "/Shot"
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, 5)
    attr = stage.GetPrimAtPath("/Shot/Expression").GetAttribute("expr:points")
    assert attr.GetTimeSamples() == [1.0, 5.0]
    assert np.allclose(np.array(attr.Get(1)), engine.neutral_points, atol=1e-3)
    assert np.allclose(np.array(attr.Get(5)), keyed, atol=1e-3)
    names = stage.GetPrimAtPath("/Shot/Expression").GetAttribute("expr:exampleNames").Get()
    assert list(names) == list(engine.example_names)
    wattrs = [a for a in stage.GetPrimAtPath("/Shot/Expression").GetAttributes()
              if a.GetName().startswith("expr:weights:")]
    assert wattrs and all(a.GetTimeSamples() == [1.0, 5.0] for a in wattrs)
    tex = UsdShade.Shader(stage.GetPrimAtPath("/Shot/Looks/Face/Texture")).GetInput("file").GetAttr()
    assert tex.GetTimeSamples() == [1.0, 5.0]
    rel = tex.Get(5).path
    assert rel == "textures/face.0005.png"
    img = read_image(stage_path.parent / rel)
    assert np.array_equal(np.rint(img * 255), decode(png(client, sid)))
    assert stage.GetTimeCodesPerSecond() == 24


# -- the CLI -------------------------------------------------------------------------

def test_cli_serves_the_subject_and_warns_off_loopback(small_subject, tmp_path):
    from usdexpr.cli.edit import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2")

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "usdexpr", "edit", str(small_subject), "--port", "0",
                             "--out", str(tmp_path / "edits")], stderr=subprocess.PIPE, text=True, env=env)
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            if " at http://" in line:
                url = line.split(" at ", 1)[1].split(" ", 1)[0]
        assert url, "the editor did not report its URL"
        import urllib.error
        import urllib.request

        with urllib.request.urlopen(url + "api/subject", timeout=10) as resp:
            info = json.load(resp)
        assert info["layout"] == "ict134"
        assert len(info["point_names"]) == len(info["neutral"]) == 134

        def status(path, data):
            req = urllib.request.Request(url + path, data=data, method="POST",
                                         headers={"Content-Type": "application/json"})
            try:
                with urllib.request.urlopen(req, timeout=10) as resp:
                    return resp.status
            except urllib.error.HTTPError as exc:
                return exc.code

        # over real HTTP: oversized and malformed bodies are refused, the server keeps serving
        assert status("api/drag", b"x" * (3 * MAX_CONTENT_LENGTH)) == 413
        assert status("api/drag", b"{bad json") == 400
        assert status("api/session", b"{}") == 200
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        proc.stderr.close()


def test_cli_warns_when_not_on_loopback_and_reports_bind_errors(small_subject, tmp_path, capsys):
    from usdexpr.cli.main import main

    # 192.0.2.1 is TEST-NET-1: never a local address, so binding fails after the warning
    rc = main(["edit", str(small_subject), "--host", "192.0.2.1", "--port", "0", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 1
    assert "warning: listening on 192.0.2.1, not loopback" in err
    assert "cannot listen on 192.0.2.1:0" in err
    with pytest.raises(SystemExit) as exc:
        main(["edit", str(small_subject), "--port", "70000"])
    assert exc.value.code == 2


def test_affine_propagation_equals_motion_propagation(engine):
    from usdexpr.core.propagation import MotionPropagation
    from usdexpr.editor.propagation_map import AffinePropagation
    from usdexpr.editor.session import held_points

    subject = engine.subject
    mp = MotionPropagation(subject.layout, subject.bases)
    rng = np.random.default_rng(7)
    iterations = set()
    # the editor's own limits, and a limit of 3 iterations that stops before the tolerance does
    for max_iter in (engine.settings.iterations, 3):
        ap = AffinePropagation(mp, max_iter, engine.settings.tolerance, cache_size=2)
        for T in ([48], [48, 54], [8, 30, 51, 62], sorted([48] + held_points(subject.layout, 48))):
            T = np.array(T)
            for _ in range(3):
                dv = rng.normal(0.0, 3.0, (len(T), 2))
                ref = mp.run(T, dv, max_iter=max_iter, tol=engine.settings.tolerance)
                iterations.add(ref.converged)
                got = ap.run(T, dv)
                assert np.abs(got - ref.disp).max() < 1e-9
                assert np.array_equal(got[T], dv)
    assert iterations == {True, False}, "both stop rules (tol, max_iter) should be exercised"
    assert len(ap._cache) == 2


def test_keys_play_back_with_usdexpr_render(client, engine, tmp_path):
    from usdexpr.cli.main import main
    from usdexpr.io.images import read_image
    from usdexpr.io.shot import read_shot

    sid = new_session(client)
    post(client, "key", sid, time=1)
    post(client, "release", sid, **corner_target(engine, dx=-6.0, dy=5.0))
    post(client, "key", sid, time=3, shot="take_2")
    post(client, "key", sid, time=1, shot="take_2")
    shot = read_shot(tmp_path / "out" / "take_2.usda")
    assert shot["frames"].tolist() == [1, 3]
    assert shot["texture_paths"] == ["textures_take_2/face.0001.png", "textures_take_2/face.0003.png"]
    assert np.allclose(shot["points"][0], shot["points"][1], atol=1e-3)  # keyed twice at the same geometry
    assert rc_render(main, tmp_path / "out" / "shot.usda", tmp_path / "frames") == 0
    assert rc_render(main, tmp_path / "out" / "take_2.usda", tmp_path / "frames2") == 0
    f1 = read_image(tmp_path / "frames" / "shot.0001.png")
    g1 = read_image(tmp_path / "frames2" / "take_2.0001.png")
    g3 = read_image(tmp_path / "frames2" / "take_2.0003.png")
    assert np.array_equal(g1, g3)  # the same expression keyed twice renders the same
    assert np.abs(f1 - g1).mean() > 1e-3  # neutral vs edited


def rc_render(main, stage, out):
    return main(["render", str(stage), "--out", str(out)])


def test_a_geometry_the_engine_refuses_is_a_4xx_and_leaves_the_history_alone(engine, tmp_path):
    from usdexpr.errors import GeometryError

    class Refusing:
        """The real engine, refusing geometries with the mouth corner far left (as a fold would)."""

        def __getattr__(self, name):
            return getattr(engine, name)

        def render(self, points):
            if points[MOUTH_CORNER][0] < engine.neutral_points[MOUTH_CORNER][0] - 10:
                raise GeometryError("triangles fold over")
            return engine.render(points)

    client = create_app(Refusing(), tmp_path).test_client()
    sid = new_session(client)
    before = png(client, sid)
    r = client.post("/api/release", json={"sid": sid, **corner_target(engine, dx=-20.0)})
    assert r.status_code == 400 and "fold" in r.json["error"]
    st = post(client, "state", sid)
    assert st["can_undo"] is False and png(client, sid) == before
    assert post(client, "release", sid, **corner_target(engine, dx=-3.0))["can_undo"] is True


def test_random_requests_never_crash_the_server_or_write_outside_out(client, engine, tmp_path):
    import random

    rng = random.Random(1)
    sid = new_session(client)
    values = [None, True, False, 0, 1, -1, 47, MOUTH_CORNER, engine.layout.n - 1, engine.layout.n, 1.5, -1e9, 1e9,
              "", "x", "../a", "48", [], [1, 2], {}, {"a": 1}, float("nan"), 2 ** 70, "a" * 200]
    paths = ["drag", "release", "transition", "undo", "redo", "reset", "pin", "mirror", "hold", "load", "open",
             "save", "key", "state"]
    keys = ["index", "x", "y", "k", "pinned", "on", "filename", "data", "name", "shot", "time"]
    for _ in range(150):
        payload = {"sid": sid if rng.random() < 0.9 else rng.choice(values)}
        for k in rng.sample(keys, rng.randint(0, 5)):
            payload[k] = rng.choice(values)
        r = client.post("/api/" + rng.choice(paths), data=json.dumps(payload), content_type="application/json")
        assert r.status_code < 500, (payload, r.json)
    outside = [p for p in tmp_path.rglob("*") if p.is_file() and (tmp_path / "out") not in p.parents]
    assert outside == []
    assert post(client, "state", sid)["points"]  # still serving this session


def test_drag_reports_its_synthesis_time_and_a_repeat_is_cached(client, engine):
    sid = new_session(client)
    target = corner_target(engine, dx=-3.0, dy=2.0)
    first = post(client, "drag", sid, **target)
    again = post(client, "drag", sid, **target)
    assert first["synthesis_ms"] > 0 and first["server_ms"] >= first["synthesis_ms"]
    assert again["synthesis_ms"] == 0 and again["image"] == first["image"] and again["points"] == first["points"]
    # the image sent is the JPEG of the exact 8-bit frame the PNG holds
    from PIL import Image

    jpeg = decode(base64.b64decode(first["image"].split(",", 1)[1]))
    st = post(client, "release", sid, **target)
    assert st["frames"] == 0
    exact = decode(png(client, sid))
    assert jpeg.shape == exact.shape and np.abs(jpeg - exact).mean() < 4.0  # JPEG q85 of the same pixels
    assert Image.open(io.BytesIO(png(client, sid))).format == "PNG"


def test_to_uint8_rounds_as_write_image_at_every_boundary(tmp_path):
    """The editor's fast 8-bit conversion gives write_image's values: every k/255 and (k + 0.5)/255 and
    their float32 neighbours, values outside [0, 1], float64 and 2D images."""
    from usdexpr.editor.session import to_uint8
    from usdexpr.io.images import read_image, write_image

    k = np.arange(-2, 258, dtype=np.float64)
    edges = np.concatenate([k / 255, (k + 0.5) / 255]).astype(np.float32)
    vals = [edges]
    for step in (np.float32(2), np.float32(-2)):
        v = edges
        for _ in range(3):
            v = np.nextafter(v, step)
            vals.append(v)
    rng = np.random.default_rng(7)
    x = np.concatenate(vals + [np.array([-1e9, -0.0, 0.0, 1.0, 1e9], np.float32),
                               rng.uniform(-0.3, 1.3, 30000).astype(np.float32)])
    x = x[:len(x) // 3 * 3]
    img = x.reshape(-1, 1, 3)
    write_image(tmp_path / "ref.png", img)
    ref = np.rint(read_image(tmp_path / "ref.png") * 255.0).astype(np.uint8)
    assert np.array_equal(to_uint8(img), ref)
    assert np.array_equal(to_uint8(img.astype(np.float64)), ref)
    assert np.array_equal(to_uint8(np.ascontiguousarray(img[:, 0, 0][:, None])), ref[:, 0, :1])
    assert to_uint8(img).dtype == np.uint8 and to_uint8(img).shape == img.shape


def test_quantize_points_is_pythons_round_to_six_places():
    """The vectorised rounding equals ``round(v, 6)`` everywhere, ties and their neighbours included."""
    rng = np.random.default_rng(3)
    ties = (np.round(rng.uniform(-1000.0, 2000.0, (4000, 2)) * 1e6) + 0.5) / 1e6
    cases = [rng.uniform(-1200.0, 2400.0, (4000, 2)), ties, np.nextafter(ties, 1e9), np.nextafter(ties, -1e9),
             np.round(rng.uniform(0.0, 800.0, (4000, 2)), 6), np.arange(-512, 512).reshape(-1, 2) / 128.0,
             np.array([[np.nan, np.inf], [-np.inf, 1e300], [5e-7, -5e-7], [0.0078125, -0.0]])]
    for pts in cases:
        want = np.array([[round(float(v), 6) for v in row] for row in pts]).reshape(pts.shape)
        got = quantize_points(pts)
        assert got.dtype == np.float64 and got.shape == pts.shape
        assert np.array_equal(got, want, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(want))

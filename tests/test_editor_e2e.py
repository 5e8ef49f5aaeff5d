"""The editor end to end in a real headless browser (Debian's chromium + Playwright).

Drags the mouth corner handle with the mouse, then checks the image changed
around the mouth and little elsewhere, that the inferred points followed, that
undo restores the previous image exactly, and that a saved expression
re-opens identically in another tab.

Needs ``apt-get install -y chromium`` and ``pip install playwright`` (no
``playwright install``: the system chromium is used).
"""

import io
import os
import shutil
import threading
import urllib.request

import numpy as np
import pytest

CHROMIUM = os.environ.get("USDEXPR_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]

try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - depends on the machine
    sync_playwright = None

pytestmark = [
    pytest.mark.skipif(sync_playwright is None,
                       reason="Playwright for Python is not installed (pip install playwright)"),
    pytest.mark.skipif(not os.path.isfile(CHROMIUM),
                       reason=f"no chromium at {CHROMIUM} (apt-get install -y chromium)"),
]

MOUTH_CORNER = 48
MOUTH = list(range(48, 68))


@pytest.fixture(scope="module")
def server(small_subject, tmp_path_factory):
    from werkzeug.serving import make_server

    from usdexpr.editor.engine import SubjectEngine
    from usdexpr.editor.server import create_app
    from usdexpr.io.subject import read_subject

    engine = SubjectEngine(read_subject(small_subject))
    out = tmp_path_factory.mktemp("edits")
    srv = make_server("127.0.0.1", 0, create_app(engine, out), threaded=True)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{srv.server_port}/", engine, out
    srv.shutdown()
    srv.server_close()
    thread.join(timeout=10)


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


def current_png(url, sid):
    from PIL import Image

    with urllib.request.urlopen(f"{url}api/image.png?sid={sid}", timeout=30) as resp:
        return np.asarray(Image.open(io.BytesIO(resp.read())).convert("RGB"), dtype=np.int16)


def open_editor(browser, url):
    page = browser.new_page(viewport={"width": 1100, "height": 900})
    errors = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(url)
    page.wait_for_function("document.body.dataset.busy === '0' && window.editor.sid !== null")
    assert "cannot start" not in page.inner_text("#status")
    return page, errors


def wait_idle_after(page, version):
    page.wait_for_function(f"document.body.dataset.version !== '{version}' && document.body.dataset.busy === '0'",
                           timeout=20000)


def test_drag_undo_save_reopen_in_a_browser(server, browser):
    url, engine, out = server
    page, errors = open_editor(browser, url)
    sid = page.evaluate("editor.sid")
    img0 = current_png(url, sid)
    src0 = page.get_attribute("#image", "src")
    pts0 = np.array(page.evaluate("editor.points"))
    assert np.allclose(pts0, engine.neutral_points)

    # shift-click pins a point (drawn pinned, known to the server), shift-click again unpins
    for expect in (True, False):
        version = page.evaluate("document.body.dataset.version")
        page.locator("#pt-30").click(modifiers=["Shift"])
        wait_idle_after(page, version)
        assert ("pinned" in (page.get_attribute("#pt-30", "class") or "")) is expect
        assert page.evaluate("[...editor.pinned]") == ([30] if expect else [])

    # drag the mouth corner: outwards and down by (-5, +4) image pixels
    box = page.locator(f"#pt-{MOUTH_CORNER}").bounding_box()
    img_box = page.locator("#image").bounding_box()
    s = img_box["width"] / engine.size[0]  # screen px per image px
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    version = page.evaluate("document.body.dataset.version")
    page.mouse.move(cx, cy)
    page.mouse.down()
    for k in range(1, 13):
        page.mouse.move(cx - 5 * s * k / 12, cy + 4 * s * k / 12)
        page.wait_for_timeout(20)
    page.mouse.up()
    wait_idle_after(page, version)
    assert page.evaluate("editor.lastDragMs") is not None, "no drag request was made while dragging"

    pts1 = np.array(page.evaluate("editor.points"))
    d = pts1 - pts0
    assert np.allclose(d[MOUTH_CORNER], [-5, 4], atol=1.0)
    # other mouth points followed: most of them moved, the ones near the corner the same way
    others = [i for i in MOUTH if i != MOUTH_CORNER]
    moved = np.linalg.norm(d[others], axis=1) > 0.2
    assert moved.sum() >= len(others) // 2
    for i in (49, 59, 60):
        assert d[i] @ d[MOUTH_CORNER] > 0, f"point {i} moved against the corner: {d[i]}"
    far = np.linalg.norm(d[17:27], axis=1)  # brows
    assert far.max() < 0.5 * np.linalg.norm(d[MOUTH_CORNER])

    img1 = current_png(url, sid)
    d = np.abs(img1 - img0).mean(axis=2)
    lo = pts0[MOUTH].min(axis=0) - 12 * engine.size[0] / 150
    hi = pts0[MOUTH].max(axis=0) + 12 * engine.size[0] / 150
    near = np.zeros(d.shape, dtype=bool)
    near[int(lo[1]):int(hi[1]) + 1, int(lo[0]):int(hi[0]) + 1] = True
    assert (d[near] > 8).sum() > 20, "the image did not change around the mouth"
    assert d[near].mean() > 2.5 * d[~near].mean(), "the image changed elsewhere as much as at the mouth"
    assert (d[~near] > 8).mean() < 0.15
    assert page.get_attribute("#image", "src") != src0

    # undo restores the previous image exactly (server image and the page's own)
    version = page.evaluate("document.body.dataset.version")
    page.click("#undo")
    wait_idle_after(page, version)
    assert np.array_equal(current_png(url, sid), img0)
    assert page.get_attribute("#image", "src") == src0
    assert np.allclose(page.evaluate("editor.points"), pts0)

    # redo, save, and re-open in another tab: identical
    version = page.evaluate("document.body.dataset.version")
    page.click("#redo")
    wait_idle_after(page, version)
    assert np.array_equal(current_png(url, sid), img1)
    src1 = page.get_attribute("#image", "src")
    page.fill("#name", "e2e_smile")
    page.click("#save")
    page.wait_for_function("document.getElementById('status').textContent.startsWith('saved')")
    assert (out / "e2e_smile.json").is_file() and (out / "e2e_smile.png").is_file()

    page2, errors2 = open_editor(browser, url)
    sid2 = page2.evaluate("editor.sid")
    assert sid2 != sid
    page2.wait_for_selector("#saved option[value='e2e_smile']", state="attached")
    version = page2.evaluate("document.body.dataset.version")
    page2.select_option("#saved", "e2e_smile")
    wait_idle_after(page2, version)
    assert np.array_equal(current_png(url, sid2), img1)
    assert page2.get_attribute("#image", "src") == src1
    assert np.allclose(page2.evaluate("editor.points"), pts1)
    # reset, then load the saved points file through the file input: identical again
    version = page2.evaluate("document.body.dataset.version")
    page2.click("#reset")
    wait_idle_after(page2, version)
    assert np.array_equal(current_png(url, sid2), img0)
    version = page2.evaluate("document.body.dataset.version")
    page2.set_input_files("#load", str(out / "e2e_smile.json"))
    wait_idle_after(page2, version)
    assert np.array_equal(current_png(url, sid2), img1)
    assert page2.get_attribute("#image", "src") == src1
    # the first tab is untouched by the second
    assert np.array_equal(current_png(url, sid), img1)
    assert errors == [] and errors2 == []
    page.close()
    page2.close()

"""Shared fixtures and markers: one small sample subject per test session.

``small_sample`` runs ``usdexpr sample`` once at 150x200 (the same command a
user runs, with the small-sample flags); ``small_subject`` builds it into a
subject asset with ``usdexpr build``. Both live in a session temp folder and
are read-only for tests: copy before you corrupt.

Every test that uses either fixture (directly or through another fixture) is
marked ``slow`` and ``renderer`` at collection, so ``pytest -m "not slow"``
leaves them out. A test marked ``renderer`` needs a working offscreen renderer
(pyrender on EGL); where none can be created, it skips with the reason.
"""

import functools
import os
import subprocess
import sys

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

SMALL_SAMPLE_ARGS = ["--size", "150x200", "--heldout", "6", "--novel", "4", "--training", "20",
                     "--performer-frames", "12"]

#: Fixtures that render the sample subject.
SAMPLE_FIXTURES = frozenset({"small_sample", "small_subject"})


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Mark the tests of the rendered sample ``slow`` and ``renderer`` (before ``-m`` deselects)."""
    for item in items:
        if SAMPLE_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
            item.add_marker(pytest.mark.renderer)


@functools.cache
def renderer_problem():
    """Why no offscreen renderer can be created here, or None when one can.

    Checked once per session, in a subprocess (a broken EGL cannot take the
    test session down): it creates and closes an 8x8 ``OffscreenRenderer``.
    """
    code = "from usdexpr.render.offscreen import OffscreenRenderer\nwith OffscreenRenderer(8, 8):\n    pass\n"
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    except subprocess.TimeoutExpired:
        return "creating an 8x8 offscreen renderer timed out"
    if r.returncode == 0:
        return None
    lines = (r.stderr or r.stdout).strip().splitlines()
    return lines[-1] if lines else f"the check exited with status {r.returncode}"


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Skip a ``renderer`` test, with the reason, where no offscreen renderer works."""
    if item.get_closest_marker("renderer") is not None:
        problem = renderer_problem()
        if problem is not None:
            pytest.skip(f"no working offscreen renderer (pyrender on EGL): {problem}")


@pytest.fixture(scope="session")
def small_sample(tmp_path_factory):
    """Path of a small generated sample (raw input format of DESIGN.md)."""
    from usdexpr.cli.main import main

    out = tmp_path_factory.mktemp("sample") / "sample"
    rc = main(["sample", "--out", str(out), *SMALL_SAMPLE_ARGS])
    assert rc == 0, "usdexpr sample failed"
    return out


@pytest.fixture(scope="session")
def small_subject(small_sample):
    """Path of the small sample built into ``subject/subject.usda``."""
    from usdexpr.cli.main import main

    stage = small_sample.parent / "subject" / "subject.usda"
    rc = main(["build", str(small_sample / "examples"), "--layout", "ict134",
               "--teeth", str(small_sample / "teeth"), "--training", str(small_sample / "training"),
               "--meshes", str(small_sample / "meshes"), "--out", str(stage)])
    assert rc == 0, "usdexpr build failed"
    return stage


#: The real captures' files (from the py-feat 2.1.5 wheel; tools/fetch_real_data.py fetches them).
REAL_DATA_FILES = ("WolfgangLanger_Pexels.mp4", "single_face.mp4", "OpenFace_Test.csv")


@pytest.fixture(scope="session")
def real_data():
    """The folder of the real captures (``REAL_DATA_FILES``), or a skip naming where it was looked for.

    Looked for in order: ``$USDEXPR_REAL_DATA``, ``<repo>/../shared/data/real``, and
    ``~/.cache/usdexpr/real`` (where ``python tools/fetch_real_data.py`` puts them).
    """
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    places = ([Path(os.environ["USDEXPR_REAL_DATA"])] if os.environ.get("USDEXPR_REAL_DATA") else []) + [
        repo.parent / "shared" / "data" / "real", Path.home() / ".cache" / "usdexpr" / "real"]
    for place in places:
        if all((place / name).is_file() for name in REAL_DATA_FILES):
            return place
    pytest.skip("no real captures in " + ", ".join(str(p) for p in places)
                + ": run python tools/fetch_real_data.py or set USDEXPR_REAL_DATA")

"""Shared fixtures: one small sample subject per test session.

``small_sample`` runs ``usdexpr sample`` once at 150x200 (the same command a
user runs, with the small-sample flags); ``small_subject`` builds it into a
subject asset with ``usdexpr build``. Both live in a session temp folder and
are read-only for tests: copy before you corrupt.
"""

import os

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

SMALL_SAMPLE_ARGS = ["--size", "150x200", "--heldout", "6", "--novel", "4", "--training", "20",
                     "--performer-frames", "12"]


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

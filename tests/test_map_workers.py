"""``map_shot(workers=N)``: frames synthesized on threads, written in order, the same files for every N."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from _synthetic_subject import GRID, tiny_subject, tiny_track
from usdexpr.cli.main import main
from usdexpr.core.synthesis import Synthesizer
from usdexpr.errors import InputError
from usdexpr.io.shot import read_shot
from usdexpr.io.trackers import Track
from usdexpr.pipeline.map import default_workers, map_shot
from usdexpr.pipeline.settings import SynthesisSettings


def digest(folder):
    """``{relative path: sha256}`` of every file under ``folder``."""
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def subset_track(subj, frames=9):
    full = tiny_track(subj, F=frames)
    idx = np.array([0, 2, 4, 6, 8, 7])
    return Track(frames=full.frames[:, idx], indices=idx, fps=24.0, frame_numbers=full.frame_numbers,
                 layout="tiny9", source="sub.usda", neutral_points=GRID[idx].copy())


def test_every_worker_count_writes_the_same_bytes(tmp_path):
    subj = tiny_subject()
    track = subset_track(subj)
    settings = SynthesisSettings(inference="hierarchical")   # the completion runs on the worker threads too
    seen = []
    for n in (1, 2, 3):
        folder = tmp_path / f"w{n}"
        r = map_shot(subj, track, folder / "shot.usda", settings, workers=n,
                     progress=lambda it, total: (seen.append((n, int(f))) or f for f in it))
        assert r["frames"] == 9 and r["propagated"]
        assert [f for k, f in seen if k == n] == list(range(9))   # the progress sees the frames in order
    one = digest(tmp_path / "w1")
    assert len([k for k in one if k.endswith(".png")]) == 9
    assert digest(tmp_path / "w2") == one and digest(tmp_path / "w3") == one
    np.testing.assert_array_equal(read_shot(tmp_path / "w3" / "shot.usda")["frames"], np.arange(1, 10))


def test_a_frame_that_fails_on_a_worker_fails_the_run_and_leaves_nothing(tmp_path, monkeypatch):
    subj = tiny_subject()
    track = tiny_track(subj, F=8)
    calls = []
    synthesize = Synthesizer.synthesize

    def failing(self, points, *args, **kwargs):
        calls.append(1)
        if len(calls) == 4:
            raise InputError("frame 4 refused")
        return synthesize(self, points, *args, **kwargs)

    monkeypatch.setattr(Synthesizer, "synthesize", failing)
    with pytest.raises(InputError, match="frame 4 refused"):
        map_shot(subj, track, tmp_path / "shot" / "shot.usda", workers=2)
    assert len(calls) <= 8
    out = tmp_path / "shot"
    assert not out.exists() or not [p for p in out.rglob("*") if p.is_file()]


def test_worker_count_is_checked(tmp_path, capsys):
    assert 1 <= default_workers() <= 4
    subj = tiny_subject()
    with pytest.raises(InputError, match="--workers 0"):
        map_shot(subj, tiny_track(subj), Path("/nonexistent/shot.usda"), workers=0)
    with pytest.raises(SystemExit) as exc:
        main(["map", "--subject", "s.usda", "--driver", "d.usda", "--out", str(tmp_path / "shot.usda"),
              "--workers", "0"])
    assert exc.value.code == 2 and "thread count must be in 1..64, got 0" in capsys.readouterr().err


def test_the_command_runs_blas_on_one_thread_unless_told_otherwise():
    import os
    import subprocess
    import sys

    code = ("import os, sys\n"
            "sys.argv = ['usdexpr', '--version']\n"
            "from usdexpr.cli.main import run\n"
            "try:\n    run()\nexcept SystemExit:\n    pass\n"
            "import numpy\n"
            "print(os.environ['OPENBLAS_NUM_THREADS'])\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    for given, want in ((None, "1"), ("3", "3")):
        e = dict(env, **({"OPENBLAS_NUM_THREADS": given} if given else {}))
        r = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, check=True)
        assert r.stdout.split()[-1] == want

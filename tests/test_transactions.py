"""Commands that write many files are transactions: an interrupted or failed run leaves the previous result.

``map`` killed halfway (SIGTERM, SIGKILL in a subprocess; a failure after N frames in process) over an
existing shot: the old shot validates, renders byte-identical and keeps every file byte for byte, and no
file of the failed run is left (after SIGKILL, the next run removes the dead run's staging). The same for
``build`` over a subject and ``render`` over frames; reruns are byte-identical and remove what the new
result no longer uses.
"""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from _synthetic_subject import tiny_subject, write_tiny_inputs
from usdexpr.cli.main import main


def _cache(p):
    """Whether ``p`` is in a reader's cache folder (``.NAME.cache/``: made by reading, not by a command)."""
    return any(part.startswith(".") and part.endswith(".cache") for part in Path(p).parts)


def snapshot(folder):
    """{relative path: bytes} of every file under ``folder`` (readers' caches aside)."""
    folder = Path(folder)
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not _cache(p.relative_to(folder))}


def hidden(folder):
    """Hidden files and folders under ``folder`` (staging names), readers' caches aside."""
    return sorted(str(p) for p in Path(folder).rglob(".*") if not _cache(p.relative_to(folder)))


@pytest.fixture
def work(tmp_path):
    return write_tiny_inputs(tmp_path)


def map_argv(work, out, *extra):
    return ["map", "--subject", str(work / "subject" / "subject.usda"), "--driver", str(work / "driver.usda"),
            "--out", str(out), "--head-pose", "2d", "--progress", "none", *extra]


def render(shot, out):
    assert main(["render", str(shot), "--out", str(out), "--size", "31x41", "--frames", "1-3"]) == 0
    return snapshot(out)


# A map whose frames take a while (each written frame sleeps), so a signal lands halfway.
SLOW_MAP = textwrap.dedent("""
    import sys, time
    import usdexpr.io.shot as shot
    write = shot.ShotWriter.write_frame
    def slow(self, *a, **k):
        write(self, *a, **k)
        print("frame", flush=True)
        time.sleep(0.4)
    shot.ShotWriter.write_frame = slow
    from usdexpr.cli.main import main
    sys.exit(main(sys.argv[1:]))
""")


@pytest.mark.parametrize("how, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130), (signal.SIGKILL, -9)])
def test_map_killed_halfway_leaves_the_previous_shot(work, how, code, capsys):
    shot = work / "shot" / "shot.usda"
    assert main(map_argv(work, shot)) == 0
    before, frames = snapshot(shot.parent), render(shot, work / "r1")
    p = subprocess.Popen([sys.executable, "-c", SLOW_MAP, *map_argv(work, shot, "--locality", "0")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for _ in range(3):   # three of ten frames written
        assert p.stdout.readline().strip() == "frame"
    p.send_signal(how)
    out, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    if how != signal.SIGKILL:
        assert "previous result is unchanged" in err and "Traceback" not in err
        assert hidden(shot.parent) == []     # nothing of the run is left
    assert {k: v for k, v in snapshot(shot.parent).items() if not Path(k).name.startswith(".")
            and ".usdexpr-" not in k} == before
    assert main(["validate", str(shot)]) == 0
    assert render(shot, work / "r2") == frames
    # the next run removes a killed run's staging and replaces the shot
    assert main(map_argv(work, shot, "--locality", "0")) == 0
    assert hidden(shot.parent) == []
    after = snapshot(shot.parent)
    assert after != before and main(["validate", str(shot)]) == 0
    # and what only the old shot used is gone: one texture folder, ten textures
    assert len({Path(k).parent for k in after if k.startswith("textures/")}) == 1
    assert sum(k.startswith("textures/") for k in after) == 10
    capsys.readouterr()


def _fail_after(monkeypatch, target, name, n, exc):
    """Make ``target.name`` raise ``exc`` on its ``n+1``-th call."""
    real = getattr(target, name)
    calls = {"n": 0}

    def wrapped(*a, **k):
        if calls["n"] >= n:
            raise exc
        calls["n"] += 1
        return real(*a, **k)

    monkeypatch.setattr(target, name, wrapped)


@pytest.mark.parametrize("exc", [OSError(28, "No space left on device"), KeyboardInterrupt()])
def test_map_failing_after_n_frames_keeps_the_old_shot_and_leaves_nothing(work, monkeypatch, exc, capsys):
    import usdexpr.io.shot as shotmod

    shot = work / "shot" / "shot.usda"
    assert main(map_argv(work, shot)) == 0
    before = snapshot(shot.parent)
    _fail_after(monkeypatch, shotmod, "write_image", 4, exc)
    rc = main(map_argv(work, shot, "--smooth", "1"))
    assert rc == (130 if isinstance(exc, KeyboardInterrupt) else 1)
    assert snapshot(shot.parent) == before and hidden(shot.parent) == []
    monkeypatch.undo()
    assert main(["validate", str(shot)]) == 0
    # in a fresh folder nothing at all is left, not even the textures folder
    monkeypatch.setattr(shotmod, "write_image", shotmod.write_image)
    _fail_after(monkeypatch, shotmod, "write_image", 4, exc)
    fresh = work / "fresh" / "shot.usda"
    assert main(map_argv(work, fresh)) != 0
    assert not fresh.parent.exists()
    capsys.readouterr()


def test_chunks_never_touch_each_other_and_reruns_are_byte_identical(work, capsys):
    shot = work / "shot" / "shot.usda"
    assert main(map_argv(work, shot, "--frames", "1-5")) == 0
    assert main(map_argv(work, shot, "--frames", "6-10")) == 0
    assert main(["stitch", str(shot)]) == 0
    first = snapshot(shot.parent)
    # the same inputs again: the same files, byte for byte, and nothing else
    assert main(map_argv(work, shot, "--frames", "1-5")) == 0
    assert main(["stitch", str(shot)]) == 0
    assert snapshot(shot.parent) == first
    other = work / "other" / "shot.usda"
    assert main(map_argv(work, other, "--frames", "1-5")) == 0
    assert main(map_argv(work, other, "--frames", "6-10")) == 0
    assert main(["stitch", str(other)]) == 0
    assert snapshot(other.parent) == first
    # a chunk mapped again with other settings: the clip shot shows it, the other chunk keeps every byte
    chunk2 = {k: v for k, v in first.items() if "6-10" in k}
    assert main(map_argv(work, shot, "--frames", "1-5", "--locality", "0")) == 0
    now = snapshot(shot.parent)
    assert {k: v for k, v in now.items() if "6-10" in k} == chunk2
    old5 = {Path(k).parent for k in first if k.startswith("textures/shot.1-5.")}
    new5 = {Path(k).parent for k in now if k.startswith("textures/shot.1-5.")}
    assert len(old5) == len(new5) == 1 and old5 != new5   # the old run's textures are gone
    assert main(["validate", str(shot)]) == 0 and hidden(shot.parent) == []
    # a stitched shot over a mapped one removes the mapped one's frames layer and textures
    whole = work / "whole" / "shot.usda"
    assert main(map_argv(work, whole)) == 0
    assert main(map_argv(work, whole, "--frames", "1-10")) == 0
    assert main(["stitch", str(whole)]) == 0
    left = snapshot(whole.parent)
    assert "shot.frames.usdc" not in left and not any(k.startswith("textures/shot.") and ".1-10." not in k
                                                      for k in left)
    capsys.readouterr()


def test_build_failing_halfway_keeps_the_old_subject(work, monkeypatch, capsys):
    import usdexpr.io.subject as subjmod
    from usdexpr.io.subject import write_subject

    path = work / "subject" / "subject.usda"
    before = snapshot(path.parent)
    s = tiny_subject(teeth=True)
    _fail_after(monkeypatch, subjmod, "write_image", 3, OSError(28, "No space left on device"))
    with pytest.raises(OSError):
        write_subject(s, path)
    assert snapshot(path.parent) == before and hidden(path.parent) == []
    monkeypatch.undo()
    from usdexpr.io.checks import open_subject

    assert [e.name for e in open_subject(path).examples] == [e.name for e in tiny_subject().examples]
    # a fresh folder: nothing left
    monkeypatch.setattr(subjmod, "write_image", subjmod.write_image)
    _fail_after(monkeypatch, subjmod, "write_image", 3, KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        write_subject(s, work / "new" / "subject.usda")
    assert not (work / "new").exists()
    monkeypatch.undo()
    # the teeth subject replaces the old one; written again it is byte-identical
    write_subject(s, path)
    once = snapshot(path.parent)
    write_subject(s, path)
    assert snapshot(path.parent) == once != before
    # the old subject again: the teeth examples' files, used by no one now, are removed
    write_subject(tiny_subject(), path)
    assert snapshot(path.parent) == before
    capsys.readouterr()


def test_render_failing_halfway_keeps_the_old_frames(work, monkeypatch, capsys):
    import usdexpr.render.shot as rmod

    shot = work / "shot" / "shot.usda"
    assert main(map_argv(work, shot)) == 0
    frames = work / "frames"
    assert main(["render", str(shot), "--out", str(frames), "--size", "31x41", "--frames", "1-4",
                 "--movie", str(work / "m.mp4")]) == 0
    before, movie = snapshot(frames), (work / "m.mp4").read_bytes()
    _fail_after(monkeypatch, rmod.ShotRenderer, "render", 2, KeyboardInterrupt())
    assert main(["render", str(shot), "--out", str(frames), "--size", "41x51", "--frames", "1-4",
                 "--movie", str(work / "m.mp4")]) == 130
    assert snapshot(frames) == before and hidden(frames) == [] and (work / "m.mp4").read_bytes() == movie
    assert not list(work.glob(".m.mp4*"))
    capsys.readouterr()


def test_held_signals_deliver_after_the_block():
    from usdexpr.io.transaction import held_signals

    done = []
    with pytest.raises(KeyboardInterrupt):
        with held_signals():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            done.append(1)
    assert done == [1]

"""The subject cache (usdexpr.io.cache): the same Subject as the stage gives, no USD, rebuilt when stale."""

import json
import os
import subprocess
import sys
import textwrap
import time
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np
import pytest

from _synthetic_subject import tiny_subject
from usdexpr.cli.main import main
from usdexpr.errors import OutputError, StageError
from usdexpr.io import cache
from usdexpr.io.checks import open_subject
from usdexpr.io.images import read_image, write_image
from usdexpr.io.points import write_points
from usdexpr.io.subject import read_subject, write_subject

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def asset(tmp_path):
    s = tiny_subject(teeth=True)
    path = tmp_path / "subject" / "subject.usda"
    write_subject(s, path)
    write_points(tmp_path / "up.json", s.example("up").points, layout=s.layout.name)
    return path


def warm(asset):
    """Open ``asset`` twice: the first open records its files, the second writes the cache."""
    open_subject(asset)
    open_subject(asset)


def assert_same(a, b, where="subject"):
    """``a`` and ``b`` equal all the way down: types, array dtypes, shapes and values."""
    assert type(a) is type(b), (where, type(a), type(b))
    if isinstance(a, np.ndarray):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), where
    elif is_dataclass(a):
        for f in fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


def test_the_third_open_comes_from_the_cache_and_equals_the_stage(asset):
    first = open_subject(asset)
    folder = cache.cache_folder(asset)
    assert folder == asset.parent / ".subject.usda.cache"
    record = json.loads((folder / "current.json").read_text())
    assert record["data"] is None and not list(folder.glob("d-*"))  # opened once: its files recorded, no data
    assert record["deps"][0][:2] == ["layer", "subject.usda"]
    assert {"textures/up.png", "maps/mask.png", "maps/blend_weight.exr"} <= {rel for _, rel, _ in record["deps"]}
    assert cache.load_subject(asset) is None
    second = open_subject(asset)
    assert len(list(folder.glob("d-*/arrays.bin"))) == 1
    cached = cache.load_subject(asset)
    assert cached is not None
    assert_same(read_subject(asset), first)
    assert_same(read_subject(asset), second)
    assert_same(read_subject(asset), cached)
    tex = cached.examples[0].texture
    tex[0, 0] = 5.0  # copy-on-write: writable, and the file keeps its values
    assert_same(read_subject(asset), cache.load_subject(asset))


def test_a_fresh_cache_opens_without_usd(asset):
    warm(asset)
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
        import sys

        class BlockPxr:
            def find_spec(self, name, path=None, target=None):
                if name == "pxr" or name.startswith("pxr."):
                    raise ModuleNotFoundError(f"No module named {{name!r}} (blocked)", name=name)

        sys.meta_path.insert(0, BlockPxr())
        from usdexpr.io.checks import open_subject
        s = open_subject({str(asset)!r})
        assert s.layout.name and s.examples[0].texture.shape[:2] == (s.size[1], s.size[0])
        assert not [m for m in sys.modules if m == "pxr" or m.startswith("pxr.")]
        assert "OpenImageIO" not in sys.modules
    """)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr


def test_synth_gives_the_same_bytes_with_and_without_the_cache(asset, tmp_path, monkeypatch):
    points = tmp_path / "up.json"
    outs = []
    for i, mode in enumerate(["0", "1", "1", "1"]):  # no cache, recording the files, writing it, reading it
        monkeypatch.setenv(cache.CACHE_ENV, mode)
        out = tmp_path / f"o{i}.png"
        assert main(["synth", str(asset), str(points), "--out", str(out)]) == 0
        outs.append(out.read_bytes())
        assert cache.cache_folder(asset).exists() == (i > 0)
        assert bool(list(cache.cache_folder(asset).glob("d-*"))) == (i > 1)
        # the run that writes the data keeps the synthesizer's arrays beside it; the next one reads them
        assert bool(list(cache.cache_folder(asset).glob("d-*/derived/synthesizer-*.bin"))) == (i > 1)
    assert outs[0] == outs[1] == outs[2] == outs[3]
    assert cache.load_subject(asset) is not None


def test_a_changed_stage_or_texture_rebuilds_it(asset):
    warm(asset)
    # a rewritten texture (atomic write: a new file) is seen, though the stage is the same
    tex = asset.parent / "textures" / "up.png"
    img = read_image(tex)
    write_image(tex, 1.0 - img)
    assert cache.load_subject(asset) is None
    s = open_subject(asset)
    assert np.array_equal(s.example("up").texture, read_image(tex))
    assert not list(cache.cache_folder(asset).glob("d-*"))  # the stale data is gone at once
    assert np.array_equal(open_subject(asset).example("up").texture, read_image(tex))
    assert np.array_equal(cache.load_subject(asset).example("up").texture, read_image(tex))
    # a changed stage: the neutral's name edited in the text of the layer
    text = asset.read_text()
    assert 'expr:neutral = "neutral"' in text
    asset.write_text(text.replace('expr:neutral = "neutral"', 'expr:neutral = "up"'))
    assert cache.load_subject(asset) is None
    assert open_subject(asset).neutral == "up"
    warm(asset)
    assert cache.load_subject(asset).neutral == "up"


def _new_status_time(path, since):
    """Set ``path``'s times to what they are (a ``touch -r`` of itself) until its status-change time is not
    ``since``."""
    while True:
        st = os.stat(path)
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
        if os.stat(path).st_ctime_ns != since:
            return
        time.sleep(0.005)   # the same tick of the file system's clock


@pytest.mark.skipif(os.name != "posix", reason="st_ctime is the status-change time on POSIX only")
def test_a_layer_is_hashed_again_only_when_its_status_changed(asset, monkeypatch):
    monkeypatch.setattr(cache, "SETTLED_NS", 0)   # as for a stage written long before it was opened
    warm(asset)
    hashed = []
    sha256 = cache._sha256
    monkeypatch.setattr(cache, "_sha256", lambda path: hashed.append(Path(path).name) or sha256(path))
    assert cache.load_subject(asset) is not None and hashed == []   # its status is as recorded: no hash
    # the same bytes with a new status-change time: hashed, and still fresh
    recorded = os.stat(asset).st_ctime_ns
    _new_status_time(asset, recorded)
    assert cache.load_subject(asset) is not None and hashed == ["subject.usda"]
    # a byte changed in place, keeping the size and the modification time: hashed, and stale
    st = os.stat(asset)
    data = asset.read_bytes()
    at = data.index(b'"neutral"') + 1
    with open(asset, "r+b") as f:
        f.seek(at)
        f.write(b"N")
    os.utime(asset, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert (os.stat(asset).st_size, os.stat(asset).st_mtime_ns, os.stat(asset).st_ino) == \
        (st.st_size, st.st_mtime_ns, st.st_ino)
    assert cache.load_subject(asset) is None
    with open(asset, "r+b") as f:   # the old byte back: the recorded content again
        f.seek(at)
        f.write(data[at:at + 1])
    os.utime(asset, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert cache.load_subject(asset) is not None


def test_a_layer_written_just_before_it_was_recorded_is_always_hashed(asset, monkeypatch):
    monkeypatch.setattr(cache, "SETTLED_NS", 10 ** 15)   # every write is recent: no status-change time trusted
    warm(asset)
    record = json.loads((cache.cache_folder(asset) / "current.json").read_text())
    assert [stamp[4] for kind, _, stamp in record["deps"] if kind == "layer"] == [None]
    hashed = []
    sha256 = cache._sha256
    monkeypatch.setattr(cache, "_sha256", lambda path: hashed.append(Path(path).name) or sha256(path))
    assert cache.load_subject(asset) is not None and hashed == ["subject.usda"]


def test_a_deleted_texture_is_the_stage_error_not_the_cached_image(asset):
    warm(asset)
    (asset.parent / "textures" / "up.png").unlink()
    with pytest.raises(StageError, match="not a usable subject asset"):
        open_subject(asset)


def test_a_copied_asset_folder_does_not_trust_the_copied_cache(asset, tmp_path):
    import shutil

    warm(asset)
    copy = tmp_path / "copy"
    shutil.copytree(asset.parent, copy)  # same sizes and times, other files
    assert cache.load_subject(copy / "subject.usda") is None
    assert_same(open_subject(copy / "subject.usda"), read_subject(asset))


def test_a_truncated_or_foreign_cache_is_a_miss(asset):
    warm(asset)
    folder = cache.cache_folder(asset)
    data = next(folder.glob("d-*/arrays.bin"))
    data.write_bytes(data.read_bytes()[:-100])
    assert cache.load_subject(asset) is None
    assert_same(open_subject(asset), read_subject(asset))  # the same files: written again at once
    assert_same(cache.load_subject(asset), read_subject(asset))
    (folder / "current.json").write_text("{not json")
    assert cache.load_subject(asset) is None
    warm(asset)
    assert_same(cache.load_subject(asset), read_subject(asset))


def test_an_unwritable_cache_leaves_the_subject_and_no_files(asset, monkeypatch):
    def refuse(path, *args):
        raise OutputError(f"{path}: cannot write (no space left on device)")

    monkeypatch.setattr(cache, "_write_arrays", refuse)
    for _ in range(3):
        assert_same(open_subject(asset), read_subject(asset))
    folder = cache.cache_folder(asset)
    assert json.loads((folder / "current.json").read_text())["data"] is None
    assert [p.name for p in folder.rglob("*") if p.is_file()] == ["current.json"]


def test_turned_off_by_the_environment(asset, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, "off")
    open_subject(asset)
    assert not cache.cache_folder(asset).exists()
    monkeypatch.setenv(cache.CACHE_ENV, "1")
    warm(asset)
    assert cache.load_subject(asset) is not None
    monkeypatch.setenv(cache.CACHE_ENV, "0")
    assert cache.load_subject(asset) is None


def test_code_changes_make_it_stale(asset, monkeypatch):
    warm(asset)
    assert cache.load_subject(asset) is not None
    monkeypatch.setattr(cache, "_code_hash", lambda: "another usdexpr")
    assert cache.load_subject(asset) is None


def test_arrays_are_aligned_views_of_one_mapping(asset):
    warm(asset)
    s = cache.load_subject(asset)
    tex = s.examples[0].texture
    assert tex.ctypes.data % cache.ALIGN == 0
    base = tex
    while isinstance(base, np.ndarray) and base.base is not None:
        base = base.base
    import mmap

    assert isinstance(base, memoryview) and isinstance(base.obj, mmap.mmap)
    assert all(np.shares_memory(tex, e.texture) is False for e in s.examples[1:])
    assert os.path.getsize(next(cache.cache_folder(asset).glob("d-*/arrays.bin"))) >= tex.nbytes


def test_one_writer_at_a_time_and_a_dead_writers_marker_expires(asset):
    folder = cache.cache_folder(asset)
    open_subject(asset)
    lock = folder / cache.WRITING
    lock.touch()  # another process is writing the cache right now
    assert_same(open_subject(asset), read_subject(asset))
    assert not list(folder.glob("d-*")) and lock.exists()
    old = lock.stat().st_mtime - cache.STALE_LOCK_S - 5
    os.utime(lock, (old, old))  # ... or it died long ago
    open_subject(asset)
    assert list(folder.glob("d-*/arrays.bin")) and not lock.exists()
    assert cache.load_subject(asset) is not None


def test_a_subject_opened_through_a_linked_folder_shares_its_cache(asset, tmp_path):
    link = tmp_path / "linked"
    link.symlink_to(asset.parent, target_is_directory=True)
    warm(asset)
    assert cache.load_subject(link / "subject.usda") is not None
    assert_same(open_subject(link / "subject.usda"), read_subject(asset))
    assert len(list(cache.cache_folder(asset).glob("d-*"))) == 1


def test_derived_arrays_go_with_the_cached_data_and_its_code(asset):
    tree = {"a": np.arange(7, dtype=np.int64), "t": [(1, 2, np.ones((3, 2), np.float32))], "n": 4}
    stage_read = read_subject(asset)
    assert not cache.store_derived(stage_read, "x", "code1", tree)        # not from a cache: nothing kept
    assert cache.load_derived(stage_read, "x", "code1") is None
    warm(asset)
    s = cache.load_subject(asset)
    assert cache.load_derived(s, "x", "code1") is None
    assert cache.store_derived(s, "x", "code1", tree)
    assert_same(cache.load_derived(s, "x", "code1"), tree)
    assert_same(cache.load_derived(cache.load_subject(asset), "x", "code1"), tree)   # another open of the same data
    assert cache.load_derived(s, "x", "code2") is None and cache.load_derived(s, "y", "code1") is None
    assert cache.store_derived(s, "x", "code2", {"a": np.zeros(2)})
    assert cache.load_derived(s, "x", "code1") is None                  # one code's derivation kept per name
    assert len(list(cache.cache_folder(asset).glob("d-*/derived/x-*.bin"))) == 1
    # new data (a changed texture) has nothing derived; the old derivation goes with the old data
    tex = asset.parent / "textures" / "up.png"
    write_image(tex, 1.0 - read_image(tex))
    warm(asset)
    fresh = cache.load_subject(asset)
    assert fresh is not None and cache.load_derived(fresh, "x", "code2") is None
    assert not list(cache.cache_folder(asset).glob("d-*/derived/x-*"))
    assert cache.source_hash(cache) == cache.source_hash(cache) != cache.source_hash(np)


def test_the_code_keys_are_sha256_of_the_sources():
    """The code key is the SHA-256 of the format, the numpy version and each module's path and source."""
    import hashlib

    from usdexpr import core

    h = hashlib.sha256(f"format {cache.FORMAT} numpy {np.__version__}".encode())
    root = Path(core.__file__).parent
    for f in sorted(root.rglob("*.py")):
        h.update(f"usdexpr.core/{f.relative_to(root).as_posix()}\n".encode())
        h.update(f.read_bytes())
    h.update(f"numpy {np.__version__}\n".encode())
    assert cache.source_hash(core, np) == h.hexdigest()


def test_a_synthesizer_from_cached_arrays_synthesizes_the_same_pixels(asset):
    from usdexpr.core.synthesis import Synthesizer
    from usdexpr.pipeline.synthesize import subject_synthesizer

    warm(asset)
    s = cache.load_subject(asset)
    points = s.example("up").points * 0.5 + s.example("down").points * 0.5
    plain = Synthesizer(s)
    made = subject_synthesizer(s)           # makes the arrays and keeps them
    kept = subject_synthesizer(cache.load_subject(asset))
    assert list(cache.cache_folder(asset).glob("d-*/derived/synthesizer-*.bin"))
    base = kept.textures
    while isinstance(base, np.ndarray) and base.base is not None:
        base = base.base
    assert isinstance(base, memoryview)                                 # mapped from the cache, not made
    geometry = kept.face_solver.geometries[0]                           # the solvers' aligned examples too
    while isinstance(geometry, np.ndarray) and geometry.base is not None:
        geometry = geometry.base
    assert isinstance(geometry, memoryview)
    assert_same(kept.prepared(), plain.prepared(), "prepared")
    for syn in (made, kept):
        for method in ("usdexpr", "global", "warp_only"):
            a, b = syn.synthesize(points, method=method), plain.synthesize(points, method=method)
            assert np.array_equal(a.image, b.image), method
            assert sorted(a.weights) == sorted(b.weights)
            assert all(np.array_equal(a.weights[k], b.weights[k]) for k in a.weights), method
    # the teeth examples of another teeth_from: their geometries are made, not taken
    teeth = Synthesizer(s, teeth_from="teeth", prepared=kept.prepared())
    assert np.array_equal(teeth.synthesize(points).image, Synthesizer(s, teeth_from="teeth").synthesize(points).image)
    from usdexpr.errors import InputError

    with pytest.raises(InputError, match="do not fit the subject"):
        Synthesizer(s, prepared={**plain.prepared(), "textures": plain.textures[:1]})
    wrong = {**plain.prepared()["solver_geometries"], "face": [np.zeros((1, 2))]}
    with pytest.raises(InputError, match="do not fit the subject"):
        Synthesizer(s, prepared={**plain.prepared(), "solver_geometries": wrong})

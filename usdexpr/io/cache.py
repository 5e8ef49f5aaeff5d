"""A subject's decoded arrays in one memory-mapped file beside its stage, rebuilt when stale.

Reading a subject asset means opening its USD stage, running its structural
checks and decoding every texture and map (PNG or EXR) into float arrays: for
the 600x800 sample most of a second and most of a short command's time. The
cache keeps the result, the :class:`~usdexpr.core.model.Subject` exactly as
:func:`usdexpr.io.subject.read_subject` returns it, in a folder beside the
stage::

    subject.usda
    .subject.usda.cache/
        current.json        what the data was made from, and the Subject's structure
        d-<key>/arrays.bin  every array of the Subject, raw, 64-byte aligned

:func:`load_subject` maps ``arrays.bin`` copy-on-write (``mmap.ACCESS_COPY``):
the arrays are ordinary writable numpy arrays whose pages are read from disk
only when touched and never written back, so opening costs milliseconds and
memory is spent only on what a command reads. Nothing but numpy and the
standard library is imported, so a fresh cache is opened without loading USD
or an image library at all.

Staleness: ``current.json`` lists every file the subject was read from: each
layer of the stage with its size, modification time, inode, SHA-256 and (on
POSIX) status-change time, and each asset (textures, maps, meshes) with its
size, modification time (ns) and inode; and a hash of the source of the
modules that read and check a subject. A layer is hashed again on open unless
its inode and status-change time are still the recorded ones and that time was
at least :data:`SETTLED_NS` older than the hash when it was recorded: every write,
and every change of its times (``touch -r`` included), sets the status-change
time to the present, so a layer whose status-change time is unchanged has its
recorded content (the margin covers the clock's granularity: a write in the same
tick as the recorded time, after the hash, is caught by hashing).
:func:`load_subject` gives None unless every one still matches, and then the
caller reads the stage and :func:`store_subject` records it, writing the
data the second time the same files are read (a subject opened once costs
no data file). A
changed stage, a rewritten texture (an atomic write is a new inode), a moved
or deleted file, or another usdexpr all make it stale. Editing a texture in
place keeping its size and modification time (``touch -r``) is the one change
it cannot see; ``USDEXPR_SUBJECT_CACHE=0`` turns the cache off.

Writes go through :mod:`usdexpr.io.atomic`: the data file first, then
``current.json``, which names it; a reader sees the old cache or the new one,
never a mixture. One process writes at a time (an exclusive marker file, so a
farm's tasks that start together on a new subject write it once); the others
read the stage as without a cache. A folder that cannot be written (a
read-only asset library) just has no cache.

Size: the arrays are stored as they are in memory (float32 textures), about
420 MB beside the 25 MB of PNGs of the 600x800 sample; the second open after a
change writes them (a second or two more than reading).

Derived arrays: what a consumer computes from a cached subject alone (the
synthesizer's gathered textures and layers, :func:`load_derived`,
:func:`store_derived`) is kept in the subject's data folder as
``d-<key>/derived/NAME-<code>.{json,bin}``, keyed by the subject's data (its
content hash) and a hash of the source of the modules that compute it, and
mapped the same way; it goes with the data it was derived from.
"""

import hashlib
import json
import math
import mmap
import os
import shutil
import threading
import time
import weakref
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np

from ..core import model
from ..errors import UsdExprError

__all__ = ["CACHE_ENV", "FORMAT", "cache_enabled", "cache_folder", "load_subject", "store_subject",
           "subject_dependencies", "clear_cache", "load_derived", "store_derived", "source_hash"]

#: Environment variable: ``0``, ``off``, ``no`` or ``false`` turn the subject cache off.
CACHE_ENV = "USDEXPR_SUBJECT_CACHE"

#: Version of the cache's layout; a cache of another version is stale.
FORMAT = 1

#: Alignment (bytes) of every array in ``arrays.bin``.
ALIGN = 64

#: Name of the marker file a process creates (exclusively) in the cache folder while it writes the cache.
WRITING = "writing.lock"

#: Age (seconds) past which a :data:`WRITING` marker is taken for one a crashed writer left behind.
STALE_LOCK_S = 600

#: How much older (ns) than its recorded hash a layer's status-change time must be for an open to
#: trust that time instead of hashing the layer again (far beyond any file system's time granularity).
SETTLED_NS = 2_000_000_000

#: Modules whose code decides what a subject read from its stage is (their source is part of the key).
_READER_MODULES = ("io/cache.py", "io/subject.py", "io/checks.py", "io/validation.py", "io/images.py",
                   "io/usdattrs.py", "io/stages.py", "io/layouts.py", "core/model.py")

#: Dataclasses are cached when defined in this package (the data model and the kernels' small records).
_CLASS_PACKAGE = "usdexpr.core."

_HASH_CHUNK = 1 << 20

# id(subject) -> (weak reference to it, the data folder it is the contents of), for the derived arrays
_ORIGINS = {}
_ORIGINS_LOCK = threading.Lock()


def cache_enabled():
    """Whether the subject cache is on (:data:`CACHE_ENV` is not ``0``/``off``/``no``/``false``)."""
    return os.environ.get(CACHE_ENV, "1").strip().lower() not in ("0", "off", "no", "false")


def cache_folder(path):
    """The cache folder of the stage at ``path``: ``.NAME.cache`` beside it, ``Path``."""
    path = Path(path)
    return path.parent / f".{path.name}.cache"


# ------------------------------------------------------------------ dependencies

def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_HASH_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _stamp(path, content):
    """``[size, mtime_ns, inode]`` of a file; None when it is gone.

    With ``content``, ``[size, mtime_ns, inode, sha256, ctime_ns]``: the SHA-256 of its bytes and its
    status-change time when that time lets a later open skip the hash (:func:`_fresh`), else None
    (not POSIX, where ``st_ctime`` is the creation time, or a time not :data:`SETTLED_NS` before now).
    """
    try:
        st = os.stat(path)
    except OSError:
        return None
    stamp = [int(st.st_size), int(st.st_mtime_ns), int(st.st_ino)]
    if content:
        now = time.time_ns()     # before the hash: the bytes hashed are at least this new
        stamp.append(_sha256(path))
        settled = os.name == "posix" and now - int(st.st_ctime_ns) >= SETTLED_NS
        stamp.append(int(st.st_ctime_ns) if settled else None)
    return stamp


def _same_files(deps, other):
    """Whether two dependency lists name the same files with the same contents (the layers'
    status-change times, which a copy or a ``touch`` changes without changing a byte, aside)."""
    def key(d):
        return [[kind, rel, list(stamp[:4])] for kind, rel, stamp in d] if isinstance(d, list) else d

    try:
        return key(deps) == key(other)
    except (TypeError, ValueError):
        return False


def _code_hash():
    """SHA-256 of the source of the modules that read and check a subject (:data:`_READER_MODULES`)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256(f"format {FORMAT}".encode())
    for rel in _READER_MODULES:
        h.update(rel.encode())
        try:
            h.update((root / rel).read_bytes())
        except OSError:
            h.update(b"missing")
    return h.hexdigest()


def _rel(path, base):
    """``path`` relative to ``base`` when inside it (the cache survives moving the asset folder), else absolute."""
    path = Path(os.path.realpath(path))
    try:
        return path.relative_to(base).as_posix()
    except ValueError:
        return str(path)


def subject_dependencies(stage):
    """The files a subject stage's data comes from: its layers and every asset its attributes name.

    Parameters
    ----------
    stage : Usd.Stage

    Returns
    -------
    layers : list of Path
        The stage's used layers that are files (the root layer first).
    assets : list of Path
        Every file an asset-valued attribute resolves to, sorted, without repeats.
    """
    from pxr import Sdf, Usd

    from .usdattrs import stage_folder

    base = stage_folder(stage)
    layers = []
    for layer in stage.GetUsedLayers():
        if layer.anonymous or not layer.realPath:
            continue
        p = Path(layer.realPath)
        if p not in layers:
            layers.append(p)
    root = Path(stage.GetRootLayer().realPath)
    layers.sort(key=lambda p: (p != root, str(p)))
    assets = set()
    for prim in stage.Traverse(Usd.PrimAllPrimsPredicate):
        for attr in prim.GetAttributes():
            if attr.GetTypeName() not in (Sdf.ValueTypeNames.Asset, Sdf.ValueTypeNames.AssetArray):
                continue
            value = attr.Get()
            for v in ([value] if isinstance(value, Sdf.AssetPath) else list(value or [])):
                if v.path:
                    assets.add(Path(v.resolvedPath) if v.resolvedPath else base / v.path)
    return layers, sorted(assets)


def _dependency_record(stage_path, layers, assets):
    base = Path(os.path.realpath(stage_path)).parent
    deps = []
    for kind, files in (("layer", layers), ("asset", assets)):
        for p in files:
            stamp = _stamp(p, content=kind == "layer")
            if stamp is None:
                raise FileNotFoundError(p)
            deps.append([kind, _rel(p, base), stamp])
    return deps


def _fresh(record, stage_path):
    """Whether every dependency in ``record`` still has the stamp it was cached with."""
    base = Path(os.path.realpath(stage_path)).parent
    deps = record.get("deps")
    if not isinstance(deps, list) or not deps:
        return False
    if deps[0][0] != "layer" or os.path.realpath(base / deps[0][1]) != os.path.realpath(stage_path):
        return False  # the root layer is not the stage asked for (a copied cache folder)
    # cheap checks (stat) of every file first, the contents of the layers whose status changed last
    hash_again = []
    for kind, rel, stamp in deps:
        try:
            st = os.stat(base / rel)
        except OSError:
            return False
        if [st.st_size, st.st_mtime_ns] != stamp[:2] or (kind == "asset" and st.st_ino != stamp[2]):
            return False
        if kind == "layer" and not (len(stamp) > 4 and stamp[4] is not None and st.st_ino == stamp[2]
                                    and st.st_ctime_ns == stamp[4]):
            hash_again.append((rel, stamp[3]))
    return all(_sha256(base / rel) == sha for rel, sha in hash_again)


# ------------------------------------------------------------------ the Subject as JSON + arrays

def _encode(obj, arrays):
    """A JSON-ready tree of ``obj`` whose arrays are appended to ``arrays`` and named by index."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError("object arrays are not cached")
        arrays.append(obj)
        return {"$a": len(arrays) - 1}
    if is_dataclass(obj) and not isinstance(obj, type) and type(obj).__module__.startswith(_CLASS_PACKAGE):
        cls = type(obj)
        return {"$c": f"{cls.__module__}:{cls.__qualname__}",
                "f": {f.name: _encode(getattr(obj, f.name), arrays) for f in fields(obj) if f.init}}
    if isinstance(obj, dict):
        return {"$d": [[_encode(k, arrays), _encode(v, arrays)] for k, v in obj.items()]}
    if isinstance(obj, tuple):
        return {"$t": [_encode(v, arrays) for v in obj]}
    if isinstance(obj, list):
        return [_encode(v, arrays) for v in obj]
    if isinstance(obj, np.generic):
        return {"$s": obj.dtype.str, "v": obj.item()}
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"a {type(obj).__name__} is not cached")


def _class(name):
    """The dataclass ``"module:qualname"`` names, from :data:`_CLASS_PACKAGE` only."""
    import importlib

    module, _, qualname = name.partition(":")
    if not module.startswith(_CLASS_PACKAGE) or "." in qualname:
        raise ValueError(f"class {name!r} is not cached")
    cls = getattr(importlib.import_module(module), qualname)
    if not is_dataclass(cls):
        raise ValueError(f"class {name!r} is not a dataclass")
    return cls


def _decode(tree, arrays):
    if isinstance(tree, list):
        return [_decode(v, arrays) for v in tree]
    if not isinstance(tree, dict):
        return tree
    if "$a" in tree:
        return arrays[tree["$a"]]
    if "$c" in tree:
        return _class(tree["$c"])(**{k: _decode(v, arrays) for k, v in tree["f"].items()})
    if "$d" in tree:
        return {_decode(k, arrays): _decode(v, arrays) for k, v in tree["$d"]}
    if "$t" in tree:
        return tuple(_decode(v, arrays) for v in tree["$t"])
    if "$s" in tree:
        return np.dtype(tree["$s"]).type(tree["v"])
    raise ValueError(f"unknown node {sorted(tree)}")


def _layout_arrays(arrays):
    """``(specs, total bytes)``: each array's ``{"dtype", "shape", "offset"}`` in ``arrays.bin``."""
    specs, offset = [], 0
    for a in arrays:
        offset = -(-offset // ALIGN) * ALIGN
        specs.append({"dtype": a.dtype.str, "shape": list(a.shape), "offset": offset})
        offset += a.nbytes
    return specs, offset


def _write_arrays(path, arrays, specs):
    from .atomic import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            pos = 0
            for a, spec in zip(arrays, specs):
                f.write(b"\0" * (spec["offset"] - pos))
                data = np.ascontiguousarray(a)
                if data.nbytes:
                    f.write(memoryview(data).cast("B"))
                pos = spec["offset"] + data.nbytes
            f.flush()
            os.fsync(f.fileno())


# ------------------------------------------------------------------ public API

def load_subject(path):
    """The cached Subject of the stage at ``path``, or None when there is no fresh cache.

    Parameters
    ----------
    path : str or Path
        The subject stage (``subject.usda``).

    Returns
    -------
    usdexpr.core.model.Subject or None
        Equal, array by array (values, dtypes, shapes), to what
        :func:`usdexpr.io.subject.read_subject` returns with its textures; its
        arrays are copy-on-write views of the mapped cache file. None when
        the cache is off, missing, unreadable, or any dependency changed.
    """
    if not cache_enabled():
        return None
    folder = cache_folder(path)
    try:
        record = json.loads((folder / "current.json").read_text(encoding="utf-8"))
        if (record.get("data") is None or record.get("format") != FORMAT or record.get("code") != _code_hash()
                or not _fresh(record, path)):
            return None
        arrays = _map_arrays(folder / record["data"] / "arrays.bin", record)
        if arrays is None:
            return None
        subject = _decode(record["subject"], arrays)
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError, ImportError):
        return None  # a missing, partial or foreign cache is only a cache miss
    if not isinstance(subject, model.Subject):
        return None
    _remember(subject, folder / record["data"])
    return subject


def _map_arrays(data, record):
    """The arrays ``record["arrays"]`` lays out in the file ``data``, mapped copy-on-write; None when the
    file's size is not ``record["bytes"]``."""
    with open(data, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size != record["bytes"]:
            return None
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_COPY) if size else b""
    arrays = []
    for spec in record["arrays"]:
        dtype = np.dtype(spec["dtype"])
        shape = tuple(spec["shape"])
        count = math.prod(shape)
        arrays.append(np.frombuffer(mm, dtype=dtype, count=count, offset=spec["offset"]).reshape(shape)
                      if count else np.zeros(shape, dtype))
    return arrays


def _remember(subject, data_folder):
    """Note that ``subject`` is the contents of the cache's ``data_folder`` (for :func:`load_derived`)."""
    key = id(subject)

    def forget(_ref):
        with _ORIGINS_LOCK:
            if _ORIGINS.get(key, (None,))[0] is _ref:
                del _ORIGINS[key]

    with _ORIGINS_LOCK:
        _ORIGINS[key] = (weakref.ref(subject, forget), Path(data_folder))


def _origin(subject):
    """The data folder ``subject`` was loaded from or stored as, or None."""
    with _ORIGINS_LOCK:
        ref, folder = _ORIGINS.get(id(subject), (None, None))
    return folder if ref is not None and ref() is subject else None


def store_subject(path, subject, stage):
    """Record that the stage at ``path`` was read as ``subject``; write its cache on the second such read.

    The first read of a stage's files writes only ``current.json`` with
    their stamps (no data): a subject opened once (a test, a one-off
    command) costs no data file. When the next read finds the same stamps,
    the data is written, so everything read twice is cached from the third
    open on. Best effort: False (any previous cache left as it was) when
    only the stamps were written, the folder cannot be written, another
    process is writing the cache right now (:data:`WRITING`, so that a
    farm's tasks starting together write it once, not once each) or the
    subject holds something the cache cannot represent; True when the data
    was written. Data of other contents in the cache folder is removed.

    Parameters
    ----------
    path : str or Path
    subject : usdexpr.core.model.Subject
    stage : Usd.Stage
        The stage ``subject`` was read from (its layers and assets are the dependencies).
    """
    if not cache_enabled():
        return False
    from .atomic import write_text

    folder = cache_folder(path)
    try:
        source = {"format": FORMAT, "code": _code_hash(), "deps": _dependency_record(path, *subject_dependencies(stage))}
        try:
            previous = json.loads((folder / "current.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            previous = None
        if (not isinstance(previous, dict) or not _same_files(previous.get("deps"), source["deps"])
                or any(previous.get(k) != v for k, v in source.items() if k != "deps")):
            write_text(folder / "current.json", json.dumps({**source, "data": None}, separators=(",", ":")) + "\n")
            _remove_data(folder, keep=None)
            return False
    except (UsdExprError, OSError, TypeError, ValueError):
        return False
    lock = folder / WRITING
    try:
        try:
            if time.time() - lock.stat().st_mtime > STALE_LOCK_S:
                lock.unlink(missing_ok=True)  # left by a writer that died
        except FileNotFoundError:
            pass
        os.close(os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
    except OSError:
        return False  # another writer holds it, or the folder cannot be written
    try:
        arrays = []
        tree = _encode(subject, arrays)
        specs, total = _layout_arrays(arrays)
        name = "d-" + hashlib.sha256(json.dumps([source, tree, specs]).encode()).hexdigest()[:20]
        record = {**source, "data": name, "bytes": total, "arrays": specs, "subject": tree}
        data = folder / name / "arrays.bin"
        if not (data.is_file() and data.stat().st_size == total):
            _write_arrays(data, arrays, specs)
        write_text(folder / "current.json", json.dumps(record, separators=(",", ":")) + "\n")
        _remove_data(folder, keep=name)
        _remember(subject, folder / name)
        return True
    except (UsdExprError, OSError, TypeError, ValueError):
        return False
    finally:
        lock.unlink(missing_ok=True)


def _remove_data(folder, keep):
    """Remove the data folders in ``folder`` but ``keep`` (a reader that still maps one keeps its pages)."""
    for old in folder.glob("d-*"):
        if old.name != keep:
            shutil.rmtree(old, ignore_errors=True)


def clear_cache(path):
    """Remove the cache folder of the stage at ``path`` (nothing happens when there is none)."""
    shutil.rmtree(cache_folder(path), ignore_errors=True)


# ------------------------------------------------------------------ derived arrays

def source_hash(*modules):
    """SHA-256 (hex) of the source of ``modules``, with the numpy version: the code key of :func:`load_derived`.

    ``modules`` are module objects: one of usdexpr's stands for its source (a package for every ``.py``
    file under its folder), any other for its name and ``__version__`` (e.g. ``cv2``)."""
    h = hashlib.sha256(f"format {FORMAT} numpy {np.__version__}".encode())
    for mod in modules:
        if mod.__name__.partition(".")[0] != __name__.partition(".")[0]:
            h.update(f"{mod.__name__} {getattr(mod, '__version__', '')}\n".encode())
            continue
        path = Path(mod.__file__)
        files = sorted(path.parent.rglob("*.py")) if path.name == "__init__.py" else [path]
        for f in files:
            h.update(f"{mod.__name__}/{f.relative_to(path.parent).as_posix()}\n".encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def _derived_paths(folder, name, code):
    stem = f"{name}-{code[:20]}"
    return folder / "derived" / f"{stem}.json", folder / "derived" / f"{stem}.bin"


def load_derived(subject, name, code):
    """What :func:`store_derived` kept under ``name`` for ``subject`` with code key ``code``, or None.

    Parameters
    ----------
    subject : usdexpr.core.model.Subject
        As :func:`load_subject` returned it (or as :func:`store_subject` wrote it); another
        subject (read from its stage) has nothing derived.
    name : str
        What was derived (letters, digits, ``_``), e.g. ``"synthesizer"``.
    code : str
        The key of the code that derives it (:func:`source_hash`).

    Returns
    -------
    tree or None
        The dicts, lists, tuples, numbers, strings and arrays stored, the arrays mapped
        copy-on-write from the cache; None when there is none, the cache is off, or it is unreadable.
    """
    folder = _origin(subject) if cache_enabled() else None
    if folder is None:
        return None
    meta, data = _derived_paths(folder, name, code)
    try:
        record = json.loads(meta.read_text(encoding="utf-8"))
        if record.get("format") != FORMAT or record.get("code") != code or record.get("name") != name:
            return None
        arrays = _map_arrays(data, record)
        return None if arrays is None else _decode(record["tree"], arrays)
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError, ImportError):
        return None


def store_derived(subject, name, code, tree):
    """Keep ``tree`` (dicts, lists, tuples, numbers, strings, numpy arrays) derived from ``subject`` by the
    code keyed ``code``, beside the subject's cached data; best effort.

    Returns
    -------
    bool
        True when written; False when ``subject`` did not come from (or go into) a cache, the cache is
        off, the folder cannot be written or ``tree`` holds something else. Older derivations of the
        same ``name`` are removed.
    """
    folder = _origin(subject) if cache_enabled() else None
    if folder is None or not folder.is_dir():
        return False
    from .atomic import write_text

    meta, data = _derived_paths(folder, name, code)
    try:
        arrays = []
        encoded = _encode(tree, arrays)
        specs, total = _layout_arrays(arrays)
        data.parent.mkdir(exist_ok=True)
        _write_arrays(data, arrays, specs)
        write_text(meta, json.dumps({"format": FORMAT, "name": name, "code": code, "bytes": total,
                                     "arrays": specs, "tree": encoded}, separators=(",", ":")) + "\n")
        for old in meta.parent.glob(f"{name}-*"):
            if old not in (meta, data):
                old.unlink(missing_ok=True)
        return True
    except (UsdExprError, OSError, TypeError, ValueError):
        return False

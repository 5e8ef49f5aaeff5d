"""Multi-file outputs as one transaction: stage every file, switch them in at the end, collect the old.

A command that writes many files (``map``, ``stitch``, ``build``, ``render``)
writes each of them under a hidden staging name beside its target
(:meth:`Transaction.stage`, :meth:`Transaction.stage_folder`); nothing the
previous result uses is touched while the command computes. :meth:`Transaction.commit`
then renames the staged files over their targets, the stage (the file that
refers to all the others) last, with SIGINT and SIGTERM held back until the
renames are done (:func:`held_signals`), and ``fsync``-s the folders. On any
exception before the commit, or when the block ends without a commit, every
staged file and every folder the transaction created (when left empty) is
removed: an interrupted or failed run leaves the previous result whole and
no file of its own.

Staging names are ``.NAME.usdexpr-PID-TOKEN.partial`` (plus the target's
suffix, so writers that pick the format by extension still work). They never
appear inside a written file, so the outputs are byte-identical run to run. A
run killed outright (SIGKILL, power loss) cannot clean up; the next
transaction that stages into the same folder removes the staging files of
processes that are gone.

After the commit, :func:`collect` removes the files the previous stage used
and the new one does not (:func:`stage_files`), limited to files the stage
owns and kept when another stage in the folder still refers to them.
"""

import contextlib
import os
import re
import secrets
import shutil
import signal
import threading
from pathlib import Path

from ..errors import OutputError, UsdExprError
from .atomic import fsync_folder

__all__ = ["Transaction", "held_signals", "stage_files", "collect", "sibling_stage_files", "STAGING_MARK"]

#: The part of every staging name that marks it as one (``.NAME.usdexpr-PID-TOKEN.partial``).
STAGING_MARK = ".usdexpr-"

_STAGING = re.compile(r"^\..*\.usdexpr-(\d+)-[0-9a-f]+\.partial(\.[^.]*)?$")


def _reason(exc):
    if isinstance(exc, OSError) and exc.errno is not None:
        return (exc.strerror or os.strerror(exc.errno)).lower()
    return str(exc)


@contextlib.contextmanager
def held_signals():
    """Hold SIGINT and SIGTERM back for the duration of the block, then deliver the first one received.

    In the main thread the handlers are swapped for one that records the
    signal; afterwards the previous handlers come back and a recorded signal
    is raised again (so ``KeyboardInterrupt`` or the CLI's SIGTERM handler
    run after the block, never in its middle). Elsewhere (other threads,
    platforms without these signals) the block runs as it is.
    """
    wanted = [getattr(signal, n) for n in ("SIGINT", "SIGTERM") if hasattr(signal, n)]
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received = []
    previous = {}
    try:
        for s in wanted:
            previous[s] = signal.signal(s, lambda signum, frame: received.append(signum))
    except (ValueError, OSError):
        for s, h in previous.items():
            signal.signal(s, h)
        yield
        return
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if received:
            signal.raise_signal(received[0])


def _alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _sweep(folder):
    """Remove the staging files and folders in ``folder`` left by processes that are gone."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for entry in entries:
        m = _STAGING.match(entry.name)
        if m is None or _alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)


class Transaction:
    """Files staged under hidden names beside their targets, switched in together by :meth:`commit`.

    Use as a context manager; leaving the block by an exception, or without
    :meth:`commit`, removes everything staged and every folder the
    transaction made (when empty). A :class:`~usdexpr.errors.UsdExprError`
    raised inside the block that names a staging path is re-raised naming
    the target instead.

    Parameters
    ----------
    what : str
        What is written, for messages ("shot stage").
    """

    def __init__(self, what="output"):
        self.what = what
        self._token = f"{os.getpid()}-{secrets.token_hex(4)}"
        self._files = []      # (staged, target), in commit order
        self._folders = []    # (staged folder, target folder or None until known)
        self._made = []       # folders this transaction created
        self._swept = set()
        self._seen = []       # every (staged, target), kept after a rollback for messages
        self.committed = False

    # ------------------------------------------------------------------ staging

    def mkdir(self, folder):
        """Create ``folder`` (and its parents) if missing, remembering what was created; returns it as a Path."""
        folder = Path(folder)
        missing = []
        p = folder
        while not p.exists() and p != p.parent:
            missing.append(p)
            p = p.parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{folder}: cannot create the folder ({_reason(exc)})") from None
        self._made.extend(reversed(missing))
        return folder

    def _name(self, target, suffix=True):
        target = Path(target)
        folder = self.mkdir(target.parent)
        if folder not in self._swept:
            _sweep(folder)
            self._swept.add(folder)
        ext = target.suffix if suffix else ""
        return folder / f".{target.name}{STAGING_MARK}{self._token}.partial{ext}"

    def stage(self, target):
        """The staging path to write ``target``'s content to (written there by the caller, e.g. atomically).

        Targets are committed in the order they are staged: stage the file that
        refers to the others last.
        """
        target = Path(target)
        if target.is_dir():
            raise OutputError(f"{target}: is a folder; valid: a file name")
        for staged, t in self._files:
            if t == target:
                return staged
        staged = self._name(target)
        self._files.append((staged, target))
        self._seen.append((staged, target))
        return staged

    def stage_folder(self, parent, name):
        """A new empty staging folder in ``parent`` whose files go to a folder named later (:meth:`place`)."""
        staged = self._name(Path(parent) / name, suffix=False)
        try:
            staged.mkdir()
        except OSError as exc:
            raise OutputError(f"{Path(parent) / name}: cannot create a folder in {parent} ({_reason(exc)})") from None
        self._folders.append([staged, None])
        return staged

    def place(self, staged, target):
        """Commit the staging folder ``staged`` as the folder ``target`` (its files merged into an existing one)."""
        for entry in self._folders:
            if entry[0] == staged:
                entry[1] = Path(target)
                return
        raise ValueError(f"{staged} is not a staging folder of this transaction")

    def target_of(self, staged):
        """The target a staging path stands for (itself when it is none)."""
        for s, t in self._files:
            if s == Path(staged):
                return t
        return Path(staged)

    # ------------------------------------------------------------------ commit / rollback

    def commit(self):
        """Switch every staged file and folder in (folders first, then files in staging order).

        SIGINT and SIGTERM are held until the renames are done. Raises
        :class:`OutputError` naming the target when a staged file is missing
        or a rename fails (what was renamed before stays; the rest is removed).
        """
        for staged, target in self._files:
            if not staged.is_file():
                raise OutputError(f"{target}: the {self.what} was not written")
        folders = set()
        with held_signals():
            for staged, target in self._folders:
                if target is None:
                    continue
                self._commit_folder(staged, target)
                folders.add(target.parent)
                folders.add(target)
            for staged, target in self._files:
                try:
                    os.replace(staged, target)
                except OSError as exc:
                    raise OutputError(f"{target}: cannot write the {self.what} ({_reason(exc)})") from None
                folders.add(target.parent)
            self.committed = True
        for folder in sorted(folders):
            with contextlib.suppress(OSError):
                fsync_folder(folder)

    def _commit_folder(self, staged, target):
        try:
            if not target.exists():
                os.rename(staged, target)
                return
            for entry in sorted(os.listdir(staged)):
                os.replace(staged / entry, target / entry)
            os.rmdir(staged)
        except OSError as exc:
            raise OutputError(f"{target}: cannot write the {self.what} ({_reason(exc)})") from None

    def rollback(self):
        """Remove every staged file and folder and the (empty) folders this transaction made."""
        for staged, _ in self._files:
            with contextlib.suppress(OSError):
                os.unlink(staged)
        for staged, _ in self._folders:
            with contextlib.suppress(OSError):
                shutil.rmtree(staged)
        for folder in reversed(self._made):
            with contextlib.suppress(OSError):
                folder.rmdir()
        self._files, self._folders, self._made = [], [], []

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None or not self.committed:
            with held_signals():
                self.rollback()
        if isinstance(exc, UsdExprError):
            text = str(exc)
            renamed = text
            for staged, target in self._seen:
                renamed = renamed.replace(str(staged), str(target))
            if renamed != text:
                raise type(exc)(renamed) from None
        return False


# ---------------------------------------------------------------------- what a stage uses


def stage_files(path):
    """Every local file a USD stage at ``path`` uses: its layers, their sublayers, references, value clips,
    and every asset path (time samples included), resolved to absolute paths.

    Returns
    -------
    set of Path
        Empty when ``path`` is missing or cannot be opened.
    """
    path = Path(path)
    if not path.is_file():
        return set()
    from pxr import UsdUtils

    try:
        layers, assets, _unresolved = UsdUtils.ComputeAllDependencies(str(path))
    except Exception:  # pxr raises Tf.ErrorException on a file it cannot read: it uses nothing we know of
        return set()
    found = {Path(os.path.abspath(path))}
    for layer in layers:
        real = layer.realPath
        if real:
            found.add(Path(os.path.abspath(real)))
    for a in assets:
        if a:
            found.add(Path(os.path.abspath(a)))
    return found


def sibling_stage_files(folder, exclude=(), pattern="*.usd*"):
    """The files used by every other stage in ``folder`` (top-level ``.usda``/``.usdc``/``.usd`` files
    other than ``exclude`` and staging files), as :func:`stage_files` gives them."""
    used = set()
    excluded = {Path(os.path.abspath(p)) for p in exclude}
    for p in sorted(Path(folder).glob(pattern)):
        if p.name.startswith(".") or Path(os.path.abspath(p)) in excluded or p.suffix not in (".usda", ".usdc", ".usd"):
            continue
        used |= stage_files(p)
    return used


def collect(old, new, owned, keep=()):
    """Remove the files of a previous result that the new one no longer uses.

    Parameters
    ----------
    old, new : set of Path
        What the previous and the new stage use (:func:`stage_files`).
    owned : callable Path -> bool
        Whether a file belongs to this stage (only such files are removed; a
        subject a shot references is never one).
    keep : set of Path
        Files another stage still uses (:func:`sibling_stage_files`).

    Returns
    -------
    list of Path
        The files removed, sorted. Folders left empty by them are removed too.
    """
    gone = sorted(p for p in set(old) - set(new) - set(keep) if owned(p) and p.is_file())
    for p in gone:
        with contextlib.suppress(OSError):
            p.unlink()
    for folder in sorted({p.parent for p in gone}, key=lambda f: -len(f.parts)):
        with contextlib.suppress(OSError):
            folder.rmdir()
    return gone

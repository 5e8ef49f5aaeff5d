"""Durable atomic writes: the one write path of every file usdexpr writes.

A file is written to a temporary sibling in the target's folder, flushed and
``fsync``-ed (every close checked), renamed over the target, and the folder is
``fsync``-ed so the rename itself survives a crash. On any failure (no space
left, a folder that is a file, no permission, the writer's own error) the
temporary file is removed, the file that was at the target stays as it was,
and the :class:`~usdexpr.errors.OutputError` names the target (never the
temporary name) and the reason.

:func:`check_output_path` checks a path before anything is computed or
written, so a command with several outputs refuses a bad one before writing
the first.
"""

import contextlib
import errno
import os
import tempfile
from pathlib import Path

from ..errors import OutputError, UsdExprError

__all__ = ["atomic_path", "write_text", "write_bytes", "check_output_path", "fsync_path", "fsync_folder"]


def _reason(exc):
    """A short reason of an OSError without its file names (``no space left on device``)."""
    if isinstance(exc, OSError) and exc.errno is not None:
        return (exc.strerror or os.strerror(exc.errno)).lower()
    return str(exc)


def check_output_path(path, extensions=None, what="output"):
    """Raise :class:`OutputError` unless ``path`` can be written as a file.

    Checks, without creating anything: ``path`` is not a folder; its
    extension is one of ``extensions`` (when given); its nearest existing
    ancestor is a folder (not a file) that this process may write into.

    Parameters
    ----------
    path : str or Path
    extensions : sequence of str or None
        Valid suffixes, lower case with the dot (``(".png", ".exr")``).
    what : str
        What the file is, for messages ("--out image").

    Returns
    -------
    Path
    """
    path = Path(path)
    if extensions is not None and path.suffix.lower() not in extensions:
        raise OutputError(f"{path}: {what} has extension {path.suffix or '(none)'!r}; "
                          f"valid: {', '.join(extensions)}")
    if path.is_dir():
        raise OutputError(f"{path}: {what} is a folder; valid: a file name")
    parent = path.parent
    while not parent.exists():
        if parent == parent.parent:
            break
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise OutputError(f"{path}: cannot write the {what}: {parent} is a file, not a folder")
    if parent.is_dir() and not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: cannot write the {what}: no permission to write into {parent}")
    return path


def fsync_path(path):
    """``fsync`` the file at ``path`` (opened read-only; the close is checked)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_folder(folder):
    """``fsync`` a folder so that a rename in it is durable (where the platform allows opening folders)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return  # platforms without directory handles (Windows): the rename is as durable as they make it
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _make_parent(path):
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocker = parent
        while not blocker.exists() and blocker != blocker.parent:
            blocker = blocker.parent
        raise OutputError(f"{path}: cannot write: {blocker} is a file, not a folder") from None
    except OSError as exc:
        raise OutputError(f"{path}: cannot create the folder {parent} ({_reason(exc)})") from None


@contextlib.contextmanager
def atomic_path(path, suffix=None):
    """Yield a temporary path beside ``path``; make it ``path`` durably on success.

    The caller writes the whole file to the yielded path (any writer that
    takes a file name: OpenImageIO, USD, ffmpeg). When the block ends without
    an exception the file is ``fsync``-ed, given the permissions a plain
    ``open()`` would, renamed over ``path`` and the folder ``fsync``-ed. On an
    exception, or when any of these steps fails, the temporary file is
    removed and ``path`` is untouched.

    Parameters
    ----------
    path : str or Path
    suffix : str or None
        Suffix of the temporary name; defaults to the target's own, so
        format-by-extension writers pick the right format.

    Raises
    ------
    OutputError
        ``"{path}: cannot write ... (no space left on device); the previous
        file is unchanged"`` and the like. A :class:`~usdexpr.errors.UsdExprError`
        raised by the writer is re-raised with the temporary name replaced by
        ``path``.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; valid: a file name")
    _make_parent(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix or path.suffix, dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write into {path.parent} ({_reason(exc)})") from None
    kept = "; the previous file is unchanged" if path.exists() else ""
    try:
        try:
            yield Path(tmp)
            if not os.path.isfile(tmp):
                raise OutputError(f"{path}: the writer produced no file{kept}")
            fsync_path(tmp)
            # mkstemp creates 0600 files; give the result the permissions a plain open() would.
            os.chmod(tmp, 0o666 & ~_UMASK)
            os.replace(tmp, path)
        except OSError as exc:
            raise OutputError(f"{path}: cannot write ({_reason(exc)}){kept}") from None
        except UsdExprError as exc:
            text = str(exc)
            if tmp in text:
                raise type(exc)(text.replace(tmp, str(path))) from None
            raise
        try:
            fsync_folder(path.parent)
        except OSError as exc:
            raise OutputError(f"{path}: written, but its folder could not be synced ({_reason(exc)})") from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _read_umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Read once at import: os.umask can only be read by setting it, which is racy in threads.
_UMASK = _read_umask()


def write_bytes(path, data):
    """Write ``data`` (bytes) to ``path`` durably and atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_TRUNC)
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)


def write_text(path, text):
    """Write ``text`` to ``path`` as UTF-8, durably and atomically (see :func:`atomic_path`)."""
    write_bytes(path, text.encode("utf-8"))

"""Output paths checked before any work starts, files written so that a kill never leaves half a
file (the lowest layer; numpy only inside write_npz)."""
from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

NAME_MAX = 255  # bytes of one path component on Linux's file systems (ext4, xfs, tmpfs)


class WriteError(ValueError):
    """A file that could not be written (full disk, read-only file system, ...): one line naming
    the file and the system's reason; the old file, if any, is left as it was."""


class FolderBusy(ValueError):
    """Another process holds the folder's lock (`folder_lock`): one line naming the folder, the
    command and the holder's process id."""


@contextlib.contextmanager
def folder_lock(folder, lock_name: str, what: str, key: str = "out"):
    """Holds an exclusive lock on folder/lock_name (the folder made if need be) while the block
    runs, so that a second process of the same command on the same folder stops with FolderBusy
    before it writes a file there; released when the process ends, however it ends (flock)."""
    import fcntl

    folder = pathlib.Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{key}={str(folder)!r}: cannot make the folder "
                         f"({err.strerror or err})") from None

    def refused(err):  # a full disk, a read-only folder
        return ValueError(f"{key}={str(folder)!r}: cannot write its lock file {lock_name} "
                          f"({err.strerror or err})")

    try:
        lock = open(folder / lock_name, "a+")
    except OSError as err:
        raise refused(err) from None
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "unknown"
            raise FolderBusy(f"{key}={str(folder)!r}: another {what} is running in this folder "
                             f"(process {holder}); wait for it or stop it first") from None
        try:
            lock.seek(0)
            lock.truncate()
            lock.write(str(os.getpid()))
            lock.flush()
        except OSError as err:
            raise refused(err) from None
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


PROBE_BYTES = 4096  # what the output checks write (and remove) to find a full disk


def check_writable(path, key: str = "out") -> pathlib.Path:
    """`path` as a Path if a file can be written there (its folder exists and is writable, or can
    be made: the nearest existing ancestor is a writable folder, probed by writing a file in it,
    so that a read-only mount, /proc or a root-owned folder is found before any work); else
    ValueError, one line naming `key=path` and why. Leaves nothing behind."""
    path = _named(path, key)
    if path.is_dir():
        raise ValueError(f"{key}={path}: is a folder; give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{key}={path}: the file exists and is not writable")
    _check_can_make(path, path.absolute().parent, key)
    return path


def _named(path, key: str, what: str = "file name") -> pathlib.Path:
    """`path` as a Path; ValueError for an empty name (it would mean the current folder) or a
    component longer than NAME_MAX bytes (the message shows the component's start only)."""
    if not str(path).strip():
        raise ValueError(f"{key}={str(path)!r} is empty; give a {what}")
    path = pathlib.Path(path)
    for part in path.parts:
        if len(os.fsencode(part)) > NAME_MAX:
            raise ValueError(f"{key}=...: the name {part[:40]!r}... is "
                             f"{len(os.fsencode(part))} bytes long; at most {NAME_MAX}")
    return path


def _check_can_make(path: pathlib.Path, folder: pathlib.Path, key: str) -> None:
    """ValueError unless `folder` exists as a writable folder or can be made: its nearest
    existing ancestor is a folder where a file can be written (a probe file, removed)."""
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise ValueError(f"{key}={path}: {folder} is a file, not a folder")
    try:  # a few kilobytes written and synced: a full disk refuses them
        with tempfile.TemporaryFile(dir=folder, prefix=".rlmpc_probe_") as probe:
            probe.write(bytes(PROBE_BYTES))
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as err:
        raise ValueError(f"{key}={path}: cannot write in {folder} "
                         f"({err.strerror or type(err).__name__})") from None


def check_writable_dir(path, key: str = "out") -> pathlib.Path:
    """`path` as a Path if it is (or can be made) a writable folder; else ValueError naming it
    (an empty name too: it would mean the current folder)."""
    path = _named(path, key, "folder")
    if path.exists() and not path.is_dir():
        raise ValueError(f"{key}={path}: is a file, not a folder")
    _check_can_make(path, path.absolute(), key)
    return path


def write_atomic(path, text: str | bytes) -> pathlib.Path:
    """Writes `text` (str, or bytes) to `path` so that a reader (or a kill) sees the old file or
    the whole new one, never a part: a temporary file in the same folder, flushed to disk,
    renamed into place. WriteError (one line) when the system refuses (full disk, read-only
    file system): the temporary file is removed, the old file left as it was."""
    return _write_through(path, lambda f: f.write(text.encode() if isinstance(text, str)
                                                  else text))


def write_npz(path, compressed: bool = False, **arrays) -> pathlib.Path:
    """`numpy.savez` (`savez_compressed` if compressed) of `arrays` to `path` as `write_atomic`
    writes, streamed into the temporary file (no copy of the archive in memory)."""
    import numpy as np

    save = np.savez_compressed if compressed else np.savez
    return _write_through(path, lambda f: save(f, **arrays))


def write_figure(path, figure, **savefig) -> pathlib.Path:
    """A matplotlib figure saved to `path` as `write_atomic` writes (its format from the
    suffix)."""
    fmt = pathlib.Path(path).suffix.lstrip(".") or "png"
    return _write_through(path, lambda f: figure.savefig(f, format=fmt, **savefig))


_UMASK = os.umask(0o022)  # read once: os.umask can only be read by setting it
os.umask(_UMASK)


def _write_through(path, write) -> pathlib.Path:
    """The atomic write of every writer above: write(binary file) into a temporary file in
    path's folder, fsync, the mode an ordinary open would give, rename into place."""
    path = pathlib.Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, tmp = tempfile.mkstemp(dir=path.parent, prefix=".rlmpc_", suffix=".tmp")
        with open(handle, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
        tmp = None
    except OSError as err:
        raise WriteError(f"cannot write {path}: {err.strerror or err}") from None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return path

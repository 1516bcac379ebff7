"""Output paths checked before any work starts, files written so that a kill never leaves half a
file (numpy-free, lowest layer)."""
from __future__ import annotations

import os
import pathlib


def check_writable(path, key: str = "out") -> pathlib.Path:
    """`path` as a Path if a file can be written there (its folder exists and is writable, or can
    be made: the nearest existing ancestor is a writable folder); else ValueError, one line naming
    `key=path` and why. Creates nothing."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise ValueError(f"{key}={path}: is a folder; give a file name")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{key}={path}: the file exists and is not writable")
    _check_can_make(path, path.absolute().parent, key)
    return path


def _check_can_make(path: pathlib.Path, folder: pathlib.Path, key: str) -> None:
    """ValueError unless `folder` exists as a writable folder or can be made: its nearest
    existing ancestor is a writable folder."""
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir():
        raise ValueError(f"{key}={path}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{key}={path}: cannot write in {folder} (permission denied)")


def check_writable_dir(path, key: str = "out") -> pathlib.Path:
    """`path` as a Path if it is (or can be made) a writable folder; else ValueError naming it
    (an empty name too: it would mean the current folder)."""
    if not str(path).strip():
        raise ValueError(f"{key}={str(path)!r} is empty; give a folder")
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{key}={path}: is a file, not a folder")
    _check_can_make(path, path.absolute(), key)
    return path


def write_atomic(path, text: str | bytes) -> pathlib.Path:
    """Writes `text` (str, or bytes) to `path` so that a reader (or a kill) sees the old file or
    the whole new one, never a part: a temporary file in the same folder, flushed to disk,
    renamed into place."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb" if isinstance(text, bytes) else "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path

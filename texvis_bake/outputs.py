"""Atomic output files: write to a temporary file beside the target, then rename.

A failure (or Ctrl-C) leaves no half-written file, and an existing file is only replaced when the
caller allows it.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from .errors import WriteError


def check_writable(path: str | Path, overwrite: bool) -> Path:
    path = Path(path)
    if path.exists() and not overwrite:
        raise WriteError(path, "exists (pass --overwrite to replace it)")
    if path.exists() and not path.is_file():
        raise WriteError(path, "exists and is not a file")
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path, overwrite: bool = False):
    """Yield a fresh temporary path (not yet existing, same suffix) beside ``path``; when the
    block succeeds it replaces ``path``, otherwise it is removed."""
    path = check_writable(path, overwrite)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WriteError(path, f"cannot create its directory: {exc.strerror}") from None
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    tmp.unlink()  # writers such as USD refuse to create over an existing file
    try:
        yield tmp
        if path.exists() and not overwrite:
            raise WriteError(path, "appeared while writing (pass --overwrite to replace it)")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def place_file(data: bytes, dest: str | Path, overwrite: bool = False) -> None:
    """Write ``data`` to ``dest`` atomically; an identical existing file is left as it is (a
    texture shared by two outputs), a different one needs ``overwrite``."""
    dest = Path(dest)
    if dest.is_file() and dest.read_bytes() == data:
        return
    with atomic_path(dest, overwrite) as tmp:
        tmp.write_bytes(data)

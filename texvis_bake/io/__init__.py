"""Scene formats, registered by file suffix (like meshio).

Each format module calls :func:`register` for its suffixes with a reader
``read(path, options) -> Scene`` and/or a writer. The CLI and the library only call
:func:`read_scene` and :func:`writer_for`, which dispatch on the suffix.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ..config import LoadOptions
from ..errors import ReadError, WriteError
from ..scene import Scene


@dataclass(frozen=True)
class Format:
    name: str
    reader: Callable[[Path, LoadOptions], Scene] | None
    writer: Callable[..., None] | None


_FORMATS: dict[str, Format] = {}


def register(suffixes: tuple[str, ...], name: str, reader=None, writer=None) -> None:
    for s in suffixes:
        old = _FORMATS.get(s)
        _FORMATS[s] = Format(name, reader or (old.reader if old else None),
                             writer or (old.writer if old else None))


def _load_builtin() -> None:
    from . import gltf, gltf_write, obj, usd, usd_write  # noqa: F401  (registration side effects)


def _format(path: Path, role: str, error: type) -> Format:
    """The registered format of ``path`` that has a ``role`` ('reader' or 'writer')."""
    _load_builtin()
    fmt = _FORMATS.get(path.suffix.lower())
    if fmt is None or getattr(fmt, role) is None:
        known = ", ".join(sorted(s for s, f in _FORMATS.items() if getattr(f, role)))
        verb = "read" if role == "reader" else "write"
        raise error(path, f"cannot {verb} {path.suffix or 'suffix-less'!r} files (supported: {known})")
    return fmt


def read_scene(path: str | Path, options: LoadOptions | None = None) -> Scene:
    """Read any supported scene file into a :class:`Scene` (raises :class:`ReadError`)."""
    path = Path(path)
    fmt = _format(path, "reader", ReadError)
    if not path.is_file():
        raise ReadError(path, "file not found")
    try:
        return fmt.reader(path, options or LoadOptions())
    except ReadError:
        raise
    except MALFORMED as exc:
        # Readers name the element where they can; this is the net for values of the wrong type
        # or shape that slipped through (a fuzzed file), so no traceback ever reaches the user.
        raise ReadError(path, f"malformed content ({describe_exception(exc)})") from None


MALFORMED = (TypeError, ValueError, KeyError, IndexError, AttributeError, OverflowError, ZeroDivisionError,
             UnicodeDecodeError, RecursionError)


def tf_message(text: str) -> str:
    """The message of an OpenUSD error ("Error in 'func' at line N in file F : 'message'")."""
    import re

    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    first = lines[0] if lines else ""
    m = re.search(r"at line \d+ in file \S+ : (.*)$", first)
    return (m.group(1).strip("'\" ") if m else first)[:200]


def describe_exception(exc: BaseException) -> str:
    try:
        text = tf_message(str(exc))
    except Exception:
        text = ""
    if type(exc).__name__ == "ErrorException":       # pxr's: the message says it all
        return text or "USD error"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def writer_for(path: str | Path) -> Callable[..., Any]:
    return _format(Path(path), "writer", WriteError).writer


def readable_suffixes() -> list[str]:
    _load_builtin()
    return sorted(s for s, f in _FORMATS.items() if f.reader)

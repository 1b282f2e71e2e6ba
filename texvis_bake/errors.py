"""The small exception hierarchy of texvis-bake.

The library raises these and never calls ``sys.exit``; only :mod:`texvis_bake.cli` maps them to an
exit code (2) and a one-line message.
"""
from __future__ import annotations

from pathlib import Path


class TexvisError(Exception):
    """Base class of every error texvis-bake raises on purpose."""


class ReadError(TexvisError):
    """A scene file could not be read: missing, corrupt, or holding values we cannot honour.

    ``path`` is the file, ``element`` the prim path / node / line that was at fault (if known).
    """

    def __init__(self, path: str | Path, message: str, element: str | None = None):
        self.path = str(path)
        self.element = element
        where = f"{self.path}" + (f" [{element}]" if element else "")
        super().__init__(f"{where}: {message}")


class WriteError(TexvisError):
    """An output could not be written (nothing half-written is left behind)."""

    def __init__(self, path: str | Path, message: str):
        self.path = str(path)
        super().__init__(f"{self.path}: {message}")


class ConfigError(TexvisError):
    """A parameter or pipeline file is invalid (unknown key, wrong type, out of range)."""


class LimitError(TexvisError):
    """A bake hit a resource limit and stopped early."""


class BakeError(TexvisError):
    """A bake-stage product could not be made (for example the lightmap atlas does not fit)."""


class EvaluationError(TexvisError):
    """A check against a reference could not give a meaningful figure (for example the reference
    image is black where the preview is lit)."""

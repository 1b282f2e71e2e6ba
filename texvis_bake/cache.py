"""Where texvis-bake keeps what it can recompute: ``$XDG_CACHE_HOME/texvis-bake`` (or
``~/.cache/texvis-bake``). Losing it, or not being able to write it, only costs time."""
from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "texvis-bake"

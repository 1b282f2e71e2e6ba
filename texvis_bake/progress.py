"""Progress on stderr for long bakes.

Two styles: on a terminal one self-overwriting line (elapsed time, the stage and its counts:
pairs evaluated, links, bounces, texels); for logs (``--progress plain``) one line per stage as
it starts, and a line every ``heartbeat_s`` within a long stage, so a CI log of a long bake shows
it is alive. ``auto`` picks the line on a terminal and nothing otherwise; ``none`` is silent.
"""
from __future__ import annotations

import sys
import time

STYLES = ("auto", "line", "plain", "none")


class Progress:
    """``Progress(enabled)`` or ``Progress(style=...)``; call ``update(message)`` freely
    (throttled; ``force`` marks the start of a stage), ``done()`` at the end."""

    def __init__(self, enabled: bool | None = None, stream=None, interval_s: float = 0.1,
                 style: str | None = None, heartbeat_s: float = 30.0):
        self.stream = stream or sys.stderr
        if style is None:
            style = "auto" if enabled is None else ("line" if enabled else "none")
        if style not in STYLES:
            raise ValueError(f"progress style {style!r}: one of {', '.join(STYLES)}")
        if style == "auto":
            style = "line" if bool(getattr(self.stream, "isatty", lambda: False)()) else "none"
        self.style = style
        self.enabled = style != "none"
        self.interval_s = interval_s
        self.heartbeat_s = heartbeat_s
        self._last = 0.0
        self._t0 = time.perf_counter()
        self._shown = False

    def update(self, message: str, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.style == "plain":
            if force or now - self._last >= self.heartbeat_s:
                self._last = now
                self.stream.write(f"[texvis-bake {now - self._t0:7.1f}s] {message}\n")
                self.stream.flush()
            return
        if not force and now - self._last < self.interval_s:
            return
        self._last = now
        self.stream.write(f"\r\x1b[K[texvis-bake {now - self._t0:6.1f}s] {message}")
        self.stream.flush()
        self._shown = True

    def done(self) -> None:
        if self.style == "line" and self._shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._shown = False

"""Progress on stderr for long bakes.

Two styles: on a terminal one self-overwriting line (elapsed time, the stage and its counts:
pairs evaluated, links, bounces, texels; a bar and the time left where the stage knows how far
it is); for logs (``--progress plain``) one line per stage as it starts, and a line every
``heartbeat_s`` within a long stage, so a CI log of a long bake shows it is alive. ``auto``
picks the line on a terminal and nothing otherwise; ``none`` is silent.
"""
from __future__ import annotations

import sys
import time

STYLES = ("auto", "line", "plain", "none")
BAR_CELLS = 20


def _duration(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


class Progress:
    """``Progress(enabled)`` or ``Progress(style=...)``; call ``update(message)`` freely
    (throttled; ``force`` marks the start of a stage), ``done()`` at the end.

    ``update(message, fraction=f)`` says the stage is a fraction ``f`` in [0, 1] done: the line
    gets a bar and the time left, extrapolated from the rate since the stage's first fraction
    (a stage's fractions rise; a fraction below the last one starts a new stage)."""

    def __init__(self, enabled: bool | None = None, stream=None, interval_s: float = 0.1,
                 style: str | None = None, heartbeat_s: float = 30.0, clock=time.perf_counter):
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
        self._clock = clock
        self._last = 0.0
        self._t0 = clock()
        self._shown = False
        self._ref: tuple[float, float] | None = None     # (time, fraction) the stage's rate is from
        self._fraction = -1.0

    def remaining_s(self, fraction: float, now: float) -> float | None:
        """Seconds left in the stage at ``fraction`` done, None until two fractions are seen."""
        if self._ref is None:
            return None
        t_ref, f_ref = self._ref
        if fraction <= f_ref or now <= t_ref:
            return None
        return (now - t_ref) * (1.0 - fraction) / (fraction - f_ref)

    def _track(self, fraction: float | None, force: bool, now: float) -> str:
        if fraction is None:
            if force:
                self._ref, self._fraction = None, -1.0
            return ""
        fraction = min(max(float(fraction), 0.0), 1.0)
        if self._ref is None or fraction < self._fraction:
            self._ref = (now, fraction)
        self._fraction = fraction
        left = self.remaining_s(fraction, now)
        cells = int(fraction * BAR_CELLS)
        bar = "#" * cells + "-" * (BAR_CELLS - cells)
        return f" [{bar}] {100 * fraction:3.0f} %" + (f", ~{_duration(left)} left" if left is not None else "")

    def update(self, message: str, force: bool = False, fraction: float | None = None) -> None:
        if not self.enabled:
            return
        now = self._clock()
        tail = self._track(fraction, force, now)
        if self.style == "plain":
            if force or now - self._last >= self.heartbeat_s:
                self._last = now
                self.stream.write(f"[texvis-bake {now - self._t0:7.1f}s] {message}{tail}\n")
                self.stream.flush()
            return
        if not force and now - self._last < self.interval_s:
            return
        self._last = now
        self.stream.write(f"\r\x1b[K[texvis-bake {now - self._t0:6.1f}s] {message}{tail}")
        self.stream.flush()
        self._shown = True

    def done(self) -> None:
        if self.style == "line" and self._shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._shown = False

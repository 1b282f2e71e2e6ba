"""Resource limits of one bake: wall time and memory (``--time-limit``, ``--max-memory``).

A :class:`Budget` is checked at every refinement batch, solver pass and bake stage; crossing a
limit raises :class:`~texvis_bake.errors.LimitError` naming it, so a bake stops early instead of
swapping or running on. Memory is checked two ways: the process's resident size now, and a
prediction from the refiner's element and link counts (bytes per link and per element measured
on the benchmark rooms: 64k polygons, 4.7 M links, 1.5 GiB peak), which bounds those counts
before the arrays that would hold them are built.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

from .errors import LimitError

BYTES_PER_LINK = 320        # link arrays + the refiner's batch temporaries + the gather's copies
BYTES_PER_ELEMENT = 1200    # hierarchy node arrays (vertices, samples, radiosities, children)


_INTERRUPT = threading.Event()


def request_interrupt() -> None:
    """Ask the running bake to stop at its next check (the CLI's SIGINT/SIGTERM handler)."""
    _INTERRUPT.set()


def interrupt_requested() -> bool:
    return _INTERRUPT.is_set()


def physical_memory_mib() -> float | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 20
    except (ValueError, OSError, AttributeError):
        return None


def resident_mib() -> float:
    """The process's resident memory now (Linux /proc; else the peak from getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@dataclass
class Budget:
    """``time_limit_s`` for the whole bake (None: none); ``max_memory_mib`` (None: 85 % of the
    machine's memory)."""
    time_limit_s: float | None = None
    max_memory_mib: float | None = None
    start: float = field(default_factory=time.perf_counter)
    baseline_mib: float = field(default_factory=resident_mib)

    def __post_init__(self):
        if self.max_memory_mib is None:
            phys = physical_memory_mib()
            self.max_memory_mib = 0.85 * phys if phys else None
            self._auto = True
        else:
            self._auto = False

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def check(self, where: str, links: int = 0, elements: int = 0) -> None:
        """Raise LimitError when the time is up or the memory (now, or predicted for ``links``
        links on ``elements`` elements) is over the limit; KeyboardInterrupt when an interrupt
        was requested."""
        if _INTERRUPT.is_set():
            raise KeyboardInterrupt
        if self.time_limit_s is not None and self.elapsed() > self.time_limit_s:
            raise LimitError(f"time limit of {self.time_limit_s:g} s reached while {where} "
                             f"(after {self.elapsed():.1f} s); raise --time-limit or lower --quality")
        if self.max_memory_mib is None:
            return
        rss = resident_mib()
        predicted = self.baseline_mib + (links * BYTES_PER_LINK + elements * BYTES_PER_ELEMENT) / 2 ** 20
        if max(rss, predicted) > self.max_memory_mib:
            what = "the machine's memory (85 %)" if self._auto else "--max-memory"
            raise LimitError(f"memory limit of {self.max_memory_mib:,.0f} MiB ({what}) would be exceeded while "
                             f"{where}: {links:,} links on {elements:,} elements need about {predicted:,.0f} MiB "
                             f"(resident now {rss:,.0f} MiB); raise --max-memory or lower --quality")

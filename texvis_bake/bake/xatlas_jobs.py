"""xatlas calls, in worker processes that can be stopped.

xatlas 0.0.11 misbehaves now and then: several meshes in one atlas segfault at random (see
:func:`object_charts`), and ``Atlas.generate`` has been seen to hang idle (0 % CPU, a deadlock in
its task scheduler) on a mesh it unwrapped fine on the next try. Either would take the bake with
it in-process. So every xatlas call of a bake runs in a spawned worker process (:class:`XatlasWorkers`):
a call that has not answered within its time limit, or whose worker died, is retried once in a
fresh pool, and then raises :class:`~texvis_bake.errors.BakeError`. Chart jobs of many objects
are spread over the workers (xatlas holds the GIL and runs one thread per atlas here, so two
workers unwrap two objects at once).
"""
from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..errors import BakeError

OBJECT_ATLAS_SIDE = 64.0     # texels: the side each object's own chart atlas is scaled to
SECONDS_BASE = 60.0          # time limit of one xatlas call: this plus SECONDS_PER_TRIANGLE each,
SECONDS_PER_TRIANGLE = 5e-3  # 20x the measured 0.25 ms per triangle of chart computation
CHUNK_TRIANGLES = 40_000     # chart jobs are batched to about this many triangles per call
# A worker that uses no CPU for this long is hung (xatlas has been seen to stop idle inside
# Atlas.generate) and is killed at once instead of at its time limit.
IDLE_SECONDS = 15.0
POLL_SECONDS = 1.0


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (Linux /proc), None where unknown."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def object_charts(meshes: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Chart coordinates in meters, (t,3,2) float32 per welded mesh (in this process).

    One xatlas atlas per mesh. All meshes in one atlas (one packing instead of one per object)
    was faster but crashes xatlas 0.0.11 at random: two 12-triangle boxes unwrapped together
    segfaulted within 150-300 repeats, every hard-case scene within 300, while single meshes
    ran 3,000 repeats clean (measured 2026-12-13; a bake could die 1 time in a few hundred).
    Each mesh is scaled so that its charts pack into about ``OBJECT_ATLAS_SIDE``^2 texels: the
    chart step sees the same numbers at any scene scale and the packing stays small; the
    density is divided out.
    """
    import xatlas

    out = []
    for pos, tris in meshes:
        area = float(0.5 * np.linalg.norm(np.cross(pos[tris[:, 1]] - pos[tris[:, 0]],
                                                   pos[tris[:, 2]] - pos[tris[:, 0]]), axis=1).sum())
        density = math.sqrt(2.0 * OBJECT_ATLAS_SIDE ** 2 / max(area, 1e-30))
        atlas = xatlas.Atlas()
        atlas.add_mesh(np.ascontiguousarray(pos * density, dtype=np.float32), np.ascontiguousarray(tris))
        pack = xatlas.PackOptions()
        pack.texels_per_unit = 1.0
        pack.padding = 1
        atlas.generate(pack_options=pack)
        size = np.array([atlas.width, atlas.height], dtype=np.float64)
        vmap, idx, uv = atlas[0]
        # xatlas splits vertices along seams; its index buffer keeps the input triangle order.
        out.append((uv.astype(np.float64) * size / density)[idx].astype(np.float32))
    return out


def pack_charts(charts: list[np.ndarray], texels_per_m: float, padding: int):
    """Pack chart UV meshes ((t,3,2) float32, meters) into one xatlas atlas (in this process):
    (width, height, atlas count, per mesh (t,3,2) float64 texel coordinates / size)."""
    import xatlas

    atlas = xatlas.Atlas()
    for c in charts:
        flat = np.ascontiguousarray(c.reshape(-1, 2), dtype=np.float32)
        atlas.add_uv_mesh(flat, np.arange(len(flat), dtype=np.uint32).reshape(-1, 3))
    pack = xatlas.PackOptions()
    pack.texels_per_unit = texels_per_m
    pack.padding = padding
    pack.bilinear = True
    atlas.generate(pack_options=pack)
    uvs = []
    for m in range(len(charts)):
        vmap, idx, puv = atlas[m]
        uvs.append(puv.astype(np.float64)[idx])
    return int(atlas.width), int(atlas.height), int(atlas.atlas_count), uvs


def _time_limit(triangles: int) -> float:
    return SECONDS_BASE + SECONDS_PER_TRIANGLE * triangles


_CALLS = {"object_charts": object_charts, "pack_charts": pack_charts}


def _worker_main() -> None:
    """``python -m texvis_bake.bake.xatlas_jobs``: one pickled ``(name, args)`` on stdin, the
    pickled result on stdout."""
    name, args = pickle.load(sys.stdin.buffer)
    result = _CALLS[name](*args)
    sys.stdout.buffer.write(pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))
    sys.stdout.buffer.flush()


def worker_command() -> list[str]:
    """The command line of a worker process."""
    return [sys.executable, "-m", "texvis_bake.bake.xatlas_jobs"]


class XatlasWorkers:
    """Runs xatlas calls in worker processes, ``workers`` at once (0: one per CPU, at most 2).
    ``retries`` counts calls that had to be run again; :meth:`close` kills running workers
    (a bake that fails elsewhere does not wait for them)."""

    def __init__(self, workers: int = 0):
        self.workers = max(1, min(workers or (os.cpu_count() or 1), 2))
        self.retries = 0
        self._procs: set = set()
        self._lock = threading.Lock()
        self._closed = False

    def close(self) -> None:
        with self._lock:
            self._closed = True
            for proc in self._procs:
                proc.kill()

    def _call(self, name: str, args: tuple, triangles: int):
        """One call in a fresh interpreter (not multiprocessing: spawning re-imports the
        caller's main module, which a library must not do to its user's script). None when it
        did not answer in time or died."""
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
        with self._lock:
            if self._closed:
                raise BakeError("the xatlas workers were stopped")
            proc = subprocess.Popen(worker_command(), env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    stderr=subprocess.DEVNULL)
            self._procs.add(proc)
        try:
            out = self._wait(proc, pickle.dumps((name, args), protocol=pickle.HIGHEST_PROTOCOL),
                             _time_limit(triangles))
            if out is None:
                proc.kill()
                proc.communicate()
                return None
        finally:
            with self._lock:
                self._procs.discard(proc)
        if proc.returncode != 0 or self._closed:
            return None
        return pickle.loads(out)

    @staticmethod
    def _wait(proc: subprocess.Popen, data: bytes, limit_s: float) -> bytes | None:
        """The worker's output, or None when it passed ``limit_s`` or sat idle (no CPU time
        used) for IDLE_SECONDS."""
        start = time.monotonic()
        last_cpu, last_change = None, start
        first = True
        while True:
            try:
                out, _ = proc.communicate(data if first else None, timeout=POLL_SECONDS)
                return out
            except subprocess.TimeoutExpired:
                first = False
            now = time.monotonic()
            if now - start > limit_s:
                return None
            cpu = _cpu_seconds(proc.pid)
            if cpu is None or cpu != last_cpu:
                last_cpu, last_change = cpu, now
            elif now - last_change > IDLE_SECONDS:
                return None

    def _run(self, calls: list[tuple[str, tuple, int]], what: str) -> list:
        """Results of each ``(name, args, triangles)`` call; one that times out or dies is run
        once more."""
        def attempt(call):
            out = self._call(*call)
            if out is None and not self._closed:
                with self._lock:
                    self.retries += 1
                out = self._call(*call)
            if out is None:
                raise BakeError(f"xatlas did not finish {what} ({call[2]:,} triangles) within "
                                f"{_time_limit(call[2]):.0f} s, twice (hung, idle or crashed)")
            return out

        if len(calls) == 1 or self.workers == 1:
            return [attempt(c) for c in calls]
        with ThreadPoolExecutor(self.workers) as pool:
            return list(pool.map(attempt, calls))

    def charts(self, meshes: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """:func:`object_charts` of every mesh, in batches of about ``CHUNK_TRIANGLES``."""
        batches, cur, cur_t = [], [], 0
        for i, (_, tris) in enumerate(meshes):
            cur.append(i)
            cur_t += len(tris)
            if cur_t >= CHUNK_TRIANGLES:
                batches.append(cur)
                cur, cur_t = [], 0
        if cur:
            batches.append(cur)
        calls = [("object_charts", ([meshes[i] for i in b],), sum(len(meshes[i][1]) for i in b))
                 for b in batches]
        out: list = [None] * len(meshes)
        for b, charts in zip(batches, self._run(calls, "the charts")):
            for i, c in zip(b, charts):
                out[i] = c
        return out

    def pack(self, charts: list[np.ndarray], texels_per_m: float, padding: int):
        """:func:`pack_charts` in a worker."""
        tris = sum(len(c) for c in charts)
        return self._run([("pack_charts", (charts, texels_per_m, padding), tris)], "the packing")[0]


if __name__ == "__main__":
    _worker_main()

"""Where the bakes of a batch run: in this process, in local processes, or on Dask.

Every executor runs :func:`bake_task` (a plain function of plain data, so it pickles to any
worker) and hands back its result dict; the runner does the rest. A task reads its scene and
the files it references where it runs (shared storage, as render farms have) and writes its
outputs with the temp-and-rename rule, so a worker killed mid-bake leaves no output file (a
hidden temporary at most, which the runner removes) and Dask runs the task again elsewhere.
"""
from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from ..config import BakeJob
from ..errors import ConfigError, ReadError, TexvisError

#: Result ``status`` values.
BAKED, FAILED, BAD_INPUT = "baked", "failed", "bad input"


def bake_task(job: BakeJob, provenance: dict) -> dict:
    """Bake one job; never raises for a bake that fails on purpose (a TexvisError): the result
    says so. {'status', 'seconds', 'error' (one line or ''), 'files' (names written beside the
    output), 'worker' (host:pid)}."""
    import dataclasses

    from ..pipeline import _lightmap_paths, run_bake

    t0 = time.perf_counter()
    worker = f"{os.uname().nodename}:{os.getpid()}"
    # The runner decided this output is to be (re)made: replacing it is the point.
    job = dataclasses.replace(job, overwrite=True)
    try:
        run_bake(job, provenance=provenance)
    except (ReadError, ConfigError) as exc:
        return {"status": BAD_INPUT, "seconds": time.perf_counter() - t0, "error": str(exc), "files": [],
                "worker": worker}
    except TexvisError as exc:
        return {"status": FAILED, "seconds": time.perf_counter() - t0, "error": str(exc), "files": [],
                "worker": worker}
    except Exception as exc:                       # a bug: keep the run going, say where
        last = traceback.extract_tb(exc.__traceback__)[-1]
        return {"status": FAILED, "seconds": time.perf_counter() - t0, "files": [], "worker": worker,
                "error": f"{type(exc).__name__}: {exc} ({Path(last.filename).name}:{last.lineno})"}
    out = Path(job.output)
    lightmap, kept = _lightmap_paths(job, out)
    files = [Path(job.report)] + ([lightmap, lightmap.with_suffix(".png")] if kept else [])
    names = [os.path.relpath(f, out.parent) for f in files if f.is_file()]
    return {"status": BAKED, "seconds": time.perf_counter() - t0, "error": "", "files": names, "worker": worker}


Submit = list[tuple[int, BakeJob, dict]]


def run_serial(items: Submit) -> Iterator[tuple[int, dict]]:
    for i, job, prov in items:
        yield i, bake_task(job, prov)


def share_cores(items: Submit, slots: int) -> Submit:
    """The jobs with ray casting on cores / ``slots`` threads where they left it to all cores
    (``slots`` bakes share this machine; the outputs do not depend on it)."""
    import dataclasses

    threads = max(1, (os.cpu_count() or 1) // slots)
    return [(i, job if job.solver.threads else
             dataclasses.replace(job, solver=dataclasses.replace(job.solver, threads=threads)), prov)
            for i, job, prov in items]


def run_processes(items: Submit, jobs: int) -> Iterator[tuple[int, dict]]:
    """``jobs`` local worker processes (spawned: numba and Embree do not survive a fork)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        pending = {}
        for i, job, prov in share_cores(items, jobs):
            pending[pool.submit(bake_task, job, prov)] = i
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                i = pending.pop(f)
                try:
                    yield i, f.result()
                except Exception as exc:           # the worker process died
                    yield i, {"status": FAILED, "seconds": 0.0, "files": [], "worker": "",
                              "error": f"worker process failed: {type(exc).__name__}: {exc}"}


def dask_client(scheduler: str, local_workers: int = 0):
    """A distributed Client: ``local`` starts a LocalCluster of ``local_workers`` worker
    processes (0: two, or one on a one-core machine), each running one bake at a time (a bake is
    itself multi-threaded), else the address of a running scheduler (``tcp://host:8786``)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
    if scheduler == "local":
        workers = local_workers or min(2, os.cpu_count() or 1)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster)
    try:
        return Client(scheduler, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"--scheduler {scheduler}: cannot reach the scheduler ({exc})") from None


def run_dask(items: Submit, client, on_submit: Callable[[int, object], None] | None = None
             ) -> Iterator[tuple[int, dict]]:
    """One Dask task per scene (``pure=False``: a re-run bakes again; ``retries=1`` on top of
    the scheduler re-running tasks whose worker died)."""
    from distributed import as_completed

    futures = {}
    for i, job, prov in items:
        f = client.submit(bake_task, job, prov, key=f"texvis-bake-{i}-{Path(job.output).name}-{time.time_ns()}",
                          pure=False, retries=1)
        futures[f] = i
        if on_submit is not None:
            on_submit(i, f)
    for f in as_completed(list(futures)):
        i = futures[f]
        try:
            yield i, f.result()
        except Exception as exc:                   # KilledWorker after the allowed failures, ...
            yield i, {"status": FAILED, "seconds": 0.0, "files": [], "worker": "",
                      "error": f"Dask task failed: {type(exc).__name__}: {exc}"}

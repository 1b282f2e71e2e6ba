"""``texvis-bake run PIPELINE.toml``: bake every scene of a batch file that is not up to date.

The runner reads the file (:mod:`.spec`), computes each task's bake key (:mod:`.inputs`),
skips the tasks whose outputs the manifest says that key made (:mod:`.manifest`), hands the
rest to an executor (:mod:`.execute`) and records each finished bake. One line per finished
job, a summary table at the end. Exit code: 0 when nothing failed, 2 when any input was bad
(the others still bake), 1 when a bake failed otherwise.
"""
from __future__ import annotations

import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import manifest
from .execute import BAD_INPUT, BAKED, FAILED, dask_client, run_dask, run_processes, run_serial, share_cores
from .inputs import bake_key
from .spec import load_batch

SKIPPED = "skipped"


@dataclass
class JobOutcome:
    scene: str
    output: str
    status: str
    seconds: float = 0.0
    error: str = ""
    worker: str = ""


@dataclass
class RunSummary:
    outcomes: list[JobOutcome] = field(default_factory=list)
    seconds: float = 0.0

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def exit_code(self) -> int:
        if self.count(BAD_INPUT):
            return 2
        return 1 if self.count(FAILED) else 0


def remove_stale_temporaries(output: Path) -> int:
    """Hidden temporaries a killed bake left beside ``output`` (``.{stem}[_part].XXXXXXXX.ext``,
    :func:`texvis_bake.outputs.atomic_path`'s names): removed once the output is made."""
    pat = re.compile(r"^\." + re.escape(output.stem) + r"(_[A-Za-z0-9_]+)?\.[A-Za-z0-9_]{8}\.[A-Za-z0-9]+$")
    n = 0
    if output.parent.is_dir():
        for f in output.parent.iterdir():
            if pat.match(f.name) and f.is_file():
                f.unlink(missing_ok=True)
                n += 1
    return n


def run_batch(path: str | Path, *, jobs: int = 1, scheduler: str | None = None, force: bool = False,
              out=None, client=None) -> RunSummary:
    """Run a batch file. ``jobs`` > 1: local processes (with ``scheduler='local'``: the
    LocalCluster's workers); ``scheduler``: a Dask scheduler address or ``local``; ``client``:
    an existing distributed Client (tests)."""
    t0 = time.perf_counter()
    out = out or sys.stdout
    pipeline = load_batch(path)
    n = len(pipeline.tasks)
    outcomes: dict[int, JobOutcome] = {}
    todo = []
    for i, task in enumerate(pipeline.tasks):
        job = task.job
        key, rec = bake_key(job)
        if not force and manifest.up_to_date(job.output, key):
            outcomes[i] = JobOutcome(job.scene, job.output, SKIPPED)
            print(f"[{len(outcomes)}/{n}] skipped  {_short(job.scene)} (up to date: {key[:12]})", file=out, flush=True)
            continue
        todo.append((i, job, {"key": key, **rec}))
    provenance = {i: prov for i, _, prov in todo}
    own_client = None
    if todo:
        if client is None and scheduler:
            client = own_client = dask_client(scheduler, jobs if jobs > 1 else 0)
            if scheduler == "local":
                todo = share_cores(todo, len(client.scheduler_info()["workers"]))
        if client is not None:
            results = run_dask(todo, client)
        elif jobs > 1:
            results = run_processes(todo, jobs)
        else:
            results = run_serial(todo)
        try:
            for i, res in results:
                job = pipeline.tasks[i].job
                outp = Path(job.output)
                if res["status"] == BAKED:
                    prov = provenance[i]
                    manifest.record(outp, prov["key"], {"scene": job.scene, "texvis_bake": prov["texvis_bake"],
                                                        "inputs": prov["inputs"], "seconds": round(res["seconds"], 3)},
                                    res["files"])
                remove_stale_temporaries(outp)
                o = outcomes[i] = JobOutcome(job.scene, job.output, res["status"], res["seconds"], res["error"],
                                             res["worker"])
                tail = f"  {o.error}" if o.error else ""
                print(f"[{len(outcomes)}/{n}] {o.status:8s} {_short(job.scene)} -> {_short(job.output)} "
                      f"{o.seconds:.1f} s{tail}", file=out, flush=True)
        finally:
            if own_client is not None:
                cluster = getattr(own_client, "cluster", None)
                own_client.close()
                if cluster is not None:
                    cluster.close()
    summary = RunSummary([outcomes[i] for i in sorted(outcomes)])
    summary.seconds = time.perf_counter() - t0
    return summary


def _short(p: str) -> str:
    try:
        return str(Path(p).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def print_summary(summary: RunSummary, out=None) -> None:
    """The table of every job: status, seconds, scene, error."""
    out = out or sys.stdout
    rows = [(o.status, f"{o.seconds:.1f}" if o.status != SKIPPED else "-", _short(o.scene), o.error)
            for o in summary.outcomes]
    w = max([len(r[2]) for r in rows] + [5])
    print(f"\n{'status':9s} {'s':>7s}  {'scene':{w}s}  error", file=out)
    for st, sec, sc, err in rows:
        print(f"{st:9s} {sec:>7s}  {sc:{w}s}  {err}", file=out)
    print(f"{summary.count(BAKED)} baked, {summary.count(SKIPPED)} skipped, "
          f"{summary.count(FAILED) + summary.count(BAD_INPUT)} failed ({summary.count(BAD_INPUT)} bad input) "
          f"in {summary.seconds:.1f} s", file=out)

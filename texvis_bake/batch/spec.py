"""A batch pipeline file (``texvis-bake run PIPELINE.toml``) read into one task per scene.

::

    scenes = ["levels/*.usda", "props/chair.usd"]   # paths or globs, relative to this file
    output = "baked/{stem}.usdc"                    # {stem}, {name}, {parent}: of the scene file
    report = "baked/{stem}_report.json"             # optional (default: beside the output)

    [bake]      # shared by every scene: LightmapOptions (and overwrite)
    [load]      # LoadOptions
    [solver]    # SolverConfig

    [[jobs]]                 # optional: scenes baked with their own overrides
    scenes = ["levels/hero.usda"]
    output = "baked/hero_{stem}.usdc"                # optional: the shared pattern otherwise
    [jobs.solver]
    quality = "high"

A scene named by a ``[[jobs]]`` table takes that table's values over the shared ones (and is not
baked a second time with the shared ones). Unknown keys are a :class:`ConfigError` naming the
file, the key and its line. A glob that matches nothing and a missing path are errors of the
file; two scenes writing one output is an error of the file.
"""
from __future__ import annotations

import dataclasses
import glob
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..config import BakeJob, LightmapOptions, LoadOptions, SolverConfig, build
from ..errors import ConfigError
from ..io import readable_suffixes

TOP_KEYS = ("scenes", "output", "report", "bake", "load", "solver", "jobs")
JOB_KEYS = ("scenes", "output", "report", "bake", "load", "solver")


@dataclass(frozen=True)
class Task:
    """One scene to bake: the job (absolute paths) and where its settings came from."""

    job: BakeJob
    origin: str                  # "shared" or "jobs[i]"


@dataclass
class Pipeline:
    path: Path
    tasks: list[Task] = field(default_factory=list)


def line_of(text: str, table: str, key: str) -> int | None:
    """The 1-based line where ``key`` is set inside ``table`` ("" for the top level, "jobs[2]",
    "jobs[0].solver", "solver"), or where the table itself is opened when ``key`` is a table."""
    want = table.split(".") if table else []
    cur: list[str] = []
    job_index = -1
    header = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")
    assign = re.compile(r"^\s*([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=")
    for n, raw in enumerate(text.splitlines(), start=1):
        m = header.match(raw)
        if m:
            parts = [p.strip().strip("\"'") for p in m.group(2).split(".")]
            if m.group(1) == "[[" and parts == ["jobs"]:
                job_index += 1
            if parts and parts[0] == "jobs" and job_index >= 0:
                parts = [f"jobs[{job_index}]"] + parts[1:]
            if parts == want + [key]:
                return n
            cur = parts
            continue
        a = assign.match(raw)
        if a and cur == want and a.group(1).strip("\"") == key:
            return n
    return None


def _where(path: Path, text: str, table: str, key: str) -> str:
    line = line_of(text, table, key)
    return f"{path}" + (f", line {line}" if line else "")


def _check_keys(path: Path, text: str, table: str, values: dict, known: tuple[str, ...]) -> None:
    for key in values:
        if key not in known:
            label = f"[{table}]" if table else "the top level"
            raise ConfigError(f"{_where(path, text, table, key)}: unknown key {key!r} in {label} "
                              f"(known: {', '.join(known)})")


def _section_keys(path: Path, text: str, table: str, section: dict, cls: type, extra: tuple[str, ...] = ()) -> None:
    known = tuple(f.name for f in dataclasses.fields(cls)) + extra
    _check_keys(path, text, table, section, known)


def _scenes(path: Path, text: str, table: str, value) -> list[Path]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{_where(path, text, table, 'scenes')}: scenes must be a list of paths or globs")
    found: list[Path] = []
    suffixes = set(readable_suffixes())
    for pattern in value:
        full = str(path.parent / pattern)
        if glob.has_magic(pattern):
            hits = [Path(p) for p in sorted(glob.glob(full, recursive=True))
                    if Path(p).suffix.lower() in suffixes and Path(p).is_file()]
            if not hits:
                raise ConfigError(f"{_where(path, text, table, 'scenes')}: {pattern!r} matches no scene file")
            found.extend(hits)
        else:
            p = Path(full)
            if not p.is_file():
                raise ConfigError(f"{_where(path, text, table, 'scenes')}: {pattern!r}: no such file")
            found.append(p)
    return [p.resolve() for p in found]


def expand(pattern: str, scene: Path, base: Path) -> Path:
    """``pattern`` with {stem}, {name}, {parent} of ``scene``, relative to ``base``."""
    try:
        text = pattern.format(stem=scene.stem, name=scene.name, parent=scene.parent.name)
    except (KeyError, IndexError, ValueError) as exc:
        raise ConfigError(f"output pattern {pattern!r}: {exc} (known: {{stem}}, {{name}}, {{parent}})") from None
    return (base / text).resolve()


def _job(path: Path, text: str, table: str, sections: dict, scene: Path, output: str, report: str) -> BakeJob:
    bake = dict(sections.get("bake", {}))
    prefix = f"{table}." if table else ""
    _section_keys(path, text, prefix + "bake", bake, LightmapOptions, ("overwrite",))
    _section_keys(path, text, prefix + "load", sections.get("load", {}), LoadOptions)
    _section_keys(path, text, prefix + "solver", sections.get("solver", {}), SolverConfig)
    overwrite = bake.pop("overwrite", False)
    owner = f"{path} [{table or 'shared'}] {scene.name}"
    out = expand(output, scene, path.parent)
    rep = expand(report, scene, path.parent) if report else out.with_name(f"{out.stem}_report.json")
    job = build(BakeJob, {"scene": str(scene), "output": str(out), "report": str(rep), "overwrite": overwrite,
                          "load": sections.get("load", {}), "solver": sections.get("solver", {})}, owner)
    atlas = build(LightmapOptions, bake, f"{owner} [bake]")
    if atlas.lightmap:
        atlas = dataclasses.replace(atlas, lightmap=str(expand(atlas.lightmap, scene, path.parent)))
    return dataclasses.replace(job, atlas=atlas)


def _merge(shared: dict, own: dict) -> dict:
    return {s: {**shared.get(s, {}), **own.get(s, {})} for s in ("bake", "load", "solver")}


def load_batch(path: str | Path) -> Pipeline:
    """Read a batch pipeline file into its tasks (in file order: shared scenes, then each
    ``[[jobs]]`` table's)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except FileNotFoundError:
        raise ConfigError(f"{path}: pipeline file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    _check_keys(path, text, "", data, TOP_KEYS)
    shared = {s: data.get(s, {}) for s in ("bake", "load", "solver")}
    for s, v in shared.items():
        if not isinstance(v, dict):
            raise ConfigError(f"{_where(path, text, '', s)}: [{s}] must be a table")
    tables = data.get("jobs", [])
    if not isinstance(tables, list):
        raise ConfigError(f"{_where(path, text, '', 'jobs')}: jobs must be [[jobs]] tables")
    if "scenes" not in data and not tables:
        raise ConfigError(f"{path}: no scenes (a top-level scenes = [...] or [[jobs]] tables)")
    own: dict[Path, tuple[str, dict, str, str]] = {}
    for i, t in enumerate(tables):
        table = f"jobs[{i}]"
        _check_keys(path, text, table, t, JOB_KEYS)
        if "scenes" not in t:
            raise ConfigError(f"{_where(path, text, '', 'jobs')}: [[jobs]] table {i} has no scenes")
        output = t.get("output", data.get("output"))
        if not output:
            raise ConfigError(f"{path}: [[jobs]] table {i}: no output pattern (here or at the top level)")
        for scene in _scenes(path, text, table, t["scenes"]):
            own[scene] = (table, _merge(shared, t), output, t.get("report", data.get("report", "")))
    pipeline = Pipeline(path.resolve())
    if "scenes" in data:
        if not data.get("output"):
            raise ConfigError(f"{path}: scenes without an output pattern (output = \"baked/{{stem}}.usdc\")")
        for scene in _scenes(path, text, "", data["scenes"]):
            if scene not in own:
                pipeline.tasks.append(Task(_job(path, text, "", shared, scene, data["output"],
                                                data.get("report", "")), "shared"))
    for scene, (table, sections, output, report) in own.items():
        pipeline.tasks.append(Task(_job(path, text, table, sections, scene, output, report), table))
    seen: dict[str, str] = {}
    for t in pipeline.tasks:
        for p in (t.job.output, t.job.report):
            if p in seen:
                raise ConfigError(f"{path}: {seen[p]} and {t.job.scene} would both write {p} "
                                  "(give the output pattern a {stem})")
            seen[p] = t.job.scene
    return pipeline

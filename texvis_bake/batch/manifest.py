"""The manifest beside batch outputs: which bake key made each output.

``texvis-manifest.json`` in an output's folder maps the output's file name to the key of the
bake that wrote it (:func:`.inputs.bake_key`), the record the key was made from and the other
files that bake wrote (lightmap, report). An output is up to date when it and those files exist
and its entry holds the key the job has now. Only the process running the batch writes it
(workers bake; the runner records), atomically, so a killed run leaves the previous manifest.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..outputs import atomic_path

NAME = "texvis-manifest.json"
FORMAT = 1


def _path(output: Path) -> Path:
    return output.parent / NAME


def read(folder: Path) -> dict:
    f = folder / NAME
    try:
        data = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        return {}
    return data.get("outputs", {})


def entry(output: str | Path) -> dict | None:
    output = Path(output)
    return read(output.parent).get(output.name)


def up_to_date(output: str | Path, key: str) -> bool:
    e = entry(output)
    if not e or e.get("key") != key:
        return False
    folder = Path(output).parent
    return all((folder / name).is_file() for name in [Path(output).name] + e.get("files", []))


def record(output: str | Path, key: str, info: dict, files: list[str]) -> None:
    """Set the entry of ``output`` (``files``: names in its folder it wrote besides itself)."""
    output = Path(output)
    outputs = read(output.parent)
    outputs[output.name] = {"key": key, **info, "files": sorted(files)}
    with atomic_path(_path(output), overwrite=True) as tmp:
        tmp.write_text(json.dumps({"format": FORMAT, "outputs": outputs}, indent=1, sort_keys=True) + "\n",
                       encoding="utf-8")

"""The files a scene is made of, and the content hash that says whether its bake is up to date.

A scene's dependencies are the scene file and every file it references: for USD the layers it
composes (sublayers, references, payloads, recursively) and the assets they name (textures),
as ``UsdUtils.ComputeAllDependencies`` finds them; for glTF its external buffers and images; for
OBJ its material libraries and their maps. The bake key hashes their contents (SHA-256), their
paths relative to the scene's folder, the resolved bake parameters and the texvis-bake version:
a changed texture or sublayer changes the key of exactly the scenes that use it.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shlex
from pathlib import Path

from .. import __version__
from ..config import BakeJob

CHUNK = 1 << 20


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _usd(scene: Path) -> tuple[list[Path], list[str]]:
    from pxr import Sdf, UsdUtils

    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(scene)))
    files = [Path(layer.realPath) for layer in layers if layer.realPath] + [Path(a) for a in assets]
    return files, [str(u) for u in unresolved]


def _gltf(scene: Path) -> tuple[list[Path], list[str]]:
    from urllib.parse import unquote

    raw = scene.read_bytes()
    if raw[:4] == b"glTF":                       # GLB: the JSON chunk follows the 12-byte header
        length = int.from_bytes(raw[12:16], "little")
        doc = json.loads(raw[20:20 + length])
    else:
        doc = json.loads(raw)
    files, missing = [scene], []
    for item in doc.get("buffers", []) + doc.get("images", []):
        uri = item.get("uri")
        if not uri or uri.startswith("data:"):
            continue
        p = scene.parent / unquote(uri)
        (files if p.is_file() else missing).append(p if p.is_file() else str(p))
    return files, missing


def _obj(scene: Path) -> tuple[list[Path], list[str]]:
    files, missing = [scene], []
    for raw in scene.read_text(encoding="utf-8", errors="replace").splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line.startswith("mtllib"):
            continue
        for lib in shlex.split(line[6:]):
            mtl = scene.parent / lib
            if not mtl.is_file():
                missing.append(str(mtl))
                continue
            files.append(mtl)
            for mraw in mtl.read_text(encoding="utf-8", errors="replace").splitlines():
                mline = mraw.split("#", 1)[0].strip()
                key = mline.split(maxsplit=1)[0] if mline else ""
                if key.startswith("map_") or key in ("bump", "disp", "decal", "refl", "norm"):
                    tex = mtl.parent / shlex.split(mline)[-1]
                    (files if tex.is_file() else missing).append(tex if tex.is_file() else str(tex))
    return files, missing


def dependencies(scene: str | Path) -> tuple[list[Path], list[str]]:
    """(files the scene is made of, absolute and without repeats, the scene first; references
    that did not resolve). Unreadable scenes give just themselves: the bake reports why."""
    scene = Path(scene).resolve()
    suffix = scene.suffix.lower()
    try:
        if suffix in (".usd", ".usda", ".usdc", ".usdz"):
            files, missing = _usd(scene)
        elif suffix in (".gltf", ".glb"):
            files, missing = _gltf(scene)
        elif suffix == ".obj":
            files, missing = _obj(scene)
        else:
            files, missing = [scene], []
    except (OSError, ValueError, RuntimeError):
        files, missing = [scene], []
    out, seen = [], set()
    for f in [scene] + [Path(p).resolve() for p in files]:
        if f not in seen and f.is_file():
            seen.add(f)
            out.append(f)
    return out, sorted(set(missing))


def parameters(job: BakeJob) -> dict:
    """The job's settings that shape its outputs (paths left out: they name, not make, them)."""
    d = dataclasses.asdict(job)
    for k in ("scene", "output", "report", "overwrite"):
        d.pop(k, None)
    d["atlas"].pop("lightmap", None)
    d["solver"].pop("threads", None)        # how many cores, not what they compute
    d["output_suffix"] = Path(job.output).suffix.lower()
    return d


def bake_key(job: BakeJob) -> tuple[str, dict]:
    """(hex SHA-256 key, the record it was made from: version, parameters, input hashes)."""
    scene = Path(job.scene).resolve()
    files, missing = dependencies(scene)
    inputs = {os.path.relpath(f, scene.parent): file_sha256(f) for f in files}
    record = {"texvis_bake": __version__, "parameters": parameters(job), "inputs": inputs, "missing": missing}
    text = json.dumps(record, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest(), record

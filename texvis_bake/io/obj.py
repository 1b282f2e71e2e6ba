"""Wavefront OBJ + MTL: read into a Scene.

Objects are split at ``o`` and ``g`` statements; ``usemtl`` picks the material of following faces.
MTL: ``Kd`` (diffuse reflectance, times the mean of ``map_Kd`` when present), ``Ke`` (emitted
radiance; exitance = pi * Ke), ``map_d`` (an alpha cut-out at 0.5; ``d`` < 1 alone is translucency,
baked opaque). OBJ has no units: meters unless ``LoadOptions.meters_per_unit``.
Surfaces are single-sided (front = counter-clockwise) unless ``double_sided='always'``.
"""
from __future__ import annotations

import shlex
from pathlib import Path

import numpy as np

from .. import radiometry
from ..config import LoadOptions
from ..errors import ReadError
from ..scene import Scene, SceneBuilder, Texture
from . import register
from .polygons import fan_triangulate
from .textures import cutout_from_texture, texture_channel, texture_mean_rgb, texture_mean_rgb_where

MAP_D_CUTOFF = 0.5     # map_d has no threshold of its own; renderers cut at half


def _floats(parts: list[str], n: int, path: Path, lineno: int) -> list[float]:
    try:
        vals = [float(x) for x in parts[:n]]
    except ValueError:
        raise ReadError(path, f"malformed number in {' '.join(parts)!r}", f"line {lineno}") from None
    if len(vals) < n:
        raise ReadError(path, f"expected {n} numbers, got {len(vals)}", f"line {lineno}")
    return vals


def read_mtl(path: Path, obj_path: Path) -> dict[str, dict]:
    """Materials of an MTL file: name -> {'Kd': (3,), 'Ke': (3,), 'map_Kd': path or None,
    'd': dissolve (1 opaque), 'map_d': path or None}."""
    if not path.is_file():
        raise ReadError(obj_path, f"material library not found: {path}", "mtllib")
    mats: dict[str, dict] = {}
    cur = None
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        raise ReadError(path, "material library is not a text file") from None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, *rest = line.split()
        if key == "newmtl":
            cur = mats.setdefault(" ".join(rest), {"Kd": np.array([0.8, 0.8, 0.8]),
                                                    "Ke": np.zeros(3), "map_Kd": None, "d": 1.0, "map_d": None})
        elif cur is None:
            continue
        elif key in ("Kd", "Ke"):
            v = _floats(rest, 1, path, lineno)
            vals = _floats(rest, 3, path, lineno) if len(rest) >= 3 else v * 3
            cur[key] = np.array(vals, dtype=np.float64)
            if not np.all(np.isfinite(cur[key])):
                raise ReadError(path, f"non-finite {key}", f"line {lineno}")
        elif key in ("map_Kd", "map_d") and rest:
            # Options (-s, -o, ...) precede the file name; the name is the last token.
            cur[key] = (path.parent / shlex.split(line)[-1]).resolve()
        elif key == "d" and rest:
            cur["d"] = _floats(rest, 1, path, lineno)[0]
    return mats


def read_obj(path: Path, options: LoadOptions) -> Scene:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError:
        try:
            text = path.read_bytes().decode("latin-1")
        except Exception:  # pragma: no cover - latin-1 decodes anything
            raise ReadError(path, "not a text OBJ file") from None
    if "\x00" in text:
        raise ReadError(path, "not a text OBJ file (binary data)")
    b = SceneBuilder(str(path))
    mpu = float(options.meters_per_unit or 1.0)
    b.meters_per_unit = mpu
    b.up_axis = "Y"
    if options.meters_per_unit is None:
        b.note(str(path), "OBJ has no units: coordinates read as meters")
    verts: list[list[float]] = []
    texcoords: list[list[float]] = []
    bad_vt: list[int] = []
    materials: dict[str, dict] = {}
    groups: list[tuple[str, list[list[int]], list[str], list[list[int]]]] = []  # + texcoord indices
    cur_name = path.stem
    cur_faces: list[list[int]] = []
    cur_uvs: list[list[int]] = []
    cur_mats: list[str] = []
    cur_mtl = ""

    def flush():
        if cur_faces:
            groups.append((cur_name, list(cur_faces), list(cur_mats), list(cur_uvs)))

    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        key, _, rest = line.replace("\t", " ").partition(" ")
        if key == "v":
            verts.append(_floats(rest.split(), 3, path, lineno))
        elif key == "vt":
            texcoords.append(_floats((rest.split() + ["0"])[:2], 2, path, lineno))
        elif key == "f":
            idx, tidx = [], []
            for tok in rest.split():
                parts = tok.split("/")
                s = parts[0]
                t = parts[1] if len(parts) > 1 and parts[1] else None
                if t is not None:
                    try:
                        ti = int(t)
                    except ValueError:
                        raise ReadError(path, f"malformed texture index {tok!r}", f"line {lineno}") from None
                    ti = ti - 1 if ti > 0 else len(texcoords) + ti
                    if 0 <= ti < len(texcoords):
                        tidx.append(ti)
                    elif not bad_vt:
                        # Texture coordinates do not change the lighting: the face is kept without them.
                        bad_vt.append(lineno)
                        b.note(f"line {lineno}", f"texture index {tok} out of range (1..{len(texcoords)}): "
                               "faces with such indices have no texture coordinates")
                try:
                    i = int(s)
                except ValueError:
                    raise ReadError(path, f"malformed face index {tok!r}", f"line {lineno}") from None
                i = i - 1 if i > 0 else len(verts) + i
                if i < 0 or i >= len(verts) or s in ("0", "-0"):
                    raise ReadError(path, f"face index {tok} out of range (1..{len(verts)})",
                                    f"line {lineno}")
                idx.append(i)
            if len(idx) >= 3:
                cur_faces.append(idx)
                cur_uvs.append(tidx if len(tidx) == len(idx) else [])
                cur_mats.append(cur_mtl)
        elif key in ("o", "g"):
            flush()
            cur_faces, cur_mats, cur_uvs = [], [], []
            cur_name = rest.strip() or f"{path.stem}_{len(groups)}"
        elif key == "usemtl":
            cur_mtl = rest.strip()
        elif key == "mtllib":
            for lib in shlex.split(rest):
                materials.update(read_mtl((path.parent / lib), path))
    flush()
    if not groups:
        raise ReadError(path, "no faces found")
    positions = np.asarray(verts, dtype=np.float64) * mpu
    if not np.all(np.isfinite(positions)):
        bad = int(np.nonzero(~np.all(np.isfinite(positions), axis=1))[0][0]) + 1
        raise ReadError(path, "non-finite (NaN or infinite) vertex coordinates", f"vertex {bad}")

    def material_index(name: str) -> int:
        m = materials.get(name)
        if m is None:
            if name:
                b.note(name, "material not found in any mtllib; default reflectance used")
            return b.material(name or "<default>", np.full(3, options.default_reflectance))
        rho = m["Kd"]
        texture = None
        cutout = None
        if m["map_d"] is not None:
            # map_d: a cut-out at 0.5 (its alpha channel, else its first), as renderers read it.
            channel = "a" if texture_channel(m["map_d"], "a", scene_file=path, element=f"material {name}").min() < 1 else "r"
            cutout = cutout_from_texture(m["map_d"], channel, MAP_D_CUTOFF, scene_file=path,
                                         element=f"material {name}", factor=float(m["d"]))
        elif m["d"] < 1:
            b.translucent_material(name, float(m["d"]))
        if m["map_Kd"] is not None:
            rho = rho * (texture_mean_rgb_where(m["map_Kd"], cutout.present, scene_file=path, element=f"material {name}")
                         if cutout is not None else
                         texture_mean_rgb(m["map_Kd"], scene_file=path, element=f"material {name}"))
            texture = Texture(m["map_Kd"].name, m["map_Kd"].read_bytes(), "sRGB")
        return b.material(name, rho, radiometry.exitance_from_radiance(m["Ke"]), albedo_texture=texture,
                          albedo_factor=m["Kd"], cutout=cutout)

    double = options.double_sided == "always"
    uv_table = np.asarray(texcoords, dtype=np.float64).reshape(-1, 2)
    for name, faces, fmats, fuvs in groups:
        counts = np.array([len(f) for f in faces])
        flat = np.concatenate([np.asarray(f, dtype=np.int64) for f in faces])
        tris, face = fan_triangulate(counts, flat)
        uv0 = None
        if any(fuvs):
            # Faces without vt get NaN corners (no texture coordinates there).
            flat_t = np.concatenate([np.asarray(t if t else [-1] * len(f), dtype=np.int64)
                                     for f, t in zip(faces, fuvs)])
            ct, _ = fan_triangulate(counts, flat_t)
            uv0 = np.where((ct >= 0)[..., None], uv_table[np.maximum(ct, 0)], np.nan)
        used, local = np.unique(tris, return_inverse=True)
        mat_of_face = np.array([material_index(m) for m in fmats], dtype=np.int32)
        emissive = bool(np.any(b.material_exitance_of(mat_of_face) > 0))
        b.add_mesh(name, positions[used], local.reshape(-1, 3), mat_of_face[face],
                   source_faces=face, double_sided=double, is_light=emissive, uv0=uv0)
    return b.build(options.coincident)


register((".obj",), "OBJ", reader=read_obj)

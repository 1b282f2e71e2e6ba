"""One lightmap atlas for the whole scene (xatlas), with charts cached by mesh content.

Two steps, because xatlas's chart computation is the slow part (about 3 s per 20k triangles here)
and depends only on geometry:

1. **Charts** per object: xatlas cuts and flattens the object's welded mesh; the chart UVs are
   kept in meters (xatlas packs them at a known texel density, which is divided out). They are
   cached on disk under ``$XDG_CACHE_HOME/texvis-bake/charts/`` by a hash of the object's vertex
   positions and triangles, so a re-bake with new lighting does not re-unwrap. Each uncached
   object gets its own small xatlas atlas (several meshes in one atlas crash xatlas at random,
   see :func:`object_charts`). (xatlas runs single-threaded here and holds the GIL; worker
   processes were measured slower at 70k triangles.)
2. **Packing**: all charts of all objects go to one xatlas atlas as UV meshes at the requested
   texel density; when they would not fit the maximum size, the density is lowered until they do.

The result, :class:`Atlas`, is plain data: per-triangle-corner UVs of every scene triangle.
"""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cache import cache_root
from ..errors import BakeError

CHARTS_VERSION = 3           # bump when the chart computation changes (invalidates the cache)


@dataclass
class Atlas:
    """``uv`` (t,3,2) float64: for every scene triangle's three corners, the lightmap coordinate
    in [0,1]^2 (origin at the image's top-left texel corner, v downwards, like image rows);
    ``width``/``height`` texels; ``texels_per_m`` the density actually used; ``padding`` texels
    between charts."""
    uv: np.ndarray
    width: int
    height: int
    texels_per_m: float
    padding: int
    charts_cached: int = 0
    charts_computed: int = 0

    def uv_texels(self) -> np.ndarray:
        """(t,3,2) corners in texel units (x right, y down)."""
        return self.uv * np.array([self.width, self.height], dtype=np.float64)


def cache_dir() -> Path:
    return cache_root() / "charts"


def _weld(positions: np.ndarray, triangles: np.ndarray):
    """The object's own vertex array and its triangles re-indexed into it."""
    used, inv = np.unique(triangles.reshape(-1), return_inverse=True)
    return positions[used], inv.reshape(-1, 3).astype(np.uint32)


def _key(pos: np.ndarray, tris: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update(f"charts-v{CHARTS_VERSION}".encode())
    h.update(np.ascontiguousarray(pos, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(tris, dtype=np.uint32).tobytes())
    return h.hexdigest()[:32]


OBJECT_ATLAS_SIDE = 64.0     # texels: the side each object's own chart atlas is scaled to


def object_charts(meshes: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Chart coordinates in meters, (t,3,2) float32 per welded mesh.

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


def _all_charts(scene, threads: int) -> tuple[list[np.ndarray], list[np.ndarray], int, int]:
    """Per object: (scene triangle ids, chart UVs in meters); and cache hit/miss counts."""
    tri_ids, jobs, keys, charts = [], [], [], []
    for o in range(len(scene.object_names)):
        ids = np.nonzero(scene.tri_object == o)[0]
        if len(ids) == 0:
            continue
        pos, tris = _weld(scene.positions, scene.triangles[ids])
        tri_ids.append(ids)
        jobs.append((pos, tris))
        keys.append(_key(pos, tris))
    root = cache_dir()
    missing = []
    for i, k in enumerate(keys):
        f = root / f"{k}.npy"
        try:
            c = np.load(f)
            charts.append(c if c.shape == (len(tri_ids[i]), 3, 2) else None)
        except (OSError, ValueError):
            charts.append(None)
        if charts[-1] is None:
            missing.append(i)
    for i, c in zip(missing, object_charts([jobs[i] for i in missing])):
        charts[i] = c
    del threads                   # single process on purpose (see the module docstring)
    for i in missing:
        try:
            root.mkdir(parents=True, exist_ok=True)
            tmp = root / f".{keys[i]}.{os.getpid()}.npy"
            np.save(tmp, charts[i])
            os.replace(tmp, root / f"{keys[i]}.npy")
        except OSError:
            pass          # a read-only cache only costs time
    return tri_ids, charts, len(keys) - len(missing), len(missing)


def _uv_area(c: np.ndarray) -> float:
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    return float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def build_atlas(scene, texels_per_m: float, max_size: int = 4096, padding: int = 2,
                threads: int = 0, tri_mask: np.ndarray | None = None) -> Atlas:
    """Charts for every object (cached), packed into one atlas of at most ``max_size`` texels a
    side at ``texels_per_m`` (lowered when needed). ``tri_mask`` (t,) bool limits which
    triangles get texels (others get UV 0)."""
    import xatlas

    threads = threads or (os.cpu_count() or 1)
    tri_ids, charts, hits, misses = _all_charts(scene, threads)
    uv = np.zeros((scene.n_triangles, 3, 2))
    parts = []
    for ids, c in zip(tri_ids, charts):
        keep = np.ones(len(ids), bool) if tri_mask is None else tri_mask[ids]
        if np.any(keep):
            parts.append((ids[keep], c[keep]))
    if not parts:
        return Atlas(uv, 1, 1, texels_per_m, padding, hits, misses)
    chart_area = sum(_uv_area(c) for _, c in parts)
    # Charts fill about half of a packed atlas: start at a density that can fit.
    density = min(texels_per_m, math.sqrt(0.5 * max_size ** 2 / max(chart_area, 1e-12)))
    for _ in range(12):
        atlas = xatlas.Atlas()
        for _, c in parts:
            flat = c.reshape(-1, 2).astype(np.float32)
            atlas.add_uv_mesh(flat, np.arange(len(flat), dtype=np.uint32).reshape(-1, 3))
        pack = xatlas.PackOptions()
        pack.texels_per_unit = density
        pack.padding = padding
        pack.bilinear = True
        atlas.generate(pack_options=pack)
        # xatlas grows one atlas as needed (a fixed ``resolution`` would force that size).
        if atlas.atlas_count == 1 and atlas.width <= max_size and atlas.height <= max_size:
            break
        density *= 0.9 * max_size / max(atlas.width, atlas.height, max_size + 1)
    else:
        raise BakeError(f"the charts do not fit one {max_size}^2 atlas")
    w, h = int(atlas.width), int(atlas.height)
    for m, (ids, _) in enumerate(parts):
        vmap, idx, puv = atlas[m]
        uv[ids] = puv.astype(np.float64)[idx]
    return Atlas(uv, w, h, density, padding, hits, misses)


def atlas_from_uvs(scene, texels_per_m: float, max_size: int = 4096, padding: int = 2,
                   tri_mask: np.ndarray | None = None) -> Atlas:
    """An atlas from the input's own second UV set (``scene.corner_uv1``, st convention): its
    side gives ``texels_per_m`` on average over the masked triangles (at most ``max_size``).
    The layout is the user's: it must lie in [0,1]^2 and charts must not overlap."""
    mask = np.ones(scene.n_triangles, bool) if tri_mask is None else tri_mask
    uv1 = scene.corner_uv1
    if uv1 is None or np.isnan(uv1[mask]).any():
        objs = sorted({scene.object_names[o] for o in np.unique(scene.tri_object[mask])} if uv1 is None else
                      {scene.object_names[o] for o in np.unique(scene.tri_object[mask & np.isnan(uv1).any(axis=(1, 2))])})
        raise BakeError(f"--reuse-uv: no second UV set (st1 / TEXCOORD_1) on {', '.join(objs[:3])}"
                        + (f" and {len(objs) - 3} more" if len(objs) > 3 else ""))
    m = uv1[mask]
    if m.min() < -1e-6 or m.max() > 1 + 1e-6:
        raise BakeError(f"--reuse-uv: the second UV set leaves [0,1] (range {m.min():.3g}..{m.max():.3g})")
    uv_area = _uv_area(m)
    world = float(scene.triangle_areas()[mask].sum())
    side = math.sqrt(world / max(uv_area, 1e-12)) * texels_per_m
    side = int(min(max(4 * math.ceil(side / 4), 16), max_size))
    uv = np.nan_to_num(uv1) * np.array([1.0, -1.0]) + np.array([0.0, 1.0])     # st -> image v down
    return Atlas(np.clip(uv, 0.0, 1.0), side, side, side * math.sqrt(uv_area / max(world, 1e-12)), padding)

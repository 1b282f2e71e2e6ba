"""One lightmap atlas for the whole scene (xatlas), with charts cached by mesh content.

Two steps, because xatlas's chart computation is the slow part (about 3 s per 20k triangles here)
and depends only on geometry:

1. **Charts** per object: xatlas cuts and flattens the object's welded mesh; the chart UVs are
   kept in meters (xatlas packs them at a known texel density, which is divided out). They are
   cached on disk under ``$XDG_CACHE_HOME/texvis-bake/charts/`` by a hash of the object's vertex
   positions and triangles, so a re-bake with new lighting does not re-unwrap. Each uncached
   object gets its own small xatlas atlas (several meshes in one atlas crash xatlas at random,
   see :func:`object_charts`). Every xatlas call runs in a worker process
   (:mod:`.xatlas_jobs`): two at once, and one that hangs or crashes is run again.
2. **Density per object**: an object narrower than ``min_texels_across`` texels at the base
   density (a baluster, a handle, a pipe) gets a higher density, up to that many texels across
   its width; with the automatic density the base density is lowered to pay for it, so the atlas
   keeps its texel count (:func:`object_densities`). The report lists objects left under-sampled.
3. **Packing**: all charts of all objects go to one xatlas atlas as UV meshes at the base
   texel density; when they would not fit the maximum size, the density is lowered until they do.

The result, :class:`Atlas`, is plain data: per-triangle-corner UVs of every scene triangle.
"""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass, field
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..cache import cache_root
from ..errors import BakeError
from .sides import SIDES_BACK_ONLY, SIDES_BOTH, SIDES_FRONT_ONLY
from .xatlas_jobs import XatlasWorkers, object_charts  # noqa: F401  (object_charts: re-exported)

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
    charts: dict = field(default_factory=dict)
    # Two-sided layout (:mod:`.sides`): ``sides`` (t,) int8 ``SIDES_*`` per triangle (None: every
    # triangle shares one texel set); ``uv_second`` (t,3,2) the second chart of ``SIDES_BOTH``
    # triangles (the back side; zeros elsewhere); ``black_uv`` (2,) the centre of a black
    # 2x2-texel chart that dark sides read.
    sides: np.ndarray | None = None
    uv_second: np.ndarray | None = None
    black_uv: np.ndarray | None = None

    def uv_texels(self) -> np.ndarray:
        """(t,3,2) corners in texel units (x right, y down)."""
        return self.uv * np.array([self.width, self.height], dtype=np.float64)

    def render_uv(self, back: bool) -> np.ndarray:
        """(t,3,2) the lightmap coordinates a renderer reads on each triangle's front (or, with
        ``back``, its back): the first chart, the second chart or the black texel."""
        if self.sides is None:
            return self.uv
        uv = self.uv.copy()
        if back:
            both = self.sides == SIDES_BOTH
            uv[both] = self.uv_second[both]
            dark = self.sides == SIDES_FRONT_ONLY
        else:
            dark = self.sides == SIDES_BACK_ONLY
        if self.black_uv is not None:
            uv[dark] = self.black_uv
        return uv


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


class ChartJob:
    """The charts of every object of ``scene`` (cached ones read at once, the others computed
    by ``workers`` xatlas worker processes in the background from the moment it is made: a bake
    starts it after loading, so the unwrap overlaps the solve). :meth:`result` waits for them
    and caches the new ones; :meth:`close` stops the workers."""

    def __init__(self, scene, workers: int = 0):
        self.tri_ids, jobs, self._keys, self._charts = [], [], [], []
        for o in range(len(scene.object_names)):
            ids = np.nonzero(scene.tri_object == o)[0]
            if len(ids) == 0:
                continue
            pos, tris = _weld(scene.positions, scene.triangles[ids])
            self.tri_ids.append(ids)
            jobs.append((pos, tris))
            self._keys.append(_key(pos, tris))
        root = cache_dir()
        self._missing = []
        for i, k in enumerate(self._keys):
            try:
                c = np.load(root / f"{k}.npy")
                self._charts.append(c if c.shape == (len(self.tri_ids[i]), 3, 2) else None)
            except (OSError, ValueError):
                self._charts.append(None)
            if self._charts[-1] is None:
                self._missing.append(i)
        self.workers = XatlasWorkers(workers)
        self._pool = ThreadPoolExecutor(1)
        todo = [jobs[i] for i in self._missing]
        self._future = self._pool.submit(self.workers.charts, todo) if todo else None
        self._pool.shutdown(wait=False)

    def close(self) -> None:
        self.workers.close()

    def result(self) -> tuple[list[np.ndarray], list[np.ndarray], int, int]:
        """Per object (scene triangle ids, chart UVs in meters); cache hits and misses."""
        if self._future is not None:
            for i, c in zip(self._missing, self._future.result()):
                self._charts[i] = c
            self._future = None
            root = cache_dir()
            for i in self._missing:
                try:
                    root.mkdir(parents=True, exist_ok=True)
                    tmp = root / f".{self._keys[i]}.{os.getpid()}.npy"
                    np.save(tmp, self._charts[i])
                    os.replace(tmp, root / f"{self._keys[i]}.npy")
                except OSError:
                    pass          # a read-only cache only costs time
        n = len(self._keys)
        return self.tri_ids, self._charts, n - len(self._missing), len(self._missing)


def _uv_area(c: np.ndarray) -> float:
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    return float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def object_shapes(scene, tri_ids: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per object (a list of its triangle ids): surface area (m^2) and width (m), the middle
    extent of the box with the same area-weighted second moments as its surface (a rod's or
    pipe's diameter x 1.2, a panel's shorter side; a thin sheet's thickness does not count).
    Chart shapes would not do: xatlas cuts a bevelled sofa into hundreds of 1 cm strips."""
    n = len(tri_ids)
    obj = np.concatenate([np.full(len(ids), k) for k, ids in enumerate(tri_ids)])
    every = np.concatenate(tri_ids)
    v = scene.positions[scene.triangles[every]]                     # (t,3,3)
    area = scene.triangle_areas()[every]
    a_o = np.bincount(obj, area, n)
    safe = np.maximum(a_o, 1e-300)
    centre = np.stack([np.bincount(obj, area * v[:, :, k].mean(axis=1), n) for k in range(3)], axis=1) / safe[:, None]
    v = v - centre[obj][:, None, :]
    s = v.sum(axis=1)
    # Second moments of a triangle about the origin: A/12 (sum_i v_i v_i^T + s s^T).
    m2 = (area[:, None, None] / 12.0) * (np.einsum("tij,tik->tjk", v, v) + np.einsum("tj,tk->tjk", s, s))
    cov = np.zeros((n, 3, 3))
    for j in range(3):
        for k in range(3):
            cov[:, j, k] = np.bincount(obj, m2[:, j, k], n) / safe
    lam = np.linalg.eigvalsh(cov)                                     # ascending
    return a_o, np.sqrt(12.0 * np.maximum(lam[:, 1], 0.0))


BOOST_MAX_TEXELS = 4096.0    # a raised object grows to at most this many texels
BOOST_SHARE_MAX = 0.5        # boosted charts take at most this share of an automatic budget
BOOST_FACTOR_MAX = 256.0     # and at most this many times the base density


def _texel_side(area: np.ndarray, width: np.ndarray, density: float, min_across: float) -> np.ndarray:
    """Texels per meter each object gets at base ``density``: at least ``min_across`` texels
    across its width, unless that would make it larger than ``BOOST_MAX_TEXELS`` or raise its
    density more than ``BOOST_FACTOR_MAX`` times."""
    want = min_across / np.maximum(width, 1e-300)
    cap = np.minimum(np.sqrt(BOOST_MAX_TEXELS / np.maximum(area, 1e-300)), BOOST_FACTOR_MAX * density)
    return np.maximum(np.minimum(want, cap), density)


def object_densities(area: np.ndarray, width: np.ndarray, density: float, min_across: float,
                     keep_budget: bool) -> tuple[np.ndarray, float, float]:
    """Per object texels per meter, the base density and the texels-across minimum reached.
    With ``keep_budget`` (automatic density) the atlas keeps the texel count it would have at
    ``density`` without raised objects: the base density is lowered to pay for them, by
    at most a factor sqrt(1 - ``BOOST_SHARE_MAX``), and the minimum is lowered where even that
    does not pay for it."""
    if min_across <= 0 or len(area) == 0:
        return np.full(len(area), density), density, 0.0
    if not keep_budget:
        return _texel_side(area, width, density, min_across), density, min_across
    budget = density ** 2 * area.sum()

    def texels(d, m):
        return float((area * _texel_side(area, width, d, m) ** 2).sum())

    lo = density * math.sqrt(1.0 - BOOST_SHARE_MAX)
    m = min_across
    if texels(lo, m) > budget:            # the minimum itself does not fit: lower it
        m_lo, m_hi = 0.0, m
        for _ in range(40):
            mid = 0.5 * (m_lo + m_hi)
            m_lo, m_hi = (mid, m_hi) if texels(lo, mid) <= budget else (m_lo, mid)
        m = m_lo
        base = lo
    else:
        d_lo, d_hi = lo, density
        for _ in range(40):
            mid = 0.5 * (d_lo + d_hi)
            d_lo, d_hi = (mid, d_hi) if texels(mid, m) <= budget else (d_lo, mid)
        base = d_lo
    return _texel_side(area, width, base, m), base, m


def build_atlas(scene, texels_per_m: float, max_size: int = 4096, padding: int = 2,
                threads: int = 0, tri_mask: np.ndarray | None = None, min_texels_across: float = 0.0,
                keep_budget: bool = False, charts: ChartJob | None = None,
                sides: np.ndarray | None = None) -> Atlas:
    """Charts for every object (cached), packed into one atlas of at most ``max_size`` texels a
    side at ``texels_per_m`` (lowered when needed). ``tri_mask`` (t,) bool limits which
    triangles get texels (others get UV 0). Objects narrower than ``min_texels_across`` texels
    get a higher density (see :func:`object_densities`; ``keep_budget`` for an automatic
    density). ``charts``: a :class:`ChartJob` started earlier (else one is run now).
    ``sides`` (t,) int8 (:mod:`.sides`): ``SIDES_BOTH`` triangles get a second copy of their
    charts, and a black texel is packed when a side is dark."""
    job = charts or ChartJob(scene, threads)
    tri_ids, charts_m, hits, misses = job.result()
    workers = job.workers
    uv = np.zeros((scene.n_triangles, 3, 2))
    parts, objects = [], []
    for ids, c in zip(tri_ids, charts_m):
        keep = np.ones(len(ids), bool) if tri_mask is None else tri_mask[ids]
        if np.any(keep):
            parts.append((ids[keep], c[keep]))
            objects.append(int(scene.tri_object[ids[0]]))
    if not parts:
        return Atlas(uv, 1, 1, texels_per_m, padding, hits, misses)
    area, width = object_shapes(scene, [ids for ids, _ in parts])
    # The second charts (back sides lit too) count as area of their object.
    second = [np.zeros(len(ids), bool) if sides is None else sides[ids] == SIDES_BOTH for ids, _ in parts]
    tri_area = scene.triangle_areas()
    area_packed = area + np.array([float(tri_area[ids[s]].sum()) for s, (ids, _) in zip(second, parts)])
    side, base, reached = object_densities(area_packed, width, texels_per_m, min_texels_across, keep_budget)
    # Charts in meters scaled by the object's density over the base density.
    scaled = [(c * (side[k] / base)).astype(np.float32) for k, (_, c) in enumerate(parts)]
    scaled += [scaled[k][s] for k, s in enumerate(second) if s.any()]
    black = sides is not None and bool(np.isin(sides, (SIDES_FRONT_ONLY, SIDES_BACK_ONLY)).any())
    chart_area = sum(_uv_area(c) for c in scaled)
    # Charts fill about half of a packed atlas: start at a density that can fit.
    density = min(base, math.sqrt(0.5 * max_size ** 2 / max(chart_area, 1e-12)))
    for _ in range(12):
        extra = [_black_chart(density)] if black else []
        w, h, count, puv = workers.pack(scaled + extra, density, padding)
        # xatlas grows one atlas as needed (a fixed ``resolution`` would force that size).
        if count == 1 and w <= max_size and h <= max_size:
            break
        density *= 0.9 * max_size / max(w, h, max_size + 1)
    else:
        raise BakeError(f"the charts do not fit one {max_size}^2 atlas")
    for (ids, _), p in zip(parts, puv):
        uv[ids] = p
    uv_second = black_uv = None
    if sides is not None:
        uv_second = np.zeros_like(uv)
        more = iter(puv[len(parts):])
        for (ids, _), s in zip(parts, second):
            if s.any():
                uv_second[ids[s]] = next(more)
        if black:
            black_uv = puv[-1].reshape(-1, 2).mean(axis=0)
    across = width * side * (density / base)
    stats = _density_report(scene, objects, area, across, side > base * (1 + 1e-9), min_texels_across,
                            reached * density / base)
    stats["xatlas_retries"] = workers.retries
    return Atlas(uv, w, h, density, padding, hits, misses, stats,
                 sides=None if sides is None else sides.astype(np.int8), uv_second=uv_second, black_uv=black_uv)


def _black_chart(texels_per_m: float) -> np.ndarray:
    """(2,3,2) float32: a square two texels a side (meters at ``texels_per_m``), the chart of
    the black texel that dark sides read (its centre is the corner of four black texels)."""
    a = 2.0 / texels_per_m
    return np.array([[[0, 0], [a, 0], [a, a]], [[0, 0], [a, a], [0, a]]], dtype=np.float32)


UNDER_SAMPLED_LISTED = 10


def _density_report(scene, objects: list[int], area: np.ndarray, across: np.ndarray, raised: np.ndarray,
                    min_across: float, reached: float) -> dict:
    """The report's view of the density per object: how many were raised, and the objects
    left under the minimum texels across (or under 1 when the minimum is off)."""
    want = min_across if min_across > 0 else 1.0
    under = np.nonzero(across < want * (1 - 1e-6))[0]
    under = under[np.argsort(across[under])]
    return {"objects": len(objects), "min_texels_across": float(min_across),
            "min_texels_across_reached": float(min(reached, min_across)),
            "texels_across_p10_p50": [float(np.percentile(across, 10)), float(np.percentile(across, 50))],
            "objects_raised": int(raised.sum()),
            "area_share_raised": float(area[raised].sum() / max(area.sum(), 1e-300)),
            "under_sampled_objects": int(len(under)),
            "under_sampled": [{"object": scene.object_names[objects[k]], "texels_across": float(across[k])}
                              for k in under[:UNDER_SAMPLED_LISTED]]}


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

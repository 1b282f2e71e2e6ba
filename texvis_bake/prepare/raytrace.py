"""The one Embree scene builder: every ray of the solver and of the reference estimator goes here.

Embree (embreex) works in float32, so the scene is shifted to its bounding-box centre before the
conversion: precision then follows the scene's size, not its distance from the origin. Rays are
cast in large arrays, split across a thread pool (embreex releases the GIL).

Alpha cut-outs (:class:`~texvis_bake.scene.Cutout`) are honoured here, so every visibility user
sees them: cut-out triangles live in a second Embree scene; a ray that meets one is continued past
it (from just beyond the hit) while the texel it hits is cut away, up to ``MAX_CUTOUT_LAYERS``
layers (deeper stacks count as blocked). embreex has no intersection filter callbacks; the
restarted rays are batched like any others.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

_CHUNK = 1 << 16
MAX_CUTOUT_LAYERS = 64


@dataclass
class AlphaMasks:
    """The cut-out triangles of a scene, for the ray scene.

    ``tri_mask`` (t,) int32: each scene triangle's mask (-1: opaque); ``corner_uv`` (t,3,2)
    float32 ``st`` coordinates (NaN: none, read as present); ``texels`` (sum h*w,) uint8 the masks
    row after row (row 0 the image's top, 1 = present), mask k at ``offset[k]`` with ``width[k]``,
    ``height[k]``.
    """

    tri_mask: np.ndarray
    corner_uv: np.ndarray
    texels: np.ndarray
    offset: np.ndarray
    width: np.ndarray
    height: np.ndarray

    @classmethod
    def of_scene(cls, scene) -> "AlphaMasks | None":
        """The scene's cut-outs, or None when it has none."""
        cut = scene.tri_cutout()
        if not cut.any():
            return None
        index = np.full(max(len(scene.material_cutout), int(scene.tri_material.max()) + 1), -1, dtype=np.int32)
        texels, offset, width, height = [], [], [], []
        at = 0
        for m, c in enumerate(scene.material_cutout):
            if c is None:
                continue
            index[m] = len(offset)
            present = np.ascontiguousarray(c.present, dtype=np.uint8)
            texels.append(present.reshape(-1))
            offset.append(at)
            height.append(present.shape[0])
            width.append(present.shape[1])
            at += present.size
        uv = (np.full((scene.n_triangles, 3, 2), np.nan, np.float32) if scene.corner_uv0 is None
              else scene.corner_uv0.astype(np.float32))
        return cls(index[scene.tri_material], uv, np.concatenate(texels), np.asarray(offset, np.int64),
                   np.asarray(width, np.int32), np.asarray(height, np.int32))

    def present(self, tri: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(k,) bool: whether the surface exists at barycentric (u, v) (Embree's: the point
        (1-u-v) p0 + u p1 + v p2) of scene triangles ``tri`` (k,) (opaque triangles: True)."""
        return _present(np.asarray(tri, np.int64), np.asarray(u, np.float32), np.asarray(v, np.float32),
                        self.tri_mask, self.corner_uv, self.texels, self.offset, self.width, self.height)


@njit(cache=True, parallel=True)
def _present(tri, u, v, tri_mask, corner_uv, texels, offset, width, height):
    n = tri.shape[0]
    out = np.ones(n, dtype=np.bool_)
    for i in prange(n):
        t = tri[i]
        if t < 0:
            continue
        m = tri_mask[t]
        if m < 0:
            continue
        b0 = 1.0 - u[i] - v[i]
        s = b0 * corner_uv[t, 0, 0] + u[i] * corner_uv[t, 1, 0] + v[i] * corner_uv[t, 2, 0]
        q = b0 * corner_uv[t, 0, 1] + u[i] * corner_uv[t, 1, 1] + v[i] * corner_uv[t, 2, 1]
        out[i] = mask_present(texels, offset[m], width[m], height[m], s, q)
    return out


@njit(cache=True)
def mask_present(texels, offset, w, h, s, q):
    """Whether the w x h mask at ``offset`` of ``texels`` is present at ``st`` (s, q): the
    nearest texel, repeated outside [0,1], row 0 at q = 1; no coordinates (NaN): present."""
    if w * h == 1:
        return texels[offset] != 0
    if not (np.isfinite(s) and np.isfinite(q)):
        return True
    s -= np.floor(s)
    q -= np.floor(q)
    col = min(int(s * w), w - 1)
    row = min(int((1.0 - q) * h), h - 1)
    return texels[offset + row * w + col] != 0


class RayScene:
    """Triangles for ray casting.

    ``triangles_m`` (t,3,3) float64 world positions in meters. ``epsilon_m`` is the offset used to
    leave and approach surfaces (relative to the scene size, so it scales with the scene).
    ``alpha``: the scene's cut-outs (:meth:`AlphaMasks.of_scene`), or None. Counters:
    ``rays_cast`` (Embree rays, restarts included), ``cutout_rays`` (queries that met a cut-out
    triangle), ``cutout_rays_passed`` (of those, the ones the alpha test let through where a solid
    surface would have stopped them).
    """

    def __init__(self, triangles_m: np.ndarray, threads: int = 0, alpha: AlphaMasks | None = None):
        import embreex.mesh_construction as mc
        import embreex.rtcore_scene as rs

        tri = np.asarray(triangles_m, dtype=np.float64).reshape(-1, 3, 3)
        if len(tri):
            lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
        else:
            lo = hi = np.zeros(3)
        self.shift = 0.5 * (lo + hi)
        self.diagonal_m = float(np.linalg.norm(hi - lo)) or 1.0
        self.epsilon_m = 1e-5 * self.diagonal_m
        self.n_triangles = len(tri)
        self.alpha = alpha
        cut = np.zeros(len(tri), dtype=bool) if alpha is None else alpha.tri_mask >= 0
        # Scene-triangle index of each Embree primitive (None: the identity).
        self._opaque_ids = None if not cut.any() else np.nonzero(~cut)[0]
        self._cut_ids = np.nonzero(cut)[0]
        self._scene = rs.EmbreeScene()
        self._n_opaque = int((~cut).sum())
        if self._n_opaque:
            mc.TriangleMesh(self._scene, (tri[~cut] - self.shift).astype(np.float32))
        self._cut_scene = None
        if len(self._cut_ids):
            self._cut_scene = rs.EmbreeScene()
            mc.TriangleMesh(self._cut_scene, (tri[cut] - self.shift).astype(np.float32))
        self.threads = threads or (os.cpu_count() or 1)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.rays_cast = 0
        self.cutout_rays = 0
        self.cutout_rays_passed = 0
        # Sky portals (prepare.portals.PortalSources): they stop only the rays asked to stop there.
        self.portals = None

    @classmethod
    def for_scene(cls, scene, threads: int = 0) -> "RayScene":
        """The ray scene of a :class:`~texvis_bake.scene.Scene`, its cut-outs included."""
        return cls(scene.triangle_vertices(), threads=threads, alpha=AlphaMasks.of_scene(scene))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None

    def _run(self, origins: np.ndarray, dirs: np.ndarray, dists: np.ndarray, query: str,
             shifted: bool = False, cut: bool = False):
        """Embree on the opaque triangles (``cut``: on the cut-out ones); primIDs are Embree's."""
        n = len(origins)
        self.rays_cast += n
        o = np.asarray(origins, dtype=np.float32) if shifted else (origins - self.shift).astype(np.float32)
        d = dirs.astype(np.float32, copy=False)
        t = dists.astype(np.float32, copy=False)
        scene = self._cut_scene if cut else self._scene
        if (cut and scene is None) or (not cut and self._n_opaque == 0):
            if query == "OCCLUDED":
                return np.full(n, -1, dtype=np.int32)
            return {"primID": np.full(n, -1, np.int32), "tfar": t, "u": np.zeros(n, np.float32),
                    "v": np.zeros(n, np.float32)}

        def call(sl):
            if query == "OCCLUDED":
                return scene.run(o[sl], d[sl], dists=t[sl], query="OCCLUDED")
            return scene.run(o[sl], d[sl], dists=t[sl], output=1)

        slices = [slice(i, min(i + _CHUNK, n)) for i in range(0, n, _CHUNK)]
        if self._pool is not None and len(slices) > 1:
            parts = list(self._pool.map(call, slices))
        else:
            parts = [call(s) for s in slices]
        if query == "OCCLUDED":
            return np.concatenate(parts) if parts else np.zeros(0, np.int32)
        if not parts:
            return {"primID": np.zeros(0, np.int32), "tfar": np.zeros(0, np.float32),
                    "u": np.zeros(0, np.float32), "v": np.zeros(0, np.float32)}
        return {k: np.concatenate([p[k] for p in parts]) for k in ("primID", "tfar", "u", "v")}

    def _first_cutout_hit(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray, occlusion: bool):
        """First *present* cut-out hit along shifted float32 rays ``o``/``d`` (k,3) within
        ``tmax`` (k,): (scene triangle (k,) int64, -1 for none; distance; u; v) float64."""
        k = len(o)
        tri = np.full(k, -1, dtype=np.int64)
        dist = np.asarray(tmax, dtype=np.float64).copy()
        uu = np.zeros(k)
        vv = np.zeros(k)
        if self._cut_scene is None or k == 0:
            return tri, dist, uu, vv
        start = np.zeros(k)
        rows = np.arange(k)
        o64, d64 = o.astype(np.float64), d.astype(np.float64)
        met = np.zeros(k, dtype=bool)
        passed = np.zeros(k, dtype=bool)
        for _ in range(MAX_CUTOUT_LAYERS):
            if not len(rows):
                break
            org = o64[rows] + start[rows, None] * d64[rows]
            left = np.maximum(dist[rows] - start[rows], 0.0)
            res = self._run(org.astype(np.float32), d[rows], left.astype(np.float32), "INTERSECT",
                            shifted=True, cut=True)
            hit = res["primID"] != -1
            met[rows[hit]] = True
            g = self._cut_ids[res["primID"][hit]]
            ok = self.alpha.present(g, res["u"][hit], res["v"][hit])
            h_rows = rows[hit]
            done = h_rows[ok]
            tri[done] = g[ok]
            dist[done] = start[done] + res["tfar"][hit][ok]
            uu[done] = res["u"][hit][ok]
            vv[done] = res["v"][hit][ok]
            through = h_rows[~ok]
            passed[through] = True
            start[through] += res["tfar"][hit][~ok].astype(np.float64) + self.epsilon_m
            rows = through
        if len(rows):          # a deeper stack of cut-away texels: taken as a hit
            tri[rows] = self._cut_ids[0]
            dist[rows] = start[rows]
        self.cutout_rays += int(met.sum())
        self.cutout_rays_passed += int((passed & (tri < 0)).sum()) if occlusion else int(passed.sum())
        return tri, dist, uu, vv

    def _occluded_shifted(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(k,) bool for shifted float32 segments: the opaque scene, then the cut-outs."""
        blocked = self._run(o, d, t, "OCCLUDED", shifted=True) != -1
        if self._cut_scene is not None:
            rest = np.nonzero(~blocked)[0]
            if len(rest):
                tri = self._first_cutout_hit(o[rest], d[rest], t[rest], occlusion=True)[0]
                blocked[rest] = tri >= 0
        return blocked

    def occluded_where(self, origins: np.ndarray, targets: np.ndarray, mask: np.ndarray,
                       stop_at_portals: np.ndarray | None = None) -> np.ndarray:
        """(k,) bool: for rows with ``mask``, whether something lies strictly between origin and
        target; other rows False. Avoids copying the unmasked rows. Rows with ``stop_at_portals``
        (k,) bool count as blocked also where they cross a sky portal (rays toward sky cells)."""
        o, d, t, idx = _compact_segments(origins, targets, mask, self.shift, self.epsilon_m)
        out = np.zeros(len(origins), dtype=bool)
        if len(idx):
            out[idx] = self._occluded_shifted(o, d, t)
        return self._stopped_at_portals(out, origins, targets, mask & stop_at_portals
                                        if stop_at_portals is not None else None)

    def occluded(self, origins: np.ndarray, targets: np.ndarray,
                 stop_at_portals: np.ndarray | None = None) -> np.ndarray:
        """(k,) bool: something lies strictly between each origin and target (endpoints excluded
        by ``epsilon_m``); ``stop_at_portals`` as in :meth:`occluded_where`."""
        o, d, t, ok = _segments(origins, targets, self.shift, self.epsilon_m)
        out = np.zeros(len(origins), dtype=bool)
        if not np.any(ok):
            return out
        if ok.all():             # the usual case: no copies of the rays
            out = self._occluded_shifted(o, d, t)
        else:
            out[ok] = self._occluded_shifted(o[ok], d[ok], t[ok])
        return self._stopped_at_portals(out, origins, targets, stop_at_portals)

    def _stopped_at_portals(self, blocked: np.ndarray, origins, targets, rows: np.ndarray | None) -> np.ndarray:
        if rows is None or self.portals is None or not len(self.portals):
            return blocked
        sel = np.nonzero(rows & ~blocked)[0]
        if len(sel):
            blocked[sel] = self.portals.crossed(origins[sel], targets[sel])
        return blocked

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, tmax: np.ndarray | float | None = None):
        """First hits: (triangle (k,) int64, -1 for none; distance (k,) float64; u, v (k,) float64)."""
        n = len(origins)
        if tmax is None:
            tmax = np.full(n, 1e30)
        tmax = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))
        res = self._run(origins, dirs, tmax, "INTERSECT")
        prim = res["primID"].astype(np.int64)
        dist = res["tfar"].astype(np.float64)
        u, v = res["u"].astype(np.float64), res["v"].astype(np.float64)
        if self._opaque_ids is not None:
            hit = prim >= 0
            prim[hit] = self._opaque_ids[prim[hit]]
        if self._cut_scene is not None:
            o = (origins - self.shift).astype(np.float32)
            d = np.asarray(dirs, dtype=np.float32)
            ctri, cdist, cu, cv = self._first_cutout_hit(o, d, np.where(prim >= 0, dist, tmax), occlusion=False)
            nearer = ctri >= 0
            prim[nearer], dist[nearer], u[nearer], v[nearer] = ctri[nearer], cdist[nearer], cu[nearer], cv[nearer]
        return prim, dist, u, v


@njit(cache=True, parallel=True)
def _segments(origins, targets, shift, eps):
    """float32 shifted origins, unit directions and lengths (less eps) of segments, and which
    are long enough to test."""
    n = origins.shape[0]
    o = np.empty((n, 3), dtype=np.float32)
    d = np.empty((n, 3), dtype=np.float32)
    t = np.empty(n, dtype=np.float32)
    ok = np.zeros(n, dtype=np.bool_)
    for i in prange(n):
        dx = targets[i, 0] - origins[i, 0]
        dy = targets[i, 1] - origins[i, 1]
        dz = targets[i, 2] - origins[i, 2]
        ln = np.sqrt(dx * dx + dy * dy + dz * dz)
        o[i, 0] = origins[i, 0] - shift[0]
        o[i, 1] = origins[i, 1] - shift[1]
        o[i, 2] = origins[i, 2] - shift[2]
        if ln > 2.0 * eps:
            ok[i] = True
            d[i, 0] = dx / ln
            d[i, 1] = dy / ln
            d[i, 2] = dz / ln
            t[i] = ln - eps
        else:
            d[i, 0] = 0.0
            d[i, 1] = 0.0
            d[i, 2] = 1.0
            t[i] = 0.0
    return o, d, t, ok


@njit(cache=True)
def _compact_segments(origins, targets, mask, shift, eps):
    """Like _segments for the masked rows long enough to test, compacted; with their indices."""
    n = origins.shape[0]
    m = 0
    for i in range(n):
        if mask[i]:
            m += 1
    o = np.empty((m, 3), dtype=np.float32)
    d = np.empty((m, 3), dtype=np.float32)
    t = np.empty(m, dtype=np.float32)
    idx = np.empty(m, dtype=np.int64)
    k = 0
    for i in range(n):
        if not mask[i]:
            continue
        dx = targets[i, 0] - origins[i, 0]
        dy = targets[i, 1] - origins[i, 1]
        dz = targets[i, 2] - origins[i, 2]
        ln = np.sqrt(dx * dx + dy * dy + dz * dz)
        if ln <= 2.0 * eps:
            continue
        o[k, 0] = origins[i, 0] - shift[0]
        o[k, 1] = origins[i, 1] - shift[1]
        o[k, 2] = origins[i, 2] - shift[2]
        d[k, 0] = dx / ln
        d[k, 1] = dy / ln
        d[k, 2] = dz / ln
        t[k] = ln - eps
        idx[k] = i
        k += 1
    return o[:k], d[:k], t[:k], idx[:k]


@njit(cache=True)
def tangent_frame(nx, ny, nz):
    """Two unit vectors (t1, t2) completing the unit vector n to a right-handed frame."""
    if abs(nx) < 0.9:
        ax, ay, az = 1.0, 0.0, 0.0
    else:
        ax, ay, az = 0.0, 1.0, 0.0
    t1x, t1y, t1z = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax
    ln = np.sqrt(t1x * t1x + t1y * t1y + t1z * t1z)
    t1x, t1y, t1z = t1x / ln, t1y / ln, t1z / ln
    return t1x, t1y, t1z, ny * t1z - nz * t1y, nz * t1x - nx * t1z, nx * t1y - ny * t1x


@njit(cache=True, parallel=True)
def hemisphere_rays(verts, nverts, normal, leaves, side, jitter, eps):
    """Origins and directions (k*side^2, 3) of cosine-distributed rays, stratified side x side
    in direction, leaving each polygon ``leaves[i]`` of ``verts`` (m,4,3) / ``nverts`` (m,) /
    ``normal`` (m,3) from jittered points (``jitter`` (k, side^2, 4) in [0,1)), ``eps`` m off it."""
    k = leaves.shape[0]
    m = side * side
    origins = np.empty((k * m, 3))
    dirs = np.empty((k * m, 3))
    for i in prange(k):
        e = leaves[i]
        nx, ny, nz = normal[e, 0], normal[e, 1], normal[e, 2]
        t1x, t1y, t1z, t2x, t2y, t2z = tangent_frame(nx, ny, nz)
        v = verts[e]
        for j in range(m):
            u1 = (j // side + jitter[i, j, 0]) / side
            u2 = (j % side + jitter[i, j, 1]) / side
            r = np.sqrt(u1)
            c, sn = r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2)
            z = np.sqrt(max(1.0 - u1, 0.0))
            row = i * m + j
            dirs[row, 0] = c * t1x + sn * t2x + z * nx
            dirs[row, 1] = c * t1y + sn * t2y + z * ny
            dirs[row, 2] = c * t1z + sn * t2z + z * nz
            a, b = jitter[i, j, 2], jitter[i, j, 3]
            for d in range(3):
                if nverts[e] == 3:
                    sa = np.sqrt(a)
                    x = (1 - sa) * v[0, d] + sa * (1 - b) * v[1, d] + sa * b * v[2, d]
                else:
                    x = ((1 - a) * (1 - b) * v[0, d] + a * (1 - b) * v[1, d] + a * b * v[2, d]
                         + (1 - a) * b * v[3, d])
                origins[row, d] = x + eps * normal[e, d]
    return origins, dirs

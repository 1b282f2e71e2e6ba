"""The one Embree scene builder: every ray of the solver and of the reference estimator goes here.

Embree (embreex) works in float32, so the scene is shifted to its bounding-box centre before the
conversion: precision then follows the scene's size, not its distance from the origin. Rays are
cast in large arrays, split across a thread pool (embreex releases the GIL).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit, prange

_CHUNK = 1 << 16


class RayScene:
    """Triangles for ray casting.

    ``triangles_m`` (t,3,3) float64 world positions in meters. ``epsilon_m`` is the offset used to
    leave and approach surfaces (relative to the scene size, so it scales with the scene).
    """

    def __init__(self, triangles_m: np.ndarray, threads: int = 0):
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
        self._scene = rs.EmbreeScene()
        if len(tri):
            mc.TriangleMesh(self._scene, (tri - self.shift).astype(np.float32))
        self.threads = threads or (os.cpu_count() or 1)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.rays_cast = 0

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None

    def _run(self, origins: np.ndarray, dirs: np.ndarray, dists: np.ndarray, query: str,
             shifted: bool = False):
        n = len(origins)
        self.rays_cast += n
        o = np.asarray(origins, dtype=np.float32) if shifted else (origins - self.shift).astype(np.float32)
        d = dirs.astype(np.float32, copy=False)
        t = dists.astype(np.float32, copy=False)
        if self.n_triangles == 0:
            if query == "OCCLUDED":
                return np.full(n, -1, dtype=np.int32)
            return {"primID": np.full(n, -1, np.int32), "tfar": t, "u": np.zeros(n, np.float32),
                    "v": np.zeros(n, np.float32)}

        def call(sl):
            if query == "OCCLUDED":
                return self._scene.run(o[sl], d[sl], dists=t[sl], query="OCCLUDED")
            return self._scene.run(o[sl], d[sl], dists=t[sl], output=1)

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

    def occluded_where(self, origins: np.ndarray, targets: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(k,) bool: for rows with ``mask``, whether something lies strictly between origin and
        target; other rows False. Avoids copying the unmasked rows."""
        o, d, t, idx = _compact_segments(origins, targets, mask, self.shift, self.epsilon_m)
        out = np.zeros(len(origins), dtype=bool)
        if len(idx):
            out[idx] = self._run(o, d, t, "OCCLUDED", shifted=True) != -1
        return out

    def occluded(self, origins: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(k,) bool: something lies strictly between each origin and target (endpoints excluded
        by ``epsilon_m``)."""
        o, d, t, ok = _segments(origins, targets, self.shift, self.epsilon_m)
        out = np.zeros(len(origins), dtype=bool)
        if not np.any(ok):
            return out
        if ok.all():             # the usual case: no copies of the rays
            return self._run(o, d, t, "OCCLUDED", shifted=True) != -1
        res = self._run(o[ok], d[ok], t[ok], "OCCLUDED", shifted=True)
        out[ok] = res != -1
        return out

    def intersect(self, origins: np.ndarray, dirs: np.ndarray, tmax: np.ndarray | float | None = None):
        """First hits: (triangle (k,) int64, -1 for none; distance (k,) float64; u, v (k,) float64)."""
        n = len(origins)
        if tmax is None:
            tmax = np.full(n, 1e30)
        tmax = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))
        res = self._run(origins, dirs, tmax, "INTERSECT")
        return (res["primID"].astype(np.int64), res["tfar"].astype(np.float64),
                res["u"].astype(np.float64), res["v"].astype(np.float64))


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

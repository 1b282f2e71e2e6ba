"""Reference estimator: unbiased Monte Carlo radiosity at given surface points.

Diffuse path tracing on the same Embree scene and the same Scene arrays the solver reads, with
next-event estimation on emitting triangles (chosen half by power, half by power over squared
distance among the nearest, see ``_pick_emitters``), on directional lights and on the skies'
true maps (:mod:`texvis_bake.sky_sampling`), cosine-weighted continuation and Russian roulette. Seeded: the same call gives
the same numbers.

For a point x on a Lambertian surface, B(x) = M(x) + rho(x) H(x) with H the irradiance;
H = sum over path vertices v_i of T_i * H_direct(v_i), T_0 = 1, T_i+1 = T_i rho(v_i+1).
Single-sided surfaces absorb light arriving at their back and emit only from their front;
double-sided ones reflect (and emit) on both sides.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .prepare.raytrace import RayScene
from .scene import Scene
from .sky_sampling import SkySampler, sky_irradiance
from .sky_sampling import tangent_frames as _frame


@dataclass
class ReferenceResult:
    """radiosity (k,3) W/m^2 and its standard error (k,3) (from the per-sample spread)."""

    radiosity: np.ndarray
    stderr: np.ndarray
    samples: int


class ReferenceEstimator:
    """Monte Carlo radiosity for one scene (reuses one ray scene across calls)."""

    NEAR = 32

    def __init__(self, scene: Scene, rays: RayScene | None = None):
        self.scene = scene
        self.rays = rays or RayScene.for_scene(scene)
        self.tri_v = scene.triangle_vertices()
        self.tri_n = scene.triangle_normals()
        self.tri_area = scene.triangle_areas()
        self.tri_rho = scene.tri_reflectance()
        self.tri_m = scene.tri_exitance()
        self.tri_double = scene.tri_double_sided
        power = self.tri_area * self.tri_m.max(axis=1) * np.where(self.tri_double, 2.0, 1.0)
        self.emitters = np.nonzero(power > 0)[0]
        p = power[self.emitters]
        self.emit_cdf = np.cumsum(p) / p.sum() if len(p) else np.zeros(0)
        self.emit_pdf = p / p.sum() if len(p) else np.zeros(0)
        self.emit_power = p
        self.emit_centroid = self.tri_v[self.emitters].mean(axis=1) if len(p) else np.zeros((0, 3))
        self.emit_area_floor = self.tri_area[self.emitters] if len(p) else np.zeros(0)
        self._emit_tree = None
        self.dirl = scene.directional
        self.skies = [SkySampler(s) for s in scene.skies]

    def point_on_triangles(self, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        return np.einsum("ij,ijk->ik", bary, self.tri_v[tri])

    def _pick_emitters(self, x: np.ndarray, n: np.ndarray, u: np.ndarray):
        """Emitter triangle for each point and its selection probability.

        With many emitters (a ceiling full of lights), choosing by power alone rarely picks the
        few near ones that dominate: the estimate stays unbiased but its noise explodes. So half
        of the choices go by power / max(d^2, area) among the ``NEAR`` nearest emitters in front
        of the point, half by power alone (which keeps every emitter possible: unbiased).
        """
        m = len(self.emitters)
        if m <= self.NEAR:
            j = np.minimum(np.searchsorted(self.emit_cdf, u, side="right"), m - 1)
            return j, self.emit_pdf[j]
        if self._emit_tree is None:
            from scipy.spatial import cKDTree

            self._emit_tree = cKDTree(self.emit_centroid)
        _, near = self._emit_tree.query(x, k=self.NEAR)                    # (k,NEAR)
        d = self.emit_centroid[near] - x[:, None, :]
        d2 = np.einsum("kni,kni->kn", d, d)
        front = np.einsum("kni,ki->kn", d, n) > 0
        w = np.where(front, self.emit_power[near] / np.maximum(d2, self.emit_area_floor[near]), 0.0)
        tot = w.sum(axis=1)
        use_near = (u < 0.5) & (tot > 0)
        uu = np.where(u < 0.5, 2 * u, 2 * u - 1)
        # Global (power) choice.
        j = np.minimum(np.searchsorted(self.emit_cdf, uu, side="right"), m - 1)
        # Near choice.
        cdf = np.cumsum(w, axis=1)
        k_near = np.minimum((cdf < (uu * tot)[:, None]).sum(axis=1), self.NEAR - 1)
        j = np.where(use_near, near[np.arange(len(x)), k_near], j)
        # Probability of the chosen emitter under the mixture.
        p_near = np.zeros(len(x))
        match = near == j[:, None]
        has = tot > 0
        p_near[has] = (w[has] * match[has]).sum(axis=1) / tot[has]
        p = np.where(has, 0.5 * p_near + 0.5 * self.emit_pdf[j], self.emit_pdf[j])
        return j, p

    def _direct(self, x: np.ndarray, n: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One-sample estimate of direct irradiance H_direct (k,3) at points x with normals n."""
        k = len(x)
        h = np.zeros((k, 3))
        eps = self.rays.epsilon_m
        if len(self.emitters):
            u = rng.random((k, 3))
            j, p_sel = self._pick_emitters(x, n, u[:, 0])
            t = self.emitters[j]
            su = np.sqrt(u[:, 1])
            b = np.stack([1 - su, su * (1 - u[:, 2]), su * u[:, 2]], axis=1)
            y = self.point_on_triangles(t, b)
            ny = self.tri_n[t]
            d = y - x
            dist2 = np.einsum("ij,ij->i", d, d)
            dist = np.sqrt(np.maximum(dist2, 1e-300))
            w = d / dist[:, None]
            cos_x = np.einsum("ij,ij->i", w, n)
            cos_y = -np.einsum("ij,ij->i", w, ny)
            cos_y = np.where(self.tri_double[t], np.abs(cos_y), cos_y)
            ok = (cos_x > 0) & (cos_y > 0) & (dist2 > (4 * eps) ** 2)
            if np.any(ok):
                side = np.sign(np.einsum("ij,ij->i", -w[ok], ny[ok]))[:, None]
                blocked = self.rays.occluded(x[ok] + eps * n[ok], y[ok] + eps * side * ny[ok])
                okk = np.nonzero(ok)[0][~blocked]
                pdf_area = p_sel[okk] / self.tri_area[t[okk]]
                g = cos_x[okk] * cos_y[okk] / dist2[okk]
                h[okk] = (self.tri_m[t[okk]] / math.pi) * (g / pdf_area)[:, None]
        for li in range(len(self.dirl)):
            d = -self.dirl.direction[li]
            ang = self.dirl.half_angle_rad[li]
            dirs = np.repeat(d[None], k, axis=0)
            if ang > 0:
                t1, t2 = _frame(dirs)
                u = rng.random((k, 2))
                cos_t = 1 - u[:, 0] * (1 - math.cos(ang))
                sin_t = np.sqrt(np.maximum(0.0, 1 - cos_t ** 2))
                ph = 2 * math.pi * u[:, 1]
                dirs = (cos_t[:, None] * dirs + sin_t[:, None] * (np.cos(ph)[:, None] * t1
                                                                  + np.sin(ph)[:, None] * t2))
            cos_x = np.einsum("ij,ij->i", dirs, n)
            ok = cos_x > 0
            if np.any(ok):
                o = x[ok] + eps * n[ok]
                blocked = self.rays.occluded(o, o + dirs[ok] * (4 * self.rays.diagonal_m))
                okk = np.nonzero(ok)[0][~blocked]
                # E_perp spread uniformly over the cone's solid angle: the estimate of
                # int L cos dw with L = E_perp / (pi sin^2 a) ~ E_perp * cos * (sample weight).
                if ang > 0:
                    solid = 2 * math.pi * (1 - math.cos(ang))
                    scale = solid / (math.pi * math.sin(ang) ** 2)
                else:
                    scale = 1.0
                h[okk] += self.dirl.irradiance_w_m2[li][None, :] * (cos_x[okk] * scale)[:, None]
        if self.skies:
            h += sky_irradiance(self.skies, self.rays, x, n, rng)
        return h

    def direct_radiosity(self, tri: np.ndarray, bary: np.ndarray, samples: int = 1024,
                         seed: int = 0, back: np.ndarray | None = None) -> ReferenceResult:
        """Direct light only (W/m^2, (k,3)): B = M + rho H_direct at the points, H_direct by
        ``samples`` next-event estimates per point (front side; ``back`` (k,) bool: the back
        side of double-sided triangles, as in :meth:`radiosity`)."""
        rng = np.random.default_rng(seed)
        tri = np.asarray(tri, dtype=np.int64)
        x = self.point_on_triangles(tri, np.asarray(bary, dtype=np.float64))
        n = self.tri_n[tri] * (np.where(back, -1.0, 1.0)[:, None] if back is not None else 1.0)
        k = len(tri)
        total = np.zeros((k, 3))
        total_sq = np.zeros((k, 3))
        # Many samples per call: the points repeated, ~2^17 estimates at a time.
        per_call = max(1, min(samples, (1 << 17) // max(k, 1)))
        done = 0
        while done < samples:
            m = min(per_call, samples - done)
            h = self._direct(np.tile(x, (m, 1)), np.tile(n, (m, 1)), rng).reshape(m, k, 3)
            total += h.sum(axis=0)
            total_sq += (h * h).sum(axis=0)
            done += m
        mean = total / samples
        var = np.maximum(total_sq / samples - mean ** 2, 0.0)
        rho = self.tri_rho[tri]
        m = self.tri_m[tri] * (1.0 if back is None else np.where(back & ~self.tri_double[tri], 0.0, 1.0)[:, None])
        return ReferenceResult(m + rho * mean, rho * np.sqrt(var / max(samples - 1, 1)), samples)

    def radiosity(self, tri: np.ndarray, bary: np.ndarray, samples: int = 64, seed: int = 0,
                  max_depth: int = 64, back: np.ndarray | None = None) -> ReferenceResult:
        """Radiosity (W/m^2) at points given as triangle ids (k,) and barycentrics (k,3).

        ``back`` (k,) bool evaluates the back side of double-sided triangles.
        """
        rng = np.random.default_rng(seed)
        tri = np.asarray(tri, dtype=np.int64)
        bary = np.asarray(bary, dtype=np.float64)
        k = len(tri)
        x0 = self.point_on_triangles(tri, bary)
        n0 = self.tri_n[tri] * (np.where(back, -1.0, 1.0)[:, None] if back is not None else 1.0)
        total = np.zeros((k, 3))
        total_sq = np.zeros((k, 3))
        eps = self.rays.epsilon_m
        for _ in range(samples):
            x, n = x0.copy(), n0.copy()
            idx = np.arange(k)
            thr = np.ones((k, 3))
            h = np.zeros((k, 3))
            for depth in range(max_depth):
                if len(idx) == 0:
                    break
                h[idx] += thr * self._direct(x, n, rng)
                # Cosine-weighted continuation.
                u = rng.random((len(idx), 2))
                r = np.sqrt(u[:, 0])
                ph = 2 * math.pi * u[:, 1]
                t1, t2 = _frame(n)
                d = (r * np.cos(ph))[:, None] * t1 + (r * np.sin(ph))[:, None] * t2 + \
                    np.sqrt(np.maximum(0.0, 1 - u[:, 0]))[:, None] * n
                hit, dist, _, _ = self.rays.intersect(x + eps * n, d)
                ok = hit >= 0
                front = np.zeros(len(idx), dtype=bool)
                front[ok] = np.einsum("ij,ij->i", d[ok], self.tri_n[hit[ok]]) < 0
                ok &= front | self.tri_double[np.maximum(hit, 0)]
                rho = np.zeros((len(idx), 3))
                rho[ok] = self.tri_rho[hit[ok]]
                thr = thr * rho
                alive = ok & (thr.max(axis=1) > 0)
                if depth >= 3:
                    q = np.minimum(0.95, thr.max(axis=1))
                    survive = rng.random(len(idx)) < q
                    alive &= survive
                    thr[alive] /= q[alive, None]
                xn = x + eps * n + d * dist[:, None]
                nn = self.tri_n[np.maximum(hit, 0)] * np.where(front, 1.0, -1.0)[:, None]
                idx, x, n, thr = idx[alive], xn[alive], nn[alive], thr[alive]
            b = self.tri_m[tri] * (1.0 if back is None else np.where(
                back & ~self.tri_double[tri], 0.0, 1.0)[:, None]) + self.tri_rho[tri] * h
            total += b
            total_sq += b * b
        mean = total / samples
        var = np.maximum(total_sq / samples - mean ** 2, 0.0)
        return ReferenceResult(mean, np.sqrt(var / max(samples - 1, 1)), samples)


def sample_surface_points(scene: Scene, n: int, seed: int = 0, tri_mask: np.ndarray | None = None):
    """``n`` points uniformly distributed by area: (triangle ids (n,), barycentrics (n,3))."""
    rng = np.random.default_rng(seed)
    area = scene.triangle_areas()
    if tri_mask is not None:
        area = np.where(tri_mask, area, 0.0)
    cdf = np.cumsum(area)
    if cdf[-1] <= 0:
        raise ValueError("no surface to sample")
    t = np.minimum(np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right"), len(area) - 1)
    u = rng.random((n, 2))
    su = np.sqrt(u[:, 0])
    return t, np.stack([1 - su, su * (1 - u[:, 1]), su * u[:, 1]], axis=1)

"""Monte Carlo estimates of sky light at points, for the reference estimator.

The true map (not the solver's distant sources): one direction drawn from the map (a cell of
a fine grid of its reading in proportion to its luminance times its solid angle) and one
drawn by the cosine, combined by the balance heuristic (Veach's multiple importance sampling),
so both a sun in the map and a smooth sky over a tilted surface stay quiet.
"""
from __future__ import annotations

import math

import numpy as np

from .radiometry import LUMINANCE
from .scene import Sky, latlong_cell_of, latlong_solid_angles


class SkySampler:
    """Sampling of one :class:`~texvis_bake.scene.Sky`: directions are drawn from a uniform
    lat-long grid of the map's reading (twice its rows, 64 to 1024), a cell in proportion to the
    largest luminance around it times its solid angle, uniform within it; the radiance is the
    map's own bilinear reading (:meth:`Sky.radiance_toward`), so the estimate is the map's."""

    def __init__(self, sky: Sky):
        from scipy import ndimage

        self.sky = sky
        self.h = max(64, min(2 * sky.radiance_w_m2_sr.shape[0], 1024))
        self.w = 2 * self.h
        self.omega = latlong_solid_angles(self.h, self.w).reshape(-1)
        lum = ndimage.maximum_filter(sky.grid(self.h) @ LUMINANCE, size=3, mode="wrap").reshape(-1)
        mean = float((lum * self.omega).sum() / (4 * math.pi))
        # Every cell stays possible (a floor of 1e-3 of the mean): unbiased where the map's
        # luminance is zero but a channel is not.
        weight = np.maximum(lum, 1e-3 * mean if mean > 0 else 1.0) * self.omega
        self.p_texel = weight / weight.sum()
        self.cdf = np.cumsum(self.p_texel)
        self.edges_cos = np.cos(np.linspace(0.0, np.pi, self.h + 1))

    def sample(self, u: np.ndarray) -> np.ndarray:
        """(k,3) world directions toward the sky from ``u`` (k,3) uniform numbers."""
        t = np.minimum(np.searchsorted(self.cdf, u[:, 0] * self.cdf[-1], side="right"), len(self.cdf) - 1)
        row, col = t // self.w, t % self.w
        # Uniform in solid angle within the cell: cos(polar angle) uniform between its edges.
        cos_p = self.edges_cos[row] + u[:, 1] * (self.edges_cos[row + 1] - self.edges_cos[row])
        lon = math.pi - 2 * math.pi * (col + u[:, 2]) / self.w
        sin_p = np.sqrt(np.maximum(0.0, 1 - cos_p ** 2))
        local = np.stack([sin_p * np.sin(lon), cos_p, sin_p * np.cos(lon)], axis=1)
        return local @ self.sky.world_from_sky.T

    def pdf(self, directions: np.ndarray) -> np.ndarray:
        """(k,) solid-angle density of :meth:`sample` at world ``directions``."""
        row, col = latlong_cell_of(np.asarray(directions, dtype=np.float64) @ self.sky.world_from_sky,
                                   self.h, self.w)
        t = row * self.w + col
        return self.p_texel[t] / self.omega[t]


def tangent_frames(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (k,3), (k,3) completing each unit normal of ``n`` (k,3) to a frame."""
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)


def sky_irradiance(samplers: list[SkySampler], rays, x: np.ndarray, n: np.ndarray,
                   rng: np.random.Generator) -> np.ndarray:
    """(k,3) one-sample-per-technique estimate of the irradiance (W/m^2) the skies give points
    ``x`` (k,3) with normals ``n`` (k,3), with visibility by ``rays`` (a RayScene)."""
    k = len(x)
    out = np.zeros((k, 3))
    if k == 0:
        return out
    eps = rays.epsilon_m
    far = 4.0 * rays.diagonal_m
    o = x + eps * n
    for s in samplers:
        # Technique 1: from the map.
        d_map = s.sample(rng.random((k, 3)))
        # Technique 2: cosine-weighted over the hemisphere.
        u = rng.random((k, 2))
        r = np.sqrt(u[:, 0])
        ph = 2 * math.pi * u[:, 1]
        t1, t2 = tangent_frames(n)
        d_cos = (r * np.cos(ph))[:, None] * t1 + (r * np.sin(ph))[:, None] * t2 + \
            np.sqrt(np.maximum(0.0, 1 - u[:, 0]))[:, None] * n
        for d in (d_map, d_cos):
            c = np.einsum("ij,ij->i", d, n)
            ok = c > 0
            if not np.any(ok):
                continue
            idx = np.nonzero(ok)[0]
            blocked = rays.occluded(o[idx], o[idx] + d[idx] * far)
            idx = idx[~blocked]
            if len(idx) == 0:
                continue
            dd, cc = d[idx], c[idx]
            p_sum = s.pdf(dd) + cc / math.pi
            out[idx] += s.sky.radiance_toward(dd) * (cc / p_sum)[:, None]
    return out

"""A simple clear sky as a lat-long map, for the sky samples and benchmarks."""
from __future__ import annotations

import math

import numpy as np


def sky_map(sun_to, h: int = 128, sun_radius_deg: float = 2.5, sun_over_zenith: float = 2000.0) -> np.ndarray:
    """(h, 2h, 3) float32 radiance (W m^-2 sr^-1) of a clear sky in the OpenEXR lat-long layout
    (+Y up): a blue zenith fading to a bright horizon, a dark ground below it, and a sun disc
    toward ``sun_to`` of ``sun_over_zenith`` x the zenith's radiance."""
    from ..scene import latlong_pixel_directions

    d = latlong_pixel_directions(h, 2 * h)
    up = d[..., 1:2]
    zenith, horizon, ground = np.array([0.25, 0.45, 0.9]), np.array([0.9, 0.95, 1.0]), np.array([0.12, 0.1, 0.08])
    t = np.clip(up, 0.0, 1.0) ** 0.5
    sky = np.where(up >= 0, horizon * (1 - t) + zenith * t, ground)
    sun = np.asarray(sun_to, dtype=np.float64)
    sun = sun / np.linalg.norm(sun)
    in_sun = (d @ sun) > math.cos(math.radians(sun_radius_deg))
    sky = np.where(in_sun[..., None], sun_over_zenith * zenith.max() * np.array([1.0, 0.95, 0.85]), sky)
    return sky.astype(np.float32)


def cloudy_sky_map(sun_to, h: int = 256, cover: float = 0.45, seed: int = 3, sun_radius_deg: float = 2.5,
                   sun_over_zenith: float = 2000.0) -> np.ndarray:
    """(h, 2h, 3) float32: :func:`sky_map` with the texture of a photographed sky: broken cloud
    over the upper hemisphere (a deterministic fractal noise field, four octaves, periodic in
    longitude, thresholded to about ``cover`` of the sky; clouds white-grey, brighter near the
    sun), a tree line of uneven height along the horizon and a mottled ground below it. The sun
    stays unclouded. The sky's sources are refined where a map varies like this."""
    from scipy import ndimage

    from ..scene import latlong_pixel_directions

    sky = sky_map(sun_to, h, sun_radius_deg, sun_over_zenith).astype(np.float64)
    rng = np.random.default_rng(seed)
    noise = np.zeros((h, 2 * h))
    for octave in range(4):
        n = 8 * 2 ** octave
        coarse = rng.standard_normal((n + 1, 2 * n))
        coarse = np.concatenate([coarse, coarse[:, :1]], axis=1)              # periodic in longitude
        noise += ndimage.zoom(coarse, ((h - 1) / n + 1e-9, (2 * h - 1) / (2 * n) + 1e-9), order=1)[:h, :2 * h] / 2 ** octave
    noise = (noise - noise.mean()) / noise.std()
    d = latlong_pixel_directions(h, 2 * h)
    up = d[..., 1]
    edge = np.quantile(noise[up > 0], 1.0 - cover)
    c = np.clip((noise - edge) / 0.3, 0.0, 1.0)
    c *= np.clip(up / 0.05, 0.0, 1.0)                                      # none below the horizon
    sun = np.asarray(sun_to, dtype=np.float64)
    sun = sun / np.linalg.norm(sun)
    near_sun = np.clip(d @ sun, 0.0, 1.0) ** 8
    in_sun = (d @ sun) > math.cos(math.radians(sun_radius_deg))
    c[in_sun] = 0.0
    cloud = (0.8 + 1.2 * near_sun)[..., None] * np.array([1.0, 1.0, 0.98]) * (1.3 - 0.7 * np.clip(noise - edge, 0, 1))[..., None]
    out = sky * (1 - c[..., None]) + cloud * c[..., None]
    # The ground: grass and paving, mottled by the same noise at another place.
    below = up < 0
    mottle = np.clip(0.6 + 0.5 * np.roll(noise, h // 2, axis=1), 0.2, 1.6)
    out[below] = (np.array([0.10, 0.13, 0.06]) * mottle[..., None])[below]
    # A tree line: 2-9 degrees above the horizon, its height varying along the horizon.
    lon = np.arange(2 * h) / (2 * h)
    tops = np.radians(2.0 + 7.0 * np.clip(0.5 + 0.35 * np.interp(lon, np.linspace(0, 1, 33),
                                                                np.append(rng.standard_normal(32), 0.0)), 0, 1))
    elev = np.arcsin(np.clip(up, -1, 1))
    trees = (elev >= 0) & (elev < tops[None, :])
    out[trees] = (np.array([0.05, 0.07, 0.03]) * (0.7 + 0.3 * mottle[..., None]))[trees]
    return out.astype(np.float32)

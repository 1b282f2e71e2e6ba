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

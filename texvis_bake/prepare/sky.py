"""Sky light as distant sources: a DomeLight's sphere of directions split into cones.

Each source is a cone of constant radiance, the solver's directional light with an angle: links,
visibility, convolution and the final gather treat it as they treat a DistantLight. The sphere is
cut into rings of equal angular height and each ring into cells about as wide as high (an
"igloo"), so cells are near-square and of near-equal solid angle; a ring boundary lies on the
sky's horizon. A cell's source has the cell's solid angle Omega, its mean radiance L and the
radiance-weighted mean direction; its cone of half-angle a (Omega = 2 pi (1 - cos a)) carries
E_perp = L pi sin^2 a, the exact irradiance of such a cone on a facing surface (see
:mod:`texvis_bake.radiometry`).

Where the map varies the cells are finer: the number of rings doubles (up to twice) while more
than ``VARIATION_SPLIT`` of the sky's power sits in variation within cells. Texels far brighter
than the sky's mean (a sun) become their own small sources, the connected bright texels of each
group one cone, and are removed from the cells.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..radiometry import LUMINANCE
from ..scene import Sky, latlong_directions, latlong_solid_angles

SOURCES_MEDIUM = 64          # sky cells at quality medium (x sqrt(f) at other qualities)
VARIATION_SPLIT = 0.1        # refine while this share of the power is variation within cells
SUN_RADIANCE = 50.0          # a texel over this x the sky's mean radiance is part of a sun ...
SUN_SHARE = 0.01             # ... and a group of them over this share of the power is one
MAX_SUNS = 8
WORK_HEIGHT = 256            # maps are averaged down to at most this many rows (x2 columns) ...
MIN_HEIGHT = 128             # ... and repeated up to at least this many (cells of many texels)


@dataclass
class SkySources:
    """Distant sources of the scene's skies. ``direction`` (k,3) unit travel direction (away from
    the sky), ``irradiance_w_m2`` (k,3) E_perp, ``half_angle_rad`` (k,), ``solid_angle_sr`` (k,),
    ``is_sun`` (k,) bool; ``sky`` (k,) index into the scene's skies; ``radiance_w_m2_sr`` (k,3)
    each cone's mean radiance (its power per unit area is radiance x solid angle). ``stats`` goes
    to the report."""

    direction: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    irradiance_w_m2: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    radiance_w_m2_sr: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half_angle_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    solid_angle_sr: np.ndarray = field(default_factory=lambda: np.zeros(0))
    is_sun: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    sky: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    stats: list = field(default_factory=list)
    #: Per sky, the reading its cells were made from, suns removed: ((h,2h,3) radiance at the
    #: cell centres of a uniform lat-long grid in the sky's frame, world_from_sky (3,3)).
    diffuse_maps: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.direction)


def cone_half_angle(solid_angle_sr: np.ndarray) -> np.ndarray:
    """Half-angle (rad) of the cone with the given solid angle."""
    return np.arccos(np.clip(1.0 - np.asarray(solid_angle_sr) / (2 * math.pi), -1.0, 1.0))


def _work_map(sky: Sky) -> np.ndarray:
    """(h, 2h, 3) radiance on a uniform lat-long grid (cell centres, :func:`latlong_directions`):
    the map read as :meth:`Sky.radiance_toward` does at twice its rows (so that the bilinear
    reading's shape of a small sun is resolved), at least MIN_HEIGHT rows, and averaged down
    (solid-angle weighted) to at most WORK_HEIGHT rows."""
    h = sky.radiance_w_m2_sr.shape[0]
    rows = max(MIN_HEIGHT, min(2 * h, 4 * WORK_HEIGHT))
    f = -(-rows // WORK_HEIGHT)
    rows = f * WORK_HEIGHT if f > 1 else rows
    grid = sky.grid(rows)
    if f == 1:
        return grid
    hh, ww = rows // f, 2 * rows // f
    omega = latlong_solid_angles(rows, 2 * rows)
    num = (grid * omega[..., None]).reshape(hh, f, ww, f, 3).sum(axis=(1, 3))
    den = omega.reshape(hh, f, ww, f).sum(axis=(1, 3))
    return num / np.maximum(den, 1e-300)[..., None]


def _sun_cone(rad: np.ndarray, omega: np.ndarray, dirs: np.ndarray, lum: np.ndarray, h: int):
    """(solid angle sr, mean radiance (3,), unit direction toward it) of the uniform cone with
    the power, the power-weighted mean direction and the angular spread (second moment, each
    grid cell's own extent included) of the grid cells given (rad (k,3), omega, dirs (k,3), lum
    (k,)). A uniform cone of half-angle a has E[theta^2] = a^2 / 2 about its axis (small a)."""
    p = lum * omega
    axis = (p[:, None] * dirs).sum(axis=0)
    axis /= np.linalg.norm(axis)
    theta = np.arccos(np.clip(dirs @ axis, -1.0, 1.0))
    cell = math.pi / h                              # a cell's angular height (and width at the equator)
    second = float((p * theta ** 2).sum() / p.sum()) + (cell ** 2 * (1 + (omega.mean() / cell ** 2) ** 2)) / 12
    half = min(math.sqrt(2 * second), math.pi / 2)
    cone = 2 * math.pi * (1 - math.cos(half))
    power = (rad * omega[:, None]).sum(axis=0)
    return cone, power / cone, axis


def _igloo_cells(h: int, w: int, rings: int) -> np.ndarray:
    """(h,w) int64: the igloo cell of each texel centre of an h x w lat-long map."""
    theta = np.pi * (np.arange(h) + 0.5) / h                     # polar angle from +Y
    ring = np.minimum((theta / np.pi * rings).astype(np.int64), rings - 1)
    mid = np.pi * (np.arange(rings) + 0.5) / rings
    per_ring = np.maximum(1, np.round(2 * rings * np.sin(mid))).astype(np.int64)
    first = np.concatenate([[0], np.cumsum(per_ring)[:-1]])
    u = (np.arange(w) + 0.5) / w
    n = per_ring[ring]                                            # (h,)
    col = np.minimum((u[None, :] * n[:, None]).astype(np.int64), n[:, None] - 1)
    return first[ring][:, None] + col


def _cells(rad: np.ndarray, omega: np.ndarray, dirs: np.ndarray, rings: int):
    h, w = omega.shape
    cell = _igloo_cells(h, w, rings).reshape(-1)
    k = int(cell.max()) + 1
    om = omega.reshape(-1)
    r = rad.reshape(-1, 3)
    power = r * om[:, None]
    c_omega = np.bincount(cell, om, k)
    c_power = np.stack([np.bincount(cell, power[:, c], k) for c in range(3)], axis=1)
    lum = r @ LUMINANCE
    w_dir = (lum * om)[:, None] * dirs.reshape(-1, 3)
    c_dir = np.stack([np.bincount(cell, w_dir[:, c], k) for c in range(3)], axis=1)
    # Cells of zero power point at their geometric centre.
    geo = np.stack([np.bincount(cell, om * dirs.reshape(-1, 3)[:, c], k) for c in range(3)], axis=1)
    c_dir = np.where((np.linalg.norm(c_dir, axis=1) > 0)[:, None], c_dir, geo)
    c_dir /= np.maximum(np.linalg.norm(c_dir, axis=1, keepdims=True), 1e-300)
    c_l = c_power / np.maximum(c_omega, 1e-300)[:, None]
    variation = float((np.abs(lum - (c_l @ LUMINANCE)[cell]) * om).sum())
    return c_omega, c_l, c_dir, variation


def sky_sources(skies: list[Sky], quality_factor: float = 1.0, count: int = 0) -> SkySources:
    """The distant sources of ``skies`` at a quality factor (see config.quality_factor);
    ``count`` > 0 asks for about that many cells per sky instead of the automatic number."""
    out = SkySources()
    parts = []
    for si, sky in enumerate(skies):
        rad = _work_map(sky)
        h, w = rad.shape[:2]
        omega = latlong_solid_angles(h, w)
        local = latlong_directions(h, w)
        dirs = local @ sky.world_from_sky.T
        lum = rad @ LUMINANCE
        total = float((lum * omega).sum())
        if total <= 0:
            out.stats.append({"sky": sky.name, "sources": 0, "suns": 0, "power_share_suns": 0.0,
                              "rings": 0, "texture": sky.texture})
            out.diffuse_maps.append((rad, sky.world_from_sky))
            continue
        mean = total / (4 * math.pi)
        suns = []
        bright = lum > SUN_RADIANCE * mean
        if np.any(bright):
            from scipy import ndimage

            labels, _ = ndimage.label(bright)
            # A group crossing the map's left/right edge is one group.
            for a, b in zip(labels[:, 0], labels[:, -1]):
                if a and b and a != b:
                    labels[labels == b] = a
            ids = np.unique(labels[labels > 0])
            g_power = ndimage.sum_labels(lum * omega, labels, ids)
            for i in ids[np.argsort(-g_power)][:MAX_SUNS]:
                # The group and the cells next to it: the rim of the map's bilinear reading.
                sel = ndimage.binary_dilation(labels == i, np.ones((3, 3), bool)) & (rad @ LUMINANCE > 0)
                if (lum * omega)[sel].sum() < SUN_SHARE * total:
                    continue
                suns.append(_sun_cone(rad[sel], omega[sel], dirs[sel], lum[sel], h))
                rad = rad.copy()
                rad[sel] = 0.0
        out.diffuse_maps.append((rad, sky.world_from_sky))
        want = count or max(8, int(round(SOURCES_MEDIUM * math.sqrt(quality_factor))))
        rings = max(2, 2 * int(math.ceil(math.sqrt(want * math.pi / 4) / 2)))
        level = 0
        c_omega, c_l, c_dir, var = _cells(rad, omega, dirs, rings)
        while not count and level < 2 and var > VARIATION_SPLIT * total and 2 * rings <= h:
            rings, level = 2 * rings, level + 1
            c_omega, c_l, c_dir, var = _cells(rad, omega, dirs, rings)
        keep = (c_l @ LUMINANCE) > 0
        sun_omega = np.array([s[0] for s in suns]) if suns else np.zeros(0)
        all_omega = np.concatenate([c_omega[keep], sun_omega])
        all_l = np.concatenate([c_l[keep], np.array([s[1] for s in suns]).reshape(-1, 3)])
        all_dir = np.concatenate([c_dir[keep], np.array([s[2] for s in suns]).reshape(-1, 3)])
        half = cone_half_angle(all_omega)
        is_sun = np.concatenate([np.zeros(int(keep.sum()), bool), np.ones(len(suns), bool)])
        parts.append((-all_dir, all_l * (math.pi * np.sin(half) ** 2)[:, None], half, all_omega, is_sun,
                      np.full(len(all_omega), si, dtype=np.int64), all_l))
        sun_power = float((sun_omega * (np.array([s[1] for s in suns]).reshape(-1, 3) @ LUMINANCE)).sum()) if suns else 0.0
        out.stats.append({"sky": sky.name, "texture": sky.texture, "sources": int(len(all_omega)),
                          "cells": int(keep.sum()), "rings": int(rings), "refinements": int(level),
                          "suns": len(suns), "power_share_suns": sun_power / total,
                          "sun_solid_angle_sr": [float(x) for x in sun_omega],
                          "cell_solid_angle_sr": float(np.median(c_omega[keep])) if keep.any() else 0.0,
                          "irradiance_open_w_m2": float(math.pi * mean)})
    if parts:
        (out.direction, out.irradiance_w_m2, out.half_angle_rad, out.solid_angle_sr, out.is_sun, out.sky,
         out.radiance_w_m2_sr) = (np.concatenate([p[i] for p in parts]) for i in range(7))
    return out

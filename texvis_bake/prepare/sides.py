"""Which way each patch faces the scene: a few cosine rays per patch, counted when they escape.

Real scenes model walls facing out as often as in, and make them double-sided; a lightmap texel
holds one value for both sides, so the bake must know which side is the one people see. The
side from which rays leave the scene (the outside of a room) is not it.
"""
from __future__ import annotations

import numpy as np

from .patches import Patches
from .raytrace import RayScene, hemisphere_rays

PROBE_SIDE = 2          # 2 x 2 stratified rays per patch


def probe_escape(patches: Patches, rays: RayScene, seed: int = 0) -> np.ndarray:
    """(p,) float64: fraction of PROBE_SIDE^2 cosine-distributed rays from each patch's front
    that hit nothing (seeded: the same scene gives the same answer)."""
    p = len(patches)
    if p == 0:
        return np.zeros(0)
    m = PROBE_SIDE * PROBE_SIDE
    jitter = np.random.default_rng(seed + 104729).random((p, m, 4))
    origins, dirs = hemisphere_rays(patches.verts, patches.nverts, patches.normal, np.arange(p, dtype=np.int64),
                                    PROBE_SIDE, jitter, rays.epsilon_m)
    prim, _, _, _ = rays.intersect(origins, dirs)
    return (prim < 0).reshape(p, m).mean(axis=1)

"""Prepare stage: Scene -> Prepared (patches, cluster/element hierarchy, one ray scene)."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..scene import Scene
from .hierarchy import Hierarchy, build_hierarchy
from .lights import Directional
from .patches import build_patches
from .raytrace import RayScene
from .sides import drop_enclosed, probe_sides


@dataclass
class Prepared:
    scene: Scene
    hierarchy: Hierarchy
    rays: RayScene
    directional: Directional
    seconds: float
    enclosed_patches_dropped: int = 0

    def close(self) -> None:
        self.rays.close()


def prepare(scene: Scene, threads: int = 0) -> Prepared:
    t0 = time.perf_counter()
    patches = build_patches(scene)
    rays = RayScene(scene.triangle_vertices(), threads=threads)
    patches.escape, patches.other = probe_sides(patches, rays)
    patches, enclosed = drop_enclosed(patches)
    h = build_hierarchy(patches, np.asarray(scene.directional.direction, dtype=np.float64).reshape(-1, 3))
    h.diagonal_m = scene.diagonal() or 1.0
    dl = scene.directional
    dirl = Directional(np.asarray(dl.direction).reshape(-1, 3), np.asarray(dl.irradiance_w_m2).reshape(-1, 3),
                       np.asarray(dl.half_angle_rad).reshape(-1))
    return Prepared(scene, h, rays, dirl, time.perf_counter() - t0, enclosed)

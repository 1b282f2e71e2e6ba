"""Prepare stage: Scene -> Prepared (patches, cluster/element hierarchy, one ray scene)."""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..scene import Scene
from .hierarchy import Hierarchy, build_hierarchy
from .lights import Directional
from .patches import build_patches
from .portals import PortalSources, add_portal_nodes, portal_sources, sky_only_through_portals
from .raytrace import RayScene
from .sides import drop_enclosed, probe_sides
from .sky import SkySources, sky_sources


@dataclass
class Prepared:
    scene: Scene
    hierarchy: Hierarchy
    rays: RayScene
    directional: Directional
    seconds: float
    enclosed_patches_dropped: int = 0
    sky: SkySources | None = None        # the skies' distant sources: the last rows of ``directional``
    portals: PortalSources | None = None  # the skies seen through the scene's portals, as area sources

    def close(self) -> None:
        self.rays.close()


def prepare(scene: Scene, threads: int = 0, sky_quality_factor: float = 1.0, sky_count: int = 0) -> Prepared:
    """``sky_quality_factor`` and ``sky_count``: how finely the scene's skies are split into
    distant sources (:func:`.sky.sky_sources`; SolverConfig's quality factor and sky_sources)."""
    t0 = time.perf_counter()
    sky = sky_sources(scene.skies, sky_quality_factor, sky_count)
    dl = scene.directional
    dirl = Directional(np.concatenate([np.asarray(dl.direction).reshape(-1, 3), sky.direction]),
                       np.concatenate([np.asarray(dl.irradiance_w_m2).reshape(-1, 3), sky.irradiance_w_m2]),
                       np.concatenate([np.asarray(dl.half_angle_rad).reshape(-1), sky.half_angle_rad]),
                       np.concatenate([np.ones(len(dl), dtype=bool), sky.is_sun]))
    patches = build_patches(scene)
    rays = RayScene.for_scene(scene, threads=threads)
    patches.escape, patches.other = probe_sides(patches, rays)
    patches, enclosed = drop_enclosed(patches)
    h = build_hierarchy(patches, dirl.direction)
    h.diagonal_m = scene.diagonal() or 1.0
    portals = None
    if scene.portals and len(sky):
        portals = portal_sources(scene.portals, sky.diffuse_maps, rays)
        portals.interior_patch = sky_only_through_portals(h.patches, rays, portals)
        add_portal_nodes(h, portals)
        # The sky's cells reach the interior through the portals only: their rays stop there.
        dirl.portal_blocked = np.concatenate([np.zeros(len(dl), dtype=bool), ~sky.is_sun])
        rays.portals = portals
        for name, seen in zip(portals.names, portals.open_fraction):
            if seen == 0.0:
                scene.notes.append(f"{name}: PortalLight sees no sky on its outer side (local +Z) and passes no "
                                   "light: is it turned the wrong way (it transmits along its local -Z)?")
    elif scene.portals:
        scene.notes.append(f"{scene.portals[0].name}: PortalLight without a DomeLight: no sky to pass in")
    return Prepared(scene, h, rays, dirl, time.perf_counter() - t0, enclosed, sky, portals)

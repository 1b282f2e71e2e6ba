"""Directional sources as the solver sees them (from Scene.directional)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Directional:
    """direction (k,3) unit vector of travel; irradiance (k,3) W/m^2 on a facing surface;
    half_angle (k,) rad of the source cone; ``convolution`` (k,) bool: the source may cast its
    shadows through convolution links (distant lights and suns; not the cells of a sky, whose
    shadows are wide and soft and whose blockers - a window's wall - are rarely the parallel
    planes the convolution assumes). None: all may. ``portal_blocked``: see below."""

    direction: np.ndarray
    irradiance: np.ndarray
    half_angle: np.ndarray
    convolution: np.ndarray | None = None
    #: (k,) bool: the source's rays are blocked where they cross a sky portal (the cells of a
    #: sky whose light the portals pass in, :mod:`texvis_bake.prepare.portals`); None: none are.
    portal_blocked: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.direction)

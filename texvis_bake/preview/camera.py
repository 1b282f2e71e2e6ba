"""Preview cameras: the file's (by name) or an automatic framing of the scene's bounds."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError


@dataclass
class View:
    """``world_from_camera`` (4,4) column vectors, camera looking down -Z, +Y up (Y-up world);
    ``yfov_rad``; clipping ``near``/``far`` in meters; ``name`` what was used."""
    world_from_camera: np.ndarray
    yfov_rad: float
    near: float
    far: float
    name: str

    def view_projection(self, aspect: float) -> np.ndarray:
        """(4,4) clip_from_world for an image of width/height ``aspect``."""
        f = 1.0 / math.tan(self.yfov_rad / 2)
        n, fa = self.near, self.far
        proj = np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                         [0, 0, (fa + n) / (n - fa), 2 * fa * n / (n - fa)], [0, 0, -1, 0]])
        return proj @ np.linalg.inv(self.world_from_camera)


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """world_from_camera of a camera at ``eye`` looking at ``target``."""
    z = eye - target
    z = z / np.linalg.norm(z)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross((0.0, 0.0, 1.0), z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def auto_view(positions: np.ndarray, yfov_rad: float = math.radians(40.0)) -> View:
    """Frame the bounding sphere from the front-right, a little above (+Z, +X, +Y)."""
    lo, hi = positions.min(axis=0).astype(np.float64), positions.max(axis=0).astype(np.float64)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
    direction = np.array([0.45, 0.35, 1.0])
    direction /= np.linalg.norm(direction)
    dist = radius / math.sin(yfov_rad / 2) * 1.05
    return View(look_at(centre + direction * dist, centre), yfov_rad, dist * 0.01, dist + 2 * radius, "auto")


def choose_view(scene, name: str | None) -> View:
    """The camera called ``name`` (exact, or the last path component), the file's first camera
    when ``name`` is None, or the automatic framing for ``name == 'auto'`` or a file without."""
    if name == "auto" or (name is None and not scene.cameras):
        return auto_view(scene.positions)
    if name is None:
        cam = scene.cameras[0]
    else:
        matches = [c for c in scene.cameras if c.name == name or c.name.rstrip("/").rsplit("/", 1)[-1] == name]
        if not matches:
            known = ", ".join(c.name for c in scene.cameras) or "none"
            raise ConfigError(f"--camera {name}: no such camera (the file has: {known}; or use 'auto')")
        cam = matches[0]
    return View(cam.world_from_camera, cam.yfov_rad, max(cam.near_m, 1e-6), max(cam.far_m, cam.near_m * 10), cam.name)

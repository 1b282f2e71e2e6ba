"""The occluder scene of the shadow benchmark: a square blocker floating over a floor under a
square area light - the same scene as ``samples/occluder_floor.usda`` (checked by a test), built
here so that the package needs nothing from the repository around it."""
from __future__ import annotations

import math

import numpy as np

from ..scene import Scene, SceneBuilder

ROOT = "/occluder_floor"
LIGHT_RADIANCE = 20.0            # W/(m^2 sr): the sample's RectLight intensity


def make_occluder_floor() -> Scene:
    """Floor 2 x 2 m (reflectance 0.5) at y = 0; a 0.5 x 0.5 m blocker 1 cm thick (its top and
    sides) from y = 0.5 m; a 0.5 x 0.5 m light at y = 1.5 m facing down."""
    b = SceneBuilder("<occluder floor>")
    grey = b.material(f"{ROOT}/materials/grey", (0.5, 0.5, 0.5))
    white = b.material(f"{ROOT}/materials/white", (0.725, 0.71, 0.68))
    light = b.material(f"light:{ROOT}/light", (0.0, 0.0, 0.0), (math.pi * LIGHT_RADIANCE,) * 3)
    floor = np.array([(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)], dtype=np.float64)
    b.add_mesh(f"{ROOT}/floor", floor, [(3, 2, 1), (3, 1, 0)], grey, source_faces=np.array([0, 0]))
    s, y0, y1 = 0.25, 0.5, 0.51
    square = [(-s, -s), (s, -s), (s, s), (-s, s)]
    block = np.array([(x, y0, z) for x, z in square] + [(x, y1, z) for x, z in square])
    # The top, then the four sides, each face two triangles, all facing out.
    tris = [(7, 6, 5), (7, 5, 4), (4, 5, 1), (4, 1, 0), (5, 6, 2), (5, 2, 1), (6, 7, 3), (6, 3, 2), (7, 4, 0), (7, 0, 3)]
    b.add_mesh(f"{ROOT}/occluder", block, tris, white, source_faces=np.repeat(np.arange(5), 2))
    lamp = np.array([(-s, 1.5, s), (s, 1.5, s), (s, 1.5, -s), (-s, 1.5, -s)])
    b.add_mesh(f"{ROOT}/light", lamp, [(0, 2, 1), (0, 3, 2)], light, source_faces=np.array([0, 1]), is_light=True)
    return b.build()

"""A furnished office for the shadow benchmarks and the ``samples/office.usda`` sample.

8 m x 6 m x 3 m, floor tiled in 0.1 m quads (4,800 polygons, one planar piece: the floor can
receive a convolution link as a whole), walls and ceiling in 0.5 m quads, two 1.2 m x 0.6 m
ceiling panels, desks (top and four legs), chairs (seat, back, legs), a shelf hung on a wall, a
cabinet and a monitor on each desk: shadows of every sharpness, blockers touching receivers and
blockers in mid-air.
"""
from __future__ import annotations

import numpy as np

from .. import radiometry
from ..scene import Scene, SceneBuilder
from .rooms import _add_quads, _box, _tiles

SIZE = (8.0, 3.0, 6.0)        # x, y (up), z in meters


def office_parts(light_radiance: float = 40.0) -> list[tuple[str, np.ndarray, str]]:
    """(name, quads (k,4,3), material) of every part; materials: see :func:`make_office`."""
    sx, sy, sz = SIZE
    parts = [("floor", _tiles((0, 0, 0), (0, 0, sz), (sx, 0, 0), 60, 80), "floor"),
             ("ceiling", _tiles((0, sy, 0), (sx, 0, 0), (0, 0, sz), 16, 12), "wall")]
    walls = [((0, 0, 0), (sx, 0, 0), (0, sy, 0), 16), ((sx, 0, sz), (-sx, 0, 0), (0, sy, 0), 16),
             ((0, 0, sz), (0, 0, -sz), (0, sy, 0), 12), ((sx, 0, 0), (0, 0, sz), (0, sy, 0), 12)]
    for i, (o, u, v, n) in enumerate(walls):
        parts.append((f"wall{i}", _tiles(o, u, v, n, 6), "wall"))
    for k, (cx, cz) in enumerate([(2.0, 1.8), (4.6, 1.8), (2.0, 4.2), (4.6, 4.2)]):
        w, d = 1.4, 0.7
        parts.append((f"desk{k}/top", _box((cx - w / 2, 0.72, cz - d / 2), (cx + w / 2, 0.75, cz + d / 2)), "desk"))
        legs = [_box((cx + a * (w / 2 - 0.05) - 0.025, 0.0, cz + b * (d / 2 - 0.05) - 0.025),
                     (cx + a * (w / 2 - 0.05) + 0.025, 0.72, cz + b * (d / 2 - 0.05) + 0.025), bottom=False)
                for a in (-1, 1) for b in (-1, 1)]
        parts.append((f"desk{k}/legs", np.concatenate(legs), "metal"))
        parts.append((f"desk{k}/monitor", _box((cx - 0.3, 0.85, cz - 0.05), (cx + 0.3, 1.2, cz)), "metal"))
        parts.append((f"desk{k}/stand", _box((cx - 0.03, 0.75, cz - 0.05), (cx + 0.03, 0.85, cz)), "metal"))
        # A chair in front of the desk: seat, back, four legs.
        c0 = np.array([cx, 0.0, cz + 0.65])
        parts.append((f"chair{k}/seat", _box(c0 + (-0.22, 0.45, -0.22), c0 + (0.22, 0.48, 0.22)), "fabric"))
        parts.append((f"chair{k}/back", _box(c0 + (-0.22, 0.48, 0.19), c0 + (0.22, 0.9, 0.22)), "fabric"))
        cl = [_box(c0 + (a * 0.19 - 0.015, 0.0, b * 0.19 - 0.015), c0 + (a * 0.19 + 0.015, 0.45, b * 0.19 + 0.015), bottom=False)
              for a in (-1, 1) for b in (-1, 1)]
        parts.append((f"chair{k}/legs", np.concatenate(cl), "metal"))
    parts.append(("shelf", _box((7.6, 1.6, 1.0), (8.0, 1.64, 3.0)), "desk"))
    parts.append(("cabinet", _box((0.2, 0.0, 5.2), (1.0, 1.1, 5.7), bottom=False), "cabinet"))
    for i, cx in enumerate((2.6, 5.4)):
        h = np.array([0.6, 0.0, 0.3])
        c = np.array([cx, sy - 0.01, 3.0])
        q = np.array([[c + [-h[0], 0, -h[2]], c + [h[0], 0, -h[2]], c + [h[0], 0, h[2]], c + [-h[0], 0, h[2]]]])
        parts.append((f"light{i}", q, "light"))
    return parts


MATERIALS = {"floor": (0.45, 0.42, 0.38), "wall": (0.75, 0.75, 0.72), "desk": (0.55, 0.4, 0.25),
             "metal": (0.3, 0.3, 0.32), "fabric": (0.25, 0.3, 0.45), "cabinet": (0.6, 0.62, 0.65)}


def make_office(light_radiance: float = 40.0) -> Scene:
    b = SceneBuilder("<office>")
    mats = {k: b.material(k, v) for k, v in MATERIALS.items()}
    mats["light"] = b.material("light", (0, 0, 0), radiometry.exitance_from_radiance(np.full(3, light_radiance)))
    for name, quads, mat in office_parts(light_radiance):
        _add_quads(b, name, quads, mats[mat], is_light=mat == "light")
    return b.build()

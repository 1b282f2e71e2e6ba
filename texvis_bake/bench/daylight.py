"""Two daylight interiors for the benchmarks, generated (meters, +Y up; deterministic):

    python -m texvis_bake.bench.daylight OUT_DIR [--no-portals]   # both stages and their skies

``living_room_sky.usda`` (about 140k triangles): a 6 x 2.8 x 5 m living room lit only through two
windows (frames, mullion crosses, 20 cm reveals) by a textured DomeLight (a clear sky with a sun
30 degrees up shining in onto the floor, :func:`texvis_bake.bench.sky.sky_map`), with potted
plants of alpha cut-out leaf cards standing in front of the windows, curtains beside them, a
sofa, armchairs, cushions, a rug, a coffee table, a dining table with chairs, a bookcase of books
and vases; a terrace outside.

``blinds_office.usda`` (about 270k triangles): an 8 x 3 x 6 m office whose window band (three
windows) is covered by venetian blinds (curved slats tilted 25 degrees), lit by a low sun (a
DistantLight 0.53 degrees wide, 12 degrees up) through the blinds onto the floor and the far
wall, and by a sun-less clear sky map; desks, chairs, monitors, shelves. Most of the room is lit
only indirectly. Its PortalLights cover the openings on the room's side of the blinds.

Each stage has a camera for the Mitsuba comparison (``texvis-bake bench scenes --daylight``).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

LIVING_SUN_TO = np.array([0.25, 0.5, -0.83])       # toward the sun: outside is -Z
OFFICE_SUN_TO = np.array([-0.35, 0.208, -0.913])   # 12 degrees up, from the left of the window


class MeshKit:
    """Named parts (points, triangles, material, double-sided), written as one USD mesh each."""

    def __init__(self):
        self.parts: list[tuple[str, np.ndarray, np.ndarray, str, bool]] = []

    def add(self, name: str, points: np.ndarray, faces: np.ndarray, material: str, double_sided: bool = False):
        """``faces`` (k,4) quads (split into two triangles each; a quad with two corners in one
        point, as at a pole or a cap's centre, keeps its one real triangle) or (k,3) triangles."""
        faces = np.asarray(faces, np.int64)
        if faces.shape[1] == 4:
            faces = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
        tri = faces
        keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 2] != tri[:, 0])
        p = np.asarray(points, np.float64)
        area = np.linalg.norm(np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]]), axis=1)
        keep &= area > 1e-12
        self.parts.append((name, p, tri[keep], material, double_sided))

    def triangles(self) -> int:
        return int(sum(len(f) for _, _, f, _, _ in self.parts))


def grid_quad(origin, u, v, nu: int, nv: int):
    """A parallelogram origin + s u + t v tessellated into nu x nv quads (faces along u x v)."""
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    pts = np.asarray(origin, float) + s[..., None] * np.asarray(u, float) + t[..., None] * np.asarray(v, float)
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    faces = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return pts.reshape(-1, 3), faces


def merge(*meshes):
    pts, faces, n = [], [], 0
    for p, f in meshes:
        pts.append(p)
        faces.append(f + n)
        n += len(p)
    return np.concatenate(pts), np.concatenate(faces)


def box(lo, hi, n: int = 1, bottom: bool = True):
    """An axis-aligned box, faces outward, each side n x n quads (no bottom: standing on a floor)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = hi - lo
    ex, ey, ez = np.diag(d)
    sides = [grid_quad(lo, ey, ex, n, n), grid_quad(lo + ey, ez, ex, n, n),           # -y (bottom), +y
             grid_quad(lo, ez, ey, n, n),                                                # -x
             grid_quad(lo + ex, ey, ez, n, n),                                           # +x
             grid_quad(lo, ex, ey, n, n), grid_quad(lo + ez, ey, ex, n, n)]              # -z, +z
    # Orient every side outward (the grid's u x v decides).
    out = []
    centre = (lo + hi) / 2
    for i, (p, f) in enumerate(sides):
        if i == 0 and not bottom:
            continue
        a, b, c = p[f[0, 0]], p[f[0, 1]], p[f[0, 2]]
        if np.dot(np.cross(b - a, c - a), p[f].mean(axis=(0, 1)) - centre) < 0:
            f = f[:, ::-1]
        out.append((p, f))
    return merge(*out)


def cylinder(base, radius: float, height: float, segments: int = 32, rings: int = 1, cap: bool = True):
    """A vertical cylinder on ``base`` (outward quads; a top cap as a fan of triangles as quads)."""
    a = 2 * np.pi * np.arange(segments) / segments
    y = np.linspace(0, height, rings + 1)
    ring = np.stack([radius * np.cos(a), np.zeros(segments), radius * np.sin(a)], axis=1)
    pts = (ring[None, :, :] + np.array([0.0, 1.0, 0.0]) * y[:, None, None]).reshape(-1, 3) + np.asarray(base, float)
    i = np.arange(segments)
    j = (i + 1) % segments
    faces = np.concatenate([np.stack([r * segments + i, (r + 1) * segments + i, (r + 1) * segments + j,
                                      r * segments + j], axis=1) for r in range(rings)])
    if cap:
        top = len(pts)
        pts = np.concatenate([pts, [np.asarray(base, float) + [0, height, 0]]])
        k = rings * segments
        faces = np.concatenate([faces, np.stack([k + j, k + i, np.full(segments, top), np.full(segments, top)], 1)])
    return pts, _outward(pts, faces, np.asarray(base, float) + [0, height / 2, 0])


def ellipsoid(centre, radii, nu: int = 48, nv: int = 24):
    """A UV ellipsoid (quads; those at the poles have two corners in one point)."""
    th = np.linspace(0, np.pi, nv + 1)
    ph = 2 * np.pi * np.arange(nu) / nu
    s = np.stack([np.sin(th)[:, None] * np.cos(ph), np.cos(th)[:, None] * np.ones_like(ph),
                  np.sin(th)[:, None] * np.sin(ph)], axis=-1)
    pts = (s * np.asarray(radii, float)).reshape(-1, 3) + np.asarray(centre, float)
    r, c = np.meshgrid(np.arange(nv), np.arange(nu), indexing="ij")
    c1 = (c + 1) % nu
    faces = np.stack([r * nu + c, r * nu + c1, (r + 1) * nu + c1, (r + 1) * nu + c], axis=-1).reshape(-1, 4)
    return pts, _outward(pts, faces, np.asarray(centre, float))


def lathe(base, profile_r, profile_y, segments: int = 48):
    """A surface of revolution about +Y through ``base``: radius profile_r[k] at height profile_y[k]."""
    a = 2 * np.pi * np.arange(segments) / segments
    r, y = np.asarray(profile_r, float), np.asarray(profile_y, float)
    pts = np.stack([r[:, None] * np.cos(a), y[:, None] * np.ones_like(a), r[:, None] * np.sin(a)], -1).reshape(-1, 3)
    pts = pts + np.asarray(base, float)
    k, s = np.meshgrid(np.arange(len(r) - 1), np.arange(segments), indexing="ij")
    s1 = (s + 1) % segments
    faces = np.stack([k * segments + s, k * segments + s1, (k + 1) * segments + s1, (k + 1) * segments + s],
                     -1).reshape(-1, 4)
    centre = np.asarray(base, float) + [0, y.mean(), 0]
    return pts, _outward(pts, faces, centre)


def _outward(pts, faces, centre):
    """Faces turned so that their normals point away from ``centre`` (convex-ish shapes)."""
    p = pts[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) + np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])
    flip = np.einsum("ij,ij->i", n, p.mean(axis=1) - centre) < 0
    faces = faces.copy()
    faces[flip] = faces[flip][:, ::-1]
    return faces


def _flip(mesh):
    p, f = mesh
    return p, f[:, ::-1]


def room_shell(kit: MeshKit, size, windows, reveal: float, wall_n: int, materials) -> None:
    """Floor, ceiling and four walls facing into the room [0, size]; ``windows`` (x0, x1, y0, y1)
    are openings in the z = 0 wall, with reveals ``reveal`` deep (the wall's thickness) and the
    wall's outer face. Walls are tessellated (wall_n quads per metre)."""
    wx, wy, wz = size
    c = np.array(size) / 2

    def wall(name, origin, u, v, mat):
        nu = max(1, int(round(np.linalg.norm(u) * wall_n)))
        nv = max(1, int(round(np.linalg.norm(v) * wall_n)))
        p, f = grid_quad(origin, u, v, nu, nv)
        kit.add(name, p, _inward(p, f, c), mat)

    wall("floor", (0, 0, 0), (wx, 0, 0), (0, 0, wz), materials["floor"])
    wall("ceiling", (0, wy, 0), (wx, 0, 0), (0, 0, wz), materials["ceiling"])
    wall("wall_back", (0, 0, wz), (wx, 0, 0), (0, wy, 0), materials["wall"])
    wall("wall_left", (0, 0, 0), (0, 0, wz), (0, wy, 0), materials["wall"])
    wall("wall_right", (wx, 0, 0), (0, 0, wz), (0, wy, 0), materials["wall"])
    # The window wall: strips around the openings (sorted along x).
    xs = sorted(windows)
    y0, y1 = xs[0][2], xs[0][3]
    parts = [grid_quad((0, 0, 0), (wx, 0, 0), (0, y0, 0), int(wx * wall_n), max(1, int(y0 * wall_n))),
             grid_quad((0, y1, 0), (wx, 0, 0), (0, wy - y1, 0), int(wx * wall_n), max(1, int((wy - y1) * wall_n)))]
    x = 0.0
    for (a, b, _, _) in xs + [(wx, wx, 0, 0)]:
        if a > x:
            parts.append(grid_quad((x, y0, 0), (a - x, 0, 0), (0, y1 - y0, 0), max(1, int((a - x) * wall_n)),
                                   max(1, int((y1 - y0) * wall_n))))
        x = b
    p, f = merge(*parts)
    kit.add("wall_window", p, _inward(p, f, c), materials["wall"])
    # Its outer face (so that the sky reaches the room only through the openings) and the reveals.
    q, g = merge(*[(pp.copy(), ff) for pp, ff in parts])
    q[:, 2] = -reveal
    kit.add("wall_window_outside", q, _inward(q, g, c + [0, 0, -1e3]), materials["outside"])
    for i, (a, b, y0, y1) in enumerate(xs):
        oc = np.array([(a + b) / 2, (y0 + y1) / 2, -reveal / 2])
        rv = merge(grid_quad((a, y0, -reveal), (b - a, 0, 0), (0, 0, reveal), 8, 1),
                   grid_quad((a, y1, -reveal), (b - a, 0, 0), (0, 0, reveal), 8, 1),
                   grid_quad((a, y0, -reveal), (0, y1 - y0, 0), (0, 0, reveal), 8, 1),
                   grid_quad((b, y0, -reveal), (0, y1 - y0, 0), (0, 0, reveal), 8, 1))
        kit.add(f"reveal{i}", rv[0], _inward(rv[0], rv[1], oc), materials["wall"])


def _inward(pts, faces, centre):
    return _outward(pts, faces, centre)[:, ::-1]


def window_frame(kit: MeshKit, name: str, window, depth_z: float, bar: float, material: str) -> None:
    """A frame around the opening and a mullion cross, ``bar`` wide, at z = depth_z +- 3 cm."""
    a, b, y0, y1 = window
    z0, z1 = depth_z - 0.03, depth_z + 0.03
    xm, ym = (a + b) / 2, (y0 + y1) / 2
    parts = [box((a, y0, z0), (b, y0 + bar, z1)), box((a, y1 - bar, z0), (b, y1, z1)),
             box((a, y0, z0), (a + bar, y1, z1)), box((b - bar, y0, z0), (b, y1, z1)),
             box((xm - bar / 2, y0, z0), (xm + bar / 2, y1, z1)), box((a, ym - bar / 2, z0), (b, ym + bar / 2, z1))]
    kit.add(name, *merge(*parts), material)


def rounded_block(lo, hi, n: int):
    """A box tessellated n quads per side with its corners pulled in (a cushion-like block)."""
    p, f = box(lo, hi, n)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c, h = (lo + hi) / 2, (hi - lo) / 2
    t = (p - c) / h
    p = c + h * t * (1 - 0.08 * (t ** 2).sum(axis=1, keepdims=True) / 3)
    return p, f


def plant(kit: MeshKit, name: str, base, n_cards: int, seed: int, materials, scale: float = 1.0) -> None:
    from .foliage import plant_cards

    x, y, z = base
    pot = lathe((x, y, z), [0.0, 0.14 * scale, 0.17 * scale, 0.18 * scale, 0.0],
                [0.0, 0.0, 0.3 * scale, 0.32 * scale, 0.32 * scale], 32)
    kit.add(f"{name}_pot", *pot, materials["pot"])
    stem = cylinder((x, y + 0.3 * scale, z), 0.015, 0.45 * scale, 8)
    kit.add(f"{name}_stem", *stem, materials["stem"])
    cards = plant_cards(n_cards, seed=seed, base=(x, y + 0.35 * scale, z))
    cards = (cards - [x, y + 0.35 * scale, z]) * scale + [x, y + 0.35 * scale, z]
    kit.add(f"{name}_leaves", cards.reshape(-1, 3), np.arange(4 * len(cards)).reshape(-1, 4), materials["leaves"], True)


def living_room(kit: MeshKit) -> dict:
    """The living room's geometry; returns its camera and sun."""
    m = {"floor": "wood", "ceiling": "ceiling", "wall": "wall", "outside": "render", "frame": "frame",
         "pot": "terracotta", "stem": "stem", "leaves": "leaves"}
    size = (6.0, 2.8, 5.0)
    windows = [(0.9, 2.5, 0.7, 2.3), (3.5, 5.1, 0.7, 2.3)]
    room_shell(kit, size, windows, 0.2, 10, m)
    for i, w in enumerate(windows):
        window_frame(kit, f"window{i}", w, -0.1, 0.06, "frame")
    # Outside: a terrace lit by the sun, and a low parapet.
    p, f = grid_quad((-1.0, 0.0, -4.0), (8.0, 0, 0), (0, 0, 3.8), 40, 19)
    kit.add("terrace", p, _inward(p, f, (3.0, 5.0, -2.0)), "stone")
    kit.add("parapet", *box((-1.0, 0.0, -4.2), (7.0, 0.9, -4.0), 6, bottom=False), "stone")
    # Plants of cut-out leaf cards in front of the windows, inside.
    for i, (x, s, n) in enumerate(((1.2, 1.0, 14), (2.3, 1.3, 18), (3.7, 0.9, 12), (4.8, 1.4, 20))):
        plant(kit, f"plant{i}", (x, 0.0, 0.45), n, 10 + i, m, s)
    # Curtains beside each window: wavy sheets, double-sided.
    for i, (a, b, _, _) in enumerate(windows):
        for j, x in enumerate((a - 0.35, b + 0.05)):
            s, t = np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 61), indexing="ij")
            pts = np.stack([x + 0.3 * s, 0.05 + 2.6 * t, 0.12 + 0.04 * np.sin(2 * np.pi * 6 * s)], -1).reshape(-1, 3)
            idx = np.arange(41 * 61).reshape(41, 61)
            fc = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
            kit.add(f"curtain{i}_{j}", pts, fc, "curtain", True)
    # A rug, a sofa with cushions, two armchairs, a coffee table.
    p, f = grid_quad((1.5, 0.005, 1.6), (3.0, 0, 0), (0, 0, 2.0), 120, 80)
    kit.add("rug", p, _inward(p, f, (3.0, 2.0, 2.6)), "rug")
    kit.add("sofa_base", *rounded_block((1.6, 0.0, 3.9), (4.4, 0.42, 4.8), 24), "sofa")
    kit.add("sofa_back", *rounded_block((1.6, 0.42, 4.55), (4.4, 0.95, 4.85), 24), "sofa")
    kit.add("sofa_arms", *merge(rounded_block((1.45, 0.0, 3.9), (1.65, 0.65, 4.85), 16),
                                rounded_block((4.35, 0.0, 3.9), (4.55, 0.65, 4.85), 16)), "sofa")
    cushions = [ellipsoid((x, 0.55, 4.35), (0.32, 0.13, 0.22), 48, 24) for x in (2.0, 2.7, 3.4, 4.05)]
    kit.add("cushions", *merge(*cushions), "cushion")
    for i, x in enumerate((0.7, 5.3)):
        kit.add(f"armchair{i}", *merge(rounded_block((x - 0.4, 0.0, 2.2), (x + 0.4, 0.4, 3.0), 16),
                                       rounded_block((x - 0.4, 0.4, 2.8 if i else 2.2), (x + 0.4, 0.85, 3.0 if i else 2.4), 16)),
                "sofa")
    kit.add("coffee_table", *merge(box((2.3, 0.38, 2.2), (3.7, 0.43, 3.0), 6),
                                   *[cylinder((x, 0.0, z), 0.025, 0.38, 24, 4, False)
                                     for x in (2.4, 3.6) for z in (2.3, 2.9)]), "wood_dark")
    # A dining table with four chairs near the right window.
    kit.add("dining_table", *merge(box((4.2, 0.72, 1.2), (5.6, 0.76, 2.1), 8),
                                   *[cylinder((x, 0.0, z), 0.03, 0.72, 24, 6, False)
                                     for x in (4.3, 5.5) for z in (1.3, 2.0)]), "wood_dark")
    for i, (x, z, back) in enumerate(((4.55, 1.0, 0.9), (5.25, 1.0, 0.9), (4.55, 2.3, 2.55), (5.25, 2.3, 2.55))):
        parts = [box((x - 0.2, 0.43, z - 0.2), (x + 0.2, 0.47, z + 0.2), 4),
                 box((x - 0.2, 0.47, back - 0.02), (x + 0.2, 0.9, back + 0.02), 4)]
        parts += [cylinder((x + dx, 0.0, z + dz), 0.015, 0.43, 16, 4, False) for dx in (-0.18, 0.18) for dz in (-0.18, 0.18)]
        kit.add(f"chair{i}", *merge(*parts), "wood_dark")
    # A bookcase of books along the back-left, vases on it.
    rng = np.random.default_rng(7)
    kit.add("bookcase", *merge(box((0.02, 0.0, 3.2), (0.4, 2.2, 3.22), 4), box((0.02, 0.0, 4.98), (0.4, 2.2, 5.0), 4),
                               *[box((0.02, y, 3.22), (0.4, y + 0.03, 4.98), 4) for y in (0.0, 0.45, 0.9, 1.35, 1.8, 2.17)]),
            "wood")
    books = []
    for y in (0.03, 0.48, 0.93, 1.38, 1.83):
        z = 3.24
        while z < 4.9:
            w, hgt, d = rng.uniform(0.02, 0.05), rng.uniform(0.22, 0.36), rng.uniform(0.18, 0.3)
            books.append(box((0.38 - d, y, z), (0.38, y + hgt, z + w), 2, bottom=False))
            z += w + rng.uniform(0.0, 0.004)
    kit.add("books", *merge(*books), "books")
    vases = [lathe((0.21, y, z), 0.01 + 0.07 * np.sin(np.linspace(0.2, 2.9, 40)) + 0.02,
                   np.linspace(0.0, 0.3, 40), 64) for y, z in ((2.2, 3.6), (2.2, 4.3))]
    kit.add("vases", *merge(*vases), "terracotta")
    sun = LIVING_SUN_TO / np.linalg.norm(LIVING_SUN_TO)
    return {"camera": ((5.6, 1.5, 4.7), (2.6, 1.1, 0.0)), "sun_to": sun,
            "portals": [(a, b, y0, y1, -0.2) for a, b, y0, y1 in windows]}


def blinds_office(kit: MeshKit) -> dict:
    m = {"floor": "carpet", "ceiling": "ceiling", "wall": "wall", "outside": "render", "frame": "frame"}
    size = (8.0, 3.0, 6.0)
    windows = [(0.6, 2.6, 0.8, 2.4), (3.0, 5.0, 0.8, 2.4), (5.4, 7.4, 0.8, 2.4)]
    room_shell(kit, size, windows, 0.25, 10, m)
    for i, w in enumerate(windows):
        window_frame(kit, f"window{i}", w, -0.15, 0.05, "frame")
    # Venetian blinds: curved slats 25 mm deep every 22 mm, tilted 25 degrees, inside the reveal.
    tilt = math.radians(25.0)
    slats = []
    for (a, b, y0, y1) in windows:
        for y in np.arange(y0 + 0.02, y1 - 0.01, 0.022):
            s, t = np.meshgrid(np.linspace(0, 1, 141), np.linspace(-0.5, 0.5, 4), indexing="ij")
            across = 0.025 * t
            bow = 0.0015 * (1 - (2 * t) ** 2)
            pts = np.stack([a + 0.01 + (b - a - 0.02) * s, y + across * math.sin(tilt) + bow,
                            -0.05 + across * math.cos(tilt) * np.ones_like(s)], -1).reshape(-1, 3)
            idx = np.arange(141 * 4).reshape(141, 4)
            fc = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
            slats.append((pts, fc))
    p, f = merge(*slats)
    kit.add("blinds", p, f, "slat", True)
    # Desks with monitors and chairs, in two rows, and shelves along the right wall.
    for r, z in enumerate((2.0, 4.0)):
        for c, x in enumerate((1.0, 3.2, 5.4)):
            top = box((x, 0.72, z), (x + 1.6, 0.75, z + 0.8), 12)
            legs = [box((x + dx, 0.0, z + 0.05), (x + dx + 0.05, 0.72, z + 0.75), 3, bottom=False) for dx in (0.05, 1.5)]
            kit.add(f"desk{r}{c}", *merge(top, *legs), "desk")
            mon = merge(box((x + 0.55, 0.95, z + 0.6), (x + 1.05, 1.28, z + 0.63), 6),
                        cylinder((x + 0.8, 0.75, z + 0.62), 0.02, 0.2, 16, 3, False),
                        lathe((x + 0.8, 0.75, z + 0.62), [0.0, 0.1, 0.1, 0.0], [0.0, 0.0, 0.01, 0.01], 32))
            kit.add(f"monitor{r}{c}", *mon, "monitor")
            seat = rounded_block((x + 0.55, 0.42, z - 0.45), (x + 1.05, 0.5, z + 0.05), 12)
            back = rounded_block((x + 0.55, 0.55, z - 0.5), (x + 1.05, 1.0, z - 0.44), 12)
            post = cylinder((x + 0.8, 0.05, z - 0.2), 0.025, 0.37, 24, 4, False)
            star = lathe((x + 0.8, 0.0, z - 0.2), [0.0, 0.3, 0.3, 0.0], [0.05, 0.05, 0.07, 0.07], 48)
            kit.add(f"chair{r}{c}", *merge(seat, back, post, star), "chair")
    shelves = [box((7.6, y, 0.8), (7.98, y + 0.03, 5.2), 8) for y in (0.3, 0.8, 1.3, 1.8)]
    shelves += [box((7.6, 0.0, z), (7.98, 1.9, z + 0.03), 4, bottom=False) for z in (0.8, 2.25, 3.7, 5.17)]
    kit.add("shelves", *merge(*shelves), "desk")
    rng = np.random.default_rng(3)
    files = []
    for y in (0.33, 0.83, 1.33):
        z = 0.85
        while z < 5.1:
            w = rng.uniform(0.04, 0.08)
            files.append(box((7.65, y, z), (7.95, y + rng.uniform(0.25, 0.32), z + w), 3, bottom=False))
            z += w + 0.005
    kit.add("files", *merge(*files), "books")
    sun = OFFICE_SUN_TO / np.linalg.norm(OFFICE_SUN_TO)
    # The portals cover the openings on the room's side of the blinds: the slats see the sky
    # (through its cells), and what they let through by direction is the portals' table.
    return {"camera": ((0.8, 1.5, 0.7), (6.5, 1.0, 6.0)), "sun_to": sun,
            "portals": [(a, b, y0, y1, 0.002) for a, b, y0, y1 in windows]}


MATERIALS = {"wood": (0.42, 0.3, 0.2), "wood_dark": (0.25, 0.16, 0.1), "ceiling": (0.8, 0.8, 0.78),
             "wall": (0.72, 0.7, 0.65), "render": (0.6, 0.58, 0.55), "frame": (0.85, 0.85, 0.85),
             "stone": (0.35, 0.34, 0.32), "terracotta": (0.55, 0.3, 0.2), "stem": (0.3, 0.25, 0.12),
             "curtain": (0.7, 0.65, 0.55), "rug": (0.5, 0.2, 0.15), "sofa": (0.25, 0.3, 0.38),
             "cushion": (0.75, 0.6, 0.3), "books": (0.45, 0.35, 0.3), "carpet": (0.3, 0.3, 0.32),
             "slat": (0.8, 0.8, 0.78), "desk": (0.6, 0.55, 0.45), "monitor": (0.05, 0.05, 0.05),
             "chair": (0.15, 0.15, 0.18)}


def write_stage(kit: MeshKit, out: Path, comment: str, camera, sky_texture: str, sun: tuple | None,
                leaves_png: str | None, portals: list = ()) -> Path:
    """The stage ``out``: the kit's parts, its materials, a DomeLight with ``sky_texture``, a
    DistantLight ``sun`` (toward the sun, irradiance) if given, a PortalLight per opening in
    ``portals`` ((x0, x1, y0, y1, z): a rectangle in the plane z, transmitting toward +Z) and the
    camera ``camera`` (eye, target)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

    from .foliage import leaf_material

    stage = Usd.Stage.CreateNew(str(out))
    stage.SetMetadata("comment", comment)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = "/" + out.stem
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, root).GetPrim())
    mats = {}
    for name, rgb in MATERIALS.items():
        mat = UsdShade.Material.Define(stage, f"{root}/materials/{name}")
        sh = UsdShade.Shader.Define(stage, f"{root}/materials/{name}/preview")
        sh.CreateIdAttr("UsdPreviewSurface")
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*rgb))
        sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        mats[name] = mat
    if leaves_png:
        mats["leaves"] = leaf_material(stage, f"{root}/materials/leaves", leaves_png)
    for name, pts, faces, material, double in kit.parts:
        mesh = UsdGeom.Mesh.Define(stage, f"{root}/geometry/{name}")
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1).astype(np.int32)))
        mesh.CreateSubdivisionSchemeAttr("none")
        mesh.CreateDoubleSidedAttr(bool(double))
        if material == "leaves":
            # Four points per card, in st order (0,0) (1,0) (1,1) (0,1).
            st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                         UsdGeom.Tokens.vertex)
            corner = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
            st.Set(Vt.Vec2fArray.FromNumpy(corner[np.arange(len(pts)) % 4]))
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mats[material])
    dome = UsdLux.DomeLight.Define(stage, f"{root}/sky")
    dome.CreateTextureFileAttr(Sdf.AssetPath(sky_texture))
    dome.CreateTextureFormatAttr("latlong")
    if sun is not None:
        to, irradiance = sun
        light = UsdLux.DistantLight.Define(stage, f"{root}/sun")
        light.CreateAngleAttr(0.53)
        light.CreateIntensityAttr(float(irradiance))
        light.CreateColorAttr(Gf.Vec3f(1.0, 0.95, 0.85))
        # A DistantLight emits along its local -Z: turn local +Z toward the sun.
        z = np.asarray(to, float) / np.linalg.norm(to)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        mtx = np.eye(4)
        mtx[0, :3], mtx[1, :3], mtx[2, :3] = x, y, z
        UsdGeom.Xformable(light).AddTransformOp().Set(Gf.Matrix4d(mtx.tolist()))
    for i, (x0, x1, y0, y1, z) in enumerate(portals):
        portal = UsdLux.PortalLight.Define(stage, f"{root}/portal{i}")
        portal.CreateWidthAttr(float(x1 - x0))
        portal.CreateHeightAttr(float(y1 - y0))
        xf = UsdGeom.Xformable(portal)
        xf.AddTranslateOp().Set(Gf.Vec3d((x0 + x1) / 2, (y0 + y1) / 2, z))
        xf.AddRotateYOp().Set(180.0)                  # local -Z (its transmission) along +Z
    eye, target = (np.asarray(v, float) for v in camera)
    cam = UsdGeom.Camera.Define(stage, f"{root}/camera")
    cam.CreateFocalLengthAttr(14.0)
    cam.CreateHorizontalApertureAttr(25.0)
    cam.CreateVerticalApertureAttr(18.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, 100.0))
    back = eye - target
    back /= np.linalg.norm(back)                     # the camera looks down its -Z
    right = np.cross([0.0, 1.0, 0.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    mtx = np.eye(4)
    mtx[0, :3], mtx[1, :3], mtx[2, :3], mtx[3, :3] = right, up, back, eye
    UsdGeom.Xformable(cam).AddTransformOp().Set(Gf.Matrix4d(mtx.tolist()))
    stage.GetRootLayer().Save()
    return out


def write_daylight_scenes(out_dir: Path, portals: bool = True) -> list[Path]:
    """Write ``living_room_sky.usda`` and ``blinds_office.usda`` (with their sky maps and the
    leaf texture) into ``out_dir``; returns their paths. ``portals``: a PortalLight in each
    window opening (the living room's in its outer face, the office's on the room's side of its
    blinds), as a lighting TD authors them."""
    from ..io.images import write_exr
    from .foliage import write_leaf_png
    from .sky import cloudy_sky_map, sky_map

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / "daylight_leaves.png"
    write_leaf_png(png)
    rooms = [("living_room_sky", "living_room_sky.exr", living_room, lambda sun: cloudy_sky_map(sun, h=256, sun_over_zenith=600.0),
              "A living room ({:,} triangles) lit through two windows by a textured sky with a sun, cut-out "
              "plants before them: texvis_bake.bench.daylight", False, f"./{png.name}"),
             ("blinds_office", "blinds_office_sky.exr", blinds_office, lambda sun: sky_map(sun, h=256, sun_radius_deg=0.0),
              "An office ({:,} triangles) lit by a low sun through venetian blinds and a clear sky: "
              "texvis_bake.bench.daylight", True, None)]
    paths = []
    for name, sky_file, build, sky_of, comment, distant_sun, leaves in rooms:
        kit = MeshKit()
        info = build(kit)
        sky = out_dir / sky_file
        write_exr(sky, sky_of(info["sun_to"]), overwrite=True)
        paths.append(write_stage(kit, out_dir / f"{name}.usda", comment.format(kit.triangles()), info["camera"],
                                 f"./{sky.name}", (info["sun_to"], 10.0) if distant_sun else None, leaves,
                                 info["portals"] if portals else ()))
    return paths


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--no-portals"]
    for p in write_daylight_scenes(Path(args[0] if args else "out/daylight"), "--no-portals" not in sys.argv):
        print("wrote", p)

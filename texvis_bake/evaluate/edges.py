"""Distance from surface points to the nearest concave edge or contact, in bands.

Near a concave edge (a room's corner, a box standing on a floor) the irradiance falls off faster
than anywhere else, and that is where a lightmap's errors show (bright corners, missing contact
shadows). The sweep reads its error by band of this distance.

A point ``x`` on an edge of triangle A (normal ``n_A``) lies on a concave edge when some other
surface B (normal ``n_B``, at an angle of 20-160 degrees to A) comes within ``reach`` of it and
rises *in front* of A (a point ``y`` of B with ``n_A . (y - x) > reach / 4``) while ``x`` is not
behind B (``n_B . (x - y) >= -reach / 4``). Shared mesh edges and contacts between separate meshes
(a block's base on the floor: its side faces' lower edges touch the floor's interior) are found
alike, since B is sampled over its area. Convex edges fail the first test (the other face lies
behind A), coplanar neighbours the angle test.
"""
from __future__ import annotations

import math

import numpy as np

# Band edges as fractions of the scene diagonal: [0, 2.5 %), [2.5, 5 %), [5, 10 %), >= 10 %.
BAND_EDGES = (0.025, 0.05, 0.10)
BAND_NAMES = ("0-2.5%", "2.5-5%", "5-10%", ">10%")
MAX_SAMPLES = 2_000_000
_COS_MIN_ANGLE = math.cos(math.radians(20.0))
_COS_MAX_ANGLE = math.cos(math.radians(160.0))


def _area_samples(tri: np.ndarray, spacing: float, rng: np.random.Generator):
    """About one point per ``spacing``^2 on each triangle (at least one): (points (m,3), the
    triangle of each (m,))."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    count = np.maximum(np.ceil(area / spacing ** 2).astype(np.int64), 1)
    owner = np.repeat(np.arange(len(tri)), count)
    a, b = rng.random(len(owner)), rng.random(len(owner))
    flip = a + b > 1.0
    a[flip], b[flip] = 1.0 - a[flip], 1.0 - b[flip]
    pts = tri[owner, 0] + a[:, None] * e1[owner] + b[:, None] * e2[owner]
    return pts, owner


def _edge_samples(tri: np.ndarray, spacing: float):
    """Points every ``spacing`` along the three edges of each triangle, ends included:
    (points (m,3), the triangle of each (m,))."""
    pts, owner = [], []
    for j in range(3):
        a, b = tri[:, j], tri[:, (j + 1) % 3]
        n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / spacing).astype(np.int64), 1) + 1
        t_owner = np.repeat(np.arange(len(tri)), n)
        start = np.repeat(np.cumsum(n) - n, n)
        s = (np.arange(len(t_owner)) - start) / (n[t_owner] - 1)
        pts.append(a[t_owner] + s[:, None] * (b - a)[t_owner])
        owner.append(t_owner)
    return np.concatenate(pts), np.concatenate(owner)


def concave_edge_points(triangles_m: np.ndarray, normals: np.ndarray, spacing_m: float,
                        seed: int = 0) -> np.ndarray:
    """(m,3) points, ``spacing_m`` apart, along the concave edges and contacts of the
    triangles ``triangles_m`` (t,3,3) m with unit normals ``normals`` (t,3)."""
    from scipy.spatial import cKDTree

    tri = np.asarray(triangles_m, dtype=np.float64).reshape(-1, 3, 3)
    if len(tri) == 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    y, y_tri = _area_samples(tri, spacing_m, rng)
    x, x_tri = _edge_samples(tri, spacing_m)
    reach = 1.5 * spacing_m
    tol = 0.25 * reach
    pairs = cKDTree(x).sparse_distance_matrix(cKDTree(y), reach, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 3))
    xi, yi = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    na, nb = normals[x_tri[xi]], normals[y_tri[yi]]
    cos = np.einsum("ij,ij->i", na, nb)
    d = y[yi] - x[xi]
    ok = ((cos < _COS_MIN_ANGLE) & (cos > _COS_MAX_ANGLE)
          & (np.einsum("ij,ij->i", na, d) > tol) & (np.einsum("ij,ij->i", nb, -d) >= -tol))
    hit = np.zeros(len(x), dtype=bool)
    hit[xi[ok]] = True
    return x[hit]


def edge_distance(triangles_m: np.ndarray, normals: np.ndarray, points_m: np.ndarray,
                  spacing_m: float | None = None) -> np.ndarray:
    """(k,) m: distance from each point (k,3) to the nearest concave edge or contact of the
    triangles (inf where the scene has none). ``spacing_m``: edge sampling step (default 0.25 %
    of the scene diagonal, coarser where the area samples would pass ``MAX_SAMPLES``)."""
    from scipy.spatial import cKDTree

    tri = np.asarray(triangles_m, dtype=np.float64).reshape(-1, 3, 3)
    lo, hi = tri.reshape(-1, 3).min(axis=0), tri.reshape(-1, 3).max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo)) or 1.0
    if spacing_m is None:
        area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
        spacing_m = max(0.0025 * diagonal, math.sqrt(area / MAX_SAMPLES))
    edges = concave_edge_points(tri, normals, spacing_m)
    if len(edges) == 0:
        return np.full(len(points_m), np.inf)
    dist, _ = cKDTree(edges).query(np.asarray(points_m, dtype=np.float64))
    return dist


def distance_bands(distance_m: np.ndarray, diagonal_m: float) -> np.ndarray:
    """(k,) int: band index 0..3 of each distance (``BAND_EDGES`` of the diagonal)."""
    return np.searchsorted(np.asarray(BAND_EDGES) * diagonal_m, distance_m, side="right")

"""Form factors against closed-form answers (Howell's catalogue) and reciprocity."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from texvis_bake.solve.formfactor import point_polygon, points_to_polygons, polygon_to_polygon


def parallel_rectangles(a, b, c):
    """Howell C-11: identical parallel a x b rectangles, directly opposite, distance c."""
    X, Y = a / c, b / c
    return 2 / (math.pi * X * Y) * (
        math.log(math.sqrt((1 + X * X) * (1 + Y * Y) / (1 + X * X + Y * Y)))
        + X * math.sqrt(1 + Y * Y) * math.atan(X / math.sqrt(1 + Y * Y))
        + Y * math.sqrt(1 + X * X) * math.atan(Y / math.sqrt(1 + X * X))
        - X * math.atan(X) - Y * math.atan(Y))


def perpendicular_rectangles(w, h, l):
    """Howell C-14: from rectangle (w x l) to rectangle (h x l), sharing the edge of length l."""
    W, H = w / l, h / l
    A = (1 + W * W) * (1 + H * H) / (1 + W * W + H * H)
    B = (W * W * (1 + W * W + H * H) / ((1 + W * W) * (W * W + H * H))) ** (W * W)
    C = (H * H * (1 + H * H + W * W) / ((1 + H * H) * (H * H + W * W))) ** (H * H)
    return 1 / (math.pi * W) * (W * math.atan(1 / W) + H * math.atan(1 / H)
                                - math.sqrt(H * H + W * W) * math.atan(1 / math.sqrt(H * H + W * W))
                                + 0.25 * math.log(A * B * C))


def rect(x0, x1, y0, y1, z, up=True):
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=float)
    return v if up else v[::-1].copy()


@pytest.mark.parametrize("a,b,c", [(1.0, 1.0, 1.0), (2.0, 0.5, 1.0), (1.0, 1.0, 0.2), (0.3, 0.3, 2.0)])
def test_parallel_rectangles(a, b, c):
    recv = rect(0, a, 0, b, 0.0, up=True)          # faces +z
    emit = rect(0, a, 0, b, c, up=False)           # faces -z
    got = polygon_to_polygon(recv, 4, emit, 4, n=24)
    want = parallel_rectangles(a, b, c)
    assert got == pytest.approx(want, rel=1e-3)


@pytest.mark.parametrize("w,h,l", [(1.0, 1.0, 1.0), (0.5, 2.0, 1.0), (2.0, 1.0, 0.5)])
def test_perpendicular_rectangles_common_edge(w, h, l):
    # R: x in [0,l], y in [0,w], z=0 facing +z; S: x in [0,l], z in [0,h], y=0 facing +y.
    recv = np.array([[0, 0, 0], [l, 0, 0], [l, w, 0], [0, w, 0]], dtype=float)
    emit = np.array([[0, 0, 0], [0, 0, h], [l, 0, h], [l, 0, 0]], dtype=float)
    got = polygon_to_polygon(recv, 4, emit, 4, n=48)
    assert got == pytest.approx(perpendicular_rectangles(w, h, l), rel=1e-3)


@pytest.mark.parametrize("r,h", [(1.0, 1.0), (0.2, 1.0), (3.0, 0.5)])
def test_disk_to_point_on_axis(r, h):
    n = 720
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)[::-1]          # clockwise seen from below
    ring = np.stack([r * np.cos(a), r * np.sin(a), np.full(n, h)], axis=1)
    # The point form factor is additive over a fan of triangles.
    tris = np.stack([np.repeat([[0, 0, h]], n, 0), ring, np.roll(ring, -1, axis=0)], axis=1)
    polys = np.concatenate([tris, tris[:, 2:3]], axis=1)
    f = points_to_polygons(np.zeros((n, 3)), np.repeat([[0, 0, 1.0]], n, 0), polys,
                           np.full(n, 3, np.int8), np.repeat([[0, 0, -1.0]], n, 0), tris.mean(axis=1))
    # Exact for the inscribed n-gon: r^2 -> (apothem-corrected) area; compare with the disk.
    disk = r * r / (h * h + r * r)
    assert f.sum() == pytest.approx(disk, rel=1e-3)


def test_point_polygon_is_clipped_to_the_horizon():
    # A vertical square straddling the receiver's plane: only the half above counts.
    y = np.zeros(3)
    n = np.array([0.0, 0.0, 1.0])
    full = np.array([[1, -1, -1], [1, 1, -1], [1, 1, 1], [1, -1, 1]], dtype=float)
    upper = np.array([[1, -1, 0], [1, 1, 0], [1, 1, 1], [1, -1, 1]], dtype=float)
    assert point_polygon(y, n, full, 4) == pytest.approx(point_polygon(y, n, upper, 4), rel=1e-12)
    assert point_polygon(y, n, full - [0, 0, 1.5], 4) == 0.0          # entirely below


def test_reciprocity():
    rng = np.random.default_rng(3)
    for _ in range(5):
        p = rect(0, 1, 0, 0.5, 0.0)
        q = rect(0, 0.7, 0, 0.4, 0.0, up=False) + rng.uniform([-0.5, -0.5, 0.5], [1.0, 1.0, 1.5])
        a_p, a_q = 0.5, 0.28
        f_pq = polygon_to_polygon(p, 4, q, 4, n=32)
        f_qp = polygon_to_polygon(q, 4, p, 4, n=32)
        assert a_p * f_pq == pytest.approx(a_q * f_qp, rel=1e-3)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-2, 2, allow_nan=False), min_size=15, max_size=15))
def test_point_polygon_finite_and_bounded(vals):
    v = np.asarray(vals)
    y, n = v[:3], v[3:6]
    if np.linalg.norm(n) < 1e-6:
        n = np.array([0.0, 0.0, 1.0])
    n = n / np.linalg.norm(n)
    poly = np.vstack([v[6:9], v[9:12], v[12:15], v[12:15]])
    f = point_polygon(y, n, poly, 3)
    assert np.isfinite(f) and 0.0 <= f <= 1.0


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(-1.5, 1.5, allow_nan=False), min_size=6, max_size=6),
       st.floats(0.05, 1.0), st.floats(0.05, 1.0))
def test_polygon_form_factors_random_pairs_reciprocal_and_bounded(offset, w, h):
    """Random pairs of rectangles: F in [0, 1], finite, and A_p F_pq = A_q F_qp."""
    p = rect(0, 1, 0, 0.5, 0.0)
    # Tilt q about x by a random angle (keeps it a planar convex quad), lifted so that no part of
    # it dips through p's plane (the form factor of crossing polygons is not what this tests).
    ang = offset[3] * 0.6
    lift = 0.5 * h * abs(math.sin(ang))
    q = rect(0, w, 0, h, 0.0, up=False) + np.array([offset[0], offset[1], 0.2 + abs(offset[2]) + lift])
    rot = np.array([[1, 0, 0], [0, math.cos(ang), -math.sin(ang)], [0, math.sin(ang), math.cos(ang)]])
    c = q.mean(axis=0)
    q = (q - c) @ rot.T + c
    f_pq = polygon_to_polygon(p, 4, q, 4, n=24)
    f_qp = polygon_to_polygon(q, 4, p, 4, n=24)
    for f in (f_pq, f_qp):
        assert np.isfinite(f) and 0.0 <= f <= 1.0 + 1e-9
    a_p, a_q = 0.5, w * h
    assert a_p * f_pq == pytest.approx(a_q * f_qp, rel=2e-2, abs=1e-6)

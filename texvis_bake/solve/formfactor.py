"""Form factors: the exact point-to-polygon formula and batched link kernels (numba).

``point_polygon(y, n, poly, nv)`` is the differential form factor from a point y with unit normal
n to a planar polygon (Lambert's contour integral): F = |sum_i acos(a_i . a_i+1) n . (a_i x a_i+1)
/ |a_i x a_i+1|| / (2 pi) with a_i the unit vectors from y to the vertices, after clipping the
polygon to the half-space above y's tangent plane (the part below cannot be seen). It is the
irradiance at y per unit radiosity of a uniform Lambertian polygon facing y, so E(y) = F B.

``points_to_polygons`` evaluates it for arrays of (point, polygon) rows in parallel; the link
oracle's kernels (:mod:`texvis_bake.solve.kernels`) call ``point_polygon`` directly.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

INV_2PI = 1.0 / (2.0 * math.pi)


@njit(cache=True)
def _clip_to_halfspace(y, n, poly, nv, out):
    """Sutherland-Hodgman clip of polygon ``poly[:nv]`` to (x - y).n > 0; returns vertex count."""
    m = 0
    for i in range(nv):
        j = (i + 1) % nv
        di = (poly[i, 0] - y[0]) * n[0] + (poly[i, 1] - y[1]) * n[1] + (poly[i, 2] - y[2]) * n[2]
        dj = (poly[j, 0] - y[0]) * n[0] + (poly[j, 1] - y[1]) * n[1] + (poly[j, 2] - y[2]) * n[2]
        if di > 0.0:
            out[m, 0] = poly[i, 0]
            out[m, 1] = poly[i, 1]
            out[m, 2] = poly[i, 2]
            m += 1
        if (di > 0.0) != (dj > 0.0):
            t = di / (di - dj)
            out[m, 0] = poly[i, 0] + t * (poly[j, 0] - poly[i, 0])
            out[m, 1] = poly[i, 1] + t * (poly[j, 1] - poly[i, 1])
            out[m, 2] = poly[i, 2] + t * (poly[j, 2] - poly[i, 2])
            m += 1
    return m


@njit(cache=True)
def point_polygon(y, n, poly, nv):
    """Point-to-polygon form factor (see module docstring). ``poly`` (>=nv,3)."""
    return point_polygon_buf(y, n, poly, nv, np.empty((8, 3)))


@njit(cache=True)
def point_polygon_buf(y, n, poly, nv, clipped):
    """:func:`point_polygon` with a caller's (8,3) scratch array (no allocation per call)."""
    m = _clip_to_halfspace(y, n, poly, nv, clipped)
    if m < 3:
        return 0.0
    total = 0.0
    # Unit vectors to the clipped vertices; a vertex at y itself contributes nothing.
    for i in range(m):
        j = (i + 1) % m
        ax = clipped[i, 0] - y[0]
        ay = clipped[i, 1] - y[1]
        az = clipped[i, 2] - y[2]
        bx = clipped[j, 0] - y[0]
        by = clipped[j, 1] - y[1]
        bz = clipped[j, 2] - y[2]
        la = math.sqrt(ax * ax + ay * ay + az * az)
        lb = math.sqrt(bx * bx + by * by + bz * bz)
        if la < 1e-300 or lb < 1e-300:
            continue
        ax /= la
        ay /= la
        az /= la
        bx /= lb
        by /= lb
        bz /= lb
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        sc = math.sqrt(cx * cx + cy * cy + cz * cz)
        if sc < 1e-15:
            continue
        cosang = ax * bx + ay * by + az * bz
        ang = math.atan2(sc, cosang)
        total += (n[0] * cx + n[1] * cy + n[2] * cz) * ang / sc
    f = abs(total) * INV_2PI
    return min(f, 1.0)


@njit(cache=True, parallel=True)
def points_to_polygons(points, normals, polys, nverts, poly_normal, poly_centre):
    """F (k,) from each point (with its normal) to the polygon of the same row."""
    k = points.shape[0]
    out = np.zeros(k)
    for i in prange(k):
        y = points[i]
        ce = poly_centre[i]
        ne = poly_normal[i]
        side = (y[0] - ce[0]) * ne[0] + (y[1] - ce[1]) * ne[1] + (y[2] - ce[2]) * ne[2]
        if side > 0.0:
            out[i] = point_polygon(y, normals[i], polys[i], nverts[i])
    return out


def polygon_to_polygon(recv_poly: np.ndarray, recv_nv: int, emit_poly: np.ndarray, emit_nv: int,
                       n: int = 32) -> float:
    """Patch-to-patch form factor F_RS: the mean over R of the point form factor to S (equal to
    the fraction of R's emitted power that reaches S), by n x n Gauss-Legendre quadrature over R.

    For tests and references; the solver uses the array kernels above.
    """
    from ..prepare.elements import polygon_centroid_area
    from ..prepare.patches import polygon_area_normal

    rp = np.asarray(recv_poly, dtype=np.float64).reshape(-1, 3)
    ep = np.asarray(emit_poly, dtype=np.float64).reshape(-1, 3)
    rp4 = np.vstack([rp, rp[-1:]])[:4] if len(rp) == 3 else rp[:4]
    ep4 = np.vstack([ep, ep[-1:]])[:4] if len(ep) == 3 else ep[:4]
    _, rn = polygon_area_normal(rp4[None], np.array([recv_nv]))
    _, en = polygon_area_normal(ep4[None], np.array([emit_nv]))
    ec, _ = polygon_centroid_area(ep4[None], np.array([emit_nv]))
    g, gw = np.polynomial.legendre.leggauss(n)
    g = 0.5 * (g + 1.0)
    gw = 0.5 * gw
    if recv_nv == 4:
        u, w = np.meshgrid(g, g, indexing="ij")
        wu, ww = np.meshgrid(gw, gw, indexing="ij")
        u, w = u.ravel(), w.ravel()
        v = rp4
        pts = ((1 - u)[:, None] * (1 - w)[:, None] * v[0] + u[:, None] * (1 - w)[:, None] * v[1]
               + (u * w)[:, None] * v[2] + ((1 - u) * w)[:, None] * v[3])
        du = (1 - w)[:, None] * (v[1] - v[0]) + w[:, None] * (v[2] - v[3])
        dw = (1 - u)[:, None] * (v[3] - v[0]) + u[:, None] * (v[2] - v[1])
        jac = np.linalg.norm(np.cross(du, dw), axis=1) * (wu * ww).ravel()
    else:
        # Duffy map of the unit square onto the triangle.
        u, w = np.meshgrid(g, g, indexing="ij")
        wu, ww = np.meshgrid(gw, gw, indexing="ij")
        s, t = u.ravel(), (u * w).ravel()
        a, b, c = rp4[0], rp4[1], rp4[2]
        pts = a + s[:, None] * (b - a) + t[:, None] * (c - b)
        jac = np.linalg.norm(np.cross(b - a, c - b)) * u.ravel() * (wu * ww).ravel()
    k = len(pts)
    f = points_to_polygons(pts, np.repeat(rn, k, 0), np.repeat(ep4[None], k, 0),
                           np.full(k, emit_nv, dtype=np.int8), np.repeat(en, k, 0), np.repeat(ec, k, 0))
    return float((f * jac).sum() / jac.sum())

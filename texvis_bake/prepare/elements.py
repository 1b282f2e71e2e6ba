"""Quadtree subdivision of elements and their sample points, in arrays.

A quad splits at its bilinear midpoints into children (0,0), (1,0), (1,1), (0,1) of the (u,v)
square; a triangle (a,b,c) splits at edge midpoints into (a,m_ab,m_ca), (m_ab,b,m_bc),
(m_ca,m_bc,c) and the middle (m_bc,m_ca,m_ab). Point location uses the same numbering
(:func:`descend`).

Sample points of an element are the centroids of its four (virtual) children, weighted by their
area: the midpoint rule on the next level of the quadtree.
"""
from __future__ import annotations

import numpy as np
from numba import njit

QUAD_CHILD_UV = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]])  # lower-left corners


def _bilinear(v: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """P(u,w) for quads v (k,4,3) at parameters u, w (k,) or broadcastable."""
    u = u[..., None]
    w = w[..., None]
    return ((1 - u) * (1 - w) * v[:, 0] + u * (1 - w) * v[:, 1] + u * w * v[:, 2]
            + (1 - u) * w * v[:, 3])


def child_polygons(verts: np.ndarray, nverts: np.ndarray) -> np.ndarray:
    """(k,4,4,3): the four children of each polygon (k,4,3); triangles repeat their 3rd vertex."""
    k = len(verts)
    out = np.empty((k, 4, 4, 3))
    quad = nverts == 4
    if np.any(quad):
        v = verts[quad]
        for c, (u0, w0) in enumerate(QUAD_CHILD_UV):
            corners = [(u0, w0), (u0 + 0.5, w0), (u0 + 0.5, w0 + 0.5), (u0, w0 + 0.5)]
            for j, (u, w) in enumerate(corners):
                out[quad, c, j] = _bilinear(v, np.full(len(v), u), np.full(len(v), w))
    tri = ~quad
    if np.any(tri):
        a, b, c = verts[tri, 0], verts[tri, 1], verts[tri, 2]
        mab, mbc, mca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
        kids = [(a, mab, mca), (mab, b, mbc), (mca, mbc, c), (mbc, mca, mab)]
        for ci, (p, q, r) in enumerate(kids):
            out[tri, ci, 0], out[tri, ci, 1], out[tri, ci, 2], out[tri, ci, 3] = p, q, r, r
    return out


def polygon_centroid_area(poly: np.ndarray, nverts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area centroid (...,3) and area (...) of planar triangles/convex quads (...,4,3)."""
    a, b, c, d = poly[..., 0, :], poly[..., 1, :], poly[..., 2, :], poly[..., 3, :]
    area1 = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)
    cen1 = (a + b + c) / 3.0
    area2 = 0.5 * np.linalg.norm(np.cross(c - a, d - a), axis=-1)
    cen2 = (a + c + d) / 3.0
    quad = (nverts == 4)
    quad = np.broadcast_to(quad.reshape(quad.shape + (1,) * (area1.ndim - quad.ndim)), area1.shape)
    area2 = np.where(quad, area2, 0.0)
    tot = area1 + area2
    cen = (cen1 * area1[..., None] + cen2 * area2[..., None]) / np.maximum(tot, 1e-300)[..., None]
    return cen, tot


def element_samples(verts: np.ndarray, nverts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample points (k,4,3) and weights (k,4) summing to 1 for polygons (k,4,3)."""
    kids = child_polygons(verts, nverts)
    cen, area = polygon_centroid_area(kids, nverts[:, None])
    w = area / np.maximum(area.sum(axis=1, keepdims=True), 1e-300)
    return cen, w


def descend(nverts: np.ndarray, param: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Child index (k,) containing each point and the point's parameters in that child.

    ``param`` (k,3): quads use (u, v, 0) in [0,1]^2; triangles barycentrics (alpha, beta, gamma).
    """
    p = np.asarray(param, dtype=np.float64)
    child = np.zeros(len(p), dtype=np.int64)
    out = np.empty_like(p)
    quad = nverts == 4
    if np.any(quad):
        u, w = p[quad, 0], p[quad, 1]
        iu, iw = u >= 0.5, w >= 0.5
        c = np.where(~iw, np.where(iu, 1, 0), np.where(iu, 2, 3))
        child[quad] = c
        out[quad, 0] = np.clip(2 * u - iu, 0.0, 1.0)
        out[quad, 1] = np.clip(2 * w - iw, 0.0, 1.0)
        out[quad, 2] = 0.0
    tri = ~quad
    if np.any(tri):
        al, be, ga = p[tri, 0], p[tri, 1], p[tri, 2]
        c = np.full(len(al), 3)
        c = np.where(ga >= 0.5, 2, c)
        c = np.where(be >= 0.5, 1, c)
        c = np.where(al >= 0.5, 0, c)
        child[tri] = c
        res = np.stack([1 - 2 * al, 1 - 2 * be, 1 - 2 * ga], axis=1)           # middle child
        res = np.where((c == 0)[:, None], np.stack([2 * al - 1, 2 * be, 2 * ga], axis=1), res)
        res = np.where((c == 1)[:, None], np.stack([2 * al, 2 * be - 1, 2 * ga], axis=1), res)
        res = np.where((c == 2)[:, None], np.stack([2 * al, 2 * be, 2 * ga - 1], axis=1), res)
        res = np.clip(res, 0.0, 1.0)
        out[tri] = res / np.maximum(res.sum(axis=1, keepdims=True), 1e-300)
    return child, out


@njit(cache=True)
def descend_to_leaves(node, param, n_children, first_child, nverts):
    """Walk each point from ``node`` (k,) down to the leaf containing it, updating ``node`` and
    ``param`` (k,3) in place with the same child numbering as :func:`descend` (compiled: the
    lightmap locates every texel this way)."""
    for i in range(node.shape[0]):
        n = node[i]
        a, b, c = param[i, 0], param[i, 1], param[i, 2]
        while n_children[n] > 0:
            if nverts[n] == 4:
                iu = a >= 0.5
                iw = b >= 0.5
                if not iw:
                    k = 1 if iu else 0
                else:
                    k = 2 if iu else 3
                a = min(max(2 * a - (1.0 if iu else 0.0), 0.0), 1.0)
                b = min(max(2 * b - (1.0 if iw else 0.0), 0.0), 1.0)
                c = 0.0
            else:
                if a >= 0.5:
                    k = 0
                    r0, r1, r2 = 2 * a - 1, 2 * b, 2 * c
                elif b >= 0.5:
                    k = 1
                    r0, r1, r2 = 2 * a, 2 * b - 1, 2 * c
                elif c >= 0.5:
                    k = 2
                    r0, r1, r2 = 2 * a, 2 * b, 2 * c - 1
                else:
                    k = 3
                    r0, r1, r2 = 1 - 2 * a, 1 - 2 * b, 1 - 2 * c
                r0 = min(max(r0, 0.0), 1.0)
                r1 = min(max(r1, 0.0), 1.0)
                r2 = min(max(r2, 0.0), 1.0)
                t = max(r0 + r1 + r2, 1e-300)
                a, b, c = r0 / t, r1 / t, r2 / t
            n = first_child[n] + k
        node[i] = n
        param[i, 0], param[i, 1], param[i, 2] = a, b, c


def quad_inverse_bilinear(v: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(u, w) (k,2) of ``points`` (k,3) in convex planar quads ``v`` (k,4,3) (Newton iterations,
    least squares on the 3x2 Jacobian; compiled, since the lightmap asks this for every texel)."""
    v = np.ascontiguousarray(v, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    return _inverse_bilinear(v, points)


@njit(cache=True)
def _inverse_bilinear(v, points):
    k = points.shape[0]
    out = np.empty((k, 2))
    for i in range(k):
        u = 0.5
        w = 0.5
        for _ in range(12):
            du0 = (1 - w) * (v[i, 1, 0] - v[i, 0, 0]) + w * (v[i, 2, 0] - v[i, 3, 0])
            du1 = (1 - w) * (v[i, 1, 1] - v[i, 0, 1]) + w * (v[i, 2, 1] - v[i, 3, 1])
            du2 = (1 - w) * (v[i, 1, 2] - v[i, 0, 2]) + w * (v[i, 2, 2] - v[i, 3, 2])
            dw0 = (1 - u) * (v[i, 3, 0] - v[i, 0, 0]) + u * (v[i, 2, 0] - v[i, 1, 0])
            dw1 = (1 - u) * (v[i, 3, 1] - v[i, 0, 1]) + u * (v[i, 2, 1] - v[i, 1, 1])
            dw2 = (1 - u) * (v[i, 3, 2] - v[i, 0, 2]) + u * (v[i, 2, 2] - v[i, 1, 2])
            a = (1 - u) * (1 - w)
            b = u * (1 - w)
            c = u * w
            d = (1 - u) * w
            r0 = points[i, 0] - (a * v[i, 0, 0] + b * v[i, 1, 0] + c * v[i, 2, 0] + d * v[i, 3, 0])
            r1 = points[i, 1] - (a * v[i, 0, 1] + b * v[i, 1, 1] + c * v[i, 2, 1] + d * v[i, 3, 1])
            r2 = points[i, 2] - (a * v[i, 0, 2] + b * v[i, 1, 2] + c * v[i, 2, 2] + d * v[i, 3, 2])
            a11 = du0 * du0 + du1 * du1 + du2 * du2
            a12 = du0 * dw0 + du1 * dw1 + du2 * dw2
            a22 = dw0 * dw0 + dw1 * dw1 + dw2 * dw2
            b1 = du0 * r0 + du1 * r1 + du2 * r2
            b2 = dw0 * r0 + dw1 * r1 + dw2 * r2
            det = a11 * a22 - a12 * a12
            if abs(det) < 1e-300:
                det = 1e-300
            su = (a22 * b1 - a12 * b2) / det
            sw = (a11 * b2 - a12 * b1) / det
            u += su
            w += sw
            if abs(su) < 1e-13 and abs(sw) < 1e-13:
                break
        out[i, 0] = min(max(u, 0.0), 1.0)
        out[i, 1] = min(max(w, 0.0), 1.0)
    return out

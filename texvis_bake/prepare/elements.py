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
from numba import njit, prange

QUAD_CHILD_UV = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]])  # lower-left corners


def child_polygons(verts: np.ndarray, nverts: np.ndarray) -> np.ndarray:
    """(k,4,4,3): the four children of each polygon (k,4,3); triangles repeat their 3rd vertex."""
    out = np.empty((len(verts), 4, 4, 3))
    if len(verts):
        _child_polygons(np.ascontiguousarray(verts, dtype=np.float64), np.ascontiguousarray(nverts), out)
    return out


@njit(cache=True, parallel=True)
def _child_polygons(verts, nverts, out):
    for i in prange(verts.shape[0]):
        _children(verts[i], nverts[i] == 4, out[i])


@njit(cache=True)
def _children(v, quad, kid):
    """The four children (4,4,3) of polygon ``v`` (4,3) into ``kid``: a quad's at its bilinear
    midpoints, a triangle's at its edge midpoints (the 4th vertex repeats the 3rd)."""
    if quad:
        for ci in range(4):
            u0, w0 = QUAD_CHILD_UV[ci, 0], QUAD_CHILD_UV[ci, 1]
            for j in range(4):
                u = u0 + (0.5 if j == 1 or j == 2 else 0.0)
                w = w0 + (0.5 if j >= 2 else 0.0)
                for x in range(3):
                    kid[ci, j, x] = ((1 - u) * (1 - w) * v[0, x] + u * (1 - w) * v[1, x] + u * w * v[2, x]
                                     + (1 - u) * w * v[3, x])
    else:
        for x in range(3):
            a, b, c = v[0, x], v[1, x], v[2, x]
            mab, mbc, mca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
            kid[0, 0, x], kid[0, 1, x], kid[0, 2, x] = a, mab, mca
            kid[1, 0, x], kid[1, 1, x], kid[1, 2, x] = mab, b, mbc
            kid[2, 0, x], kid[2, 1, x], kid[2, 2, x] = mca, mbc, c
            kid[3, 0, x], kid[3, 1, x], kid[3, 2, x] = mbc, mca, mab
            for ci in range(4):
                kid[ci, 3, x] = kid[ci, 2, x]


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
    _, _, cen, w = element_geometry(verts, nverts)
    return cen, w


def element_geometry(verts: np.ndarray, nverts: np.ndarray):
    """(centre (k,3), area (k,) m^2, samples (k,4,3), sample weights (k,4)) of polygons (k,4,3):
    :func:`polygon_centroid_area` of each polygon and :func:`element_samples`, in one pass
    (the same arithmetic as those array functions, so the same bits)."""
    k = len(verts)
    centre, area = np.empty((k, 3)), np.empty(k)
    samples, weights = np.empty((k, 4, 3)), np.empty((k, 4))
    if k:
        _element_geometry(np.ascontiguousarray(verts, dtype=np.float64), np.ascontiguousarray(nverts),
                          centre, area, samples, weights)
    return centre, area, samples, weights


@njit(cache=True)
def _centroid_area(a, b, c, d, is_quad, cen):
    """polygon_centroid_area of one polygon (a,b,c[,d]) into ``cen`` (3,); returns the area."""
    e0, e1, e2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    f0, f1, f2 = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    x, y, z = e1 * f2 - e2 * f1, e2 * f0 - e0 * f2, e0 * f1 - e1 * f0
    area1 = 0.5 * np.sqrt(x * x + y * y + z * z)
    area2 = 0.0
    if is_quad:
        g0, g1, g2 = d[0] - a[0], d[1] - a[1], d[2] - a[2]
        x, y, z = f1 * g2 - f2 * g1, f2 * g0 - f0 * g2, f0 * g1 - f1 * g0
        area2 = 0.5 * np.sqrt(x * x + y * y + z * z)
    tot = area1 + area2
    inv = max(tot, 1e-300)
    for j in range(3):
        c1 = (a[j] + b[j] + c[j]) / 3.0
        c2 = (a[j] + c[j] + d[j]) / 3.0
        cen[j] = (c1 * area1 + c2 * area2) / inv
    return tot


@njit(cache=True, parallel=True)
def _element_geometry(verts, nverts, centre, area, samples, weights):
    for i in prange(verts.shape[0]):
        v = verts[i]
        quad = nverts[i] == 4
        area[i] = _centroid_area(v[0], v[1], v[2], v[3], quad, centre[i])
        kid = np.empty((4, 4, 3))
        _children(v, quad, kid)
        tot = 0.0
        for ci in range(4):
            weights[i, ci] = _centroid_area(kid[ci, 0], kid[ci, 1], kid[ci, 2], kid[ci, 3], quad, samples[i, ci])
            tot += weights[i, ci]
        inv = max(tot, 1e-300)
        for ci in range(4):
            weights[i, ci] = weights[i, ci] / inv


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
def descend_one(n, a, b, c, n_children, first_child, nverts):
    """Walk a point with parameters a, b, c from node ``n`` down to the leaf containing it, with
    the child numbering of :func:`descend`: (leaf, its parameters a, b, c in the leaf)."""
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
    return n, a, b, c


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
        out[i, 0], out[i, 1] = inverse_bilinear_one(v[i], points[i, 0], points[i, 1], points[i, 2])
    return out


@njit(cache=True)
def inverse_bilinear_one(q, p0, p1, p2):
    """(u, w) of the point (p0, p1, p2) in the convex planar quad ``q`` (4,3)."""
    u = 0.5
    w = 0.5
    for _ in range(12):
        du0 = (1 - w) * (q[1, 0] - q[0, 0]) + w * (q[2, 0] - q[3, 0])
        du1 = (1 - w) * (q[1, 1] - q[0, 1]) + w * (q[2, 1] - q[3, 1])
        du2 = (1 - w) * (q[1, 2] - q[0, 2]) + w * (q[2, 2] - q[3, 2])
        dw0 = (1 - u) * (q[3, 0] - q[0, 0]) + u * (q[2, 0] - q[1, 0])
        dw1 = (1 - u) * (q[3, 1] - q[0, 1]) + u * (q[2, 1] - q[1, 1])
        dw2 = (1 - u) * (q[3, 2] - q[0, 2]) + u * (q[2, 2] - q[1, 2])
        a = (1 - u) * (1 - w)
        b = u * (1 - w)
        c = u * w
        d = (1 - u) * w
        r0 = p0 - (a * q[0, 0] + b * q[1, 0] + c * q[2, 0] + d * q[3, 0])
        r1 = p1 - (a * q[0, 1] + b * q[1, 1] + c * q[2, 1] + d * q[3, 1])
        r2 = p2 - (a * q[0, 2] + b * q[1, 2] + c * q[2, 2] + d * q[3, 2])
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
    return min(max(u, 0.0), 1.0), min(max(w, 0.0), 1.0)

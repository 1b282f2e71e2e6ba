"""The one rasteriser of the convolution stage: area coverage of 2D triangles.

Images are indexed ``[ix, iy]``; pixel ``(i, j)`` covers ``[i, i+1) x [j, j+1)`` in the pixel
coordinates the caller gives the triangles in. Coverage is measured on a 4x4 supersample grid per
pixel (binary point samples alias: at 256^2 they leave about 0.04 max error against ray-traced
visibility, 4x4 coverage about 0.015, DESIGN.md §4.1). Overlapping triangles do not add up: a
supersample is covered or not. A numba kernel rather than OpenGL: images are small (<= 1.5k^2),
there is no context to create, and the result is the same bit for bit on every machine.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ...prepare.raytrace import mask_present

SUPERSAMPLE = 4


@njit(cache=True)
def _union_box(tris, nx, ny):
    """Pixel range (x0, x1, y0, y1), inclusive, of the union of the triangles' boxes within the
    image (x1 < x0 when none is finite and inside): a blocker is often a small part of its
    padded image, so supersamples are kept only there."""
    bx0, bx1, by0, by1 = nx, -1, ny, -1
    for t in range(tris.shape[0]):
        xs = (tris[t, 0, 0], tris[t, 1, 0], tris[t, 2, 0])
        ys = (tris[t, 0, 1], tris[t, 1, 1], tris[t, 2, 1])
        if not (np.isfinite(xs[0]) and np.isfinite(xs[1]) and np.isfinite(xs[2])
                and np.isfinite(ys[0]) and np.isfinite(ys[1]) and np.isfinite(ys[2])):
            continue
        bx0 = min(bx0, max(int(np.floor(min(xs[0], xs[1], xs[2]))), 0))
        bx1 = max(bx1, min(int(np.ceil(max(xs[0], xs[1], xs[2]))), nx - 1))
        by0 = min(by0, max(int(np.floor(min(ys[0], ys[1], ys[2]))), 0))
        by1 = max(by1, min(int(np.ceil(max(ys[0], ys[1], ys[2]))), ny - 1))
    return bx0, bx1, by0, by1


@njit(cache=True)
def _box_average(sub, out, bx0, by0, ss):
    """``out`` pixels from (bx0, by0) on: the mean of their ss x ss supersamples in ``sub``."""
    for i in range(sub.shape[0] // ss):
        for j in range(sub.shape[1] // ss):
            c = 0.0
            for a in range(ss):
                for b in range(ss):
                    c += sub[i * ss + a, j * ss + b]
            out[bx0 + i, by0 + j] = c / (ss * ss)


@njit(cache=True)
def _raster(tris, values, nx, ny, ss, use_values):
    out = np.zeros((nx, ny), dtype=np.float64)
    bx0, bx1, by0, by1 = _union_box(tris, nx, ny)
    if bx1 < bx0 or by1 < by0:
        return out
    wx, wy = (bx1 - bx0 + 1) * ss, (by1 - by0 + 1) * ss
    ox, oy = bx0 * ss, by0 * ss
    sub = np.zeros((wx, wy), dtype=np.float32)
    inv = 1.0 / ss
    for t in range(tris.shape[0]):
        x0, y0 = tris[t, 0, 0], tris[t, 0, 1]
        x1, y1 = tris[t, 1, 0], tris[t, 1, 1]
        x2, y2 = tris[t, 2, 0], tris[t, 2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0 or not np.isfinite(area):
            continue
        if area < 0.0:
            x1, y1, x2, y2 = x2, y2, x1, y1
        val = values[t] if use_values else 1.0
        lo_x = max(int(np.floor(min(x0, x1, x2) * ss)), ox)
        hi_x = min(int(np.ceil(max(x0, x1, x2) * ss)), ox + wx - 1)
        lo_y = max(int(np.floor(min(y0, y1, y2) * ss)), oy)
        hi_y = min(int(np.ceil(max(y0, y1, y2) * ss)), oy + wy - 1)
        for sx in range(lo_x, hi_x + 1):
            px = (sx + 0.5) * inv
            for sy in range(lo_y, hi_y + 1):
                py = (sy + 0.5) * inv
                e0 = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
                e1 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
                e2 = (x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)
                if e0 >= 0.0 and e1 >= 0.0 and e2 >= 0.0:
                    sub[sx - ox, sy - oy] = val
    _box_average(sub, out, bx0, by0, ss)
    return out


def coverage(tris_px: np.ndarray, shape: tuple[int, int], alpha=None, inv_depth: np.ndarray | None = None) -> np.ndarray:
    """Fraction (nx, ny) float64 of each pixel covered by the union of ``tris_px`` (k,3,2).

    ``alpha`` (a :class:`.blockers.BlockerAlpha` of the triangles): a supersample covers only
    where the triangle's alpha texture is present there; ``inv_depth`` (k,3) the reciprocal
    depth of each corner when the triangles are a perspective projection (texture coordinates
    are interpolated perspective-correct), None for an orthographic one."""
    tris = np.ascontiguousarray(tris_px, dtype=np.float64).reshape(-1, 3, 2)
    if alpha is None or not np.any(alpha.mask >= 0):
        return _raster(tris, np.zeros(len(tris)), int(shape[0]), int(shape[1]), SUPERSAMPLE, False)
    m = alpha.masks
    w = np.ones((len(tris), 3)) if inv_depth is None else np.ascontiguousarray(inv_depth, dtype=np.float64).reshape(-1, 3)
    return _raster_alpha(tris, np.ascontiguousarray(alpha.uv, dtype=np.float64), w,
                         np.ascontiguousarray(alpha.mask, dtype=np.int32), m.texels, m.offset, m.width,
                         m.height, int(shape[0]), int(shape[1]), SUPERSAMPLE)


@njit(cache=True)
def _raster_alpha(tris, uv, wts, mask, texels, offset, width, height, nx, ny, ss):
    """:func:`_raster`'s coverage, a supersample counting where the triangle's alpha mask (nearest
    texel, repeated) is present at its perspective-correct texture coordinates."""
    out = np.zeros((nx, ny), dtype=np.float64)
    bx0, bx1, by0, by1 = _union_box(tris, nx, ny)
    if bx1 < bx0 or by1 < by0:
        return out
    ox, oy = bx0 * ss, by0 * ss
    wx, wy = (bx1 - bx0 + 1) * ss, (by1 - by0 + 1) * ss
    sub = np.zeros((wx, wy), dtype=np.uint8)
    inv = 1.0 / ss
    for t in range(tris.shape[0]):
        x0, y0 = tris[t, 0, 0], tris[t, 0, 1]
        x1, y1 = tris[t, 1, 0], tris[t, 1, 1]
        x2, y2 = tris[t, 2, 0], tris[t, 2, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0 or not np.isfinite(area):
            continue
        m = mask[t]
        w = width[m] if m >= 0 else 1
        h = height[m] if m >= 0 else 1
        const = m < 0 or w * h == 1
        if const and m >= 0 and texels[offset[m]] == 0:
            continue                     # cut away everywhere
        lo_x = max(int(np.floor(min(x0, x1, x2) * ss)), ox)
        hi_x = min(int(np.ceil(max(x0, x1, x2) * ss)), ox + wx - 1)
        lo_y = max(int(np.floor(min(y0, y1, y2) * ss)), oy)
        hi_y = min(int(np.ceil(max(y0, y1, y2) * ss)), oy + wy - 1)
        for sx in range(lo_x, hi_x + 1):
            px = (sx + 0.5) * inv
            for sy in range(lo_y, hi_y + 1):
                py = (sy + 0.5) * inv
                # barycentrics of the three corners (signed areas over the whole)
                l0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                l1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                l2 = 1.0 - l0 - l1
                if l0 < 0.0 or l1 < 0.0 or l2 < 0.0:
                    continue
                if not const:
                    q0, q1, q2 = l0 * wts[t, 0], l1 * wts[t, 1], l2 * wts[t, 2]
                    qs = q0 + q1 + q2
                    if qs > 0.0:
                        q0, q1, q2 = q0 / qs, q1 / qs, q2 / qs
                    s = q0 * uv[t, 0, 0] + q1 * uv[t, 1, 0] + q2 * uv[t, 2, 0]
                    v = q0 * uv[t, 0, 1] + q1 * uv[t, 1, 1] + q2 * uv[t, 2, 1]
                    if not mask_present(texels, offset[m], w, h, s, v):
                        continue
                sub[sx - ox, sy - oy] = 1
    _box_average(sub, out, bx0, by0, ss)
    return out


def value_image(tris_px: np.ndarray, values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Coverage-weighted value (nx, ny) of non-overlapping triangles ``tris_px`` (k,3,2) carrying
    ``values`` (k,) (a source's radiosity: the grey-level source image)."""
    tris = np.ascontiguousarray(tris_px, dtype=np.float64).reshape(-1, 3, 2)
    vals = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    return _raster(tris, vals, int(shape[0]), int(shape[1]), SUPERSAMPLE, True)


@njit(cache=True)
def _disk(nx, ny, cx, cy, r, ss):
    out = np.zeros((nx, ny))
    inv = 1.0 / ss
    for i in range(nx):
        for j in range(ny):
            c = 0
            for a in range(ss):
                for b in range(ss):
                    dx = i + (a + 0.5) * inv - cx
                    dy = j + (b + 0.5) * inv - cy
                    if dx * dx + dy * dy <= r * r:
                        c += 1
            out[i, j] = c / (ss * ss)
    return out


def disk_image(shape: tuple[int, int], centre_px: tuple[float, float], radius_px: float) -> np.ndarray:
    """Coverage (nx, ny) of a disk (the image of a distant light's cone)."""
    return _disk(int(shape[0]), int(shape[1]), float(centre_px[0]), float(centre_px[1]),
                 float(radius_px), SUPERSAMPLE)


@njit(cache=True)
def _depth(tris, depths, nx, ny):
    out = np.full((nx, ny), -np.inf)
    for t in range(tris.shape[0]):
        x0, y0 = tris[t, 0, 0], tris[t, 0, 1]
        x1, y1 = tris[t, 1, 0], tris[t, 1, 1]
        x2, y2 = tris[t, 2, 0], tris[t, 2, 1]
        d0, d1, d2 = depths[t, 0], depths[t, 1], depths[t, 2]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0 or not np.isfinite(area):
            continue
        lo_x = max(int(np.floor(min(x0, x1, x2) - 0.5)), 0)
        hi_x = min(int(np.ceil(max(x0, x1, x2) - 0.5)), nx - 1)
        lo_y = max(int(np.floor(min(y0, y1, y2) - 0.5)), 0)
        hi_y = min(int(np.ceil(max(y0, y1, y2) - 0.5)), ny - 1)
        for ix in range(lo_x, hi_x + 1):
            px = ix + 0.5
            for iy in range(lo_y, hi_y + 1):
                py = iy + 0.5
                b0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
                b1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
                b2 = 1.0 - b0 - b1
                if b0 >= 0.0 and b1 >= 0.0 and b2 >= 0.0:
                    d = b0 * d0 + b1 * d1 + b2 * d2
                    if d > out[ix, iy]:
                        out[ix, iy] = d
    for ix in range(nx):
        for iy in range(ny):
            if out[ix, iy] == -np.inf:
                out[ix, iy] = np.nan
    return out


def depth_image(tris_px: np.ndarray, depths: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Largest interpolated ``depths`` (k,3) of triangles (k,3,2) at each pixel centre (the
    surface nearest the receiver), NaN where nothing covers it."""
    tris = np.ascontiguousarray(tris_px, dtype=np.float64).reshape(-1, 3, 2)
    d = np.ascontiguousarray(depths, dtype=np.float64).reshape(-1, 3)
    return _depth(tris, d, int(shape[0]), int(shape[1]))

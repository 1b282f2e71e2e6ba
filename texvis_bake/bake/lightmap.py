"""Lightmap texels: which surface point each texel shows, its light, and padding fill.

Every texel that a triangle of the atlas touches gets a surface point (scene triangle,
barycentrics): the texel centre when it lies inside a triangle, otherwise the nearest point of the
nearest triangle within one texel (conservative coverage: thin and tiny triangles still get
texels, and bilinear filtering at a chart's edge reads texels of that chart). The points are
evaluated through :meth:`Solution.evaluate` (smooth-shaded, radiosity textures included), and
the texels no triangle touches are filled from their filled neighbours, ring by ring, over the
padding, so a bilinear lookup anywhere on a chart never reads an empty texel.

What a texel holds (``irradiance_w_m2``): the light the renderer multiplies by the albedo,
``(B - M) / rho`` per channel, B the radiosity and M the surface's own exitance (W/m^2, i.e.
the incident irradiance). Emission is not in the lightmap; renderers add it from the material.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .atlas import Atlas
from .final_gather import gather_correction
from .sides import SIDES_BOTH, shows_back


@dataclass
class Lightmap:
    """``irradiance_w_m2`` (h,w,3) float32; ``covered`` (h,w) bool texels with a surface point;
    ``filled`` (h,w) bool covered, black (a dark side's texel) or filled from neighbours; ``face`` (h,w) int32 scene triangle
    of covered texels (else -1); ``bary`` (h,w,3) float32 barycentrics."""
    irradiance_w_m2: np.ndarray
    covered: np.ndarray
    filled: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    atlas: Atlas
    back: np.ndarray | None = None      # (h,w) bool covered texels that show the back patch


@njit(cache=True)
def _closest_bary(px, py, ax, ay, bx, by, cx, cy):
    """Barycentrics of the point of triangle abc nearest to p, and the squared distance."""
    v0x, v0y = bx - ax, by - ay
    v1x, v1y = cx - ax, cy - ay
    v2x, v2y = px - ax, py - ay
    den = v0x * v1y - v1x * v0y
    if den != 0.0:
        b1 = (v2x * v1y - v1x * v2y) / den
        b2 = (v0x * v2y - v2x * v0y) / den
        b0 = 1.0 - b1 - b2
        if b0 >= 0.0 and b1 >= 0.0 and b2 >= 0.0:
            return b0, b1, b2, 0.0
    # Outside (or degenerate): nearest point over the three edges.
    best = np.inf
    r0 = r1 = r2 = 1.0 / 3.0
    for e in range(3):
        if e == 0:
            sx, sy, tx, ty = ax, ay, bx, by
        elif e == 1:
            sx, sy, tx, ty = bx, by, cx, cy
        else:
            sx, sy, tx, ty = cx, cy, ax, ay
        dx, dy = tx - sx, ty - sy
        ln2 = dx * dx + dy * dy
        t = 0.0
        if ln2 > 0.0:
            t = min(max(((px - sx) * dx + (py - sy) * dy) / ln2, 0.0), 1.0)
        qx, qy = sx + t * dx, sy + t * dy
        d2 = (px - qx) * (px - qx) + (py - qy) * (py - qy)
        if d2 < best:
            best = d2
            if e == 0:
                r0, r1, r2 = 1.0 - t, t, 0.0
            elif e == 1:
                r0, r1, r2 = 0.0, 1.0 - t, t
            else:
                r0, r1, r2 = t, 0.0, 1.0 - t
    return r0, r1, r2, best


@njit(cache=True)
def rasterize(uv_px, tri_ids, width, height, reach):
    """Per texel: the scene triangle (or -1) and barycentrics of its surface point; a texel
    takes the triangle whose nearest point is nearest its centre, within ``reach`` texels."""
    face = np.full((height, width), -1, dtype=np.int32)
    bary = np.zeros((height, width, 3), dtype=np.float32)
    dist = np.full((height, width), np.inf)
    r2 = reach * reach
    for i in range(uv_px.shape[0]):
        ax, ay = uv_px[i, 0, 0], uv_px[i, 0, 1]
        bx, by = uv_px[i, 1, 0], uv_px[i, 1, 1]
        cx, cy = uv_px[i, 2, 0], uv_px[i, 2, 1]
        x0 = max(int(np.floor(min(ax, bx, cx) - reach)), 0)
        x1 = min(int(np.ceil(max(ax, bx, cx) + reach)), width - 1)
        y0 = max(int(np.floor(min(ay, by, cy) - reach)), 0)
        y1 = min(int(np.ceil(max(ay, by, cy) + reach)), height - 1)
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                b0, b1, b2, d2 = _closest_bary(x + 0.5, y + 0.5, ax, ay, bx, by, cx, cy)
                if d2 <= r2 and d2 < dist[y, x]:
                    dist[y, x] = d2
                    face[y, x] = tri_ids[i]
                    bary[y, x, 0] = b0
                    bary[y, x, 1] = b1
                    bary[y, x, 2] = b2
    return face, bary


def dilate(image: np.ndarray, filled: np.ndarray, rings: int) -> tuple[np.ndarray, np.ndarray]:
    """Fill empty texels from the mean of their filled 8-neighbours, ``rings`` times."""
    img = image.copy()
    ok = filled.copy()
    h, w = ok.shape
    for _ in range(rings):
        if ok.all():
            break
        acc = np.zeros_like(img)
        cnt = np.zeros((h, w), dtype=np.float32)
        pad_i = np.pad(img * ok[..., None], ((1, 1), (1, 1), (0, 0)))
        pad_m = np.pad(ok.astype(np.float32), 1)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                acc += pad_i[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
                cnt += pad_m[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
        new = ~ok & (cnt > 0)
        img[new] = acc[new] / cnt[new, None]
        ok = ok | new
    return img, ok


def bake_lightmap(solution, atlas: Atlas, tri_mask: np.ndarray | None = None, gather=None,
                  progress=None) -> Lightmap:
    """Evaluate the solution at every covered texel of ``atlas`` and fill the padding. With a
    two-sided layout (``atlas.sides``) the second charts show the back patches and the black
    chart's texels hold zero. ``gather`` (:class:`.final_gather.FinalGather`): each texel's
    direct light is gathered at its own point; ``progress(fraction)`` follows the gather."""
    scene = solution.prepared.scene
    t = scene.n_triangles
    ids = np.arange(t) if tri_mask is None else np.nonzero(tri_mask)[0]
    uv_px = atlas.uv_texels()[ids]
    second = np.zeros(0, dtype=np.int64)
    if atlas.sides is not None:
        second = np.nonzero(atlas.sides == SIDES_BOTH)[0]
        scale = np.array([atlas.width, atlas.height], dtype=np.float64)
        uv_px = np.concatenate([uv_px, atlas.uv_second[second] * scale])
        ids = np.concatenate([ids, t + second])        # ids >= t: a second chart (the back)
    # Reach: a texel's half diagonal, so every texel a triangle overlaps takes a point of it.
    face, bary = rasterize(np.ascontiguousarray(uv_px), ids.astype(np.int64), atlas.width, atlas.height,
                           0.7072)
    covered = face >= 0
    code = face[covered].astype(np.int64)
    fid = code % t if t else code
    bc = bary[covered].astype(np.float64)
    back = shows_back(solution, fid, atlas.sides)
    back[code >= t] = True
    # The gathered convolution links' textures are not read: the gather replaces their light.
    skip = gather is not None and gather.conv_gathered is not None
    b = solution.evaluate(fid, bc, back=back, texture_links=~gather.conv_gathered if skip else None)
    rho = scene.tri_reflectance()[fid]
    m = scene.tri_exitance()[fid]
    irr = np.where(rho > 0, (b - m) / np.where(rho > 0, rho, 1.0), 0.0)
    if gather is not None:
        irr = irr + gather_correction(gather, fid, bc, back, solution.prepared.rays, textures_in_solution=not skip,
                                      progress=progress)
    img = np.zeros((atlas.height, atlas.width, 3), dtype=np.float32)
    img[covered] = np.maximum(irr, 0.0)
    face[covered] = fid
    back_img = np.zeros(face.shape, dtype=bool)
    back_img[covered] = back
    known = covered.copy()
    if atlas.black_uv is not None:
        known |= black_texels(atlas)
    img, filled = dilate(img, known, atlas.padding + 1)
    return Lightmap(img, covered, filled, face, bary, atlas, back_img)


def black_texels(atlas: Atlas) -> np.ndarray:
    """(h,w) bool: the texels a bilinear read at ``atlas.black_uv`` touches (they hold 0)."""
    cx, cy = atlas.black_uv[0] * atlas.width, atlas.black_uv[1] * atlas.height
    x = np.arange(atlas.width) + 0.5
    y = np.arange(atlas.height) + 0.5
    return (np.abs(y - cy)[:, None] <= 1.0) & (np.abs(x - cx)[None, :] <= 1.0)


def receiving_triangles(scene) -> np.ndarray:
    """(t,) bool: triangles that reflect light (they get texels; black ones need none)."""
    return scene.tri_reflectance().max(axis=1) > 0


def auto_density(scene, mask: np.ndarray, side: int = 1024) -> float:
    """Texels per meter for about a ``side``^2 atlas of the masked triangles (charts fill about
    half of a packed atlas)."""
    area = float(scene.triangle_areas()[mask].sum())
    return float(np.sqrt(0.5 * side * side / max(area, 1e-12)))


def png_scale_w_m2(display_white_w_m2: float, irradiance_w_m2: np.ndarray | None = None) -> float:
    """Irradiance shown as 1.0 in the 8-bit PNG: display white x 2^k, the smallest k >= 1 for
    which the 99.9th percentile of the lightmap does not clip (k = 1: a surface of albedo 0.5
    at display white is at 1.0). Renderers multiply the PNG by it (glTF: MOZ_lightmap
    ``intensity`` = scale / display white)."""
    ratio = 2.0
    if irradiance_w_m2 is not None and irradiance_w_m2.size:
        p999 = float(np.percentile(irradiance_w_m2.max(axis=-1), 99.9)) / display_white_w_m2
        if np.isfinite(p999) and p999 > 2.0:
            ratio = 2.0 ** min(math.ceil(math.log2(p999)), 16)
    return ratio * display_white_w_m2

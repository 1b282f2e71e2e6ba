"""Error figures of a bake against a :class:`~texvis_bake.evaluate.reference_sets.ReferenceSet`.

All on luminance (Rec. 709) of radiosity B, W/m^2:

* ``rel_rmse``   sqrt(mean (B - B_ref)^2) / mean B_ref over all points;
* ``p95``        95th percentile of |B - B_ref| / display white;
* ``mean_abs``   mean |B - B_ref| / display white;
* ``penumbra``   mean |B - B_ref| / display white over the penumbra points only;
* ``mean_rel``   mean |B - B_ref| / max(B_ref, 1 % of display white) (``p95_rel`` its 95th
  percentile; the floor keeps points in deep shadow from dominating);
* ``bias``       sum B / sum B_ref - 1;
* by band of distance to the nearest concave edge (:mod:`.edges`), when bands are given:
  ``band{i}_mean_rel``, ``band{i}_bias``, ``band{i}_points``.

``lightmap_radiosity`` reads B at the points the way the asset delivers it: the lightmap texel
(bilinear, at the point's lightmap coordinate) x albedo + emission.
"""
from __future__ import annotations

import numpy as np

from ..solve.exposure import luminance


def bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(k,c) bilinear samples of ``image`` (h,w,c) at texel coordinates ``xy`` (k,2) (texel
    centres at +0.5), clamped at the borders — what a GPU's linear filter does."""
    h, w = image.shape[:2]
    x = np.clip(xy[:, 0] - 0.5, 0, w - 1)
    y = np.clip(xy[:, 1] - 0.5, 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 1)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 1)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    return ((1 - fx) * (1 - fy) * image[y0, x0] + fx * (1 - fy) * image[y0, x1]
            + (1 - fx) * fy * image[y1, x0] + fx * fy * image[y1, x1])


def lightmap_radiosity(scene, lightmap, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(k,3) radiosity W/m^2 read from ``lightmap`` at points (tri, bary) on the front side."""
    atlas = lightmap.atlas
    corners = atlas.render_uv(False)[tri] * np.array([atlas.width, atlas.height], dtype=np.float64)
    uv = np.einsum("ij,ijk->ik", bary, corners)
    e = bilinear(lightmap.irradiance_w_m2.astype(np.float64), uv)
    return scene.tri_reflectance()[tri] * e + scene.tri_exitance()[tri]


REL_FLOOR = 0.01    # of display white: the smallest reference value relative errors divide by


def error_figures(radiosity_w_m2: np.ndarray, ref, display_white_w_m2: float,
                  bands: np.ndarray | None = None) -> dict:
    b = luminance(radiosity_w_m2)
    r = luminance(ref.radiosity_w_m2)
    d = np.abs(b - r)
    pen = ref.penumbra
    rel = d / np.maximum(r, REL_FLOOR * display_white_w_m2)
    out = {}
    if bands is not None:
        from .edges import BAND_NAMES

        for i in range(len(BAND_NAMES)):
            m = bands == i
            out[f"band{i}_points"] = int(m.sum())
            out[f"band{i}_mean_rel"] = float(rel[m].mean()) if m.any() else float("nan")
            out[f"band{i}_bias"] = float(b[m].sum() / r[m].sum() - 1.0) if m.any() and r[m].sum() > 0 else float("nan")
    return {"mean_rel": float(rel.mean()), "p95_rel": float(np.percentile(rel, 95)),
            "bias": float(b.sum() / max(float(r.sum()), 1e-300) - 1.0), **out,
            "rel_rmse": float(np.sqrt(np.mean((b - r) ** 2)) / max(float(np.mean(r)), 1e-300)),
            "p95": float(np.percentile(d, 95) / display_white_w_m2),
            "mean_abs": float(d.mean() / display_white_w_m2),
            "penumbra": float(d[pen].mean() / display_white_w_m2) if pen.any() else float("nan"),
            "penumbra_points": int(pen.sum()), "points": int(len(d)),
            "reference_noise": float(np.mean(luminance(ref.stderr_w_m2)) / display_white_w_m2),
            "reference_noise_rel": float(np.mean(luminance(ref.stderr_w_m2)
                                                 / np.maximum(r, REL_FLOOR * display_white_w_m2)))}

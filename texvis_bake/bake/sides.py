"""Which side of a double-sided triangle the lightmap shows, and where it needs two texel sets.

A double-sided triangle has a radiosity on each side (two patches in the solver). A lightmap
with one texel per point can show only one of them; a thin panel lit on both sides (a shelf, a
door, a curtain, a lamp shade) then shows one side's light on both. So the lightmap keeps, per
triangle, one of four layouts (``SIDES_*``):

* ``SIDES_SHARED``: one texel set for both sides, showing the side ``Patches.shown_back`` picks
  (single-sided triangles; a side the solver dropped as enclosed; both sides dark);
* ``SIDES_FRONT_ONLY`` / ``SIDES_BACK_ONLY``: one side is dark (no light reaches it: the outside
  of a room's walls), the other gets the texels; the dark side reads a black texel;
* ``SIDES_BOTH``: both sides are lit: each gets its own texels (a second chart of the triangle).

The exported mesh then draws each side as its own single-sided triangle (see
:mod:`texvis_bake.bake.asset`).
"""
from __future__ import annotations

import numpy as np

from ..solve.exposure import luminance

SIDES_SHARED, SIDES_FRONT_ONLY, SIDES_BACK_ONLY, SIDES_BOTH = 0, 1, 2, 3

# A side is dark when no leaf of it gets irradiance above this share of display white: at that
# level a renderer shows black (1/1000 of white is below one step of an 8-bit sRGB image).
DARK_IRRADIANCE_FRACTION = 1e-3


def side_irradiance_max(solution) -> np.ndarray:
    """(p,) float64 W/m^2: the highest irradiance luminance over the leaves of each patch (leaf
    means, convolution-link light included)."""
    h = solution.hierarchy
    nd = h.nodes
    n = nd.n
    leaf = np.nonzero((nd.n_children[:n] == 0) & (nd.patch[:n] >= 0))[0]
    rho = np.maximum(luminance(nd.rho[:n][leaf]), 1e-12)
    irr = luminance(solution.b[leaf] - nd.exitance[:n][leaf]) / rho
    out = np.zeros(len(h.patches))
    np.maximum.at(out, nd.patch[:n][leaf], irr)
    return out


def lightmap_sides(solution, mask: np.ndarray) -> np.ndarray:
    """(t,) int8 layout (``SIDES_*``) of every scene triangle; ``mask`` (t,) bool the triangles
    that get texels at all (the others: ``SIDES_SHARED``)."""
    pt = solution.hierarchy.patches
    t = len(pt.tri_front)
    sides = np.zeros(t, dtype=np.int8)
    both = mask & (pt.tri_front >= 0) & (pt.tri_back >= 0)
    if not both.any():
        return sides
    lit = side_irradiance_max(solution) > DARK_IRRADIANCE_FRACTION * solution.params.display_white_w_m2
    lit |= pt.exitance.max(axis=1) > 0                   # an emitting side is never dark
    f_lit = lit[np.maximum(pt.tri_front, 0)] & both
    b_lit = lit[np.maximum(pt.tri_back, 0)] & both
    sides[f_lit & ~b_lit] = SIDES_FRONT_ONLY
    sides[~f_lit & b_lit] = SIDES_BACK_ONLY
    sides[f_lit & b_lit] = SIDES_BOTH
    return sides


def shows_back(solution, tri: np.ndarray, sides: np.ndarray | None, second: bool = False) -> np.ndarray:
    """(k,) bool: the texels of triangles ``tri`` (their first chart, or with ``second`` their
    second chart) show the back patch."""
    tri = np.asarray(tri, dtype=np.int64)
    if second:
        return np.ones(len(tri), dtype=bool)
    shared = solution.hierarchy.patches.shown_back(tri)
    if sides is None:
        return shared
    s = sides[tri]
    return np.where(s == SIDES_SHARED, shared, s == SIDES_BACK_ONLY)

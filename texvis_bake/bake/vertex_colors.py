"""Bake stage (vertex form): each object's leaf elements as a mesh with per-vertex radiosity.

The mesh is the solver's final subdivision (front sides), with vertices shared inside a smoothing
group so that viewers interpolate smoothly. Leaves carrying radiosity textures (convolution
links) are split further for output, down to about their display grid (seed §6.2.2), so that
the shadow a texture holds shows in per-vertex colours. Radiosity at each vertex comes from
``Solution.evaluate`` — the only read-out of the answer.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..prepare.elements import child_polygons
from ..prepare.hierarchy import ELEMENT
from ..solve.solution import Solution


@dataclass
class BakedMesh:
    """One object: points (k,3) m (world), face vertex counts (f,), indices, radiosity (k,3) W/m^2."""

    name: str
    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    radiosity: np.ndarray
    double_sided: bool


@dataclass
class VertexBake:
    meshes: list[BakedMesh]
    display_white_w_m2: float


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentrics (k,3) of points p (k,3) in triangles (k,3,3) (projected onto their plane)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) < 1e-300, 1e-300, d00 * d11 - d01 * d01)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.stack([1 - v - w, v, w], axis=1)


def locate_on_triangles(solution: Solution, patch: np.ndarray, points: np.ndarray):
    """(scene triangle (k,), barycentrics (k,3)) of points lying on front patches ``patch``."""
    scene = solution.prepared.scene
    pt = solution.hierarchy.patches
    t = scene.n_triangles
    # Up to two triangles per patch.
    tri_of_patch = np.full((len(pt), 2), -1, dtype=np.int64)
    order = np.argsort(pt.tri_front, kind="stable")
    order = order[pt.tri_front[order] >= 0]         # triangles whose front side was dropped
    tp = pt.tri_front[order]
    first = np.searchsorted(tp, np.arange(len(pt)))
    count = np.bincount(tp, minlength=len(pt))
    has = count > 0
    tri_of_patch[has, 0] = order[first[has]]
    two = count > 1
    tri_of_patch[two, 1] = order[first[two] + 1]
    best_t = tri_of_patch[patch, 0]
    best_b = _barycentric(points, scene.positions[scene.triangles[best_t]])
    alt = tri_of_patch[patch, 1]
    m = alt >= 0
    if np.any(m):
        bb = _barycentric(points[m], scene.positions[scene.triangles[alt[m]]])
        better = bb.min(axis=1) > best_b[m].min(axis=1)
        idx = np.nonzero(m)[0][better]
        best_t[idx] = alt[m][better]
        best_b[idx] = bb[better]
    del t
    b = np.clip(best_b, 0.0, 1.0)
    return best_t, b / b.sum(axis=1, keepdims=True)


def bake_vertex_colors(solution: Solution) -> VertexBake:
    h = solution.hierarchy
    nd = h.nodes
    pt = h.patches
    scene = solution.prepared.scene
    n = nd.n
    leaf = np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] == ELEMENT))[0]
    leaf = leaf[~pt.is_back[nd.patch[leaf]]]
    obj = pt.object[nd.patch[leaf]]
    order = np.lexsort((leaf, obj))
    leaf, obj = leaf[order], obj[order]
    scale = 1e-7 * (h.diagonal_m or 1.0)
    meshes = []
    bounds = np.searchsorted(obj, np.arange(len(scene.object_names) + 1))
    for o in range(len(scene.object_names)):
        ids = leaf[bounds[o]:bounds[o + 1]]
        if len(ids) == 0:
            continue
        polys, nv, patch_of = _display_polygons(solution, ids)
        valid = np.arange(4)[None, :] < nv[:, None]
        corners = polys[valid]                                  # (c,3)
        group = np.repeat(pt.smooth_group[patch_of], nv)
        patch = np.repeat(patch_of, nv)
        key = np.column_stack([group, np.round(corners / scale).astype(np.int64)])
        uniq, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.reshape(-1)
        pts = corners[first]
        tri, bary = locate_on_triangles(solution, patch[first], pts)
        rad = solution.evaluate(tri, bary)
        ds = bool(scene.tri_double_sided[tri].any())
        meshes.append(BakedMesh(scene.object_names[o], pts, nv.astype(np.int32), inv.astype(np.int32),
                                rad, ds))
        del uniq
    return VertexBake(meshes, solution.params.display_white_w_m2)


def _display_polygons(solution: Solution, ids: np.ndarray):
    """Polygons (k,4,3), vertex counts (k,) and patches (k,) to output for leaves ``ids``: each
    leaf as is, or split into 4^L pieces where it carries a texture whose display grid is g x g
    (L = ceil(log2 g), at most 5)."""
    nd = solution.hierarchy.nodes
    polys, nv, patch = nd.verts[ids], nd.nverts[ids].astype(np.int64), nd.patch[ids]
    tex = solution.textures
    if tex is None or not len(tex) or not len(tex.entry_leaf):
        return polys, nv, patch
    level = np.zeros(nd.n, dtype=np.int64)
    g = np.asarray(tex.grid_sizes, dtype=np.float64)
    np.maximum.at(level, tex.entry_leaf, np.minimum(np.ceil(np.log2(np.maximum(g, 1.0))), 5).astype(np.int64))
    lv = level[ids]
    for _ in range(int(lv.max(initial=0))):
        split = lv > 0
        if not np.any(split):
            break
        kids = child_polygons(polys[split], nv[split]).reshape(-1, 4, 3)
        polys = np.concatenate([polys[~split], kids])
        nv = np.concatenate([nv[~split], np.repeat(nv[split], 4)])
        patch = np.concatenate([patch[~split], np.repeat(patch[split], 4)])
        lv = np.concatenate([lv[~split], np.repeat(lv[split] - 1, 4)])
    return polys, nv, patch

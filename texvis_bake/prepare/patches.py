"""Input polygons of the radiosity solver (DESIGN.md §3): triangles, with adjacent coplanar
triangle pairs of the same object and material merged into convex quads. Double-sided triangles
get a second, back-facing patch.

Patch geometry is a fixed (4,3) vertex block; triangles repeat their last vertex so that every
polygon routine handles both. A quad's vertices (v0, v1, v2, v3) are counter-clockwise and define
the bilinear map P(u,v) = (1-u)(1-v) v0 + u(1-v) v1 + uv v2 + (1-u)v v3 used by subdivision and
by point location (``Solution.evaluate``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..scene import Scene

COPLANAR_COS = 1.0 - 1e-6
CREASE_COS = float(np.cos(np.radians(35.0)))  # smoothing groups do not cross sharper edges


@dataclass
class Patches:
    """(p = number of patches)

    verts (p,4,3) float64 m; nverts (p,) int8 (3 or 4); normal (p,3); area (p,) m^2
    reflectance (p,3); exitance (p,3) W/m^2; object (p,) int32; component (p,) int32 (connected
    piece of one object); smooth_group (p,) int64; is_back (p,) bool
    tri_front (t,) int64 / tri_back (t,) int64: patch on each side of each scene triangle (-1:
    none: the back of a single-sided triangle, or an enclosed side, see ``prepare.sides``)
    tri_corner (t,3) int8: which patch corner each triangle corner is (quads: 0..3)
    escape, other (p,) float64 or None: fractions of probe rays from the patch's front that
    leave the scene, and that meet another connected piece (:mod:`texvis_bake.prepare.sides`)
    """

    verts: np.ndarray
    nverts: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    reflectance: np.ndarray
    exitance: np.ndarray
    object: np.ndarray
    component: np.ndarray
    smooth_group: np.ndarray
    is_back: np.ndarray
    tri_front: np.ndarray
    tri_back: np.ndarray
    tri_corner: np.ndarray
    escape: np.ndarray | None = None
    other: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.area)

    def centroid(self) -> np.ndarray:
        nv = self.nverts.astype(np.float64)[:, None]
        return self.verts[:, :3].sum(1) / 3.0 * (nv == 3) + self.verts.sum(1) / 4.0 * (nv == 4)

    def permuted(self, order: np.ndarray) -> "Patches":
        """The patches renumbered: new patch i is old patch ``order[i]``; patches not in
        ``order`` are removed (the triangle sides they covered become -1)."""
        inv = np.full(len(self), -1, dtype=np.int64)
        inv[order] = np.arange(len(order))
        remap = lambda t: np.where(t >= 0, inv[np.maximum(t, 0)], -1)  # noqa: E731
        return Patches(self.verts[order], self.nverts[order], self.normal[order], self.area[order],
                       self.reflectance[order], self.exitance[order], self.object[order],
                       self.component[order], self.smooth_group[order], self.is_back[order],
                       remap(self.tri_front), remap(self.tri_back), self.tri_corner,
                       None if self.escape is None else self.escape[order],
                       None if self.other is None else self.other[order])

    def shown_back(self, tri: np.ndarray) -> np.ndarray:
        """(k,) bool for scene triangles ``tri``: the side a single lightmap texel shows is the
        back patch. A double-sided triangle has one texel for both sides; it shows the side
        that looks into the scene: more of its probe rays meet other geometry (not the inside of
        its own closed shell); where that ties, fewer leave the scene (the inside of a room whose
        walls were modelled facing out); else the front."""
        tri = np.asarray(tri, dtype=np.int64)
        back = self.tri_back[tri]
        front = self.tri_front[tri]
        out = back >= 0
        both = out & (front >= 0)
        if self.escape is None or self.other is None or not np.any(both):
            return out & (front < 0)
        b, f = back[both], front[both]
        ob, of = self.other[b], self.other[f]
        out[both] = (ob > of) | ((ob == of) & (self.escape[b] < self.escape[f]))
        return out


def polygon_area_normal(verts: np.ndarray, nverts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area (k,) and unit normal (k,3) of planar polygons (k,4,3) via the vector area."""
    v = verts
    quad = nverts == 4
    c = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    c_quad = np.cross(v[:, 2] - v[:, 0], v[:, 3] - v[:, 1])  # diagonals: exact for planar quads
    vec = np.where(quad[:, None], c_quad, c)
    ln = np.linalg.norm(vec, axis=1)
    return 0.5 * ln, vec / np.maximum(ln, 1e-300)[:, None]


def weld_vertices(positions: np.ndarray, tolerance: float) -> np.ndarray:
    """(n,) int64 id shared by vertices closer than about ``tolerance``."""
    if len(positions) == 0:
        return np.zeros(0, dtype=np.int64)
    q = np.round(positions / max(tolerance, 1e-300)).astype(np.int64)
    _, ids = np.unique(q, axis=0, return_inverse=True)
    return ids.reshape(-1)


def build_patches(scene: Scene) -> Patches:
    tri = scene.triangles
    pos = scene.positions
    t = len(tri)
    diag = scene.diagonal() or 1.0
    welded = weld_vertices(pos, 1e-7 * diag)
    wt = welded[tri]                                        # (t,3)
    v = pos[tri]                                            # (t,3,3)
    n_tri = scene.triangle_normals()
    # Longest edge k of each triangle joins corners k and k+1; corner k+2 is opposite.
    edge_len = np.stack([np.sum((v[:, (k + 1) % 3] - v[:, k]) ** 2, axis=1) for k in range(3)], axis=1)
    k_long = np.argmax(edge_len, axis=1)
    ar = np.arange(t)
    a = wt[ar, k_long]
    b = wt[ar, (k_long + 1) % 3]
    key = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
    partner = np.full(t, -1, dtype=np.int64)
    if t > 1:
        order = np.lexsort((key[:, 1], key[:, 0]))
        ks = key[order]
        same = np.all(ks[1:] == ks[:-1], axis=1)
        # Exactly two triangles on the key (a third one makes the edge non-manifold: no merge).
        i = np.nonzero(same)[0]
        alone = np.ones(len(i), dtype=bool)
        if len(i):
            prev_same = np.concatenate([[False], same[:-1]])[i]
            next_same = np.concatenate([same[1:], [False]])[i]
            alone = ~prev_same & ~next_same
        t1, t2 = order[i[alone]], order[i[alone] + 1]
        ok = (scene.tri_object[t1] == scene.tri_object[t2]) & (scene.tri_material[t1] == scene.tri_material[t2])
        ok &= scene.tri_double_sided[t1] == scene.tri_double_sided[t2]
        ok &= np.einsum("ij,ij->i", n_tri[t1], n_tri[t2]) > COPLANAR_COS
        # Opposite traversal of the shared edge (consistent orientation).
        ok &= a[t1] == b[t2]
        # Convexity: the two opposite corners lie on either side of the diagonal and the diagonal's
        # end points on either side of the line through the opposite corners.
        r1 = v[t1, (k_long[t1] + 2) % 3]
        r2 = v[t2, (k_long[t2] + 2) % 3]
        p = v[t1, k_long[t1]]
        q = v[t1, (k_long[t1] + 1) % 3]
        n = n_tri[t1]
        s_p = np.einsum("ij,ij->i", np.cross(r2 - r1, p - r1), n)
        s_q = np.einsum("ij,ij->i", np.cross(r2 - r1, q - r1), n)
        scale = np.sum((r2 - r1) ** 2, axis=1) + 1e-300
        ok &= (s_p < -1e-9 * scale) & (s_q > 1e-9 * scale)
        partner[t1[ok]] = t2[ok]
        partner[t2[ok]] = t1[ok]
    first = (partner < 0) | (ar < partner)                 # one patch per triangle or pair
    src = ar[first]
    pair = partner[src]
    is_quad = pair >= 0
    npatch = len(src)
    verts = np.empty((npatch, 4, 3))
    tri_corner = np.zeros((t, 3), dtype=np.int8)
    tri_patch = np.empty(t, dtype=np.int64)
    # Triangle patches keep the triangle's own corner order.
    st = src[~is_quad]
    verts[~is_quad, :3] = v[st]
    verts[~is_quad, 3] = v[st, 2]
    tri_corner[st] = np.array([0, 1, 2], dtype=np.int8)
    tri_patch[src] = np.arange(npatch)
    # Quads: (r1, p, r2, q) with t1 = (r1, p, q) after rotation.
    qi = np.nonzero(is_quad)[0]
    if len(qi):
        t1, t2 = src[qi], pair[qi]
        k1, k2 = k_long[t1], k_long[t2]
        c_p, c_q, c_r1 = k1, (k1 + 1) % 3, (k1 + 2) % 3
        c_r2 = (k2 + 2) % 3
        verts[qi, 0] = v[t1, c_r1]
        verts[qi, 1] = v[t1, c_p]
        verts[qi, 2] = v[t2, c_r2]
        verts[qi, 3] = v[t1, c_q]
        tc1 = np.zeros((len(qi), 3), dtype=np.int8)
        tc1[np.arange(len(qi)), c_r1] = 0
        tc1[np.arange(len(qi)), c_p] = 1
        tc1[np.arange(len(qi)), c_q] = 3
        tri_corner[t1] = tc1
        # t2 = (r2, q, p) after rotation: its corners k2 (=q), k2+1 (=p), k2+2 (=r2).
        tc2 = np.zeros((len(qi), 3), dtype=np.int8)
        tc2[np.arange(len(qi)), k2] = 3
        tc2[np.arange(len(qi)), (k2 + 1) % 3] = 1
        tc2[np.arange(len(qi)), c_r2] = 2
        tri_corner[t2] = tc2
        tri_patch[t2] = qi
    nverts = np.where(is_quad, 4, 3).astype(np.int8)
    area, normal = polygon_area_normal(verts, nverts)
    rho = scene.material_reflectance[scene.tri_material[src]]
    exitance = scene.material_exitance[scene.tri_material[src]]
    obj = scene.tri_object[src]
    # Connected pieces of each object, and smoothing groups (no sharp creases inside a group).
    comp, group = _components(tri_patch, wt, scene.tri_object, n_tri, npatch)
    double = scene.tri_double_sided[src]
    # Back-facing twins of double-sided patches.
    back = np.nonzero(double)[0]
    nb = len(back)
    twin_of = np.full(t, -1, dtype=np.int64)
    if nb:
        twin_index = np.full(npatch, -1, dtype=np.int64)
        twin_index[back] = npatch + np.arange(nb)
        twin_of = twin_index[tri_patch]
        # Reversed corner order (v0, v3, v2, v1) keeps a quad's bilinear map valid.
        rev = np.where(nverts[back, None] == 4, np.array([0, 3, 2, 1]), np.array([0, 2, 1, 3]))
        bverts = np.take_along_axis(verts[back], rev[:, :, None], axis=1)
        bverts[nverts[back] == 3, 3] = bverts[nverts[back] == 3, 2]
        verts = np.concatenate([verts, bverts])
        nverts = np.concatenate([nverts, nverts[back]])
        area = np.concatenate([area, area[back]])
        normal = np.concatenate([normal, -normal[back]])
        rho = np.concatenate([rho, rho[back]])
        exitance = np.concatenate([exitance, exitance[back]])
        obj = np.concatenate([obj, obj[back]])
        comp = np.concatenate([comp, comp[back]])
        group = np.concatenate([group, group[back] + (group.max() + 1)])
    is_back = np.zeros(len(area), dtype=bool)
    is_back[npatch:] = True
    return Patches(verts, nverts, normal, area, rho, exitance, obj.astype(np.int32),
                   comp.astype(np.int32), group.astype(np.int64), is_back, tri_patch, twin_of,
                   tri_corner)


def _components(tri_patch, wt, tri_object, n_tri, npatch):
    """Connected components of patches per object (sharing a welded vertex), and smoothing
    groups (sharing an edge with normals closer than the crease angle)."""
    t = len(wt)
    if t == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # Components: patch - vertex bipartite graph restricted to one object.
    rows = np.repeat(tri_patch, 3)
    cols = wt.reshape(-1)
    obj_of_patch = np.zeros(npatch, dtype=np.int64)
    obj_of_patch[tri_patch] = tri_object
    # Make vertex nodes object-specific so different objects never join.
    vkey = cols * (int(tri_object.max()) + 1) + np.repeat(tri_object, 3)
    _, vid = np.unique(vkey, return_inverse=True)
    nv = int(vid.max()) + 1
    g = sp.coo_matrix((np.ones(len(rows)), (rows, npatch + vid.reshape(-1))),
                      shape=(npatch + nv, npatch + nv)).tocsr()
    _, lab = connected_components(g, directed=False)
    comp = lab[:npatch]
    # Smoothing: triangles sharing an edge (same object) with a small angle between normals.
    e = np.concatenate([wt[:, [0, 1]], wt[:, [1, 2]], wt[:, [2, 0]]])
    tid = np.tile(np.arange(t), 3)
    e = np.sort(e, axis=1)
    order = np.lexsort((e[:, 1], e[:, 0]))
    es, ts = e[order], tid[order]
    same = np.all(es[1:] == es[:-1], axis=1)
    ta, tb = ts[:-1][same], ts[1:][same]
    keep = (tri_object[ta] == tri_object[tb]) & (np.einsum("ij,ij->i", n_tri[ta], n_tri[tb]) > CREASE_COS)
    pa, pb = tri_patch[ta[keep]], tri_patch[tb[keep]]
    gg = sp.coo_matrix((np.ones(len(pa)), (pa, pb)), shape=(npatch, npatch)).tocsr()
    _, group = connected_components(gg, directed=False)
    return comp, group

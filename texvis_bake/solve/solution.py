"""The solve stage's output and its one read-out, :meth:`Solution.evaluate`.

Every later stage (vertex colours, lightmap texels, reports) reads radiosity only through
``evaluate(face_ids, barycentrics)``: the point is located in its patch, the quadtree is descended
to the leaf element containing it, and the leaf's smooth-shaded value is interpolated from its
corner values. A corner value is the area-weighted mean, over the leaves that share that corner
within one smoothing group (same object, no crease sharper than 35 degrees), of each leaf's
radiosity field (held at its four samples) extrapolated to the corner; leaves that another
surface cuts count only where no uncut leaf shares the corner.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from numba import njit, prange

from ..prepare.elements import descend_one, inverse_bilinear_one
from ..prepare.hierarchy import CLUSTER, ELEMENT
from .gather import corner_extrapolation

CORNERS = corner_extrapolation()
# Weight of a contact-cut leaf in a shared corner's mean, relative to its area (only corners
# that cut leaves alone share keep their mean).
CUT_LEAF_WEIGHT = 1e-9

_BACK_TRI = np.array([0, 2, 1, 3])


def locate_points(scene, h, face_ids: np.ndarray, barycentrics: np.ndarray,
                  back: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Leaf node (k,) int64 of hierarchy ``h`` containing each point on ``scene`` triangles
    ``face_ids`` (k,) at ``barycentrics`` (k,3), and the point's parameters in that leaf (k,3).
    ``back`` (k,) picks the back side of double-sided triangles (a triangle whose front side was
    dropped as enclosed has only its back); a triangle with neither side gives node -1."""
    pt = h.patches
    nd = h.nodes
    n = nd.n
    tri = np.ascontiguousarray(face_ids, dtype=np.int64)
    bary = np.ascontiguousarray(np.asarray(barycentrics, dtype=np.float64).reshape(-1, 3))
    want_back = (np.zeros(len(tri), dtype=np.bool_) if back is None
                 else np.ascontiguousarray(np.broadcast_to(np.asarray(back, dtype=np.bool_), (len(tri),))))
    node = np.empty(len(tri), dtype=np.int64)
    param = np.empty((len(tri), 3))
    _locate(tri, bary, want_back, pt.tri_front, pt.tri_back, pt.tri_corner, pt.nverts, pt.verts,
            scene.positions, scene.triangles, h.patch_node, nd.n_children[:n], nd.first_child[:n],
            nd.nverts[:n], node, param)
    return node, param


@njit(cache=True, parallel=True)
def _locate(tri, bary, want_back, tri_front, tri_back, tri_corner, pt_nverts, pt_verts, positions,
            triangles, patch_node, n_children, first_child, nverts, node, param):
    for i in prange(tri.shape[0]):
        node[i], param[i, 0], param[i, 1], param[i, 2] = locate_one(
            tri[i], bary[i, 0], bary[i, 1], bary[i, 2], want_back[i], tri_front, tri_back, tri_corner,
            pt_nverts, pt_verts, positions, triangles, patch_node, n_children, first_child, nverts)


@njit(cache=True)
def locate_one(t, w0, w1, w2, want_back, tri_front, tri_back, tri_corner, pt_nverts, pt_verts, positions,
               triangles, patch_node, n_children, first_child, nverts):
    """One point of :func:`locate_points` (triangle ``t``, barycentrics w0..w2): its patch side,
    its parameters in the patch (triangles: barycentrics by corner; quads: inverse bilinear of
    the world point), then down the quadtree. Returns (leaf or -1, a, b, c)."""
    patch = tri_front[t]
    use_back = (patch < 0 or want_back) and tri_back[t] >= 0
    if use_back:
        patch = tri_back[t]
    if patch < 0:
        return -1, 0.0, 0.0, 0.0
    if pt_nverts[patch] == 3:
        a = b = c = 0.0                # barycentrics by the patch's corners
        for j in range(3):
            k = tri_corner[t, j]
            if use_back:
                k = _BACK_TRI[k]
            wj = w0 if j == 0 else (w1 if j == 1 else w2)
            if k == 0:
                a = wj
            elif k == 1:
                b = wj
            elif k == 2:
                c = wj
    else:
        t0, t1, t2 = triangles[t, 0], triangles[t, 1], triangles[t, 2]
        a, b = inverse_bilinear_one(
            pt_verts[patch],
            w0 * positions[t0, 0] + w1 * positions[t1, 0] + w2 * positions[t2, 0],
            w0 * positions[t0, 1] + w1 * positions[t1, 1] + w2 * positions[t2, 1],
            w0 * positions[t0, 2] + w1 * positions[t1, 2] + w2 * positions[t2, 2])
        c = 0.0
    return descend_one(patch_node[patch], a, b, c, n_children, first_child, nverts)

@dataclass
class Solution:
    prepared: object
    links: object
    b: np.ndarray                   # (n_nodes,3) mean radiosity W/m^2 of every node
    b_samples: np.ndarray           # (n_nodes,4,3) radiosity at the 4 samples of leaf elements
    params: object
    stats: object
    refine_stats: object
    textures: object = None         # ConvTextures: radiosity textures of convolution links
    decide_stats: object = None     # DecideStats: convolution candidates and refusals
    # (n_nodes,3) W/m^2 the convolution textures carry from their sources; None: ``b``. With ray
    # transport of indirect light (solve.transport) the textures carry the exitance only.
    texture_source_b: np.ndarray | None = None
    # (n_nodes,) bool leaves that another surface cuts (solve.transport.cut_by_contact): their
    # value mixes the light of both sides, so it does not enter their neighbours' corners.
    contact_cut: np.ndarray | None = None
    _corner: np.ndarray | None = field(default=None, repr=False)
    _corner_ids: tuple | None = field(default=None, repr=False)

    @property
    def hierarchy(self):
        return self.prepared.hierarchy

    def _tri_vertices(self, tri: np.ndarray) -> np.ndarray:
        sc = self.prepared.scene
        return sc.positions[sc.triangles[tri]]

    # ------------------------------------------------------------------ read-out
    def locate(self, face_ids: np.ndarray, barycentrics: np.ndarray, back: np.ndarray | None = None):
        """Leaf node (k,) containing each point and the point's parameters in that leaf (k,3)."""
        return locate_points(self.prepared.scene, self.hierarchy, face_ids, barycentrics, back)

    def evaluate(self, face_ids, barycentrics, *, back=None, smooth: bool = True,
                 texture_links: np.ndarray | None = None) -> np.ndarray:
        """Radiosity (k,3) W/m^2 at points on scene triangles ``face_ids`` (k,) with
        ``barycentrics`` (k,3). ``back`` (k,) picks the back side of double-sided triangles;
        ``smooth=False`` gives the leaf's constant value; ``texture_links`` (len(textures),)
        bool: the convolution links whose textures are added (default all)."""
        node, param = self.locate(face_ids, barycentrics, back)
        if not smooth:
            return self.b[node].copy()
        out = self._smooth(node, param)
        textures = self.textures
        if textures is not None and texture_links is not None:
            textures = textures.subset(texture_links) if np.any(texture_links) else None
        if textures is not None and len(textures):
            tri = np.asarray(face_ids, dtype=np.int64)
            bary = np.asarray(barycentrics, dtype=np.float64).reshape(-1, 3)
            world = np.einsum("ij,ijk->ik", bary, self._tri_vertices(tri))
            src = self.b if self.texture_source_b is None else self.texture_source_b
            out = out + textures.radiosity(node, world, self.hierarchy, self.prepared.directional, src)
        return out

    def _smooth(self, node: np.ndarray, param: np.ndarray) -> np.ndarray:
        """The uniform (standard-link) part, smooth-shaded from the leaves' corner values."""
        cv = self.corner_values()[node]                    # (k,4,3)
        nv = self.hierarchy.nodes.nverts[node]
        u, w = param[:, 0:1], param[:, 1:2]
        quad = ((1 - u) * (1 - w) * cv[:, 0] + u * (1 - w) * cv[:, 1] + u * w * cv[:, 2]
                + (1 - u) * w * cv[:, 3])
        tri = param[:, 0:1] * cv[:, 0] + param[:, 1:2] * cv[:, 1] + param[:, 2:3] * cv[:, 2]
        return np.where((nv == 4)[:, None], quad, tri)

    def corner_values(self) -> np.ndarray:
        """(n_nodes,4,3) smooth-shading values at the corners of leaf elements."""
        if self._corner is not None:
            return self._corner
        h = self.hierarchy
        nd = h.nodes
        n = nd.n
        cv = np.zeros((n, 4, 3))
        leaves, nv, valid, inv, k = self.corner_index()
        if len(leaves):
            m = len(leaves)
            w = nd.area[leaves]
            if self.contact_cut is not None:
                # A cut leaf holds the mean of two sides of a contact (the wall across a ceiling
                # line: the plenum's skylight and the room's shade); a corner it shares with uncut
                # leaves takes theirs, so inside it the light ramps from one side's to the other's.
                w = np.where(self.contact_cut[leaves], CUT_LEAF_WEIGHT * w, w)
            w = np.repeat(w, 4)[valid]
            # Each leaf's own field extrapolated to its corners, then averaged over the leaves
            # sharing the corner.
            ext = CORNERS[np.where(nv == 4, 0, 1)]                       # (m,4,4)
            own = np.maximum(np.einsum("mij,mjc->mic", ext, self.b_samples[leaves]), 0.0)
            val = own.reshape(-1, 3)[valid]
            acc = np.zeros((k, 3))
            for c in range(3):
                acc[:, c] = np.bincount(inv, weights=w * val[:, c], minlength=k)
            wsum = np.bincount(inv, weights=w, minlength=k)
            avg = acc / np.maximum(wsum, 1e-300)[:, None]
            flat = np.zeros((m * 4, 3))
            flat[valid] = avg[inv]
            flat = flat.reshape(m, 4, 3)
            tri = nv == 3
            flat[tri, 3] = flat[tri, 2]
            cv[leaves] = flat
        self._corner = cv
        return cv

    def corner_index(self) -> tuple:
        """Which leaf corners share a smooth-shading value: (leaves (m,), their nverts (m,),
        valid (4m,) corner rows that exist, inv (valid rows,) shared-corner id, number of ids).
        Depends only on the hierarchy and the convolution textures, so solutions that share both
        share it."""
        if self._corner_ids is not None:
            return self._corner_ids
        h = self.hierarchy
        nd = h.nodes
        n = nd.n
        leaves = np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] == ELEMENT))[0]
        nv = nd.nverts[leaves]
        valid = (np.arange(4)[None, :] < nv[:, None]).reshape(-1)
        if not len(leaves):
            self._corner_ids = (leaves, nv, valid, np.zeros(0, np.int64), 0)
            return self._corner_ids
        pos = nd.verts[leaves].reshape(-1, 3)
        group = np.repeat(h.patches.smooth_group[nd.patch[leaves]], 4)
        scale = 1e-6 * (h.diagonal_m or 1.0)
        q = np.round(pos / scale).astype(np.int64)
        # Leaves only share corners with leaves lit by the same convolution links: a textured
        # leaf's direct light is in its texture, its neighbour's in the smooth field, and
        # averaging the two fields added the neighbour's direct light to the texture (a
        # standing box's shadow on 0.25 m^2 receivers: +30 % of the reference there).
        sig = np.repeat(self._texture_signature()[leaves], 4)
        cols = [c[valid] for c in (group, sig, q[:, 0], q[:, 1], q[:, 2])]
        order = np.lexsort(cols[::-1])
        srt = [c[order] for c in cols]
        new = np.ones(len(order), dtype=bool)
        new[1:] = np.any([c[1:] != c[:-1] for c in srt], axis=0)
        ids = np.cumsum(new) - 1
        inv = np.empty(len(order), dtype=np.int64)
        inv[order] = ids
        self._corner_ids = (leaves, nv, valid, inv, int(ids[-1]) + 1)
        return self._corner_ids

    def _texture_signature(self) -> np.ndarray:
        """(n,) int64: the same for leaves lit by the same set of convolution links (0: none)."""
        n = self.hierarchy.nodes.n
        sig = np.zeros(n, dtype=np.int64)
        tex = self.textures
        if tex is not None and len(tex) and len(tex.entry_leaf):
            codes = np.random.default_rng(0).integers(1, 2 ** 62, size=len(tex.links), dtype=np.int64)
            np.bitwise_xor.at(sig, tex.entry_leaf, codes[tex.entry_link])
        return sig

    # ------------------------------------------------------------------ summaries
    def counts(self) -> dict:
        h = self.hierarchy
        nd = h.nodes
        n = nd.n
        lk = self.links
        kind = nd.kind[:n]
        r_c = kind[lk.recv] == CLUSTER
        d = lk.emit < 0
        e_c = np.zeros(len(lk), dtype=bool)
        e_c[~d] = kind[lk.emit[~d]] == CLUSTER
        elem = kind == ELEMENT
        return {
            "patches": int(len(h.patches)),
            "enclosed_sides_dropped": int(getattr(self.prepared, "enclosed_patches_dropped", 0)),
            "clusters": int((kind == CLUSTER).sum()),
            "elements": int(elem.sum()),
            "leaf_elements": int((elem & (nd.n_children[:n] == 0)).sum()),
            "max_depth": int(nd.depth[:n].max()) if n else 0,
            "links": {
                "total": int(len(lk)),
                "element_from_element": int((~r_c & ~e_c & ~d).sum()),
                "element_from_cluster": int((~r_c & e_c).sum()),
                "cluster_from_element": int((r_c & ~e_c & ~d).sum()),
                "cluster_from_cluster": int((r_c & e_c).sum()),
                "from_directional": int(d.sum()),
                "deferred_dark": int((lk.vis == -1).sum()),
                "convolution": len(self.textures) if self.textures is not None else 0,
            },
        }

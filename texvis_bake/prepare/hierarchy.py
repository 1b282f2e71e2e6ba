"""The hierarchy (DESIGN.md §3): clusters over patches, quadtree elements below patches.

All nodes live in one flat :class:`Nodes` table (structure of arrays). Node ids are assigned so
that the children of every node are contiguous (``first_child .. first_child + n_children``):
clusters and patch roots are numbered breadth-first, and a split element appends its four
children in one block at the end.

Clusters first group each connected piece of an object (``is_object``), then group pieces
spatially (median-split BVH, up to 8 children per cluster). Patches are renumbered in depth-first
order of the tree, so every cluster covers a contiguous patch range ``[patch_lo, patch_hi)``;
that range is how rays recognise a cluster's own surfaces.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .directions import projected_area
from .elements import child_polygons, element_geometry
from .patches import Patches, polygon_area_normal

LEAF_ITEMS = 8
ELEMENT, CLUSTER = 0, 1

_FIELDS = {  # name: (trailing shape, dtype, fill)
    "kind": ((), np.int8, ELEMENT),
    "parent": ((), np.int64, -1),
    "first_child": ((), np.int64, -1),
    "n_children": ((), np.int32, 0),
    "depth": ((), np.int32, 0),
    "area": ((), np.float64, 0.0),
    "centre": ((3,), np.float64, 0.0),
    "lo": ((3,), np.float64, 0.0),
    "hi": ((3,), np.float64, 0.0),
    "normal": ((3,), np.float64, 0.0),
    "verts": ((4, 3), np.float64, 0.0),
    "nverts": ((), np.int8, 0),
    "patch": ((), np.int64, -1),
    "patch_lo": ((), np.int64, 0),
    "patch_hi": ((), np.int64, 0),
    "rho": ((3,), np.float64, 0.0),
    "rho_max": ((), np.float64, 0.0),
    "exitance": ((3,), np.float64, 0.0),
    "samples": ((4, 3), np.float64, 0.0),
    "sample_w": ((4,), np.float64, 0.0),
    "sample_n": ((4, 3), np.float64, 0.0),
    # Clusters: the area fraction their four samples stand for (members that can receive light).
    "sample_cover": ((), np.float64, 1.0),
    "is_object": ((), bool, False),
}


def _filled(shape: tuple, fill, dtype) -> np.ndarray:
    # Zero-filled tables come from calloc: their pages cost nothing until first written.
    return np.zeros(shape, dtype) if fill == 0 else np.full(shape, fill, dtype=dtype)


class Nodes:
    """Growable structure-of-arrays node table; ``n`` rows are valid. Units: m, m^2, W/m^2."""

    def __init__(self, capacity: int = 1024):
        self.n = 0
        self._cap = max(int(capacity), 16)
        for name, (shape, dtype, fill) in _FIELDS.items():
            setattr(self, name, _filled((self._cap,) + shape, fill, dtype))

    def allocate(self, k: int) -> np.ndarray:
        """Ids of ``k`` new rows (filled with defaults)."""
        need = self.n + k
        if need > self._cap:
            cap = max(need, int(self._cap * 1.6))
            for name, (shape, dtype, fill) in _FIELDS.items():
                old = getattr(self, name)
                new = _filled((cap,) + shape, fill, dtype)
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
            self._cap = cap
        ids = np.arange(self.n, need)
        self.n = need
        return ids

    def view(self, name: str) -> np.ndarray:
        return getattr(self, name)[: self.n]

    def nbytes(self) -> int:
        return sum(getattr(self, f)[: self.n].nbytes for f in _FIELDS)


@dataclass
class Hierarchy:
    """Prepare stage output: the node table, the patches (in depth-first order) and the root."""

    nodes: Nodes
    patches: Patches
    patch_node: np.ndarray      # (p,) node id of each patch's root element
    root: int
    diagonal_m: float
    projected: np.ndarray | None = None   # (n_cluster_ids, 26): facing fraction per direction
    planar: np.ndarray | None = None      # (n_cluster_ids,) bool: all its patches in one plane
    _node_object: np.ndarray | None = field(default=None, repr=False)

    def cluster_rows(self) -> tuple[np.ndarray, int]:
        """((n,) int64 row of each cluster node in the per-cluster tables (direction bins), -1
        for elements; the number of clusters). Clusters are made with the hierarchy, before
        any subdivision, so their rows do not change as elements are added."""
        kind = self.nodes.kind[: self.nodes.n]
        is_cl = kind == CLUSTER
        row = np.full(len(kind), -1, dtype=np.int64)
        row[is_cl] = np.arange(int(is_cl.sum()))
        return row, int(is_cl.sum())

    def node_object(self) -> np.ndarray:
        """(n,) the object a node lies within (element: its patch's; cluster: only when it is an
        object cluster), else -1. Cached until nodes are added."""
        nd = self.nodes
        n = nd.n
        cached = self._node_object
        if cached is not None and len(cached) == n:
            return cached
        obj = np.full(n, -1, dtype=np.int64)
        elem = nd.kind[:n] != CLUSTER
        obj[elem] = self.patches.object[nd.patch[:n][elem]]
        oc = nd.is_object[:n]
        obj[oc] = self.patches.object[nd.patch_lo[:n][oc]]
        self._node_object = obj
        return obj

    def subdivide(self, elems: np.ndarray) -> np.ndarray:
        """Give each element in ``elems`` (without children) its four children; returns the
        first child id of each."""
        nd = self.nodes
        elems = np.asarray(elems, dtype=np.int64)
        k = len(elems)
        if k == 0:
            return np.zeros(0, dtype=np.int64)
        kids = child_polygons(nd.verts[elems], nd.nverts[elems]).reshape(k * 4, 4, 3)
        ids = nd.allocate(4 * k)
        parent = np.repeat(elems, 4)
        nv = np.repeat(nd.nverts[elems], 4)
        nd.kind[ids] = ELEMENT
        nd.parent[ids] = parent
        nd.depth[ids] = nd.depth[parent] + 1
        nd.verts[ids] = kids
        nd.nverts[ids] = nv
        _set_element_geometry(nd, ids, nd.normal[parent])
        for name in ("patch", "patch_lo", "patch_hi", "rho", "rho_max", "exitance"):
            getattr(nd, name)[ids] = getattr(nd, name)[parent]
        first = ids[::4]
        nd.first_child[elems] = first
        nd.n_children[elems] = 4
        return first


def _set_element_geometry(nd: Nodes, ids: np.ndarray, normal: np.ndarray | None = None) -> None:
    v = nd.verts[ids]
    nv = nd.nverts[ids]
    cen, area, s, w = element_geometry(v, nv)
    if normal is None:
        _, normal = polygon_area_normal(v, nv)
    nd.area[ids] = area
    nd.centre[ids] = cen
    nd.normal[ids] = normal
    nd.lo[ids] = v.min(axis=1)
    nd.hi[ids] = v.max(axis=1)
    nd.samples[ids] = s
    nd.sample_w[ids] = w
    nd.sample_n[ids] = normal[:, None, :]


@njit(cache=True)
def _bvh_arrays(cent, leaf_items):
    """A median-split tree over the points ``cent`` (m,3), up to 8 children per node (a node's
    items are split three times in two at the median of their widest centroid axis, stable
    order; a group of one item is that item), as arrays: node ``k``'s children are
    ``entries[start[k]:start[k] + count[k]]`` (an item index >= 0, or a child node -(id+1)).
    Every node's items are a contiguous range of a working permutation, sorted in place."""
    m = cent.shape[0]
    perm = np.arange(m)
    lo = np.empty(m, np.int64)          # item range of each node
    hi = np.empty(m, np.int64)
    start = np.empty(m, np.int64)
    count = np.zeros(m, np.int64)
    entries = np.empty(2 * m + 8, np.int64)
    n_nodes = 1
    lo[0], hi[0] = 0, m
    n_entries = 0
    gl = np.empty(8, np.int64)
    gh = np.empty(8, np.int64)
    for node in range(m):
        if node >= n_nodes:
            break
        a, b = lo[node], hi[node]
        start[node] = n_entries
        if b - a <= leaf_items:             # a leaf node: its items, in their order
            for j in range(a, b):
                entries[n_entries] = perm[j]
                n_entries += 1
            count[node] = b - a
            continue
        ng = 1
        gl[0], gh[0] = a, b
        for _ in range(3):
            nl = np.empty(8, np.int64)
            nh = np.empty(8, np.int64)
            k = 0
            for j in range(ng):
                s, e = gl[j], gh[j]
                if e - s <= 1:
                    nl[k], nh[k] = s, e
                    k += 1
                    continue
                c = cent[perm[s:e]]
                axis = 0
                best = -1.0
                for ax in range(3):
                    ext = c[:, ax].max() - c[:, ax].min()
                    if ext > best:
                        best = ext
                        axis = ax
                order = np.argsort(c[:, axis], kind="mergesort")
                perm[s:e] = perm[s:e][order]
                half = (e - s) // 2
                nl[k], nh[k] = s, s + half
                nl[k + 1], nh[k + 1] = s + half, e
                k += 2
            ng = k
            gl[:ng] = nl[:ng]
            gh[:ng] = nh[:ng]
        for j in range(ng):
            s, e = gl[j], gh[j]
            if e - s == 0:
                continue
            if e - s == 1:
                entries[n_entries] = perm[s]
            else:
                lo[n_nodes], hi[n_nodes] = s, e
                entries[n_entries] = -(n_nodes + 1)
                n_nodes += 1
            n_entries += 1
        count[node] = n_entries - start[node]
    return perm, start, count, entries, n_nodes


@njit(cache=True)
def _cluster_tree(cen, order, bounds, leaf_items):
    """The cluster tree over patches as breadth-first node tables (see :func:`build_hierarchy`).

    ``cen`` (p,3) patch centroids; ``order`` (p,) patches sorted by connected piece, piece ``i``
    being ``order[bounds[i]:bounds[i + 1]]``. Level 1 is a median-split tree (:func:`_bvh_arrays`)
    over each piece (``is_object``); level 2 one over the pieces' mean centroids, a piece of one
    patch standing as that patch. Returns ``(dfs_order, kind, parent, depth, patch_of,
    is_object, first_child, n_children)``: patches in depth-first order, then the nodes numbered
    breadth-first (children contiguous), ``patch_of`` in depth-first patch ids."""
    p = cen.shape[0]
    n_pieces = bounds.shape[0] - 1
    cap = p + n_pieces + 2
    t_start = np.empty(cap, np.int64)        # tree nodes: children t_entries[start:start+count]
    t_count = np.zeros(cap, np.int64)
    t_obj = np.zeros(cap, np.bool_)
    t_entries = np.empty(2 * cap + 16, np.int64)   # >= 0 a patch, < 0 a tree node -(id+1)
    n_t = 0
    n_e = 0
    top = np.empty(n_pieces, np.int64)
    top_cen = np.zeros((n_pieces, 3))
    for i in range(n_pieces):
        a, b = bounds[i], bounds[i + 1]
        piece = order[a:b]
        for j in range(b - a):
            top_cen[i] += cen[piece[j]]
        top_cen[i] /= max(b - a, 1)
        if b - a == 1:
            top[i] = piece[0]
            continue
        if b - a <= leaf_items:
            t_start[n_t] = n_e
            t_count[n_t] = b - a
            t_obj[n_t] = True
            for j in range(b - a):
                t_entries[n_e] = piece[j]
                n_e += 1
            top[i] = -(n_t + 1)
            n_t += 1
            continue
        _, start, count, entries, n = _bvh_arrays(cen[piece], leaf_items)
        for k in range(n):
            t_start[n_t + k] = n_e
            t_count[n_t + k] = count[k]
            t_obj[n_t + k] = True
            for j in range(start[k], start[k] + count[k]):
                v = entries[j]
                t_entries[n_e] = piece[v] if v >= 0 else -(n_t + (-v - 1) + 1)
                n_e += 1
        top[i] = -(n_t + 1)
        n_t += n
    root = n_t
    if n_pieces <= leaf_items:
        t_start[n_t] = n_e
        t_count[n_t] = n_pieces
        for j in range(n_pieces):
            t_entries[n_e] = top[j]
            n_e += 1
        n_t += 1
    else:
        _, start, count, entries, n = _bvh_arrays(top_cen, leaf_items)
        for k in range(n):
            t_start[n_t + k] = n_e
            t_count[n_t + k] = count[k]
            for j in range(start[k], start[k] + count[k]):
                v = entries[j]
                t_entries[n_e] = top[v] if v >= 0 else -(n_t + (-v - 1) + 1)
                n_e += 1
        n_t += n
    # Depth-first patch order.
    dfs = np.empty(p, np.int64)
    stack = np.empty(n_e + 1, np.int64)
    stack[0] = -(root + 1)
    sp = 1
    nd = 0
    while sp > 0:
        sp -= 1
        c = stack[sp]
        if c >= 0:
            dfs[nd] = c
            nd += 1
        else:
            t = -c - 1
            for j in range(t_start[t] + t_count[t] - 1, t_start[t] - 1, -1):
                stack[sp] = t_entries[j]
                sp += 1
    new_id = np.empty(p, np.int64)
    for i in range(p):
        new_id[dfs[i]] = i
    # Breadth-first node numbering.
    m = n_t + p
    queue = np.empty(m, np.int64)
    kind = np.empty(m, np.int8)
    parent = np.empty(m, np.int64)
    depth = np.empty(m, np.int32)
    patch_of = np.empty(m, np.int64)
    is_obj = np.zeros(m, np.bool_)
    first_child = np.empty(m, np.int64)
    n_children = np.zeros(m, np.int32)
    queue[0] = -(root + 1)
    kind[0], parent[0], depth[0], patch_of[0], is_obj[0] = 1, -1, 0, -1, t_obj[root]
    tail = 1
    for head in range(m):
        if head >= tail:
            break
        c = queue[head]
        if c >= 0:
            first_child[head] = -1
            continue
        t = -c - 1
        first_child[head] = tail
        n_children[head] = t_count[t]
        for j in range(t_start[t], t_start[t] + t_count[t]):
            e = t_entries[j]
            queue[tail] = e
            parent[tail] = head
            depth[tail] = depth[head] + 1
            if e < 0:
                kind[tail], patch_of[tail], is_obj[tail] = 1, -1, t_obj[-e - 1]
            else:
                kind[tail], patch_of[tail] = 0, new_id[e]
            tail += 1
    return (dfs, kind[:tail], parent[:tail], depth[:tail], patch_of[:tail], is_obj[:tail],
            first_child[:tail], n_children[:tail])


def build_hierarchy(patches: Patches, light_directions: np.ndarray | None = None) -> Hierarchy:
    """Cluster tree over the patches (connected object pieces first) and the node table.
    ``light_directions`` (k,3): travel directions of the directional lights (see
    :func:`receiving_patches`)."""
    p = len(patches)
    cen = np.ascontiguousarray(patches.centroid(), dtype=np.float64)
    # Level 1: each connected piece of an object; level 2: the pieces.
    comp = patches.component.astype(np.int64)  # twins share their front's component
    order = np.argsort(comp, kind="stable")
    bounds = np.concatenate([[0], np.nonzero(np.diff(comp[order]))[0] + 1, [p]]) if p else np.zeros(1, np.int64)
    dfs_order, kinds, parents, depth, patch_of, is_obj, first_child, n_children = _cluster_tree(
        cen, order, bounds.astype(np.int64), LEAF_ITEMS)
    patches = patches.permuted(dfs_order)
    n0 = len(kinds)
    # Refinement adds few elements to a large scene (bathroom: 830k -> 890k nodes); the table
    # grows by 1.6x when needed, so the head room stays small (each node is ~530 bytes).
    nodes = Nodes(capacity=n0 + n0 // 4 + 1024)
    nodes.allocate(n0)
    nodes.kind[:n0] = kinds
    nodes.parent[:n0] = parents
    nodes.depth[:n0] = depth
    nodes.patch[:n0] = patch_of
    nodes.is_object[:n0] = is_obj
    kind = nodes.kind[:n0]
    nodes.first_child[:n0] = first_child
    nodes.n_children[:n0] = n_children

    elem = np.nonzero(kind == ELEMENT)[0]
    pid = nodes.patch[elem]
    nodes.verts[elem] = patches.verts[pid]
    nodes.nverts[elem] = patches.nverts[pid]
    _set_element_geometry(nodes, elem, patches.normal[pid])
    nodes.patch_lo[elem] = pid
    nodes.patch_hi[elem] = pid + 1
    nodes.rho[elem] = patches.reflectance[pid]
    nodes.rho_max[elem] = patches.reflectance[pid].max(axis=1)
    nodes.exitance[elem] = patches.exitance[pid]
    patch_node = np.empty(p, dtype=np.int64)
    patch_node[pid] = elem

    # Cluster aggregates, children before parents (reverse breadth-first order).
    _aggregate_clusters(nodes, n0, patches, patch_node, receiving_patches(patches, light_directions))
    # Clusters are numbered before any split element, so ids < n0 index this table.
    projected = projected_area(nodes.patch_lo[:n0], nodes.patch_hi[:n0], patches.normal, patches.area)
    planar = _planar(nodes, n0, patches)
    return Hierarchy(nodes, patches, patch_node, 0, 0.0, projected, planar)


def _planar(nd: Nodes, n0: int, patches: Patches) -> np.ndarray:
    """(n0,) bool: clusters whose patches all lie in one plane with one orientation (a tiled
    floor): they can receive a convolution link as one receiver."""
    p = len(patches)
    out = np.zeros(n0, dtype=bool)
    if p == 0:
        return out
    cen = patches.centroid()
    off = (patches.normal * cen).sum(axis=1)
    scale = float(np.ptp(cen, axis=0).max()) or 1.0
    same = np.zeros(p, dtype=bool)
    same[1:] = ((patches.normal[1:] * patches.normal[:-1]).sum(axis=1) > 1.0 - 1e-9) & \
        (np.abs(off[1:] - off[:-1]) <= 1e-6 * scale)
    breaks = np.concatenate([[0], np.cumsum(~same[1:])])      # breaks[i]: breaks in 1..i
    clusters = np.nonzero(nd.kind[:n0] == CLUSTER)[0]
    lo, hi = nd.patch_lo[clusters], nd.patch_hi[clusters]
    ok = (hi > lo) & (breaks[np.maximum(hi - 1, 0)] - breaks[lo] == 0)
    out[clusters] = ok
    return out


def receiving_patches(patches: Patches, light_directions: np.ndarray | None = None) -> np.ndarray:
    """(p,) bool: patches that can receive light: some of their probe rays meet the scene
    (``escape`` < 1), an emitter's bounding box reaches in front of them (nine probe rays can
    miss a small lamp over an open floor), or a directional light shines on their side. The rest
    (the underside of a floor slab, the outside of a closed room) face only the void."""
    if patches.escape is None:
        return np.ones(len(patches), dtype=bool)
    out = patches.escape < 1.0
    emits = patches.exitance.max(axis=1) > 0
    if np.any(emits):
        v, nv = patches.verts[emits], patches.nverts[emits]
        pts = np.concatenate([v[:, :3].reshape(-1, 3), v[nv == 4, 3]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        reach = (corners @ patches.normal.T).max(axis=0) - np.einsum("ij,ij->i", patches.centroid(), patches.normal)
        out |= reach > 0.0
    if light_directions is not None and len(light_directions):
        out |= np.any(patches.normal @ np.asarray(light_directions, dtype=np.float64).reshape(-1, 3).T < 0.0, axis=1)
    return out


def _aggregate_clusters(nd: Nodes, n0: int, patches: Patches, patch_node: np.ndarray,
                        receiving: np.ndarray) -> None:
    clusters = np.nonzero(nd.kind[:n0] == CLUSTER)[0]
    nd.lo[clusters] = np.inf
    nd.hi[clusters] = -np.inf
    nd.patch_lo[clusters] = np.iinfo(np.int64).max
    nd.patch_hi[clusters] = -1
    for d in range(int(nd.depth[:n0].max()), 0, -1):
        ids = np.nonzero(nd.depth[:n0] == d)[0]
        par = nd.parent[ids]
        np.add.at(nd.area, par, nd.area[ids])
        np.minimum.at(nd.lo, par, nd.lo[ids])
        np.maximum.at(nd.hi, par, nd.hi[ids])
        np.minimum.at(nd.patch_lo, par, nd.patch_lo[ids])
        np.maximum.at(nd.patch_hi, par, nd.patch_hi[ids])
        np.maximum.at(nd.rho_max, par, nd.rho_max[ids])
    nd.centre[clusters] = 0.5 * (nd.lo[clusters] + nd.hi[clusters])
    # Sample points at area quantiles 1/8, 3/8, 5/8, 7/8 of the range: in the patch the quantile
    # falls in, the centroid of the quarter it falls in (not the patch centroid: a cluster made of
    # one large patch gets four distinct points, and an object standing on the middle of a desk
    # does not hide all of them). Only over the members that can receive light: a thin slab's
    # underside or a room's outside would take half the samples, see nothing and (as a random
    # half of the clusters) get no light at all (the bathroom floor: a fifth of its lit points
    # got no direct light). The estimate is then scaled by the area fraction sampled.
    lo, hi = nd.patch_lo[clusters], nd.patch_hi[clusters]
    cum_a = np.concatenate([[0.0], np.cumsum(patches.area)])
    w = patches.area * receiving
    cum_w = np.concatenate([[0.0], np.cumsum(w)])
    tot_a, tot_w = cum_a[hi] - cum_a[lo], cum_w[hi] - cum_w[lo]
    use_w = tot_w > 1e-12 * np.maximum(tot_a, 1e-300)
    nd.sample_cover[clusters] = np.where(use_w, tot_w / np.maximum(tot_a, 1e-300), 1.0)
    q = np.array([0.125, 0.375, 0.625, 0.875])
    pick = np.empty((len(clusters), 4), dtype=np.int64)
    within = np.empty((len(clusters), 4))
    for cum, weight, sel in ((cum_w, w, use_w), (cum_a, patches.area, ~use_w)):
        lo_s, hi_s = lo[sel], hi[sel]
        target = cum[lo_s][:, None] + q[None, :] * (cum[hi_s] - cum[lo_s])[:, None]
        pk = np.clip(np.searchsorted(cum, target, side="right") - 1, lo_s[:, None], hi_s[:, None] - 1)
        pick[sel] = pk
        within[sel] = (target - cum[pk]) / np.maximum(weight[pk], 1e-300)
    quarter = np.clip((4.0 * within).astype(np.int64), 0, 3)
    # A patch root element's own samples are the centroids of its quarters.
    nd.samples[clusters] = nd.samples[patch_node[pick], quarter]
    nd.sample_n[clusters] = patches.normal[pick]
    nd.sample_w[clusters] = 0.25


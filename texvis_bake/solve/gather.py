"""Gather and push/pull (DESIGN.md §5) as numba kernels over the flat node and link arrays.

Irradiance on an element is held at its four sample points (the centroids of its children), so a
link delivers not only its total ``F V B_source`` but also how it varies over the receiver (the
link's ``shape``: F at each sample over the mean F). Push carries that field down: a child's four
samples take the parent's field interpolated at them (bilinear through the samples of a quad,
linear least-squares fit on a triangle), so a coarse link still lights a corner brighter than the
far side.

At leaves B_k = exitance + rho * irradiance_k at each sample; a node's radiosity is the
sample-weighted mean, and a parent's the area-weighted mean of its children. ``b_max``/``b_min``
track the range of leaf radiosity (largest channel) below each node for the refiner.
"""
from __future__ import annotations

import numpy as np
from numba import njit


# Sample positions in a quad's (u, w) square: the centroids of children (0,0),(1,0),(1,1),(0,1).
_QUAD_SAMPLES = np.array([[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [0.25, 0.75]])
_QUAD_CHILD = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]])
# Triangle samples (barycentric): centroids of the corner children and of the middle child.
_TRI_SAMPLES = np.array([[2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3],
                         [1 / 3, 1 / 3, 1 / 3]])
_TRI_CHILD = np.array([[[1, 0, 0], [.5, .5, 0], [.5, 0, .5]], [[.5, .5, 0], [0, 1, 0], [0, .5, .5]],
                       [[.5, 0, .5], [0, .5, .5], [0, 0, 1]], [[0, .5, .5], [.5, 0, .5], [.5, .5, 0]]])


def _quad_weights(uw: np.ndarray) -> np.ndarray:
    """Bilinear interpolation weights (k,4) of the 4 sample values at parameter points (k,2)."""
    a = (uw[:, 0] - 0.25) * 2.0
    b = (uw[:, 1] - 0.25) * 2.0
    return np.stack([(1 - a) * (1 - b), a * (1 - b), a * b, (1 - a) * b], axis=1)


def _tri_fit() -> np.ndarray:
    """(3,4): vertex values of the least-squares linear field through the 4 samples."""
    return np.linalg.pinv(_TRI_SAMPLES)


def _build_push_matrices() -> np.ndarray:
    """(2,4,4,4): [quad/tri][child c] maps parent sample values to the child's sample values."""
    m = np.zeros((2, 4, 4, 4))
    for c in range(4):
        pts = _QUAD_CHILD[c] + _QUAD_SAMPLES * 0.5
        m[0, c] = _quad_weights(pts)
        bary = _TRI_SAMPLES @ _TRI_CHILD[c]          # child samples in parent barycentrics
        m[1, c] = bary @ _tri_fit()
    return m


def corner_extrapolation() -> np.ndarray:
    """(2,4,4): [quad/tri] maps sample values to values at the element's corners (a triangle's
    4th corner repeats its 3rd)."""
    out = np.zeros((2, 4, 4))
    out[0] = _quad_weights(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    tri = np.eye(3) @ _tri_fit()
    out[1, :3] = tri
    out[1, 3] = tri[2]
    return out


def tri_residual() -> np.ndarray:
    """(4,4): sample values minus their least-squares linear fit, for a triangle."""
    return np.eye(4) - _TRI_SAMPLES @ _tri_fit()


PUSH = _build_push_matrices()


@njit(cache=True)
def gather(recv, emit, transfer, shape, emit_w, b_node, split_elem, first_child, e_directional,
           kind, bins, bin_w, n_dirs, n_nodes, cluster_row, n_clusters, tint):
    """Irradiance at every element's 4 samples from element emitters and directional light
    (n,4,3), from cluster emitters (n,4,3), and at every cluster's direction bins
    (n_clusters,26,3), a cluster ``i`` in row ``cluster_row[i]`` (only clusters have rows: they
    are a quarter of a dense scene's nodes); ``emit < 0`` is directional ``-emit-1``. Light through clusters (the
    last two) is the approximate part the receiver balance may scale.

    An emitter that is a split element (``split_elem``) is read as ``sum_c emit_w[l,c] B[child c]``:
    the transfer-weighted mean of its children, so that bright parts near the receiver count as
    such. Otherwise the emitter's mean radiosity is used. ``tint`` (L,3) colours each link's
    transfer (a sky portal's light by direction; 1 elsewhere).
    """
    irr = np.zeros((n_nodes, 4, 3))
    irr_a = np.zeros((n_nodes, 4, 3))
    irr_dir = np.zeros((n_clusters, n_dirs, 3))
    src = np.zeros(3)
    for li in range(recv.shape[0]):
        t = transfer[li]
        if t == 0.0:
            continue
        e = emit[li]
        r = recv[li]
        if e >= 0:
            if split_elem[e]:
                fc = first_child[e]
                for c in range(3):
                    bsum = 0.0
                    for k in range(4):
                        bsum += emit_w[li, k] * b_node[fc + k, c]
                    src[c] = bsum
            else:
                for c in range(3):
                    src[c] = b_node[e, c]
        else:
            for c in range(3):
                src[c] = e_directional[-e - 1, c]
        for c in range(3):
            src[c] *= tint[li, c]
        if kind[r] == 1:
            # A cluster keeps irradiance per direction bin (see prepare.directions.link_bins).
            row = cluster_row[r]
            for k in range(4):
                d = bins[li, k]
                if d >= 0:
                    a = t * bin_w[li, k]
                    for c in range(3):
                        irr_dir[row, d, c] += a * src[c]
            continue
        dst = irr_a if e >= 0 and kind[e] == 1 else irr
        for k in range(4):
            s = t * shape[li, k]
            for c in range(3):
                dst[r, k, c] += s * src[c]
    return irr, irr_a, irr_dir


@njit(cache=True)
def push_pull(order, parent, kind, nverts, normal, child_index, is_leaf, area, sample_w, rho,
              exitance, irr, irr_a, irr_dir, tex_irr, dirs, push, b_out, b_samples, b_max, b_min, irr_total,
              irr_total_a, dir_total, gain, gain_a, cluster_row):
    """One push/pull sweep. ``order``: node ids sorted by depth (parents first);
    ``child_index``: which child of its parent each node is (0..3 for elements).

    Writes node radiosity ``b_out`` (n,3), leaf sample radiosity ``b_samples`` (n,4,3), leaf
    range ``b_max``/``b_min`` (n,) and ``irr_total`` (n,4,3), the irradiance field reaching each
    node from itself and its ancestors. ``tex_irr`` (n,3): mean irradiance a leaf receives through
    radiosity textures (convolution links); it adds to the leaf's mean, not to its smooth field.
    The field through clusters (``irr_a``, the bins) is carried apart in ``irr_total_a``.
    Receiver balance (:func:`receiver_balance`): a leaf takes ``gain`` (n,) times the
    irradiance from element emitters and ``gain_a`` (n,) times the one through clusters.
    Returns the largest change of any leaf's radiosity.
    """
    n = order.shape[0]
    for ii in range(n):
        i = order[ii]
        p = parent[i]
        for k in range(4):
            for c in range(3):
                irr_total[i, k, c] = irr[i, k, c]
                irr_total_a[i, k, c] = irr_a[i, k, c]
        if p < 0:
            if kind[i] == 1:
                ri = cluster_row[i]
                for d in range(dirs.shape[0]):
                    for c in range(3):
                        dir_total[ri, d, c] = irr_dir[ri, d, c]
            continue
        if kind[p] == 1:
            if kind[i] == 1:
                # Cluster to cluster: the bins pass on (each child's own facing fractions then
                # decide its share: energy is conserved).
                ri, rp = cluster_row[i], cluster_row[p]
                for d in range(dirs.shape[0]):
                    for c in range(3):
                        dir_total[ri, d, c] = irr_dir[ri, d, c] + dir_total[rp, d, c]
            else:
                # Cluster to a patch: the bins seen by the patch's normal, on all four samples.
                rp = cluster_row[p]
                for c in range(3):
                    v = 0.0
                    for d in range(dirs.shape[0]):
                        cd = normal[i, 0] * dirs[d, 0] + normal[i, 1] * dirs[d, 1] + normal[i, 2] * dirs[d, 2]
                        if cd > 0.0:
                            v += dir_total[rp, d, c] * cd
                    for k in range(4):
                        irr_total_a[i, k, c] += v
        else:
            t = 0 if nverts[p] == 4 else 1
            ci = child_index[i]
            for k in range(4):
                for j in range(4):
                    w = push[t, ci, k, j]
                    for c in range(3):
                        irr_total[i, k, c] += w * irr_total[p, j, c]
                        irr_total_a[i, k, c] += w * irr_total_a[p, j, c]
    acc = np.zeros((b_out.shape[0], 3))
    for ii in range(n):
        b_max[order[ii]] = -np.inf
        b_min[order[ii]] = np.inf
    change = 0.0
    for ii in range(n - 1, -1, -1):
        i = order[ii]
        if is_leaf[i]:
            hi = -np.inf
            for c in range(3):
                mean = 0.0
                for k in range(4):
                    # The mean keeps the exact delivered energy; only the stored field (for
                    # display) is clamped where an interpolated field dips below zero.
                    v = exitance[i, c] + rho[i, c] * (gain[i] * irr_total[i, k, c]
                                                       + gain_a[i] * irr_total_a[i, k, c])
                    b_samples[i, k, c] = max(v, 0.0)
                    mean += sample_w[i, k] * v
                mean += rho[i, c] * tex_irr[i, c]
                d = abs(mean - b_out[i, c])
                if d > change:
                    change = d
                b_out[i, c] = mean
                if mean > hi:
                    hi = mean
            b_max[i] = hi
            b_min[i] = hi
        else:
            a = area[i]
            for c in range(3):
                b_out[i, c] = acc[i, c] / a if a > 0 else 0.0
        p = parent[i]
        if p >= 0:
            a = area[i]
            for c in range(3):
                acc[p, c] += a * b_out[i, c]
            if b_max[i] > b_max[p]:
                b_max[p] = b_max[i]
            if b_min[i] < b_min[p]:
                b_min[p] = b_min[i]
    return change


# How far the links' form factor sum at a leaf may exceed 1 before it is scaled back: point
# samples put it a few percent either side of the truth in ordinary scenes, and the energy
# normalisation sets how much each patch sends; only beyond this slack is a leaf's intake cut.
FORM_FACTOR_SLACK = 0.05
# rho * (form factor sum) of any leaf stays below this: every sweep is then a contraction. It
# only bites on surfaces of reflectance above 0.93 (white room: 16 % of the area above 0.9, some
# at 1.0); 0.995 let the iteration crawl there (white room at draft: 79 sweeps in the last pass,
# 62 s of sweeps at 0.98 against 97 s).
CONTRACTION = 0.98


def receiver_balance(f_elem: np.ndarray, f_clus: np.ndarray, f_tex: np.ndarray,
                     rho_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(gain (n,), gain_a (n,)) of every leaf on the irradiance from element emitters and on
    the one through clusters.

    A point's form factors to everything it sees sum to at most 1. The links' sum at a leaf is
    ``f_elem`` (element emitters: exact point-to-polygon form factors, through every ancestor) +
    ``f_clus`` (links from or into clusters: point-sampled, isotropic) + ``f_tex`` (convolution
    links). Between touching clusters of a dense interior the cluster part reached 5-470 times
    what it can be, which creates light and, with high reflectance, made the iteration diverge.
    Where the sum exceeds 1 + FORM_FACTOR_SLACK (or CONTRACTION / rho), the cluster part is
    scaled to fit, then (rarely) the element part; convolution links, exact shadows of direct
    light, are kept. Each leaf then gathers less than CONTRACTION / rho of the largest radiosity,
    so every sweep is a contraction and the iteration converges."""
    cap = np.minimum(1.0 + FORM_FACTOR_SLACK, CONTRACTION / np.maximum(rho_max, 1e-12))
    room = np.maximum(cap - f_tex, 0.0)
    gain = np.ones_like(f_elem)
    gain_a = np.ones_like(f_elem)
    over_e = f_elem > room
    gain[over_e] = room[over_e] / f_elem[over_e]
    gain_a[over_e] = 0.0
    rest = np.maximum(room - f_elem, 0.0)
    over_a = ~over_e & (f_clus > rest)
    gain_a[over_a] = rest[over_a] / f_clus[over_a]
    return gain, gain_a

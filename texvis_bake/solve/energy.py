"""Energy accounting of a link set: where each leaf's light goes (DESIGN.md §5).

Gather and push/pull are linear, so the power a link delivers per unit radiosity of its
emitter is a fixed number ``P_l`` (W per W/m^2, i.e. m^2): the receiver's *response* (power
absorbed + reflected by its leaves per unit irradiance at each of its four samples, or per
direction bin for a cluster) dotted with the link's shape, times F V. Reading the emitter takes
``A_e / A_E`` of each leaf's radiosity (a split emitter: ``w_c A_e / A_c`` below child c), so
every leaf e sends the fraction

    out_e = sum over links l from e or an ancestor of e  P_l * share_l(e) / A_e

of its power somewhere. In a closed scene the exact answer is 1 for every leaf; the solver's is
off by its transfer errors (a coarse link's point-sampled form factor and visibility: single
leaves range 0.6-1.5 in the hard-case rooms), and ``sum_e A_e B_e (out_e - 1)`` is exactly the
power it creates (or loses) per bounce.

:func:`normalise` scales the links so that each patch (input polygon) sends what a ray-traced
estimate says it can (:func:`leaf_openness`: the fraction of its cosine-weighted hemisphere
that reaches a reflecting surface; 1 in a closed room, less toward an opening or a black
surface), wherever the two differ by more than the estimate's noise. The links still decide
*where* the light goes; this only fixes *how much* leaves, so energy balances in closed scenes
(hard-case rooms: 0.970-1.018 before, 0.991-1.001 after) and transfer errors of coarse links no
longer create or destroy light (office sample at medium: rel. RMSE 0.110 -> 0.097).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..prepare.directions import DIRS
from ..prepare.hierarchy import CLUSTER, Hierarchy
from .gather import PUSH
from ..prepare.raytrace import hemisphere_rays

OPENNESS_RAYS = 16      # per leaf element (4 x 4 stratified) ...
EMITTER_RAYS = 256      # ... and per emitting leaf (16 x 16): emitters carry most of the power
OPENNESS_CHUNK_RAYS = 1 << 20
SIGNIFICANCE = 2.0      # standard errors of the openness estimate a patch must be off by
CLUSTER_SHARE = 0.02    # share of its light a cluster's own links carry to merge its patches


def receiver_response(h: Hierarchy, reflecting_only: bool = False,
                      gain: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(r (n,4), R (n_clusters,26)): power (W) the leaves below a node take in per W/m^2 of
    irradiance at each of its samples (element) or in each direction bin (cluster, in its row of
    :meth:`Hierarchy.cluster_rows`).
    ``reflecting_only``: black leaves (rho = 0: a lamp inside a cluster receiver) take nothing;
    ``gain`` (n,): a receiver-balance gain of each leaf (gather.receiver_balance)."""
    nd = h.nodes
    n = nd.n
    r = np.zeros((n, 4))
    cl_row, n_cl = h.cluster_rows()
    big_r = np.zeros((n_cl, len(DIRS)))
    leaf = nd.n_children[:n] == 0
    if reflecting_only:
        leaf &= nd.rho[:n].max(axis=1) > 0
    r[leaf] = nd.area[:n][leaf, None] * nd.sample_w[:n][leaf]
    if gain is not None and len(gain) == n:
        r[leaf] *= gain[leaf, None]
    depth = nd.depth[:n]
    kind = nd.kind[:n]
    split = (nd.n_children[:n] == 4) & (kind != CLUSTER)
    for d in range(int(depth.max()) - 1, -1, -1):
        # A split element's children read its field through the push matrices (transposed).
        pe = np.nonzero(split & (depth == d))[0]
        if len(pe):
            kids = nd.first_child[pe][:, None] + np.arange(4)
            tri = (nd.nverts[pe] == 3).astype(np.int64)
            r[pe] = np.einsum("pckj,pck->pj", PUSH[tri], r[kids])
        # A cluster passes its bins on to child clusters; a child patch takes the bins its
        # normal sees, on all four samples.
        pc = np.nonzero((kind == CLUSTER) & (depth == d))[0]
        if len(pc):
            nc = nd.n_children[pc].astype(np.int64)
            owner = np.repeat(pc, nc)
            kid = np.repeat(nd.first_child[pc], nc) + (np.arange(nc.sum()) - np.repeat(np.cumsum(nc) - nc, nc))
            contrib = np.where((kind[kid] == CLUSTER)[:, None], big_r[np.maximum(cl_row[kid], 0)],
                               r[kid].sum(axis=1)[:, None] * np.maximum(nd.normal[kid] @ DIRS.T, 0.0))
            np.add.at(big_r, cl_row[owner], contrib)
    return r, big_r


@njit(cache=True)
def _link_power(t, recv, kind, shape, bins, bin_w, r, big_r, cluster_row):
    out = np.zeros(t.shape[0])
    for li in range(t.shape[0]):
        if t[li] == 0.0:
            continue
        rv = recv[li]
        acc = 0.0
        if kind[rv] == 1:
            for k in range(4):
                if bins[li, k] >= 0:
                    acc += bin_w[li, k] * big_r[cluster_row[rv], bins[li, k]]
        else:
            for k in range(4):
                acc += shape[li, k] * r[rv, k]
        out[li] = t[li] * acc
    return out


def link_power(h: Hierarchy, links, response=None) -> np.ndarray:
    """(L,) power each link delivers per unit radiosity of its emitter (m^2)."""
    r, big_r = response if response is not None else receiver_response(h)
    n = h.nodes.n
    return _link_power(links.transfer(), np.ascontiguousarray(links.recv, dtype=np.int64),
                       h.nodes.kind[:n], links.shape, links.bins, links.bin_w, r,
                       big_r if len(big_r) else np.zeros((1, len(DIRS))), h.cluster_rows()[0])


def _reads(h: Hierarchy, emit: np.ndarray, ew: np.ndarray | None):
    """Which nodes each link reads its emitter's radiosity from, and with what weight (summing to
    1 per link), as the gather does: (link (m,), node (m,), weight (m,)). An emitter is read as
    its mean, a split element (when ``ew`` (L,4) is given) as its children weighted by ``ew``;
    directional links (emit < 0) read nothing."""
    nd = h.nodes
    ok = emit >= 0
    split = np.zeros(len(emit), dtype=bool)
    if ew is not None:
        split[ok] = (nd.n_children[emit[ok]] == 4) & (nd.kind[emit[ok]] != CLUSTER)
    whole = np.nonzero(ok & ~split)[0]
    sp = np.nonzero(split)[0]
    link = np.concatenate([whole, np.repeat(sp, 4)])
    node = np.concatenate([emit[whole], (nd.first_child[emit[sp]][:, None] + np.arange(4)).ravel()])
    weight = np.concatenate([np.ones(len(whole)), ew[sp].astype(np.float64).ravel() if len(sp) else []])
    return link, node, weight


def _standard_power(h: Hierarchy, links, reflecting_only: bool, gain) -> np.ndarray:
    """(L,) power per unit emitter radiosity of the standard links, with the receiver balance
    ``gain`` = (on light from element emitters, on light through clusters), each (n,), or None."""
    if gain is None or gain[0] is None:
        return link_power(h, links, receiver_response(h, reflecting_only))
    nd = h.nodes
    through = nd.kind[links.recv] == CLUSTER
    ok = links.emit >= 0
    through[ok] |= nd.kind[links.emit[ok]] == CLUSTER
    p_elem = link_power(h, links, receiver_response(h, reflecting_only, gain[0]))
    p_clus = link_power(h, links, receiver_response(h, reflecting_only, gain[1]))
    return np.where(through, p_clus, p_elem)


def _all_reads(h: Hierarchy, links, textures=None, reflecting_only: bool = False, gain=None):
    """Standard links (as the gather reads them) followed by convolution links (their source's
    mean), with their current power (scales included; ``reflecting_only``: the power onto
    reflecting leaves only): (emit (L+C,), number of standard links, and per read of a node:
    link, node, coef = weight * power / area of the node)."""
    t_emit = np.zeros(0, np.int64)
    t_pow = np.zeros(0)
    if textures is not None and len(textures) and len(textures.entry_leaf):
        t_emit = np.array([lk.emit for lk in textures.links], dtype=np.int64)
        t_pow = textures.link_power(h, reflecting_only)
        if textures.scale is not None:
            t_pow = t_pow * textures.scale
    n_std = len(links)
    std, conv = _reads(h, links.emit, links.ew), _reads(h, t_emit, None)
    link = np.concatenate([std[0], conv[0] + n_std])
    node = np.concatenate([std[1], conv[1]])
    weight = np.concatenate([std[2], conv[2]])
    power = np.concatenate([_standard_power(h, links, reflecting_only, gain), t_pow])
    coef = weight * power[link] / np.maximum(h.nodes.area[node], 1e-300)
    return np.concatenate([links.emit, t_emit]), n_std, link, node, weight, coef


@njit(cache=True)
def _add_down(parent, values):
    """values[i] += values[parent[i]] from the root down (node ids: parents before children)."""
    for i in range(values.shape[0]):
        p = parent[i]
        if p >= 0:
            values[i] += values[p]


@njit(cache=True)
def _coarsest_marked(parent, marked):
    """(n,) the coarsest marked ancestor (or self) of every node, -1 where none."""
    out = np.full(parent.shape[0], -1, dtype=np.int64)
    for i in range(parent.shape[0]):
        p = parent[i]
        if p >= 0 and out[p] >= 0:
            out[i] = out[p]
        elif marked[i]:
            out[i] = i
    return out


def _down(h: Hierarchy, per_area: np.ndarray) -> np.ndarray:
    """(n,) at leaf elements: the sum of ``per_area`` over the leaf and its ancestors; else 0."""
    nd = h.nodes
    n = nd.n
    out = per_area.copy()
    _add_down(nd.parent[:n], out)
    out[(nd.n_children[:n] != 0) | (nd.kind[:n] == CLUSTER)] = 0.0
    return out


def leaf_out_fraction(h: Hierarchy, links, textures=None) -> np.ndarray:
    """(n,) for every leaf element the fraction of its power its links deliver (see module
    docstring); 0 on other nodes."""
    gain = (getattr(links, "leaf_gain", None), getattr(links, "leaf_gain_a", None))
    _, _, _, node, _, coef = _all_reads(h, links, textures, gain=gain)
    return _down(h, np.bincount(node, coef, h.nodes.n))


def leaf_openness(prepared, leaves: np.ndarray, n_rays: int = OPENNESS_RAYS, seed: int = 0,
                  with_hits: bool = False):
    """(k,) for each leaf element the fraction of ``n_rays`` cosine-distributed rays (stratified
    in direction, from jittered points on the element) that reach the front of a surface that
    reflects (a back face of a single-sided surface, a black one or the sky: lost).
    ``with_hits``: also (k,) the fraction that reach any side a patch has (reflecting, black or
    emitting: what links can bring light from), as a second array."""
    h = prepared.hierarchy
    nd = h.nodes
    k = len(leaves)
    if k == 0:
        return (np.zeros(0), np.zeros(0)) if with_hits else np.zeros(0)
    side = max(int(round(np.sqrt(n_rays))), 1)
    m = side * side
    rng = np.random.default_rng(seed)
    n = nd.n
    pt = h.patches
    reflects = np.concatenate([pt.reflectance.max(axis=1) > 0, [False]])
    tri_n = prepared.scene.triangle_normals()
    frac = np.zeros(k)
    hits = np.zeros(k)
    # In chunks of about OPENNESS_CHUNK_RAYS rays (all at once, the bathroom's 8.7 M rays were
    # its peak memory); the jitter stream is the same as one draw for all leaves.
    step = max(1, OPENNESS_CHUNK_RAYS // m)
    for lo in range(0, k, step):
        part = np.ascontiguousarray(leaves[lo:lo + step], dtype=np.int64)
        jitter = rng.random((len(part), m, 4))
        origins, dirs = hemisphere_rays(nd.verts[:n], nd.nverts[:n], nd.normal[:n], part, side, jitter,
                                        prepared.rays.epsilon_m)
        prim, _, _, _ = prepared.rays.intersect(origins, dirs)
        hit = np.nonzero(prim >= 0)[0]
        reached = np.zeros(len(prim), dtype=bool)
        any_side = np.zeros(len(prim), dtype=bool)
        if len(hit):
            tri = prim[hit]
            front = (tri_n[tri] * dirs[hit]).sum(axis=1) < 0
            patch = np.where(front, pt.tri_front[tri], pt.tri_back[tri])
            reached[hit] = reflects[patch]          # patch -1 (no such side) reads the False
            any_side[hit] = patch >= 0
        frac[lo:lo + step] = reached.reshape(len(part), m).mean(axis=1)
        hits[lo:lo + step] = any_side.reshape(len(part), m).mean(axis=1)
    if with_hits:
        return frac, hits
    return frac


def trace_targets(prepared, leaves: np.ndarray, seed: int = 0):
    """(openness (k,), rays used (k,), hit fraction (k,)) of leaf elements: EMITTER_RAYS for
    emitting leaves (their light is most of what the balance counts, so their estimate must be
    the tightest), OPENNESS_RAYS for the others; the hit fraction is the share of the rays that
    reach any side a patch has (see :func:`leaf_openness`)."""
    nd = prepared.hierarchy.nodes
    leaves = np.asarray(leaves, dtype=np.int64)
    emits = nd.exitance[leaves].max(axis=1) > 0
    target = np.zeros(len(leaves))
    hits = np.zeros(len(leaves))
    rays = np.where(emits, EMITTER_RAYS, OPENNESS_RAYS)
    for sel, k, sd in ((emits, EMITTER_RAYS, seed + 7919), (~emits, OPENNESS_RAYS, seed)):
        if np.any(sel):
            target[sel], hits[sel] = leaf_openness(prepared, leaves[sel], k, seed=sd, with_hits=True)
    return target, rays, hits


@njit(cache=True)
def _proportional_scaling(scale, read_link, read_node, read_w, coef, reads, parent, is_leaf, area,
                          ids, group, w, t_group, sigma, iterations, lo, hi):
    """The iterations of :func:`normalise` in place on ``scale`` (numpy's version took 0.65 s
    of the 16k-polygon room's solve): out per leaf from the scaled links, per group its
    weighted sum against the goal, each link times the area mean of its group ratio over what
    it reads. Returns (group sums before, after, iterations done)."""
    n = parent.shape[0]
    n_groups = t_group.shape[0]
    o_group = np.zeros(n_groups)
    before = np.zeros(n_groups)
    done = 0
    for it in range(iterations + 1):
        out = np.zeros(n)
        for m in range(read_link.shape[0]):
            out[read_node[m]] += coef[m] * scale[read_link[m]]
        for i in range(n):                      # parents precede children
            if parent[i] >= 0:
                out[i] += out[parent[i]]
        o_group[:] = 0.0
        for j in range(ids.shape[0]):
            o_group[group[j]] += w[j] * out[ids[j]]
        if it == 0:
            before[:] = o_group
        if it == iterations:
            break
        r_group = np.ones(n_groups)
        worst = 0.0
        for g in range(n_groups):
            d = o_group[g] - t_group[g]
            excess = abs(d) - sigma[g]
            if excess > 0.0 and o_group[g] > 0.0:
                goal = o_group[g] - excess if d > 0 else o_group[g] + excess
                r_group[g] = goal / o_group[g]
                worst = max(worst, abs(r_group[g] - 1.0))
        if worst < 1e-5:
            break
        done = it + 1
        acc = np.zeros(n)
        wsum = np.zeros(n)
        for j in range(ids.shape[0]):
            acc[ids[j]] = r_group[group[j]] * area[ids[j]]
            wsum[ids[j]] = area[ids[j]]
        for i in range(n):
            if is_leaf[i] and wsum[i] == 0.0:
                acc[i] = area[i]                 # leaves outside any group: ratio 1
                wsum[i] = area[i]
        for i in range(n - 1, -1, -1):
            if parent[i] >= 0:
                acc[parent[i]] += acc[i]
                wsum[parent[i]] += wsum[i]
        factor = np.zeros(scale.shape[0])
        for m in range(read_link.shape[0]):
            node = read_node[m]
            ratio = acc[node] / wsum[node] if wsum[node] > 0.0 else 1.0
            factor[read_link[m]] += read_w[m] * ratio
        for li in range(scale.shape[0]):
            f = factor[li] if reads[li] else 1.0
            scale[li] = min(max(scale[li] * f, lo), hi)
    return before, o_group, done


def normalise(h: Hierarchy, links, target: np.ndarray, textures=None,
              radiosity: np.ndarray | None = None, n_rays=OPENNESS_RAYS, iterations: int = 8,
              clip: tuple[float, float] = (0.5, 2.0), gain: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, dict]:
    """(scale of ``links`` (L,), scale of the convolution links (C,), stats): factors on the
    transfers so that every group of leaves sends out the ray-traced fraction ``target`` (n,)
    (given on leaves, from ``n_rays`` rays each: a number or (n,); see :func:`trace_targets`).
    Leaves weigh by power when ``radiosity`` (n,3) is given, else by area. ``links`` and
    ``textures`` must be unscaled (their powers are read as they are).

    A group is a patch, not a leaf: below a coarse link every leaf sends the same share, so
    single leaves are off by the link's spatial averaging (which its receiver does not see);
    matching each leaf distorted the field (measured: Cornell box rel. RMSE 0.069 -> 0.088).
    Patches below a non-planar cluster whose own links carry at least CLUSTER_SHARE of its
    light form one group with it (see below).
    A group is corrected only by what lies beyond SIGNIFICANCE standard errors of its target.
    Iterative proportional scaling: each link takes the mean, over the leaves it reads, of its
    group's goal / out. Standard and convolution links are scaled alike (scaling only one kind
    moved the whole correction onto the receivers it lights). Factors are clipped to ``clip``."""
    nd = h.nodes
    n = nd.n
    leaf = (nd.n_children[:n] == 0) & (nd.kind[:n] != CLUSTER)
    # The links' powers as they are now (the caller resets earlier scales first), onto
    # reflecting leaves only: the target counts what reaches a reflecting surface, and light a
    # cluster link puts on a lamp inside its receiver is absorbed there (counted, it made the
    # ceilings of the generated rooms 3-8 % too dark: their lamps hang in ceiling clusters).
    emit, n_std, read_link, read_node, read_w, coef = _all_reads(h, links, textures, reflecting_only=True, gain=gain)
    scale = np.ones(len(emit))
    if len(emit) == 0 or not np.any(leaf):
        return scale[:n_std], scale[n_std:], {"leaves": int(leaf.sum())}
    reads = np.bincount(read_link, read_w, len(emit)) > 0

    ids = np.nonzero(leaf)[0]
    # Groups: a patch, unless a cluster above it emits a link. A cluster is read as its mean
    # (each member sends the same share, whichever way it faces: a sphere light's top half sends
    # as much toward the floor as its bottom), so only the cluster's total can be matched there.
    # Only clusters whose own links carry a noticeable share of their light count (a room's
    # cluster sending 0.1 % of it to a small object does not merge the room's patches).
    own_share = np.bincount(read_node, coef, n)
    marked = (nd.kind[:n] == CLUSTER) & (own_share >= CLUSTER_SHARE)
    if h.planar is not None:
        # A planar cluster's members all face one way: the mean read is their own share.
        marked[: len(h.planar)] &= ~h.planar
    top = _coarsest_marked(nd.parent[:n], marked)[ids]
    group = np.unique(np.where(top >= 0, top, n + nd.patch[ids]), return_inverse=True)[1].reshape(-1)
    w = nd.area[ids]
    if radiosity is not None:
        # Weighted by power (what the energy balance counts), with a floor so that dark leaves
        # (all of them before the first solve) still count by area.
        lum = np.maximum(radiosity[ids] @ np.array([0.2126, 0.7152, 0.0722]), 0.0)
        mean = float(np.average(lum, weights=w)) if w.sum() > 0 else 0.0
        w = w * (lum + 0.1 * mean + 1e-300)
    n_groups = int(group.max()) + 1
    t_group = np.bincount(group, w * target[ids], n_groups)
    # The target is a Monte Carlo estimate: a patch is only corrected by what lies beyond
    # SIGNIFICANCE standard errors of it (exact where every ray hit, as in a closed room).
    t = target[ids]
    k = np.broadcast_to(np.asarray(n_rays, dtype=np.float64), (n,))[ids]
    sigma = SIGNIFICANCE * np.sqrt(np.bincount(group, w * w * t * (1 - t) / np.maximum(k, 1.0), n_groups))
    area = nd.area[:n].astype(np.float64)
    is_leaf = (nd.n_children[:n] == 0).astype(np.bool_)
    before, o_group, done = _proportional_scaling(
        scale, read_link, read_node, read_w, coef, reads, nd.parent[:n].astype(np.int64),
        is_leaf, area, ids.astype(np.int64), group.astype(np.int64), w, t_group, sigma,
        iterations, float(clip[0]), float(clip[1]))
    stats = {
        "groups": int(n_groups), "groups_under_cluster_emitters": int(len(np.unique(top[top >= 0]))),
        "groups_corrected": int((np.abs(before - t_group) > sigma).sum()),
        "out_minus_target_before": float(np.abs(before - t_group).sum() / w.sum()),
        "out_minus_target_after": float(np.abs(o_group - t_group).sum() / w.sum()),
        "target_mean": float(t_group.sum() / w.sum()),
        "scale_min": float(scale.min()), "scale_max": float(scale.max()),
        "iterations": done,
    }
    return scale[:n_std], scale[n_std:], stats

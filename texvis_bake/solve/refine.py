"""The error-driven refiner (DESIGN.md §4.2, §5.1), array-shaped.

A frontier of candidate links (receiver, emitter) is evaluated in batches: the oracle gives the
transfer bounds and visibility for the whole batch, boolean masks split it into accepted links
and pairs to subdivide, and the children pairs form the next frontier. Accept rules, in order:

1. the receiver cannot reflect (rho = 0) or no transfer is possible (culled): dropped;
2. the emitter is dark: stored *deferred* (no rays yet), re-examined after the next solve;
3. the largest possible transfer rho_R * B_S * F_hi is below ``eps``: accepted;
4. (convolution enabled) an element receiver of an element source or distant light, not proven
   visible: :class:`.convolution.decide.Decider` may make it a *convolution link* (kept apart,
   in ``plans``); where the shadow was found smooth, its gradient g stops subdividing a
   receiver whose diameter T already has T g / 4 <= eps_max / display white (smooth shading
   then represents the penumbra within eps_max; visibility re-sampled with 16 rays);
5. the error bound rho_R * (B_S G + F_hi (B_S^max - B_S^min)) is at most ``eps_max``, with
   G = F_dev (how far the receiver's interpolated field can be off) when visibility is proven
   (shaft culling) and G = F_hi otherwise (any part may be lit or not): accepted; if all its rays
   were blocked, even after trying all 16 pairings of the end samples, dropped; a cluster that
   sees a directional light in part (its visibility from 64 points of its members drawn by area
   x cos, :func:`.links.cluster_distant_visibility`) is split instead;
6. otherwise a side is subdivided: the receiver when it is the larger or, for a proven-visible
   element pair, when its field is the problem (the exact form factor already integrates the
   emitter); else the emitter. If neither side can be split (elements below ``area_min``) the
   link is accepted and counted as *forced*.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..prepare.directions import DIRS, link_bins
from ..prepare.hierarchy import CLUSTER, Hierarchy
from ..prepare.lights import Directional
from ..prepare.raytrace import RayScene
from .convolution.decide import R_ENERGY
from .kernels import source_terms
from .links import (VIS_DEFERRED, VIS_FULL, VIS_NONE, VIS_PARTIAL, blocker_candidates_for, cluster_distant_visibility,
                    fine_means, geometric_terms, portal_blocked, visibility)

BATCH = 200_000
# A cluster whose bounding box has a diagonal below 2 sqrt(area_min) is a leaf of refinement: its
# members are smaller than the finest element the solution may have, so links stop at it and it
# receives as a whole (its direction bins, pushed to its members by their normals); light
# exchanged inside it is not simulated (counted in ``RefineStats.small_cluster_self``).
CLUSTER_LEAF_DIAG2 = 4.0
# Hint flag: an ancestor pair was a convolution candidate and was refused; children are not
# re-tested (they are smaller, their shadows no sharper: the seed's top-down order).
NO_CONV = 8
MAX_DEPTH = 30


@dataclass
class Links:
    """Accepted links (structure of arrays, compact dtypes: there are millions).
    ``emit < 0``: directional light ``-emit-1``."""

    recv: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    emit: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    f: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    f_dev: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    f_hi: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    v: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    vis: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    ew: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    shape: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    bins: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.int8))
    bin_w: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    # Energy normalisation factor on the transfer (solve.energy.normalise); None: all 1.
    scale: np.ndarray | None = None
    # Receiver balance per node (gather.receiver_balance) on the light from element emitters and
    # on the light through clusters, set for the final link set of a pass; None: gain 1.
    leaf_gain: np.ndarray | None = None
    leaf_gain_a: np.ndarray | None = None
    # (L,3) float32 colour of the transfer per link (a sky portal's light by direction,
    # prepare.portals); None: all 1.
    tint: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.recv)

    def nbytes(self) -> int:
        """Bytes held by the per-link arrays."""
        arrays = [self.recv, self.emit, self.f, self.f_dev, self.f_hi, self.v, self.vis, self.ew, self.shape,
                  self.bins, self.bin_w] + [a for a in (self.scale, self.tint) if a is not None]
        return int(sum(a.nbytes for a in arrays))

    @staticmethod
    def concat(parts: list["Links"]) -> "Links":
        parts = [p for p in parts if len(p)]
        if not parts:
            return Links()
        out = Links(*(np.concatenate([getattr(p, n) for p in parts])
                      for n in ("recv", "emit", "f", "f_dev", "f_hi", "v", "vis", "ew", "shape", "bins",
                                  "bin_w")))
        if any(p.scale is not None for p in parts):
            out.scale = np.concatenate([p.scale if p.scale is not None else np.ones(len(p), np.float32)
                                        for p in parts])
        if any(p.tint is not None for p in parts):
            out.tint = np.concatenate([p.tint if p.tint is not None else np.ones((len(p), 3), np.float32)
                                       for p in parts])
        return out

    def take(self, mask: np.ndarray) -> "Links":
        return Links(self.recv[mask], self.emit[mask], self.f[mask], self.f_dev[mask],
                     self.f_hi[mask], self.v[mask], self.vis[mask], self.ew[mask], self.shape[mask],
                     self.bins[mask], self.bin_w[mask],
                     None if self.scale is None else self.scale[mask],
                     tint=None if self.tint is None else self.tint[mask])

    def tints(self) -> np.ndarray:
        """(L,3) float32: ``tint``, or ones."""
        return self.tint if self.tint is not None else np.ones((len(self), 3), np.float32)

    def transfer(self) -> np.ndarray:
        """F * V (times the energy normalisation) per link; deferred links carry nothing yet."""
        t = np.where(self.vis == VIS_DEFERRED, 0.0, self.f.astype(np.float64) * self.v)
        return t if self.scale is None else t * self.scale


@dataclass
class RefineStats:
    evaluated: int = 0
    rays_links: int = 0
    forced: int = 0
    deferred: int = 0
    dropped_occluded: int = 0
    kept_occluded_sky: int = 0
    culled: int = 0
    split_receiver: int = 0
    split_emitter: int = 0
    proven_visible: int = 0
    smooth_shadow_stops: int = 0
    unknown_visibility: int = 0       # links none of whose receiver samples faced the light
    small_cluster_self: int = 0


@dataclass
class Thresholds:
    eps_max: float
    eps: float
    area_min: float
    n_rays: int


class Refiner:
    """Holds the per-solve context: hierarchy, rays, current radiosities."""

    def __init__(self, h: Hierarchy, rays: RayScene, dirl: Directional, thr: Thresholds,
                 decider=None):
        self.h = h
        self.rays = rays
        self.dirl = dirl
        self.thr = thr
        self.stats = RefineStats()
        self.progress = None
        self.budget = None          # limits.Budget, checked per batch
        self.links_before = 0       # links kept from earlier passes (for the memory prediction)
        self.decider = decider
        self.plans: list = []

    # -- current radiosity used by the oracle (max channel), set by the solver before each pass
    def set_radiosity(self, b_node: np.ndarray, b_max: np.ndarray, b_min: np.ndarray) -> None:
        self.b_src = b_node.max(axis=1)
        self.b_rng = np.maximum(b_max - b_min, 0.0)
        self.b_rng[~np.isfinite(self.b_rng)] = 0.0
        self.e_dir = self.dirl.irradiance.max(axis=1) if len(self.dirl) else np.zeros(0)
        self._emission_samples(b_node)

    def _emission_samples(self, b_node: np.ndarray) -> None:
        """Points a node emits from: an element's own samples (its children's centroids, each
        standing for that child's area); for a cluster, the centroids of the patches at the
        quantiles 1/8, 3/8, 5/8, 7/8 of its emitted *power*, each standing for a quarter of it
        (so a cluster holding lights radiates from the lights, with their normals)."""
        h = self.h
        nd = h.nodes
        n = nd.n
        self.emit_samples = nd.samples[:n].copy()
        self.emit_sample_n = nd.sample_n[:n].copy()
        self.emit_sample_a = nd.sample_w[:n] * nd.area[:n, None]
        pt = h.patches
        power = pt.area * (b_node[h.patch_node] @ np.array([0.2126, 0.7152, 0.0722]))
        cum = np.concatenate([[0.0], np.cumsum(power)])
        clusters = np.nonzero(nd.kind[:n] == CLUSTER)[0]
        lo, hi = nd.patch_lo[clusters], nd.patch_hi[clusters]
        total = cum[hi] - cum[lo]
        lit = total > 0
        q = np.array([0.125, 0.375, 0.625, 0.875])
        c, lo, hi = clusters[lit], lo[lit], hi[lit]
        target = cum[lo][:, None] + q[None, :] * (cum[hi] - cum[lo])[:, None]
        pick = np.clip(np.searchsorted(cum, target, side="right") - 1, lo[:, None], hi[:, None] - 1)
        self.emit_samples[c] = pt.centroid()[pick]
        self.emit_sample_n[c] = pt.normal[pick]
        self.emit_sample_a[c] = pt.area[pick]

    def _source(self, emit: np.ndarray, recv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per link: the emitter's radiosity (largest channel) and the spread of radiosity over
        it: for an element, over its children; for a cluster, a bright member (a light among dim
        surfaces) makes its four power samples a rough stand-in, the more so the larger the
        cluster looks, so the spread is scaled by (size / distance)^2."""
        nd = self.h.nodes
        n = nd.n
        e_dir = self.e_dir if len(self.e_dir) else np.zeros(1)
        return source_terms(np.ascontiguousarray(emit, dtype=np.int64),
                            np.zeros(0, np.int64) if recv is None else np.ascontiguousarray(recv, dtype=np.int64),
                            self.b_src, self.b_rng, e_dir, nd.kind[:n], nd.lo[:n], nd.hi[:n], nd.centre[:n])

    def splittable(self, nodes: np.ndarray) -> np.ndarray:
        nd = self.h.nodes
        out = np.zeros(len(nodes), dtype=bool)
        ok = nodes >= 0
        n = nodes[ok]
        clus = nd.kind[n] == CLUSTER
        ext2 = np.sum((nd.hi[n] - nd.lo[n]) ** 2, axis=1)
        clus &= ext2 > CLUSTER_LEAF_DIAG2 * self.thr.area_min
        elem_ok = (nd.kind[n] != CLUSTER) & (nd.area[n] * 0.25 >= self.thr.area_min) & (nd.depth[n] < MAX_DEPTH)
        out[ok] = clus | elem_ok
        return out

    def emission(self):
        return self.emit_samples, self.emit_sample_n, self.emit_sample_a

    def error(self, links: Links, recv_rho: np.ndarray | None = None) -> np.ndarray:
        """The error bound (W/m^2) of stored links with the current radiosities."""
        b, rng = self._source(links.emit, links.recv)
        rho = self.h.nodes.rho_max[links.recv] if recv_rho is None else recv_rho
        geometric = np.where(links.vis == VIS_FULL, links.f_dev, links.f_hi)
        return rho * (b * geometric + links.f_hi * rng)

    # ------------------------------------------------------------------ main loop
    def refine(self, recv: np.ndarray, emit: np.ndarray, hint: np.ndarray) -> list[Links]:
        """Refine the frontier; returns the accepted links (deferred ones included) in parts, to
        be concatenated once by the caller."""
        stack = [(recv, emit, hint)]
        out: list[Links] = []
        n_acc = 0
        pending = sum(len(x[0]) for x in stack)
        while stack:
            r, e, hv = stack.pop()
            pending -= len(r)
            if len(r) > BATCH:
                for s in range(0, len(r), BATCH):
                    stack.append((r[s:s + BATCH], e[s:s + BATCH], hv[s:s + BATCH]))
                pending += len(r)
                continue
            acc, (cr, ce, ch) = self._step(r, e, hv)
            out.append(acc)
            n_acc += len(acc)
            if len(cr):
                stack.append((cr, ce, ch))
                pending += len(cr)
            if self.budget is not None:
                # Accepted links and pairs still to refine both hold memory.
                self.budget.check("refining links", self.links_before + n_acc + pending, self.h.nodes.n)
            if self.progress is not None:
                self.progress(self.stats.evaluated, n_acc)
        return out

    def _step(self, r, e, hint):
        nd = self.h.nodes
        thr = self.thr
        st = self.stats
        # Self pairs: clusters split on both sides, elements (planar) see nothing of themselves.
        selfp = r == e
        if np.any(selfp):
            sr = r[selfp]
            sr = sr[nd.kind[sr] == CLUSTER]
            small = ~self.splittable(sr)
            st.small_cluster_self += int(small.sum())
            sr = sr[~small]
            cr, ce = self._children_pairs_both(sr)
            keep = ~selfp
            r, e, hint = r[keep], e[keep], hint[keep]
        else:
            cr = ce = np.zeros(0, np.int64)
        ch = np.full(len(cr), VIS_PARTIAL, dtype=np.int8)
        rho = nd.rho_max[r]
        live = rho > 0
        r, e, hint, rho = r[live], e[live], hint[live], rho[live]
        st.evaluated += len(r)
        f, f_dev, f_hi, shape, curved = geometric_terms(self.h, r, e, self.dirl, self.emission())
        cells_mixed = self._sky_cells_through_portals(r, e, f, f_dev, f_hi)
        tint = self._portal_directions(r, e, f, f_dev, f_hi)
        culled = f_hi <= 0
        st.culled += int(culled.sum())
        b, rng = self._source(e, r)
        dark = (b <= 0) & ~culled
        energy = rho * (b * f_hi + f_hi * rng)
        low = (energy < thr.eps) & ~culled & ~dark
        need_v = ~culled & ~dark
        v = np.ones(len(r))
        ew = np.full((len(r), 4), 0.25, dtype=np.float32)
        no_bins = np.full((len(r), 4), -1, dtype=np.int8)   # filled for accepted links below
        no_w = np.zeros((len(r), 4), dtype=np.float32)
        vis = np.full(len(r), VIS_DEFERRED, dtype=np.int8)
        # Full visibility is only ever *proven* (shaft culling finds no blocker candidate); it
        # then holds for all children, which skip both tests. Sampled rays that all get through
        # still leave the link partial: a coarse link must not hide a shadow its rays missed.
        no_conv = (hint & NO_CONV) != 0
        hint = hint & ~NO_CONV
        full_known = need_v & (hint == VIS_FULL)
        # Shafts between clusters (large, mixed regions) are practically never empty in real
        # scenes: only element pairs (and directional light on elements) are tested.
        test = need_v & ~full_known & (nd.kind[r] != CLUSTER)
        test[e >= 0] &= nd.kind[e[e >= 0]] != CLUSTER
        if np.any(test):
            cand_b = np.zeros(len(r), dtype=bool)
            cand_b[test] = blocker_candidates_for(self.h, r[test], e[test], self.dirl)
            proven = test & ~cand_b
            full_known |= proven
            st.proven_visible += int(proven.sum())
        vis[full_known] = VIS_FULL
        cast = need_v & ~full_known
        unknown = np.zeros(len(r), dtype=bool)
        if np.any(cast):
            v[cast], vis[cast], ew[cast], unknown[cast] = self._sampled(r[cast], e[cast], thr.n_rays)
        # No sample of the receiver faces the light (a cluster whose sampled members face away):
        # its visibility is unknown and taken as clear. Under a distant light (a sky cell below
        # the horizon, a low sun) the few members that do face it would receive the whole
        # cluster's share (a table leg beside a floor got 18x its light): there the receiver is
        # opened where it can be. (For surface emitters it is not: the production interiors'
        # links grew 1.4-2.3x for no change in their error.)
        unknown &= e < 0
        st.unknown_visibility += int(unknown.sum())
        cand = Links(r, e, f.astype(np.float32), f_dev.astype(np.float32), f_hi.astype(np.float32),
                     v.astype(np.float32), vis, ew, shape, no_bins, no_w, tint=tint)
        # The error bound does not depend on V, so which links are accepted here does not depend
        # on the sampled rays. A link about to be accepted with sampled visibility gets its V from
        # 16 fresh rays, independent of the 4 that were cast: re-casting only where the 4 were
        # all blocked would select the bright outcomes (biased bright in every penumbra);
        # dropping on 4 blocked rays would leave the visibility of a small opening to chance.
        err = self.error(cand, rho)
        unsplittable = ~self.splittable(r) & ~self.splittable(e)
        distant_cluster = (e < 0) & (nd.kind[r] == CLUSTER)
        # Directional light at clusters already has 64 rays from its members (the same ones again).
        recheck = cast & ((err <= thr.eps_max) | unsplittable) & ~low & ~distant_cluster
        if np.any(recheck) and thr.n_rays < 16:
            v[recheck], vis[recheck], ew[recheck], _ = self._sampled(r[recheck], e[recheck], 16)
            cand = Links(r, e, f.astype(np.float32), f_dev.astype(np.float32), f_hi.astype(np.float32),
                         v.astype(np.float32), vis, ew, shape, no_bins, no_w, tint=tint)
            st.rays_links += int(recheck.sum())
        conv = np.zeros(len(r), dtype=bool)
        stop = np.zeros(len(r), dtype=bool)
        if self.decider is not None:
            conv, stop, tried = self._convolution(r, e, f_hi, b, rho, need_v & ~full_known & ~no_conv,
                                                  low, err)
            no_conv |= tried
            if np.any(stop) and thr.n_rays < 16:
                vv, vs, ww, _ = self._sampled(r[stop], e[stop], 16)
                v[stop], vis[stop], ew[stop] = vv, vs, ww
                cand.v[stop], cand.vis[stop], cand.ew[stop] = vv, vs, ww
                st.rays_links += int(stop.sum())
            st.smooth_shadow_stops += int(stop.sum())
        occluded = vis == VIS_NONE
        # Unknown visibility opens the receiver only where the link could matter: below eps it is
        # accepted as it would be at area_min (V = 1 either way; a sky cell grazing a wall split
        # every wall element to area_min for nothing).
        good = need_v & ((err <= thr.eps_max) | low | stop) & ~conv & ~(unknown & self.splittable(r) & ~low)
        # A cluster that sees a directional light in part is opened, whatever the bound says:
        # its push to the members by their normals would light the unseen ones (a room's whole
        # floor from the sky through its window, the outer faces of its walls inside it).
        good &= ~(distant_cluster & self.splittable(r) & ~low & (v > 0) & (v < 1) & (vis != VIS_FULL))
        good &= ~(cells_mixed & self.splittable(r))
        # A link from a distant light or a sky portal whose fresh rays were all blocked is kept
        # (V = 0): the final gather re-estimates every link it is given at each texel, so
        # dropping these would keep only the links whose rays happened to get through and then
        # take that luck away - the classroom's skylight through its windows 5.7 % dark. Other
        # emitters' are dropped (0.14 % of error on the bathroom for 2.4x the links, +1.1 GiB).
        sky = self._from_sky(e)
        drop = good & occluded & ~sky
        st.dropped_occluded += int(drop.sum())
        st.kept_occluded_sky += int((good & occluded & sky).sum())
        accept = dark | (good & ~drop)
        split = need_v & ~good & ~conv
        st.deferred += int(dark.sum())
        # Choose the side to split.
        sr_ok = self.splittable(r)
        se_ok = self.splittable(e)
        area_r = np.where(sr_ok, nd.area[r], -1.0)
        area_e = np.where(se_ok & (e >= 0), nd.area[np.maximum(e, 0)], -1.0)
        both_elem = (nd.kind[r] != CLUSTER) & (e >= 0)
        both_elem[both_elem] &= nd.kind[e[both_elem]] != CLUSTER
        # Which side to split. A receiver larger than its emitter is split first: its links
        # would otherwise average the transfer over too large an area. For fully visible element
        # pairs the exact form factor already integrates the emitter, so the emitter is split
        # only for its own radiosity variation.
        full_pair = both_elem & (vis == VIS_FULL)
        geo = rho * b * f_dev
        emitter_term = rho * f_hi * rng
        larger_r = (area_r >= area_e) & (area_r > 0)
        if self.decider is not None:
            # A planar cluster that may still receive a convolution link (a tiled floor) is kept
            # whole while a cluster emitter is opened down to the surfaces that can be sources.
            e_cl = np.zeros(len(r), dtype=bool)
            e_cl[e >= 0] = nd.kind[e[e >= 0]] == CLUSTER
            # Only for light bright enough to pass the faint-shadow test: indirect sources keep the
            # usual order (a receiver held whole gets their light through cluster links).
            dp = self.decider.p
            hold = (e_cl & ~no_conv & (nd.kind[r] == CLUSTER) & self.decider.eligible_receiver(r)
                    & (nd.area[r] >= dp.a_min_m2) & (rho * b * f_hi >= dp.texel_step * dp.display_white))
            larger_r &= ~hold
        do_r = split & np.where(full_pair, sr_ok & ((geo >= emitter_term) | larger_r), larger_r)
        do_e = split & ~do_r & (area_e > 0) & np.where(full_pair, emitter_term > 0.5 * thr.eps_max, True)
        forced = split & ~do_r & ~do_e
        st.forced += int(forced.sum())
        keep = accept | (forced & ~(occluded & ~sky))      # the same for links at area_min
        fine = keep & curved & (vis != VIS_DEFERRED)
        if np.any(fine):
            cand.f[fine] = fine_means(self.h, r[fine], e[fine])
        accepted = cand.take(keep)
        n = nd.n
        e_vec = self.dirl.direction if len(self.dirl) else np.zeros((1, 3))
        accepted.bins, accepted.bin_w = link_bins(accepted.recv, accepted.emit, nd.kind[:n],
                                                  nd.centre[:n], e_vec, self.h.projected, DIRS)
        # Children pairs; the visibility state carries down (full stays full).
        kids_r, kids_e, kids_h = [cr], [ce], [ch]
        if np.any(do_r):
            a, b2, hh = self._split(r[do_r], e[do_r], vis[do_r], no_conv[do_r], receiver=True)
            kids_r.append(a), kids_e.append(b2), kids_h.append(hh)
            st.split_receiver += int(do_r.sum())
        if np.any(do_e):
            a, b2, hh = self._split(r[do_e], e[do_e], vis[do_e], no_conv[do_e], receiver=False)
            kids_r.append(a), kids_e.append(b2), kids_h.append(hh)
            st.split_emitter += int(do_e.sum())
        return accepted, (np.concatenate(kids_r), np.concatenate(kids_e), np.concatenate(kids_h))

    def _sky_cells_through_portals(self, r, e, f, f_dev, f_hi) -> np.ndarray:
        """Sky cells and portals (:mod:`texvis_bake.prepare.portals`): no transfer from cells to
        receivers that see the sky only through portals (the portals bring that light in).
        Returns (L,) bool: links from cells to clusters holding such patches and patches that
        see the sky directly, to be opened whatever their bound, so that the first are culled
        instead of sharing the cluster's light (and the final gather's rays at every texel
        below it)."""
        mixed = np.zeros(len(r), dtype=bool)
        ps = self.rays.portals
        cell = portal_blocked(self.dirl, e) if ps is not None else None
        if cell is None or not cell.any():
            return mixed
        idx = np.nonzero(cell)[0]
        inside, both = ps.interior_nodes(self.h, r[idx])
        f[idx[inside]] = 0.0
        f_dev[idx[inside]] = 0.0
        f_hi[idx[inside]] = 0.0
        mixed[idx] = both & (self.h.nodes.kind[r[idx]] == CLUSTER)
        return mixed

    def _from_sky(self, e: np.ndarray) -> np.ndarray:
        """(L,) bool: emitters that are distant lights or sky portals."""
        out = e < 0
        ps = self.rays.portals
        if ps is not None and len(ps.nodes):
            out |= (e >= 0) & (ps.source_of_nodes(self.h, np.maximum(e, 0)) >= 0)
        return out

    def _portal_directions(self, r, e, f, f_dev, f_hi) -> np.ndarray | None:
        """Links from a sky portal carry its weight of the direction between their ends
        (:mod:`texvis_bake.prepare.portals`): its luminance on the transfer, its colour as the
        link's tint (returned, (L,3), or None when no link is from a portal); how much it varies
        over the link joins the bounds, so a link is refined where the weight changes."""
        ps = self.rays.portals
        if ps is None or len(ps.nodes) == 0:
            return None
        rows, w, w_hi, w_lo, colour = ps.link_weights(self.h, r, e)
        if len(rows) == 0:
            return None
        tint = np.ones((len(r), 3), np.float32)
        tint[rows] = colour
        f0 = f[rows].copy()
        f[rows] = f0 * w
        f_dev[rows] = f_dev[rows] * w_hi + f0 * (w_hi - w_lo)
        # The bound also covers the weight's spread: a link whose ends see the portal across a
        # step of the sky (the horizon) is opened even when its visibility is only sampled.
        f_hi[rows] = f_hi[rows] * (2.0 * w_hi - w_lo)
        return tint

    def _sampled(self, r, e, n_rays):
        """Sampled visibility of pairs: (V, state, emitter sample weights, unknown). Rays that
        all get through still leave the state partial (only shafts prove visibility); V is
        taken as 1 where no ray applied (``unknown``: no receiver sample faces the emitter)."""
        v, vs, ww = visibility(self.h, self.rays, r, e, self.dirl, n_rays, self.emission())
        cl = (e < 0) & (self.h.nodes.kind[r] == CLUSTER)
        if np.any(cl):
            vc = cluster_distant_visibility(self.h, self.rays, r[cl], -e[cl] - 1, self.dirl)
            v[cl] = vc
            vs[cl] = np.where(vc == 0, VIS_NONE, VIS_PARTIAL)
        unknown = v < 0
        v[unknown] = 1.0
        return v, np.where(vs == VIS_FULL, VIS_PARTIAL, vs).astype(np.int8), ww, unknown

    def _convolution(self, r, e, f_hi, b, rho, not_proven, low, err):
        """(convolution accepted (L,), smooth-shadow stop (L,)) for the pairs of one batch."""
        nd = self.h.nodes
        thr = self.thr
        elem_r = self.decider.eligible_receiver(r)
        elem_e = self.decider.eligible_source(e)
        shape_ok = elem_r & elem_e & not_proven
        tried = shape_ok.copy()
        n_low = int((shape_ok & low).sum())
        self.decider.stats.candidates += n_low
        self.decider.refuse(R_ENERGY, n_low)
        cand = np.nonzero(shape_ok & ~low)[0]
        conv = np.zeros(len(r), dtype=bool)
        stop = np.zeros(len(r), dtype=bool)
        if len(cand) == 0:
            return conv, stop, tried
        would_split = err[cand] > thr.eps_max
        acc, plans, g, diam, retry = self.decider.decide(r[cand], e[cand], f_hi[cand], b[cand],
                                                         rho[cand], would_split)
        self.plans.extend(plans)
        tried[cand[retry]] = False
        conv[cand] = acc
        white = self.decider.p.display_white
        stop[cand] = (~acc & would_split & (g > 0) & np.isfinite(g) & (diam > 0)
                      & (nd.kind[r[cand]] != CLUSTER)
                      & (0.25 * diam * g <= thr.eps_max / white))
        return conv, stop, tried

    def _ensure_children(self, nodes: np.ndarray) -> None:
        nd = self.h.nodes
        u = np.unique(nodes)
        need = u[(nd.n_children[u] == 0) & (nd.kind[u] != CLUSTER)]
        if len(need):
            first = self.h.subdivide(need)
            # New children start with their parent's radiosity for the oracle.
            kids = (first[:, None] + np.arange(4)).reshape(-1)
            par = np.repeat(need, 4)
            grow = nd.n - len(self.b_src)
            self.b_src = np.concatenate([self.b_src, np.zeros(grow)])
            self.b_rng = np.concatenate([self.b_rng, np.zeros(grow)])
            self.b_src[kids] = self.b_src[par]
            new = np.arange(len(self.emit_samples), nd.n)
            self.emit_samples = np.concatenate([self.emit_samples, nd.samples[new]])
            self.emit_sample_n = np.concatenate([self.emit_sample_n, nd.sample_n[new]])
            self.emit_sample_a = np.concatenate([self.emit_sample_a, nd.sample_w[new] * nd.area[new, None]])

    def _split(self, r, e, vis, no_conv, receiver: bool):
        nd = self.h.nodes
        side = r if receiver else e
        self._ensure_children(side)
        nc = nd.n_children[side].astype(np.int64)
        fc = nd.first_child[side]
        rep = np.repeat(np.arange(len(side)), nc)
        offs = np.arange(nc.sum()) - np.repeat(np.cumsum(nc) - nc, nc)
        kids = fc[rep] + offs
        # A proof of full visibility carries down; sampled visibility is re-tested.
        hint = np.where(vis[rep] == VIS_FULL, VIS_FULL, VIS_PARTIAL).astype(np.int8)
        hint[no_conv[rep]] |= NO_CONV
        if receiver:
            return kids, e[rep], hint
        return r[rep], kids, hint

    def _children_pairs_both(self, clusters: np.ndarray):
        """All (child_i, child_j) pairs of each cluster's self link, i == j included."""
        nd = self.h.nodes
        nc = nd.n_children[clusters].astype(np.int64)
        if len(clusters) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        pairs = nc * nc
        owner = np.repeat(np.arange(len(clusters)), pairs)
        k = np.arange(pairs.sum()) - np.repeat(np.cumsum(pairs) - pairs, pairs)
        fc = nd.first_child[clusters][owner]
        return fc + k // nc[owner], fc + k % nc[owner]

"""Deciding, link by link, whether a transfer becomes a convolution link (seed §6.1-6.4,
DESIGN.md §4.2), and with which texture resolution and sub-blockers.

For a (receiver R, source S) pair - R an element or a planar cluster (all its patches in one
plane: a tiled floor), S an element or a distant light - whose energy is above ``eps`` and whose
visibility is not proven full, in this order:

1. R's area must be at least ``A_min`` ("receiver small");
2. ``SelectBlockers`` must find blockers ("no blockers");
3. the shadow must be sharp enough to matter: with B_max = rho_R B_S F_max / display white and
   P_min the penumbra lower bound, g = B_max / P_min and T g >= 1, T = R's diameter
   ("shadow smooth"; also when B_max itself is below one texel step, below);
4. resolution n = smallest power of two >= T g / step, at least 16, at most 512 and at most
   2 T / sqrt(area_min) texels across R - no finer than the sample spacing of the smallest
   standard element (a blocker touching R gives P_min = 0: the clamp keeps it finite).
   The seed uses step = 1 (display white per texel); that leaves 17 % of white error at the edge
   of an umbra (measured on samples/occluder_floor.usda), so the solver passes
   step = 4 eps_max / display white: the rule that also stops standard refinement (below), so
   texels and elements obey the same error bound;
5. blocker planes: the blocker surfaces, clipped to the shaft (the convex hull of R and S), are
   drawn on planes through their depth range spaced evenly in penumbra width, as many as needed
   (at most ``max_sub_blockers``) for each texel's silhouette edge to be within ``E_max`` (m) of
   penumbra width of a plane, the receiver's own depth range included ("penumbra error over
   E_max"); each texel then reads the planes at the depth of its nearest silhouette edge
   (:func:`.mask._blend_layers`). The seed instead splits the blocker cluster into sub-blockers
   of one plane each; that cannot draw a chair leg standing on the floor (the seed's "chair
   feet"), whose penumbra grows from nothing at its foot;
6. predicted time C (2 + 2N) n^2 log2(n)^2 <= ``t_max`` ("over t_max");
7. (checked before 5) R's centre sees S within 45 degrees of R's normal ("receiver
   oblique"): a receiver seen at a grazing angle projects onto a sliver of the mask plane, its
   texels stretched along it (measured: shadows under a shelf lost on the wall below a ceiling
   patch; at 60 degrees the Cornell box's back wall, lit from the ceiling, got a seam at the tall
   block's height once elements were finer, and its error rose with the quality knob). Where
   the planes are parallel the frame is exact (:func:`.mask.make_frame`), but the test still
   uses the centre-to-centre direction: such a receiver lies mostly far beside the source,
   where its light is faint, and a mask over all of it wastes texels and display samples (a
   496 m^2 floor under each of 45 ceiling lights: 7,090 leaves per link, 3.1 -> 9.8 s).

Pairs refused for 5 or 6 are tried again on their children (smaller receivers see fewer
blockers and need smaller textures); other refusals hold for the children too. Pairs failing 3
keep their gradient g: the refiner uses it to stop subdividing a receiver whose
elements are already small enough for the smooth shadow (seed §6.3).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...prepare.hierarchy import CLUSTER, Hierarchy
from ...prepare.lights import Directional
from .blockers import BlockerAlpha, clip_blockers, select_blockers, shaft_patches
from .cost import fft_cost_constant, predicted_seconds
from .mask import Source, make_frame, polygon_triangles, source_extent, view_direction

REASONS = ("energy below eps", "receiver small", "no blockers", "shadow smooth",
           "penumbra error over E_max", "over t_max", "receiver oblique")
R_ENERGY, R_SMALL, R_NONE, R_SMOOTH, R_PENUMBRA, R_TIME, R_OBLIQUE = range(7)
# A receiver seen at a grazing angle from the source projects onto a sliver of the mask plane
# (a wall under a ceiling patch next to it): its texels would stretch along the wall.
MIN_FACING_COS = 0.7
N_MIN, N_MAX = 16, 512


@dataclass
class ConvParams:
    e_max_m: float
    a_min_m2: float
    t_max_s: float
    max_sub_blockers: int
    display_white: float
    texel_step: float = 1.0     # largest change of illumination (display white) per texel
    area_min_m2: float = 0.0    # texels no finer than half the side of the smallest element


@dataclass
class Plan:
    """An accepted convolution link before its mask is computed."""

    recv: int
    emit: int
    n: int
    sub_blockers: list          # (m,3,3) world triangles per sub-blocker
    recv_poly: np.ndarray       # (4,3) the receiver's polygon (a planar cluster: its outline)
    recv_nv: int
    penumbra_error_m: float
    predicted_s: float
    layers: list | None = None  # plane depths per sub-blocker (None: one plane at mid depth)
    alpha: list | None = None   # BlockerAlpha or None per sub-blocker (alpha cut-outs)


@dataclass
class CutoutBlockers:
    """The scene triangles of alpha cut-out patches, so their blocker images come from the alpha
    texture: ``is_cut`` (p,) bool; patch p's triangles are rows ``ptr[p]:ptr[p+1]`` of ``verts``
    (k,3,3) m and ``alpha`` (their texture coordinates and masks)."""

    is_cut: np.ndarray
    ptr: np.ndarray
    verts: np.ndarray
    alpha: BlockerAlpha

    @classmethod
    def of(cls, scene, patches, masks) -> "CutoutBlockers | None":
        """From the scene, its patches and the ray scene's masks (None: no cut-outs)."""
        if masks is None:
            return None
        cut_tri = masks.tri_mask >= 0
        owner = np.concatenate([patches.tri_front, patches.tri_back])
        tri = np.concatenate([np.arange(len(cut_tri))] * 2)
        keep = (owner >= 0) & np.concatenate([cut_tri, cut_tri])
        owner, tri = owner[keep], tri[keep]
        order = np.argsort(owner, kind="stable")
        owner, tri = owner[order], tri[order]
        ptr = np.searchsorted(owner, np.arange(len(patches) + 1)).astype(np.int64)
        is_cut = np.zeros(len(patches), dtype=bool)
        is_cut[owner] = True
        alpha = BlockerAlpha(masks.corner_uv[tri].astype(np.float64), masks.tri_mask[tri], masks)
        return cls(is_cut, ptr, scene.triangle_vertices()[tri], alpha)

    def of_patches(self, pids: np.ndarray) -> tuple[np.ndarray, BlockerAlpha]:
        lo, n = self.ptr[pids], self.ptr[pids + 1] - self.ptr[pids]
        rows = np.repeat(lo - np.cumsum(n) + n, n) + np.arange(int(n.sum()))
        return self.verts[rows], self.alpha.take(rows)


@dataclass
class DecideStats:
    candidates: int = 0
    accepted: int = 0
    refused: dict = field(default_factory=lambda: {r: 0 for r in REASONS})


class Decider:
    def __init__(self, h: Hierarchy, dirl: Directional, params: ConvParams,
                 cutouts: CutoutBlockers | None = None):
        self.cutouts = cutouts
        self.h = h
        self.dirl = dirl
        self.p = params
        self.c_fft = fft_cost_constant()
        self.stats = DecideStats()
        self._outline: dict[int, tuple] = {}
        self.portals = None          # prepare.portals.PortalSources: their bins are not sources here

    def eligible_source(self, e: np.ndarray) -> np.ndarray:
        """(L,) bool: distant lights (not the cells of a sky: see prepare.lights.Directional),
        elements, and clusters made only of emitting patches (a SphereLight or an emissive mesh:
        drawn whole in the source image)."""
        nd = self.h.nodes
        out = e < 0
        el = ~out
        if self.dirl.convolution is not None and np.any(out):
            out[out] = self.dirl.convolution[-e[out] - 1]
        out[el] = nd.kind[e[el]] != CLUSTER
        if self.portals is not None and len(self.portals.nodes) and np.any(el):
            # A portal's bin emits by direction: its texture would need the weights too.
            out[el] &= self.portals.source_of_nodes(self.h, e[el]) < 0
        if not hasattr(self, "_light_cluster"):
            pt = self.h.patches
            emits = np.concatenate([[0], np.cumsum(pt.exitance.max(axis=1) > 0)])
            n = nd.n
            lo, hi = nd.patch_lo[:n], nd.patch_hi[:n]
            n_emit = emits[np.maximum(hi, 0)] - emits[np.maximum(lo, 0)]
            self._light_cluster = (nd.kind[:n] == CLUSTER) & (hi > lo) & (n_emit == hi - lo)
        cl = el & ~out
        idx = e[cl]
        ok = np.zeros(len(idx), dtype=bool)
        inside = idx < len(self._light_cluster)
        ok[inside] = self._light_cluster[idx[inside]]
        out[cl] = ok
        return out

    def eligible_receiver(self, r: np.ndarray) -> np.ndarray:
        """(L,) bool: elements, and clusters lying in one plane (a tiled floor)."""
        nd = self.h.nodes
        out = nd.kind[r] != CLUSTER
        pl = self.h.planar
        if pl is not None:
            c = ~out & (r < len(pl))
            out[c] = pl[r[c]]
        return out

    def receivers(self, r: np.ndarray):
        """Receiver polygons (L,4,3), vertex counts (L,), normals (L,3), centres (L,3) and
        diameters (L,) m: an element's own, a planar cluster's in-plane bounding rectangle."""
        nd = self.h.nodes
        poly = nd.verts[r].copy()
        nv = nd.nverts[r].astype(np.int64)
        normal = nd.normal[r].copy()
        centre = nd.centre[r].copy()
        for i in np.nonzero(nd.kind[r] == CLUSTER)[0]:
            poly[i], normal[i], centre[i] = self._cluster_outline(int(r[i]))
            nv[i] = 4
        diam = np.zeros(len(r))
        for a in range(4):
            for b in range(a + 1, 4):
                diam = np.maximum(diam, np.linalg.norm(poly[:, a] - poly[:, b], axis=1))
        return poly, nv, normal, centre, diam

    def _cluster_outline(self, c: int):
        if not self._outline:
            self._outline = _planar_outlines(self.h)
        return self._outline[c]

    def refuse(self, reason: int, count: int) -> None:
        self.stats.refused[REASONS[reason]] += int(count)

    def gradient(self, r: np.ndarray, e: np.ndarray, f_hi: np.ndarray, b_src: np.ndarray,
                 rho: np.ndarray):
        """(g (L,) display white per m, diameter T (L,) m, blocker nodes, their counts)."""
        h = self.h
        nd = h.nodes
        n = nd.n
        dirs = self.dirl.direction if len(self.dirl) else np.zeros((1, 3))
        half = self.dirl.half_angle if len(self.dirl) else np.zeros(1)
        rpoly, rnv, rnormal, rcentre, diam = self.receivers(r)
        nodes, count, pmin = select_blockers(
            np.ascontiguousarray(r, np.int64), np.ascontiguousarray(e, np.int64), rpoly, rnv, rnormal,
            rcentre, nd.kind[:n], nd.lo[:n],
            nd.hi[:n], nd.normal[:n], nd.centre[:n], nd.verts[:n], nd.nverts[:n], nd.area[:n], nd.first_child[:n],
            nd.n_children[:n], nd.patch_lo[:n], nd.patch_hi[:n], h.root, dirs, half,
            2.0 * h.diagonal_m, 1e-7 * h.diagonal_m)
        b_max = rho * b_src * f_hi / self.p.display_white
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(pmin > 0, b_max / pmin, np.inf)
        g = np.where(b_max > 0, g, 0.0)
        return g, diam, nodes, count

    def decide(self, r: np.ndarray, e: np.ndarray, f_hi: np.ndarray, b_src: np.ndarray,
               rho: np.ndarray, want_g: np.ndarray):
        """(accepted (L,), plans for the accepted, g (L,), diameter (L,), retry (L,)); g is
        computed for receivers of at least A_min and where ``want_g`` (else 0); ``retry`` marks
        pairs refused for their cost or penumbra error, whose smaller children deserve another
        try."""
        nd = self.h.nodes
        L = len(r)
        self.stats.candidates += L
        accept = np.zeros(L, dtype=bool)
        g = np.zeros(L)
        diam = np.zeros(L)
        plans: list[Plan] = []
        retry = np.zeros(L, dtype=bool)
        if L == 0:
            return accept, plans, g, diam, retry
        big_all = nd.area[r] >= self.p.a_min_m2
        self.refuse(R_SMALL, int((~big_all).sum()))
        idx = np.nonzero(big_all | want_g)[0]
        if len(idx) == 0:
            return accept, plans, g, diam, retry
        gi, di, nodes, count = self.gradient(r[idx], e[idx], f_hi[idx], b_src[idx], rho[idx])
        g[idx], diam[idx] = gi, di
        big = big_all[idx]
        # No blocker, or too many to list (treated as unknown): refused either way.
        self.refuse(R_NONE, int((big & (count <= 0)).sum()))
        # A shadow whose whole contrast is below one texel step cannot show in a texture,
        # however sharp (P_min = 0 for a blocker touching R would pass any light otherwise).
        b_max = rho[idx] * b_src[idx] * f_hi[idx] / self.p.display_white
        smooth = big & (count > 0) & ((di * gi < 1.0) | (b_max < self.p.texel_step))
        self.refuse(R_SMOOTH, int(smooth.sum()))
        for j in np.nonzero(big & (count > 0) & ~smooth)[0]:
            li = idx[j]
            tg = di[j] * gi[j] / self.p.texel_step
            n = int(2 ** np.ceil(np.log2(max(tg, 1.0)))) if np.isfinite(tg) else N_MAX
            cap_n = int(2 ** np.floor(np.log2(max(2.0 * di[j] / max(np.sqrt(self.p.area_min_m2), 1e-12), 1.0))))
            n = int(np.clip(min(n, cap_n), N_MIN, N_MAX))
            plan, reason = self._plan(int(r[li]), int(e[li]), nodes[j, :count[j]], n)
            if plan is None:
                self.refuse(reason, 1)
                retry[li] = reason in (R_TIME, R_PENUMBRA)
                continue
            accept[li] = True
            plans.append(plan)
        self.stats.accepted += len(plans)
        return accept, plans, g, diam, retry

    # ------------------------------------------------------------------ sub-blockers
    def source_of(self, e: int) -> Source:
        nd = self.h.nodes
        if e < 0:
            j = -e - 1
            return Source(direction=self.dirl.direction[j], half_angle=float(self.dirl.half_angle[j]))
        if nd.kind[e] == CLUSTER:
            # A light made of many patches: all of them (the side facing the receiver is chosen
            # when the mask is made); no single plane, so no kernel weighting.
            pt = self.h.patches
            pids = np.arange(nd.patch_lo[e], nd.patch_hi[e])
            return Source(polys=pt.verts[pids], nverts=pt.nverts[pids].astype(np.int64),
                          values=np.ones(len(pids)), centre=nd.centre[e], normal=None)
        return Source(polys=nd.verts[e][None], nverts=nd.nverts[e:e + 1], values=np.ones(1),
                      centre=nd.centre[e], normal=nd.normal[e])

    def blocker_triangles(self, r: int, e: int, nodes: np.ndarray, rnormal: np.ndarray,
                          rcentre: np.ndarray) -> tuple[np.ndarray, BlockerAlpha | None]:
        """World triangles (m,3,3) of the blockers, clipped to lie in front of both ends, and
        their alpha cut-outs (None: all opaque)."""
        h = self.h
        nd = h.nodes
        n = nd.n
        dirs = self.dirl.direction if len(self.dirl) else np.zeros((1, 3))
        half = self.dirl.half_angle if len(self.dirl) else np.zeros(1)
        pn = shaft_patches(r, e, rnormal, rcentre, np.ascontiguousarray(nodes, np.int64), nd.kind[:n],
                           nd.lo[:n], nd.hi[:n],
                           nd.normal[:n], nd.centre[:n], nd.first_child[:n], nd.n_children[:n],
                           nd.patch_lo[:n], nd.patch_hi[:n], dirs, half, 2.0 * h.diagonal_m,
                           1e-7 * h.diagonal_m)
        if len(pn) == 0:
            return np.zeros((0, 3, 3)), None
        alpha = None
        cut = np.zeros(len(pn), dtype=bool) if self.cutouts is None else self.cutouts.is_cut[nd.patch_lo[pn]]
        tris = polygon_triangles(nd.verts[pn[~cut]], nd.nverts[pn[~cut]])[0]
        if cut.any():
            # Cut-out patches as their scene triangles, which carry the texture coordinates.
            ctris, calpha = self.cutouts.of_patches(nd.patch_lo[pn[cut]])
            alpha = BlockerAlpha(np.concatenate([np.full((len(tris), 3, 2), np.nan), calpha.uv]),
                                 np.concatenate([np.full(len(tris), -1, np.int32), calpha.mask]), calpha.masks)
            tris = np.concatenate([tris, ctris])
        tol = 1e-6 * h.diagonal_m
        planes = [np.append(rnormal, rnormal @ rcentre + tol)]
        if e >= 0 and nd.kind[e] != CLUSTER:
            planes.append(np.append(nd.normal[e], nd.normal[e] @ nd.centre[e] + tol))
        return clip_blockers(tris, np.array(planes), alpha)

    def _plan(self, r: int, e: int, nodes: np.ndarray, n: int):
        poly, nv, rnormal, rcentre, _ = self.receivers(np.array([r]))
        poly, nv = poly[0], int(nv[0])
        tris, alpha = self.blocker_triangles(r, e, nodes, rnormal[0], rcentre[0])
        if len(tris) == 0:
            return None, R_NONE
        src = self.source_of(e)
        frame = make_frame(src, poly, nv)
        if abs(float(view_direction(src, poly, nv) @ rnormal[0])) < MIN_FACING_COS:
            return None, R_OBLIQUE
        if not src.distant and src.normal is None:
            # A cluster source: blockers lie beyond its deepest point along the main direction.
            src_depth = float(frame.local(src.polys.reshape(-1, 3))[:, 2].max())
            d = frame.axes[2]
            tris, alpha = clip_blockers(tris, np.array([np.append(d, d @ frame.origin + src_depth + 1e-6 * frame.h_r)]),
                                        alpha)
        tris, alpha = _in_shaft(frame, src, poly[:nv], tris, alpha)
        if len(tris) == 0:
            return None, R_NONE
        depth = frame.local(tris.reshape(-1, 3))[:, 2].reshape(-1, 3)
        hr = frame.local(poly[:nv])[:, 2]
        if src.distant:
            s = 2.0 * np.tan(src.half_angle)
            floor = 0.0
        else:
            s_lo, s_hi = source_extent(frame, src)
            s = float((s_hi - s_lo).max())
            floor = 1e-3 * frame.h_r

        hr_lo, hr_hi = float(hr.min()), float(hr.max())
        b_lo, b_hi = float(depth.min()), float(depth.max())
        # Planes evenly spaced in penumbra width, over the *effective* depths the texels will
        # read (:func:`.mask._blend_layers`: the silhouette's depth corrected for the receiver
        # point's own depth), so that none is more than half a step (<= E_max) from a plane.
        h_r = frame.h_r
        if src.distant:
            c_lo = b_lo + h_r - hr_hi                  # effective depth range
            c_hi = b_hi + h_r - hr_lo
            c_hi = min(c_hi, h_r)
            span = s * max(c_hi - c_lo, 0.0)
        else:
            b_lo, b_hi = max(b_lo, floor), max(b_hi, floor)
            # in u = 1/h, where the width on the mask plane, s (h_r u - 1), is linear
            u_hi = 1.0 / b_lo + 1.0 / h_r - 1.0 / max(hr_hi, floor)
            u_lo = max(1.0 / b_hi + 1.0 / h_r - 1.0 / max(hr_lo, floor), 1.0 / h_r)
            span = s * h_r * max(u_hi - u_lo, 0.0)
        if span <= 2.0 * self.p.e_max_m:
            mid = 0.5 * (b_lo + b_hi)
            planes = np.array([mid])
            err = 0.5 * span
        else:
            k = int(np.ceil(span / (2.0 * self.p.e_max_m))) + 1
            if k > self.p.max_sub_blockers:
                return None, R_PENUMBRA
            if src.distant:
                planes = np.linspace(c_lo, c_hi, k)
            else:
                planes = 1.0 / np.linspace(u_hi, u_lo, k)
            err = 0.5 * span / (k - 1)
        pred = float(predicted_seconds(self.c_fft, n, len(planes)))
        if pred > self.p.t_max_s:
            return None, R_TIME
        subs = [tris]
        return Plan(r, e, n, subs, poly, nv, float(err), pred, [planes], [alpha]), None

def _in_shaft(frame, src: Source, recv: np.ndarray, tris: np.ndarray, alpha=None):
    """The blocker triangles clipped to the shaft: the convex hull of the receiver and the
    source polygons (a distant light: the receiver swept toward it, widened by its cone), so
    that surfaces beside the shaft (walls meeting the receiver's edge) do not count as blockers.
    Slivers of zero area are dropped."""
    planes = []
    if src.distant:
        d = np.asarray(src.direction, float)
        d = d / np.linalg.norm(d)
        widen = np.tan(src.half_angle) * 2.0 * float(np.ptp(frame.local(tris.reshape(-1, 3))[:, 2]) + 1e-9)
        c = recv.mean(axis=0)
        for i in range(len(recv)):
            a, b = recv[i], recv[(i + 1) % len(recv)]
            nrm = np.cross(b - a, d)
            ln = np.linalg.norm(nrm)
            if ln <= 0:
                continue
            nrm /= ln
            if (c - a) @ nrm < 0:
                nrm = -nrm
            planes.append(np.append(nrm, nrm @ a - widen + 1e-6 * float(np.ptp(recv, axis=0).max())))
    elif len(src.polys) > 1:
        from scipy.spatial import ConvexHull, QhullError

        allp = np.concatenate([recv, np.asarray(src.polys, dtype=np.float64).reshape(-1, 3)])
        size = float(np.ptp(allp, axis=0).max())
        try:
            for eq in ConvexHull(allp).equations:       # n.x + c <= 0 inside
                planes.append(np.append(-eq[:3], eq[3] + 1e-6 * size))
        except (QhullError, ValueError):
            pass
    else:
        pts_s = src.polys[0, : src.nverts[0]]
        allp = np.concatenate([recv, pts_s])
        size = float(np.ptp(allp, axis=0).max())
        # Candidate planes through an edge of one polygon and a vertex of the other; the hull's
        # faces are those with both polygons on one side. Strictly inside (by 1e-6 of the size):
        # surfaces lying on the hull's boundary (a box's walls around two of its faces) block
        # nothing.
        ea, eb, q = [], [], []
        for poly, other in ((recv, pts_s), (pts_s, recv)):
            k = len(poly)
            a0 = np.repeat(poly, len(other), axis=0)
            b0 = np.repeat(np.roll(poly, -1, axis=0), len(other), axis=0)
            ea.append(a0), eb.append(b0), q.append(np.tile(other, (k, 1)))
        a0, b0, q = np.concatenate(ea), np.concatenate(eb), np.concatenate(q)
        nrm = np.cross(b0 - a0, q - a0)
        ln = np.linalg.norm(nrm, axis=1)
        ok = ln > 1e-12 * size * size
        nrm = nrm[ok] / ln[ok, None]
        a0 = a0[ok]
        dist = np.einsum("pk,ak->pa", nrm, allp) - (nrm * a0).sum(axis=1)[:, None]
        pos = dist.min(axis=1) >= -1e-9 * size
        neg = ~pos & (dist.max(axis=1) <= 1e-9 * size)
        off = (nrm * a0).sum(axis=1)
        for m, sign in ((pos, 1.0), (neg, -1.0)):
            for nn, oo in zip(sign * nrm[m], sign * off[m]):
                planes.append(np.append(nn, oo + 1e-6 * size))
    if not planes:
        return tris, alpha
    out, alpha = clip_blockers(tris, np.array(planes), alpha)
    if len(out) == 0:
        return out, alpha
    area = 0.5 * np.linalg.norm(np.cross(out[:, 1] - out[:, 0], out[:, 2] - out[:, 0]), axis=1)
    scale = float(np.ptp(recv, axis=0).max()) ** 2
    big = area > 1e-10 * scale
    return out[big], (None if alpha is None else alpha.take(np.nonzero(big)[0]))



def _planar_outlines(h: Hierarchy) -> dict:
    """{cluster: (rectangle (4,3), normal (3,), centre (3,))} for every planar cluster: its box's
    corners projected onto its plane, bounded in-plane (exact for axis-aligned planes, a
    superset otherwise)."""
    nd = h.nodes
    pt = h.patches
    if h.planar is None or not h.planar.any():
        return {}
    c = np.nonzero(h.planar)[0]
    n = pt.normal[nd.patch_lo[c]]
    a = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    o = pt.verts[nd.patch_lo[c], 0]
    lo, hi = nd.lo[c], nd.hi[c]
    bits = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=bool)
    corners = np.where(bits[None], hi[:, None, :], lo[:, None, :])            # (k,8,3)
    rel = corners - o[:, None, :]
    pu = np.einsum("kij,kj->ki", rel, u)
    pv = np.einsum("kij,kj->ki", rel, v)
    rect_u = np.stack([pu.min(1), pu.max(1), pu.max(1), pu.min(1)], axis=1)
    rect_v = np.stack([pv.min(1), pv.min(1), pv.max(1), pv.max(1)], axis=1)
    poly = o[:, None, :] + rect_u[..., None] * u[:, None, :] + rect_v[..., None] * v[:, None, :]
    centre = poly.mean(axis=1)
    return {int(ci): (poly[i], n[i], centre[i]) for i, ci in enumerate(c)}

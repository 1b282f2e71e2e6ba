"""Final gather of the direct light at lightmap texels (the display pass of hierarchical
radiosity: Lischinski et al. 1993, Smits et al. 1994).

The solution holds a leaf's irradiance at four sample points and shades between them; under a
shadow edge, a penumbra or a lamp close to a wall that field is far smoother than the light. Here
each texel's direct irradiance is recomputed at its own surface point from the links the solver
refined: every link of the texel's leaf and of each of its ancestors (a cluster's links too),
with

- the exact point-to-polygon form factor to each emitter element (for a cluster emitter, to each
  of its emitting patches; clusters with more than ``MAX_CLUSTER_POLYGONS`` of them keep the
  solver's value), times the emitter's exitance; a directional light gives E cos(theta);
- visibility: 1 where the link was proven visible; otherwise the texel's own shadow rays to
  stratified, seeded points on the emitter (directional light: directions in its cone), each
  weighted by its point-to-point kernel cos cos / r^2 so the fraction seen is the fraction of
  the form factor seen.

Convolution links are gathered like any partly visible link of their receiver: the texel's
shadow rays replace the link's shadow texture there (the textures still shape the solution, the
indirect light's source and vertex colours). The texel keeps everything else of the solution's
field (the indirect light): only the gathered links' light is replaced,

    H(x) = H_solution(x) - H_links,smooth(x) - H_conv,texture(x) + H_gathered(x).

Used with ray transport of the indirect light (``SolverConfig.indirect = "rays"``), where the
links carry the emitters' light only. Rays go to Embree in chunks of points; no Python per texel.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np
from numba import njit, prange

from ..prepare.hierarchy import CLUSTER
from ..prepare.raytrace import tangent_frame
from ..solve.formfactor import point_polygon_buf
from ..solve.kernels import cone_cosine
from ..solve.links import VIS_DEFERRED, VIS_FULL, VIS_PARTIAL, portal_blocked

# A cluster emitter with more emitting patches than this keeps the solver's smooth value.
MAX_CLUSTER_POLYGONS = 16
# Points per chunk (each chunk's rays are cast together: ~50 B per ray). A chunk's groups hold
# about 190 B each while it is gathered (a living room's texels see ~126 each: 32k points take
# ~0.8 GB: its peak 2.4 GiB, 3.5 GiB with 65k points); pooling neighbourhoods stay within a chunk.
CHUNK_POINTS = 32_768
# Parts of distinct emitting patches one point merges (more: gathered part by part).
MERGED_PATCHES = 64


@dataclass
class GatherStats:
    points: int = 0
    links_gathered: int = 0
    links_kept_smooth: int = 0
    convolution_links_gathered: int = 0
    point_links: int = 0
    rays: int = 0
    rays_per_point: int = 0
    points_fine: int = 0            # points that cast all their rays (a penumbra crosses their leaf)
    seconds: float = 0.0
    seconds_smooth: float = 0.0     # the gathered links' smooth field at the points
    seconds_links: float = 0.0      # walking the links: form factors, proven-visible light
    seconds_shadow_rays: float = 0.0

    def as_dict(self) -> dict:
        return {"points": self.points, "links_gathered": self.links_gathered,
                "links_kept_smooth": self.links_kept_smooth,
                "convolution_links_gathered": self.convolution_links_gathered,
                "partly_visible_pairs": self.point_links, "shadow_rays": self.rays,
                "rays_per_point": self.rays_per_point, "points_all_rays": self.points_fine,
                "seconds": round(self.seconds, 3),
                "seconds_smooth_field": round(self.seconds_smooth, 3), "seconds_links": round(self.seconds_links, 3),
                "seconds_shadow_rays": round(self.seconds_shadow_rays, 3)}


def gather_rays(quality_factor: float, explicit: int | None = None) -> int:
    """Shadow rays per texel, shared by its partly visible emitters: 32 f (8..1024)."""
    return int(explicit) if explicit else int(min(1024, max(8, round(32 * quality_factor))))


# ---------------------------------------------------------------------------- emitter tables
@dataclass
class EmitterTables:
    """The emitting polygons the links reach. Rows of ``verts`` (P,4,3) m, ``nverts`` (P,),
    ``normal`` (P,3), ``centre`` (P,3), ``exitance`` (P,3) W/m^2: first whole emitting patches,
    then emitter elements that are parts of a patch. Per node (n,): ``elem_row`` (the element's
    own row, -1 for clusters), ``patch_row`` (its patch's row), ``whole`` (the element is its
    patch's root), ``slot`` (clusters: row range ``poff[slot]``..``poff[slot+1]`` of
    ``plist``, their emitting patches); ``conv_source`` (P,) rows of patches some convolution
    link draws (their parts are gathered part by part)."""

    verts: np.ndarray
    nverts: np.ndarray
    normal: np.ndarray
    centre: np.ndarray
    exitance: np.ndarray
    elem_row: np.ndarray
    patch_row: np.ndarray
    whole: np.ndarray
    slot: np.ndarray
    poff: np.ndarray
    plist: np.ndarray
    conv_source: np.ndarray
    portal_weight: np.ndarray       # (P,8): per row of a sky portal's source, its weight (see _portal_weight)
    portal_tables: np.ndarray       # (s,3,T,T): the portal sources' direction tables


def _emitter_tables(sol, links) -> tuple[EmitterTables, np.ndarray]:
    """The tables for ``links`` and which links are gathered (len(links),) bool: not deferred,
    and an emitting element, a directional light or a cluster of at most
    ``MAX_CLUSTER_POLYGONS`` emitting patches."""
    h = sol.hierarchy
    nd = h.nodes
    pt = h.patches
    n = nd.n
    emitters = np.unique(links.emit[links.emit >= 0])
    kind = nd.kind[emitters]
    elem = emitters[(kind != CLUSTER) & np.any(nd.exitance[emitters] > 0, axis=1)]
    clusters = emitters[kind == CLUSTER]
    emitting = np.nonzero(np.any(pt.exitance > 0, axis=1))[0]
    lo = np.searchsorted(emitting, nd.patch_lo[clusters])
    hi = np.searchsorted(emitting, nd.patch_hi[clusters])
    small = (hi - lo > 0) & (hi - lo <= MAX_CLUSTER_POLYGONS)
    clusters, lo, hi = clusters[small], lo[small], hi[small]
    members = [emitting[x:y] for x, y in zip(lo, hi)]
    patches = np.unique(np.concatenate([nd.patch[elem]] + members)) if len(elem) or members else np.zeros(0, np.int64)
    prow = np.full(len(pt), -1, dtype=np.int64)
    prow[patches] = np.arange(len(patches))
    whole = np.zeros(n, dtype=np.int8)
    whole[elem] = h.patch_node[nd.patch[elem]] == elem
    parts = elem[whole[elem] == 0]
    cen = pt.centroid()[patches]
    verts = np.concatenate([pt.verts[patches], nd.verts[parts]])
    nverts = np.concatenate([pt.nverts[patches], nd.nverts[parts]]).astype(np.int64)
    normal = np.concatenate([pt.normal[patches], nd.normal[parts]])
    centre = np.concatenate([cen, nd.centre[parts]])
    exitance = np.concatenate([pt.exitance[patches], nd.exitance[parts]])
    elem_row = np.full(n, -1, dtype=np.int64)
    elem_row[elem] = prow[nd.patch[elem]]
    elem_row[parts] = len(patches) + np.arange(len(parts))
    patch_row = np.full(n, -1, dtype=np.int64)
    patch_row[elem] = prow[nd.patch[elem]]
    slot = np.full(n, -1, dtype=np.int64)
    slot[clusters] = np.arange(len(clusters))
    poff = np.concatenate([[0], np.cumsum([len(m) for m in members])]).astype(np.int64)
    plist = prow[np.concatenate(members)] if members else np.zeros(0, np.int64)
    conv = np.zeros(len(verts), dtype=np.int8)
    tex = sol.textures
    if tex is not None and len(tex):
        for cl in tex.links:
            if cl.emit < 0:
                continue
            if nd.kind[cl.emit] == CLUSTER:
                src = np.arange(nd.patch_lo[cl.emit], nd.patch_hi[cl.emit])
            else:
                src = np.array([nd.patch[cl.emit]])
            r = prow[src]
            conv[r[r >= 0]] = 1
    # Sky portals' sources: their weight depends on the direction to each point, so
    # their parts are gathered part by part (each seen from its own centre), like a
    # convolution source's.
    pwt = np.zeros((len(verts), 8))
    ps = sol.prepared.portals
    ptab = np.zeros((1, 3, 2, 2))
    if ps is not None and len(ps.nodes):
        row_patch = np.concatenate([patches, nd.patch[parts]])
        src = row_patch - int(ps.patches[0])
        rows = np.nonzero((src >= 0) & (src < len(ps.patches)))[0]
        k = src[rows]
        fr = ps.frame[ps.portal[k]]
        pwt[rows, 0] = 1.0
        pwt[rows, 1:4] = fr[:, 0]
        pwt[rows, 4:7] = fr[:, 1]
        pwt[rows, 7] = k
        conv[rows[rows < len(patches)]] = 1
        ptab = np.ascontiguousarray(ps.tables, dtype=np.float64)
    ok = np.zeros(n, dtype=bool)
    ok[elem] = True
    ok[clusters] = True
    gatherable = links.vis != VIS_DEFERRED
    em = links.emit >= 0
    gatherable[em] &= ok[links.emit[em]]
    c = np.ascontiguousarray
    return EmitterTables(c(verts), nverts, c(normal), c(centre), c(exitance), elem_row, patch_row, whole, slot,
                         poff, c(plist, dtype=np.int64), conv, pwt, ptab), gatherable


# ---------------------------------------------------------------------------- kernels
@njit(cache=True)
def _hash01(a, b, c):
    """A uniform float in [0,1) from three integers (splitmix64 of their mix)."""
    z = np.uint64(a) * np.uint64(0x9E3779B97F4A7C15) ^ np.uint64(b) * np.uint64(0xBF58476D1CE4E5B9) \
        ^ np.uint64(c) * np.uint64(0x94D049BB133111EB)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _portal_weight(wt, ptab, dx, dy, dz, out):
    """The weight per colour channel (prepare.portals.PortalSources.weights), into ``out`` (3,),
    of a portal source's row ``wt`` = (1, side a (3), side b (3), its tables' index) for light
    travelling along (dx, dy, dz): its tables ``ptab[index]`` read bilinearly
    (prepare.portals.read_table)."""
    ln = np.sqrt(dx * dx + dy * dy + dz * dz)
    out[:] = 0.0
    if ln <= 0.0:
        return
    a = (dx * wt[1] + dy * wt[2] + dz * wt[3]) / ln
    b = (dx * wt[4] + dy * wt[5] + dz * wt[6]) / ln
    t = ptab.shape[-1]
    u = min(max((a + 1.0) * 0.5 * t - 0.5, 0.0), t - 1.0)
    v = min(max((b + 1.0) * 0.5 * t - 0.5, 0.0), t - 1.0)
    i0 = min(int(u), t - 2)
    j0 = min(int(v), t - 2)
    fu = u - i0
    fv = v - j0
    k = int(wt[7])
    for c in range(3):
        m = ptab[k, c]
        out[c] = ((m[i0, j0] * (1 - fv) + m[i0, j0 + 1] * fv) * (1 - fu)
                  + (m[i0 + 1, j0] * (1 - fv) + m[i0 + 1, j0 + 1] * fv) * fu)


@njit(cache=True)
def _polygon(r, full, v, i, y, n, buf, pverts, pnv, pnormal, pcentre, pexit, pwt, ptab, h_out, g, g_w, g_ref, g_v):
    """Polygon row ``r`` seen from point ``i``: proven visible, its light is added to
    ``h_out[i]``; else it is a group, written at row ``g``. Returns 1 for a group, else 0.
    A row of a sky portal's source (``pwt[r, 0] > 0``) carries its weight of the direction from
    its centre to the point (prepare.portals)."""
    ce = pcentre[r]
    ne = pnormal[r]
    if (y[0] - ce[0]) * ne[0] + (y[1] - ce[1]) * ne[1] + (y[2] - ce[2]) * ne[2] <= 0.0:
        return 0
    f = point_polygon_buf(y, n, pverts[r], pnv[r], buf)
    if f <= 0.0:
        return 0
    w = buf[7]                     # the polygon clip's scratch, free again
    w[:] = 1.0
    if pwt[r, 0] > 0.0:
        _portal_weight(pwt[r], ptab, y[0] - ce[0], y[1] - ce[1], y[2] - ce[2], w)
        if w[0] <= 0.0 and w[1] <= 0.0 and w[2] <= 0.0:
            return 0
    if full:
        for ch in range(3):
            h_out[i, ch] += f * pexit[r, ch] * w[ch]
        return 0
    for ch in range(3):
        g_w[g, ch] = f * pexit[r, ch] * w[ch]
    g_ref[g] = r
    g_v[g] = v
    return 1


@njit(cache=True)
def _walk(i, x, nrm, leaf, parent, loff, lemit, lvis, elem_row, patch_row, whole, slot, poff, plist,
          conv, pverts, pnv, pnormal, pcentre, pexit, ddir, dirr, dhalf, pwt, ptab, lv, h_out, g0, g_w, g_ref, g_v):
    """The links of point ``i``'s leaf and its ancestors. The links to parts of one emitting
    patch partition it (one link covers each pair of points), so their exact form factors sum to
    the patch's: such parts are merged into one polygon per patch (visible for certain only when
    every part was). Proven-visible light is added to ``h_out[i]``; each partly visible polygon
    or directional light is written as a group from row ``g0`` (at most :func:`_bound` rows): its
    unoccluded irradiance ``g_w``, ``g_ref`` (polygon row, or -1-d for directional light d) and
    ``g_v`` the visibility the refiner sampled for its link ``lv`` (the most of a merged
    polygon's parts). Returns the number of groups."""
    ng = 0
    y = x[i]
    n = nrm[i]
    node = leaf[i]
    buf = np.empty((8, 3))
    merged = np.empty(MERGED_PATCHES, np.int64)
    merged_full = np.empty(MERGED_PATCHES, np.bool_)
    merged_v = np.empty(MERGED_PATCHES)
    n_merged = 0
    while node >= 0:
        for li in range(loff[node], loff[node + 1]):
            e = lemit[li]
            full = lvis[li] == 2
            if e < 0:
                d = -e - 1
                c = cone_cosine(-(n[0] * ddir[d, 0] + n[1] * ddir[d, 1] + n[2] * ddir[d, 2]), dhalf[d])
                if c <= 0.0:
                    continue
                if full:
                    for ch in range(3):
                        h_out[i, ch] += c * dirr[d, ch]
                    continue
                for ch in range(3):
                    g_w[g0 + ng, ch] = c * dirr[d, ch]
                g_ref[g0 + ng] = -1 - d
                g_v[g0 + ng] = lv[li]
                ng += 1
                continue
            r = elem_row[e]
            if r < 0:
                sl = slot[e]
                if sl >= 0:          # a cluster covers its patches whole
                    for k in range(poff[sl], poff[sl + 1]):
                        ng += _polygon(plist[k], full, lv[li], i, y, n, buf, pverts, pnv, pnormal, pcentre,
                                       pexit, pwt, ptab, h_out, g0 + ng, g_w, g_ref, g_v)
                continue
            pr = patch_row[e]
            if whole[e] == 0 and conv[pr] == 0:
                j = 0
                while j < n_merged and merged[j] != pr:
                    j += 1
                if j < n_merged:
                    merged_full[j] = merged_full[j] and full
                    merged_v[j] = max(merged_v[j], lv[li])
                    continue
                if n_merged < MERGED_PATCHES:
                    merged[n_merged] = pr
                    merged_full[n_merged] = full
                    merged_v[n_merged] = lv[li]
                    n_merged += 1
                    continue
            ng += _polygon(r, full, lv[li], i, y, n, buf, pverts, pnv, pnormal, pcentre, pexit, pwt, ptab, h_out,
                           g0 + ng, g_w, g_ref, g_v)
        node = parent[node]
    for j in range(n_merged):
        ng += _polygon(merged[j], merged_full[j], merged_v[j], i, y, n, buf, pverts, pnv, pnormal, pcentre, pexit,
                       pwt, ptab, h_out, g0 + ng, g_w, g_ref, g_v)
    return ng


@njit(cache=True, parallel=True)
def _bound(leaf, parent, loff, lemit, elem_row, slot, poff):
    """(k,) the most groups each point's walk can write: one per link to an element or a
    directional light, a cluster's emitting patches per link to it (merging parts only lowers
    it)."""
    k = leaf.shape[0]
    out = np.zeros(k, np.int64)
    for i in prange(k):
        node = leaf[i]
        m = 0
        while node >= 0:
            for li in range(loff[node], loff[node + 1]):
                e = lemit[li]
                if e < 0 or elem_row[e] >= 0:
                    m += 1
                elif slot[e] >= 0:
                    m += poff[slot[e] + 1] - poff[slot[e]]
            node = parent[node]
        out[i] = m
    return out


@njit(cache=True, parallel=True)
def _walk_points(x, nrm, leaf, parent, loff, lemit, lvis, elem_row, patch_row, whole, slot, poff, plist,
                 conv, pverts, pnv, pnormal, pcentre, pexit, ddir, dirr, dhalf, pwt, ptab, lv, gstart, h_out, groups, g_w,
                 g_ref, g_v):
    """_walk for every point: its groups from row ``gstart[i]`` (room for :func:`_bound` of
    them), their number into ``groups``, the proven-visible light added to ``h_out``."""
    for i in prange(x.shape[0]):
        groups[i] = _walk(i, x, nrm, leaf, parent, loff, lemit, lvis, elem_row, patch_row, whole, slot, poff,
                          plist, conv, pverts, pnv, pnormal, pcentre, pexit, ddir, dirr, dhalf, pwt, ptab, lv, h_out,
                          gstart[i], g_w, g_ref, g_v)


@njit(cache=True, parallel=True)
def _compact(start, groups, out_start, g_w, g_ref, g_v, w_out, ref_out, v_out):
    """Copy each point's ``groups[i]`` rows from ``start[i]`` to ``out_start[i]``."""
    for i in prange(groups.shape[0]):
        for j in range(groups[i]):
            a, b = start[i] + j, out_start[i] + j
            w_out[b, 0], w_out[b, 1], w_out[b, 2] = g_w[a, 0], g_w[a, 1], g_w[a, 2]
            ref_out[b] = g_ref[a]
            v_out[b] = g_v[a]


@njit(cache=True, parallel=True)
def _add_groups(gstart, factor, g_w, h_out):
    """h_out[i] += sum over point i's groups of factor x g_w."""
    for i in prange(gstart.shape[0] - 1):
        for g in range(gstart[i], gstart[i + 1]):
            for ch in range(3):
                h_out[i, ch] += factor[g] * g_w[g, ch]


def _point_groups(x, nrm, leaf, tables, h_out):
    """Every point's partly visible groups in one walk over its links (room reserved by their
    bound, then compacted): (groups per point (k,), unoccluded irradiance (G,3), polygon row or
    -1-d (G,), the refiner's visibility of the link (G,)); the proven-visible light is added to
    ``h_out``."""
    t = tables
    bound = _bound(leaf, t[0], t[1], t[2], t[4], t[7], t[8])
    start = np.concatenate([[0], np.cumsum(bound)])
    g_w = np.zeros((int(start[-1]), 3))
    g_ref = np.zeros(int(start[-1]), np.int64)
    g_v = np.zeros(int(start[-1]))
    groups = np.zeros(len(leaf), np.int64)
    _walk_points(x, nrm, leaf, *tables, np.ascontiguousarray(start[:-1]), h_out, groups, g_w, g_ref, g_v)
    out_start = np.concatenate([[0], np.cumsum(groups)])
    ng = int(out_start[-1])
    w_out, ref_out, v_out = np.zeros((ng, 3)), np.zeros(ng, np.int64), np.zeros(ng)
    _compact(np.ascontiguousarray(start[:-1]), groups, out_start, g_w, g_ref, g_v, w_out, ref_out, v_out)
    return groups, w_out, ref_out, v_out


@njit(cache=True, parallel=True)
def _rays(x, nrm, g_point, gstart, g_ref, g_m, r0, pverts, pnv, pnormal, ddir, dhalf, seed, pid, far, eps,
          origins, targets, kern):
    """``g_m[g]`` rays for group ``g`` from its point (offset by ``eps`` along the normal) to
    stratified points of its polygon (a rotated golden-ratio lattice, seeded by the point's id
    ``pid`` and the group's index among the point's, from ``gstart``), or in its directional light's
    cone; ``kern``: each ray's point-to-point kernel weight."""
    for g in prange(g_point.shape[0]):
        m = g_m[g]
        if m == 0:
            continue
        i = g_point[g]
        y = x[i]
        n = nrm[i]
        o0 = y[0] + n[0] * eps
        o1 = y[1] + n[1] * eps
        o2 = y[2] + n[2] * eps
        g_local = g - gstart[i]
        ja = _hash01(seed, pid[i], 2 * g_local + 1)
        jb = _hash01(seed, pid[i], 2 * g_local + 2)
        ref = g_ref[g]
        for s in range(m):
            r = r0[g] + s
            a = (s + ja) / m
            b = (s * 0.6180339887498949 + jb) % 1.0
            origins[r, 0], origins[r, 1], origins[r, 2] = o0, o1, o2
            if ref < 0:
                d = -1 - ref
                wx, wy, wz = -ddir[d, 0], -ddir[d, 1], -ddir[d, 2]
                ux, uy, uz, vx, vy, vz = tangent_frame(wx, wy, wz)
                ct = 1.0 - a * (1.0 - math.cos(dhalf[d]))
                st = math.sqrt(max(0.0, 1.0 - ct * ct))
                cp, sp = math.cos(2.0 * math.pi * b), math.sin(2.0 * math.pi * b)
                dx = wx * ct + (ux * cp + vx * sp) * st
                dy = wy * ct + (uy * cp + vy * sp) * st
                dz = wz * ct + (uz * cp + vz * sp) * st
                targets[r, 0], targets[r, 1], targets[r, 2] = o0 + dx * far, o1 + dy * far, o2 + dz * far
                # Cosine-weighted: rays under the horizon carry nothing (the group's unoccluded
                # irradiance is the cone's clipped integral, cone_cosine).
                kern[r] = max(0.0, dx * n[0] + dy * n[1] + dz * n[2])
                continue
            v = pverts[ref]
            ne = pnormal[ref]
            if pnv[ref] == 4:
                c0, c1, c2, c3 = (1 - a) * (1 - b), a * (1 - b), a * b, (1 - a) * b
                tx = c0 * v[0, 0] + c1 * v[1, 0] + c2 * v[2, 0] + c3 * v[3, 0]
                ty = c0 * v[0, 1] + c1 * v[1, 1] + c2 * v[2, 1] + c3 * v[3, 1]
                tz = c0 * v[0, 2] + c1 * v[1, 2] + c2 * v[2, 2] + c3 * v[3, 2]
            else:
                sa = math.sqrt(a)
                c0, c1, c2 = 1.0 - sa, sa * (1.0 - b), sa * b
                tx = c0 * v[0, 0] + c1 * v[1, 0] + c2 * v[2, 0]
                ty = c0 * v[0, 1] + c1 * v[1, 1] + c2 * v[2, 1]
                tz = c0 * v[0, 2] + c1 * v[1, 2] + c2 * v[2, 2]
            dx, dy, dz = tx - y[0], ty - y[1], tz - y[2]
            r2 = dx * dx + dy * dy + dz * dz
            w = 0.0
            cx = dx * n[0] + dy * n[1] + dz * n[2]
            cy = -(dx * ne[0] + dy * ne[1] + dz * ne[2])
            if r2 > 0.0 and cx > 0.0 and cy > 0.0:
                w = cx * cy / (r2 * r2)
            targets[r, 0], targets[r, 1], targets[r, 2] = tx, ty, tz
            kern[r] = w


@njit(cache=True, parallel=True)
def _allocate(gstart, wl, k, seed, pid):
    """Rays per group: each point's ``k[i]`` rays placed systematically along the cumulative
    weight ``wl`` of its groups (one seeded offset per point), so a group gets about ``k[i]``
    times its share and the point exactly ``k[i]``."""
    n = gstart.shape[0] - 1
    m = np.zeros(wl.shape[0], np.int64)
    for i in prange(n):
        a, b = gstart[i], gstart[i + 1]
        if b <= a or k[i] <= 0:
            continue
        total = 0.0
        for g in range(a, b):
            total += wl[g]
        if total <= 0.0:
            continue
        step = total / k[i]
        pos = _hash01(seed, pid[i], 7919) * step
        cum = 0.0
        for g in range(a, b):
            cum += wl[g]
            while pos < cum and pos < total:
                m[g] += 1
                pos += step
    return m


@njit(cache=True, parallel=True)
def _visible_sums(gstart, g_m, r0, blocked, kern, sums, n_blocked, n_cast):
    """Per group into ``sums`` (G,2): the kernel weight of its rays that reach the emitter and
    of all its rays; per point: its light-carrying rays (kernel > 0) that were blocked, and
    all of them."""
    for i in prange(gstart.shape[0] - 1):
        nb = 0.0
        nc = 0.0
        for g in range(gstart[i], gstart[i + 1]):
            for r in range(r0[g], r0[g] + g_m[g]):
                w = kern[r]
                sums[g, 1] += w
                if w > 0.0:
                    nc += 1.0
                    if blocked[r]:
                        nb += 1.0
                if not blocked[r]:
                    sums[g, 0] += w
        n_blocked[i] = nb
        n_cast[i] = nc


# ---------------------------------------------------------------------------- driver
@dataclass
class FinalGather:
    """What one solution needs to gather at points (built once per bake)."""

    sol: object
    smooth_links: object          # Solution with only the gathered links' direct light
    tables: tuple
    half_angle: np.ndarray        # (d,) rad: the directional lights' cones
    rays_per_point: int
    seed: int
    stats: GatherStats
    # (len(textures),) bool: the convolution links gathered (their texture light is replaced);
    # None: the solution has none.
    conv_gathered: np.ndarray | None = None
    # (n,) each node's parent within its patch (-1 at a patch or cluster): neighbourhoods of
    # points stay on one surface.
    within_patch: np.ndarray | None = None

    @property
    def conv_textures(self):
        """The solution's textures read through the gathered links only (None: none gathered)."""
        tex = self.sol.textures
        if self.conv_gathered is None or not self.conv_gathered.any():
            return None
        return tex.subset(self.conv_gathered)


def prepare_gather(sol, rays_per_point: int, seed: int = 1) -> FinalGather | None:
    """The gather's tables for ``sol``; None when it does not apply (links carry indirect
    light, or there are no links)."""
    from ..solve.solver import direct_light

    indirect = getattr(sol.stats, "indirect", None) or {}
    lk = sol.links
    if indirect.get("method") != "rays" or len(lk) == 0:
        return None
    h = sol.hierarchy
    nd = h.nodes
    n = nd.n
    # Convolution links are gathered too: their shadow textures are replaced by the texel's own
    # shadow rays, like any partly visible link (their emitters permitting).
    tex = sol.textures if sol.textures is not None and len(sol.textures) else None
    c_recv = np.array([cl.recv for cl in tex.links], dtype=np.int64) if tex else np.zeros(0, np.int64)
    c_emit = np.array([cl.emit for cl in tex.links], dtype=np.int64) if tex else np.zeros(0, np.int64)
    pairs = SimpleNamespace(emit=np.concatenate([lk.emit, c_emit]),
                            vis=np.concatenate([lk.vis, np.full(len(c_emit), VIS_PARTIAL, lk.vis.dtype)]))
    et, gatherable = _emitter_tables(sol, pairs)
    conv_ok = gatherable[len(lk):]
    gatherable = gatherable[:len(lk)]
    stats = GatherStats(links_gathered=int(gatherable.sum()),
                        links_kept_smooth=int((~gatherable & (lk.vis != VIS_DEFERRED)).sum()),
                        convolution_links_gathered=int(conv_ok.sum()))
    g = lk.take(gatherable)
    recv = np.concatenate([g.recv, c_recv[conv_ok]])
    emit = np.concatenate([g.emit, c_emit[conv_ok]])
    vis = np.concatenate([g.vis, np.full(int(conv_ok.sum()), VIS_PARTIAL, g.vis.dtype)])
    order = np.argsort(recv, kind="stable")
    loff = np.zeros(n + 1, dtype=np.int64)
    np.add.at(loff, recv + 1, 1)
    loff = np.cumsum(loff)
    lemit = np.ascontiguousarray(emit[order], dtype=np.int64)
    lvis = np.ascontiguousarray(np.where(vis[order] == VIS_FULL, 2, 1), dtype=np.int64)
    lv = np.ascontiguousarray(np.concatenate([g.v, np.ones(int(conv_ok.sum()))])[order], dtype=np.float64)
    dl = sol.prepared.directional
    nd_dir = len(dl)
    ddir = np.ascontiguousarray(np.asarray(dl.direction, dtype=np.float64).reshape(-1, 3)) if nd_dir else np.zeros((1, 3))
    dirr = np.ascontiguousarray(np.asarray(dl.irradiance, dtype=np.float64).reshape(-1, 3)) if nd_dir else np.zeros((1, 3))
    dhalf = np.ascontiguousarray(np.asarray(dl.half_angle, dtype=np.float64).reshape(-1)) if nd_dir else np.zeros(1)
    tables = (np.ascontiguousarray(nd.parent[:n], dtype=np.int64), loff, lemit, lvis, et.elem_row, et.patch_row,
              et.whole, et.slot, et.poff, et.plist, et.conv_source, et.verts, et.nverts, et.normal, et.centre,
              et.exitance, ddir, dirr, dhalf, et.portal_weight, et.portal_tables, lv)
    # The gathered links' smooth field, shaded with the solution's own corner sharing (so that
    # subtracting it removes exactly their share of the solution's field).
    sol.corner_index()
    smooth = direct_light(replace(sol, links=g, textures=None))
    stats.rays_per_point = int(rays_per_point)
    parent = tables[0]
    within_patch = np.where((parent >= 0) & (nd.kind[np.maximum(parent, 0)] != CLUSTER), parent, -1)
    return FinalGather(sol, smooth, tables, dhalf, int(rays_per_point), seed, stats,
                       conv_ok if tex is not None else None, within_patch)


# Shadow rays per point of the first, coarse pass (a quarter of the budget, at least this many):
# a point whose neighbours' coarse rays all agree keeps its coarse answer.
COARSE_RAYS_MIN = 8
# A point's neighbours: the other points under the lowest ancestor of its leaf (at most
# DECIDE_LEVELS up, within its patch) that holds at least DECIDE_POINTS points of the chunk;
# their rays to each emitter are pooled, and where even that node holds fewer than FEW_POINTS
# the point casts all its rays.
DECIDE_POINTS = 16
DECIDE_LEVELS = 4
FEW_POINTS = 4
# Rays are shared in proportion to a group's unoccluded light times its link's sampled
# visibility plus this much (a link whose sampled rays were all blocked still gets some).
VIS_FLOOR = 0.1


def _cast(fg: FinalGather, rays, x, nn, g_point, g_ref, gstart, share, k, pid, far, eps, stage):
    """``k[i]`` shadow rays for point i shared by its groups in proportion to ``share``
    (:func:`_allocate`): (visible sums per group (G,2) as
    _visible_sums gives them, rays per group (G,), rays blocked per point, rays cast per
    point); the per-point counts are of the rays that carry light (kernel > 0: a ray under the
    receiver's horizon meets the receiver itself and tells nothing)."""
    seed = fg.seed + 0x9E37 * stage
    g_m = _allocate(gstart, share, k, seed, pid)
    r0 = np.concatenate([[0], np.cumsum(g_m)])
    nr = int(r0[-1])
    origins = np.zeros((nr, 3))
    targets = np.zeros((nr, 3))
    kern = np.zeros(nr)
    t = fg.tables
    _rays(x, nn, g_point, gstart, g_ref, g_m, r0[:-1], t[11], t[12], t[13], t[16], fg.half_angle, seed, pid,
          far, eps, origins, targets, kern)
    stop = portal_blocked(fg.sol.prepared.directional, np.repeat(g_ref, g_m)) if nr else None
    blocked = rays.occluded(origins, targets, stop) if nr else np.zeros(0, dtype=bool)
    n_pts = len(gstart) - 1
    sums = np.zeros((len(g_m), 2))
    n_blocked, n_cast = np.zeros(n_pts), np.zeros(n_pts)
    _visible_sums(gstart, g_m, r0[:-1], blocked, kern, sums, n_blocked, n_cast)
    return sums, g_m, n_blocked, n_cast, nr


def _neighbourhoods(leaf: np.ndarray, parent: np.ndarray) -> np.ndarray:
    """(k,) node per point: the lowest ancestor of its leaf ``leaf`` (k,) - the leaf itself, or
    up to DECIDE_LEVELS levels up ``parent`` (n,; -1 above a patch, so that a neighbourhood
    stays on one surface) - under which at least DECIDE_POINTS of these points lie (the highest
    tried where none does). The nodes may nest (a point of a well-filled leaf is in it, its
    sparse sibling's points in their parent, which holds it)."""
    chosen = leaf.copy()
    settled = np.zeros(len(leaf), dtype=bool)
    node = leaf.copy()
    for level in range(DECIDE_LEVELS + 1):
        uniq, inv, count = np.unique(node, return_inverse=True, return_counts=True)
        take = ~settled & ((count[inv] >= DECIDE_POINTS) | (level == DECIDE_LEVELS))
        chosen[take] = node[take]
        settled |= take
        up = parent[node]
        node = np.where(up >= 0, up, node)
    return chosen


def _pooled_visibility(region: np.ndarray, gstart: np.ndarray, g_ref: np.ndarray, sums: np.ndarray,
                       m: np.ndarray, light: np.ndarray, fallback: np.ndarray,
                       keep_own: np.ndarray | None = None) -> np.ndarray:
    """(G,) each group's visibility: its own rays' share ``sums`` (G,2 as _visible_sums) drawn
    toward the mean share of the groups of its point's neighbourhood ``region`` (k,) to the same
    emitter ``g_ref`` (weighted by their unoccluded light ``light`` (G,)), as far as the
    neighbourhood's points look alike (a beta-binomial posterior mean). The spread of their
    shares, less what ``m`` (G,) rays per group explain as noise, is the spread t^2 of their
    true visibility; with p = V(1 - V) of the mean share V a group's own share gets the weight
    m t^2 / (m t^2 + p - t^2): 1 across a sharp shadow edge (shares of 0 and 1 are no noise),
    0 where all points see one sliver of a light through the same gap (one ray in a hundred
    gets through: every point reads the mean, no speckles). The mean weighs points by light,
    not rays: which points cast more rays depends on what their neighbours' rays met, so a mean
    over rays would lean toward the points that took more. ``fallback`` (G,) where no group of
    the neighbourhood to that emitter has a ray that carried light; ``keep_own`` (G,) bool:
    groups that keep their own share (their rays still inform the mean)."""
    out = np.empty(len(g_ref))
    if len(g_ref) == 0:
        return out
    own = np.empty(len(g_ref))
    weight = np.empty(len(g_ref))
    _own_shares(sums, m, light, own, weight)
    keep = np.zeros(len(g_ref), dtype=bool) if keep_own is None else keep_own
    order = np.argsort(region, kind="stable")
    cut = np.concatenate([[0], np.nonzero(np.diff(region[order]))[0] + 1, [len(region)]])
    _pool_regions(order, cut, gstart, g_ref, own, weight, m, keep, fallback, out)
    return out


@njit(cache=True, parallel=True)
def _own_shares(sums, m, light, own, weight):
    """Per group its own rays' share of light that got through and its weight in the mean:
    its unoccluded light, 0 where no ray of its own says anything."""
    for g in prange(sums.shape[0]):
        if sums[g, 1] > 0.0 and m[g] > 0:
            own[g] = sums[g, 0] / sums[g, 1]
            weight[g] = max(light[g], 1e-300)
        else:
            own[g] = 0.0
            weight[g] = 0.0


@njit(cache=True)
def _pool_chunk(c0, c1, order, cut, gstart, g_ref, ref_lo, own, weight, m, keep, fallback, out, slot,
                w_sum, h_sum, n_c, spread, q, used):
    """_pool_regions for the regions c0..c1, with scratch: ``slot`` (refs,) -1, and per slot
    ``w_sum``, ``h_sum``, ``n_c``, ``spread``, ``q``, ``used`` (the slots' refs). Each ref's
    sums run over its groups in point order, as a stable sort by ref would give them."""
    for r in range(c0, c1):
        n_used = 0
        for j in range(cut[r], cut[r + 1]):
            i = order[j]
            for g in range(gstart[i], gstart[i + 1]):
                k = g_ref[g] - ref_lo
                c = slot[k]
                if c < 0:
                    c = n_used
                    slot[k] = c
                    used[c] = k
                    w_sum[c] = 0.0
                    h_sum[c] = 0.0
                    n_c[c] = 0
                    spread[c] = 0.0
                    q[c] = 0.0
                    n_used += 1
                if weight[g] > 0.0:
                    w_sum[c] += weight[g]
                    h_sum[c] += weight[g] * own[g]
                    n_c[c] += 1
        for j in range(cut[r], cut[r + 1]):
            i = order[j]
            for g in range(gstart[i], gstart[i + 1]):
                c = slot[g_ref[g] - ref_lo]
                if weight[g] > 0.0:
                    d = own[g] - h_sum[c] / w_sum[c]
                    spread[c] += weight[g] * d * d
                    q[c] += weight[g] / m[g]
        for j in range(cut[r], cut[r + 1]):
            i = order[j]
            for g in range(gstart[i], gstart[i + 1]):
                c = slot[g_ref[g] - ref_lo]
                if w_sum[c] <= 0.0:
                    out[g] = fallback[g]
                    continue
                pooled = h_sum[c] / w_sum[c]
                if weight[g] <= 0.0:
                    out[g] = pooled
                    continue
                shrink = 1.0
                if n_c[c] > 1 and not keep[g]:
                    sp = spread[c] / w_sum[c]
                    qq = q[c] / w_sum[c]
                    p = pooled * (1.0 - pooled)
                    # Where every group had one ray (q = 1) the spread says nothing: pool.
                    tau2 = (sp - p * qq) / (1.0 - qq) if qq < 1.0 else 0.0
                    tau2 = min(max(tau2, 0.0), p)
                    mt = m[g] * tau2
                    den = mt + p - tau2
                    if den > 0.0:
                        shrink = mt / den
                out[g] = pooled + shrink * (own[g] - pooled)
        for c in range(n_used):
            slot[used[c]] = -1


@njit(cache=True, parallel=True)
def _pool_regions(order, cut, gstart, g_ref, own, weight, m, keep, fallback, out):
    """_pooled_visibility per neighbourhood: the points ``order[cut[r]:cut[r + 1]]``; ``own``
    (G,) a group's share, ``weight`` (G,) its weight in the mean (0: it has no share). The
    groups of one emitter are met through a slot per emitter (scratch per chunk of regions):
    linear in the groups."""
    n_regions = cut.shape[0] - 1
    if g_ref.shape[0] == 0 or n_regions == 0:
        return
    ref_lo = g_ref.min()
    n_refs = g_ref.max() - ref_lo + 1
    n_chunks = min(n_regions, 16)
    for t in prange(n_chunks):
        c0 = t * n_regions // n_chunks
        c1 = (t + 1) * n_regions // n_chunks
        slot = np.full(n_refs, -1, np.int64)
        w_sum = np.empty(n_refs)
        h_sum = np.empty(n_refs)
        n_c = np.empty(n_refs, np.int64)
        spread = np.empty(n_refs)
        q = np.empty(n_refs)
        used = np.empty(n_refs, np.int64)
        _pool_chunk(c0, c1, order, cut, gstart, g_ref, ref_lo, own, weight, m, keep, fallback, out, slot,
                    w_sum, h_sum, n_c, spread, q, used)


def _shadow_rays(fg: FinalGather, rays, x, nn, leaf, g_point, g_ref, g_v, gstart, wl, k, pid, far, eps):
    """Per group its visibility V_g, the factor on its unoccluded light; the rays cast and how
    many points took all ``k``.

    Each point's ``k`` rays are shared by its groups in proportion to w_g (g_v + VIS_FLOOR)
    (w_g its unoccluded light ``wl``, g_v the visibility the refiner sampled for its link), so
    that rays go where light gets through: on a floor far from a window the high sky is behind
    the ceiling, and the low sky, dim on the floor, is what reaches it. V_g is the share of the
    group's rays that reach the emitter, drawn toward its neighbours' share for the same emitter
    (:func:`_pooled_visibility`; neighbours: the points of the lowest ancestor of its leaf that
    holds DECIDE_POINTS, :func:`_neighbourhoods`); a group none of whose neighbourhood cast a ray
    to that emitter keeps g_v; a point that cast all ``k`` rays (a penumbra crosses its
    neighbourhood) keeps its own share. The light is then sum_g w_g V_g: the unoccluded light
    exact, only the visibility estimated - where every point sees a sliver of a sky cell through
    one gap, the point whose first ray got through reads its neighbourhood's share, not k/4
    times it (speckles).

    Adaptive: every point first casts k/4 rays (at least COARSE_RAYS_MIN) and goes on to all
    ``k`` where the first rays of *another* point of its neighbourhood disagreed (some blocked,
    some not: a penumbra crosses it), or where the neighbourhood has fewer than FEW_POINTS
    points. The decision never looks at the point's own rays: stopping a point because its own
    first rays were all blocked would keep 0 for a point that sees a sliver of a light, and
    finishing it because they disagreed would count them again - together 3/4 V (1 - V)^(k/4)
    too dark where V is small (light through a small hole from a wide sky cell lost a third of
    its flux) and as much too bright where V is near 1."""
    n_pts = len(gstart) - 1
    alloc = wl * (np.clip(g_v, 0.0, 1.0) + VIS_FLOOR)
    k1 = min(k, max(COARSE_RAYS_MIN, k // 4))
    sums, g_m, n_blocked, n_cast, rays_cast = _cast(fg, rays, x, nn, g_point, g_ref, gstart, alloc,
                                                    np.full(n_pts, k1, np.int64), pid, far, eps, 0)
    region = _neighbourhoods(leaf, fg.within_patch)
    n_fine = n_pts if k1 >= k else 0
    if k1 < k:
        mixed = (n_blocked > 0) & (n_blocked < n_cast)
        uniq, inv = np.unique(region, return_inverse=True)
        mixed_around = np.bincount(inv, weights=mixed, minlength=len(uniq))[inv] - mixed
        points_around = np.bincount(inv, minlength=len(uniq))[inv]
        fine = ((mixed_around > 0) | (points_around < FEW_POINTS)) & (n_cast > 0)
        n_fine = int(fine.sum())
        if n_fine:
            sums2, g_m2, _, _, nr2 = _cast(fg, rays, x, nn, g_point, g_ref, gstart, alloc,
                                           np.where(fine, k - k1, 0).astype(np.int64), pid, far, eps, 1)
            sums += sums2
            g_m += g_m2
            rays_cast += nr2
    # A texel that cast all k rays sits where a penumbra crosses its neighbourhood: its own
    # share is the local answer (pooling would flatten a soft shadow's gradient across the
    # neighbourhood: the Cornell box's penumbra error 0.0096 -> 0.0139); its rays still inform
    # its coarse neighbours' pooled share.
    keep_own = fine[g_point] if n_fine and k1 < k else None
    vis = _pooled_visibility(region, gstart, g_ref, sums, g_m, wl, np.clip(g_v, 0.0, 1.0), keep_own)
    return vis, rays_cast, n_fine


def gather_correction(fg: FinalGather, face_ids: np.ndarray, barycentrics: np.ndarray,
                      back: np.ndarray, rays, textures_in_solution: bool = True, progress=None) -> np.ndarray:
    """(k,3) W/m^2 to add to the solution's irradiance at the points: the gathered direct
    irradiance of the links minus their smooth field (and minus the gathered convolution links'
    texture light, unless ``textures_in_solution`` is False: the caller read the solution
    without them, ``Solution.evaluate(texture_links=~fg.conv_gathered)``). ``rays``: a RayScene
    of the scene. ``progress(fraction)``, if given, is called after each chunk of points."""
    t0 = time.perf_counter()
    sol = fg.sol
    h = sol.hierarchy
    nd = h.nodes
    sc = sol.prepared.scene
    tri = np.asarray(face_ids, dtype=np.int64)
    bary = np.asarray(barycentrics, dtype=np.float64).reshape(-1, 3)
    node, param = sol.locate(tri, bary, back)
    world = np.einsum("ij,ijk->ik", bary, sc.positions[sc.triangles[tri]])
    normal = np.ascontiguousarray(nd.normal[node])
    rho = nd.rho[node]
    smooth_b = fg.smooth_links._smooth(node, param)
    fg.stats.seconds_smooth += time.perf_counter() - t0
    replaced = smooth_b - nd.exitance[node]
    conv = fg.conv_textures if textures_in_solution else None
    if conv is not None:
        src = sol.b if sol.texture_source_b is None else sol.texture_source_b
        replaced = replaced + conv.radiosity(node, world, h, sol.prepared.directional, src)
    with np.errstate(invalid="ignore", divide="ignore"):
        h_smooth = np.where(rho > 0, replaced / np.where(rho > 0, rho, 1.0), 0.0)
    gathered = np.zeros((len(tri), 3))
    diag = h.diagonal_m or 1.0
    eps, far = 2e-5 * diag, 4.0 * diag
    lum = np.array([0.2126, 0.7152, 0.0722])
    if progress is not None:
        progress(0.0)
    for a in range(0, len(tri), CHUNK_POINTS):
        b = min(a + CHUNK_POINTS, len(tri))
        x = np.ascontiguousarray(world[a:b])
        nn = normal[a:b]
        lf = np.ascontiguousarray(node[a:b])
        h_out = np.zeros((b - a, 3))
        t1 = time.perf_counter()
        groups, g_w, g_ref, g_v = _point_groups(x, nn, lf, fg.tables, h_out)
        gstart = np.concatenate([[0], np.cumsum(groups)])
        ng = int(gstart[-1])
        g_point = np.repeat(np.arange(b - a), groups)
        wl = g_w @ lum
        t2 = time.perf_counter()
        fg.stats.seconds_links += t2 - t1
        pid = np.arange(a, b, dtype=np.int64)
        factor, nr, n_fine = _shadow_rays(fg, rays, x, nn, lf, g_point, g_ref, g_v, gstart, wl,
                                          fg.rays_per_point, pid, far, eps)
        fg.stats.points_fine += n_fine
        _add_groups(gstart, factor, g_w, h_out)
        fg.stats.seconds_shadow_rays += time.perf_counter() - t2
        gathered[a:b] = h_out
        fg.stats.point_links += ng
        fg.stats.rays += nr
        if progress is not None:
            progress(b / len(tri))
    fg.stats.points += len(tri)
    fg.stats.seconds += time.perf_counter() - t0
    out = gathered - h_smooth
    out[rho <= 0] = 0.0
    return out

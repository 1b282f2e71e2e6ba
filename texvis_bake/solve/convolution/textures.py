"""Radiosity textures on the leaves (DESIGN.md §5, seed §5): where a convolution link's light
goes and how it is read back.

A convolution link R <- S delivers, at a point y of a leaf below R,

    E(y) = B_S * F(y) * V(y)       (W/m^2 irradiance; radiosity adds rho_leaf * E)

with F the exact unoccluded point-to-polygon form factor (a distant light: the cosine) and V the
link's shadow mask. Each (link, leaf) pair has a *display grid* of g x g points (g from the
leaf's size in mask texels, 2..20, seed §6.2.2) on which F V is sampled; its mean G is what the
solver uses (a leaf's radiosity = uniform part + rho * sum B_S G, pulled up and emitted as such).
The tables are rebuilt after every refine pass, so textures on leaves that were subdivided are
pushed down to the new leaves. For display, :meth:`ConvTextures.radiosity` evaluates B_S F V
exactly at the requested points; the uniform part stays smooth-shaded and is never mixed with it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ...prepare.elements import descend, quad_inverse_bilinear
from ...prepare.hierarchy import Hierarchy
from ...prepare.lights import Directional
from ..formfactor import points_to_polygons
from ..kernels import cone_cosines
from .decide import Plan
from .mask import MaskTimes, ShadowMask, make_frame, shadow_mask

GRID_MAX = 20


@dataclass
class ConvLink:
    recv: int
    emit: int
    mask: ShadowMask
    n_sub_blockers: int
    penumbra_error_m: float
    predicted_s: float
    times: MaskTimes
    textured_source: bool = False   # the source carried radiosity textures (drawn texel by texel)
    # A cluster source (a light made of many patches): its patches facing the receiver and each
    # one's radiosity over the cluster's mean, for the unoccluded form factor.
    src_polys: np.ndarray | None = None
    src_nverts: np.ndarray | None = None
    src_normals: np.ndarray | None = None
    src_centres: np.ndarray | None = None
    src_weights: np.ndarray | None = None


def _grid(verts: np.ndarray, nverts: np.ndarray, g: int) -> tuple[np.ndarray, np.ndarray]:
    """Display-grid points (m, g*g, 3) and weights (m, g*g) (summing to 1) on polygons."""
    m = len(verts)
    if m == 0:
        return np.zeros((0, g * g, 3)), np.zeros((0, g * g))
    c = (np.arange(g) + 0.5) / g
    u, w = np.meshgrid(c, c, indexing="ij")
    u, w = u.ravel(), w.ravel()
    v = verts
    quad = ((1 - u)[None, :, None] * (1 - w)[None, :, None] * v[:, None, 0] + u[None, :, None] * (1 - w)[None, :, None] * v[:, None, 1]
            + (u * w)[None, :, None] * v[:, None, 2] + ((1 - u) * w)[None, :, None] * v[:, None, 3])
    du = (1 - w)[None, :, None] * (v[:, None, 1] - v[:, None, 0]) + w[None, :, None] * (v[:, None, 2] - v[:, None, 3])
    dw = (1 - u)[None, :, None] * (v[:, None, 3] - v[:, None, 0]) + u[None, :, None] * (v[:, None, 2] - v[:, None, 1])
    jac = np.linalg.norm(np.cross(du, dw), axis=2)
    # Triangles: centroids of the g^2 sub-triangles of a regular subdivision (equal areas).
    bary = []
    for i in range(g):
        for j in range(g - i):
            bary.append(((i + 1 / 3) / g, (j + 1 / 3) / g))
            if j < g - i - 1:
                bary.append(((i + 2 / 3) / g, (j + 2 / 3) / g))
    bary = np.array(bary)
    b0 = 1 - bary[:, 0] - bary[:, 1]
    tri = (b0[None, :, None] * v[:, None, 0] + bary[None, :, 0, None] * v[:, None, 1]
           + bary[None, :, 1, None] * v[:, None, 2])
    is_tri = (nverts == 3)[:, None]
    pts = np.where(is_tri[:, :, None], tri, quad)
    wts = np.where(is_tri, 1.0, jac)
    wts = wts / np.maximum(wts.sum(axis=1, keepdims=True), 1e-300)
    return pts, wts


@dataclass
class ConvTextures:
    """All convolution links of a solve, and their (link, leaf) tables."""

    links: list[ConvLink] = field(default_factory=list)
    entry_link: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    entry_leaf: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    entry_g: np.ndarray = field(default_factory=lambda: np.zeros(0))
    grid_sizes: list[int] = field(default_factory=list)
    seconds_images: float = 0.0
    seconds_fft: float = 0.0
    seconds_other: float = 0.0
    ffts: int = 0
    # Energy normalisation factor of each link's light (solve.energy.normalise); None: all 1.
    scale: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.links)

    def subset(self, keep: np.ndarray) -> "ConvTextures":
        """The same textures read through only the links ``keep`` (len(links),) bool (link ids,
        sources and scales unchanged)."""
        e = np.asarray(keep, dtype=bool)[self.entry_link]
        return replace(self, entry_link=self.entry_link[e], entry_leaf=self.entry_leaf[e], entry_g=self.entry_g[e])

    # ------------------------------------------------------------------ building
    def add(self, plans: list[Plan], h: Hierarchy, source_of, b_node: np.ndarray,
            dirl: Directional | None = None) -> None:
        """Compute the masks of accepted plans. ``source_of(e)`` gives the Source; finite
        sources are drawn with their leaves' current radiosity (luminance), texel by texel
        where they carry radiosity textures themselves."""
        nd = h.nodes
        lum = np.array([0.2126, 0.7152, 0.0722])
        for p in plans:
            t0 = time.perf_counter()
            src = source_of(p.emit)
            cluster_src = None
            if not src.distant and src.normal is None:
                # Cluster source: the patches facing the receiver, with their own radiosity.
                pt = h.patches
                pids = np.arange(nd.patch_lo[p.emit], nd.patch_hi[p.emit])
                rc = p.recv_poly[: p.recv_nv].mean(axis=0)
                facing = ((rc - pt.centroid()[pids]) * pt.normal[pids]).sum(axis=1) > 0
                pids = pids[facing] if facing.any() else pids
                pb = b_node[h.patch_node[pids]] @ lum
                mean = float(b_node[p.emit] @ lum)
                src.polys, src.nverts = pt.verts[pids], pt.nverts[pids].astype(np.int64)
                src.values = np.maximum(pb, 0.0) if np.any(pb > 0) else np.ones(len(pids))
                cluster_src = (pt.verts[pids], pt.nverts[pids].astype(np.int8), pt.normal[pids],
                               pt.centroid()[pids], (pb / mean) if mean > 0 else np.ones(len(pids)))
            elif not src.distant:
                leaves = _leaves_below(h, np.array([p.emit]))[1]
                src.polys = nd.verts[leaves]
                src.nverts = nd.nverts[leaves]
                vals = b_node[leaves] @ lum if len(b_node) > leaves.max() else np.ones(len(leaves))
                src.values = np.maximum(vals, 0.0) if np.any(vals > 0) else np.ones(len(leaves))
                if dirl is not None and len(self.entry_leaf) and np.isin(leaves, self.entry_leaf).any() and np.any(vals > 0):
                    src.value_fn = self._source_radiosity(h, dirl, p.emit, b_node)
            frame = make_frame(src, p.recv_poly, p.recv_nv)
            self.seconds_other += time.perf_counter() - t0
            mask, times = shadow_mask(frame, src, p.recv_poly, p.recv_nv, p.sub_blockers, p.n,
                                      irradiance_weighted=src.normal is not None or src.distant,
                                      layers=p.layers, alpha=p.alpha)
            self.seconds_images += times.images_s
            self.seconds_fft += times.fft_s
            self.ffts += times.ffts
            link = ConvLink(p.recv, p.emit, mask, times.sub_blockers, p.penumbra_error_m, p.predicted_s,
                            times, src.value_fn is not None)
            if cluster_src is not None:
                link.src_polys, link.src_nverts, link.src_normals, link.src_centres, link.src_weights = cluster_src
            self.links.append(link)

    def _source_radiosity(self, h: Hierarchy, dirl: Directional, node: int, b_node: np.ndarray):
        """f(points (k,3)) -> luminance (k,) of the radiosity on element ``node``: each leaf's
        uniform part plus its textures evaluated at the points."""
        nd = h.nodes
        lum = np.array([0.2126, 0.7152, 0.0722])
        tex_mean = self.leaf_irradiance(b_node, dirl, len(b_node))

        def fn(points: np.ndarray) -> np.ndarray:
            k = len(points)
            leaf = np.full(k, node, dtype=np.int64)
            v = nd.verts[node]
            param = np.zeros((k, 3))
            if nd.nverts[node] == 4:
                param[:, :2] = quad_inverse_bilinear(np.repeat(v[None], k, 0), points)
            else:
                t = np.linalg.lstsq(np.stack([v[1] - v[0], v[2] - v[0]], axis=1), (points - v[0]).T, rcond=None)[0].T
                param = np.clip(np.column_stack([1 - t.sum(1), t]), 0.0, 1.0)
            active = np.nonzero(nd.n_children[leaf] > 0)[0]
            while len(active):
                c, p2 = descend(nd.nverts[leaf[active]], param[active])
                leaf[active] = nd.first_child[leaf[active]] + c
                param[active] = p2
                active = active[nd.n_children[leaf[active]] > 0]
            uniform = b_node[leaf] - nd.rho[leaf] * tex_mean[leaf]
            return (uniform + self.radiosity(leaf, points, h, dirl, b_node)) @ lum
        return fn

    def rebuild_leaves(self, h: Hierarchy, dirl: Directional) -> None:
        """(link, leaf) tables with G = mean of F V over each leaf's display grid."""
        t0 = time.perf_counter()
        nd = h.nodes
        if not self.links:
            self.seconds_other += time.perf_counter() - t0
            return
        recv = np.array([lk.recv for lk in self.links])
        owner, leaves = _leaves_below(h, recv)
        g_vals = np.zeros(len(leaves))
        sizes = np.zeros(len(leaves), dtype=np.int64)
        diam = np.linalg.norm(nd.hi[leaves] - nd.lo[leaves], axis=1)
        pix = np.array([lk.mask.pixel_m for lk in self.links])[owner]
        gsz = np.clip(np.ceil(diam / (2.0 * pix)), 2, GRID_MAX).astype(np.int64)
        # (link, leaf) pairs already in the table keep their mean: only new leaves are sampled.
        todo = np.ones(len(leaves), dtype=bool)
        if len(self.entry_leaf):
            key_old = self.entry_link * (nd.n + 1) + self.entry_leaf
            key_new = owner * (nd.n + 1) + leaves
            order = np.argsort(key_old)
            pos = np.clip(np.searchsorted(key_old[order], key_new), 0, len(key_old) - 1)
            hit = key_old[order][pos] == key_new
            g_vals[hit] = self.entry_g[order][pos[hit]]
            sizes[hit] = np.asarray(self.grid_sizes)[order][pos[hit]]
            todo = ~hit
        for g in np.unique(gsz[todo]):
            sel = np.nonzero((gsz == g) & todo)[0]
            pts, wts = _grid(nd.verts[leaves[sel]], nd.nverts[leaves[sel]], int(g))
            k = pts.shape[1]
            flat = pts.reshape(-1, 3)
            normals = np.repeat(nd.normal[leaves[sel]], k, axis=0)
            f = self._unoccluded(np.repeat(owner[sel], k), flat, normals, h, dirl)
            v = np.zeros(len(flat))
            lk_of = np.repeat(owner[sel], k)
            for li in np.unique(lk_of):
                m = lk_of == li
                v[m] = self.links[li].mask.visibility(flat[m])
            g_vals[sel] = ((f * v).reshape(-1, k) * wts).sum(axis=1)
            sizes[sel] = g
        self.entry_link, self.entry_leaf, self.entry_g = owner, leaves, g_vals
        self.grid_sizes = sizes.tolist()
        self.seconds_other += time.perf_counter() - t0

    def _unoccluded(self, link_ids, points, normals, h, dirl) -> np.ndarray:
        """F (k,) of each point toward its link's source, without occlusion (a cluster source:
        the radiosity-weighted sum over its patches facing the receiver)."""
        nd = h.nodes
        emit = np.array([lk.emit for lk in self.links])[link_ids]
        out = np.zeros(len(points))
        cluster = np.array([lk.src_polys is not None for lk in self.links])[link_ids]
        fin = (emit >= 0) & ~cluster
        if np.any(fin):
            e = emit[fin]
            out[fin] = points_to_polygons(np.ascontiguousarray(points[fin]), np.ascontiguousarray(normals[fin]),
                                          nd.verts[e], nd.nverts[e], nd.normal[e], nd.centre[e])
        for li in np.unique(link_ids[cluster]):
            lk = self.links[li]
            m = np.nonzero(link_ids == li)[0]
            k = len(lk.src_polys)
            pts = np.repeat(points[m], k, axis=0)
            nrm = np.repeat(normals[m], k, axis=0)
            f = points_to_polygons(pts, nrm, np.tile(lk.src_polys, (len(m), 1, 1)), np.tile(lk.src_nverts, len(m)),
                                   np.tile(lk.src_normals, (len(m), 1)), np.tile(lk.src_centres, (len(m), 1)))
            out[m] = (f.reshape(len(m), k) * lk.src_weights[None, :]).sum(axis=1)
        dist = emit < 0
        if np.any(dist):
            j = -emit[dist] - 1
            out[dist] = cone_cosines(np.ascontiguousarray(-(normals[dist] * dirl.direction[j]).sum(axis=1)),
                                     np.ascontiguousarray(dirl.half_angle[j], dtype=np.float64))
        return out

    # ------------------------------------------------------------------ solving / reading
    def source_values(self, b_node: np.ndarray, dirl: Directional) -> np.ndarray:
        """(links, 3): B_S (W/m^2) of each link's source; a distant light: its irradiance."""
        emit = np.array([lk.emit for lk in self.links], dtype=np.int64)
        out = np.zeros((len(emit), 3))
        out[emit >= 0] = b_node[emit[emit >= 0]]
        if np.any(emit < 0):
            out[emit < 0] = dirl.irradiance[-emit[emit < 0] - 1]
        if self.scale is not None and len(self.scale) == len(out):
            out *= self.scale[:, None]
        return out

    def link_power(self, h: Hierarchy, reflecting_only: bool = False) -> np.ndarray:
        """(links,) power (W) each link delivers per W/m^2 of its source, unscaled (onto
        reflecting leaves only, if asked)."""
        area = h.nodes.area[self.entry_leaf]
        if reflecting_only:
            area = area * (h.nodes.rho[self.entry_leaf].max(axis=1) > 0)
        return np.bincount(self.entry_link, area * self.entry_g, len(self.links))

    def leaf_irradiance(self, b_node: np.ndarray, dirl: Directional, n_nodes: int) -> np.ndarray:
        """(n_nodes, 3) mean irradiance each leaf receives through textures."""
        out = np.zeros((n_nodes, 3))
        if len(self.entry_leaf):
            src = self.source_values(b_node, dirl)[self.entry_link] * self.entry_g[:, None]
            for c in range(3):
                out[:, c] = np.bincount(self.entry_leaf, weights=src[:, c], minlength=n_nodes)
        return out

    def radiosity(self, leaf: np.ndarray, points: np.ndarray, h: Hierarchy, dirl: Directional,
                  b_node: np.ndarray) -> np.ndarray:
        """(k,3) texture radiosity rho * sum B_S F V at world ``points`` on leaves ``leaf``."""
        nd = h.nodes
        out = np.zeros((len(leaf), 3))
        if not len(self.entry_leaf) or not len(leaf):
            return out
        order = np.argsort(self.entry_leaf, kind="stable")
        sl = self.entry_leaf[order]
        lo = np.searchsorted(sl, leaf, side="left")
        hi = np.searchsorted(sl, leaf, side="right")
        cnt = hi - lo
        if cnt.sum() == 0:
            return out
        pt = np.repeat(np.arange(len(leaf)), cnt)
        ent = order[np.repeat(lo, cnt) + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))]
        link = self.entry_link[ent]
        f = self._unoccluded(link, points[pt], nd.normal[leaf[pt]], h, dirl)
        v = np.zeros(len(pt))
        for li in np.unique(link):
            m = link == li
            v[m] = self.links[li].mask.visibility(points[pt[m]])
        src = self.source_values(b_node, dirl)[link]
        val = nd.rho[leaf[pt]] * src * (f * v)[:, None]
        for c in range(3):
            out[:, c] = np.bincount(pt, weights=val[:, c], minlength=len(leaf))
        return out

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict:
        if not self.links:
            return {"links": 0, "ffts": 0}
        res = np.array([lk.mask.resolution for lk in self.links])
        nsub = np.array([lk.n_sub_blockers for lk in self.links])
        err = np.array([lk.penumbra_error_m for lk in self.links])
        grid = np.array(self.grid_sizes or [0])
        return {
            "links": len(self.links),
            "texture_size": {"min": int(res.min()), "mean": float(res.mean()), "max": int(res.max())},
            "sub_blockers": {"min": int(nsub.min()), "mean": float(nsub.mean()), "max": int(nsub.max())},
            "penumbra_error_m": {"mean": float(err.mean()), "max": float(err.max())},
            "display_grid": {"leaves": int(len(self.entry_leaf)), "min": int(grid.min()),
                             "max": int(grid.max())},
            "ffts": int(self.ffts),
            "textured_sources": int(sum(lk.textured_source for lk in self.links)),
            "texels": int(sum(lk.mask.v.size for lk in self.links)),
            "seconds_images": self.seconds_images,
            "seconds_fft": self.seconds_fft,
            "seconds_other": self.seconds_other,
        }


def _leaves_below(h: Hierarchy, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner index, leaf id) of every leaf element below (or equal to) each of ``nodes``."""
    nd = h.nodes
    owner = np.arange(len(nodes))
    cur = np.asarray(nodes, dtype=np.int64)
    out_o, out_l = [], []
    while len(cur):
        nc = nd.n_children[cur].astype(np.int64)
        leaf = nc == 0
        out_o.append(owner[leaf])
        out_l.append(cur[leaf])
        cur, owner, nc = cur[~leaf], owner[~leaf], nc[~leaf]
        rep = np.repeat(np.arange(len(cur)), nc)
        offs = np.arange(nc.sum()) - np.repeat(np.cumsum(nc) - nc, nc)
        cur = nd.first_child[cur][rep] + offs
        owner = owner[rep]
    return np.concatenate(out_o), np.concatenate(out_l)

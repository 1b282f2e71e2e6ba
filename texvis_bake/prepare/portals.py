"""Sky portals: an interior's openings as area sources of the sky seen through them.

From inside a room the sky is seen only through its openings. A ``UsdLux.PortalLight`` names one
(a rectangle whose normal points into the interior, :class:`~texvis_bake.scene.Portal`), and
here it becomes an area source the hierarchy handles as it handles a RectLight: one polygon,
linked from where the room sees it, refined where its light varies, its shadows (mullions,
frames, plants) sampled like any area light's. Without portals every sky cell is a
distant source linked to the whole scene, and a room seeing the sky through a window is refined
against each of them (1,303 cells for a textured sky at medium).

* **Emission.** The light through a portal comes from the directions in which it sees the sky:
  through a window in a wall, from above the horizon, so mostly down onto the floor, and from
  near the horizon (a tree line, a parapet: dark) onto the far wall; a Lambertian portal would
  send half of it to the ceiling, and smooth direction bins smear the step at the horizon. So
  each portal passes its light by a table of direction: with (a, b) the components of the
  travel direction along the portal's two sides (cosine-distributed directions are uniform over
  that disc), a ``TABLE`` x ``TABLE`` grid over [-1, 1]^2 holds the mean of L V over samples of
  the portal's points and its outward hemisphere (L the sky's radiance, V 0 where the scene
  outside hides the sky from the portal: an overhang, the terrace; the light those surfaces
  reflect comes in through the open portal as indirect light). The portal is one area source
  of exitance pi Lm (Lm the portal's mean radiance) whose every link (and the final gather's
  every texel) carries the weight T(a, b) / Lm per colour channel of the direction from the
  portal to the receiver, T read bilinearly (on the link: the luminance of it on the transfer,
  its colour as the link's tint): together they pass the power the portal passes, in the
  directions and colours it passes it. Suns are not part of it: they stay distant sources,
  with their sharp shadows.
* **Only once.** Sky cells (not suns) still light what sees the sky other than through a portal
  (a building's outside, a courtyard); their rays are blocked where they cross a portal
  (:meth:`PortalSources.crossed`), and no cell link is accepted by a proof of visibility (shaft
  culling does not see portals). A patch none of whose probe rays that leave the scene does so
  other than through a portal (``interior_patch``: :func:`sky_only_through_portals`) gets no
  cell links at all: without that every cell's link to the room would be refined to the
  smallest elements to find, ray by ray, that the portal blocks it.
* **Invisible otherwise.** A portal is not in the ray scene (rays pass it both ways: indirect
  light leaves the room through it, the lamp's light too) nor in the cluster tree: each is its
  own root, so shafts and blocker searches never meet it, and the refiner starts one link from
  it to the tree's root.

Departures: the directional weight is evaluated once per link at the direction between the two
ends' centres (refined where it varies across the link: its variation over the ends' corners is
part of the link's error bound) and once per texel per emitter element in the final gather;
convolution links do not take portals as sources yet.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from ..radiometry import LUMINANCE
from ..scene import Portal, latlong_cell_of
from .hierarchy import ELEMENT, Hierarchy, _set_element_geometry
from .patches import Patches
from .raytrace import RayScene

POINTS_SIDE = 8              # portal points per side (stratified, jittered)
DIRECTIONS_SIDE = 32         # outward directions per side of the cosine-weighted strata
INTERIOR_PROBE_SIDE = 4      # 4 x 4 cosine rays per patch tell whether it sees the sky directly
TABLE = 32                   # direction table cells per side of a portal


def read_table(tables: np.ndarray, which: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) ``tables[which]`` ((m,T,T) cells over [-1,1]^2 of (a, b)) read bilinearly between
    cell centres at direction coordinates (a, b) (k,)."""
    t = tables.shape[-1]
    u = np.clip((np.asarray(a) + 1.0) * 0.5 * t - 0.5, 0.0, t - 1.0)
    v = np.clip((np.asarray(b) + 1.0) * 0.5 * t - 0.5, 0.0, t - 1.0)
    i0 = np.minimum(u.astype(np.int64), t - 2)
    j0 = np.minimum(v.astype(np.int64), t - 2)
    fu, fv = u - i0, v - j0
    m, k = tables, np.asarray(which)
    return ((m[k, i0, j0] * (1 - fv) + m[k, i0, j0 + 1] * fv) * (1 - fu)
            + (m[k, i0 + 1, j0] * (1 - fv) + m[k, i0 + 1, j0 + 1] * fv) * fu)


@dataclass
class PortalSources:
    """The scene's portals (q of them) as area sources, one per portal that passes light (s
    sources).

    Per portal: ``names`` [q], ``corners`` (q,4,3) m, counter-clockwise seen from the interior;
    ``normal`` (q,3) into the interior; ``area`` (q,) m^2; ``open_fraction`` (q,) the share of
    the outward hemisphere (by projected solid angle) in which the portal sees the sky;
    ``mean_radiance`` (q,3) W/m^2/sr the projected-solid-angle mean Lm of what it passes in;
    ``frame`` (q,2,3) the unit directions of its sides, along which the direction coordinates
    (a, b) of light travelling into the interior are taken.
    Per source: ``portal`` (s,) its portal; ``radiance`` (s,3) W/m^2/sr its portal's Lm;
    ``exitance`` (s,3) = pi x radiance; ``tables`` (s,3,T,T) its weight by direction per colour
    channel, T_c(a, b) / Lm_c (cells over [-1,1]^2, read by :func:`read_table`); ``nodes`` (s,) each source's element node once
    :func:`add_portal_nodes` has put them in the hierarchy, and ``patches`` (s,) its patch."""

    names: list[str] = field(default_factory=list)
    corners: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 3)))
    normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    area: np.ndarray = field(default_factory=lambda: np.zeros(0))
    open_fraction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mean_radiance: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    frame: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    portal: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    radiance: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    tables: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, TABLE, TABLE)))
    nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    patches: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: (patches,) bool, in the hierarchy's patch order: the patch sees the sky only through
    #: portals (or not at all), so sky cells do not reach it.
    interior_patch: np.ndarray | None = None
    _outside_run: np.ndarray | None = field(default=None, repr=False)

    def interior_nodes(self, h: Hierarchy, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((k,) bool nodes ``ids`` all of whose patches are interior (see ``interior_patch``),
        (k,) bool nodes holding interior patches and others)."""
        if self.interior_patch is None:
            return np.zeros(len(ids), dtype=bool), np.zeros(len(ids), dtype=bool)
        if self._outside_run is None or len(self._outside_run) != len(self.interior_patch) + 1:
            self._outside_run = np.concatenate([[0], np.cumsum(~self.interior_patch)])
        run = self._outside_run
        nd = h.nodes
        lo, hi = nd.patch_lo[ids], nd.patch_hi[ids]
        outside = run[hi] - run[lo]
        return (hi > lo) & (outside == 0), (outside > 0) & (outside < hi - lo)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def exitance(self) -> np.ndarray:
        return np.pi * self.radiance

    def weights(self, source: np.ndarray, travel: np.ndarray) -> np.ndarray:
        """(k,3) the directional weight per colour channel of sources ``source`` (k,) for light
        travelling along ``travel`` (k,3) (unit or not: normalised here) away from the portal."""
        t = np.asarray(travel, dtype=np.float64)
        t = t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-300)
        fr = self.frame[self.portal[source]]
        a = np.einsum("kc,kc->k", t, fr[:, 0])
        b = np.einsum("kc,kc->k", t, fr[:, 1])
        return np.stack([read_table(self.tables[:, c], source, a, b) for c in range(3)], axis=1)

    def luminance_weights(self, source: np.ndarray, travel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((k,) the weight of the sources' luminance, (k,3) float32 the colour: the weight per
        channel over it, 1 where the luminance weight is 0) for light along ``travel``."""
        w = self.weights(source, travel)
        lm = self.radiance[source]
        lum = (w * lm) @ LUMINANCE / np.maximum(lm @ LUMINANCE, 1e-300)
        colour = np.where(lum[:, None] > 0, w / np.maximum(lum, 1e-300)[:, None], 1.0)
        return lum, colour.astype(np.float32)

    def source_of_nodes(self, h: Hierarchy, ids: np.ndarray) -> np.ndarray:
        """(k,) the source each node of ``ids`` (k,) belongs to (its patch's), -1 for others."""
        if len(self.patches) == 0:
            return np.full(len(ids), -1, dtype=np.int64)
        p = h.nodes.patch[ids]
        k = p - int(self.patches[0])
        return np.where((ids >= 0) & (k >= 0) & (k < len(self.patches)), k, -1)

    def link_weights(self, h: Hierarchy, recv: np.ndarray, emit: np.ndarray):
        """For links from portal sources: (rows (m,) into the arrays given, luminance weight at
        the direction between the two ends' centres (m,), the largest and the smallest over
        the directions from the emitter's corners to the receiver's centre and from the
        emitter's centre to the receiver's box corners (m,) each, the colour there (m,3))."""
        src = self.source_of_nodes(h, np.where(emit >= 0, emit, 0))
        rows = np.nonzero((emit >= 0) & (src >= 0))[0]
        if len(rows) == 0:
            z = np.zeros(0)
            return rows, z, z, z, np.zeros((0, 3), np.float32)
        nd = h.nodes
        r, e, s = recv[rows], emit[rows], src[rows]
        rc, ec = nd.centre[r], nd.centre[e]
        w, colour = self.luminance_weights(s, rc - ec)
        ends = [rc[:, None, :] - nd.verts[e]]
        lo, hi = nd.lo[r], nd.hi[r]
        box = np.stack([np.stack([(hi if i & 1 else lo)[:, 0], (hi if i & 2 else lo)[:, 1], (hi if i & 4 else lo)[:, 2]],
                                 axis=1) for i in range(8)], axis=1)
        ends.append(box - ec[:, None, :])
        d = np.concatenate(ends, axis=1)                                     # (m, 12, 3)
        ww = self.luminance_weights(np.repeat(s, d.shape[1]), d.reshape(-1, 3))[0].reshape(len(rows), -1)
        return rows, w, np.maximum(ww.max(axis=1), w), np.minimum(ww.min(axis=1), w), colour

    def crossed(self, origins: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(k,) bool: the segments ``origins`` -> ``targets`` (k,3) cross a portal's rectangle."""
        o = np.ascontiguousarray(origins, dtype=np.float64).reshape(-1, 3)
        t = np.ascontiguousarray(targets, dtype=np.float64).reshape(-1, 3)
        return _crossed(o, t, np.ascontiguousarray(self.corners, dtype=np.float64),
                        np.ascontiguousarray(self.normal, dtype=np.float64))

    def report(self) -> list[dict]:
        return [{"name": n, "area_m2": round(float(a), 6), "normal": [round(float(x), 6) + 0.0 for x in nrm],
                 "mean_radiance_w_m2_sr": [round(float(x), 6) for x in r], "open_fraction": round(float(f), 4),
                 "sources": int((self.portal == i).sum())}
                for i, (n, a, nrm, r, f) in enumerate(zip(self.names, self.area, self.normal, self.mean_radiance,
                                                          self.open_fraction))]


@njit(cache=True, parallel=True)
def _crossed(o, t, corners, normal):
    """(k,) bool: segments o -> t (k,3) crossing any rectangle ``corners`` (q,4,3) (normals (q,3))."""
    k = o.shape[0]
    out = np.zeros(k, dtype=np.bool_)
    for i in prange(k):
        d0, d1, d2 = t[i, 0] - o[i, 0], t[i, 1] - o[i, 1], t[i, 2] - o[i, 2]
        for q in range(corners.shape[0]):
            c = corners[q]
            n = normal[q]
            den = d0 * n[0] + d1 * n[1] + d2 * n[2]
            if den == 0.0:
                continue
            s = ((c[0, 0] - o[i, 0]) * n[0] + (c[0, 1] - o[i, 1]) * n[1] + (c[0, 2] - o[i, 2]) * n[2]) / den
            if s <= 0.0 or s >= 1.0:
                continue
            qx = o[i, 0] + s * d0 - c[0, 0]
            qy = o[i, 1] + s * d1 - c[0, 1]
            qz = o[i, 2] + s * d2 - c[0, 2]
            e1x, e1y, e1z = c[1, 0] - c[0, 0], c[1, 1] - c[0, 1], c[1, 2] - c[0, 2]
            e2x, e2y, e2z = c[3, 0] - c[0, 0], c[3, 1] - c[0, 1], c[3, 2] - c[0, 2]
            a = (qx * e1x + qy * e1y + qz * e1z) / (e1x * e1x + e1y * e1y + e1z * e1z)
            b = (qx * e2x + qy * e2y + qz * e2z) / (e2x * e2x + e2y * e2y + e2z * e2z)
            if 0.0 <= a <= 1.0 and 0.0 <= b <= 1.0:
                out[i] = True
                break
    return out


def _hemisphere(axis: np.ndarray, side: int, rng: np.random.Generator) -> np.ndarray:
    """(side^2, 3) cosine-distributed unit directions about ``axis``, one per stratum, jittered."""
    u = (np.arange(side)[:, None] + rng.random((side, side))) / side
    v = (np.arange(side)[None, :] + rng.random((side, side))) / side
    r, phi = np.sqrt(u.reshape(-1)), 2 * np.pi * v.reshape(-1)
    t1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(axis, t1)
    z = np.sqrt(np.maximum(0.0, 1.0 - r * r))
    return (r * np.cos(phi))[:, None] * t1 + (r * np.sin(phi))[:, None] * t2 + z[:, None] * axis


def portal_sources(portals: list[Portal], diffuse_maps: list, rays: RayScene, seed: int = 0) -> PortalSources:
    """The area sources of ``portals`` under the skies whose suns-removed readings are
    ``diffuse_maps`` (:attr:`.sky.SkySources.diffuse_maps`): one per portal that passes light.
    The sky outside each portal is traced on ``rays`` from POINTS_SIDE^2 points of it in
    DIRECTIONS_SIDE^2 cosine-distributed directions each (seeded: the same sources every run)."""
    from scipy import ndimage

    out = PortalSources()
    if not portals:
        return out
    rng = np.random.default_rng(seed + 0x5017)
    mean, opened, frames, src_portal, src_rad, src_table = [], [], [], [], [], []
    for q, portal in enumerate(portals):
        c, n = portal.corners, portal.normal
        s = (np.arange(POINTS_SIDE)[:, None] + rng.random((POINTS_SIDE, POINTS_SIDE))) / POINTS_SIDE
        t = (np.arange(POINTS_SIDE)[None, :] + rng.random((POINTS_SIDE, POINTS_SIDE))) / POINTS_SIDE
        s, t = s.reshape(-1, 1), t.reshape(-1, 1)
        pts = (1 - s) * (1 - t) * c[0] + s * (1 - t) * c[1] + s * t * c[2] + (1 - s) * t * c[3]
        dirs = _hemisphere(-n, DIRECTIONS_SIDE, rng)                         # toward the sky
        o = np.repeat(pts - n * rays.epsilon_m, len(dirs), axis=0)
        d = np.tile(dirs, (len(pts), 1))
        seen = ~rays.occluded(o, o + d * (4.0 * rays.diagonal_m))
        radiance = np.zeros((len(d), 3))
        for grid_map, world_from_sky in diffuse_maps:
            h, w = grid_map.shape[:2]
            row, col = latlong_cell_of(d @ world_from_sky, h, w)
            radiance += grid_map[row, col]
        passed = radiance * seen[:, None]
        lm = passed.mean(axis=0)
        mean.append(lm)
        opened.append(float(seen.mean()))
        e1, e2 = c[1] - c[0], c[3] - c[0]
        frame = np.stack([e1 / np.linalg.norm(e1), e2 / np.linalg.norm(e2)])
        frames.append(frame)
        # The table by the light's travel direction (-d) along the portal's sides: the mean of
        # what the samples in each cell pass (cells the disc leaves empty take their nearest).
        ia = np.clip(((-d @ frame[0] + 1.0) * 0.5 * TABLE).astype(np.int64), 0, TABLE - 1)
        ib = np.clip(((-d @ frame[1] + 1.0) * 0.5 * TABLE).astype(np.int64), 0, TABLE - 1)
        cell = ia * TABLE + ib
        count = np.bincount(cell, minlength=TABLE * TABLE).reshape(TABLE, TABLE)
        empty = count == 0
        near = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
        if not np.any(lm > 0):
            continue
        tab = np.stack([np.bincount(cell, passed[:, ch], TABLE * TABLE).reshape(TABLE, TABLE) for ch in range(3)])
        tab = (tab / np.maximum(count, 1))[:, near[0], near[1]]
        src_portal.append(q)
        src_rad.append(lm)
        src_table.append(tab / np.where(lm > 0, lm, 1.0)[:, None, None])
    out.names = [p.name for p in portals]
    out.corners = np.stack([p.corners for p in portals])
    out.normal = np.stack([p.normal for p in portals])
    out.area = np.array([p.area for p in portals])
    out.mean_radiance = np.array(mean)
    out.open_fraction = np.array(opened)
    out.frame = np.array(frames)
    out.portal = np.array(src_portal, dtype=np.int64)
    out.radiance = np.array(src_rad).reshape(-1, 3)
    out.tables = np.array(src_table).reshape(-1, 3, TABLE, TABLE)
    return out


def sky_only_through_portals(patches: Patches, rays: RayScene, ps: PortalSources, seed: int = 0) -> np.ndarray:
    """(p,) bool: patches none of whose INTERIOR_PROBE_SIDE^2 cosine rays leaves the scene
    other than through a portal of ``ps`` (seeded)."""
    from .raytrace import hemisphere_rays

    p = len(patches)
    m = INTERIOR_PROBE_SIDE * INTERIOR_PROBE_SIDE
    out = np.ones(p, dtype=bool)
    chunk = max(1, (1 << 21) // m)
    rng = np.random.default_rng(seed + 0x1A7E)
    for c0 in range(0, p, chunk):
        ids = np.arange(c0, min(p, c0 + chunk), dtype=np.int64)
        jitter = rng.random((len(ids), m, 4))
        o, d = hemisphere_rays(patches.verts, patches.nverts, patches.normal, ids, INTERIOR_PROBE_SIDE, jitter,
                               rays.epsilon_m)
        prim, _, _, _ = rays.intersect(o, d)
        escape = np.nonzero(prim < 0)[0]
        direct = np.zeros(len(prim), dtype=bool)
        direct[escape] = ~ps.crossed(o[escape], o[escape] + d[escape] * (4.0 * rays.diagonal_m))
        out[ids] = ~direct.reshape(len(ids), m).any(axis=1)
    return out


def add_portal_nodes(h: Hierarchy, ps: PortalSources) -> None:
    """Append each portal source to ``h`` as a patch (the portal's rectangle) and an element
    that is a root of its own (outside the cluster tree under ``h.root``), emitting
    ``ps.exitance`` and reflecting nothing; sets ``ps.nodes`` and ``ps.patches``."""
    k = len(ps.portal)
    if k == 0:
        return
    pt = h.patches
    p0 = len(pt)
    corners, normal, area = ps.corners[ps.portal], ps.normal[ps.portal], ps.area[ps.portal]

    def more(a: np.ndarray, extra) -> np.ndarray:
        return np.concatenate([a, np.asarray(extra, dtype=a.dtype)])

    top = lambda a: (int(a.max()) + 1 if len(a) else 0) + np.arange(k)  # noqa: E731
    h.patches = Patches(more(pt.verts, corners), more(pt.nverts, np.full(k, 4)), more(pt.normal, normal),
                        more(pt.area, area), more(pt.reflectance, np.zeros((k, 3))), more(pt.exitance, ps.exitance),
                        more(pt.object, top(pt.object)), more(pt.component, top(pt.component)),
                        more(pt.smooth_group, top(pt.smooth_group)), more(pt.is_back, np.zeros(k, bool)),
                        pt.tri_front, pt.tri_back, pt.tri_corner,
                        None if pt.escape is None else more(pt.escape, np.ones(k)),
                        None if pt.other is None else more(pt.other, np.zeros(k)))
    nd = h.nodes
    ids = nd.allocate(k)
    nd.kind[ids] = ELEMENT
    nd.parent[ids] = -1
    nd.depth[ids] = 0
    nd.patch[ids] = p0 + np.arange(k)
    nd.patch_lo[ids] = p0 + np.arange(k)
    nd.patch_hi[ids] = p0 + np.arange(k) + 1
    nd.verts[ids] = corners
    nd.nverts[ids] = 4
    _set_element_geometry(nd, ids, normal)
    nd.rho[ids] = 0.0
    nd.rho_max[ids] = 0.0
    nd.exitance[ids] = ps.exitance
    h.patch_node = np.concatenate([h.patch_node, ids])
    ps.nodes = ids
    ps.patches = p0 + np.arange(k)
    if ps.interior_patch is not None:
        ps.interior_patch = np.concatenate([ps.interior_patch, np.ones(k, dtype=bool)])

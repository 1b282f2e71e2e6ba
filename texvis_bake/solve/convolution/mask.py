"""The projection frame and the shadow mask of one convolution link (DESIGN.md §4.1).

Frame: ``d`` is the main direction from the source centre to the receiver centre (a distant
light: its direction of travel). For a finite source, points are described by in-plane
coordinates ``xy`` (axes ``e1, e2`` perpendicular to ``d``, origin on the axis through the source
centre) and a depth ``h = (p - o).d`` from the source centre; a point is projected *from the
source centre* onto the plane at depth H as ``xy * H / h``. With the source at depth 0 and a
blocker plane at depth h_b between it and the receiver plane h_r,

    t = h_b / h_r        (receiver coordinates -> blocker-plane coordinates),
    k = 1 - t            (source coordinates -> blocker-plane coordinates: the kernel scale),

and the occluded fraction of the source seen from receiver point y is the correlation of the
blocker image with the source image scaled by k, read at t * y (seed §3). For a distant light,
projection is orthographic along ``d``, the source image is the light's disk in tangent
coordinates, t = 1 and k = the blocker's height above the receiver.

Sub-blockers (each with its own plane) give one occlusion image each; the mask is the product of
their visibilities, computed with the source transforms made once (:class:`..fft.Correlator`).
A *layered* sub-blocker is drawn on several planes and each texel reads them at the depth of its
nearest silhouette edge (:func:`_blend_layers`): a spatially varying penumbra from a few
convolutions.
Where a sub-blocker's penumbra is narrower than half a texel the kernel is below pixel size: its
visibility is its coverage image (no FFT).

Irradiance weighting (beyond the seed): what a receiver point y needs is the visibility weighted
by the point-to-point kernel K(x, y) = cos_s cos_r / r^2 over the source, not the bare area
fraction (a 0.5 m light 1.5 m above a floor: 0.52 against 0.485 at one penumbra point). The
source image is weighted by K from the receiver's centre c, and the change of K with y is taken
to first order: K(x,y)/K(x,c) ~ 1 + a(y).(x - x_bar), so V(y) = V0(y) - a(y).W(y) with two more
correlations (kernels K0 (x - x_bar)). The mask keeps V0 and W (3 channels); a(y) is evaluated
analytically per point. Finite sources cost 3 + 4N transforms, distant lights (a = 0) 1 + 2N.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.ndimage import map_coordinates

from .blockers import clip_blockers
from .fft import Correlator, padded_shape
from .raster import coverage, depth_image, disk_image, value_image

FFT_SIDE_CAP = 2  # a sub-blocker's image is at most this many times the texture's side
PARALLEL_COS = float(np.cos(np.radians(15.0)))  # source and receiver planes this close: see _parallel_direction


@dataclass
class Source:
    """What emits along the link. Finite: ``polys`` (k,4,3) m, ``nverts`` (k,), ``values`` (k,)
    W/m^2 (the grey levels: each leaf's radiosity), and the source's plane ``centre``/``normal``;
    ``value_fn`` (optional) gives the radiosity (k,) at world points (k,3) on the source, so a
    source carrying radiosity textures (a lit wall with shadows) is drawn texel by texel.
    Distant: ``direction`` (3,) of travel and ``half_angle`` rad."""

    polys: np.ndarray | None = None
    nverts: np.ndarray | None = None
    values: np.ndarray | None = None
    centre: np.ndarray | None = None
    normal: np.ndarray | None = None
    direction: np.ndarray | None = None
    half_angle: float = 0.0
    value_fn: object = None

    @property
    def distant(self) -> bool:
        return self.direction is not None


@dataclass
class Frame:
    origin: np.ndarray      # (3,) source centre (distant light: receiver centre)
    axes: np.ndarray        # (3,3) rows e1, e2, d
    distant: bool
    h_r: float              # receiver plane: depth (finite) or 0 (distant: heights are -h)

    def local(self, p: np.ndarray) -> np.ndarray:
        """(k,3): x, y, depth h = (p - o).d."""
        return (np.asarray(p, dtype=np.float64).reshape(-1, 3) - self.origin) @ self.axes.T

    def onto(self, p_local: np.ndarray, depth: float) -> np.ndarray:
        """(k,2) in-plane coordinates of points projected onto the plane at ``depth``."""
        if self.distant:
            return p_local[:, :2].copy()
        h = np.maximum(p_local[:, 2], 1e-6 * max(self.h_r, 1e-12))
        return p_local[:, :2] * (depth / h)[:, None]

    def scales(self, h_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t, k) per blocker depth (see module docstring)."""
        h_b = np.asarray(h_b, dtype=np.float64)
        if self.distant:
            return np.ones_like(h_b), np.maximum(self.h_r - h_b, 0.0)
        t = np.clip(h_b / self.h_r, 1e-6, 1.0)
        return t, 1.0 - t


def _basis(d: np.ndarray) -> np.ndarray:
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    return np.stack([e1, e2, d])


def view_direction(source: Source, recv_poly: np.ndarray, recv_nv: int) -> np.ndarray:
    """(3,) unit direction from the source centre to the receiver centre (a distant light: its
    direction of travel)."""
    if source.distant:
        d = np.asarray(source.direction, dtype=np.float64)
    else:
        d = recv_poly[:recv_nv].mean(axis=0) - np.asarray(source.centre, dtype=np.float64)
    return d / np.linalg.norm(d)


def make_frame(source: Source, recv_poly: np.ndarray, recv_nv: int) -> Frame:
    d = view_direction(source, recv_poly, recv_nv)
    if source.distant:
        fr = Frame(recv_poly[:recv_nv].mean(axis=0), _basis(d), True, 0.0)
    else:
        if source.normal is not None:
            d = _parallel_direction(d, np.asarray(source.normal, dtype=np.float64), _recv_normal(recv_poly[:recv_nv]))
        fr = Frame(np.asarray(source.centre, dtype=np.float64), _basis(d), False, 1.0)
    h = fr.local(recv_poly[:recv_nv])[:, 2]
    fr.h_r = float(0.5 * (h.min() + h.max()))
    return fr


def _parallel_direction(d: np.ndarray, n_s: np.ndarray, n_r: np.ndarray) -> np.ndarray:
    """The main direction for a source and receiver in (nearly) parallel planes: the bisector of
    their facing normals (exactly their common normal when parallel), which puts every point of
    each at one depth, so horizontal blockers between a ceiling light and a floor are the seed's
    exact planar-parallel case however far the receiver reaches beside the light. Otherwise the
    centre-to-centre direction ``d``."""
    n_s = n_s * np.sign(n_s @ d or 1.0)          # the side facing the receiver
    n_r = n_r * -np.sign(n_r @ d or 1.0)         # the receiver's side facing the source
    if float(-(n_s @ n_r)) < PARALLEL_COS:
        return d
    b = n_s - n_r
    return b / np.linalg.norm(b)


def source_extent(frame: Frame, source: Source) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the source image in source coordinates (m; distant: tangent units)."""
    if source.distant:
        r = float(np.tan(source.half_angle))
        return np.array([-r, -r]), np.array([r, r])
    pts = np.asarray(source.polys, dtype=np.float64).reshape(-1, 3)   # a triangle repeats its 3rd vertex
    xy = frame.local(pts)[:, :2]
    return xy.min(axis=0), xy.max(axis=0)


@dataclass
class ShadowMask:
    """Visibility texture of one link over its receiver, with the frame that maps points to it.

    ``v`` (nx, ny) float32 is V0; ``w`` (2, nx, ny) float32 the first-order kernel correction
    (None for distant lights); ``source_*`` give a(y) (see module docstring)."""

    frame: Frame
    grid_lo: np.ndarray     # (2,) receiver-plane coordinate of pixel (0,0)'s centre
    pixel_m: float          # texel size on the receiver plane
    v: np.ndarray
    w: np.ndarray | None = None
    source_point: np.ndarray | None = None      # (3,) x_bar on the source plane
    source_normal: np.ndarray | None = None
    source_tangents: np.ndarray | None = None   # (2,3): source-plane moves per unit x, y
    recv_centre: np.ndarray | None = None
    recv_normal: np.ndarray | None = None

    @property
    def resolution(self) -> int:
        return int(max(self.v.shape))

    def _lookup(self, img: np.ndarray, c: np.ndarray) -> np.ndarray:
        return map_coordinates(img.astype(np.float64), c.T, order=1, mode="nearest")

    def visibility(self, points: np.ndarray) -> np.ndarray:
        """V (k,) at world points on the receiver (bilinear, clamped at the edges)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        loc = self.frame.local(points)
        y = self.frame.onto(loc, self.frame.h_r)
        c = (y - self.grid_lo) / self.pixel_m
        v = self._lookup(self.v, c)
        if self.w is not None:
            a = self.gradient(points) - self.gradient(self.recv_centre[None])
            v = v - a[:, 0] * self._lookup(self.w[0], c) - a[:, 1] * self._lookup(self.w[1], c)
        return np.clip(v, 0.0, 1.0)

    def gradient(self, y: np.ndarray) -> np.ndarray:
        """(k,2): d log K(x, y) / dx at x_bar, per unit of source coordinates."""
        out = np.zeros((len(y), 2))
        step = 1e-3 * max(self.pixel_m, 1e-9)
        for a in range(2):
            kp = _log_kernel(self.source_point + step * self.source_tangents[a], self.source_normal, y, self.recv_normal)
            km = _log_kernel(self.source_point - step * self.source_tangents[a], self.source_normal, y, self.recv_normal)
            out[:, a] = (kp - km) / (2 * step)
        return out


def _log_kernel(x: np.ndarray, n_s: np.ndarray, y: np.ndarray, n_r: np.ndarray) -> np.ndarray:
    v = y - x
    r2 = np.maximum((v * v).sum(axis=-1), 1e-300)
    cs = np.maximum(v @ n_s, 1e-12)
    cr = np.maximum(-(v @ n_r), 1e-12)
    return np.log(cs) + np.log(cr) - 2.0 * np.log(r2)


@dataclass
class MaskTimes:
    images_s: float = 0.0
    fft_s: float = 0.0
    ffts: int = 0
    fft_side: int = 0
    sub_blockers: int = 0


def _recv_normal(recv: np.ndarray) -> np.ndarray:
    nrm = np.cross(recv[1] - recv[0], recv[2] - recv[0])
    if len(recv) == 4:
        nrm = np.cross(recv[2] - recv[0], recv[3] - recv[1])
    return nrm / max(np.linalg.norm(nrm), 1e-300)


def _source_plane_points(frame: Frame, source: Source, xy: np.ndarray) -> np.ndarray:
    """World points on the source plane whose orthographic image (along d) is ``xy`` (...,2)."""
    e1, e2, d = frame.axes
    base = frame.origin + xy[..., 0:1] * e1 + xy[..., 1:2] * e2
    n_s = np.asarray(source.normal, dtype=np.float64)
    den = float(d @ n_s)
    lam = ((source.centre - base) @ n_s) / den if abs(den) > 1e-12 else np.zeros(base.shape[:-1])
    return base + lam[..., None] * d


def shadow_mask(frame: Frame, source: Source, recv_poly: np.ndarray, recv_nv: int,
                sub_blockers: list[np.ndarray], n: int, irradiance_weighted: bool = True,
                layers: list | None = None, alpha: list | None = None) -> tuple[ShadowMask, MaskTimes]:
    """The mask (about n x n texels over the receiver) for blockers given as world triangles,
    one (m,3,3) array per sub-blocker (already clipped to lie between source and receiver).
    ``irradiance_weighted=False`` gives the seed's bare area fraction of the source.
    ``layers[i]``: plane depths for sub-blocker i (None: one plane at the middle of its depth
    range); several planes make it a layered sub-blocker (:func:`_blend_layers`). ``alpha[i]``:
    the cut-outs of sub-blocker i's triangles (:class:`.blockers.BlockerAlpha`) or None; its
    images are then drawn from the alpha texture (the silhouette depth that picks a layered
    sub-blocker's plane still counts the cut-away parts)."""
    times = MaskTimes()
    t0 = time.perf_counter()
    recv = recv_poly[:recv_nv]
    r_xy = frame.onto(frame.local(recv), frame.h_r)
    r_lo, r_hi = r_xy.min(axis=0), r_xy.max(axis=0)
    r_size = float(max((r_hi - r_lo).max(), 1e-12))
    pix = r_size / max(n - 1, 1)
    nxy = tuple(np.maximum(np.ceil((r_hi - r_lo) / pix).astype(int) + 1, 2))
    grid = r_lo                         # texel centres at grid + pix * k
    s_lo, s_hi = source_extent(frame, source)
    s_size = float((s_hi - s_lo).max())
    keep = [i for i, b in enumerate(sub_blockers) if len(b)]
    blockers = [sub_blockers[i].reshape(-1, 3, 3) for i in keep]
    layers = None if layers is None else [layers[i] for i in keep]
    alphas = [None if alpha is None else alpha[i] for i in keep]
    mask = ShadowMask(frame, grid, pix, np.ones(nxy, np.float32))
    if not blockers:
        times.images_s += time.perf_counter() - t0
        return mask, times
    local = [frame.local(b.reshape(-1, 3)).reshape(-1, 3, 3) for b in blockers]
    # Layers: (sub-blocker, plane depth). One plane at the middle of the sub-blocker's depth
    # range, or the planes the caller asks for (a layered sub-blocker, see _blend_layers).
    # A layered sub-blocker also gets one *slab* per plane: the part of it within that plane's
    # depth interval (boundaries half-way between planes), drawn on the plane (see below).
    # Only on a receiver facing the main direction (every point at the mask plane's depth): on a
    # slanted one, a slab deeper than a receiver point lies behind it, and a slab's blur is the
    # mask plane's, not the point's (the Cornell back wall behind the tall block got too dark).
    depth_scale = max(abs(frame.h_r), max(float(np.ptp(lc[..., 2])) for lc in local), 1e-12)
    flat = float(np.ptp(frame.local(recv)[:, 2])) <= 1e-3 * depth_scale
    layer_of, layer_h, layer_tris, layer_slab, layer_alpha = [], [], [], [], []
    for i, lc in enumerate(local):
        hs = None if layers is None or layers[i] is None else np.sort(np.asarray(layers[i], dtype=np.float64))
        if hs is None or len(hs) == 0:
            hs = np.array([0.5 * (lc[..., 2].min() + lc[..., 2].max())])
        layer_of += [i] * len(hs)
        layer_h += list(hs)
        layer_tris += [lc] * len(hs)
        layer_alpha += [alphas[i]] * len(hs)
        layer_slab += [False] * len(hs)
        if len(hs) > 1 and flat:
            cuts = np.concatenate([[-np.inf], 0.5 * (hs[1:] + hs[:-1]), [np.inf]])
            for hj, lo_, hi_ in zip(hs, cuts[:-1], cuts[1:]):
                bounds = [[0.0, 0.0, 1.0, lo_], [0.0, 0.0, -1.0, -hi_]]     # lo <= depth <= hi
                part, part_alpha = clip_blockers(lc, np.array([b for b in bounds if np.isfinite(b[3])]),
                                                 alphas[i])
                if len(part):
                    layer_of.append(i)
                    layer_h.append(hj)
                    layer_tris.append(part)
                    layer_alpha.append(part_alpha)
                    layer_slab.append(True)
    layer_of = np.array(layer_of)
    layer_slab = np.array(layer_slab, dtype=bool)
    h_b = np.array(layer_h)
    if frame.distant:
        t = np.ones(len(h_b))
        k = np.maximum(frame.h_r - h_b, 0.0)     # height above the receiver (x tangent units)
    else:
        h_b = np.clip(h_b, 1e-6 * frame.h_r, frame.h_r)
        t, k = frame.scales(h_b)
    times.sub_blockers = int((~layer_slab).sum())       # planes (the slabs reuse them)
    penumbra = s_size * k / t            # width on the receiver plane
    conv = penumbra >= 0.5 * pix
    centres = [grid[a] + pix * np.arange(nxy[a]) for a in range(2)]
    # Per layer: visibility and the two first-order occlusion moments on the receiver's grid.
    res_vis = [None] * len(h_b)
    res_w = [None] * len(h_b)
    for j in np.nonzero(~conv)[0]:
        # Sharp layers: coverage on the receiver's own grid, scaled into their plane.
        q = frame.onto(layer_tris[j].reshape(-1, 3), h_b[j]).reshape(-1, 3, 2)
        origin = t[j] * (grid - 0.5 * pix)
        res_vis[j] = 1.0 - coverage((q - origin) / (t[j] * pix), nxy, *_alpha_args(frame, layer_tris[j], layer_alpha[j]))
    first_order = False
    if np.any(conv):
        # Source image: m_s texels across the source, so that every layer's penumbra is
        # resolved by m_s of its own texels, the largest at least at texture resolution, and no
        # layer's image exceeds FFT_SIDE_CAP times the texture side.
        p_c = penumbra[conv]
        m_s = int(np.ceil(p_c.max() / pix))
        m_cap = int(np.floor(FFT_SIDE_CAP * n * p_c.min() / r_size))
        m_s = max(1, min(m_s, n, max(m_cap, 1)))
        h_s = s_size / m_s
        m_xy = np.maximum(np.ceil((s_hi - s_lo) / h_s - 1e-9).astype(int), 1)
        sx = s_lo[0] + h_s * (np.arange(m_xy[0]) + 0.5)
        sy = s_lo[1] + h_s * (np.arange(m_xy[1]) + 0.5)
        gx, gy = np.meshgrid(sx, sy, indexing="ij")
        kernels = []
        if source.distant:
            src = disk_image(tuple(m_xy), tuple(-s_lo / h_s), float(np.tan(source.half_angle)) / h_s)
            if not src.sum() > 0:
                src = np.ones(tuple(m_xy))
            kernels.append(src / src.sum())
        else:
            tris, vals = _source_triangles(frame, source)
            if source.value_fn is not None:
                cover = value_image((tris - s_lo) / h_s, np.ones(len(vals)), tuple(m_xy))
                at = _source_plane_points(frame, source, np.stack([gx, gy], axis=-1)).reshape(-1, 3)
                src = cover * np.maximum(np.asarray(source.value_fn(at), dtype=np.float64), 0.0).reshape(cover.shape)
            else:
                src = value_image((tris - s_lo) / h_s, vals, tuple(m_xy))
        if not source.distant and not irradiance_weighted:
            kernels.append(src / src.sum() if src.sum() > 0 else np.ones(tuple(m_xy)) / src.size)
        elif not source.distant:
            pts = _source_plane_points(frame, source, np.stack([gx, gy], axis=-1))
            rc, rn = recv.mean(axis=0), _recv_normal(recv)
            lk = _log_kernel(pts, np.asarray(source.normal, float), rc[None, None, :], rn)
            src = src * np.exp(lk - lk.max())
            if not src.sum() > 0:
                src = np.ones(tuple(m_xy))
            k0 = src / src.sum()
            xbar = np.array([(k0 * gx).sum(), (k0 * gy).sum()])
            kernels += [k0, k0 * (gx - xbar[0]), k0 * (gy - xbar[1])]
            first_order = True
            tang = _source_plane_points(frame, source, np.array([[xbar[0] + 1, xbar[1]], [xbar[0], xbar[1] + 1]]))
            x_pt = _source_plane_points(frame, source, xbar[None])[0]
            mask.source_point, mask.source_normal = x_pt, np.asarray(source.normal, float)
            mask.source_tangents = tang - x_pt
            mask.recv_centre, mask.recv_normal = rc, rn
        sizes, plans = [], []
        for j in np.nonzero(conv)[0]:
            h_j = k[j] * h_s                     # blocker-plane texel
            rho_j = h_j / t[j]                   # that texel on the receiver plane
            n_j = np.ceil((r_hi - r_lo) / rho_j).astype(int) + 2
            sizes.append(tuple(n_j + m_xy - 1))
            plans.append((j, h_j, rho_j, n_j))
        shape = padded_shape(sizes)
        times.images_s += time.perf_counter() - t0
        t1 = time.perf_counter()
        corr = Correlator(kernels, shape)
        times.fft_s += time.perf_counter() - t1
        for (j, h_j, rho_j, n_j), size in zip(plans, sizes):
            t0 = time.perf_counter()
            q0 = t[j] * (r_lo - rho_j)           # blocker-plane coordinate of mask texel 0's centre
            b_origin = q0 + k[j] * s_lo          # lower corner of blocker texel 0
            q = frame.onto(layer_tris[j].reshape(-1, 3), h_b[j]).reshape(-1, 3, 2)
            img = coverage((q - b_origin) / h_j, size, *_alpha_args(frame, layer_tris[j], layer_alpha[j]))
            times.images_s += time.perf_counter() - t0
            t1 = time.perf_counter()
            occl = corr.correlate(img, tuple(n_j))
            times.fft_s += time.perf_counter() - t1
            t0 = time.perf_counter()
            # Mask texel j of the layer sits at receiver coordinate r_lo - rho_j + rho_j * j.
            cx = (centres[0] - (r_lo[0] - rho_j)) / rho_j
            cy = (centres[1] - (r_lo[1] - rho_j)) / rho_j
            res = [_resample(o, cx, cy) for o in occl]
            res_vis[j] = np.clip(1.0 - res[0], 0.0, 1.0)
            if first_order:
                res_w[j] = np.stack(res[1:3])
            times.images_s += time.perf_counter() - t0
        times.ffts = corr.ffts
        times.fft_side = int(max(shape))
    t0 = time.perf_counter()
    if first_order:
        res_w = [np.zeros((2,) + nxy) if r is None else r for r in res_w]
    v0 = np.ones(nxy)
    w = np.zeros((2,) + nxy)
    for i in range(len(local)):
        js = np.nonzero((layer_of == i) & ~layer_slab)[0]
        covered = None
        if len(js) == 1:
            vis, o1 = res_vis[js[0]], res_w[js[0]]
        else:
            vis, o1, covered = _blend_layers(frame, local[i], h_b[js], [res_vis[j] for j in js],
                                             [res_w[j] for j in js], grid, pix, nxy, recv.mean(axis=0),
                                             _recv_normal(recv))
        slabs = np.nonzero((layer_of == i) & layer_slab)[0]
        if len(slabs):
            # Outside the silhouette seen from the source centre, the union of the slabs hides
            # at least as much of the source as any one of them: beside a block standing on the
            # receiver its top hides part of the source from points whose nearest silhouette
            # edge is the foot, where the blend reads a sharp plane. Measured on the Cornell
            # floor against ray-traced visibility in penumbra: mean error 0.086 -> 0.040, bias
            # +0.033 -> -0.025. (Inside the silhouette, next to a block's walls, a flattened
            # slab over-darkens: 0.02-0.14 where 0.26-0.29 of the light is visible.)
            s_vis = np.stack([res_vis[j] for j in slabs])
            pick = np.argmin(s_vis, axis=0)
            s_min = np.take_along_axis(s_vis, pick[None], axis=0)[0]
            darker = s_min < vis
            if covered is not None:
                darker &= ~covered
            if o1 is not None:
                s_w = np.stack([res_w[j] for j in slabs])                # (S,2,nx,ny)
                w_pick = np.stack([np.take_along_axis(s_w[:, a], pick[None], axis=0)[0] for a in range(2)])
                o1 = np.where(darker[None], w_pick, o1)
            vis = np.where(darker, s_min, vis)
        if first_order:
            w = w * vis + (o1 if o1 is not None else 0.0) * v0
        v0 = v0 * vis
    times.images_s += time.perf_counter() - t0
    mask.v = np.clip(v0, 0.0, 1.0).astype(np.float32)
    mask.w = w.astype(np.float32) if first_order else None
    return mask, times


def _alpha_args(frame: Frame, tris_local: np.ndarray, alpha) -> tuple:
    """(alpha, reciprocal corner depths) for :func:`.raster.coverage` of triangles given in the
    frame's coordinates (k,3,3): a perspective projection interpolates 1/h."""
    if alpha is None:
        return None, None
    if frame.distant:
        return alpha, None
    h = np.maximum(tris_local[..., 2], 1e-6 * max(frame.h_r, 1e-12))
    return alpha, 1.0 / h


def _blend_layers(frame: Frame, local: np.ndarray, planes: np.ndarray, vis: list, o1: list,
                  grid: np.ndarray, pix: float, nxy: tuple, recv_centre: np.ndarray,
                  recv_normal: np.ndarray):
    """One sub-blocker drawn on several planes: each texel reads the planes at an *effective*
    depth, interpolated between the two planes around it (linearly in penumbra width). Returns
    the visibility, its first-order moments and the texels the sub-blocker covers as seen from
    the source centre.

    The effective depth is that of the blocker's silhouette edge nearest to the texel (seen from
    the source centre, from a depth image and a distance transform), corrected for the receiver
    point's own depth h_y: a blocker at h_b casts on y the width s (h_y - h_b) / h_b, which the
    mask plane at h_r draws for a plane at 1/h' = 1/h_b + 1/h_r - 1/h_y (a distant light:
    h' = h_b + h_r - h_y). So a leg standing on the floor casts a penumbra that is sharp at its
    foot and widens along its shadow, and a receiver seen at a slant gets the width of its own
    depth at every texel."""
    from scipy.ndimage import distance_transform_edt

    q = frame.onto(local.reshape(-1, 3), frame.h_r).reshape(-1, 3, 2)
    depth = depth_image((q - (grid - 0.5 * pix)) / pix, local[..., 2], nxy)
    covered = np.isfinite(depth)
    if not covered.any():
        return vis[0], o1[0], covered
    inner = covered.copy()
    inner[1:] &= covered[:-1]
    inner[:-1] &= covered[1:]
    inner[:, 1:] &= covered[:, :-1]
    inner[:, :-1] &= covered[:, 1:]
    edge = covered & ~inner
    if not edge.any():
        edge = covered
    idx = distance_transform_edt(~edge, return_distances=False, return_indices=True)
    h_sil = depth[idx[0], idx[1]]
    # Depth of the receiver point behind each texel (along the projection from the source).
    e1, e2, d = frame.axes
    cx = grid[0] + pix * np.arange(nxy[0])
    cy = grid[1] + pix * np.arange(nxy[1])
    gx, gy = np.meshgrid(cx, cy, indexing="ij")
    n = np.asarray(recv_normal, dtype=np.float64)
    rel = float(n @ (np.asarray(recv_centre, dtype=np.float64) - frame.origin))
    if frame.distant:
        den = float(n @ d)
        h_y = (rel - gx * (n @ e1) - gy * (n @ e2)) / den if abs(den) > 1e-9 else np.full(gx.shape, frame.h_r)
        coord = h_sil + frame.h_r - h_y
        key = np.asarray(planes, dtype=np.float64)
    else:
        v_dot = gx * (n @ e1) + gy * (n @ e2) + frame.h_r * (n @ d)
        lam = np.where(np.abs(v_dot) > 1e-12, rel / np.where(np.abs(v_dot) > 1e-12, v_dot, 1.0), 1.0)
        h_y = np.clip(lam * frame.h_r, 1e-6 * frame.h_r, None)
        coord = 1.0 / np.maximum(h_sil, 1e-9) + 1.0 / frame.h_r - 1.0 / h_y
        key = 1.0 / np.asarray(planes, dtype=np.float64)
    order = np.argsort(key)
    kp = key[order]
    pos = np.interp(coord, kp, np.arange(len(kp)))           # fractional plane index per texel
    lo = np.clip(np.floor(pos).astype(np.int64), 0, len(kp) - 1)
    hi = np.minimum(lo + 1, len(kp) - 1)
    f = pos - lo
    v_stack = np.stack([vis[j] for j in order])
    pick = lambda a, i: np.take_along_axis(a, i[None], axis=0)[0]  # noqa: E731
    out_v = (1 - f) * pick(v_stack, lo) + f * pick(v_stack, hi)
    out_w = None
    if o1[0] is not None:
        w_stack = np.stack([o1[j] for j in order])               # (K,2,nx,ny)
        out_w = np.stack([(1 - f) * pick(w_stack[:, a], lo) + f * pick(w_stack[:, a], hi) for a in range(2)])
    return out_v, out_w, covered


def _axis(c: np.ndarray, n: int):
    c = np.clip(c, 0.0, n - 1.0)
    i0 = np.minimum(np.floor(c).astype(np.int64), max(n - 2, 0))
    return i0, np.minimum(i0 + 1, n - 1), c - i0


@njit(cache=True)
def _bilinear_grid(img, x0, x1, fx, y0, y1, fy):
    out = np.empty((len(x0), len(y0)))
    for i in range(len(x0)):
        a, b, f = x0[i], x1[i], fx[i]
        for j in range(len(y0)):
            lo = img[a, y0[j]] * (1.0 - f) + img[b, y0[j]] * f
            hi = img[a, y1[j]] * (1.0 - f) + img[b, y1[j]] * f
            out[i, j] = lo * (1.0 - fy[j]) + hi * fy[j]
    return out


def _resample(img: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """Bilinear samples (len(cx), len(cy)) of ``img`` at the grid cx x cy (texel units,
    clamped at the edges)."""
    x0, x1, fx = _axis(cx, img.shape[0])
    y0, y1, fy = _axis(cy, img.shape[1])
    return _bilinear_grid(img, x0, x1, fx, y0, y1, fy)


def polygon_triangles(polys: np.ndarray, nverts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangles (m,3,3) of polygons (k,4,3) (a quad gives two), and the polygon of each (m,)."""
    quad = np.nonzero(np.asarray(nverts) == 4)[0]
    tris = np.concatenate([polys[:, [0, 1, 2]], polys[quad][:, [0, 2, 3]]])
    return tris, np.concatenate([np.arange(len(polys)), quad])


def _source_triangles(frame: Frame, source: Source) -> tuple[np.ndarray, np.ndarray]:
    """The source's polygons drawn orthographically along d: (k,3,2) triangles and values."""
    tris, owner = polygon_triangles(np.asarray(source.polys, dtype=np.float64), source.nverts)
    xy = frame.local(tris.reshape(-1, 3))[:, :2].reshape(-1, 3, 2)
    return xy, np.asarray(source.values, dtype=np.float64)[owner]

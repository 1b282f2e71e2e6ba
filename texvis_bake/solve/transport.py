"""Indirect light by ray transport between leaf elements (``SolverConfig.indirect = "rays"``).

Every reflecting leaf element casts a fixed, seeded set of cosine-distributed rays (stratified in
direction, jittered over the element); each ray's first hit names the leaf it lands on. One
bounce of light is then

    b'_i = rho_i * (1/K) * sum over i's K rays of B_hit,

the Monte Carlo estimate of rho_i * sum_j F_ij B_j with the rays as the form factors. It cannot
deliver more than a leaf's hemisphere holds (a ray lands once or not at all), so closed rooms of
high reflectance keep their energy without normalisation or clamps, and far-apart clusters
exchange exactly what the rays between them carry. The bounces are summed up to ``max_bounces``
(the references' path depth) or until one adds less than the tolerance; a room whose surfaces
reflect everything (rho = 1 fixtures that trap light) is thus summed as far as the references go,
not to infinity.

The direct light (emitters through the hierarchy's links and convolution textures) is what the
first bounce reflects; the ray transport carries everything after it.

Memory: one int32 per ray that hits a reflecting side (the hit leaf), one int64 offset per leaf.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from ..limits import Budget
from ..prepare.hierarchy import ELEMENT
from ..prepare.raytrace import hemisphere_rays
from .krylov import gmres_cycle
from .solution import locate_one

# Rays are cast and located in chunks of about this many (origins, directions and hits: ~80 B each).
CHUNK_RAYS = 1 << 21


@dataclass
class RayTransport:
    """The fixed ray set: rays cast from ``receivers`` that land on a leaf, grouped by receiver.

    leaves (L,) int64: node ids of every leaf element (rows of the radiosity arrays below).
    receivers (R,) int64: rows of ``leaves`` that cast rays (reflecting leaves).
    offsets (R+1,) int64: rays of receiver k are ``hit_leaf[offsets[k]:offsets[k+1]]``.
    hit_leaf (m,) int32: row in ``leaves`` of the leaf each ray landed on (rays that escape or hit
    a side that does not reflect are not stored: they carry nothing).
    rays_per_leaf: K, rays cast per receiver (a square: side x side strata)."""

    leaves: np.ndarray
    receivers: np.ndarray
    offsets: np.ndarray
    hit_leaf: np.ndarray
    rays_per_leaf: int
    rays_cast: int = 0
    seconds: float = 0.0
    _by_leaf: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def nbytes(self) -> int:
        return int(self.offsets.nbytes + self.hit_leaf.nbytes + self.receivers.nbytes + self.leaves.nbytes)

    def mean_hit_radiosity(self, b_leaf: np.ndarray) -> np.ndarray:
        """(R,3): for each receiver, (1/K) * sum of ``b_leaf`` (L,3) over the leaves its rays hit."""
        return _gather(self.offsets, self.hit_leaf, np.ascontiguousarray(b_leaf, dtype=np.float64),
                       1.0 / self.rays_per_leaf)

    def mean_hit_radiosity_at(self, rows: np.ndarray, b_leaf: np.ndarray) -> np.ndarray:
        """(m,3): :meth:`mean_hit_radiosity` for the receivers ``rows`` (m,) (indices into
        ``receivers``) alone."""
        return _gather_rows(self.offsets, self.hit_leaf, np.ascontiguousarray(b_leaf, dtype=np.float64),
                            1.0 / self.rays_per_leaf, np.ascontiguousarray(rows, dtype=np.int64))

    def receivers_hitting(self, rows: np.ndarray) -> np.ndarray:
        """(m,) int64, sorted: indices into ``receivers`` of those with a ray that lands on one
        of the leaf rows ``rows``. The transpose of the rays is built on the first call."""
        if self._by_leaf is None:
            self._by_leaf = _hits_by_leaf(self.offsets, self.hit_leaf, len(self.leaves))
        start, recv = self._by_leaf
        return _receivers_of(start, recv, np.ascontiguousarray(rows, dtype=np.int64), len(self.receivers))

    def first_bounce_noise(self, first_leaf: np.ndarray, rho_receiver: np.ndarray,
                           radiosity_receiver: np.ndarray, area_receiver: np.ndarray) -> float:
        """The area-weighted mean relative standard error of the first indirect bounce over the
        receivers: ``first_leaf`` (L,) luminance the bounce gathers (the reflected direct light,
        W/m^2), per receiver (R,) its reflectance, radiosity so far and area. At receiver r the
        error is rho_r sqrt(var_r / K) over its K rays (misses gather 0), against its radiosity
        with that bounce."""
        k = self.rays_per_leaf
        s1, s2 = _hit_moments(self.offsets, self.hit_leaf, np.ascontiguousarray(first_leaf, dtype=np.float64))
        mean = s1 / k
        se = rho_receiver * np.sqrt(np.maximum(s2 / k - mean ** 2, 0.0) / k)
        lit = radiosity_receiver + rho_receiver * mean > 0
        if not np.any(lit):
            return 0.0
        rel = se[lit] / (radiosity_receiver + rho_receiver * mean)[lit]
        return float((rel * area_receiver[lit]).sum() / area_receiver[lit].sum())


@njit(cache=True, inline="always")
def _hit_sums(offsets, hit_leaf, b, k):
    """Sums over receiver k's rays of ``b`` (L,3) at the leaf each landed on."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for q in range(offsets[k], offsets[k + 1]):
        j = hit_leaf[q]
        s0 += b[j, 0]
        s1 += b[j, 1]
        s2 += b[j, 2]
    return s0, s1, s2


@njit(parallel=True, cache=True)
def _gather(offsets, hit_leaf, b, inv_k):
    r = offsets.shape[0] - 1
    out = np.zeros((r, 3))
    for k in prange(r):
        s0, s1, s2 = _hit_sums(offsets, hit_leaf, b, k)
        out[k, 0] = s0 * inv_k
        out[k, 1] = s1 * inv_k
        out[k, 2] = s2 * inv_k
    return out


@njit(parallel=True, cache=True)
def _gather_rows(offsets, hit_leaf, b, inv_k, rows):
    """_gather for the receivers ``rows`` (m,) only."""
    out = np.zeros((rows.shape[0], 3))
    for i in prange(rows.shape[0]):
        k = rows[i]
        s0, s1, s2 = _hit_sums(offsets, hit_leaf, b, k)
        out[i, 0] = s0 * inv_k
        out[i, 1] = s1 * inv_k
        out[i, 2] = s2 * inv_k
    return out


@njit(parallel=True, cache=True)
def _bounce_into(offsets, hit_leaf, b, inv_k, receivers, rho_r, out):
    """out[receivers[k]] = rho_r[k] * _gather(...)[k]: one application of A, in place."""
    for k in prange(offsets.shape[0] - 1):
        s0, s1, s2 = _hit_sums(offsets, hit_leaf, b, k)
        i = receivers[k]
        out[i, 0] = rho_r[k, 0] * s0 * inv_k
        out[i, 1] = rho_r[k, 1] * s1 * inv_k
        out[i, 2] = rho_r[k, 2] * s2 * inv_k


@njit(parallel=True, cache=True)
def _weighted_residual_apply(offsets, hit_leaf, s, w, inv_k, receivers, rho_r, v, out):
    """out = (I - A)(s / w) * w in one pass over the rays (GMRES's operator in the weighted
    space); ``v`` (L,3) scratch for s / w."""
    for i in prange(s.shape[0]):
        for ch in range(3):
            v[i, ch] = s[i, ch] / w[i]
            out[i, ch] = s[i, ch]
    for k in prange(offsets.shape[0] - 1):
        s0, s1, s2 = _hit_sums(offsets, hit_leaf, v, k)
        i = receivers[k]
        out[i, 0] -= rho_r[k, 0] * s0 * inv_k * w[i]
        out[i, 1] -= rho_r[k, 1] * s1 * inv_k * w[i]
        out[i, 2] -= rho_r[k, 2] * s2 * inv_k * w[i]


@njit(parallel=True, cache=True)
def _row_abs_max(v):
    """(L,) max over each row of |v| (L,3)."""
    out = np.empty(v.shape[0])
    for i in prange(v.shape[0]):
        out[i] = max(abs(v[i, 0]), abs(v[i, 1]), abs(v[i, 2]))
    return out


@njit(parallel=True, cache=True)
def _power(v, area):
    """sum over rows of (|v0| + |v1| + |v2|) * area."""
    s = 0.0
    for i in prange(v.shape[0]):
        s += (abs(v[i, 0]) + abs(v[i, 1]) + abs(v[i, 2])) * area[i]
    return s


@njit(cache=True)
def _hits_by_leaf(offsets, hit_leaf, n_leaves):
    """The rays' transpose: receivers (indices into ``receivers``) of the rays landing on leaf
    row j are ``recv[start[j]:start[j + 1]]`` (a counting sort)."""
    start = np.zeros(n_leaves + 1, np.int64)
    for q in range(hit_leaf.shape[0]):
        start[hit_leaf[q] + 1] += 1
    for j in range(n_leaves):
        start[j + 1] += start[j]
    fill = start[:-1].copy()
    recv = np.empty(hit_leaf.shape[0], np.int64)
    for k in range(offsets.shape[0] - 1):
        for q in range(offsets[k], offsets[k + 1]):
            j = hit_leaf[q]
            recv[fill[j]] = k
            fill[j] += 1
    return start, recv


@njit(cache=True)
def _receivers_of(start, recv, rows, n_receivers):
    """Sorted receivers (indices into ``receivers``) with a ray landing on a leaf row of
    ``rows``."""
    seen = np.zeros(n_receivers, np.bool_)
    for j in rows:
        for q in range(start[j], start[j + 1]):
            seen[recv[q]] = True
    return np.nonzero(seen)[0]


@njit(parallel=True, cache=True)
def _hit_moments(offsets, hit_leaf, v):
    """(R,) sums of v[hit] and of v[hit]^2 over each receiver's rays."""
    r = offsets.shape[0] - 1
    s1 = np.zeros(r)
    s2 = np.zeros(r)
    for k in prange(r):
        a = 0.0
        b = 0.0
        for q in range(offsets[k], offsets[k + 1]):
            x = v[hit_leaf[q]]
            a += x
            b += x * x
        s1[k] = a
        s2[k] = b
    return s1, s2


def merge_transports(a: RayTransport, b: RayTransport) -> RayTransport:
    """One ray set of the rays of ``a`` and ``b`` (cast from the same receivers with different
    strata): K = K_a + K_b, each receiver's hits those of a then those of b."""
    off = a.offsets + b.offsets
    hit = np.empty(len(a.hit_leaf) + len(b.hit_leaf), dtype=np.int32)
    _interleave(a.offsets, a.hit_leaf, b.offsets, b.hit_leaf, off, hit)
    return RayTransport(a.leaves, a.receivers, off, hit, a.rays_per_leaf + b.rays_per_leaf,
                        a.rays_cast + b.rays_cast, a.seconds + b.seconds)


@njit(parallel=True, cache=True)
def _interleave(off_a, hit_a, off_b, hit_b, off, out):
    for r in prange(off.shape[0] - 1):
        q = off[r]
        for i in range(off_a[r], off_a[r + 1]):
            out[q] = hit_a[i]
            q += 1
        for i in range(off_b[r], off_b[r + 1]):
            out[q] = hit_b[i]
            q += 1


def rays_per_leaf(n_receivers: int, quality_factor: float, requested: int | None) -> int:
    """K as a square side^2: ``requested`` if given, else about 2^22 * f rays in all, between
    64 f (at least 16) and 1024 per leaf."""
    if requested is not None:
        k = int(requested)
    else:
        lo = max(16.0, 64.0 * quality_factor)
        k = int(min(max((1 << 22) * quality_factor / max(n_receivers, 1), lo), 1024))
    side = max(int(math.ceil(math.sqrt(max(k, 1)))), 1)
    return side * side


# Indirect light re-cast with more rays when the first set's first bounce is noisier than this
# (its area-weighted mean relative standard error; SolverConfig.indirect_noise, at medium) ...
NOISY_RAYS = 1 << 24        # ... to at most this x f rays in all (and 1024 per leaf)


def rays_for_noise(k: int, n_receivers: int, noise: float, target: float, quality_factor: float) -> int:
    """Rays per leaf (a square) for a first bounce of relative noise ``noise`` measured with
    ``k`` rays to come to ``target``: k (noise / target)^2, at most NOISY_RAYS x f in all and
    1024 per leaf; ``k`` unless that at least doubles it."""
    if target <= 0 or noise <= target:
        return k
    cap = min(1024.0, NOISY_RAYS * quality_factor / max(n_receivers, 1))
    side = int(math.ceil(math.sqrt(min(k * (noise / target) ** 2, cap))))
    return side * side if side * side >= 2 * k else k


def _cosine_ray_chunks(prepared, nodes: np.ndarray, side: int, rng: np.random.Generator):
    """Cast side^2 cosine rays from each element in ``nodes`` (jittered strata, drawn from
    ``rng``), in chunks of about CHUNK_RAYS: yields (first index into ``nodes``, how many,
    directions (m,3), first hits as RayScene.intersect gives them). Rays of one element are
    consecutive."""
    nd = prepared.hierarchy.nodes
    n = nd.n
    rays = prepared.rays
    k = side * side
    per_chunk = max(1, CHUNK_RAYS // k)
    for c0 in range(0, len(nodes), per_chunk):
        ids = nodes[c0:c0 + per_chunk]
        jitter = rng.random((len(ids), k, 4))
        o, d = hemisphere_rays(nd.verts[:n], nd.nverts[:n], nd.normal[:n], ids, side, jitter, rays.epsilon_m)
        yield c0, len(ids), d, rays.intersect(o, d)


def build_transport(prepared, k: int, seed: int, budget: Budget | None = None,
                    progress=None, stream: int = 0) -> RayTransport:
    """Cast ``k`` rays from every reflecting leaf element of ``prepared.hierarchy`` and record
    the leaf each one lands on (``stream`` picks another set of random numbers for the same
    seed). ``progress(fraction)``, if given, is called after each chunk."""
    t0 = time.perf_counter()
    h = prepared.hierarchy
    nd = h.nodes
    n = nd.n
    scene = prepared.scene
    leaves = np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] == ELEMENT))[0].astype(np.int64)
    row_of = np.full(n, -1, dtype=np.int64)
    row_of[leaves] = np.arange(len(leaves))
    receivers = np.nonzero(nd.rho_max[leaves] > 0)[0].astype(np.int64)
    side = int(round(math.sqrt(k)))
    k = side * side
    tri_normal = scene.triangle_normals()
    pt = h.patches
    rng = np.random.default_rng([int(seed), 0x7A7] + ([int(stream)] if stream else []))
    counts = np.zeros(len(receivers), dtype=np.int64)
    parts = []
    cast = 0
    nn = nd.n_children[:n], nd.first_child[:n], nd.nverts[:n]
    if progress is not None:
        progress(0.0)
    for c0, m, d, (prim, _, u, v) in _cosine_ray_chunks(prepared, leaves[receivers], side, rng):
        cast += len(prim)
        target = np.empty(len(prim), dtype=np.int32)
        _land(prim, u, v, d, tri_normal, row_of, pt.tri_front, pt.tri_back, pt.tri_corner, pt.nverts,
              pt.verts, scene.positions, scene.triangles, h.patch_node, *nn, target)
        keep = np.nonzero(target >= 0)[0]
        # Rays come out grouped by receiver, in order: a count per receiver makes the offsets.
        counts[c0:c0 + m] += np.bincount(keep // k, minlength=m)
        parts.append(target[keep])
        if budget is not None:
            budget.check("tracing indirect light")
        if progress is not None:
            progress((c0 + m) / max(len(receivers), 1))
    offsets = np.zeros(len(receivers) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    hit_leaf = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int32)
    return RayTransport(leaves, receivers, offsets, hit_leaf, k, cast, time.perf_counter() - t0)


@njit(cache=True, parallel=True)
def _land(prim, u, v, d, tri_normal, row_of, tri_front, tri_back, tri_corner, pt_nverts, pt_verts,
          positions, triangles, patch_node, n_children, first_child, nverts, target):
    """Row in the leaf table of the leaf each ray (first hit ``prim``, ``u``, ``v``, direction
    ``d``) lands on, or -1: no hit, or the side it meets does not reflect (a single-sided
    triangle seen from behind absorbs)."""
    for i in prange(prim.shape[0]):
        t = prim[i]
        target[i] = -1
        if t < 0:
            continue
        back = tri_normal[t, 0] * d[i, 0] + tri_normal[t, 1] * d[i, 1] + tri_normal[t, 2] * d[i, 2] > 0
        if (tri_back[t] if back else tri_front[t]) < 0:
            continue
        node, _, _, _ = locate_one(t, 1.0 - u[i] - v[i], u[i], v[i], back, tri_front, tri_back, tri_corner,
                                   pt_nverts, pt_verts, positions, triangles, patch_node, n_children,
                                   first_child, nverts)
        if node >= 0:
            target[i] = row_of[node]


def _rim_inverse_distance(inv: np.ndarray) -> np.ndarray:
    """Probe strata (m, cos rows, azimuth columns) of 1 / hit distance (0: escaped), with each
    escaped stratum beside hits given the largest neighbouring 1/t. An opening's rim (the open
    side of a box, a window's frame) changes the irradiance as fast as a surface at the rim's
    distance does: Ward & Heckbert's translational gradient takes the change between a hit and
    an escaped stratum over the hit's distance, where counting the escape as 1/t = 0 would call
    a leaf beside an opening far from everything."""
    out = inv.copy()
    nb = np.zeros_like(inv)
    nb[:, 1:, :] = inv[:, :-1, :]
    nb[:, :-1, :] = np.maximum(nb[:, :-1, :], inv[:, 1:, :])
    nb = np.maximum(nb, np.roll(inv, 1, axis=2))          # azimuth wraps around
    nb = np.maximum(nb, np.roll(inv, -1, axis=2))
    escaped = inv == 0.0
    out[escaped] = nb[escaped]
    return out


# Probe rays per leaf for the split test (4 x 4 strata) and most rounds of splitting.
PROBE_SIDE = 4
SPLIT_ROUNDS = 8
# Leaves that a contact cuts are split this many levels below area_min (4x finer across).
CONTACT_LEVELS = 2
# In-plane probes from a leaf's centre stop this fraction short of its corners and edge
# midpoints: a contact along the leaf's own edge (a wall's foot on the floor) does not cut it.
CONTACT_REACH = 0.98


def cut_by_contact(prepared, ids: np.ndarray) -> np.ndarray:
    """(k,) bool: whether another surface cuts leaf element ``ids[i]`` - crosses or touches it
    inside its outline (a ceiling meeting a wall below the wall's top, a wall slab standing on a
    floor that runs on under it). Eight segments from the centre to the corners and edge
    midpoints, ``epsilon_m`` above the leaf's plane, are tested for occlusion; one blocked means
    the leaf holds light of two sides of a surface. A leaf's indirect light is one smooth
    field, so such a leaf carries the light of one side (the plenum over a ceiling lit by the
    sky) onto the other (the wall below it). Leaves of alpha cut-outs (foliage cards) are never
    cut: light passes their holes whatever crosses them, and splitting plants' crossing cards
    made most of a living room's cut leaves (62 %), each casting rays through the foliage."""
    nd = prepared.hierarchy.nodes
    rays = prepared.rays
    ids = np.asarray(ids, dtype=np.int64)
    out = np.zeros(len(ids), dtype=bool)
    solid = ~_cutout_patches(prepared)[nd.patch[ids]]
    ids = ids[solid]
    if len(ids) == 0:
        return out
    v = nd.verts[ids]
    nv = nd.nverts[ids]
    c = nd.centre[ids]
    lift = rays.epsilon_m * nd.normal[ids]
    corner = v.copy()
    tri = nv == 3
    corner[tri, 3] = v[tri, 2]                                  # a triangle's third corner twice
    mids = 0.5 * (corner + np.roll(corner, -1, axis=1))
    mids[tri, 2] = 0.5 * (v[tri, 2] + v[tri, 0])
    mids[tri, 3] = mids[tri, 2]
    ends = np.concatenate([corner, mids], axis=1)               # (k,8,3)
    ends = c[:, None, :] + CONTACT_REACH * (ends - c[:, None, :]) + lift[:, None, :]
    start = np.repeat(c + lift, 8, axis=0)
    blocked = rays.occluded(start, ends.reshape(-1, 3))
    out[solid] = blocked.reshape(-1, 8).any(axis=1)
    return out


def _cutout_patches(prepared) -> np.ndarray:
    """(p,) bool: patches on triangles of an alpha cut-out material."""
    pt = prepared.hierarchy.patches
    tri = prepared.scene.tri_cutout()
    out = np.zeros(len(pt), dtype=bool)
    for side in (pt.tri_front, pt.tri_back):
        p = side[tri]
        out[p[p >= 0]] = True
    return out


def split_for_indirect(prepared, alpha: float, area_min_m2: float, seed: int,
                       budget: Budget | None = None) -> dict:
    """Subdivide leaf elements until each is no wider than ``alpha`` times the harmonic mean
    distance to the surfaces around it (Ward's split-sphere bound on how fast irradiance from
    nearby geometry varies: near a concave edge or a contact that distance shrinks, far from
    everything it grows; an opening's rim counts at its distance, see _rim_inverse_distance),
    or until its children would be smaller than ``area_min_m2``; leaves that a contact cuts
    (:func:`cut_by_contact`) go on down to ``area_min_m2 / 4**CONTACT_LEVELS``, so that the
    light of one side reaches no further than such a leaf into the other.
    A leaf's indirect light is one value (smooth-shaded between leaves), so this is what
    resolves the indirect light along edges and contacts. Returns counts per round."""
    h = prepared.hierarchy
    nd = h.nodes
    rng = np.random.default_rng([int(seed), 0x5B1])
    k = PROBE_SIDE * PROBE_SIDE
    n = nd.n
    todo = np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] == ELEMENT) & (nd.rho_max[:n] > 0))[0]
    contact_min = area_min_m2 / 4.0 ** CONTACT_LEVELS
    solid_patch = ~_cutout_patches(prepared)
    split_per_round = []
    contact_per_round = []
    probed = 0
    contact_probes = 0
    for _ in range(SPLIT_ROUNDS + CONTACT_LEVELS):
        todo = todo[nd.area[todo] >= 4.0 * contact_min]
        if len(todo) == 0:
            break
        big = nd.area[todo] >= 4.0 * area_min_m2
        wide = todo[big]
        inv_mean = np.zeros(len(wide))
        for c0, m, _, (prim, t, _, _) in _cosine_ray_chunks(prepared, wide, PROBE_SIDE, rng):
            inv = np.where(prim >= 0, 1.0 / np.maximum(t, 1e-9), 0.0)
            inv = _rim_inverse_distance(inv.reshape(m, PROBE_SIDE, PROBE_SIDE))
            inv_mean[c0:c0 + m] = inv.reshape(m, k).mean(axis=1)
            probed += len(prim)
        width = np.linalg.norm(nd.hi[wide] - nd.lo[wide], axis=1)
        near = wide[width * inv_mean > alpha]          # width > alpha * harmonic mean distance
        cut = todo[cut_by_contact(prepared, todo)]
        contact_probes += 8 * int(np.count_nonzero(solid_patch[nd.patch[todo]]))
        cut = np.setdiff1d(cut, near, assume_unique=True)
        split = np.concatenate([near, cut])
        split_per_round.append(int(len(near)))
        contact_per_round.append(int(len(cut)))
        if len(split) == 0:
            break
        first = h.subdivide(split)
        todo = (first[:, None] + np.arange(4)[None, :]).reshape(-1)
        if budget is not None:
            budget.check("splitting elements for indirect light")
    return {"split_per_round": split_per_round, "contact_split_per_round": contact_per_round,
            "probe_rays": int(probed), "contact_probe_rays": int(contact_probes), "alpha": float(alpha)}


@dataclass
class IndirectResult:
    """Indirect radiosity (L,3) W/m^2 per leaf (rows of ``RayTransport.leaves``) and how it was
    reached: ``bounces`` applications of the whole transport (plain bounces, then Krylov steps),
    of which ``krylov_steps`` GMRES steps, and ``local_steps`` bounces of the few leaves still
    over the tolerance alone; ``residual_w_m2`` the largest change one more bounce would make at
    any leaf; ``converged`` whether that is within the tolerance; ``trapped`` when light does not
    decay (reflectance-1 enclosures), summed to ``max_bounces`` like the references' paths;
    ``trapped_leaves`` / ``trapped_area_m2`` the leaves still over the tolerance at the end."""

    b_leaf: np.ndarray
    bounces: int
    residual_w_m2: float
    seconds: float
    krylov_steps: int = 0
    converged: bool = True
    trapped: bool = False
    decay: float = 0.0
    local_steps: int = 0
    trapped_leaves: int = 0
    trapped_area_m2: float = 0.0

    @property
    def last_bounce_w_m2(self) -> float:
        return self.residual_w_m2


#: Plain bounces before the rest of the series goes to GMRES (a sunlit patch's first bounces
#: are far from the slowly decaying mode that a Krylov space captures in a few steps).
PLAIN_BOUNCES = 6
#: Krylov vectors kept per GMRES cycle (float64, L x 3 each).
KRYLOV_RESTART = 16
#: A power ratio between successive bounces at or above this is light that does not decay.
TRAPPED_DECAY = 0.999
#: Once the rays that land on the leaves still over the tolerance are at most this share of
#: all rays, the rest of the series is summed on those leaves alone (a bounce of them costs
#: their rays, not every ray); above twice it, whole bounces resume.
LOCAL_RAY_SHARE = 1.0 / 16.0


def sum_bounces(tr: RayTransport, rho_leaf: np.ndarray, reflected_leaf: np.ndarray, tol_abs: float,
                max_bounces: int, budget: Budget | None = None, progress=None,
                area_leaf: np.ndarray | None = None) -> IndirectResult:
    """Indirect light at every leaf, x = sum over k >= 1 of A^k r: every bounce after the first
    reflection ``r = reflected_leaf`` (L,3) W/m^2 (the direct light's reflected radiosity),
    A = rho M the ray transport with leaf reflectances ``rho_leaf`` (L,3).

    The sum is kept as a partial sum x and the light not yet passed on, the residual
    q = b - (I - A) x with b = A r (the answer is x + (I - A)^-1 q). The first bounces pass all
    of q on (x += q, q = A q); while the series still moves after ``PLAIN_BOUNCES`` the rest is
    the solution of (I - A) x = b, found by restarted GMRES from the partial sum (each Krylov
    step is one application of A, the cost of a bounce; inner product weighted by ``area_leaf``
    (L,) m^2, i.e. by power). In a room whose light decays slowly (0.97-0.99 of the power per
    bounce) plain bounces leave most of the tail unsummed at 64; GMRES sums it in a few tens of
    steps. A GMRES cycle that does not halve the largest change (light that hardly decays in a
    few places) hands over to plain bounces from its answer. Where only a few leaves are still
    over the tolerance (two reflectance-1 faces a fraction of a millimetre apart, each ray of
    one landing on the other: their light grows by the same amount every bounce) their residual
    alone is passed on, each such step costing only the rays that land on them
    (``LOCAL_RAY_SHARE``; Southwell's relaxation: the rest of the scene gets exactly what they
    pass on). It stops once q changes no leaf by more than ``tol_abs`` W/m^2, or after
    ``max_bounces`` bounces (whole or local). Light that does not decay at all (a closed
    reflectance-1 enclosure: I - A is singular) is summed plainly to ``max_bounces``, as far as
    the references' paths go. ``progress(applications, fraction)``, if given, is called after
    each application; the fraction is how far the residual has fallen on a log scale toward
    ``tol_abs``."""
    t0 = time.perf_counter()
    if len(reflected_leaf) == 0:
        return IndirectResult(np.zeros(reflected_leaf.shape), 0, 0.0, 0.0)
    rho_r = np.ascontiguousarray(rho_leaf[tr.receivers], dtype=np.float64)
    receivers = np.ascontiguousarray(tr.receivers, dtype=np.int64)
    shape = reflected_leaf.shape
    area = np.ones(shape[0]) if area_leaf is None else np.ascontiguousarray(area_leaf, dtype=np.float64)
    ray_counts = np.diff(tr.offsets)
    local_rays_max = LOCAL_RAY_SHARE * max(len(tr.hit_leaf), 1)
    inv_k = 1.0 / tr.rays_per_leaf
    applications = 0
    local = 0

    def bounce(v: np.ndarray) -> np.ndarray:
        nonlocal applications
        out = np.zeros(shape)
        _bounce_into(tr.offsets, tr.hit_leaf, np.ascontiguousarray(v, dtype=np.float64), inv_k, receivers,
                     rho_r, out)
        applications += 1
        return out

    first_resid = None

    def report(resid: float) -> None:
        nonlocal first_resid
        if budget is not None:
            budget.check("summing indirect bounces")
        if progress is not None:
            first_resid = resid if first_resid is None else first_resid
            span = math.log(first_resid / tol_abs) if first_resid > tol_abs > 0 else 0.0
            progress(applications + local,
                     math.log(first_resid / resid) / span if span > 0 and resid > 0 else 0.0)

    def few_over(q_max: np.ndarray):
        """The leaf rows over the tolerance and the receivers whose rays land on them, if
        those rays are few enough for local steps; else None."""
        held = np.nonzero(q_max > tol_abs)[0]
        if len(held) == 0 or len(held) > LOCAL_RAY_SHARE * len(q_max):
            return None
        rows = tr.receivers_hitting(held)
        return (held, rows) if ray_counts[rows].sum() <= local_rays_max else None

    def local_steps(x: np.ndarray, q: np.ndarray, held, limit: int) -> bool:
        """Pass on the residual of the leaf rows ``held`` (with the receivers hitting them)
        alone, in place on x and q, growing the set as their light spreads over the tolerance,
        at most ``limit`` steps; False when the set's rays outgrow twice ``LOCAL_RAY_SHARE``.
        Only the held rows and the receivers' rows change, so only they are looked at."""
        nonlocal local
        held, rows = held
        while local < limit:
            touched = receivers[rows]
            over_t = touched[_row_abs_max(q[touched]) > tol_abs]
            grown = np.setdiff1d(over_t, held, assume_unique=False)
            if len(grown):
                held = np.union1d(held, grown)
                rows = tr.receivers_hitting(held)
                if ray_counts[rows].sum() > 2.0 * local_rays_max:
                    return False
            q_held = q[held]
            if not np.any(_row_abs_max(q_held) > tol_abs) and not len(over_t):
                return True
            report(float(np.abs(q_held).max()))
            passed = np.zeros(shape)
            passed[held] = q_held
            x[held] += q_held
            q[held] = 0.0
            q[receivers[rows]] += rho_r[rows] * tr.mean_hit_radiosity_at(rows, passed)
            local += 1
        return True

    def result(x: np.ndarray, q: np.ndarray, krylov: int, decay: float, trapped: bool) -> IndirectResult:
        # The residual's own bounce is added: x + q = b + A x is one plain step further.
        q_max = _row_abs_max(q)
        resid = float(q_max.max())
        over = q_max > tol_abs
        return IndirectResult(x + q, applications, resid, time.perf_counter() - t0, krylov_steps=krylov,
                              converged=resid <= tol_abs, trapped=trapped or (local > 0 and bool(over.any())),
                              decay=decay, local_steps=local, trapped_leaves=int(over.sum()),
                              trapped_area_m2=float(area[over].sum()))

    x = np.zeros(shape)
    q = bounce(reflected_leaf)                # b = A r, the first bounce
    b_first = q.copy()
    decay = 0.0
    krylov = 0
    mode = "plain"                            # plain -> krylov -> (stalled: plain for good)
    w_flat = np.sqrt(np.maximum(area, 1e-12 * max(float(area.mean()), 1e-300)))
    w = w_flat[:, None]
    scratch = np.empty(shape)
    best = None
    while True:
        q_max = _row_abs_max(q)
        resid = float(q_max.max())
        if mode != "plain" and (best is None or resid < best[0]):
            best = (resid, x.copy(), q.copy())
        if resid <= tol_abs or applications + local >= max_bounces:
            break
        held = few_over(q_max)
        if held is not None:
            if local_steps(x, q, held, max_bounces - applications):
                break
            best = None                       # the set outgrew local steps: whole bounces again
            continue
        report(resid)
        if mode == "plain" and applications >= PLAIN_BOUNCES and decay < TRAPPED_DECAY:
            mode = "krylov"
        if mode != "krylov":
            x += q
            nxt = bounce(q)
            p0, p1 = _power(q, area), _power(nxt, area)
            decay = p1 / p0 if p0 > 0 else 0.0
            q = nxt
            continue
        r = q * w
        beta = float(np.linalg.norm(r))
        m = min(KRYLOV_RESTART, max_bounces - applications - local)
        if not np.isfinite(beta) or beta == 0.0 or m < 1:
            break
        # Reduction of the weighted residual that would bring the largest change within the
        # tolerance if it shrank in proportion; the true residual is measured at each restart.
        goal = 0.5 * tol_abs / resid

        def weighted(v: np.ndarray) -> np.ndarray:          # (I - A) v in the weighted space
            nonlocal applications
            out = np.empty(shape)
            _weighted_residual_apply(tr.offsets, tr.hit_leaf, np.ascontiguousarray(v), w_flat, inv_k, receivers,
                                     rho_r, scratch, out)
            applications += 1
            return out

        step, k = gmres_cycle(weighted, r, beta, m, goal)
        krylov += k
        x = x + step / w
        # b - (I - A) x, measured: one more application.
        q = b_first - x + bounce(x)
        # A cycle that does not halve the largest change is stalling on light that hardly
        # decays (reflectance-1 fixtures): plain bounces from here shrink it steadily.
        if float(_row_abs_max(q).max()) > 0.5 * resid:
            mode = "stalled"
    if best is not None and best[0] < float(_row_abs_max(q).max()):
        x, q = best[1], best[2]
    trapped = mode == "plain" and decay >= TRAPPED_DECAY and float(_row_abs_max(q).max()) > tol_abs
    return result(x, q, krylov, decay, trapped)

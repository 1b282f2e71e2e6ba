"""Blockers of a (receiver, source) pair (seed §6.1.2-6.1.3, Fig. 7; DESIGN.md §4.2).

:func:`select_blockers` is the seed's ``SelectBlockers`` recursion, run per pair as a numba
kernel over the cluster tree with the shaft tests of :mod:`..shaft`: clusters containing the
receiver or the source are opened; a cluster containing neither is returned whole when more than
one of its children meets the shaft, followed when exactly one does, dropped when none does; a
patch meeting the shaft is returned. The same walk bounds the penumbra width from below: per
blocker, the altitude bound ``s (h_r - h_b) / h_b`` (s = a lower bound of the source's width
across the main direction, its projected area over its diameter; h depths from the source
along the main direction), or ``s d_min / d_max`` where the depth ranges overlap; a blocker whose
bound is zero is opened (up to a budget) so that one large cluster does not hide a sharp-enough
answer.

:func:`blocker_triangles` lists the patches of the chosen blockers that meet the shaft and clips
them to the space in front of both the receiver's and the source's planes. Alpha cut-out blockers
keep their scene triangles and texture coordinates (:class:`BlockerAlpha`) through every clip, so
their images are drawn from the alpha texture (:func:`.raster.coverage`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..shaft import _outside, _shaft_lines, cannot_block, emitter_box, own_surface

CLUSTER = 1
MAX_BLOCKERS = 128
_OPEN_BUDGET = 64


@njit(cache=True)
def _depth_range(lo, hi, o, d):
    c = 0.0
    r = 0.0
    for k in range(3):
        c += (0.5 * (lo[k] + hi[k]) - o[k]) * d[k]
        r += 0.5 * (hi[k] - lo[k]) * abs(d[k])
    return c - r, c + r


@njit(cache=True)
def _box_distance(alo, ahi, blo, bhi):
    s = 0.0
    for k in range(3):
        g = max(blo[k] - ahi[k], alo[k] - bhi[k], 0.0)
        s += g * g
    return np.sqrt(s)


@njit(cache=True)
def _box_far(alo, ahi, blo, bhi):
    s = 0.0
    for k in range(3):
        g = max(abs(bhi[k] - alo[k]), abs(ahi[k] - blo[k]))
        s += g * g
    return np.sqrt(s)


@njit(cache=True)
def _bound(x, lo, hi, o, d, hr_lo, hs_hi, s, distant, rlo, rhi, elo, ehi):
    """Lower bound of the penumbra width blocker ``x`` casts on the receiver."""
    hb_lo, hb_hi = _depth_range(lo[x], hi[x], o, d)
    if distant:
        if hb_hi < hr_lo:
            return s * (hr_lo - hb_hi)
        return s * _box_distance(rlo, rhi, lo[x], hi[x])
    if hb_hi < hr_lo and hb_lo > hs_hi and hb_hi > 0.0:
        return s * (hr_lo - hb_hi) / hb_hi
    far = _box_far(elo, ehi, lo[x], hi[x])
    if far <= 0.0:
        return 0.0
    return s * _box_distance(rlo, rhi, lo[x], hi[x]) / far


@njit(cache=True, parallel=True)
def select_blockers(recv, emit, rpoly, rnv, rnormal, rcentre, kind, lo, hi, normal, centre, verts,
                    nverts, area, first_child, n_children, patch_lo, patch_hi, root, dir_direction,
                    dir_half, far, tol):
    """Per pair: blocker node ids (L, MAX_BLOCKERS) (-1 padded), their count (-1: too many) and a
    lower bound on the penumbra width (m) they cast on the receiver (L,). The receiver of pair l
    is the polygon ``rpoly[l, :rnv[l]]`` with normal ``rnormal[l]`` (an element, or the outline
    of a planar cluster)."""
    L = recv.shape[0]
    out = np.full((L, MAX_BLOCKERS), -1, dtype=np.int64)
    count = np.zeros(L, dtype=np.int64)
    pmin = np.full(L, np.inf)
    for li in prange(L):
        stack = np.empty(1024, dtype=np.int64)
        ostack = np.empty(1024, dtype=np.int64)
        lines = np.zeros((12, 5))
        r = recv[li]
        e = emit[li]
        rlo = lo[r]
        rhi = hi[r]
        rc = rcentre[li]
        rn = rnormal[li]
        distant = e < 0
        d = np.zeros(3)
        o = np.zeros(3)
        elo, ehi = emitter_box(e, lo, hi, rlo, rhi, dir_direction, dir_half, far)
        ee = max(e, 0)
        use_e = not distant and kind[ee] != CLUSTER
        if distant:
            j = -e - 1
            for c in range(3):
                d[c] = dir_direction[j, c]
                o[c] = rc[c]
            s = 2.0 * np.tan(dir_half[j])
            e_plo = -1
            e_phi = -1
            hs_hi = -np.inf
        else:
            ln = 0.0
            for c in range(3):
                o[c] = centre[e, c]
                d[c] = rc[c] - o[c]
                ln += d[c] * d[c]
            ln = np.sqrt(ln)
            if ln <= 0.0:
                count[li] = -1
                continue
            for c in range(3):
                d[c] /= ln
            # Source size across the main direction, and its depth range.
            s = 0.0
            hs_hi = -np.inf
            if kind[e] == CLUSTER:
                # A cluster source (a sphere light): its box's depth range and smallest side.
                hs_hi = _depth_range(lo[e], hi[e], o, d)[1]
                s = min(hi[e, 0] - lo[e, 0], hi[e, 1] - lo[e, 1], hi[e, 2] - lo[e, 2])
            for a in range(nverts[e] if kind[e] != CLUSTER else 0):
                hh = 0.0
                for c in range(3):
                    hh += (verts[e, a, c] - o[c]) * d[c]
                hs_hi = max(hs_hi, hh)
                for b in range(a + 1, nverts[e]):
                    q = 0.0
                    dd = 0.0
                    for c in range(3):
                        w = verts[e, a, c] - verts[e, b, c]
                        q += w * w
                        dd += w * d[c]
                    s = max(s, np.sqrt(max(q - dd * dd, 0.0)))
            # A lower bound of the source's width across d: projected area / diameter.
            if kind[e] != CLUSTER:
                cosd = 0.0
                for c in range(3):
                    cosd += normal[e, c] * d[c]
                s = area[e] * abs(cosd) / s if s > 0.0 else 0.0
            e_plo = patch_lo[e]
            e_phi = patch_hi[e]
        hr_lo = np.inf
        for a in range(rnv[li]):
            hh = 0.0
            for c in range(3):
                hh += (rpoly[li, a, c] - o[c]) * d[c]
            hr_lo = min(hr_lo, hh)
        slo = np.minimum(rlo, elo)
        shi = np.maximum(rhi, ehi)
        nl = _shaft_lines(rlo, rhi, elo, ehi, lines)
        r_plo = patch_lo[r]
        r_phi = patch_hi[r]
        top = 1
        stack[0] = root
        nb = 0
        best = np.inf
        budget = _OPEN_BUDGET
        while top > 0:
            top -= 1
            x = stack[top]
            xlo = patch_lo[x]
            xhi = patch_hi[x]
            if own_surface(xlo, xhi, r_plo, r_phi, e_plo, e_phi):
                continue
            if cannot_block(lo[x], hi[x], slo, shi, lines, nl, rc, rn, True, centre[ee], normal[ee], use_e, tol):
                continue
            contains = kind[x] == CLUSTER and ((xlo <= r_plo and r_phi <= xhi) or
                                               (e_plo >= 0 and xlo <= e_plo and e_phi <= xhi))
            if contains:
                for c in range(n_children[x]):
                    if top < stack.shape[0]:
                        stack[top] = first_child[x] + c
                        top += 1
                continue
            chosen = x
            if kind[x] == CLUSTER:
                # Follow a single child meeting the shaft; stop at a cluster where several do.
                while kind[chosen] == CLUSTER:
                    hits = 0
                    last = -1
                    for c in range(n_children[chosen]):
                        y = first_child[chosen] + c
                        if cannot_block(lo[y], hi[y], slo, shi, lines, nl, rc, rn, True, centre[ee], normal[ee],
                                        use_e, tol):
                            continue
                        hits += 1
                        last = y
                    if hits == 1:
                        chosen = last
                    else:
                        if hits == 0:
                            chosen = -1
                        break
            if chosen < 0:
                continue
            if nb >= MAX_BLOCKERS:
                nb = -1
                break
            out[li, nb] = chosen
            nb += 1
            # Penumbra bound, opening clusters whose box gives no useful bound.
            otop = 1
            ostack[0] = chosen
            while otop > 0:
                otop -= 1
                y = ostack[otop]
                bnd = _bound(y, lo, hi, o, d, hr_lo, hs_hi, s, distant, rlo, rhi, elo, ehi)
                if bnd <= 0.0 and kind[y] == CLUSTER and budget > 0 and bnd < best:
                    budget -= 1
                    for c in range(n_children[y]):
                        z = first_child[y] + c
                        if _outside(lo[z], hi[z], slo, shi, lines, nl, tol):
                            continue
                        if otop < ostack.shape[0]:
                            ostack[otop] = z
                            otop += 1
                    continue
                best = min(best, bnd)
        count[li] = nb
        pmin[li] = best
    return out, count, pmin


@njit(cache=True)
def shaft_patches(recv, emit, rnormal, rcentre, nodes, kind, lo, hi, normal, centre, first_child,
                  n_children, patch_lo, patch_hi, dir_direction, dir_half, far, tol):
    """Patch-root node ids below ``nodes`` meeting the shaft of one pair, not behind either end
    (the receiver's plane: ``rcentre``, ``rnormal``)."""
    rlo = lo[recv]
    rhi = hi[recv]
    elo, ehi = emitter_box(emit, lo, hi, rlo, rhi, dir_direction, dir_half, far)
    ee = max(emit, 0)
    use_e = emit >= 0 and kind[ee] != CLUSTER
    slo = np.minimum(rlo, elo)
    shi = np.maximum(rhi, ehi)
    lines = np.zeros((12, 5))
    nl = _shaft_lines(rlo, rhi, elo, ehi, lines)
    res = []
    stack = []
    for x in nodes:
        stack.append(x)
    while len(stack):
        x = stack.pop()
        if cannot_block(lo[x], hi[x], slo, shi, lines, nl, rcentre, rnormal, True, centre[ee], normal[ee], use_e, tol):
            continue
        if kind[x] == CLUSTER:
            for c in range(n_children[x]):
                stack.append(first_child[x] + c)
        else:
            res.append(x)
    out = np.empty(len(res), dtype=np.int64)
    for i in range(len(res)):
        out[i] = res[i]
    return out


@njit(cache=True)
def clip_triangles(tris, planes):
    """Triangles (k,3,3) clipped to the intersection of half-spaces ``n.p >= c`` (planes (m,4):
    n, c), re-triangulated as fans: (k',3,3), and the input triangle of each output (k',)."""
    k = tris.shape[0]
    m = planes.shape[0]
    maxv = 3 + m
    out = np.empty((k * (maxv - 2), 3, 3))
    src = np.empty(k * (maxv - 2), dtype=np.int64)
    cnt = 0
    a = np.empty((maxv, 3))
    b = np.empty((maxv, 3))
    for t in range(k):
        nv = 3
        for i in range(3):
            for c in range(3):
                a[i, c] = tris[t, i, c]
        for p in range(m):
            nb = 0
            for i in range(nv):
                j = (i + 1) % nv
                di = a[i, 0] * planes[p, 0] + a[i, 1] * planes[p, 1] + a[i, 2] * planes[p, 2] - planes[p, 3]
                dj = a[j, 0] * planes[p, 0] + a[j, 1] * planes[p, 1] + a[j, 2] * planes[p, 2] - planes[p, 3]
                if di >= 0.0:
                    for c in range(3):
                        b[nb, c] = a[i, c]
                    nb += 1
                if (di >= 0.0) != (dj >= 0.0):
                    s = di / (di - dj)
                    for c in range(3):
                        b[nb, c] = a[i, c] + s * (a[j, c] - a[i, c])
                    nb += 1
            nv = nb
            for i in range(nv):
                for c in range(3):
                    a[i, c] = b[i, c]
            if nv < 3:
                break
        for i in range(1, nv - 1):
            for c in range(3):
                out[cnt, 0, c] = a[0, c]
                out[cnt, 1, c] = a[i, c]
                out[cnt, 2, c] = a[i + 1, c]
            src[cnt] = t
            cnt += 1
    return out[:cnt], src[:cnt]


@dataclass
class BlockerAlpha:
    """The cut-outs of one sub-blocker's triangles: ``uv`` (m,3,2) float64 ``st`` coordinates of
    each corner, ``mask`` (m,) int32 each triangle's mask in ``masks`` (an
    :class:`~texvis_bake.prepare.raytrace.AlphaMasks`; -1: opaque)."""

    uv: np.ndarray
    mask: np.ndarray
    masks: object

    def take(self, rows: np.ndarray) -> "BlockerAlpha":
        return BlockerAlpha(self.uv[rows], self.mask[rows], self.masks)

    def clipped(self, out: np.ndarray, src: np.ndarray, tris: np.ndarray) -> "BlockerAlpha":
        """The alpha of ``out`` (k',3,3), pieces of ``tris[src]`` (what :func:`clip_triangles`
        returns): each corner's coordinates from its barycentrics in the source triangle."""
        return BlockerAlpha(carry_uv(out, tris[src], self.uv[src]), self.mask[src], self.masks)


def carry_uv(points: np.ndarray, tris: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(k,3,2) coordinates at ``points`` (k,3,3) lying in triangles ``tris`` (k,3,3) whose
    corners carry ``uv`` (k,3,2) (barycentric interpolation; the points are in the planes)."""
    a = tris[:, None, 0]
    e1, e2 = (tris[:, 1] - tris[:, 0])[:, None], (tris[:, 2] - tris[:, 0])[:, None]
    p = points - a
    d11 = (e1 * e1).sum(-1)
    d12 = (e1 * e2).sum(-1)
    d22 = (e2 * e2).sum(-1)
    p1 = (p * e1).sum(-1)
    p2 = (p * e2).sum(-1)
    det = d11 * d22 - d12 * d12
    det = np.where(np.abs(det) > 0, det, 1.0)
    b1 = (d22 * p1 - d12 * p2) / det
    b2 = (d11 * p2 - d12 * p1) / det
    b0 = 1.0 - b1 - b2
    return (b0[..., None] * uv[:, None, 0] + b1[..., None] * uv[:, None, 1] + b2[..., None] * uv[:, None, 2])


def clip_blockers(tris: np.ndarray, planes: np.ndarray, alpha: "BlockerAlpha | None"):
    """:func:`clip_triangles` keeping the cut-outs' coordinates: (triangles, alpha or None)."""
    out, src = clip_triangles(np.ascontiguousarray(tris), np.ascontiguousarray(planes, dtype=np.float64))
    return out, (None if alpha is None else alpha.clipped(out, src, tris))

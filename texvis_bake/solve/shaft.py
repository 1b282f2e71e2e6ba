"""Shaft culling (Haines & Wallace) against the cluster hierarchy, as a numba kernel.

The shaft of a link is the convex hull of the receiver's and the emitter's bounding boxes (for a
directional light: the receiver's box swept toward the light). It is represented as the union
box cut by the supporting lines of the two boxes' projections on the xy, xz and yz planes
(extruded along the third axis) — a conservative superset of the hull. A node whose box lies
outside it cannot block the link.

The tree is walked from the root per link. Nodes inside the receiver's or emitter's own patch
range are skipped (their own surfaces), nodes containing them are descended, and any other patch
whose box meets the shaft is a *blocker candidate*. A link with no candidate is proven fully
visible; the refiner then casts no rays for it or its children (DESIGN.md §6.3).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

CLUSTER = 1


@njit(cache=True)
def _outside(blo, bhi, slo, shi, lines, nlines, tol):
    """True when box (blo, bhi) lies outside the shaft (union box slo/shi + lines)."""
    for c in range(3):
        if bhi[c] < slo[c] - tol or blo[c] > shi[c] + tol:
            return True
    for li in range(nlines):
        a = int(lines[li, 0])
        b = int(lines[li, 1])
        na = lines[li, 2]
        nb = lines[li, 3]
        d = lines[li, 4]
        # Smallest value of na*x_a + nb*x_b over the box's projected rectangle.
        m = min(na * blo[a], na * bhi[a]) + min(nb * blo[b], nb * bhi[b])
        if m > d + tol:
            return True
    return False


@njit(cache=True)
def _shaft_lines(rlo, rhi, elo, ehi, lines):
    """Supporting lines of the 2D hulls of the two boxes' projections; returns their count.

    Each line (a, b, na, nb, d): points with na*x_a + nb*x_b > d are outside the shaft.
    """
    n = 0
    for a, b in ((0, 1), (0, 2), (1, 2)):
        for sa in range(2):
            for sb in range(2):
                # Corresponding corners of the two rectangles.
                pa = rlo[a] if sa == 0 else rhi[a]
                pb = rlo[b] if sb == 0 else rhi[b]
                qa = elo[a] if sa == 0 else ehi[a]
                qb = elo[b] if sb == 0 else ehi[b]
                da = qa - pa
                db = qb - pb
                ln = np.sqrt(da * da + db * db)
                if ln <= 0.0:
                    continue
                # Normal perpendicular to the edge, pointing away from the corner's side.
                na = db / ln
                nb = -da / ln
                oa = (1.0 if sa == 1 else -1.0)
                ob = (1.0 if sb == 1 else -1.0)
                if na * oa + nb * ob < 0.0:
                    na = -na
                    nb = -nb
                d = na * pa + nb * pb
                # A supporting line has both rectangles on its inner side.
                ok = True
                for lo_, hi_ in ((rlo, rhi), (elo, ehi)):
                    mx = max(na * lo_[a], na * hi_[a]) + max(nb * lo_[b], nb * hi_[b])
                    if mx > d + 1e-12 * (abs(d) + 1.0):
                        ok = False
                if not ok:
                    continue
                lines[n, 0] = a
                lines[n, 1] = b
                lines[n, 2] = na
                lines[n, 3] = nb
                lines[n, 4] = d
                n += 1
    return n


@njit(cache=True)
def _behind(blo, bhi, p, n, tol):
    """True when box (blo, bhi) lies entirely on or behind the plane through p with normal n."""
    d = 0.0
    for c in range(3):
        d += (0.5 * (blo[c] + bhi[c]) - p[c]) * n[c] + 0.5 * (bhi[c] - blo[c]) * abs(n[c])
    return d <= tol


@njit(cache=True)
def emitter_box(e, lo, hi, rlo, rhi, dir_direction, dir_half_angle, far):
    """The emitter end of a shaft: the node's box, or (a directional light ``-e-1``) the
    receiver's box moved ``far`` toward the light and grown by the cone's radius there
    (far tan(half-angle)), so that the shaft holds every ray of the cone."""
    elo = np.empty(3)
    ehi = np.empty(3)
    grow = 0.0
    if e < 0:
        grow = far * math.tan(min(dir_half_angle[-e - 1], 1.5))
    for c in range(3):
        if e >= 0:
            elo[c] = lo[e, c]
            ehi[c] = hi[e, c]
        else:
            elo[c] = rlo[c] - dir_direction[-e - 1, c] * far - grow
            ehi[c] = rhi[c] - dir_direction[-e - 1, c] * far + grow
    return elo, ehi


@njit(cache=True)
def own_surface(xlo, xhi, r_plo, r_phi, e_plo, e_phi):
    """Node patch range [xlo, xhi) lies within the receiver's or the emitter's (e_plo < 0: a
    directional emitter has none): the link's own surfaces never block it."""
    return (xlo >= r_plo and xhi <= r_phi) or (e_plo >= 0 and xlo >= e_plo and xhi <= e_phi)


@njit(cache=True)
def cannot_block(blo, bhi, slo, shi, lines, nl, rc, rn, use_r, ec, en, use_e, tol):
    """True when box (blo, bhi) lies outside the shaft, or on or behind the receiver's plane
    (``use_r``) or the emitter's plane (``use_e``): a ray between the ends cannot meet it."""
    if _outside(blo, bhi, slo, shi, lines, nl, tol):
        return True
    if use_r and _behind(blo, bhi, rc, rn, tol):
        return True
    return use_e and _behind(blo, bhi, ec, en, tol)


@njit(cache=True, parallel=True)
def blocker_candidates(recv, emit, kind, lo, hi, normal, centre, first_child, n_children,
                       patch_lo, patch_hi, root, dir_direction, dir_half_angle, far, tol):
    """(L,) bool: some surface other than the link's own may block it.

    Surfaces on or behind an element end's plane are skipped too: a ray leaving the front of a
    planar element cannot meet them."""
    L = recv.shape[0]
    out = np.zeros(L, dtype=np.bool_)
    for li in prange(L):
        r = recv[li]
        e = emit[li]
        rlo = lo[r]
        rhi = hi[r]
        elo, ehi = emitter_box(e, lo, hi, rlo, rhi, dir_direction, dir_half_angle, far)
        e_plo = patch_lo[e] if e >= 0 else -1
        e_phi = patch_hi[e] if e >= 0 else -1
        ee = max(e, 0)
        use_r = kind[r] != CLUSTER
        use_e = e >= 0 and kind[ee] != CLUSTER
        slo = np.minimum(rlo, elo)
        shi = np.maximum(rhi, ehi)
        lines = np.zeros((12, 5))
        nl = _shaft_lines(rlo, rhi, elo, ehi, lines)
        r_plo = patch_lo[r]
        r_phi = patch_hi[r]
        stack = np.empty(256, dtype=np.int64)
        top = 0
        stack[0] = root
        top = 1
        found = False
        while top > 0 and not found:
            top -= 1
            x = stack[top]
            xlo = patch_lo[x]
            xhi = patch_hi[x]
            if own_surface(xlo, xhi, r_plo, r_phi, e_plo, e_phi):
                continue
            if cannot_block(lo[x], hi[x], slo, shi, lines, nl, centre[r], normal[r], use_r, centre[ee],
                            normal[ee], use_e, tol):
                continue
            if kind[x] == CLUSTER:
                fc = first_child[x]
                for c in range(n_children[x]):
                    if top < 256:
                        stack[top] = fc + c
                        top += 1
                    else:
                        found = True  # too deep to check: be conservative
            else:
                found = True
        out[li] = found
    return out

"""Numba kernels of the link oracle (see :mod:`texvis_bake.solve.links` for the maths).

They loop over links in parallel and write into preallocated outputs: numpy expressions of the
same steps spend most of their time building (links x samples x 3) temporaries.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..prepare.raytrace import tangent_frame
from .formfactor import point_polygon

CLUSTER = 1
PI = math.pi


@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def cone_cosine(c, half_angle):
    """Mean of max(cos, 0) over a cone of directions of half-angle ``half_angle`` whose axis
    makes cosine ``c`` with a surface normal, scaled so a cone wholly above the surface gives
    ``c``: the irradiance of a uniform cone over its value facing the surface (E / E_perp),
    exact where the horizon cuts the cone (the clipped-sphere-light formula: Snyder 1996, as
    written in Lagarde & de Rousiers 2014, "Moving Frostbite to PBR", eq. 17)."""
    s2 = math.sin(half_angle) ** 2
    if s2 <= 0.0 or c * c >= s2:
        return max(c, 0.0)
    st = math.sqrt(max(0.0, 1.0 - c * c))
    x = math.sqrt(1.0 / s2 - 1.0)
    y = -x * c / st
    sy = st * math.sqrt(max(0.0, 1.0 - y * y))
    e = (c * math.acos(min(max(y, -1.0), 1.0)) - x * sy) * s2 + math.atan2(sy, x)
    return max(e, 0.0) / (math.pi * s2)


@njit(cache=True)
def cone_cosines(c, half_angle):
    """:func:`cone_cosine` of arrays ``c`` (k,) and ``half_angle`` (k,)."""
    out = np.empty(c.shape[0])
    for i in range(c.shape[0]):
        out[i] = cone_cosine(c[i], half_angle[i])
    return out


@njit(cache=True)
def _facing(lo, hi, patch_normal, patch_area, wx, wy, wz, half_angle):
    """Irradiance fraction of the patches [lo, hi) (a cluster's members) from a distant cone
    toward unit direction w of half-angle ``half_angle``: the area-weighted mean of the clipped
    cone cosine of each patch, exact for any mix of orientations."""
    acc = 0.0
    tot = 0.0
    for p in range(lo, hi):
        c = wx * patch_normal[p, 0] + wy * patch_normal[p, 1] + wz * patch_normal[p, 2]
        acc += patch_area[p] * cone_cosine(c, half_angle)
        tot += patch_area[p]
    return acc / tot if tot > 0.0 else 0.0


@njit(cache=True)
def _sampled_max(r, e, samples, sample_n, area):
    """Largest, over the receiver's samples, transfer to the emitter's samples, each standing
    for a quarter of its area (disk-regularised so that near samples stay finite)."""
    a_k = 0.25 * area[e]
    mx = 0.0
    for i in range(4):
        fi = 0.0
        for j in range(4):
            dx = samples[e, j, 0] - samples[r, i, 0]
            dy = samples[e, j, 1] - samples[r, i, 1]
            dz = samples[e, j, 2] - samples[r, i, 2]
            rr = dx * dx + dy * dy + dz * dz
            if rr <= 0.0:
                continue
            inv = 1.0 / math.sqrt(rr)
            ci = (dx * sample_n[r, i, 0] + dy * sample_n[r, i, 1] + dz * sample_n[r, i, 2]) * inv
            cj = -(dx * sample_n[e, j, 0] + dy * sample_n[e, j, 1] + dz * sample_n[e, j, 2]) * inv
            if ci > 0.0 and cj > 0.0:
                fi += a_k * ci * cj / (PI * rr + a_k)
        mx = max(mx, fi)
    return mx


@njit(cache=True)
def _box_distance2(lo_a, hi_a, lo_b, hi_b):
    s = 0.0
    for c in range(3):
        g = max(0.0, max(lo_a[c] - hi_b[c], lo_b[c] - hi_a[c]))
        s += g * g
    return s


@njit(cache=True)
def _inside_convex(p, verts, nv, n):
    """Point ``p`` (on the polygon's plane) lies inside the convex polygon (normal ``n``)."""
    for k in range(nv):
        a = verts[k]
        b = verts[(k + 1) % nv]
        ex, ey, ez = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        px, py, pz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
        if (ey * pz - ez * py) * n[0] + (ez * px - ex * pz) * n[1] + (ex * py - ey * px) * n[2] < 0.0:
            return False
    return True


@njit(cache=True)
def _box_plane_max(lo, hi, p, n):
    """Largest signed distance of box (lo, hi) to the plane through p with normal n."""
    d = 0.0
    for c in range(3):
        d += (0.5 * (lo[c] + hi[c]) - p[c]) * n[c] + 0.5 * (hi[c] - lo[c]) * abs(n[c])
    return d


@njit(cache=True)
def _fine_mean(r, e, verts, nverts, normal, centre):
    """Mean form factor over receiver r from emitter e by a 4x4 product rule (midpoints of the
    receiver's 16 grandchildren in parameter space, Jacobian-weighted; Duffy map on triangles)."""
    v = verts[r]
    tot = 0.0
    wsum = 0.0
    y = np.empty(3)
    for i in range(4):
        for j in range(4):
            u = (i + 0.5) / 4.0
            w = (j + 0.5) / 4.0
            if nverts[r] == 4:
                for c in range(3):
                    y[c] = ((1 - u) * (1 - w) * v[0, c] + u * (1 - w) * v[1, c]
                            + u * w * v[2, c] + (1 - u) * w * v[3, c])
                dux = (1 - w) * (v[1, 0] - v[0, 0]) + w * (v[2, 0] - v[3, 0])
                duy = (1 - w) * (v[1, 1] - v[0, 1]) + w * (v[2, 1] - v[3, 1])
                duz = (1 - w) * (v[1, 2] - v[0, 2]) + w * (v[2, 2] - v[3, 2])
                dwx = (1 - u) * (v[3, 0] - v[0, 0]) + u * (v[2, 0] - v[1, 0])
                dwy = (1 - u) * (v[3, 1] - v[0, 1]) + u * (v[2, 1] - v[1, 1])
                dwz = (1 - u) * (v[3, 2] - v[0, 2]) + u * (v[2, 2] - v[1, 2])
                cx = duy * dwz - duz * dwy
                cy = duz * dwx - dux * dwz
                cz = dux * dwy - duy * dwx
                wt = math.sqrt(cx * cx + cy * cy + cz * cz)
            else:
                for c in range(3):
                    y[c] = v[0, c] + u * (v[1, c] - v[0, c]) + u * w * (v[2, c] - v[1, c])
                wt = u
            f = 0.0
            if _dot(y - centre[e], normal[e]) > 0.0:
                f = point_polygon(y, normal[r], verts[e], nverts[e])
            tot += wt * f
            wsum += wt
    return tot / wsum if wsum > 0.0 else 0.0


@njit(cache=True, parallel=True)
def geometric_terms(recv, emit, kind, verts, nverts, normal, centre, lo, hi, area, samples,
                    sample_n, sample_w, sample_cover, patch_lo, patch_hi, patch_normal, patch_area,
                    emit_samples, emit_sample_n,
                    emit_sample_a, node_object, dir_direction, dir_half_angle, tol, corners, tri_residual):
    """(F, F_dev, F_hi, shape, curved) per link; F_hi == 0 means no transfer is possible.

    ``shape`` (L,4): the form factor at each receiver sample over the link's F (weighted mean 1),
    i.e. how the link's irradiance varies over the receiver (1 for clusters). ``F_dev``: how far
    the field interpolated from the samples can be from the true form factor: the largest
    deviation at the receiver's corners (bilinear/linear extrapolation, ``corners``) and, for
    triangles, at the samples themselves (``tri_residual`` of the linear fit). For links touching
    a cluster F_dev = F_hi (the estimate may be anything between 0 and the bound)."""
    L = recv.shape[0]
    f = np.zeros(L)
    f_dev = np.zeros(L)
    f_hi = np.zeros(L)
    shape = np.ones((L, 4), dtype=np.float32)
    curved = np.zeros(L, dtype=np.bool_)
    for li in prange(L):
        r = recv[li]
        e = emit[li]
        rc = kind[r] == CLUSTER
        if e < 0:
            d = dir_direction[-e - 1]
            if rc:
                # The members' mean response to the light (their area facing it).
                est = _facing(patch_lo[r], patch_hi[r], patch_normal, patch_area, -d[0], -d[1], -d[2],
                              dir_half_angle[-e - 1])
                f[li] = est
                f_dev[li] = min(1.0, 2.0 * est)
                f_hi[li] = min(1.0, 2.0 * est)
            else:
                c = cone_cosine(-_dot(normal[r], d), dir_half_angle[-e - 1])
                f[li] = c
                f_hi[li] = c
            continue
        ec = kind[e] == CLUSTER
        if not rc and not ec:
            # Cull when either polygon lies entirely on or behind the other's plane.
            front_e = -1e300
            for k in range(nverts[e]):
                front_e = max(front_e, _dot(verts[e, k] - centre[r], normal[r]))
            front_r = -1e300
            for k in range(nverts[r]):
                front_r = max(front_r, _dot(verts[r, k] - centre[e], normal[e]))
            if front_e <= tol or front_r <= tol:
                continue
            est = 0.0
            mx = 0.0
            fk = np.zeros(4)
            for k in range(4):
                y = samples[r, k]
                v = 0.0
                if _dot(y - centre[e], normal[e]) > 0.0:
                    v = point_polygon(y, sample_n[r, k], verts[e], nverts[e])
                fk[k] = v
                est += sample_w[r, k] * v
                mx = max(mx, v)
            if est > 0.0:
                for k in range(4):
                    shape[li, k] = fk[k] / est
            t = 0 if nverts[r] == 4 else 1
            dev = 0.0
            for k in range(nverts[r]):
                # Just inside the corner: exactly on an adjacent emitter's plane the form factor
                # jumps to zero, which says nothing about the receiver's field.
                y = verts[r, k] + 1e-3 * (centre[r] - verts[r, k])
                v = 0.0
                if _dot(y - centre[e], normal[e]) > 0.0:
                    v = point_polygon(y, normal[r], verts[e], nverts[e])
                mx = max(mx, v)
                ext = 0.0
                for j in range(4):
                    ext += corners[t, k, j] * fk[j]
                dev = max(dev, abs(v - max(ext, 0.0)))
            # The point form factor peaks below the emitter: where the emitter's centre and
            # corners project onto the receiver inside it, it is evaluated too, and where the
            # samples and corners saw less than a quarter of that peak they missed it and the
            # peak is the bound (a lamp 1 mm under a 4 m ceiling element lies between all the
            # samples, which see it edge-on: their maximum, 1e-7, would accept the pair at the
            # top level and spread the lamp's light over the whole ceiling). A peak within 4x
            # of the samples leaves the bound - and which side the refiner splits - as it was.
            peak = 0.0
            for k in range(nverts[e] + 1):
                q = centre[e] if k == nverts[e] else 0.999 * verts[e, k] + 0.001 * centre[e]
                off = _dot(q - centre[r], normal[r])
                y = q - off * normal[r]
                if off <= 0.0 or not _inside_convex(y, verts[r], nverts[r], normal[r]):
                    continue
                if _dot(y - centre[e], normal[e]) > 0.0:
                    peak = max(peak, point_polygon(y, normal[r], verts[e], nverts[e]))
            if peak > 4.0 * mx:
                mx = peak
            if t == 1:
                for k in range(4):
                    res = 0.0
                    for j in range(4):
                        res += tri_residual[k, j] * fk[j]
                    dev = max(dev, abs(res))
            if dev > 0.05 * est:
                # A curved field: flag the link for a finer rule for its mean, applied to the
                # links that are accepted (refine_means).
                curved[li] = True
            f[li] = est
            f_dev[li] = min(dev, mx)
            f_hi[li] = mx
            continue
        # Links touching a cluster. A cluster receives with the fraction of its area facing the
        # incoming direction (its projected area per direction bin, see prepare.directions):
        # exact for flat clusters, right on average for any mix of orientations.
        if not rc and _box_plane_max(lo[e], hi[e], centre[r], normal[r]) <= 0.0:
            continue
        if not ec and _box_plane_max(lo[r], hi[r], centre[e], normal[e]) <= 0.0:
            continue
        d2 = _box_distance2(lo[r], hi[r], lo[e], hi[e])
        a_s = area[e]
        bound = 1.0 if d2 <= 0.0 else min(1.0, a_s / (PI * d2))
        # The emitter as four point sources at its emission samples (a cluster: its power
        # samples, each a quarter of its power; an element: its children), each with its own
        # normal and regularised by the size of the surface it stands for.
        wk = 0.25 * a_s if ec else 0.0
        est = 0.0
        mx = 0.0
        if rc:
            # Averaged over the cluster's four surface samples (member points with their own
            # normals): a sample of the members' mean irradiance; the centre alone would
            # under-estimate a large cluster (1/r^2 is convex).
            for k in range(4):
                fi = 0.0
                if ec:
                    for j in range(4):
                        dv = emit_samples[e, j] - samples[r, k]
                        rr = _dot(dv, dv)
                        inv = 1.0 / math.sqrt(max(rr, 1e-300))
                        ce = max(0.0, -_dot(emit_sample_n[e, j], dv) * inv)
                        # The receiving member's own normal: a sample of the members' response.
                        cr = max(0.0, _dot(sample_n[r, k], dv) * inv)
                        fi += wk * ce * cr / (PI * rr + emit_sample_a[e, j])
                else:
                    # An element emitter: its exact form factor at the sample, a member surface
                    # point with its own normal (a sample of the members' mean irradiance).
                    if _dot(samples[r, k] - centre[e], normal[e]) > 0.0:
                        fi = point_polygon(samples[r, k], sample_n[r, k], verts[e], nverts[e])
                # The samples stand for the members that can receive (sample_cover of the area).
                est += 0.25 * sample_cover[r] * fi
                mx = max(mx, fi)
        else:
            fk = np.zeros(4)
            for k in range(4):
                fi = 0.0
                for j in range(4):
                    dv = emit_samples[e, j] - samples[r, k]
                    rr = _dot(dv, dv)
                    inv = 1.0 / math.sqrt(max(rr, 1e-300))
                    ce = max(0.0, -_dot(emit_sample_n[e, j], dv) * inv)
                    cr = max(0.0, _dot(normal[r], dv) * inv)
                    w = wk if ec else emit_sample_a[e, j]
                    fi += w * ce * cr / (PI * rr + emit_sample_a[e, j])
                fk[k] = fi
                est += sample_w[r, k] * fi
                mx = max(mx, fi)
            if est > 0.0:
                for k in range(4):
                    shape[li, k] = fk[k] / est
        # Separated boxes: the rigorous bound A_S / (pi d_min^2). Touching or overlapping boxes,
        # where that bound says nothing, are split (contact: where transfer is strongest) -
        # except two pieces of one connected object (a dense mesh touches itself everywhere):
        # there twice the largest of the estimate and the sampled point-to-point transfer between
        # the two ends' surface samples (their normals tell whether neighbouring pieces of one
        # smooth surface can see each other at all).
        if d2 > 0.0:
            hi_est = bound
        elif node_object[r] >= 0 and node_object[r] == node_object[e]:
            hi_est = min(1.0, 2.0 * max(mx, _sampled_max(r, e, samples, sample_n, area)))
        else:
            hi_est = 1.0
        f[li] = min(est, bound)
        f_dev[li] = hi_est
        f_hi[li] = hi_est
    return f, f_dev, f_hi, shape, curved


@njit(cache=True)
def cone_direction(d0, d1, d2, t1x, t1y, t1z, t2x, t2y, t2z, ring, n_rays, half_angle, phase):
    """Unit direction of ray ``ring`` of ``n_rays`` stratified over the cone of ``half_angle``
    around (d0, d1, d2) (equal-area rings, the turn ``phase``), in the frame (t1, t2, d)."""
    ct = 1.0 - (ring + 0.5) / n_rays * (1.0 - math.cos(half_angle))
    st = math.sqrt(max(0.0, 1.0 - ct * ct))
    px, py = st * math.cos(phase), st * math.sin(phase)
    return ct * d0 + px * t1x + py * t2x, ct * d1 + px * t1y + py * t2y, ct * d2 + px * t1z + py * t2z


@njit(cache=True, parallel=True)
def build_rays(recv, emit, samples, sample_n, emit_samples, emit_sample_n, dir_direction,
               dir_half_angle, n_rays, eps, far):
    """Ray end points for ``n_rays`` rays per link, their applicability, transfer kernel and
    the emitter sample each ray aims at (see links.visibility)."""
    L = recv.shape[0]
    n = L * n_rays
    origins = np.empty((n, 3))
    targets = np.empty((n, 3))
    applicable = np.zeros(n, dtype=np.bool_)
    kern = np.zeros(n)
    es = np.zeros(n, dtype=np.int64)
    for li in prange(L):
        r = recv[li]
        e = emit[li]
        off = (r * 7 + (e if e >= 0 else -e) * 13) % 4
        for k in range(n_rays):
            i = li * n_rays + k
            rs = k % 4
            ek = (k + k // 4 + off) % 4
            es[i] = ek
            rn = sample_n[r, rs]
            for c in range(3):
                origins[i, c] = samples[r, rs, c] + eps * rn[c]
            if e >= 0:
                en = emit_sample_n[e, ek]
                for c in range(3):
                    targets[i, c] = emit_samples[e, ek, c] + eps * en[c]
                dx = targets[i, 0] - origins[i, 0]
                dy = targets[i, 1] - origins[i, 1]
                dz = targets[i, 2] - origins[i, 2]
                cr = dx * rn[0] + dy * rn[1] + dz * rn[2]
                ce = -(dx * en[0] + dy * en[1] + dz * en[2])
                if cr > 0.0 and ce > 0.0:
                    applicable[i] = True
                    d2 = max(dx * dx + dy * dy + dz * dz, 1e-300)
                    kern[i] = cr * ce / (d2 * d2)
            else:
                j = -e - 1
                d0, d1, d2_ = -dir_direction[j, 0], -dir_direction[j, 1], -dir_direction[j, 2]
                t1x, t1y, t1z, t2x, t2y, t2z = tangent_frame(d0, d1, d2_)
                # Stratified over the cone's solid angle (equal-area rings, golden-angle turns
                # from a per-link start): n_rays rays cover the whole cone, not its middle.
                ph = (k * 2.399963229728653 + ((r * 2654435761 + j * 40503) % 4096) * (2 * PI / 4096))
                wx, wy, wz = cone_direction(d0, d1, d2_, t1x, t1y, t1z, t2x, t2y, t2z, (k + r * 5 + j * 3) % n_rays,
                                            n_rays, dir_half_angle[j], ph)
                targets[i, 0] = origins[i, 0] + wx * far
                targets[i, 1] = origins[i, 1] + wy * far
                targets[i, 2] = origins[i, 2] + wz * far
                cr = wx * rn[0] + wy * rn[1] + wz * rn[2]
                if cr > 0.0:
                    applicable[i] = True
                    kern[i] = cr
    return origins, targets, applicable, kern, es


@njit(cache=True, parallel=True)
def reduce_visibility(blocked, applicable, kern, es, n_rays):
    """Per link: kernel-weighted visible fraction V, state (0 none, 1 partial, 2 full) and the
    visible-kernel weights of the 4 emitter samples (sum 1). V = -1 where no ray applies (no
    receiver sample faces the emitter): the samples say nothing about the members that do."""
    L = blocked.shape[0] // n_rays
    v = np.ones(L)
    state = np.full(L, 1, dtype=np.int8)
    ew = np.full((L, 4), 0.25, dtype=np.float32)
    for li in prange(L):
        ksum = 0.0
        kclear = 0.0
        napp = 0
        nclear = 0
        w = np.zeros(4)
        for k in range(n_rays):
            i = li * n_rays + k
            if applicable[i]:
                napp += 1
                ksum += kern[i]
                if not blocked[i]:
                    nclear += 1
                    kclear += kern[i]
                    w[es[i]] += kern[i]
        if ksum > 0.0:
            v[li] = kclear / ksum
        elif napp > 0:
            v[li] = nclear / napp
        else:
            v[li] = -1.0
        if napp > 0:
            if nclear == 0:
                state[li] = 0
            elif nclear == napp:
                state[li] = 2
        tot = w[0] + w[1] + w[2] + w[3]
        if tot > 0.0:
            for c in range(4):
                ew[li, c] = w[c] / tot
    return v, state, ew



@njit(cache=True, parallel=True)
def source_terms(emit, recv, b_src, b_rng, e_dir, kind, lo, hi, centre):
    """Per link: the emitter's radiosity (largest channel) and its spread (see Refiner._source)."""
    L = emit.shape[0]
    b = np.zeros(L)
    rng = np.zeros(L)
    for li in prange(L):
        e = emit[li]
        if e < 0:
            b[li] = e_dir[-e - 1]
            continue
        b[li] = b_src[e]
        g = b_rng[e]
        if kind[e] == CLUSTER and recv.shape[0] > 0:
            r = recv[li]
            s2 = 0.0
            d2 = 0.0
            for c in range(3):
                s2 += (hi[e, c] - lo[e, c]) ** 2
                d2 += (centre[e, c] - centre[r, c]) ** 2
            g *= min(1.0, s2 / max(d2, 1e-300))
        rng[li] = g
    return b, rng


@njit(cache=True, parallel=True)
def refine_means(recv, emit, verts, nverts, normal, centre):
    """Mean form factor of element<-element links by the 4x4 rule (see _fine_mean)."""
    L = recv.shape[0]
    out = np.zeros(L)
    for li in prange(L):
        out[li] = _fine_mean(recv[li], emit[li], verts, nverts, normal, centre)
    return out


@njit(cache=True, parallel=True)
def build_cluster_distant_rays(recv, light, patch_lo, patch_hi, verts, nverts, normal, area, dir_direction,
                               dir_half_angle, n_rays, eps, far):
    """Rays of links from directional lights ``light`` (L,) to clusters ``recv`` (L,): ``n_rays``
    per link from points of the cluster's member patches drawn in proportion to area x cos
    toward the light (systematic sampling of that measure, a hashed point in each patch drawn)
    to directions stratified over the light's cone. Their unblocked share estimates the
    cos-weighted mean visibility the cluster's members receive the light with, which is what
    the push to the members by their normals spends. (origins, targets, applicable (L*n,);
    False for every ray of a link none of whose members faces the light)."""
    L = recv.shape[0]
    n = L * n_rays
    origins = np.empty((n, 3))
    targets = np.empty((n, 3))
    applicable = np.zeros(n, dtype=np.bool_)
    for li in prange(L):
        r = recv[li]
        j = light[li]
        d0, d1, d2 = -dir_direction[j, 0], -dir_direction[j, 1], -dir_direction[j, 2]
        lo, hi = patch_lo[r], patch_hi[r]
        total = 0.0
        for p in range(lo, hi):
            c = normal[p, 0] * d0 + normal[p, 1] * d1 + normal[p, 2] * d2
            if c > 0.0:
                total += area[p] * c
        if total <= 0.0:
            continue
        t1x, t1y, t1z, t2x, t2y, t2z = tangent_frame(d0, d1, d2)
        h = (r * 2654435761 + j * 40503) % 1000003
        start = (h % 9973) / 9973.0
        acc = 0.0
        p = lo
        for k in range(n_rays):
            target = (k + start) / n_rays * total
            while p < hi - 1:
                c = normal[p, 0] * d0 + normal[p, 1] * d1 + normal[p, 2] * d2
                w = area[p] * c if c > 0.0 else 0.0
                if acc + w >= target and w > 0.0:
                    break
                acc += w
                p += 1
            # A hashed point of patch p (uniform over its triangle, or the quad's two halves).
            u1 = ((h + k * 7919) % 10007) / 10007.0
            u2 = ((h * 3 + k * 104729) % 10009) / 10009.0
            v0 = verts[p, 0]
            if nverts[p] == 4 and u1 >= 0.5:
                va, vb = verts[p, 2], verts[p, 3]
                u1 = 2.0 * u1 - 1.0
            else:
                va, vb = verts[p, 1], verts[p, 2]
                u1 = 2.0 * u1 if nverts[p] == 4 else u1
            su = math.sqrt(u1)
            a, b = 1.0 - su, su * (1.0 - u2)
            i = li * n_rays + k
            for c3 in range(3):
                origins[i, c3] = (a * v0[c3] + b * va[c3] + (1.0 - a - b) * vb[c3]) + eps * normal[p, c3]
            ph = k * 2.399963229728653 + (h % 4096) * (2 * PI / 4096)
            wx, wy, wz = cone_direction(d0, d1, d2, t1x, t1y, t1z, t2x, t2y, t2z, (k * 5 + h) % n_rays, n_rays,
                                        dir_half_angle[j], ph)
            targets[i, 0] = origins[i, 0] + wx * far
            targets[i, 1] = origins[i, 1] + wy * far
            targets[i, 2] = origins[i, 2] + wz * far
            applicable[i] = wx * normal[p, 0] + wy * normal[p, 1] + wz * normal[p, 2] > 0.0
    return origins, targets, applicable

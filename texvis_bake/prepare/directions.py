"""Directional resolution of clusters: 26 fixed directions and each cluster's projected area.

A cluster's members face many ways, so the irradiance a cluster link brings cannot be one number
for all of them. Clusters keep irradiance per direction bin instead, and the fraction of their
area facing each direction, ``P_d = mean over members of max(0, n . w_d)`` (area-weighted).
"""
from __future__ import annotations

import itertools

import numpy as np
from numba import njit, prange

DIRS = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)], dtype=np.float64)
DIRS /= np.linalg.norm(DIRS, axis=1, keepdims=True)
N_DIRS = len(DIRS)
SHARPNESS = 8.0   # bin weights max(0, w . w_d)^8: about the three or four nearest bins


def projected_area(patch_lo: np.ndarray, patch_hi: np.ndarray, normal: np.ndarray,
                   area: np.ndarray) -> np.ndarray:
    """(k,26): area-weighted mean of max(0, n . w_d) over the patches [lo, hi) of each node."""
    facing = np.maximum(normal @ DIRS.T, 0.0) * area[:, None]       # (p,26)
    out = np.empty((len(patch_lo), N_DIRS))
    _range_means(facing, np.ascontiguousarray(area, dtype=np.float64), np.asarray(patch_lo, np.int64),
                 np.asarray(patch_hi, np.int64), out)
    return out


@njit(cache=True)
def _range_means(facing, area, lo, hi, out):
    """out[r] = sum(facing[lo:hi]) / sum(area[lo:hi]) by differences of running sums (the
    running sums in place of ``facing``)."""
    p = facing.shape[0]
    cum_a = np.zeros(p + 1)
    for i in range(p):
        cum_a[i + 1] = cum_a[i] + area[i]
        if i:
            for d in range(facing.shape[1]):
                facing[i, d] += facing[i - 1, d]
    for r in range(lo.shape[0]):
        tot = max(cum_a[hi[r]] - cum_a[lo[r]], 1e-300)
        for d in range(facing.shape[1]):
            a = facing[hi[r] - 1, d] if hi[r] > 0 else 0.0
            b = facing[lo[r] - 1, d] if lo[r] > 0 else 0.0
            out[r, d] = (a - b) / tot


@njit(cache=True)
def bin_weights(wx, wy, wz, dirs, out):
    """Smooth weights (sum 1) of the bins around unit direction w, written into ``out``."""
    tot = 0.0
    for d in range(dirs.shape[0]):
        c = wx * dirs[d, 0] + wy * dirs[d, 1] + wz * dirs[d, 2]
        v = 0.0
        if c > 0.0:
            c2 = c * c
            c4 = c2 * c2
            v = c4 * c4
        out[d] = v
        tot += v
    for d in range(dirs.shape[0]):
        out[d] /= tot


@njit(cache=True, parallel=True)
def link_bins(recv, emit, kind, centre, dir_vec, projected, dirs):
    """For links into clusters: the 4 direction bins their irradiance goes to and the weight
    of each, already divided by the cluster's facing fraction (so that sum_d I_d P_d is the
    link's transfer). Bins of other links are -1."""
    L = recv.shape[0]
    bins = np.full((L, 4), -1, dtype=np.int8)
    wts = np.zeros((L, 4), dtype=np.float32)
    for li in prange(L):
        wb = np.zeros(dirs.shape[0])
        r = recv[li]
        if kind[r] != 1:
            continue
        e = emit[li]
        if e >= 0:
            wx = centre[e, 0] - centre[r, 0]
            wy = centre[e, 1] - centre[r, 1]
            wz = centre[e, 2] - centre[r, 2]
        else:
            wx = -dir_vec[-e - 1, 0]
            wy = -dir_vec[-e - 1, 1]
            wz = -dir_vec[-e - 1, 2]
        ln = np.sqrt(wx * wx + wy * wy + wz * wz)
        if ln <= 0.0:
            continue
        bin_weights(wx / ln, wy / ln, wz / ln, dirs, wb)
        # Keep the four heaviest bins (over 90% of the kernel's weight), renormalised.
        top = np.full(4, -1, dtype=np.int64)
        for d in range(dirs.shape[0]):
            v = wb[d]
            if v <= 0.0:
                continue
            for k in range(4):
                if top[k] < 0 or v > wb[top[k]]:
                    for m in range(3, k, -1):
                        top[m] = top[m - 1]
                    top[k] = d
                    break
        tot = 0.0
        den = 0.0
        for k in range(4):
            if top[k] >= 0:
                tot += wb[top[k]]
        for k in range(4):
            if top[k] >= 0:
                den += wb[top[k]] / tot * projected[r, top[k]]
        if den <= 0.0:
            continue
        for k in range(4):
            if top[k] >= 0:
                bins[li, k] = top[k]
                wts[li, k] = wb[top[k]] / tot / den
    return bins, wts

"""Convolution links: masks against known visibility, and the decisions the solver makes."""
from __future__ import annotations


import numpy as np
import pytest

from texvis_bake.solve.convolution.mask import Source, make_frame, shadow_mask


def _square(cx, cy, half, z):
    return np.array([[cx - half, cy - half, z], [cx + half, cy - half, z], [cx + half, cy + half, z],
                     [cx - half, cy + half, z]], dtype=float)


def _tris(q):
    return np.stack([q[[0, 1, 2]], q[[0, 2, 3]]])


A, B, ZS, ZB = 0.15, 0.2, 1.0, 0.4   # source half-size, blocker half-size, altitudes (receiver at 0)
SOURCE = Source(polys=_square(0, 0, A, ZS)[None], nverts=np.array([4]), values=np.array([1.0]),
                centre=np.array([0, 0, ZS]), normal=np.array([0, 0, -1.0]))
RECV = _square(0, 0, 0.5, 0.0)
BLOCKER = _square(0.05, 0.0, B, ZB)


def _visibility(y, weighted, m=400, blockers=((0.05, 0.0, B, ZB),)):
    """Visibility of the source from floor points (k,3) by quadrature over the source, each
    square blocker (cx, cy, half, z) tested exactly: area fraction or kernel-weighted (what
    rays weighted like the form factor give). Also returns each blocker's occluded fraction."""
    c = (np.arange(m) + 0.5) / m * 2 * A - A
    sx, sy = np.meshgrid(c, c, indexing="ij")
    x = np.stack([sx.ravel(), sy.ravel(), np.full(m * m, ZS)], axis=1)
    out, parts = [], []
    for p in y:
        d = x - p
        w = (d[:, 2] ** 2 / (d ** 2).sum(1) ** 2) if weighted else np.ones(len(d))
        any_b = np.zeros(len(d), dtype=bool)
        occ = []
        for bx, by, bh, bz in blockers:
            hit = p[None, :2] + d[:, :2] * (bz / ZS)
            blocked = (np.abs(hit[:, 0] - bx) <= bh) & (np.abs(hit[:, 1] - by) <= bh)
            occ.append((w * blocked).sum() / w.sum())
            any_b |= blocked
        out.append(1.0 - (w * any_b).sum() / w.sum())
        parts.append(occ)
    return np.array(out), np.array(parts)


@pytest.mark.parametrize("weighted", [False, True])
def test_planar_parallel_mask_matches_visibility(weighted):
    frame = make_frame(SOURCE, RECV, 4)
    mask, times = shadow_mask(frame, SOURCE, RECV, 4, [_tris(BLOCKER)], 256, irradiance_weighted=weighted)
    rng = np.random.default_rng(0)
    y = np.column_stack([rng.uniform(-0.5, 0.5, 1500), rng.uniform(-0.5, 0.5, 1500), np.zeros(1500)])
    err = np.abs(mask.visibility(y) - _visibility(y, weighted)[0])
    assert mask.v.shape == (256, 256)
    assert err.max() <= 0.02, err.max()
    assert err.mean() <= 0.003
    assert times.ffts == (3 if not weighted else 7)  # kernels once + forward/inverse per blocker


def test_sub_blockers_share_the_source_transform():
    """Two blockers at different altitudes, each with its own plane: exact where at most one of
    them occludes (the product of visibilities is exact there)."""
    frame = make_frame(SOURCE, RECV, 4)
    spec = ((-0.3, 0.0, 0.08, 0.2), (0.3, 0.1, 0.08, 0.7))
    subs = [_tris(_square(bx, by, bh, bz)) for bx, by, bh, bz in spec]
    mask, times = shadow_mask(frame, SOURCE, RECV, 4, subs, 256, irradiance_weighted=False)
    assert times.ffts == 1 + 2 * 2 and times.sub_blockers == 2
    rng = np.random.default_rng(1)
    y = np.column_stack([rng.uniform(-0.5, 0.5, 1500), rng.uniform(-0.5, 0.5, 1500), np.zeros(1500)])
    ref, parts = _visibility(y, False, m=200, blockers=spec)
    single = parts.min(axis=1) == 0
    assert single.sum() > 1000 and parts.max() > 0.9
    err = np.abs(mask.visibility(y) - ref)[single]
    assert err.max() <= 0.02, err.max()


def test_distant_light_mask_is_the_blocker_shadow():
    src = Source(direction=np.array([0.0, 0.0, -1.0]), half_angle=np.radians(2.0))
    frame = make_frame(src, RECV, 4)
    mask, _ = shadow_mask(frame, src, RECV, 4, [_tris(BLOCKER)], 128)
    # Umbra under the blocker's centre, full light far from it; penumbra width 2 tan(2 deg) 0.4.
    v = mask.visibility(np.array([[0.05, 0.0, 0.0], [-0.45, 0.45, 0.0], [0.05 + B, 0.0, 0.0]]))
    assert v[0] == pytest.approx(0.0, abs=0.02)
    assert v[1] == pytest.approx(1.0, abs=0.02)
    assert v[2] == pytest.approx(0.5, abs=0.08)

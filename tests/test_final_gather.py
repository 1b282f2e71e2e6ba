"""The lightmap's final gather of direct light (bake.final_gather) against known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from texvis_bake.bake.final_gather import _pooled_visibility, gather_correction, prepare_gather
from texvis_bake.config import SolverConfig
from texvis_bake.prepare import prepare
from texvis_bake.solve.formfactor import point_polygon
from texvis_bake.solve.solver import solve

LAMP_EXITANCE = 40.0
LAMP_HALF = 0.25            # a 0.5 m square lamp 1 m above the floor, facing down
BLOCKER_HALF = 0.15         # a black 0.3 m plate half way up (None: no blocker)
FLOOR_HALF = 1.0


def _floor_lamp(blocker: bool):
    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<floor under a lamp>")
    white = b.material("white", (0.5,) * 3)
    black = b.material("black", (0.0,) * 3)
    lamp = b.material("lamp", (0.0,) * 3, (LAMP_EXITANCE,) * 3)
    q = np.array([(-1, 0, -1), (-1, 0, 1), (1, 0, 1), (1, 0, -1)], dtype=float)
    b.add_mesh("floor", q * FLOOR_HALF, np.array([[0, 1, 2], [0, 2, 3]]), white)
    b.add_mesh("lamp", q * LAMP_HALF + (0, 1.0, 0), np.array([[0, 2, 1], [0, 3, 2]]), lamp, is_light=True)
    if blocker:
        b.add_mesh("plate", q * BLOCKER_HALF + (0, 0.5, 0), np.array([[0, 1, 2], [0, 2, 3]]), black,
                   double_sided=True)
    return b.build()


def _floor_points(xs: np.ndarray, z: float = 0.03):
    """Triangle ids and barycentrics of floor points (x, 0, z) (the floor is triangles 0, 1)."""
    v = np.array([(-1, 0, -1), (-1, 0, 1), (1, 0, 1), (1, 0, -1)], dtype=float) * FLOOR_HALF
    tris = [(0, 1, 2), (0, 2, 3)]
    ids, bary = [], []
    for x in xs:
        p = np.array([x, 0.0, z])
        for t, (i, j, k) in enumerate(tris):
            a, b_, c = v[i][[0, 2]], v[j][[0, 2]], v[k][[0, 2]]
            m = np.column_stack([b_ - a, c - a])
            u, w = np.linalg.solve(m, p[[0, 2]] - a)
            if u >= -1e-12 and w >= -1e-12 and u + w <= 1 + 1e-12:
                ids.append(t)
                bary.append((1 - u - w, u, w))
                break
    return np.array(ids), np.array(bary)


def _reference(xs: np.ndarray, z: float, blocker: bool, n: int = 256) -> np.ndarray:
    """Direct irradiance W/m^2 at floor points by quadrature over the lamp, the plate's shadow
    decided exactly (the segment crosses the plate's plane half way)."""
    s = (np.arange(n) + 0.5) / n * 2 * LAMP_HALF - LAMP_HALF
    lx, lz = np.meshgrid(s, s)
    lx, lz = lx.ravel(), lz.ravel()
    d_a = (2 * LAMP_HALF / n) ** 2
    out = []
    for x in xs:
        dx, dz, h = lx - x, lz - z, 1.0
        r2 = dx * dx + dz * dz + h * h
        k = h * h / (r2 * r2)
        if blocker:
            px, pz = x + 0.5 * dx, z + 0.5 * dz
            k = k * ~((np.abs(px) < BLOCKER_HALF) & (np.abs(pz) < BLOCKER_HALF))
        out.append(LAMP_EXITANCE / math.pi * float(k.sum()) * d_a)
    return np.array(out)


def _irradiance(blocker: bool, xs: np.ndarray, z: float, rays: int, **solver):
    scene = _floor_lamp(blocker)
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(**{"quality": "draft", **solver}))
        ids, bary = _floor_points(xs, z)
        back = np.zeros(len(ids), dtype=bool)
        smooth = sol.evaluate(ids, bary, back=back)[:, 0] / 0.5
        fg = prepare_gather(sol, rays)
        gathered = smooth + gather_correction(fg, ids, bary, back, prepared.rays)[:, 0]
    finally:
        prepared.close()
    return smooth, gathered, fg


def test_gathered_light_of_an_unoccluded_lamp_is_the_exact_form_factor():
    """Nothing between floor and lamp: every texel's light is M F(point -> lamp), the closed
    form, to rounding (the smooth field only interpolates it)."""
    xs = np.linspace(-0.95, 0.95, 39)
    smooth, gathered, fg = _irradiance(False, xs, 0.03, 32)
    lamp = np.array([(-1, 1, -1), (1, 1, -1), (1, 1, 1), (-1, 1, 1)], dtype=float) * [LAMP_HALF, 1, LAMP_HALF]
    exact = np.array([LAMP_EXITANCE * point_polygon(np.array([x, 0.0, 0.03]), np.array([0.0, 1.0, 0.0]), lamp, 4)
                      for x in xs])
    np.testing.assert_allclose(gathered, exact, rtol=1e-6)
    assert np.max(np.abs(smooth - exact)) > 1e-4 * exact.max()      # the smooth field is not exact
    assert fg.stats.points == len(xs)


def test_gathered_penumbra_follows_the_exact_shadow_where_the_smooth_field_does_not():
    """A plate half way to the lamp: along a line through its shadow the gathered light is
    within 2.5 % of the unshadowed light of the exact answer at every point (1 % on average),
    and at least twice as close as the solution's smooth field."""
    xs = np.linspace(-0.9, 0.9, 73)
    z = 0.03
    smooth, gathered, fg = _irradiance(True, xs, z, 256)
    ref = _reference(xs, z, True)
    top = ref.max()
    err_g = np.abs(gathered - ref) / top
    err_s = np.abs(smooth - ref) / top
    assert err_g.max() < 0.025, err_g.max()
    assert err_g.mean() < 0.01, err_g.mean()
    assert err_g.mean() < 0.5 * err_s.mean(), (err_g.mean(), err_s.mean())
    assert fg.stats.rays > 0


@pytest.mark.parametrize("convolution", [True, False])
def test_shadow_through_a_convolution_link_is_gathered_like_any_link(convolution):
    """With the plate's shadow drawn by a convolution link, the texels' own shadow rays replace
    its texture: the same accuracy as with plain links (and the texture alone is further off)."""
    xs = np.linspace(-0.9, 0.9, 73)
    z = 0.03
    smooth, gathered, fg = _irradiance(True, xs, z, 256, quality="medium", no_convolution=not convolution)
    ref = _reference(xs, z, True)
    err_g = np.abs(gathered - ref) / ref.max()
    assert (fg.stats.convolution_links_gathered > 0) == convolution
    assert (fg.conv_textures is not None) == convolution
    assert err_g.max() < 0.025 and err_g.mean() < 0.01, (err_g.max(), err_g.mean())
    assert err_g.mean() < 0.5 * (np.abs(smooth - ref) / ref.max()).mean()


def test_gather_is_deterministic_and_not_used_when_links_carry_indirect_light():
    xs = np.linspace(-0.5, 0.5, 11)
    _, a, _ = _irradiance(True, xs, 0.03, 32)
    _, b, _ = _irradiance(True, xs, 0.03, 32)
    np.testing.assert_array_equal(a, b)
    scene = _floor_lamp(True)
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(quality="draft", indirect="links"))
        assert prepare_gather(sol, 32) is None
    finally:
        prepared.close()


@pytest.mark.parametrize("rays", [8, 64])
def test_gather_rays_budget_is_kept(rays):
    """Each point casts at most its budget: a quarter first (at least 8), the rest only where a
    penumbra crosses its leaf (the points of lit or umbra leaves stop at the first rays)."""
    xs = np.linspace(-0.9, 0.9, 37)
    _, _, fg = _irradiance(True, xs, 0.03, rays)
    assert 0 < fg.stats.rays <= rays * len(xs)
    if rays > 8:
        assert 0 < fg.stats.points_fine < len(xs)
        assert fg.stats.rays < rays * len(xs)


def _floor_under_a_pierced_roof(hole_half: float, half_angle_deg: float):
    """A 3.2 m square floor under a black, two-sided 2 m roof 1 m up with a square hole in
    its middle, lit straight down by a distant light of the given half angle."""
    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<pierced roof>")
    white = b.material("white", (0.5,) * 3)
    black = b.material("black", (0.0,) * 3)
    quad = np.array([[0, 1, 2], [0, 2, 3]])

    def rect(x0, x1, z0, z1, y):
        return np.array([(x0, y, z0), (x0, y, z1), (x1, y, z1), (x1, y, z0)], dtype=float)

    b.add_mesh("floor", rect(-1.6, 1.6, -1.6, 1.6, 0.0), quad, white)
    h = hole_half
    for i, (x0, x1, z0, z1) in enumerate([(-1, 1, -1, -h), (-1, 1, h, 1), (-1, -h, -h, h), (h, 1, -h, h)]):
        b.add_mesh(f"roof{i}", rect(x0, x1, z0, z1, 1.0), quad, black, double_sided=True)
    b.add_directional("sky", (0.0, -1.0, 0.0), (100.0, 100.0, 100.0), math.radians(half_angle_deg))
    return b.build()


def _floor_bary(scene, p: np.ndarray):
    """Triangle ids and barycentrics of points (k,3) on the floor (object 0)."""
    floor = np.nonzero(scene.tri_object == 0)[0]
    tri = np.full(len(p), -1, dtype=np.int64)
    bary = np.zeros((len(p), 3))
    for t in floor:
        a, b_, c = scene.triangle_vertices()[t]
        m = np.stack([b_ - a, c - a], axis=1)[[0, 2]]
        uv = np.linalg.solve(m, (p - a)[:, [0, 2]].T).T
        w = np.stack([1 - uv.sum(1), uv[:, 0], uv[:, 1]], axis=1)
        inside = (w >= -1e-9).all(axis=1) & (tri < 0)
        tri[inside], bary[inside] = t, w[inside]
    assert (tri >= 0).all()
    return tri, bary


@pytest.mark.parametrize("quality", ["draft", "medium"])
def test_light_through_a_small_hole_from_a_wide_distant_light_is_all_gathered(quality):
    """A 10 cm hole under a 30 degree wide distant light spreads its light over a 0.6 m spot in
    which no floor point sees more than 4 % of the light's cone, so the refiner's and the
    texels' first rays are often all blocked. The flux on the floor under the hole is the
    unoccluded irradiance times the hole's area (conserved whatever the spread): within 6 %.
    Dropping the links whose rays all missed and stopping the texels whose own first rays all
    missed kept 0.65 of it at draft, 0.57 at medium (plain links: a convolution link takes this
    pair whole)."""
    scene = _floor_under_a_pierced_roof(0.05, 15.0)
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(quality=quality, no_convolution=True))
        fg = prepare_gather(sol, 64)
        g = (np.arange(60) + 0.5) / 60 - 0.5                       # the 1 m square under the hole
        x, z = np.meshgrid(g, g)
        under = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
        open_floor = np.array([[1.5, 0.0, 0.0], [-1.5, 0.0, 0.3], [0.2, 0.0, 1.5]])
        pts = np.concatenate([under, open_floor])
        tri, bary = _floor_bary(scene, pts)
        back = np.zeros(len(tri), dtype=bool)
        e = sol.evaluate(tri, bary, back=back)[:, 0] / 0.5 + gather_correction(fg, tri, bary, back,
                                                                               prepared.rays)[:, 0]
    finally:
        prepared.close()
    e_open = float(e[-3:].mean())
    flux = float(e[:-3].mean()) * 1.0
    assert flux == pytest.approx(e_open * 0.1 * 0.1, rel=0.06)


def _pool(hits, rays, region=None, fallback=0.5):
    """_pooled_visibility for one emitter seen by len(hits) points, one group each, every ray
    carrying weight 1."""
    hits = np.asarray(hits, float)
    rays = np.asarray(rays, np.int64)
    n = len(hits)
    region = np.zeros(n, np.int64) if region is None else np.asarray(region, np.int64)
    sums = np.stack([hits, rays.astype(float), hits], axis=1)
    return _pooled_visibility(region, np.arange(n + 1), np.full(n, 7, np.int64), sums, rays, np.ones(n),
                              np.full(n, fallback))


def test_pooled_visibility_keeps_a_sharp_shadow_edge_and_removes_speckles():
    # Half the points lit by all 8 rays, half blocked: shares of 0 and 1 are no noise.
    edge = _pool([8] * 16 + [0] * 16, [8] * 32)
    assert np.all(edge[:16] > 0.99) and np.all(edge[16:] < 0.01)
    # A sliver every point sees (V = 1/256): one point's ray in 8 got through. It reads the
    # neighbourhood's share, not 1/8, and the neighbourhood keeps the light it saw.
    sliver = _pool([1] + [0] * 31, [8] * 32)
    assert sliver.max() < 0.01
    assert np.isclose(sliver.sum(), 1 / 8)
    # A smooth gradient well resolved by 32 rays per point is kept.
    v = np.linspace(0.1, 0.9, 32)
    ramp = _pool(np.round(v * 32), [32] * 32)
    assert np.abs(ramp - np.round(v * 32) / 32).max() < 0.05
    # Neighbourhoods do not mix; a group no ray of its neighbourhood reached keeps the fallback.
    two = _pool([8] * 4 + [0] * 4, [8] * 4 + [0] * 4, region=[0] * 4 + [1] * 4, fallback=0.25)
    assert np.allclose(two, [1, 1, 1, 1, 0.25, 0.25, 0.25, 0.25])

"""Ray transport of indirect light (solve.transport, SolverConfig.indirect = "rays")."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import box_scene

from texvis_bake.config import SolverConfig
from texvis_bake.errors import ConfigError
from texvis_bake.prepare import prepare
from texvis_bake.solve.solver import solve
from texvis_bake.solve.transport import build_transport, split_for_indirect, sum_bounces


def _leaf_rows(prepared):
    nd = prepared.hierarchy.nodes
    n = nd.n
    return np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] == 0))[0]


def test_every_ray_lands_in_a_closed_box():
    prepared = prepare(box_scene(rho=0.5, exitance=0.0))
    try:
        prepared.hierarchy.subdivide(_leaf_rows(prepared))
        tr = build_transport(prepared, 16, seed=1)
        assert tr.rays_cast == 16 * len(tr.receivers)
        assert len(tr.hit_leaf) == tr.rays_cast                  # closed: nothing escapes
        assert np.all(np.diff(tr.offsets) == 16)
        assert tr.hit_leaf.min() >= 0 and tr.hit_leaf.max() < len(tr.leaves)
        # A ray never lands on the leaf it left (a flat element cannot see itself).
        own = np.repeat(tr.receivers, np.diff(tr.offsets))
        assert np.all(tr.hit_leaf != own)
    finally:
        prepared.close()


def test_bounces_sum_the_geometric_series_and_stop_at_max_bounces():
    prepared = prepare(box_scene(rho=0.5, exitance=0.0))
    try:
        tr = build_transport(prepared, 64, seed=1)
        m = len(tr.leaves)
        ones = np.ones((m, 3))
        full = sum_bounces(tr, 0.5 * ones, ones, tol_abs=1e-9, max_bounces=200)
        np.testing.assert_allclose(full.b_leaf, 1.0, rtol=1e-8)   # 1/2 + 1/4 + ... = 1
        three = sum_bounces(tr, 0.5 * ones, ones, tol_abs=0.0, max_bounces=3)
        np.testing.assert_allclose(three.b_leaf, 0.875, rtol=1e-12)
        assert three.bounces == 3
        # Reflectance 1 in a closed box traps light for ever: summed as far as the references
        # go, finite and reported.
        trapped = sum_bounces(tr, ones, ones, tol_abs=1e-9, max_bounces=64)
        assert trapped.bounces == 64
        np.testing.assert_allclose(trapped.b_leaf, 64.0, rtol=1e-12)
    finally:
        prepared.close()


@pytest.mark.parametrize("rho", [0.5, 0.8])
def test_furnace_with_ray_transport(rho):
    """Uniform emission and reflectance in a closed box: B = E / (1 - rho) everywhere, with
    the direct light through links and every later bounce through rays."""
    scene = box_scene(rho=rho, exitance=1.0)
    expected = 1.0 / (1.0 - rho)
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(indirect="rays", display_white=expected, eps_max=0.003 * expected,
                                           tolerance=1e-6))
        nd = sol.hierarchy.nodes
        leaf = _leaf_rows(prepared)
        b = sol.b[leaf]
        a = nd.area[leaf]
        # The direct light's links come from one refine pass (emitters only) and are not
        # normalised: the elements at the box's edges are off by up to 2.4 % (rho 0.8; 1.4 %
        # with the energy normalisation, which made the interiors darker), the mean within 0.1 %.
        assert np.abs(b / expected - 1).max() < 0.03
        assert abs((a * b[:, 0]).sum() / a.sum() / expected - 1) < 1e-3
        st = sol.stats.indirect
        assert st["method"] == "rays" and st["rays_landing"] >= 0.999 * st["rays"]
        assert st["residual_rel"] <= 1e-6 and st["bounces"] < st["max_bounces"]
        # Parents hold their leaves' area-weighted mean.
        root = sol.hierarchy.root
        assert sol.b[root] == pytest.approx((a[:, None] * b).sum(0) / a.sum(), rel=1e-6)
    finally:
        prepared.close()


def test_ray_transport_balances_energy_in_a_closed_box():
    """Emitted = absorbed power with one emitting face (rho = 0.7)."""
    scene = box_scene(rho=0.7, exitance=0.0)
    lit = scene.triangle_normals()[:, 1] < -0.5
    scene.material_names.append("ceiling")
    scene.material_reflectance = np.vstack([scene.material_reflectance, [0.7, 0.7, 0.7]])
    scene.material_exitance = np.vstack([scene.material_exitance, [5.0, 5.0, 5.0]])
    scene.tri_material[lit] = len(scene.material_names) - 1
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(indirect="rays", tolerance=1e-7))
        nd = sol.hierarchy.nodes
        leaf = _leaf_rows(prepared)
        b, e, rho, a = sol.b[leaf, 0], nd.exitance[leaf, 0], nd.rho[leaf, 0], nd.area[leaf]
        absorbed = ((1 - rho) * (b - e) / rho * a).sum()
        assert absorbed == pytest.approx((e * a).sum(), rel=0.01)
    finally:
        prepared.close()


def test_elements_are_split_towards_concave_edges():
    """A leaf is split while wider than alpha x the harmonic mean distance to what surrounds
    it: in a closed box the leaves along the edges end smaller than those mid-face."""
    prepared = prepare(box_scene(rho=0.5, exitance=0.0))
    try:
        info = split_for_indirect(prepared, alpha=0.5, area_min_m2=1e-4, seed=1)
        assert info["split_per_round"][0] > 0
        nd = prepared.hierarchy.nodes
        leaf = _leaf_rows(prepared)
        c = nd.centre[leaf]
        floor = np.abs(c[:, 1] + 0.5) < 1e-6
        edge_dist = np.minimum.reduce([0.5 - np.abs(c[:, 0]), 0.5 - np.abs(c[:, 2])])
        near = floor & (edge_dist < 0.1)
        mid = floor & (edge_dist > 0.3)
        assert near.any() and mid.any()
        assert np.median(nd.area[leaf][near]) < 0.5 * np.median(nd.area[leaf][mid])
    finally:
        prepared.close()


def _open_box(size=1.0, rho=0.5):
    """The inside of a unit cube without its +z face (an opening the size of a wall)."""
    import trimesh

    from texvis_bake.scene import SceneBuilder

    m = trimesh.creation.box(extents=(size, size, size))
    keep = ~np.isclose(np.asarray(m.face_normals)[:, 2], 1.0)
    b = SceneBuilder("<open box>")
    b.add_mesh("box", np.asarray(m.vertices), m.faces[keep][:, ::-1], b.material("w", (rho,) * 3))
    return b.build()


def test_an_opening_splits_leaves_as_a_wall_at_its_rim_would():
    """Beside an opening the irradiance changes as fast as beside a surface at the rim's
    distance (Ward & Heckbert's translational gradient): the middle of the floor of a box with one
    side open is split as finely as that of the closed box (counting escaped probe rays as
    infinitely far, its leaves were 4x larger)."""
    def mid_floor_area(scene):
        prepared = prepare(scene)
        try:
            split_for_indirect(prepared, alpha=0.5, area_min_m2=1e-4, seed=1)
            nd = prepared.hierarchy.nodes
            leaf = _leaf_rows(prepared)
            c = nd.centre[leaf]
            mid = (np.abs(c[:, 1] + 0.5) < 1e-6) & (np.abs(c[:, 0]) < 0.25) & (np.abs(c[:, 2]) < 0.25)
            assert mid.any()
            return float(np.median(nd.area[leaf][mid]))
        finally:
            prepared.close()

    assert mid_floor_area(_open_box()) <= mid_floor_area(box_scene(rho=0.5, exitance=0.0))


def test_indirect_method_is_validated():
    from texvis_bake.config import build

    with pytest.raises(ConfigError, match="indirect"):
        build(SolverConfig, {"indirect": "photons"}, "<test>")


def test_first_bounce_noise_is_the_spread_of_each_leafs_own_rays():
    """The noise measure is, per receiver, rho sqrt(var / K) of what its K rays gather (misses
    gather 0) over its radiosity with that bounce, area-weighted; a bright spot makes it large."""
    prepared = prepare(box_scene(rho=0.5, exitance=0.0))
    try:
        prepared.hierarchy.subdivide(_leaf_rows(prepared))
        tr = build_transport(prepared, 16, seed=1)
        rng = np.random.default_rng(4)
        first = rng.random(len(tr.leaves)) ** 8                 # a few bright leaves
        rho = np.full(len(tr.receivers), 0.5)
        own = rng.random(len(tr.receivers))
        area = rng.random(len(tr.receivers)) + 0.5
        rel = []
        for r in range(len(tr.receivers)):
            v = np.zeros(16)
            got = first[tr.hit_leaf[tr.offsets[r]:tr.offsets[r + 1]]]
            v[:len(got)] = got
            rel.append(0.5 * v.std() / 4.0 / (own[r] + 0.5 * v.mean()))
        want = float((np.array(rel) * area).sum() / area.sum())
        assert tr.first_bounce_noise(first, rho, own, area) == pytest.approx(want, rel=1e-9)
        flat = tr.first_bounce_noise(np.ones(len(tr.leaves)), rho, own, area)
        assert flat < 1e-6                                      # a closed box of even light: no spread
    finally:
        prepared.close()


def test_noisy_first_bounce_casts_more_rays_within_the_budget():
    from texvis_bake.solve.transport import NOISY_RAYS, rays_for_noise

    assert rays_for_noise(64, 72_000, 0.05, 0.1, 1.0) == 64          # quiet: as it was
    assert rays_for_noise(64, 72_000, 0.12, 0.1, 1.0) == 64          # 92 rays is not worth a second set
    assert rays_for_noise(64, 72_000, 0.38, 0.1, 1.0) == 256         # (0.38/0.1)^2 x 64, capped at 16.8M
    assert rays_for_noise(64, 500_000, 0.38, 0.1, 1.0) == 64         # the cap is under 2 x 64
    assert rays_for_noise(64, 1_000, 0.9, 0.1, 1.0) == 1024          # 1024 per leaf at most
    assert rays_for_noise(64, 72_000, 0.38, 0.0, 1.0) == 64          # off
    assert 256 * 72_000 <= NOISY_RAYS * 1.2


def test_merged_ray_sets_are_each_receivers_rays_of_both():
    from texvis_bake.solve.transport import merge_transports

    prepared = prepare(box_scene(rho=0.5, exitance=0.0))
    try:
        a = build_transport(prepared, 16, seed=1)
        b = build_transport(prepared, 36, seed=1, stream=1)
        assert not np.array_equal(a.hit_leaf[:16], b.hit_leaf[:16])   # another stream
        m = merge_transports(a, b)
        assert m.rays_per_leaf == 52 and m.rays_cast == a.rays_cast + b.rays_cast
        for r in (0, len(m.receivers) // 2, len(m.receivers) - 1):
            np.testing.assert_array_equal(m.hit_leaf[m.offsets[r]:m.offsets[r + 1]], np.concatenate(
                [a.hit_leaf[a.offsets[r]:a.offsets[r + 1]], b.hit_leaf[b.offsets[r]:b.offsets[r + 1]]]))
        b_leaf = np.random.default_rng(2).random((len(m.leaves), 3))
        np.testing.assert_allclose(m.mean_hit_radiosity(b_leaf) * 52, a.mean_hit_radiosity(b_leaf) * 16
                                   + b.mean_hit_radiosity(b_leaf) * 36)
    finally:
        prepared.close()


def _transport_matrix(tr):
    """The ray transport as a sparse (L, L) matrix M: (M b)_r = mean over r's rays of b_hit."""
    from scipy.sparse import csr_matrix

    m = len(tr.leaves)
    counts = np.diff(tr.offsets)
    rows = np.repeat(tr.receivers, counts)
    return csr_matrix((np.full(len(tr.hit_leaf), 1.0 / tr.rays_per_leaf), (rows, tr.hit_leaf)), shape=(m, m))


def test_slowly_decaying_light_is_summed_to_the_tolerance():
    """Reflectance 0.98 in a closed box, uneven first reflection: plain bounces leave a quarter
    of the series unsummed at 64; the GMRES tail reaches the exact sum (I - A)^-1 A r, solved
    directly, within the tolerance and reports a measured residual."""
    from scipy.sparse import identity
    from scipy.sparse.linalg import spsolve

    prepared = prepare(box_scene(rho=0.98, exitance=0.0))
    try:
        prepared.hierarchy.subdivide(_leaf_rows(prepared))
        tr = build_transport(prepared, 16, seed=2)
        m = len(tr.leaves)
        rng = np.random.default_rng(5)
        r = rng.random((m, 3)) * [1.0, 0.5, 0.2]
        rho = np.full((m, 3), 0.98)
        a = _transport_matrix(tr).multiply(0.98).tocsr()
        exact = np.stack([spsolve((identity(m) - a).tocsc(), a @ r[:, c]) for c in range(3)], axis=1)
        nd = prepared.hierarchy.nodes
        area = nd.area[tr.leaves]
        res = sum_bounces(tr, rho, r, tol_abs=1e-6, max_bounces=64, area_leaf=area)
        assert res.converged and not res.trapped and res.krylov_steps > 0 and res.bounces <= 65
        assert res.residual_w_m2 <= 1e-6
        assert 0.97 < res.decay < 0.99
        # Within the tolerance divided by what the room absorbs per bounce (1 - 0.98).
        np.testing.assert_allclose(res.b_leaf, exact, rtol=0, atol=1e-6 / 0.02 * 1.01)
        plain = sum_bounces(tr, rho, r, tol_abs=1e-6, max_bounces=6)    # the plain bounces alone
        assert not plain.converged and np.abs(plain.b_leaf - exact).max() > 5.0
    finally:
        prepared.close()


def test_a_trapped_pair_is_summed_alone_while_the_rest_has_converged():
    """Two reflectance-1 leaves whose rays all land on each other (faces a fraction of a
    millimetre apart) gain the same light every bounce; the rest of a reflectance-0.5 room has
    converged long before max_bounces (none of its rays reaches into the gap). The pair goes on
    alone (local steps) to max_bounces: the room's answer is the exact sum within the tolerance,
    for far fewer whole bounces, and the pair's light is summed as far as the bounces went (a
    GMRES step passes its light on once at most), finite and reported."""
    from texvis_bake.solve.transport import RayTransport

    rng = np.random.default_rng(3)
    m, k = 400, 16
    hit = rng.integers(2, m, size=(m, k))
    hit[0], hit[1] = 1, 0                                  # the pair sees only itself
    tr = RayTransport(np.arange(m), np.arange(m), np.arange(0, m * k + 1, k), hit.reshape(-1).astype(np.int32), k)
    rho = np.full((m, 3), 0.5)
    rho[:2] = 1.0
    r = rng.random((m, 3))
    a = _transport_matrix(tr).multiply(rho[:, :1]).tocsr()
    plain, term, partial = np.zeros((m, 3)), r, {}
    for d in range(1, 65):
        term = a @ term
        plain += term
        partial[d] = plain.copy()
    res = sum_bounces(tr, rho, r, tol_abs=1e-6, max_bounces=64)
    assert res.bounces < 40 and res.local_steps > 0 and res.bounces + res.local_steps <= 64
    assert res.trapped and not res.converged and res.trapped_leaves == 2
    assert np.all(res.b_leaf[:2] >= partial[32][:2]) and np.all(res.b_leaf[:2] <= plain[:2] + 1e-9)
    np.testing.assert_allclose(res.b_leaf[2:], plain[2:], rtol=0, atol=1e-6 / 0.5 * 1.01)


LEDGE_Y = 1.45


def _wall_under_a_lit_ledge(wall_cutout=None):
    """A 2 x 2 m wall (z = 0, facing +z) that a ledge (a two-sided 2 x 1 m plate at y = 1.45)
    meets below the wall's top; a sun straight down lights the ledge's top and nothing else (the
    wall is parallel to it). The wall above the ledge sees the lit top; below it sees only
    the ledge's unlit underside: its exact light is zero."""
    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<ledge>")
    grey = b.material("grey", (0.5, 0.5, 0.5))
    card = b.material("card", (0.5, 0.5, 0.5), cutout=wall_cutout) if wall_cutout is not None else grey
    wall = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 2.0, 0.0], [-1.0, 2.0, 0.0]])
    ledge = np.array([[-1.0, LEDGE_Y, 0.0], [-1.0, LEDGE_Y, 1.0], [1.0, LEDGE_Y, 1.0], [1.0, LEDGE_Y, 0.0]])
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    b.add_mesh("wall", wall, quad, card)
    b.add_mesh("ledge", ledge, quad, grey, double_sided=True)
    b.add_directional("sun", (0.0, -1.0, 0.0), (100.0, 100.0, 100.0), np.radians(0.5))
    return b.build()


def _wall_leaves_the_ledge_crosses(prepared):
    """The wall's leaves after three subdivisions (either side) and which of them the ledge
    crosses."""
    h = prepared.hierarchy
    for _ in range(3):
        h.subdivide(_leaf_rows(prepared))
    nd = h.nodes
    leaf = _leaf_rows(prepared)
    wall = leaf[np.abs(np.abs(nd.normal[leaf, 2]) - 1.0) < 1e-9]
    crossed = (nd.lo[wall, 1] < LEDGE_Y - 1e-6) & (nd.hi[wall, 1] > LEDGE_Y + 1e-6)
    return wall, crossed


def test_a_contact_cutting_a_leaf_is_found():
    """cut_by_contact: the wall's leaves that the ledge crosses, and only those."""
    from texvis_bake.solve.transport import cut_by_contact

    prepared = prepare(_wall_under_a_lit_ledge())
    try:
        wall, crossed = _wall_leaves_the_ledge_crosses(prepared)
        cut = cut_by_contact(prepared, wall)
        assert crossed.any() and (~crossed).any()
        np.testing.assert_array_equal(cut, crossed)     # a leaf whose edge is on the ledge: not cut
    finally:
        prepared.close()


def test_a_cutout_card_is_never_cut():
    """A foliage card (an alpha cut-out) that another surface crosses keeps its leaves whole:
    light passes its holes whatever crosses it."""
    from texvis_bake.scene import Cutout
    from texvis_bake.solve.transport import cut_by_contact

    present = np.ones((4, 4), dtype=bool)
    present[::2, ::2] = False
    prepared = prepare(_wall_under_a_lit_ledge(Cutout(present, 0.5, "constant", 0.75)))
    try:
        wall, crossed = _wall_leaves_the_ledge_crosses(prepared)
        assert crossed.any() and not cut_by_contact(prepared, wall).any()
    finally:
        prepared.close()


def test_light_over_a_ledge_stays_over_it():
    """The wall's leaves that the ledge cuts are split finer than area_min and kept out of their
    neighbours' smooth shading, so the light of the lit side reaches only such a leaf into the
    dark one: 5 cm under the ledge the wall gets under 2 % of what it gets 5 cm over it (0.8 %;
    with leaves of area_min, 12.5 cm across, one straddling the ledge, it read 46 %)."""
    scene = _wall_under_a_lit_ledge()
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(indirect="rays", area_min=0.01, indirect_rays=256))
        x = np.linspace(-0.8, 0.8, 41)
        wall = np.nonzero(scene.tri_object == 0)[0]

        def mean_at(y):
            p = np.stack([x, np.full_like(x, y), np.zeros_like(x)], axis=1)
            v = scene.triangle_vertices()[wall]
            # Barycentrics in each of the wall's two triangles; keep the one containing p.
            tri = np.zeros(len(p), dtype=np.int64)
            bary = np.zeros((len(p), 3))
            for t, (a, bb, c) in enumerate(v):
                m = np.stack([bb - a, c - a], axis=1)[:2]
                uv = np.linalg.solve(m, (p - a)[:, :2].T).T
                w = np.stack([1 - uv.sum(1), uv[:, 0], uv[:, 1]], axis=1)
                inside = (w >= -1e-9).all(axis=1)
                tri[inside], bary[inside] = wall[t], w[inside]
            return float(sol.evaluate(tri, bary)[:, 1].mean())

        over, under = mean_at(LEDGE_Y + 0.05), mean_at(LEDGE_Y - 0.05)
        assert over > 0.5
        assert under < 0.02 * over
    finally:
        prepared.close()

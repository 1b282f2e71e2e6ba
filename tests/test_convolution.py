"""Convolution links: masks against known visibility, and the decisions the solver makes."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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


@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.parametrize("weighted", [False, True])
def test_planar_parallel_mask_is_exact_beside_the_source(weighted):
    # A receiver reaching far beside the light (a floor under a ceiling panel): the main
    # direction is the planes' common normal, not the centre-to-centre direction (which tilted
    # the planes: max error 0.16 / 0.19 here before).
    recv = _square(0.9, 0.3, 0.5, 0.0)
    blk = (0.5, 0.15, 0.15, ZB)
    frame = make_frame(SOURCE, recv, 4)
    assert np.allclose(frame.axes[2], [0.0, 0.0, -1.0])
    mask, _ = shadow_mask(frame, SOURCE, recv, 4, [_tris(_square(*blk))], 256, irradiance_weighted=weighted)
    rng = np.random.default_rng(0)
    y = np.column_stack([rng.uniform(0.4, 1.4, 1500), rng.uniform(-0.2, 0.8, 1500), np.zeros(1500)])
    vis = _visibility(y, weighted, blockers=(blk,))[0]
    assert (vis < 0.99).mean() > 0.3                     # the shadow covers much of the receiver
    err = np.abs(mask.visibility(y) - vis)
    assert err.max() <= 0.02, err.max()
    assert err.mean() <= 0.003


def test_main_direction_of_a_tilted_receiver_is_centre_to_centre():
    # Planes more than 15 degrees apart are not parallel: the main direction stays the
    # direction from the source centre to the receiver centre.
    c = np.cos(np.radians(40.0))
    s = np.sin(np.radians(40.0))
    recv = np.array([[1.0, -0.5, 0.0], [1.0 + c, -0.5, s], [1.0 + c, 0.5, s], [1.0, 0.5, 0.0]])
    frame = make_frame(SOURCE, recv, 4)
    d = recv.mean(axis=0) - SOURCE.centre
    assert np.allclose(frame.axes[2], d / np.linalg.norm(d))


def test_receiver_reaching_far_beside_the_light_is_refused_as_oblique():
    # With parallel planes the mask would be exact, but a 20 m floor whose centre sees a corner
    # light at 80 degrees gets most of its texels where the light is faint (the generated 4k
    # room: 45 such whole-floor links made its solve 3x slower).
    from texvis_bake import radiometry
    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<far>")
    grey = b.material("grey", (0.5, 0.5, 0.5))
    light = b.material("light", (0, 0, 0), radiometry.exitance_from_radiance(np.full(3, 20.0)))
    _quad_mesh(b, "floor", [_plate(0, 0, 10.0, 0.0)], grey)
    _quad_mesh(b, "plate", [_plate(8.0, 8.0, 0.2, 1.0)], grey, double_sided=True)
    _quad_mesh(b, "light", [_plate(8.0, 8.0, 0.25, 2.0, down=True)], light, is_light=True)
    sol = _solve(b.build(), quality="draft")
    assert sol.decide_stats.refused["receiver oblique"] >= 1
    floor_root = int(sol.hierarchy.patch_node[0])
    assert all(lk.recv != floor_root for lk in sol.textures.links)


@pytest.mark.slow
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


# ---------------------------------------------------------------------------- solver level
def _quad_mesh(b, name, quads, mat, **kw):
    quads = np.asarray(quads, dtype=float).reshape(-1, 4, 3)
    k = len(quads)
    base = (np.arange(k) * 4)[:, None]
    tris = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    b.add_mesh(name, quads.reshape(-1, 3), tris, mat, **kw)


def _plate(cx, cz, half, y, down=False):
    """A horizontal square facing up (or down) at height y."""
    q = [[cx - half, y, cz - half], [cx - half, y, cz + half], [cx + half, y, cz + half], [cx + half, y, cz - half]]
    return q[::-1] if down else q


def _floor_scene(plates=(), boxes=(), light_y=2.0, light_half=0.25, radiance=20.0):
    """Floor (2 x 2 m, +y up) under a downward square light; double-sided plates (cx, cz, half,
    y) and open-bottom boxes (lo, hi) as blockers."""
    from texvis_bake import radiometry
    from texvis_bake.bench.rooms import _box
    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<floor>")
    grey = b.material("grey", (0.5, 0.5, 0.5))
    white = b.material("white", (0.7, 0.7, 0.7))
    light = b.material("light", (0, 0, 0), radiometry.exitance_from_radiance(np.full(3, radiance)))
    _quad_mesh(b, "floor", [_plate(0, 0, 1.0, 0.0)], grey)
    for i, (cx, cz, half, y) in enumerate(plates):
        _quad_mesh(b, f"plate{i}", [_plate(cx, cz, half, y)], white, double_sided=True)
    for i, (lo, hi) in enumerate(boxes):
        _quad_mesh(b, f"box{i}", _box(lo, hi, bottom=False), white)
    _quad_mesh(b, "light", [_plate(0, 0, light_half, light_y, down=True)], light, is_light=True)
    return b.build()


def _penumbra_error(scene, sol, n=300, samples=512):
    """(mean, max) |B - B_ref| / display white at floor points in penumbra of the reference."""
    from texvis_bake.bench.shadows import _penumbra_points
    from texvis_bake.reference import ReferenceEstimator
    from texvis_bake.solve.exposure import luminance

    tri, bary, _ = _penumbra_points(scene, sol.prepared.rays, n, seed=5)
    ref = luminance(ReferenceEstimator(scene, sol.prepared.rays).radiosity(tri, bary, samples=samples,
                                                                            seed=2).radiosity)
    err = np.abs(luminance(sol.evaluate(tri, bary)) - ref) / sol.params.display_white_w_m2
    return float(err.mean()), float(err.max()), len(tri)


def _solve(scene, **kw):
    from texvis_bake.config import SolverConfig
    from texvis_bake.prepare import prepare
    from texvis_bake.solve.solver import solve

    return solve(prepare(scene), dataclasses.replace(SolverConfig(), **kw))


def test_blocker_over_floor_matches_reference_in_penumbra(samples_dir):
    from texvis_bake.io import read_scene

    scene = read_scene(samples_dir / "occluder_floor.usda")
    sol = _solve(scene)
    assert len(sol.textures) >= 1
    mean, worst, n = _penumbra_error(scene, sol, n=1000)
    assert n > 100
    assert mean <= 0.02 and worst <= 0.06, (mean, worst)
    plain_mean, _, _ = _penumbra_error(scene, _solve(scene, no_convolution=True), n=1000)
    assert mean < 0.5 * plain_mean, (mean, plain_mean)


def test_no_blockers_no_convolution_link():
    scene = _floor_scene()
    sol = _solve(scene)
    assert len(sol.textures) == 0
    assert sol.decide_stats.accepted == 0


def test_blocker_touching_receiver_stays_finite_and_clamped():
    # A box standing on the floor: the penumbra bound is zero, the gradient infinite.
    scene = _floor_scene(boxes=[((-0.2, 0.0, -0.2), (0.2, 0.05, 0.2))], light_y=1.0)
    sol = _solve(scene)
    assert np.all(np.isfinite(sol.b))
    assert len(sol.textures) >= 1
    area_min = sol.params.area_min_m2
    for lk in sol.textures.links:
        assert np.all(np.isfinite(lk.mask.v))
        diam = np.linalg.norm(np.ptp(sol.hierarchy.nodes.verts[lk.recv], axis=0))
        assert lk.mask.resolution <= min(513, 2 * diam / np.sqrt(area_min) + 2)
    tri = np.arange(sol.prepared.scene.n_triangles)
    assert np.all(np.isfinite(sol.evaluate(tri, np.full((len(tri), 3), 1 / 3))))


def test_textured_leaf_is_not_smoothed_with_neighbours_lit_by_standard_links():
    """Where a convolution link lands on a small receiver beside elements lit by standard links
    from the same light, the textured leaf's smooth part must be its own field: averaging corner
    values across the boundary added the neighbours' direct light to the texture (this box at
    e_max 5 mm: penumbra error 0.187 of white before, 0.034 after with six links on 0.25 m^2
    receivers; since the main direction of parallel planes is their normal, 16 planes suffice
    for two such receivers (64 would put links on the 1 m^2 quadrants, no standard-lit
    neighbours): 0.028; one link on the whole floor at the default e_max: 0.025)."""
    scene = _floor_scene(boxes=[((-0.1, 0.0, -0.2), (0.3, 0.4, 0.2))], light_y=1.0, light_half=0.15)
    sol = _solve(scene, e_max=0.005, max_sub_blockers=16)
    tex = sol.textures
    assert len(tex) >= 2
    nd = sol.hierarchy.nodes
    from scipy.spatial import cKDTree

    from texvis_bake.solve.solution import CORNERS

    # Every leaf's own field extrapolated to its corners; a textured leaf's corner value must be
    # the area-weighted mean of the own values of the leaves at that corner lit by the same
    # textures (a split receiver's children share), never of its standard-lit neighbours.
    n = nd.n
    leaves = np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] == 0))[0]
    own = np.maximum(np.einsum("mij,mjc->mic", CORNERS[np.where(nd.nverts[leaves] == 4, 0, 1)],
                               sol.b_samples[leaves]), 0.0)
    sig = sol._texture_signature()[leaves]
    textured = np.nonzero(sig != 0)[0]
    cv = sol.corner_values()[leaves]
    pos = nd.verts[leaves]
    nv = nd.nverts[leaves]
    valid = np.arange(4)[None, :] < nv[:, None]
    rows, cols = np.nonzero(valid)
    tree = cKDTree(pos[rows, cols])
    worst = 0.0
    for i in textured:
        for c in range(nv[i]):
            near = tree.query_ball_point(pos[i, c], 1e-6)
            same = [j for j in near if sig[rows[j]] == sig[i]]
            w = nd.area[leaves[rows[same]]]
            want = (w[:, None] * own[rows[same], cols[same]]).sum(0) / w.sum()
            worst = max(worst, float(np.abs(cv[i, c] - want).max()))
    lit = own.max() + cv.max()
    assert lit > 0
    assert worst <= 1e-9 * lit
    mean, _, n = _penumbra_error(scene, sol, n=600, samples=256)
    assert n > 50 and mean < 0.05, mean


def test_direct_light_alone_matches_the_reference_direct_light():
    """solver.direct_light (one gather of the final links from the emitters) is the direct part
    of the solution: below the full radiosity, and with the plate's bounce missing under it."""
    from texvis_bake.bench.shadows import _penumbra_points
    from texvis_bake.reference import ReferenceEstimator
    from texvis_bake.solve.exposure import luminance
    from texvis_bake.solve.solver import direct_light

    scene = _floor_scene(plates=[(0.1, 0.0, 0.25, 0.6)])
    sol = _solve(scene, indirect="links")       # the plate's bounce through links, as measured
    assert len(sol.textures) >= 1
    tri, bary, _ = _penumbra_points(scene, sol.prepared.rays, 400, seed=5)
    white = sol.params.display_white_w_m2
    full = luminance(sol.evaluate(tri, bary))
    direct = luminance(direct_light(sol).evaluate(tri, bary))
    ref = luminance(ReferenceEstimator(scene, sol.prepared.rays).direct_radiosity(tri, bary, samples=512,
                                                                                  seed=3).radiosity)
    assert np.all(direct <= full + 1e-9 * white)
    assert np.mean(full - direct) > 0.005 * white          # the floor-plate bounce
    # 0.0107 measured; the full radiosity against the same reference: 0.0133
    assert np.mean(np.abs(direct - ref)) / white < 0.0125


def test_standing_blocks_mask_matches_visibility_beside_them(samples_dir):
    """The Cornell floor's link (both blocks standing on it, layered planes): its mask against
    ray-traced, kernel-weighted visibility of the light at floor points in penumbra. Beside a
    block the nearest silhouette edge is its foot, but its top hides part of the light: the
    depth slabs' bound (mask.shadow_mask) brought the mean error there from 0.086 to 0.040."""
    from texvis_bake.io import read_scene

    scene = read_scene(samples_dir / "cornell_box.usda")
    sol = _solve(scene)
    nd = sol.hierarchy.nodes
    rays = sol.prepared.rays
    floor = [lk for lk in sol.textures.links if lk.emit >= 0 and nd.kind[lk.recv] != 1
             and nd.normal[lk.recv][1] > 0.9 and lk.n_sub_blockers > 1]
    assert floor
    lk = max(floor, key=lambda lk: nd.area[lk.recv])
    rng = np.random.default_rng(0)
    poly, src = nd.verts[lk.recv][:4], nd.verts[lk.emit][:4]
    rn, ns = nd.normal[lk.recv], nd.normal[lk.emit]

    def on(q, a, b):
        return ((1 - a) * (1 - b))[:, None] * q[0] + (a * (1 - b))[:, None] * q[1] + (a * b)[:, None] * q[2] \
            + ((1 - a) * b)[:, None] * q[3]

    k, m = 600, 256
    y = on(poly, rng.random(k), rng.random(k))
    x = on(src, rng.random(m), rng.random(m))
    yy, xx = np.repeat(y, m, 0), np.tile(x, (k, 1))
    d = xx - yy
    r2 = (d * d).sum(1)
    w = np.maximum(d @ rn, 0) * np.maximum(-(d @ ns), 0) / (r2 * r2)
    eps = rays.epsilon_m
    blocked = rays.occluded(yy + eps * rn, xx - eps * d / np.sqrt(r2)[:, None])
    vis = (w * ~blocked).reshape(k, m).sum(1) / w.reshape(k, m).sum(1)
    hidden = rays.occluded(y + eps * rn, y + 0.2 * rn)           # under a block
    pen = ~hidden & (vis > 0.05) & (vis < 0.95)
    assert pen.sum() > 50
    err = lk.mask.visibility(y[pen]) - vis[pen]
    assert np.abs(err).mean() < 0.055, np.abs(err).mean()
    assert abs(err.mean()) < 0.035, err.mean()


def test_lower_e_max_gives_more_sub_blockers_and_lower_error():
    # Plates at three heights: one plane for all of them draws every penumbra wrong.
    scene = _floor_scene(plates=[(-0.5, -0.4, 0.18, 0.25), (0.0, 0.45, 0.18, 0.8), (0.5, -0.3, 0.18, 1.35)])
    coarse = _solve(scene, e_max=10.0)
    fine = _solve(scene, e_max=0.1)
    sub = lambda s: max(lk.n_sub_blockers for lk in s.textures.links)  # noqa: E731
    assert len(coarse.textures) >= 1 and len(fine.textures) >= 1
    assert sub(fine) > sub(coarse)
    e_coarse, _, _ = _penumbra_error(scene, coarse)
    e_fine, _, _ = _penumbra_error(scene, fine)
    assert e_fine < 0.8 * e_coarse, (e_fine, e_coarse)


@pytest.mark.slow
def test_no_convolution_switch_and_report(samples_dir, tmp_path):
    import json

    from texvis_bake.cli import main

    out = tmp_path / "o.usda"
    rep = tmp_path / "r.json"
    assert main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(out), "--report", str(rep), "-q"]) == 0
    conv = json.loads(rep.read_text())["effects"]["convolution"]
    assert conv["links"] >= 1 and conv["ffts"] > 0
    assert set(conv["refused"]) >= {"no blockers", "shadow smooth", "receiver small", "over t_max",
                                    "energy below eps"}
    assert conv["texture_size"]["max"] <= 513
    rep2 = tmp_path / "r2.json"
    assert main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(tmp_path / "p.usda"),
                 "--report", str(rep2), "--no-convolution", "-q"]) == 0
    assert json.loads(rep2.read_text())["effects"]["convolution"]["links"] == 0


def test_vertex_output_shows_the_texture_shadow(samples_dir):
    from texvis_bake.bake.vertex_colors import bake_vertex_colors
    from texvis_bake.io import read_scene

    sol = _solve(read_scene(samples_dir / "occluder_floor.usda"))
    floor = next(m for m in bake_vertex_colors(sol).meshes if m.name.endswith("floor"))
    # The floor is one patch lit through a texture: its output mesh is refined for display.
    assert len(floor.points) > 1000
    x, z = floor.points[:, 0], floor.points[:, 2]
    b = floor.radiosity.mean(axis=1)
    umbra = (np.abs(x) < 0.15) & (np.abs(z) < 0.15)
    lit = (np.abs(x) < 0.3) & (np.abs(z) > 0.7)
    assert umbra.any() and lit.any()
    assert b[umbra].max() < 0.15 * b[lit].mean()


def test_distant_light_convolution_link():
    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<sun>")
    grey = b.material("grey", (0.5, 0.5, 0.5))
    _quad_mesh(b, "floor", [_plate(0, 0, 1.0, 0.0)], grey)
    _quad_mesh(b, "plate", [_plate(0.0, 0.0, 0.3, 0.6)], grey, double_sided=True)
    b.add_directional("sun", (0.3, -1.0, 0.1), (100.0, 100.0, 100.0), np.radians(2.0))
    scene = b.build()
    sol = _solve(scene)
    assert any(lk.emit < 0 for lk in sol.textures.links)
    # Floor points near the shadow's edge (offset by the light's slope, 4 cm penumbra).
    from texvis_bake.reference import ReferenceEstimator, sample_surface_points
    from texvis_bake.solve.exposure import luminance

    tri, bary = sample_surface_points(scene, 4000, seed=3, tri_mask=scene.tri_object == 0)
    p = np.einsum("ij,ijk->ik", bary, scene.positions[scene.triangles[tri]])
    cx, cz = 0.6 * 0.3, 0.6 * 0.1
    edge = np.maximum(np.abs(p[:, 0] - cx), np.abs(p[:, 2] - cz))
    near = np.abs(edge - 0.3) < 0.05
    ref = luminance(ReferenceEstimator(scene, sol.prepared.rays).radiosity(tri[near], bary[near], samples=64,
                                                                          seed=1).radiosity)
    err = np.abs(luminance(sol.evaluate(tri[near], bary[near])) - ref) / sol.params.display_white_w_m2
    plain = _solve(scene, no_convolution=True)
    err_plain = np.abs(luminance(plain.evaluate(tri[near], bary[near])) - ref) / plain.params.display_white_w_m2
    assert near.sum() > 100
    assert err.mean() <= 0.03 and err.mean() < err_plain.mean(), (err.mean(), err_plain.mean())


def test_textures_follow_leaves_subdivided_later(samples_dir):
    """Every leaf below a convolution link's receiver has its (link, leaf) entry after the
    last pass, however the receiver was subdivided after the link was made."""
    from texvis_bake.io import read_scene
    from texvis_bake.solve.convolution.textures import _leaves_below

    sol = _solve(read_scene(samples_dir / "occluder_floor.usda"), refine_passes=4)
    tex = sol.textures
    for i, lk in enumerate(tex.links):
        _, leaves = _leaves_below(sol.hierarchy, np.array([lk.recv]))
        have = tex.entry_leaf[tex.entry_link == i]
        assert set(leaves.tolist()) == set(have.tolist())
        assert len(leaves) >= 1


def test_source_with_varying_radiosity_is_drawn_texel_by_texel():
    """A source whose left half is dark (a lit wall half in shadow): the mask is the visibility
    of the bright half only."""
    src = dataclasses.replace(SOURCE, value_fn=lambda p: (p[:, 0] > 0).astype(float))
    frame = make_frame(src, RECV, 4)
    mask, _ = shadow_mask(frame, src, RECV, 4, [_tris(BLOCKER)], 256, irradiance_weighted=False)
    rng = np.random.default_rng(4)
    y = np.column_stack([rng.uniform(-0.5, 0.5, 800), rng.uniform(-0.5, 0.5, 800), np.zeros(800)])
    m = 400
    c = (np.arange(m) + 0.5) / m * 2 * A - A
    sx, sy = np.meshgrid(c[c > 0], c, indexing="ij")         # the bright half of the source
    x = np.stack([sx.ravel(), sy.ravel(), np.full(sx.size, ZS)], axis=1)
    ref = []
    for p in y:
        hit = p[None, :2] + (x - p)[:, :2] * (ZB / ZS)
        blocked = (np.abs(hit[:, 0] - 0.05) <= B) & (np.abs(hit[:, 1]) <= B)
        ref.append(1.0 - blocked.mean())
    err = np.abs(mask.visibility(y) - np.array(ref))
    assert err.max() <= 0.03, err.max()


def test_lit_wall_with_a_shadow_is_a_textured_source():
    """A wall lit through a convolution link (a plate's shadow on it) lights the floor through
    convolution links of its own: the source image carries the wall's texture."""
    from texvis_bake import radiometry
    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<bounce>")
    white = b.material("white", (0.9, 0.9, 0.9))
    grey = b.material("grey", (0.5, 0.5, 0.5))
    light = b.material("light", (0, 0, 0), radiometry.exitance_from_radiance(np.full(3, 200.0)))
    _quad_mesh(b, "wall", [[[-1, 0, 1], [-1, 2, 1], [1, 2, 1], [1, 0, 1]]], white)
    _quad_mesh(b, "light", [[[-0.2, 1.3, 0.4], [0.2, 1.3, 0.4], [0.2, 1.7, 0.4], [-0.2, 1.7, 0.4]]], light,
               is_light=True)
    _quad_mesh(b, "plate", [[[-0.1, 1.4, 0.7], [0.1, 1.4, 0.7], [0.1, 1.6, 0.7], [-0.1, 1.6, 0.7]]], grey,
               double_sided=True)
    _quad_mesh(b, "floor", [_plate(0, 0, 1.0, 0.0)], grey)
    _quad_mesh(b, "block", [_plate(0.0, 0.5, 0.15, 0.4)], grey, double_sided=True)
    # Reflected light travels through links (and their convolution textures) only with
    # indirect = "links"; ray transport carries it without textures.
    sol = _solve(b.build(), eps_max=0.01, indirect="links")
    assert sol.textures.summary()["textured_sources"] >= 1
    assert np.all(np.isfinite(sol.b))
    tri = np.arange(sol.prepared.scene.n_triangles)
    assert np.all(np.isfinite(sol.evaluate(tri, np.full((len(tri), 3), 1 / 3))))


@pytest.mark.slow
def test_sphere_light_is_a_cluster_source(samples_dir, tmp_path):
    """A SphereLight is a cluster of emitting triangles: it is drawn whole as the source of
    convolution links, and the penumbra beats plain HR's."""
    from texvis_bake.io import read_scene

    text = (samples_dir / "occluder_floor.usda").read_text()
    text = text.replace('def RectLight "light"', 'def SphereLight "light"')
    text = text.replace("float inputs:height = 0.5", "float inputs:radius = 0.15").replace("float inputs:width = 0.5", "")
    path = tmp_path / "sphere.usda"
    path.write_text(text)
    scene = read_scene(path)
    sol = _solve(scene)
    assert any(sol.hierarchy.nodes.kind[lk.emit] == 1 for lk in sol.textures.links if lk.emit >= 0)
    mean, _, n = _penumbra_error(scene, sol, n=1500)
    plain, _, _ = _penumbra_error(scene, _solve(scene, no_convolution=True), n=1500)
    assert n > 50 and mean < 0.7 * plain, (mean, plain)


@settings(max_examples=40, deadline=None)
@given(st.floats(0.05, 0.4), st.floats(0.02, 0.45), st.floats(0.05, 0.95), st.floats(-0.4, 0.4),
       st.floats(-0.4, 0.4), st.sampled_from([32, 64, 128]), st.booleans())
def test_random_masks_are_finite_and_within_0_1(src_half, blk_half, blk_z, bx, by, n, weighted):
    """Random source sizes, blocker sizes, heights (touching the receiver included) and
    resolutions: every mask value finite and in [0, 1]."""
    src = dataclasses.replace(SOURCE, polys=_square(0, 0, src_half, ZS)[None])
    blocker = _square(bx, by, blk_half, blk_z * ZS)
    frame = make_frame(src, RECV, 4)
    mask, _ = shadow_mask(frame, src, RECV, 4, [_tris(blocker)], n, irradiance_weighted=weighted)
    assert np.all(np.isfinite(mask.v)) and mask.v.min() >= -1e-6 and mask.v.max() <= 1 + 1e-6
    y = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 3)) * [1, 1, 0]
    vis = mask.visibility(y)
    assert np.all(np.isfinite(vis)) and vis.min() >= -1e-6 and vis.max() <= 1 + 1e-6

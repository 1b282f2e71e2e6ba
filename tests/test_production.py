"""What real interiors add (DESIGN.md §6b), in small generated scenes with known answers.

Dense clutter of touching objects in a closed, highly reflective room; walls modelled facing out
and made double-sided; closed double-sided shells; meshes far finer than the smallest element.
Each test fails on the solver before the change it guards (measured by switching it off).
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from test_hard_cases import ROOM, _box
from texvis_bake.config import SolverConfig
from texvis_bake.prepare import prepare
from texvis_bake.scene import SceneBuilder
from texvis_bake.solve import gather
from texvis_bake.solve import refine
from texvis_bake.solve.solver import solve

RHO = 0.85
LAMP = 10.0


def _white_room(add, *, walls_face_out=False, double_sided=False):
    """A closed 4 m room of reflectance RHO with a lamp panel under its ceiling."""
    b = SceneBuilder("<production case>")
    white = b.material("white", (RHO,) * 3)
    lamp = b.material("lamp", (0.0, 0.0, 0.0), (LAMP,) * 3)
    p, f = _box((0, ROOM / 2, 0), (ROOM, ROOM, ROOM), inward=not walls_face_out)
    b.add_mesh("room", p, f, white, double_sided=double_sided)
    q = np.array([(-0.5, ROOM - 0.01, -0.5), (0.5, ROOM - 0.01, -0.5), (0.5, ROOM - 0.01, 0.5), (-0.5, ROOM - 0.01, 0.5)])
    b.add_mesh("lamp", q, np.array([[0, 1, 2], [0, 2, 3]]), lamp, is_light=True)
    add(b, white)
    return b.build()


def _clutter(b, white):
    """Thirty-six touching 5 cm balls (1,280 triangles each, double-sided) on a shelf."""
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.025)
    for i in range(6):
        for j in range(6):
            b.add_mesh(f"ball{i}_{j}", np.asarray(ball.vertices) + (-0.15 + 0.05 * i, 1.025, -0.15 + 0.05 * j),
                       np.asarray(ball.faces), white, double_sided=True)
    q = np.array([(-0.3, 1.0, -0.3), (-0.3, 1.0, 0.3), (0.3, 1.0, 0.3), (0.3, 1.0, -0.3)])
    b.add_mesh("shelf", q, np.array([[0, 1, 2], [0, 2, 3]]), white, double_sided=True)


def _max_leaf(sol):
    nd = sol.hierarchy.nodes
    n = nd.n
    leaf = (nd.n_children[:n] == 0) & (nd.kind[:n] == 0) & (nd.exitance[:n].max(axis=1) == 0)
    return float(sol.b[:n][leaf].max())


def _solve(scene, **cfg):
    prepared = prepare(scene)
    try:
        return solve(prepared, SolverConfig(**cfg))
    finally:
        prepared.close()


def _clutter_with_reference():
    """The white room with dense clutter, 400 points on its balls and the Monte Carlo
    reference radiosity (green) there."""
    from texvis_bake.reference import ReferenceEstimator, sample_surface_points

    scene = _white_room(_clutter)
    balls = np.array([n.startswith("ball") for n in scene.object_names])[scene.tri_object]
    tri, bary = sample_surface_points(scene, 400, seed=3, tri_mask=balls)
    prepared = prepare(scene)
    try:
        ref = ReferenceEstimator(scene, prepared.rays).radiosity(tri, bary, samples=512, seed=4).radiosity[:, 1]
    finally:
        prepared.close()
    return scene, tri, bary, ref


@pytest.mark.slow
def test_dense_clutter_in_a_white_room_converges_and_matches_the_reference_better(monkeypatch):
    """Links between touching clusters have point-sampled form factors that sum past 1 at some
    receivers (here up to 4; in the bathroom up to 900, where the iteration diverged). With the
    receiver balance the solve converges, no leaf gathers more than the bound, and the balls'
    radiosity is closer to the Monte Carlo reference than without it (measured: mean |relative
    error| per point 0.55 against 0.73). What is left is the known limit of cluster links (the
    balls are clusters too small to open, lit by orientation alone): their mean is 0.53 of the
    reference's (visibility of accepted links from fresh rays, solve.refine; the default ray
    transport and the final gather do better, see the tests below)."""
    scene, tri, bary, ref = _clutter_with_reference()

    def error(sol):
        ours = sol.evaluate(tri, bary)[:, 1]
        return float(np.mean(np.abs(ours / ref - 1))), float(ours.mean() / ref.mean())

    sol = _solve(scene, quality="draft", indirect="links")
    assert sol.stats.iterations[-1] < 100 and sol.stats.residual_rel < 1e-3, sol.stats
    assert sol.stats.receiver_balance["form_factor_sum_max"] > 2.0          # there was something to cut
    assert _max_leaf(sol) < LAMP / (1 - RHO)
    balanced, mean_ratio = error(sol)
    monkeypatch.setattr(gather, "FORM_FACTOR_SLACK", 1e9)
    monkeypatch.setattr(gather, "CONTRACTION", 1e9)
    raw, _ = error(_solve(scene, quality="draft", indirect="links"))
    assert balanced < 0.9 * raw, (balanced, raw)
    assert 0.45 < mean_ratio < 1.1, mean_ratio


@pytest.mark.xfail(strict=True, reason="known: with ray transport the balls' undersides are 2.4x the reference "
                   "(0.65 against 0.27) and their tops 0.8x (0.57 against 0.70): their direct light comes "
                   "through links to clusters too small to open, pushed to the members by orientation alone; "
                   "the room around them is within 0.2 % (0.595 against 0.596)")
@pytest.mark.slow
def test_dense_clutter_with_ray_transport_matches_the_reference():
    scene, tri, bary, ref = _clutter_with_reference()
    ours = _solve(scene, quality="draft", indirect="rays").evaluate(tri, bary)[:, 1]
    assert 0.9 < ours.mean() / ref.mean() < 1.1, ours.mean() / ref.mean()


@pytest.mark.slow
def test_dense_clutter_direct_light_through_the_final_gather_matches_the_reference():
    """The same balls' direct light as the lightmap reads it: gathered at each point (its own
    normal, its own shadow rays) from the links of its cluster instead of pushed down by
    orientation. Measured: the smooth field gives 0.48x the reference's direct light, the gather
    1.00x. (The balls' indirect light stays the ray transport's, too bright here.)"""
    from texvis_bake.bake.final_gather import gather_correction, prepare_gather
    from texvis_bake.reference import ReferenceEstimator
    from texvis_bake.solve.solver import direct_light

    scene, tri, bary, _ = _clutter_with_reference()
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(quality="draft", indirect="rays"))
        back = np.zeros(len(tri), dtype=bool)
        node, _ = sol.locate(tri, bary, back)
        smooth = direct_light(sol).evaluate(tri, bary, back=back)[:, 1]
        fg = prepare_gather(sol, 64)
        gathered = smooth + sol.hierarchy.nodes.rho[node, 1] * gather_correction(fg, tri, bary, back,
                                                                                 prepared.rays)[:, 1]
        ref = ReferenceEstimator(scene, prepared.rays).direct_radiosity(tri, bary, samples=512, seed=4).radiosity[:, 1]
    finally:
        prepared.close()
    assert 0.95 < gathered.mean() / ref.mean() < 1.05, gathered.mean() / ref.mean()
    assert not 0.8 < smooth.mean() / ref.mean() < 1.2, smooth.mean() / ref.mean()


def test_lightmap_shows_the_inside_of_a_room_modelled_facing_out():
    """Double-sided walls whose front faces out of the room: a lightmap texel holds one value
    for both sides and must show the lit inside (it showed the outside: black)."""
    from texvis_bake.bake.atlas import build_atlas
    from texvis_bake.bake.lightmap import auto_density, bake_lightmap, receiving_triangles

    scene = _white_room(lambda b, w: None, walls_face_out=True, double_sided=True)
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(quality="draft"))
        mask = receiving_triangles(scene)
        lm = bake_lightmap(sol, build_atlas(scene, auto_density(scene, mask, 128), 512, 2, 0, mask), mask)
        room = scene.object_names.index("room")
        on_room = lm.covered & (scene.tri_object[np.maximum(lm.face, 0)] == room)
        mean = float(lm.irradiance_w_m2[on_room].mean())
        # Inside a closed room every wall point receives about M (lamp) / (1 - rho) * a share
        # of the lamp; the outside gets nothing. Anything near the inside's level passes.
        inside = sol.evaluate(np.nonzero(scene.tri_object == room)[0], np.full((12, 3), 1 / 3), back=np.ones(12, bool))
        assert mean > 0.5 * float(inside.mean()) / RHO > 0, (mean, inside.mean())
    finally:
        prepared.close()


def test_enclosed_inside_of_a_closed_double_sided_shell_is_dropped():
    def add(b, white):
        p, f = _box((0, 0.25, 0), (0.5, 0.5, 0.5))
        b.add_mesh("crate", p, f, white, double_sided=True)

    scene = _white_room(add, double_sided=True)
    prepared = prepare(scene)
    try:
        # The crate's inside (6 quad patches) is dropped; the room shell, with the lamp inside
        # its bounds, keeps both sides.
        assert prepared.enclosed_patches_dropped == 6
        pt = prepared.hierarchy.patches
        crate = scene.object_names.index("crate")
        assert int((pt.object == crate).sum()) == 6
        room = scene.object_names.index("room")
        assert int((pt.object == room).sum()) == 12
    finally:
        prepared.close()


def test_a_mesh_far_finer_than_the_smallest_element_is_lit_as_a_cluster(monkeypatch):
    """A 20k-triangle ball of 6 cm: its triangles are far below area_min, so links stop at
    clusters of its pieces (before: links down to single triangles, tens of thousands)."""
    def add(b, white):
        ball = trimesh.creation.icosphere(subdivisions=5, radius=0.06)
        b.add_mesh("ball", np.asarray(ball.vertices) + (0, 0.06, 0), np.asarray(ball.faces), white)

    scene = _white_room(add)
    sol = _solve(scene, quality="draft", refine_passes=1)
    assert len(sol.links) < 6000, len(sol.links)
    assert sol.refine_stats.small_cluster_self > 0
    monkeypatch.setattr(refine, "CLUSTER_LEAF_DIAG2", 0.0)
    assert len(_solve(scene, quality="draft", refine_passes=1).links) > 3 * len(sol.links)


@pytest.mark.slow
def test_bench_scenes_bakes_a_scene_in_a_fresh_process(tmp_path, samples_dir, capsys):
    from texvis_bake.cli import main

    assert main(["bench", "scenes", str(samples_dir / "occluder_floor.usda"), "--quality", "draft",
                 "--no-mitsuba", "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| occluder_floor |" in out and "peak GiB" in out
    result = json.loads((tmp_path / "bench_scenes.json").read_text())
    row = result["rows"][0]
    assert row["triangles"] > 0 and row["wall_s"] >= row["total_s"] > 0 and row["peak_gib"] > 0.05
    assert row["links"] > 0 and row["bytes_per_link"] > 0


def test_bench_scenes_refuses_an_unknown_indirect_method(tmp_path, samples_dir, capsys):
    from texvis_bake.cli import main

    code = main(["bench", "scenes", str(samples_dir / "occluder_floor.usda"), "--indirect", "links,photons",
                 "--no-mitsuba", "-o", str(tmp_path)])
    assert code != 0 and "photons" in capsys.readouterr().err
    assert not (tmp_path / "bench_scenes.json").exists()


def test_cluster_samples_of_a_thin_floor_slab_lie_on_its_lit_top():
    """A floor modelled as a 1 cm closed double-sided slab with nothing below it (the bathroom's
    floor): its underside faces only the void. Its clusters' four receiving samples lie on
    members that can receive light, the estimate scaled by their area share. Before, half the
    samples fell on the underside: a random half of the floor's clusters saw the lamp with the
    wrong side (a fifth of the bathroom floor's lit points got no direct light)."""
    b = SceneBuilder("<thin slab floor>")
    white = b.material("white", (RHO,) * 3)
    lamp = b.material("lamp", (0.0, 0.0, 0.0), (LAMP,) * 3)
    p, f = _box((0, ROOM / 2, 0), (ROOM, ROOM, ROOM), inward=True)
    floor = np.all(np.abs(p[f][:, :, 1]) < 1e-9, axis=1)
    b.add_mesh("walls", p, f[~floor], white)
    slab = trimesh.creation.box(extents=(ROOM, 0.01, ROOM))
    slab = slab.subdivide().subdivide().subdivide()
    b.add_mesh("slab", np.asarray(slab.vertices) + (0, -0.005, 0), np.asarray(slab.faces), white, double_sided=True)
    q = np.array([(-0.5, ROOM - 0.01, -0.5), (0.5, ROOM - 0.01, -0.5), (0.5, ROOM - 0.01, 0.5), (-0.5, ROOM - 0.01, 0.5)])
    b.add_mesh("lamp", q, np.array([[0, 1, 2], [0, 2, 3]]), lamp, is_light=True)
    prepared = prepare(b.build())
    try:
        h = prepared.hierarchy
        nd = h.nodes
        slab_id = list(prepared.scene.object_names).index("slab")
        n = nd.n
        obj = h.patches.object
        lo, hi = nd.patch_lo[:n], np.maximum(nd.patch_hi[:n] - 1, 0)
        clusters = np.nonzero((nd.kind[:n] == 1) & (obj[np.minimum(lo, len(obj) - 1)] == slab_id) & (obj[hi] == slab_id))[0]
        assert len(clusters) > 4
        # Underside facing the void; the top and the edges face the room.
        up = nd.sample_n[clusters][:, :, 1]
        assert np.all(up > -0.5), "a receiving sample lies on the slab's underside"
        # The whole slab: its top is half its area (the underside the other half).
        whole = clusters[np.argmax(nd.area[clusters])]
        assert 0.45 < nd.sample_cover[whole] < 0.55
        assert np.all(nd.sample_cover[clusters] > 0.45)
    finally:
        prepared.close()

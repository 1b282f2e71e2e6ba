"""Energy accounting and normalisation (texvis_bake.solve.energy) against known answers."""
from __future__ import annotations

import numpy as np
import trimesh

from test_formfactor import parallel_rectangles, perpendicular_rectangles
from test_hard_cases import CASES, _box, room
from texvis_bake.config import SolverConfig
from texvis_bake.prepare import prepare
from texvis_bake.scene import SceneBuilder
from texvis_bake.solve.energy import leaf_openness, leaf_out_fraction
from texvis_bake.solve.solver import solve


def _balance(sol):
    nd = sol.hierarchy.nodes
    n = nd.n
    leaf = (nd.n_children[:n] == 0) & (nd.kind[:n] == 0)
    b, e, rho, a = sol.b[:n][leaf], nd.exitance[:n][leaf], nd.rho[:n][leaf], nd.area[:n][leaf]
    absorbed = ((1 - rho) * (b - e) / rho * a[:, None]).sum(axis=0)
    out = leaf_out_fraction(sol.hierarchy, sol.links, sol.textures)[:n][leaf]
    # Power the links create per bounce: sum_e A_e B_e (out_e - 1) (closed room: out_e = 1).
    predicted = 1 + (a[:, None] * b * (out[:, None] - 1)).sum(axis=0) / (a[:, None] * e).sum(axis=0)
    return absorbed / (a[:, None] * e).sum(axis=0), predicted


def test_accounting_predicts_the_solvers_energy_balance_exactly():
    """The accounting reads the same linear operator as gather/push-pull: without the
    normalisation, the balance it predicts is the one the converged solution shows."""
    add, kw, _ = CASES["T-junctions"]
    prepared = prepare(room(add, **kw))
    try:
        for conv in (False, True):
            sol = solve(prepared, SolverConfig(quality="low", indirect="links", no_convolution=not conv, tolerance=1e-7,
                                               no_energy_normalisation=True))
            measured, predicted = _balance(sol)
            assert abs(measured[1] - 1) > 2e-3          # something to predict
            np.testing.assert_allclose(predicted, measured, atol=2e-4)
            nd = sol.hierarchy.nodes
            assert np.all(nd.parent[: nd.n] < np.arange(nd.n))     # ids: parents first
    finally:
        prepared.close()


def _open_box():
    """A unit cube without its top (inward faces), the floor one quad."""
    b = SceneBuilder("<open box>")
    grey = b.material("grey", (0.5, 0.5, 0.5))
    lamp = b.material("lamp", (0.5, 0.5, 0.5), (1.0, 1.0, 1.0))
    p, f = _box((0.5, 0.5, 0.5), (1.0, 1.0, 1.0), inward=True)
    n = trimesh.Trimesh(p, f, process=False).face_normals
    keep = n[:, 1] > -0.5                               # drop the top (its faces look down)
    b.add_mesh("box", p, f[keep], np.where(n[keep][:, 1] > 0.5, lamp, grey))
    return b.build()


def test_openness_of_an_open_box_floor_is_one_minus_the_form_factor_to_the_opening():
    scene = _open_box()
    prepared = prepare(scene)
    try:
        nd = prepared.hierarchy.nodes
        floor = [i for i in range(nd.n) if nd.kind[i] == 0 and nd.normal[i, 1] > 0.5]
        assert len(floor) == 1
        t = leaf_openness(prepared, np.repeat(floor, 2000), seed=3).mean()   # 32k rays
        expected = 1 - parallel_rectangles(1.0, 1.0, 1.0)                   # 0.8002
        assert abs(t - expected) < 0.01, (t, expected)
        walls = [i for i in range(nd.n) if nd.kind[i] == 0 and abs(nd.normal[i, 1]) < 0.5]
        # A closed room is exactly closed for any number of rays: nothing is corrected by noise.
        closed = prepare(room(lambda *a: None))
        try:
            cn = closed.hierarchy.nodes
            elems = np.nonzero(cn.kind[: cn.n] == 0)[0]
            assert np.all(leaf_openness(closed, elems, seed=1) == 1.0)
        finally:
            closed.close()
        # A wall sees the opening along a shared edge (Howell C-14: 0.2000).
        t_wall = leaf_openness(prepared, np.repeat(walls, 500), seed=4).mean()
        assert abs(t_wall - (1 - perpendicular_rectangles(1.0, 1.0, 1.0))) < 0.01, t_wall
    finally:
        prepared.close()


def test_normalisation_balances_a_closed_room_and_leaves_an_open_scene_near_alone():
    add, kw, _ = CASES["emitter edge-on to and behind receivers"]
    prepared = prepare(room(add, **kw))
    try:
        before, _ = _balance(solve(prepared, SolverConfig(quality="low", indirect="links",
                                                          no_energy_normalisation=True)))
    finally:
        prepared.close()
    prepared = prepare(room(add, **kw))
    try:
        sol = solve(prepared, SolverConfig(quality="low", indirect="links"))
        after, predicted = _balance(sol)
    finally:
        prepared.close()
    assert np.abs(before - 1).max() > 0.015             # the unnormalised solver is off ...
    assert np.abs(after - 1).max() < 0.01               # ... the normalised one balances
    info = sol.stats.normalisation
    assert info["groups_corrected"] > 0 and info["openness_rays"] > 0
    # Open box: every patch's target is a noisy estimate, so scales stay close to 1.
    prepared = prepare(_open_box())
    try:
        sol = solve(prepared, SolverConfig(quality="low", indirect="links"))
        assert 0.9 < sol.links.scale.min() <= sol.links.scale.max() < 1.1
    finally:
        prepared.close()

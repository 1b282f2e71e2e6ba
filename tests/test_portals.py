"""Sky portals (UsdLux.PortalLight, prepare.portals): the sky through an opening as an area
source, known answers under a constant sky, the sky counted once, the outside's occlusion."""
from __future__ import annotations

import math

import numpy as np
import pytest

from texvis_bake.config import SolverConfig
from texvis_bake.io import read_scene
from texvis_bake.prepare import prepare
from texvis_bake.reference import sample_surface_points
from texvis_bake.scene import SceneBuilder
from texvis_bake.solve.formfactor import point_polygon
from texvis_bake.solve.solver import direct_light, solve

RHO = 0.5
L_SKY = np.array([1.0, 0.8, 0.6])
ROOM, HOLE = 4.0, 1.0            # a 4 x 4 x 2 m room with a 1 m skylight in its ceiling's centre
HEIGHT = 2.0


def _skylight_room(portal: bool, ground: bool = False):
    """A closed room (inward faces) whose ceiling has a square hole, under a constant sky;
    ``portal``: a PortalLight in the hole; ``ground``: a wide floor plane outside, 1 m below
    the room's floor (the ground the sky map does not show: it blocks the lower sky)."""
    b = SceneBuilder("<skylight>")
    grey = b.material("grey", (RHO,) * 3)
    s, h, a = ROOM / 2, HEIGHT, HOLE / 2

    def quad(name, c):
        c = np.asarray(c, dtype=np.float64)
        n = np.cross(c[1] - c[0], c[2] - c[0])
        inward = np.array([0.0, h / 2, 0.0]) - c.mean(axis=0)
        tris = [[0, 1, 2], [0, 2, 3]] if n @ inward > 0 else [[0, 2, 1], [0, 3, 2]]
        b.add_mesh(name, c, tris, grey)

    quad("floor", [[-s, 0, -s], [s, 0, -s], [s, 0, s], [-s, 0, s]])
    for i, (u, w) in enumerate((((1, 0), (0, 1)), ((0, 1), (1, 0)))):
        for sign in (-1, 1):
            p = np.zeros((4, 3))
            for k, (x, y) in enumerate(((-s, 0), (s, 0), (s, h), (-s, h))):
                p[k] = [x, y, sign * s] if i == 0 else [sign * s, y, x]
            quad(f"wall{i}{sign}", p)
    # The ceiling around the hole: four strips.
    for k, c in enumerate(([[-s, h, -s], [s, h, -s], [s, h, -a], [-s, h, -a]], [[-s, h, a], [s, h, a], [s, h, s], [-s, h, s]],
                           [[-s, h, -a], [-a, h, -a], [-a, h, a], [-s, h, a]], [[a, h, -a], [s, h, -a], [s, h, a], [a, h, a]])):
        quad(f"ceiling{k}", c)
    if ground:
        g = 50.0
        b.add_mesh("ground", [[-g, -1, -g], [g, -1, -g], [g, -1, g], [-g, -1, g]], [[0, 2, 1], [0, 3, 2]], grey)
    b.add_sky("sky", L_SKY.astype(np.float32).reshape(1, 1, 3), np.eye(3))
    if portal:
        # Counter-clockwise seen from below: the normal points down, into the room.
        b.add_portal("skylight", [[-a, h, -a], [a, h, -a], [a, h, a], [-a, h, a]])
    return b.build()


def _floor_direct(scene, solution, n=48):
    tri, bary = sample_surface_points(scene, n, seed=3, tri_mask=scene.tri_object == 0)
    b = direct_light(solution).evaluate(tri, bary)
    pts = scene.positions[scene.triangles[tri]]
    x = np.einsum("kj,kjc->kc", bary, pts)
    return x, b / RHO


def _exact(x):
    """The irradiance of a constant sky L seen through the hole from floor points x (k,3)."""
    a, h = HOLE / 2, HEIGHT
    hole = np.array([[-a, h, -a], [a, h, -a], [a, h, a], [-a, h, a]])
    f = np.array([point_polygon(p, np.array([0.0, 1.0, 0.0]), hole, 4) for p in x])
    return math.pi * f[:, None] * L_SKY


@pytest.mark.slow
@pytest.mark.parametrize("portal", [False, True])
def test_skylight_under_a_constant_sky_gives_the_exact_irradiance(portal):
    """Through a portal the sky reaches the floor once and as it should: pi L F (F the point's
    form factor to the hole), within 3 % (bias 2 %); through the sky's cells without one within
    10 % (a cell is about as wide as the hole seen from the floor: 25 degrees at medium)."""
    scene = _skylight_room(portal)
    prepared = prepare(scene)
    try:
        sol = solve(prepared, SolverConfig(quality="medium"))
        x, e = _floor_direct(scene, sol)
        want = _exact(x)
        lit = want[:, 1] > 0.02 * want[:, 1].max()
        rel = np.abs(e[lit] - want[lit]).mean(axis=0) / want[lit].mean(axis=0)
        bias = e[lit].mean(axis=0) / want[lit].mean(axis=0) - 1
        assert np.all(rel < (0.03 if portal else 0.10)), rel
        assert np.all(np.abs(bias) < (0.02 if portal else 0.05)), bias
        if portal:
            ps = prepared.portals
            assert ps is not None and len(ps) == 1
            np.testing.assert_allclose(ps.mean_radiance[0], L_SKY, rtol=1e-6)   # nothing outside hides it
            assert ps.open_fraction[0] == 1.0
            # A constant sky: one source, the same weight in every direction.
            assert len(ps.portal) == 1
            np.testing.assert_allclose(ps.radiance[0], L_SKY, rtol=1e-6)
            np.testing.assert_allclose(ps.tables, 1.0, rtol=1e-9)
    finally:
        prepared.close()


def test_portal_radiance_leaves_out_what_the_outside_hides():
    """A portal in a wall (looking out horizontally) over a wide ground plane: the lower half of
    its outward hemisphere sees the ground, so it passes half the sky (by projected solid angle)."""
    b = SceneBuilder("<wall portal>")
    grey = b.material("grey", (RHO,) * 3)
    g = 200.0
    b.add_mesh("ground", [[-g, 0, -g], [g, 0, -g], [g, 0, g], [-g, 0, g]], [[0, 2, 1], [0, 3, 2]], grey)
    b.add_sky("sky", L_SKY.astype(np.float32).reshape(1, 1, 3), np.eye(3))
    # A 1 m portal at 1 m height in the plane z = 0, transmitting toward +z.
    b.add_portal("window", [[-0.5, 0.5, 0], [0.5, 0.5, 0], [0.5, 1.5, 0], [-0.5, 1.5, 0]])
    scene = b.build()
    prepared = prepare(scene)
    try:
        ps = prepared.portals
        np.testing.assert_allclose(ps.normal[0], [0, 0, 1], atol=1e-12)
        # Half the hemisphere, less the sliver of ground beyond 200 m: within the sampling noise.
        assert ps.open_fraction[0] == pytest.approx(0.5, abs=0.02)
        np.testing.assert_allclose(ps.mean_radiance[0] / L_SKY, ps.open_fraction[0], rtol=1e-6)
        # Light travelling up through it (from the ground's side) is gone, light travelling
        # down carries the whole sky: the weights are 0 and 1 / open fraction (about 2).
        src = np.zeros(2, dtype=np.int64)
        w = ps.weights(src, np.array([[0.0, 0.5, 0.8], [0.0, -0.5, 0.8]]))
        assert np.all(w[0] < 0.05) and np.allclose(w[1], 1.0 / ps.open_fraction[0], rtol=0.05)
    finally:
        prepared.close()


def test_portal_crossing_of_segments():
    from texvis_bake.prepare.portals import PortalSources

    ps = PortalSources(names=["p"], corners=np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]]),
                       normal=np.array([[0, 0, 1.0]]), area=np.ones(1), radiance=np.ones((1, 3)),
                       open_fraction=np.ones(1))
    o = np.array([[0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 0.5, -1], [0.5, 0.5, 0.5], [0.2, 0.9, 2]])
    t = np.array([[0.5, 0.5, 1], [0.5, 0.5, -1], [1.5, 0.5, 1], [0.5, 0.5, 2], [0.2, 0.9, -2]])
    assert ps.crossed(o, t).tolist() == [True, True, False, False, True]


def test_portal_weights_keep_the_power_it_passes():
    """Over cosine-distributed directions into the room a portal source's weights average 1:
    the sources pass the power the portal passes (under a sky with a bright band)."""
    from texvis_bake.prepare.portals import _hemisphere

    b = SceneBuilder("<band>")
    grey = b.material("grey", (RHO,) * 3)
    b.add_mesh("floor", [[-9, -5, -9], [9, -5, -9], [9, -5, 9], [-9, -5, 9]], [[0, 2, 1], [0, 3, 2]], grey)
    h = 64
    from texvis_bake.scene import latlong_pixel_directions

    d = latlong_pixel_directions(h, 2 * h)
    sky = np.where((np.abs(d[..., 1]) < 0.2)[..., None], [4.0, 3.0, 1.0], [0.5, 0.6, 1.0]).astype(np.float32)
    b.add_sky("sky", sky, np.eye(3))
    b.add_portal("window", [[-0.5, 0.5, 0], [0.5, 0.5, 0], [0.5, 1.5, 0], [-0.5, 1.5, 0]])
    prepared = prepare(b.build())
    try:
        ps = prepared.portals
        travel = _hemisphere(ps.normal[0], 64, np.random.default_rng(0))
        assert len(ps.portal) == 1
        w = ps.weights(np.zeros(len(travel), np.int64), travel)
        np.testing.assert_allclose(w.mean(axis=0), 1.0, atol=0.03)
        # The bright, yellow band (near-horizontal light) weighs more than the zenith in red and
        # green; in blue, as bright as the zenith, the same.
        flat, steep = ps.weights(np.zeros(2, np.int64), np.array([[0.0, -0.05, 1.0], [0.0, -0.95, 0.3]]))
        assert np.all(flat[:2] > 2 * steep[:2]) and flat[2] == pytest.approx(steep[2], rel=0.1)
    finally:
        prepared.close()


def test_portal_light_is_read_from_usd(tmp_path):
    """A PortalLight's width, height and transform: its rectangle, its normal along its local
    -Z (the direction it transmits), in meters."""
    path = tmp_path / "portal.usda"
    path.write_text("""#usda 1.0
(
    metersPerUnit = 0.01
    upAxis = "Y"
)
def Mesh "floor"
{
    int[] faceVertexCounts = [4]
    int[] faceVertexIndices = [0, 1, 2, 3]
    point3f[] points = [(-100, 0, -100), (-100, 0, 100), (100, 0, 100), (100, 0, -100)]
}
def DomeLight "sky"
{
}
def PortalLight "window"
{
    float inputs:width = 200
    float inputs:height = 100
    double3 xformOp:translate = (0, 150, 0)
    float xformOp:rotateX = -90
    uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateX"]
}
""")
    scene = read_scene(path)
    assert len(scene.portals) == 1
    p = scene.portals[0]
    assert p.area == pytest.approx(2.0)
    # rotateX -90 turns local -Z to world -Y: the light goes down through it.
    np.testing.assert_allclose(p.normal, [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(p.corners[:, 1], 1.5, atol=1e-9)
    assert not any("PortalLight" in n for n in scene.notes)

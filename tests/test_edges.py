"""Concave edges and contacts for the sweep's distance bands (texvis_bake.evaluate.edges)."""
import numpy as np
import pytest

from texvis_bake.evaluate.edges import BAND_EDGES, distance_bands, edge_distance

# Every test here bakes a scene (module fixtures of 8-18 s): the full suite only.
pytestmark = pytest.mark.slow


def _normals(tri):
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _floor_and_cube(lift=0.0, inward=False):
    """A 4 m floor (facing up) and a 1 m cube (faces out) standing on it, ``lift`` m above it."""
    import trimesh

    floor = np.array([[[-2, -2, 0], [2, -2, 0], [2, 2, 0]], [[-2, -2, 0], [2, 2, 0], [-2, 2, 0]]], dtype=float)
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    cube.apply_translation((0.0, 0.0, 0.5 + lift))
    tri = np.asarray(cube.vertices)[np.asarray(cube.faces)]
    if inward:
        tri = tri[:, ::-1]
    return np.concatenate([floor, tri])


def test_contact_of_a_cube_on_a_floor_is_a_concave_edge_and_its_top_is_not():
    tri = _floor_and_cube()
    pts = np.array([[1.5, 0.0, 0.0],      # floor, 1 m from the cube's base
                    [0.0, 0.0, 1.0],      # top centre: the base edges are sqrt(0.5^2 + 1) away
                    [0.5, 0.0, 0.5],      # side centre: 0.5 m above its lower edge
                    [0.5, 0.0, 0.02]])    # side, 2 cm above the floor
    d = edge_distance(tri, _normals(tri), pts, spacing_m=0.01)
    np.testing.assert_allclose(d, [1.0, np.hypot(0.5, 1.0), 0.5, 0.02], atol=0.015)


def test_a_floating_cube_has_no_contact():
    tri = _floor_and_cube(lift=0.2)
    d = edge_distance(tri, _normals(tri), np.array([[1.5, 0.0, 0.0]]), spacing_m=0.01)
    assert np.isinf(d).all()


def test_inside_of_a_box_room_has_concave_edges_along_every_edge():
    tri = _floor_and_cube(inward=True)[2:]        # the cube seen from inside: a closed room
    pts = np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [0.5, 0.3, 0.5], [0.0, 0.0, 1.0]])  # floor, floor, wall, ceiling
    d = edge_distance(tri, _normals(tri), pts, spacing_m=0.01)
    np.testing.assert_allclose(d, [0.5, 0.1, 0.2, 0.5], atol=0.015)


@pytest.mark.parametrize("dist, band", [(0.0, 0), (0.024, 0), (0.026, 1), (0.07, 2), (0.2, 3), (np.inf, 3)])
def test_bands_are_shares_of_the_diagonal(dist, band):
    assert BAND_EDGES == (0.025, 0.05, 0.10)
    assert distance_bands(np.array([dist]), 1.0)[0] == band


# ---------------------------------------------------------------- accuracy at edges and contacts
@pytest.fixture(scope="module")
def empty_box_sweep(samples_dir):
    from texvis_bake.evaluate.sweep import run_sweep

    return run_sweep(samples_dir / "empty_box.usda", ("draft", "medium", "high"), methods=("convolution",),
                     points=800, reference_samples=1024, progress=lambda *_: None)


def test_corners_of_the_empty_box_are_not_brighter_than_the_reference(empty_box_sweep):
    """Within 2.5 % of the diagonal of a concave edge the lightmap was +20 % too bright when
    links carried every bounce; the band's bias must stay within the reference's noise."""
    for r in empty_box_sweep["rows"]:
        assert r["band0_points"] >= 60
        assert r["band0_bias"] < 0.02, (r["quality"], r["band0_bias"])
    medium = next(r for r in empty_box_sweep["rows"] if r["quality"] == "medium")
    assert medium["band0_mean_rel"] < 0.03 and medium["mean_rel"] < 0.025 and medium["p95_rel"] < 0.07, medium


def test_error_falls_at_every_quality_step_on_the_empty_box(empty_box_sweep):
    err = [r["mean_rel"] for r in empty_box_sweep["rows"]]
    slack = empty_box_sweep["reference_noise_rel"] / np.sqrt(empty_box_sweep["points"]) * 3
    assert all(b < a + slack for a, b in zip(err, err[1:])) and err[-1] < err[0], err


def _points_on_surface(scene, points):
    """(triangle ids, barycentrics) of points (k,3) lying on the scene's triangles."""
    tri = scene.triangle_vertices()
    nrm = scene.triangle_normals()
    ids, bary = [], []
    for p in points:
        e1, e2, d = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
        on_plane = np.abs(np.einsum("ij,ij->i", d, nrm)) < 1e-6
        d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
        b1, b2 = (d * e1).sum(1), (d * e2).sum(1)
        den = d11 * d22 - d12 * d12
        v, w = (d22 * b1 - d12 * b2) / den, (d11 * b2 - d12 * b1) / den
        inside = on_plane & (v >= -1e-9) & (w >= -1e-9) & (v + w <= 1 + 1e-9)
        t = int(np.nonzero(inside)[0][0])
        ids.append(t)
        bary.append([1 - v[t] - w[t], v[t], w[t]])
    return np.array(ids), np.array(bary)


@pytest.fixture(scope="module")
def cornell_default(samples_dir):
    """The Cornell sample solved at the default quality, with its reference estimator."""
    from texvis_bake.config import SolverConfig
    from texvis_bake.io import read_scene
    from texvis_bake.prepare import prepare
    from texvis_bake.reference import ReferenceEstimator
    from texvis_bake.solve.solver import solve

    scene = read_scene(samples_dir / "cornell_box.usda")
    prepared = prepare(scene)
    sol = solve(prepared, SolverConfig())
    yield scene, sol, ReferenceEstimator(scene, prepared.rays)
    prepared.close()


def test_short_block_of_the_cornell_box_gets_its_contact_shadow(cornell_default):
    """Along a line through the contact of the short block's front face with the floor (on the
    floor out to 8 cm, the open front 1.3 cm beyond; up the face to 8 cm) the default bake's
    lightmap is within 5 % of display white of the reference estimator (measured: 1.6 %) and
    darkens toward the contact as the reference does."""
    from texvis_bake.evaluate.metrics import lightmap_radiosity
    from texvis_bake.evaluate.sweep import baked_lightmap
    from texvis_bake.solve.exposure import luminance

    scene, sol, estimator = cornell_default
    a, b = np.array([0.130, 0.065]), np.array([0.290, 0.114])      # the face's base (x, z), m
    mid = 0.5 * (a + b)
    out = np.array([b[1] - a[1], -(b[0] - a[0])])
    out /= np.linalg.norm(out)                                         # away from the block
    floor = [(mid[0] + t * out[0], 0.0, mid[1] + t * out[1]) for t in (0.002, 0.005, 0.01, 0.02, 0.03, 0.05, 0.08)]
    face = [(mid[0], h, mid[1]) for h in (0.002, 0.005, 0.01, 0.02, 0.04, 0.08)]
    tri, bary = _points_on_surface(scene, np.array(floor + face))
    baked = luminance(lightmap_radiosity(scene, baked_lightmap(sol, "medium"), tri, bary))
    ref = estimator.radiosity(tri, bary, samples=8192, seed=11)
    want = luminance(ref.radiosity)
    white = sol.params.display_white_w_m2
    assert (luminance(ref.stderr) < 0.01 * white).all()
    assert want[0] < 0.8 * want[6], want                 # there is a contact shadow to get
    np.testing.assert_array_less(np.abs(baked - want), 0.05 * white)
    # The darkening toward the contact itself, on the floor (2 mm against 3 cm) and up the face
    # (2 mm against 4 cm): at least half the reference's (links carrying every bounce: a tenth).
    for near, far in ((0, 4), (7, 11)):
        assert baked[far] - baked[near] > 0.5 * (want[far] - want[near]) > 0, (near, far, baked, want)


def test_cornell_ceiling_along_the_open_front_is_not_too_bright(cornell_default):
    """The ceiling within 3 cm of the box's open front (lit only indirectly, its hemisphere half
    open there) as the solution itself gives it - what the vertex output reads: on average within
    5 % of the reference estimator (measured 2.9 %; 10.0 % when leaves beside an opening were
    not split for its rim), every point within 4 % of display white."""
    from texvis_bake.solve.exposure import luminance

    scene, sol, estimator = cornell_default
    ceiling_y = float(scene.bounds()[1][1])
    pts = [(x, ceiling_y, z) for x in (0.1, 0.45) for z in (0.005, 0.015, 0.03)]
    tri, bary = _points_on_surface(scene, np.array(pts))
    got = luminance(sol.evaluate(tri, bary))
    ref = estimator.radiosity(tri, bary, samples=8192, seed=11)
    want = luminance(ref.radiosity)
    white = sol.params.display_white_w_m2
    assert abs(np.mean(got / want) - 1.0) < 0.05, got / want
    np.testing.assert_array_less(np.abs(got - want), 0.04 * white)

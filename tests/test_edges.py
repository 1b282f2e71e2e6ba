"""Concave edges and contacts for the sweep's distance bands (texvis_bake.evaluate.edges)."""
import numpy as np
import pytest

from texvis_bake.evaluate.edges import BAND_EDGES, distance_bands, edge_distance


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

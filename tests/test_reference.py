"""The solver against the independent Monte Carlo estimator, and the estimator against analytics."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import SAMPLES

from texvis_bake.config import SolverConfig
from texvis_bake.io import read_scene
from texvis_bake.prepare import prepare
from texvis_bake.reference import ReferenceEstimator, sample_surface_points
from texvis_bake.scene import SceneBuilder
from texvis_bake.solve.formfactor import points_to_polygons
from texvis_bake.solve.solver import solve


def test_reference_direct_light_matches_point_form_factor():
    """Unoccluded direct light from a square emitter: B = rho * M * F_point."""
    b = SceneBuilder("<direct>")
    emit = b.material("e", (0, 0, 0), (10.0, 10.0, 10.0))
    floor = b.material("f", (0.5, 0.5, 0.5))
    b.add_mesh("floor", [[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], [[0, 2, 1], [0, 3, 2]], floor)
    b.add_mesh("light", [[-0.2, 1, -0.2], [0.2, 1, -0.2], [0.2, 1, 0.2], [-0.2, 1, 0.2]],
               [[0, 1, 2], [0, 2, 3]], emit, is_light=True)
    scene = b.build()
    est = ReferenceEstimator(scene)
    tri = np.array([0, 0, 1, 1])
    bary = np.array([[0.2, 0.4, 0.4], [0.6, 0.2, 0.2], [0.3, 0.3, 0.4], [0.1, 0.8, 0.1]])
    got = est.radiosity(tri, bary, samples=4000, seed=3, max_depth=1)
    x = est.point_on_triangles(tri, bary)
    light = np.array([[-0.2, 1, -0.2], [-0.2, 1, 0.2], [0.2, 1, 0.2], [0.2, 1, -0.2]], dtype=float)
    f = points_to_polygons(x, np.repeat([[0, 1.0, 0]], 4, 0), np.repeat(light[None], 4, 0),
                           np.full(4, 4, np.int8), np.repeat([[0, -1.0, 0]], 4, 0), np.zeros((4, 3)) + [0, 1, 0])
    want = 0.5 * 10.0 * f
    assert np.allclose(got.radiosity[:, 0], want, rtol=0.02)
    assert np.all(got.stderr[:, 0] < 0.01 * want)
    direct = est.direct_radiosity(tri, bary, samples=4000, seed=4)
    assert np.allclose(direct.radiosity[:, 0], want, rtol=0.02)
    assert np.all(direct.stderr[:, 0] < 0.01 * want)


def test_reference_direct_light_on_the_back_of_a_double_sided_floor():
    """A double-sided floor whose front faces away from the lamp: the direct estimate of its
    back side (``back``) is the front-facing one of the test above, and its front gets none."""
    b = SceneBuilder("<direct, back>")
    emit = b.material("e", (0, 0, 0), (10.0, 10.0, 10.0))
    floor = b.material("f", (0.5, 0.5, 0.5))
    b.add_mesh("floor", [[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], [[0, 1, 2], [0, 2, 3]], floor,
               double_sided=True)
    b.add_mesh("light", [[-0.2, 1, -0.2], [0.2, 1, -0.2], [0.2, 1, 0.2], [-0.2, 1, 0.2]],
               [[0, 1, 2], [0, 2, 3]], emit, is_light=True)
    est = ReferenceEstimator(b.build())
    tri = np.array([0, 1])
    bary = np.array([[0.2, 0.4, 0.4], [0.3, 0.3, 0.4]])
    back = est.direct_radiosity(tri, bary, samples=2000, seed=4, back=np.array([True, True]))
    front = est.direct_radiosity(tri, bary, samples=2000, seed=4, back=np.array([False, False]))
    full = est.radiosity(tri, bary, samples=2000, seed=3, max_depth=1, back=np.array([True, True]))
    assert np.all(front.radiosity == 0.0) and np.all(back.radiosity[:, 0] > 0.1)
    assert np.allclose(back.radiosity, full.radiosity, rtol=0.03)


@pytest.fixture(scope="module")
def cornell():
    scene = read_scene(SAMPLES / "cornell_box.usda")
    prepared = prepare(scene)
    solution = solve(prepared, SolverConfig())
    return scene, prepared, solution


@pytest.mark.slow
def test_cornell_walls_match_reference(cornell):
    """Each wall's and block's mean radiosity within 5 % of unbiased Monte Carlo."""
    scene, prepared, solution = cornell
    est = ReferenceEstimator(scene, prepared.rays)
    for obj, name in enumerate(scene.object_names):
        if scene.object_is_light[obj]:
            continue
        tri, bary = sample_surface_points(scene, 300, seed=obj, tri_mask=scene.tri_object == obj)
        ref = est.radiosity(tri, bary, samples=48, seed=obj)
        ref_mean = ref.radiosity.mean(axis=0)
        ours = solution.evaluate(tri, bary).mean(axis=0)
        # Luminance-weighted comparison on each channel that carries light.
        lit = ref_mean > 0.05 * ref_mean.max()
        rel = np.abs(ours[lit] - ref_mean[lit]) / ref_mean[lit]
        assert rel.max() < 0.05, f"{name}: solver {ours} vs reference {ref_mean}"


def test_cornell_report_counts(cornell):
    _, _, solution = cornell
    c = solution.counts()
    assert c["leaf_elements"] > c["patches"]
    assert c["links"]["total"] > 0
    assert solution.stats.residual_rel < 1e-3

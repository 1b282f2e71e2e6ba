"""Lightmap atlas and texels: coverage, cached charts, values, files."""
from __future__ import annotations

import numpy as np
import pytest

from texvis_bake.bake.atlas import build_atlas
from texvis_bake.bake.lightmap import bake_lightmap, rasterize, receiving_triangles


@pytest.fixture(scope="module")
def cornell(samples_dir):
    from texvis_bake.config import SolverConfig
    from texvis_bake.io import read_scene
    from texvis_bake.prepare import prepare
    from texvis_bake.solve.solver import solve

    scene = read_scene(samples_dir / "cornell_box.usda")
    prepared = prepare(scene)
    sol = solve(prepared, SolverConfig())
    mask = receiving_triangles(scene)
    atlas = build_atlas(scene, 128.0, 1024, 2, tri_mask=mask)
    yield scene, sol, atlas, bake_lightmap(sol, atlas, mask), mask
    prepared.close()


def test_no_empty_texel_under_bilinear_lookup(cornell):
    scene, _, atlas, lm, mask = cornell
    rng = np.random.default_rng(0)
    tri = rng.choice(np.nonzero(mask)[0], 20000)
    u = rng.random((len(tri), 2))
    su = np.sqrt(u[:, 0])
    bary = np.stack([1 - su, su * (1 - u[:, 1]), su * u[:, 1]], axis=1)
    p = np.einsum("ij,ijk->ik", bary, atlas.uv_texels()[tri])
    # Bilinear lookup reads the four texels whose centres surround p.
    x0 = np.floor(p[:, 0] - 0.5).astype(int)
    y0 = np.floor(p[:, 1] - 0.5).astype(int)
    for dx in (0, 1):
        for dy in (0, 1):
            x = np.clip(x0 + dx, 0, atlas.width - 1)
            y = np.clip(y0 + dy, 0, atlas.height - 1)
            assert lm.filled[y, x].all()
    assert np.isfinite(lm.irradiance_w_m2).all() and (lm.irradiance_w_m2 >= 0).all()


def test_texels_hold_light_times_albedo_gives_radiosity(cornell):
    scene, sol, _, lm, _ = cornell
    ys, xs = np.nonzero(lm.covered)
    pick = np.random.default_rng(1).choice(len(ys), 500, replace=False)
    y, x = ys[pick], xs[pick]
    face = lm.face[y, x].astype(np.int64)
    b = sol.evaluate(face, lm.bary[y, x].astype(np.float64))
    rebuilt = scene.tri_exitance()[face] + scene.tri_reflectance()[face] * lm.irradiance_w_m2[y, x]
    assert np.allclose(rebuilt, np.maximum(b, scene.tri_exitance()[face]), rtol=1e-4, atol=1e-6)


def test_charts_are_cached_by_mesh_content(cornell):
    scene, _, atlas, _, mask = cornell
    again = build_atlas(scene, 128.0, 1024, 2, tri_mask=mask)
    assert again.charts_computed == 0 and again.charts_cached == len(set(scene.tri_object.tolist()))
    assert np.array_equal(again.uv, atlas.uv)


def test_atlas_shrinks_density_to_fit_max_size(cornell):
    scene, _, _, _, mask = cornell
    small = build_atlas(scene, 128.0, 64, 1, tri_mask=mask)
    assert max(small.width, small.height) <= 64 and small.texels_per_m < 128.0


def test_thin_and_tiny_triangles_get_texels():
    # A sliver 0.05 texel thick and a triangle smaller than one texel, away from texel centres.
    uv = np.array([[[2.0, 2.2], [30.0, 2.25], [2.0, 2.25]],
                   [[10.1, 10.1], [10.3, 10.1], [10.1, 10.3]]])
    face, bary = rasterize(uv, np.array([7, 9], dtype=np.int64), 40, 16, 0.7072)
    assert (face == 7).sum() >= 28 and (face == 9).sum() >= 1
    assert np.allclose(bary[face >= 0].sum(axis=1), 1.0, atol=1e-6)


def test_cli_writes_exr_and_png(tmp_path, samples_dir):
    from texvis_bake.cli import main
    from texvis_bake.io.images import read_image
    from texvis_bake.io.textures import linear_to_srgb

    exr = tmp_path / "lm.exr"
    rc = main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(tmp_path / "o.usda"),
               "--lightmap", str(exr), "--texels-per-m", "16", "--report", str(tmp_path / "r.json"), "-q"])
    assert rc == 0
    import json

    info = json.loads((tmp_path / "r.json").read_text())["lightmap"]
    lin = read_image(exr)
    png = read_image(tmp_path / "lm.png")
    assert lin.shape[:2] == (info["height"], info["width"]) and png.shape == lin.shape
    expect = linear_to_srgb(lin / info["png_scale_w_m2"])
    assert np.abs(png - expect).max() <= 1.0 / 255 + 1e-6
    # A lightmap path that is not .exr is refused before any work, with exit code 2.
    assert main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(tmp_path / "p.usda"),
                 "--lightmap", str(tmp_path / "lm.png"), "-q"]) == 2
    assert not (tmp_path / "p.usda").exists()


def test_compiled_leaf_descent_matches_the_array_descent(cornell):
    """Solution.locate walks to the leaves with a compiled kernel; the array version
    (prepare.elements.descend, level by level) must find the same leaves and parameters."""
    from texvis_bake.prepare.elements import descend
    from texvis_bake.reference import sample_surface_points

    scene, sol, _, _, _ = cornell
    nd = sol.hierarchy.nodes
    tri, bary = sample_surface_points(scene, 20000, seed=4)
    node, param = sol.locate(tri, bary)
    # The roots' parameters: locate with every node seen as a leaf.
    saved = nd.n_children
    try:
        nd.n_children = np.zeros_like(saved)
        n_ref, p_ref = sol.locate(tri, bary)
    finally:
        nd.n_children = saved
    active = np.nonzero(nd.n_children[n_ref] > 0)[0]
    assert len(active) > 1000                     # most points start above a leaf
    while len(active):
        child, p2 = descend(nd.nverts[n_ref[active]], p_ref[active])
        n_ref[active] = nd.first_child[n_ref[active]] + child
        p_ref[active] = p2
        active = active[nd.n_children[n_ref[active]] > 0]
    np.testing.assert_array_equal(node, n_ref)
    np.testing.assert_allclose(param, p_ref, atol=1e-12)


def test_unwrapping_many_times_does_not_crash_xatlas():
    """Several meshes in one xatlas atlas segfaulted at random (two 12-triangle boxes within
    150-300 repeats); objects are unwrapped one atlas each. 300 repeats of a room with a box,
    each mesh's charts in meters (a unit box's faces keep their 1 m^2)."""
    import trimesh

    from texvis_bake.bake.atlas import object_charts

    room = trimesh.creation.box(extents=(4.0, 4.0, 4.0))
    block = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    meshes = [(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.uint32))
              for m in (room, block)]
    for _ in range(300):
        charts = object_charts(meshes)
    e1, e2 = charts[1][:, 1] - charts[1][:, 0], charts[1][:, 2] - charts[1][:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert abs(area - 6.0) < 0.06, area

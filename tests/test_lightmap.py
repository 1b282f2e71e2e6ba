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
    # Every covered texel gathered its direct light (the report says how).
    gathered = info["final_gather"]
    assert gathered["used"] and gathered["points"] == info["covered_texels"] and gathered["links_gathered"] > 0
    lin = read_image(exr)
    png = read_image(tmp_path / "lm.png")
    assert lin.shape[:2] == (info["height"], info["width"]) and png.shape == lin.shape
    expect = linear_to_srgb(lin / info["png_scale_w_m2"])
    assert np.abs(png - expect).max() <= 1.0 / 255 + 1e-6
    # A lightmap path that is not .exr is refused before any work, with exit code 2.
    assert main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(tmp_path / "p.usda"),
                 "--lightmap", str(tmp_path / "lm.png"), "-q"]) == 2
    assert not (tmp_path / "p.usda").exists()


def test_cli_turns_the_final_gather_off_and_the_report_says_so(tmp_path, samples_dir):
    import json

    from texvis_bake.cli import main

    rc = main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(tmp_path / "o.usda"), "--no-final-gather",
               "--texels-per-m", "16", "--report", str(tmp_path / "r.json"), "-q"])
    assert rc == 0
    gathered = json.loads((tmp_path / "r.json").read_text())["lightmap"]["final_gather"]
    assert gathered == {"used": False, "why": "turned off (final_gather = false)"}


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
    in one worker as a bake runs them (xatlas has also been seen to sit idle inside
    ``Atlas.generate``: the worker is then killed and the call run once more), each mesh's
    charts in meters (a unit box's faces keep their 1 m^2)."""
    import trimesh

    from texvis_bake.bake.xatlas_jobs import XatlasWorkers

    room = trimesh.creation.box(extents=(4.0, 4.0, 4.0))
    block = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    meshes = [(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.uint32))
              for m in (room, block)]
    workers = XatlasWorkers(workers=1)
    charts = workers.charts(meshes * 300)
    assert len(charts) == 600 and workers.retries <= 1
    for c in charts[1::2]:
        e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
        area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
        assert abs(area - 6.0) < 0.06, area


def _floor_and_rod():
    """A 4 m x 4 m floor with a 2 cm thick, 1 m long rod standing on it, under a lamp."""
    import trimesh

    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<rod on a floor>")
    white = b.material("white", (0.5,) * 3)
    lamp = b.material("lamp", (0.0,) * 3, (5.0,) * 3)
    q = np.array([(-2, 0, -2), (-2, 0, 2), (2, 0, 2), (2, 0, -2)], dtype=float)
    b.add_mesh("floor", q, np.array([[0, 1, 2], [0, 2, 3]]), white)
    rod = trimesh.creation.cylinder(radius=0.01, height=1.0, sections=12)
    b.add_mesh("rod", np.asarray(rod.vertices)[:, [0, 2, 1]] + (0, 0.5, 0), np.asarray(rod.faces), white)
    b.add_mesh("lamp", q * 0.1 + (0, 2.0, 0), np.array([[0, 2, 1], [0, 3, 2]]), lamp, is_light=True)
    return b.build()


def _texels_per_m(scene, atlas, name):
    """An object's density in the packed atlas: the square root of its UV area in texels over
    its surface area."""
    o = scene.object_names.index(name)
    ids = np.nonzero(scene.tri_object == o)[0]
    uv = atlas.uv_texels()[ids]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    texels = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    return float(np.sqrt(texels / scene.triangle_areas()[ids].sum()))


def test_thin_objects_get_their_minimum_of_texels_within_the_budget():
    """The rod is about 1 texel across at the automatic density of a 256^2 atlas; asked for 4
    texels across its width (1.2 x its 2 cm diameter), it gets them, the floor's density drops
    by what they cost (the atlas keeps its texel count within 3 %), and the report lists no
    under-sampled object; in an atlas too small for it, it is listed."""
    from texvis_bake.bake.atlas import object_shapes
    from texvis_bake.bake.lightmap import auto_density

    scene = _floor_and_rod()
    mask = receiving_triangles(scene)
    d = auto_density(scene, mask, 256)
    plain = build_atlas(scene, d, 1024, 2, tri_mask=mask)
    raised = build_atlas(scene, d, 1024, 2, tri_mask=mask, min_texels_across=4.0, keep_budget=True)
    rod = scene.object_names.index("rod")
    _, width = object_shapes(scene, [np.nonzero(scene.tri_object == rod)[0]])
    assert width[0] == pytest.approx(0.02 * np.sqrt(1.5), rel=0.05)
    assert width[0] * _texels_per_m(scene, plain, "rod") < 1.5
    assert width[0] * _texels_per_m(scene, raised, "rod") >= 4.0
    assert raised.charts["under_sampled_objects"] == 0 and raised.charts["objects_raised"] == 1
    assert raised.texels_per_m < 0.99 * plain.texels_per_m
    assert _texels_per_m(scene, raised, "floor") < _texels_per_m(scene, plain, "floor")

    def texels(a):
        return sum(_texels_per_m(scene, a, n) ** 2 * scene.triangle_areas()[scene.tri_object == k].sum()
                   for k, n in enumerate(scene.object_names) if n != "lamp")

    assert texels(raised) == pytest.approx(texels(plain), rel=0.03)
    # An explicit density is kept for the floor and the rod is raised on top.
    explicit = build_atlas(scene, d, 1024, 2, tri_mask=mask, min_texels_across=4.0)
    assert explicit.texels_per_m == pytest.approx(d) and explicit.charts["under_sampled_objects"] == 0
    small = build_atlas(scene, d, 32, 1, tri_mask=mask, min_texels_across=4.0)
    assert small.charts["under_sampled_objects"] == 1 and small.charts["under_sampled"][0]["object"] == "rod"


@pytest.mark.slow
def test_xatlas_call_that_hangs_is_run_again_then_refused(tmp_path, monkeypatch):
    """A worker that does not answer within its time limit is killed and the call run once more;
    two in a row raise BakeError (a hung xatlas must not hang the bake)."""
    import sys

    from texvis_bake.bake import xatlas_jobs
    from texvis_bake.errors import BakeError

    marker = tmp_path / "hung_once"
    script = tmp_path / "worker.py"
    script.write_text("import os, sys, time\n"
                      f"m = {str(marker)!r}\n"
                      "if not os.path.exists(m):\n"
                      "    open(m, 'w').close(); time.sleep(60)\n"
                      "from texvis_bake.bake.xatlas_jobs import _worker_main\n_worker_main()\n")
    monkeypatch.setattr(xatlas_jobs, "worker_command", lambda: [sys.executable, str(script)])
    monkeypatch.setattr(xatlas_jobs, "SECONDS_BASE", 3.0)
    box = (np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], dtype=float),
           np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.uint32))
    workers = xatlas_jobs.XatlasWorkers(1)
    charts = workers.charts([box])
    assert workers.retries == 1 and marker.exists()
    assert charts[0].shape == (4, 3, 2) and np.isfinite(charts[0]).all()
    monkeypatch.setattr(xatlas_jobs, "worker_command", lambda: [sys.executable, "-c", "import time; time.sleep(60)"])
    with pytest.raises(BakeError, match="twice"):
        xatlas_jobs.XatlasWorkers(1).charts([box])


@pytest.mark.slow
def test_idle_xatlas_worker_is_killed_before_its_time_limit(monkeypatch):
    """xatlas has been seen to stop idle inside Atlas.generate: a worker that uses no CPU for
    IDLE_SECONDS is taken as hung at once, not at its (long) time limit; a busy one is not."""
    import sys
    import time

    from texvis_bake.bake import xatlas_jobs
    from texvis_bake.errors import BakeError

    monkeypatch.setattr(xatlas_jobs, "IDLE_SECONDS", 2.0)
    monkeypatch.setattr(xatlas_jobs, "SECONDS_BASE", 60.0)
    box = (np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0)], dtype=float), np.array([[0, 1, 2]], dtype=np.uint32))
    monkeypatch.setattr(xatlas_jobs, "worker_command", lambda: [sys.executable, "-c", "import time; time.sleep(60)"])
    t0 = time.monotonic()
    with pytest.raises(BakeError, match="twice"):
        xatlas_jobs.XatlasWorkers(1).charts([box])
    assert time.monotonic() - t0 < 20.0
    # Busy for 4 s (twice the idle limit), then the real work: not killed.
    busy = "import time\nt = time.time()\nwhile time.time() - t < 4: pass\n" \
           "from texvis_bake.bake.xatlas_jobs import _worker_main\n_worker_main()\n"
    monkeypatch.setattr(xatlas_jobs, "worker_command", lambda: [sys.executable, "-c", busy])
    workers = xatlas_jobs.XatlasWorkers(1)
    assert workers.charts([box])[0].shape == (1, 3, 2) and workers.retries == 0


def test_cli_warns_of_under_sampled_objects(tmp_path, samples_dir, capsys):
    from texvis_bake.cli import main

    rc = main(["bake", str(samples_dir / "occluder_floor.usda"), "-o", str(tmp_path / "o.usda"),
               "--texels-per-m", "64", "--atlas-max-size", "16", "--report", str(tmp_path / "r.json"), "-q"])
    assert rc == 0
    import json

    info = json.loads((tmp_path / "r.json").read_text())["lightmap"]
    assert info["charts"]["under_sampled_objects"] >= 1
    err = capsys.readouterr().err
    assert "warning: lightmap:" in err and "under 4 texels across" in err
    assert info["warnings"] and info["warnings"][0] in err


def test_a_failed_bake_stops_its_background_unwrap(monkeypatch, tmp_path):
    """The bake starts the xatlas unwrap in a worker before the solve; when the bake stops,
    closing the job kills the worker at once (no wait for its time limit)."""
    import sys
    import time

    from texvis_bake.bake import xatlas_jobs
    from texvis_bake.bake.atlas import ChartJob
    from texvis_bake.errors import BakeError

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(xatlas_jobs, "worker_command", lambda: [sys.executable, "-c", "import time; time.sleep(60)"])
    job = ChartJob(_floor_and_rod(), workers=1)
    time.sleep(0.5)
    t = time.perf_counter()
    job.close()
    with pytest.raises(BakeError):
        job.result()
    assert time.perf_counter() - t < 5.0


def _card_between_two_lamps(double_sided: bool = True):
    """A 1 m double-sided card (normal +y) with a lamp 1 m above and a 4x dimmer one 1 m below,
    each facing it, in an open scene (no other geometry)."""
    from texvis_bake.scene import SceneBuilder

    b = SceneBuilder("<card between two lamps>")
    white = b.material("white", (0.5,) * 3)
    up, down = b.material("up", (0.0,) * 3, (40.0,) * 3), b.material("down", (0.0,) * 3, (10.0,) * 3)
    q = np.array([(-0.5, 0, -0.5), (-0.5, 0, 0.5), (0.5, 0, 0.5), (0.5, 0, -0.5)], dtype=float)
    b.add_mesh("card", q, np.array([[0, 1, 2], [0, 2, 3]]), white, double_sided=double_sided)
    b.add_mesh("lamp_above", q * 0.4 + (0, 1.0, 0), np.array([[0, 2, 1], [0, 3, 2]]), up, is_light=True)
    b.add_mesh("lamp_below", q * 0.4 + (0, -1.0, 0), np.array([[0, 1, 2], [0, 2, 3]]), down, is_light=True)
    return b.build()


def _baked_card(scene):
    from texvis_bake.bake.asset import build_asset
    from texvis_bake.bake.sides import lightmap_sides
    from texvis_bake.config import SolverConfig
    from texvis_bake.evaluate.metrics import bilinear
    from texvis_bake.prepare import prepare
    from texvis_bake.solve.solver import solve

    prepared = prepare(scene)
    sol = solve(prepared, SolverConfig(quality="draft"))
    mask = receiving_triangles(scene)
    sides = lightmap_sides(sol, mask)
    atlas = build_atlas(scene, 32.0, 1024, 2, tri_mask=mask, sides=sides)
    lm = bake_lightmap(sol, atlas, mask)
    asset = build_asset(sol, lm, 1.0)
    card = next(m for m in asset.meshes if m.name == "card")
    # The light each exported triangle shows at its centre, read as a renderer reads it.
    st = card.uv1[card.triangles].mean(axis=1)
    xy = np.column_stack([st[:, 0], 1.0 - st[:, 1]]) * np.array([atlas.width, atlas.height])
    shown = bilinear(lm.irradiance_w_m2.astype(np.float64), xy)[:, 0]
    v = card.positions[card.triangles]
    facing = np.sign(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])[:, 1])
    centre = np.full((1, 3), 1 / 3)
    exact = [sol.evaluate(np.array([0]), centre, back=np.array([b]))[0, 0] / 0.5 for b in (False, True)]
    prepared.close()
    return sides, card, shown, facing, exact


def test_a_card_lit_on_both_sides_shows_each_sides_light():
    """Each side of a double-sided card gets its own texels: the exported card is single-sided,
    each triangle twice (front and a reversed back copy), and each copy reads its side's light
    (4x apart here), where one texel set would show one side's light on both."""
    sides, card, shown, facing, exact = _baked_card(_card_between_two_lamps())
    from texvis_bake.bake.sides import SIDES_BOTH

    assert (sides[:2] == SIDES_BOTH).all()
    assert not card.double_sided and len(card.triangles) == 4
    assert sorted(facing.tolist()) == [-1, -1, 1, 1]
    up, down = shown[facing > 0], shown[facing < 0]
    assert exact[0] > 3.0 * exact[1] > 0
    assert np.allclose(up, exact[0], rtol=0.1) and np.allclose(down, exact[1], rtol=0.1), (up, down, exact)


def test_a_dark_side_reads_a_black_texel_and_costs_no_texels():
    """Without the lamp below, the card's underside gets no light: it reads the black texel
    (the exported back copies show 0) and has no chart of its own."""
    from texvis_bake.bake.sides import SIDES_FRONT_ONLY
    from texvis_bake.scene import SceneBuilder

    scene = _card_between_two_lamps()
    b = SceneBuilder("<card under one lamp>")
    white = b.material("white", (0.5,) * 3)
    up = b.material("up", (0.0,) * 3, (40.0,) * 3)
    for o, name in enumerate(scene.object_names[:2]):
        ids = np.nonzero(scene.tri_object == o)[0]
        b.add_mesh(name, scene.positions, scene.triangles[ids], white if o == 0 else up,
                   double_sided=o == 0, is_light=o == 1)
    sides, card, shown, facing, exact = _baked_card(b.build())
    assert (sides[:2] == SIDES_FRONT_ONLY).all()
    assert not card.double_sided and len(card.triangles) == 4
    assert np.allclose(shown[facing > 0], exact[0], rtol=0.1)
    assert np.all(shown[facing < 0] == 0.0)


def test_single_sided_surfaces_keep_one_texel_set():
    sides, card, shown, facing, exact = _baked_card(_card_between_two_lamps(double_sided=False))
    assert (sides == 0).all() and len(card.triangles) == 2 and not card.double_sided
    assert np.allclose(shown, exact[0], rtol=0.1)


@pytest.mark.parametrize("suffix", [".usda", ".glb"])
def test_two_sided_light_survives_the_file_and_the_preview(tmp_path, suffix):
    """Written to USD or glTF and read back as the preview reads it, the card keeps both copies
    (single-sided) and each reads its own side's light."""
    from texvis_bake.config import BakeJob, SolverConfig
    from texvis_bake.evaluate.metrics import bilinear
    from texvis_bake.pipeline import run_bake
    from texvis_bake.preview.load import load_preview

    out = tmp_path / f"card{suffix}"
    result = run_bake(BakeJob(scene="<card>", output=str(out), solver=SolverConfig(quality="draft")),
                      scene=_card_between_two_lamps())
    assert result.report["lightmap"]["two_sided"]["both_sides_lit"]["triangles"] == 2
    pv = load_preview(out)
    card = pv.tri_material == pv.tri_material[0]
    v = pv.positions.reshape(-1, 3, 3)
    up = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])[:, 1]
    uv = pv.uv1.reshape(-1, 3, 2).mean(axis=1) * np.array(pv.lightmap.shape[1::-1])
    shown = bilinear(pv.lightmap.astype(np.float64), uv)[:, 0]
    assert card.sum() == 4 and not pv.tri_double_sided[card].any()
    assert shown[card & (up > 0)].min() > 3.0 * shown[card & (up < 0)].max() > 0
